"""``caml play GAME_ID``: replay a test game of the pursuit agent with its live competency overlay.

The DDPG policy plays the game (the batched simulator, one game), and every frame shows what the
competency model says at that moment: the capture probability before the game (from the first
observation) and at each check time (from the game so far), the predicted strategy, the in-situ
commitment over the trailing window, what the supervisor would decide at t = 0 and whether the abort
rule would stop the pursuit. The models are predict_pursuit's, loaded from its manifest; the
features are built by the same functions the stage uses.
"""
from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages import artifacts
from stages.online import trust
from stages.params import GameParams, build
from stages.predict.models import Predictor, read_versioned_json
from stages.simulate.scenarios import SCENARIO_SCHEMA

MANIFEST = Path("data/predict/pursuit_models/pursuit_competency.json")
POLICY = Path("data/train/pursuit_full.zip")
TEST_GAMES = Path("data/simulate/pursuit_test.parquet")


@dataclass
class Overlay:
    """The competency readout at one step of the game."""

    step: int
    p_capture: float
    p_source: str
    strategy: str | None
    commitment: float
    window: int                  # decisions the commitment is taken over (the trailing window so far)
    supervisor: str
    abort: bool
    at_check: bool               # a check time: the in-game models predicted at this step


def load(root: Path) -> tuple[dict, dict[str, Predictor], GameParams]:
    """The manifest, its predictors and the game params, or an ArtifactError naming what is missing."""
    from stages.predict.pursuit.competency import MANIFEST_SCHEMA, MANIFEST_VERSION

    path = root / MANIFEST
    if not path.exists():
        raise artifacts.ArtifactError(f"{path}: not found (run the pipeline: dvc repro predict_pursuit)")
    trust.verify(root, MANIFEST)        # the whole models directory: its predictors are joblib pickles
    manifest = read_versioned_json(path, MANIFEST_SCHEMA, MANIFEST_VERSION, "pursuit competency manifest")
    models = {name: Predictor.load(path.parent / file) for name, file in manifest["models"].items()}
    return manifest, models, build(GameParams, manifest["game"], prefix="simulate.pursuit.game", where=str(path))


def artifact_hashes(root: Path) -> dict[str, str]:
    """Verify what a replay loads against ``root/dvc.lock`` (an UntrustedArtifactError names a mismatch);
    the short hashes by name."""
    return trust.verify_all(root, {"pursuit_models": MANIFEST, "policy": POLICY, "test_games": TEST_GAMES})


def overlays(game_id: int, root: Path = Path(".")) -> tuple[dict, list[Overlay], str, GameParams]:
    """Play test game ``game_id`` with the DDPG policy; the steps, one overlay per decision, the outcome.

    A page view asks for the readout and then the replay of the same game: the replay is kept
    (a few games, read-only) under the verified hashes of what produced it, so a changed artifact is
    checked again and replayed afresh."""
    if not (root / MANIFEST).exists():     # the usual first-run case: say which stage makes it
        raise artifacts.ArtifactError(f"{root / MANIFEST}: not found (run the pipeline: dvc repro predict_pursuit)")
    hashes = tuple(artifact_hashes(Path(root)).items())
    return _replay(int(game_id), Path(root).resolve(), hashes)


@functools.lru_cache(maxsize=8)
def _replay(game_id: int, root: Path, _hashes: tuple) -> tuple[dict, list[Overlay], str, GameParams]:
    from stages.cluster.commitment import volatility_curve
    from stages.predict.pursuit.history import cumulative_distance, prefix_features
    from stages.record.activations import recording
    from stages.schemas import activation_schema
    from stages.simulate.games import OBSERVATION_COLUMNS, observation_from_steps
    from stages.simulate.play import play_games
    from stages.train.ddpg import load_policy
    from stages.train.pursuit_policy import ACTIVATION_DIM, ACTIVATION_LAYERS, actor_inputs

    manifest, models, game = load(root)
    table = artifacts.read_table(root / TEST_GAMES, SCENARIO_SCHEMA).to_pydict()
    ids = np.asarray(table["game_id"])
    if game_id not in set(ids.tolist()):
        raise ValueError(f"game {game_id} is not a test game (ids {int(ids.min())}–{int(ids.max())})")
    i = int(np.flatnonzero(ids == game_id)[0])
    scenario = {k: np.asarray(v)[i:i + 1] for k, v in table.items()}
    policy = load_policy(root / POLICY, "ddpg_full", "full")
    with recording(policy.actor, ACTIVATION_LAYERS, ACTIVATION_DIM) as rec:
        result = play_games(policy, scenario, game, record_steps=True, observer=rec)
        acts_table = rec.table(activation_schema("play", ACTIVATION_DIM))
    steps = result.steps[0]
    outcome = str(result.games["outcome"].iloc[0])
    acts = acts_table["activations"].combine_chunks().values.to_numpy(zero_copy_only=False).reshape(
        -1, ACTIVATION_DIM).astype(np.float32)
    inputs = actor_inputs(observation_from_steps({c: steps[c] for c in OBSERVATION_COLUMNS}),
                          manifest["obs_transform"])[:-1]
    dist = cumulative_distance(steps["pursuer_x"].astype(float), steps["pursuer_y"].astype(float))
    p0 = float(models["start_now"].calibrated(np.r_[inputs[0], 0.0][None])[0])
    sup = manifest["supervisor_threshold"]
    supervisor = ("pursue" if sup is None or p0 >= sup else
                  f"wait, re-evaluate at {manifest['waits'][1]} s" if len(manifest["waits"]) > 1 else "decline")
    checks = [int(t) for t in manifest["check_times"]]
    labels = {int(k): v for k, v in manifest["strategy_labels"].items()}
    out, p, source, strategy, aborted = [], p0, "before the game", None, False
    window, signed = int(manifest["commitment_window"]), manifest["signed_channels"]
    for t in range(len(inputs)):
        if t in checks:
            x = prefix_features(inputs, dist[t], t)[None]
            p = float(models[f"in_game_{t}"].calibrated(x)[0])
            source = f"at {t} s"
            strategy = labels.get(int(models[f"strategy_{t}"].predict(x)[0]), "?")
            th = manifest["abort_threshold"]
            aborted = aborted or (th is not None and p < th)
        w = acts[max(0, t + 1 - window): t + 1]
        com = volatility_curve(w, len(w), signed).commitment
        out.append(Overlay(t, p, source, strategy, com, len(w), supervisor, aborted, t in checks))
    return steps, out, outcome, game


def readout(game_id: int, root: Path = Path(".")) -> dict:
    """The competency readout of a test game as plain data: before the game, at each check time, at the end."""
    _, ov, outcome, _ = overlays(game_id, root)
    first = ov[0]
    checks = [{"t": o.step, "p_capture": o.p_capture, "strategy": o.strategy, "abort": o.abort,
               "commitment": o.commitment} for o in ov if o.at_check]
    return {"game_id": int(game_id), "outcome": outcome, "steps": len(ov), "p_capture_before": first.p_capture,
            "supervisor": first.supervisor, "checks": checks, "aborted": bool(ov[-1].abort),
            "artifacts": artifact_hashes(root)}


def gif_bytes(game_id: int, root: Path = Path("."), every: int = 10, fps: int = 8) -> bytes:
    """The game's GIF with the overlay, as bytes."""
    buf = io.BytesIO()
    _save_gif(gif_frames(game_id, root, every), buf, fps)
    return buf.getvalue()


def render_gif(game_id: int, out_path: Path, root: Path = Path("."), every: int = 5, fps: int = 8) -> int:
    """Write the game's GIF with the overlay (atomically); returns the number of frames."""
    frames = gif_frames(game_id, root, every)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with artifacts.atomic_path(out_path, suffix=".gif") as tmp:
        _save_gif(frames, tmp, fps)
    return len(frames)


def _save_gif(frames: list, fp, fps: int) -> None:
    frames[0].save(fp, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)


def gif_frames(game_id: int, root: Path = Path("."), every: int = 5, size_px: int = 520) -> list:
    """The game drawn every ``every`` steps (and at its end) with the overlay, as PIL images."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from stages.simulate.render import draw_game, figure_to_rgb

    steps, ov, outcome, game = overlays(game_id, root)
    n = len(ov)
    frames = []
    for t in sorted(set(range(0, n, every)) | {n - 1}):
        track = {k: steps[k][: t + 1] for k in ("pursuer_x", "pursuer_y", "target_x", "target_y", "est_x", "est_y")}
        track["cov"] = np.asarray(steps["cov"][: t + 1])
        fig, ax = plt.subplots(figsize=(size_px / 100, size_px / 100), dpi=100)
        o = ov[t]
        end = f" · {outcome}" if t == n - 1 else ""
        draw_game(ax, track, game, title=f"test game {game_id} · t = {t * game.dt:.0f} s{end}")
        text = (f"P(capture) {o.p_capture:.2f} ({o.p_source})\n"
                f"strategy: {o.strategy or '—'}\n"
                f"commitment (last {o.window} steps): {o.commitment:.0f}\n"
                f"supervisor at t = 0: {o.supervisor}\n"
                f"abort rule: {'ABORT' if o.abort else 'continue'}")
        ax.text(0.02, 0.02, text, transform=ax.transAxes, fontsize=7, va="bottom", family="monospace",
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.6"})
        frames.append(Image.fromarray(figure_to_rgb(fig)))
    return frames
