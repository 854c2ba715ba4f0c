"""The cluster stage's pieces on synthetic pursuit games: reader, introspection tables, figures."""
from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_limits
import pandas as pd
import pyarrow as pa
import pytest

from stages import artifacts
from stages.cluster import figures
from stages.cluster.pursuit import figures as pursuit_figures
from stages.cluster.behaviours import assemble
from stages.cluster.commitment import commitments
from stages.cluster.core import gallery_picks
from stages.schemas import COMMITMENT_SCHEMA, STRATEGIES_SCHEMA
from stages.cluster.pursuit.io import iter_activations
from stages.schemas import PURSUIT_ACTIVATIONS_SCHEMA
from stages.cluster.pursuit.analysis import OUTCOMES, ProbeRows, introspect
from stages.params import ClusterPursuitParams, EmbeddingParams, KChoiceParams


def synthetic(n=40, dim=702, seed=0):
    """Games of two planted kinds (kind 0 wins with straight tracks, kind 1 loses and wanders)."""
    rng = np.random.default_rng(seed)
    acts, tracks, rows = [], {}, []
    for gid in range(n):
        kind = gid % 2
        T = int(rng.integers(30, 60))
        m = np.zeros((T, dim), np.float32)
        m[:, kind * 10: kind * 10 + 10] = rng.random((T, 10))
        m[:, -2:] = np.tanh(rng.standard_normal((T, 2)))
        acts.append((gid, m.astype(np.float16)))
        h = np.zeros(T) if kind == 0 else np.cumsum(rng.normal(0, 0.4, T))
        px, py = np.r_[0, np.cumsum(2 * np.cos(h))], np.r_[0, np.cumsum(2 * np.sin(h))]
        tracks[gid] = {"pursuer_x": px, "pursuer_y": py, "pursuer_vx": np.gradient(px), "pursuer_vy": np.gradient(py),
                       "target_vx": np.full(T + 1, 0.0), "target_vy": np.full(T + 1, 3.0),
                       "accel": np.r_[rng.uniform(-1, 1, T), np.nan], "dphi": np.r_[rng.uniform(-1, 1, T), np.nan]}
        rows.append({"game_id": gid, "outcome": "win" if kind == 0 else OUTCOMES[1 + gid % 4 // 2],
                     "initial_distance": rng.uniform(100, 1000), "initial_angle": rng.uniform(-np.pi, np.pi),
                     "target_speed": rng.uniform(0, 8)})
    return acts, tracks, pd.DataFrame(rows)


def test_iter_activations_reads_back_games(tmp_path):
    acts, _, _ = synthetic(n=5)
    path = tmp_path / "a.parquet"
    with artifacts.table_writer(path, PURSUIT_ACTIVATIONS_SCHEMA) as w:
        for gid, m in acts:
            flat = pa.array(m.ravel(), type=pa.float16())
            w.write_table(pa.table({"game_id": np.full(len(m), gid, np.int64), "step": np.arange(len(m), dtype=np.int32),
                                    "activations": pa.FixedSizeListArray.from_arrays(flat, 702)},
                                   schema=PURSUIT_ACTIVATIONS_SCHEMA.arrow))
    back = list(iter_activations(path, batch_games=2))
    assert [g for g, _ in back] == [g for g, _ in acts]
    for (_, a), (_, b) in zip(acts, back):
        np.testing.assert_array_equal(a, b)


def test_introspect_tables_metrics_and_figures(tmp_path):
    acts, tracks, games = synthetic()
    params = ClusterPursuitParams(embedding=EmbeddingParams(pca_components=5, n_neighbors=8, n_epochs=50),
                                  k=KChoiceParams(k_min=2, k_max=5, n_init=1), knn_neighbors=3, cv_folds=3)
    b = assemble(acts, 8)
    a = assemble(((g, np.c_[t["accel"][:-1], t["dphi"][:-1]]) for g, t in tracks.items()), 8)
    ids, curves = commitments(acts, 20, (700, 701))
    rng = np.random.default_rng(3)
    inputs_by_game = {g: m[:, :18].astype(np.float32) + 0.01 * rng.standard_normal((len(m), 18)).astype(np.float32)
                      for g, m in acts}
    inputs = assemble(iter(inputs_by_game.items()), 8)
    probe_ids = list(range(0, 40, 4))
    probe = ProbeRows(np.concatenate([inputs_by_game[g] for g in probe_ids]),
                      np.concatenate([acts[g][1] for g in probe_ids]).astype(np.float32),
                      np.concatenate([np.full(len(acts[g][1]), g) for g in probe_ids]))
    # one BLAS/OpenMP thread: the planted separability sits near its bound (knn accuracy ~0.70 against
    # 0.5 + 0.2) and the last float bits of a 2-thread run tipped it under on some machines
    with threadpool_limits(1):
        res = introspect(b, a, games, tracks, ids, curves, params, inputs, probe)
    s, summary = res.strategies, res.summary
    assert s.columns.tolist() == STRATEGIES_SCHEMA.arrow.names and len(s) == 40
    artifacts.write(pa.Table.from_pandas(s, preserve_index=False), "c/s", STRATEGIES_SCHEMA, root=tmp_path)
    artifacts.write(pa.Table.from_pandas(res.commitment, preserve_index=False), "c/c", COMMITMENT_SCHEMA, root=tmp_path)
    assert len(artifacts.read("c/c", COMMITMENT_SCHEMA, root=tmp_path)) == 40
    assert summary["games"].sum() == 40 and set(summary["strategy"]) == set(s["strategy"])
    assert np.allclose(summary[[f"share_{o}" for o in OUTCOMES]].sum(axis=1), 1)
    m = res.metrics
    assert m["k"]["chosen"] == res.clusterer.n_clusters_ and m["k"]["chosen"] in m["k"]["elbow_candidates"]
    sb = m["separability"]["behaviours"]               # planted: behaviours know win vs loss (not which loss)
    assert sb["knn_accuracy"] > sb["majority_share"] + 0.2
    assert m["commitment"]["mann_whitney"]["win_gt_timeout_loss"]["p_value"] is not None
    lc = m["commitment"]["length_controlled"]["commitment"]["win_gt_max_dist_loss"]
    assert lc["regression_on_log_length"]["n"] == int((games["outcome"] != "timeout_loss").sum())
    assert set(m["commitment"]["length_normalised"]) == {"median_by_outcome", "mann_whitney"}
    # the planted inputs copy the channels that carry the kind: they separate as well as the behaviours
    si = m["separability"]["inputs"]
    assert si["knn_accuracy"] > si["majority_share"] + 0.2
    iv = m["inputs_vs_behaviours"]
    assert iv["linear_probe"]["r2_by_layer"]["hidden1"] > 0.2     # its first 18 channels are the inputs
    assert -1.0 <= iv["strategy_ari_inputs_vs_behaviours"] <= 1.0
    assert iv["outcome_classifier"]["accuracy_inputs"] is not None
    wins = s.loc[s["outcome"] == "win", "strategy_label"]
    assert (wins != "no capture").all()
    picks = gallery_picks(s, 3, seed=0)
    assert all(len(v) <= 3 for v in picks.values())
    outcome_of = dict(zip(s["game_id"], s["outcome"]))
    frame = s.merge(res.commitment[["game_id", "commitment"]], on="game_id")
    sep = m["separability"]
    pf = pursuit_figures
    frame = frame.merge(res.commitment[["game_id", "normalised_commitment", "steps"]], on="game_id")
    for name, fig in {"17": pf.umap_by_outcome(s, sep["behaviours"], sep["actions"], sep["inputs"]),
                      "24b": pf.commitment_vs_length(frame),
                      "18": figures.elbow(res.elbow),
                      "19": figures.strategy_outcomes(summary, OUTCOMES, pf.OUTCOME_COLOURS, count_column="games"),
                      "20": pf.umap_by_strategy(s, summary, res.clusterer.cluster_centers_),
                      "21": pf.umap_by_condition(s, games),
                      "23": pf.volatility_curves(res.commitment, outcome_of, 10, 0),
                      "24": pf.commitment_by_outcome(frame, m["commitment"]["mann_whitney"]),
                      "25": pf.commitment_by_strategy(frame, summary)}.items():
        assert artifacts.save_figure(fig, tmp_path / f"{name}.png").stat().st_size > 1000
    row = {"outcome": "win", "initial_distance": 532.4, "initial_angle": -1.234, "target_speed": 4.5, "game_id": 17}
    assert pursuit_figures.gallery_name(row) == "win_532_-1.23_4.50_17.png"


def test_params_errors_name_the_key():
    from stages.params import ParamsError, build

    with pytest.raises(ParamsError, match="k_min must be < k_max"):
        build(ClusterPursuitParams, {"k": {"k_min": 5, "k_max": 5}}, prefix="cluster.pursuit")
    with pytest.raises(ParamsError, match="cluster.pursuit.behaviours.method must be one of"):
        build(ClusterPursuitParams, {"behaviours": {"method": "warp"}}, prefix="cluster.pursuit")
