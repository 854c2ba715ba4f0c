"""End to end: the real ``dvc repro`` on a temp copy of the repo with tiny params.

The copy holds the git-tracked and untracked-but-not-ignored files and the ``.dvc`` folder (without
its cache and tmp: a fresh cache means every stage really runs), in a fresh git repo. Its
``params.yaml`` is the repo's with ``tiny_params.yaml`` and every ``tiny_params_*.yaml`` here
deep-merged on top, so each stage's owner keeps the tiny settings of their own stages.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

import numpy as np

from stages.artifacts import read_table
from stages.encode.bank import FAMILIARITY_SCHEMA, bank_schema, topic_matrix, topics_schema
from stages.encode.encoder import ExperienceEncoder
from stages.predict.obstacles.assess import CONTINUE, OVERRIDE, CompetencyModel, FrameEvidence, assess
from stages.schemas import GAMES_SCHEMA, STEPS_SCHEMA
from stages.simulate.scenarios import SCENARIO_SCHEMA

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
VENV_BIN = Path(sys.executable).parent
DVC = VENV_BIN / "dvc"
PURSUIT_TIMEOUT_S = 900
FULL_TIMEOUT_S = 3600
GIT_ID = ["-c", "user.name=CAML tests", "-c", "user.email=tests@caml.invalid", "-c", "commit.gpgsign=false"]


# -- helpers ------------------------------------------------------------------------------------
def deep_merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: mappings merge key by key, anything else (lists too) replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def tiny_overrides() -> list[Path]:
    """tiny_params.yaml first, then every tiny_params_*.yaml in name order."""
    return [HERE / "tiny_params.yaml"] + sorted(HERE.glob("tiny_params_*.yaml"))


def _env(root: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"     # `python` in dvc cmds = the venv's
    env["PYTHONPATH"] = str(root)                                    # the copy's stages, not the repo's
    env["MUJOCO_GL"] = "egl"
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["DVC_NO_ANALYTICS"] = "1"
    env.pop("VIRTUAL_ENV", None)
    return env


def run(root: Path, *args: str | os.PathLike, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(a) for a in args], cwd=root, env=_env(root), capture_output=True, text=True,
                          timeout=timeout)
    if check and proc.returncode != 0:
        pytest.fail(f"{' '.join(map(str, args))} exited {proc.returncode}\n--- stdout ---\n{proc.stdout[-6000:]}"
                    f"\n--- stderr ---\n{proc.stderr[-6000:]}")
    return proc


def dvc(root: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return run(root, DVC, *args, timeout=timeout)


def git_commit(root: Path, message: str) -> None:
    run(root, "git", "add", "-A")
    run(root, "git", *GIT_ID, "commit", "-q", "--allow-empty", "-m", message)


def copy_repo(dst: Path) -> Path:
    """The repo's files (as git sees them, ignored ones left out) and .dvc (less cache, tmp) in a
    fresh git repo at ``dst``."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                            cwd=REPO, capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = REPO / rel
        if rel.startswith((".venv/", ".dvc/")) or not src.is_file():       # deleted in the worktree
            continue
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst / rel)
    shutil.copytree(REPO / ".dvc", dst / ".dvc", ignore=lambda d, names: [n for n in names if n in ("cache", "tmp")]
                    if Path(d) == REPO / ".dvc" else [])
    assert not (dst / "data" / "simulate" / "pursuit_test.parquet").exists()
    run(dst, "git", "init", "-q")
    git_commit(dst, "copy of the repo")
    return dst


def write_tiny_params(root: Path) -> dict:
    params = yaml.safe_load((root / "params.yaml").read_text())
    for path in tiny_overrides():
        params = deep_merge(params, yaml.safe_load(path.read_text()) or {})
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return params


def set_param(root: Path, dotted: str, value) -> None:
    params = yaml.safe_load((root / "params.yaml").read_text())
    node = params
    *parents, last = dotted.split(".")
    for p in parents:
        node = node[p]
    assert last in node, dotted
    node[last] = value
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def status(root: Path, *targets: str) -> dict:
    """``dvc status`` of the targets and everything upstream of them (all stages if none)."""
    out = dvc(root, "status", "--json", *(["--with-deps", *targets] if targets else [])).stdout.strip()
    return json.loads(out) if out else {}


def check_pursuit_artifacts(root: Path, params: dict) -> dict:
    """Artifacts read with their schemas; the metrics hold the captures and the bound."""
    sim = params["simulate"]["pursuit"]
    train = read_table(root / "data/simulate/pursuit_train.parquet", SCENARIO_SCHEMA).to_pandas()
    test = read_table(root / "data/simulate/pursuit_test.parquet", SCENARIO_SCHEMA).to_pandas()
    assert len(train) == sim["n_train"] and len(test) == sim["n_test"]
    assert test["game_id"].tolist() == list(range(sim["n_test"]))
    assert test["initial_distance"].between(sim["game"]["capture_radius"], sim["game"]["max_separation"]).all()

    games = read_table(root / "data/record/pursuit_games.parquet", GAMES_SCHEMA).to_pandas()
    baselines = params["record"]["pursuit"]["baselines"]["policies"]
    assert set(baselines) <= set(games["policy"])
    for policy in baselines:
        g = games[games["policy"] == policy].sort_values("game_id")
        assert g["game_id"].tolist() == test["game_id"].tolist()
        assert set(g["outcome"]) <= {"win", "max_dist_loss", "timeout_loss"}
        assert g["steps"].between(1, sim["game"]["max_steps"]).all()
        assert (g["capturable"].to_numpy() == test["capturable"].to_numpy()).all()
    for policy, g in games.groupby("policy"):                      # baselines and any trained policy
        win = g["outcome"] == "win"
        assert not (win & ~g["capturable"]).any(), f"{policy} won games outside the capture bound"

    steps = read_table(root / "data/record/pursuit_steps.parquet", STEPS_SCHEMA,
                       columns=["policy", "game_id", "step", "accel"]).to_pandas()
    for policy in baselines:
        s = steps[steps["policy"] == policy]
        g = games[games["policy"] == policy]
        assert len(s) == int((g["steps"] + 1).sum())
        assert s["accel"].isna().sum() == len(g)                   # one terminal row per game

    metrics = json.loads((root / "metrics/record_pursuit.json").read_text())
    assert metrics["capturable"] == int(test["capturable"].sum())
    assert metrics["test_games"] == sim["n_test"]
    for policy in baselines:
        wins = int((games[games["policy"] == policy]["outcome"] == "win").sum())
        assert metrics["captures"][policy] == wins
        assert 0 <= metrics["captures"][policy] <= metrics["capturable"]
        assert metrics["wins_outside_bound"][policy] == 0
    # every seed of the seed variants on the test games, with intervals (issue 23)
    train = params["train"]["pursuit"]
    seeds = [train["seed"], *train.get("extra_seeds", [])]
    seed_games = pd.read_parquet(root / "data/record/pursuit_seed_games.parquet")
    for variant in params["record"]["pursuit"].get("seed_variants", []):
        row = metrics["captures_over_seeds"][variant]
        assert sorted(map(int, row["per_seed"])) == sorted(seeds)
        assert row["ci_low"] <= row["mean"] <= row["ci_high"]
        g = seed_games[seed_games["variant"] == variant]
        assert sorted(set(g["seed"])) == sorted(seeds) and len(g) == len(seeds) * sim["n_test"]
        named = games[games["policy"] == f"ddpg_{variant}"].sort_values("game_id")["outcome"].tolist()
        if named:                                  # the named seed's games are the recorded agent's
            assert g[g["seed"] == train["seed"]].sort_values("game_id")["outcome"].tolist() == named
    sim_metrics = json.loads((root / "metrics/simulate_pursuit.json").read_text())
    assert sim_metrics["test"]["games"] == sim["n_test"]
    for name in ("captures_by_target_speed", "captures_by_initial_distance", "captures_by_initial_angle"):
        csv = pd.read_csv(root / f"plots/record_pursuit/{name}.csv")
        assert set(baselines) <= set(csv.columns) and "capturable" in csv.columns
        assert (root / f"plots/record_pursuit/{name}.png").stat().st_size > 0
    return metrics


def check_encode_artifacts(root: Path) -> dict:
    """Every frame has a topic distribution; the bank holds the fit frames; the encoder reloads."""
    metrics = json.loads((root / "metrics/encode_obstacles.json").read_text())
    k = metrics["topics"]
    assert k >= 1
    width = k * metrics["layout_blocks"]
    topics = read_table(root / "data/encode/obstacle_topics.parquet", topics_schema(k, width))
    matrix = topic_matrix(topics)
    layout = topic_matrix(topics, "layout").reshape(topics.num_rows, metrics["layout_blocks"], k)
    assert np.allclose(layout.sum(axis=2), 1.0, atol=1e-4)
    assert np.isfinite(matrix).all() and np.allclose(matrix.sum(axis=1), 1.0, atol=1e-4)
    split = np.asarray(topics.column("split").to_pylist())
    bank = read_table(root / "data/encode/obstacle_memory_bank.parquet", bank_schema(k, width))
    assert bank.num_rows == int((split == "fit").sum())
    fam = read_table(root / "data/encode/obstacle_familiarity.parquet", FAMILIARITY_SCHEMA).to_pandas()
    assert fam["frame_id"].tolist() == topics.column("frame_id").to_pylist()
    assert metrics["similarity"]["kl_threshold"] > 0
    encoder = ExperienceEncoder.load(root / "data/encode/obstacle_encoder.npz")
    assert encoder.n_topics == k
    return metrics


def check_cluster_and_predict_artifacts(root: Path, k_topics: int, width: int) -> None:
    """Every frame has a strategy and an assessment; the bank's strategy column is filled; the saved
    competency model, loaded as the service loads it, assesses a frame exactly as the stage did."""
    from stages.cluster.obstacles.frames import STRATEGIES_SCHEMA
    from stages.predict.obstacles.inputs import assessments_schema

    topics = read_table(root / "data/encode/obstacle_topics.parquet", topics_schema(k_topics, width))
    strat = read_table(root / "data/cluster/obstacle_strategies.parquet", STRATEGIES_SCHEMA).to_pandas()
    assert strat["frame_id"].tolist() == topics.column("frame_id").to_pylist()
    cm = json.loads((root / "metrics/cluster_obstacles.json").read_text())
    assert strat["strategy"].between(0, cm["k"]["chosen"] - 1).all()
    bank = read_table(root / "data/cluster/obstacle_memory_bank.parquet", bank_schema(k_topics, width)).to_pandas()
    assert bank["strategy"].notna().all()
    by_id = strat.set_index("frame_id")["strategy"]
    assert (bank["strategy"].to_numpy() == by_id.loc[bank["frame_id"]].to_numpy()).all()

    a = read_table(root / "data/predict/obstacle_assessments.parquet", assessments_schema()).to_pandas()
    assert a["frame_id"].tolist() == strat["frame_id"].tolist()
    assert set(a["decision"]) <= {CONTINUE, OVERRIDE}
    assert a["statements"].map(len).min() >= 4
    pm = json.loads((root / "metrics/predict_obstacles.json").read_text())
    assert pm["triage"]["frames"] == sum(pm["triage"]["composition"].values())
    assert pm["performance"]["test"]["_frames"]["n"] == int((a["role"] == "test").sum())
    for r, share in pm["analyzer"]["override_share"].items():   # the metrics say what the table holds
        if (a["role"] == r).any():
            assert share == round(float((a["decision"][a["role"] == r] == OVERRIDE).mean()), 4), r

    model = CompetencyModel.load(root / "data/predict/obstacle_models/competency.json")
    fam = read_table(root / "data/encode/obstacle_familiarity.parquet", FAMILIARITY_SCHEMA).to_pandas()
    from stages.record.recording import activation_schema
    import pyarrow.parquet as pq

    rec_path = root / "data/record/obstacle_activations.parquet"
    field = pq.read_schema(rec_path).field("activations")
    rec = read_table(rec_path, activation_schema(field.type.list_size, "float16"), columns=["p_blocked"])
    matrix = topic_matrix(topics)
    for i in (0, len(a) - 1):
        got = assess(FrameEvidence(matrix[i], rec.column("p_blocked")[i].as_py(), int(fam["similar_count"][i]),
                                   fam["historical_accuracy"][i], model.encoder_version, bool(fam["familiar"][i]),
                                   float(fam["familiarity"][i])), model)
        assert got.decision == a["decision"][i]
        assert got.expected_accuracy == pytest.approx(float(a["expected_accuracy"][i]), abs=1e-6)
        assert got.strategy == a["predicted_strategy"][i]


# -- tests --------------------------------------------------------------------------------------
def test_deep_merge():
    base = {"a": {"b": 1, "c": [1, 2], "d": {"e": 1}}, "f": 2}
    assert deep_merge(base, {"a": {"c": [3], "d": {"g": 4}}, "h": 5}) == \
        {"a": {"b": 1, "c": [3], "d": {"e": 1, "g": 4}}, "f": 2, "h": 5}
    assert base["a"]["d"] == {"e": 1}


def test_pursuit_stages_end_to_end(tmp_path):
    root = copy_repo(tmp_path / "repo")
    params = write_tiny_params(root)

    # 1. the pursuit stages from scratch
    out = dvc(root, "repro", "record_pursuit", timeout=PURSUIT_TIMEOUT_S).stdout
    assert "Running stage 'simulate_pursuit'" in out and "Running stage 'record_pursuit'" in out
    first = check_pursuit_artifacts(root, params)
    assert first["capturable"] > 0
    assert status(root, "record_pursuit") == {}
    git_commit(root, "tiny run")
    scenarios_before = (root / "data/simulate/pursuit_test.parquet").read_bytes()

    # 2. a record-only param reruns record_pursuit, not simulate_pursuit
    set_param(root, "record.pursuit.baselines.pn_gain", 4.5)
    changed = status(root, "record_pursuit")
    assert "record_pursuit" in changed and "simulate_pursuit" not in changed, changed
    out = dvc(root, "repro", "record_pursuit", timeout=PURSUIT_TIMEOUT_S).stdout
    assert "Stage 'simulate_pursuit' didn't change, skipping" in out
    assert "Running stage 'record_pursuit'" in out
    assert (root / "data/simulate/pursuit_test.parquet").read_bytes() == scenarios_before
    check_pursuit_artifacts(root, yaml.safe_load((root / "params.yaml").read_text()))
    git_commit(root, "pn gain 4.5")

    # 3. a game param reruns both, and the metrics diff shows the captures move
    set_param(root, "simulate.pursuit.game.capture_radius", 150.0)
    changed = status(root, "record_pursuit")
    assert {"simulate_pursuit", "record_pursuit"} <= set(changed), changed
    out = dvc(root, "repro", "record_pursuit", timeout=PURSUIT_TIMEOUT_S).stdout
    assert "Running stage 'simulate_pursuit'" in out and "Running stage 'record_pursuit'" in out
    third = check_pursuit_artifacts(root, yaml.safe_load((root / "params.yaml").read_text()))
    diff = json.loads(dvc(root, "metrics", "diff", "--json").stdout)
    record = diff.get("metrics/record_pursuit.json", {})
    captures = {k: v for k, v in record.items() if k.startswith("captures.")}
    assert captures, f"no captures in dvc metrics diff: {diff}"
    assert any(v.get("diff") not in (0, None) for v in captures.values()), captures
    for key, v in captures.items():                     # the diff reads the new metrics file
        assert v["new"] == third["captures"][key.split(".", 1)[1]]
    # (the capture radius also changes the scenario draw, which rejects pairs closer than it, so
    # the captures need not grow: only that they changed is asserted)


def test_full_pipeline_tiny(tiny_full_repo):
    """Plain ``dvc repro``: every stage of dvc.yaml runs with the merged tiny params. The session's
    obstacle chain ran first in the same repo (``tiny_obstacle_repo``): plain ``dvc repro`` keeps its
    locked stages and runs every other one."""
    root, out = tiny_full_repo.root, tiny_full_repo.stdout
    params = yaml.safe_load((root / "params.yaml").read_text())
    for s in ("simulate_obstacles", "train_obstacles", "predict_obstacles"):
        assert f"Stage '{s}' didn't change, skipping" in out, out[-4000:]
    for s in ("simulate_pursuit", "train_pursuit", "predict_pursuit"):
        assert any(f"Running stage '{name}" in out for name in (s, f"{s}@")), f"{s} did not run:\n{out[-4000:]}"
    assert status(root) == {}, "pipeline not up to date after dvc repro"
    lock = yaml.safe_load((root / "dvc.lock").read_text())
    stages = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():                   # foreach/matrix stages lock as name@item
        ran = [k for k in lock["stages"] if k == name or k.startswith(f"{name}@")]
        assert ran, f"stage {name} did not run"
    for name, stage in lock["stages"].items():
        for out in stage.get("outs", []):
            assert (root / out["path"]).exists(), f"stage {name}: output {out['path']} missing"
    check_pursuit_artifacts(root, params)
    em = check_encode_artifacts(root)
    check_cluster_and_predict_artifacts(root, em["topics"], em["topics"] * em["layout_blocks"])
    check_pursuit_competency_artifacts(root, params)


def check_pursuit_competency_artifacts(root: Path, params: dict) -> None:
    """cluster_pursuit's control of the separability claim and predict_pursuit's bank, predictions and
    supervisor, at tiny scale (the numbers are not meaningful here; their presence and ranges are)."""
    cm = json.loads((root / "metrics/cluster_pursuit.json").read_text())
    assert {"inputs", "behaviours", "actions"} <= set(cm["separability"])
    probe = cm["inputs_vs_behaviours"]["linear_probe"]
    assert set(probe["r2_by_layer"]) == {"hidden1", "hidden2", "output"}
    assert -1.0 <= cm["inputs_vs_behaviours"]["strategy_ari_inputs_vs_behaviours"] <= 1.0
    assert "length_controlled" in cm["commitment"] and "length_normalised" in cm["commitment"]
    pm = json.loads((root / "metrics/predict_pursuit.json").read_text())
    pp = params["predict"]["pursuit"]
    n_test = params["simulate"]["pursuit"]["n_test"]
    assert pm["test_games"] == n_test
    assert set(pm["in_game"]) == {str(t) for t in pp["check_times"]}
    for name, s in pm["pre_game"].items():
        assert s["games"] == n_test and 0.0 <= s["brier"] <= 1.0, name
    best = pm["supervisor"]["energy_saved_at_max_lost"]["supervisor (pursue / wait / decline)"]
    assert best["captures_lost_share"] is None or best["captures_lost_share"] <= pp["max_captures_lost"] + 1e-9
    bank = pd.read_parquet(root / "data/predict/pursuit_history.parquet")
    assert set(bank["wait"]) <= set(range(0, pp["max_wait"] + 1, pp["reevaluate_every"]))
    assert (bank["distance"] >= bank["hold_distance"] - 1e-6).all()
    assessed = pd.read_parquet(root / "data/predict/pursuit_assessments.parquet")
    assert len(assessed) == n_test
    for col in [c for c in assessed.columns if c.startswith("p_")]:
        v = assessed[col].dropna()
        assert ((v >= 0) & (v <= 1)).all(), col
    # caml play: a test game's GIF with the live overlay, from the saved models
    from PIL import Image

    gif = root / "game.gif"
    r = run(root, sys.executable, "-m", "stages.online.cli", "play", "3", "--out", gif, "--every", "10", timeout=300)
    assert "frames" in r.stdout
    with Image.open(gif) as im:
        assert im.n_frames >= 2
    bad = run(root, sys.executable, "-m", "stages.online.cli", "play", "999999", "--out", root / "x.gif", check=False)
    assert bad.returncode == 2 and "not a test game" in bad.stderr
