"""``caml``: assess frames from the command line, or serve the assessment and the Competency UI.

    caml assess IMAGE|DIR|frames.parquet ...     one JSON line per frame on stdout
    caml serve [--host 127.0.0.1] [--port 8000]  the service and the UI (http://127.0.0.1:8000/); off
                                                 loopback only with an API token (CAML_API_TOKEN or
                                                 CAML_API_TOKEN_FILE / --token-file)
    caml play GAME_ID [--out game.gif]           a pursuit test game with its live competency overlay
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE, EXIT_ARTIFACTS = 0, 1, 2, 3
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

FIELDS = """\
output, one JSON object per line and frame:
  source                 the file, or frames.parquet#frame_id
  frame_id               the frame id (parquet input), else null
  p_blocked, ml_decision the classifier's p(blocked) and its decision (blocked if p ≥ 0.5, else free)
  expected_accuracy      the performance predictor's calibrated P(the classifier is right on this frame)
  suitable               expected_accuracy ≥ the analyzer's threshold
  competency_score       the performance predictor's score before calibration: rank frames by it
                         (failure prediction), read expected_accuracy as the probability
  strategy, strategy_label, strategy_probability
                         the predicted strategy (a cluster of the classifier's activations), its
                         name and the predictor's probability
  familiar, similar_count, historical_accuracy, similar_strategies, min_kl, kth_kl
                         the memory bank's answer: how many stored experiences are similar (KL
                         below the threshold), the classifier's accuracy on them, their strategies
                         (name → count), the smallest and the k-th smallest KL
  performance_conditions, strategy_conditions
                         the features that drive each prediction most (|SHAP|): feature, name
                         (the interpreter's labels), expression (high / low / typical at ±2σ),
                         value, shap (log-odds) and effect (raises / lowers)
  performance_shap, strategy_shap
                         every feature's SHAP value, in the predictors' feature order
  statements             the assessment in plain language
  decision, reasons      the analyzer: "continue normal operation" or "manual override
                         recommended", and why (unfamiliar, low expected performance, wrong
                         on ingested experiences like it)
  ingested_similar, ingested_accuracy
                         the similar experiences among those a user ingested (--store) and
                         the classifier's accuracy on them: at least
                         predict.obstacles.analyzer.ingested_min_similar of them whose accuracy
                         is below min_expected_accuracy (at ingested_confidence) override
  topics                 the frame's topic distribution
  timings_ms             per frame: classifier, encoder, similarity, familiarity, assessment
                         (predictors, SHAP, statements, analyzer) and total; a batch's times are
                         shared equally among its frames
  batch_size             the frames assessed together with this one (itself included)
  artifacts              the short (8 hex) DVC hashes of the artifacts that made the assessment, each
                         checked against the root's dvc.lock before it was loaded: classifier,
                         encoder, novelty_model, competency_model (the obstacle_models/ directory),
                         memory_bank
  truth                  parquet input: world, property, fault, fault_mode, blocked
  familiarity            the familiarity score (higher = more familiar; stages.encode.novelty): the
                         frame is familiar when it is ≥ thresholds.min_familiarity and it has similar
                         stored experiences
  window                 the stream's verdict over its last N frames (a directory is one stream in
                         file-name order, a parquet file one stream per path; partial while fewer
                         than N frames): their familiarities aggregated as encode_obstacles chose
                         (aggregate "mean", or "ks": log p of a KS test against the calibrate
                         frames), score, threshold and "familiar environment" or "unfamiliar
                         environment"
  thresholds             the analyzer's min_similar, min_familiarity and min_expected_accuracy
  error                  instead of the above when a frame cannot be assessed (exit code 1)

exit codes: 0 every frame assessed; 1 some frames could not be (their lines carry "error");
2 bad arguments or a path that does not exist; 3 the pipeline's artifacts are missing, incompatible
or not the ones dvc.lock records (the message says whether to run dvc repro or dvc checkout).
"""


def _inputs(paths: list[str]) -> list[tuple[str, Path, str]]:
    """(kind, path, stream) per input: a directory's images are one stream, in file-name order; the
    images named on the command line one more, in their order."""
    out = []
    for p in map(Path, paths):
        if not p.exists():
            raise FileNotFoundError(f"{p}: no such file or directory")
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise FileNotFoundError(f"{p}: no .png or .jpg images in this directory")
            out += [("image", f, str(p)) for f in files]
        elif p.suffix.lower() == ".parquet":
            out.append(("parquet", p, str(p)))
        else:
            out.append(("image", p, "<arguments>"))
    return out


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False, default=float) + "\n")


def cmd_assess(args) -> int:
    import numpy as np

    from stages import artifacts
    from stages.encode.encoder import EncoderFileError
    from stages.online.assessor import ImageError, OnlineAssessor, decode_image, frames_from_parquet

    try:
        inputs = _inputs(args.paths)
    except FileNotFoundError as exc:
        print(f"caml assess: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        assessor = OnlineAssessor(Path(args.root), Path(args.store) if args.store else None)
    except (artifacts.ArtifactError, EncoderFileError, FileNotFoundError) as exc:
        print(f"caml assess: {exc}", file=sys.stderr)
        return EXIT_ARTIFACTS
    failed = 0
    streams: dict = {}

    def windowed(stream, a: dict) -> dict:
        if stream not in streams:
            streams[stream] = assessor.stream_window()
        return {**a, "window": streams[stream].update(a["familiarity"])}

    for kind, path, stream in inputs:
        if kind == "image":
            try:
                arr = decode_image(path.read_bytes(), assessor.image_size)
                _emit({"source": str(path), **windowed(stream, assessor.assess_images(arr[None])[0])})
            except (ImageError, OSError) as exc:
                failed += 1
                _emit({"source": str(path), "error": str(exc)})
            continue
        try:
            ids, pngs, truth = frames_from_parquet(path)
        except Exception as exc:  # a malformed parquet: say so and go on with the next input
            failed += 1
            _emit({"source": str(path), "error": f"not an obstacle-frames Parquet file ({exc})"})
            continue
        for lo in range(0, len(ids), args.batch):
            good, images = [], []
            for i in range(lo, min(lo + args.batch, len(ids))):
                try:
                    images.append(decode_image(pngs[i], assessor.image_size))
                    good.append(i)
                except ImageError as exc:
                    failed += 1
                    _emit({"source": f"{path}#{ids[i]}", "frame_id": ids[i], "error": str(exc)})
            if not good:
                continue
            for i, a in zip(good, assessor.assess_images(np.stack(images), [ids[i] for i in good])):
                key = (str(path), truth[i].get("world"), truth[i].get("path"))
                _emit({"source": f"{path}#{ids[i]}", **windowed(key, a), "truth": truth[i]})
    return EXIT_SOME_FAILED if failed else EXIT_OK


def cmd_serve(args) -> int:
    from stages.online import auth

    if args.token_file:     # the workers read the file themselves: the token never enters argv or the env
        os.environ[auth.TOKEN_FILE_ENV] = str(Path(args.token_file).resolve())
    try:
        auth.check_bind(args.host, auth.load_token())
    except auth.TokenError as exc:
        print(f"caml serve: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from stages import artifacts
    from stages.online import trust
    from stages.online.assessor import ARTIFACTS

    try:    # one line before uvicorn starts, not a worker's traceback (the workers check again, cached)
        trust.verify_all(Path(args.root), ARTIFACTS)
    except artifacts.ArtifactError as exc:
        print(f"caml serve: {exc}", file=sys.stderr)
        return EXIT_ARTIFACTS
    os.environ["CAML_ROOT"] = str(Path(args.root).resolve())
    os.environ["CAML_MAX_BATCH"], os.environ["CAML_MAX_WAIT_MS"] = str(args.max_batch), str(args.max_wait_ms)
    if args.synthetic_bank is not None:
        os.environ["CAML_SYNTHETIC_BANK"] = str(args.synthetic_bank)
    if args.store:
        os.environ["CAML_STORE"] = str(Path(args.store).resolve())
    from stages.online.listen import serve_workers

    try:
        serve_workers("stages.online.service:app_from_env", args.host, args.port, args.workers,
                      factory=True, log_level="warning")
    except OSError as exc:
        print(f"caml serve: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def cmd_play(args) -> int:
    from stages import artifacts
    from stages.online.pursuit_play import artifact_hashes, render_gif

    out = Path(args.out or f"pursuit_game_{args.game_id}.gif")
    try:
        n = render_gif(args.game_id, out, Path(args.root), every=args.every, fps=args.fps)
        hashes = artifact_hashes(Path(args.root))
    except artifacts.ArtifactError as exc:
        print(f"caml play: {exc}", file=sys.stderr)
        return EXIT_ARTIFACTS
    except ValueError as exc:
        print(f"caml play: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{out}: {n} frames (artifacts {json.dumps(hashes)})")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="caml", description="Competency-aware assessment of the obstacle classifier "
                                                          "and the pursuit agent.")
    sub = ap.add_subparsers(dest="command", required=True)
    a = sub.add_parser("assess", help="assess frames; one JSON line per frame",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=FIELDS)
    a.add_argument("paths", nargs="+", help="PNG/JPEG images, directories of them, or obstacle-frames .parquet files")
    a.add_argument("--root", default=".", help="the pipeline checkout whose data/ holds the artifacts (default .)")
    a.add_argument("--store", default=None, help="the Element Ingester's SQLite store (default data/online/ingested.sqlite)")
    a.add_argument("--batch", type=int, default=256, help="frames per batch for parquet input (default 256)")
    a.set_defaults(func=cmd_assess)
    s = sub.add_parser("serve", help="serve POST /assess, the Element Ingester and the Competency UI")
    s.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: loopback only)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--workers", type=int, default=1, help="worker processes, each with its own loaded artifacts")
    s.add_argument("--root", default=".")
    s.add_argument("--store", default=None)
    s.add_argument("--max-batch", type=int, default=16,
                   help="concurrent POST /assess requests assessed together, at most (default 16; 1: one at a time)")
    s.add_argument("--max-wait-ms", type=float, default=2.0,
                   help="how long a request waits for others to join its batch, at most (default 2 ms)")
    s.add_argument("--synthetic-bank", type=int, default=None, metavar="N",
                   help="load tests only: the stage's memory bank replaced by N stored experiences drawn from "
                        "it with jitter (answers are then not the pipeline's)")
    s.add_argument("--token-file", default=None, metavar="PATH",
                   help="a file holding the API token for the write endpoints (or set CAML_API_TOKEN / "
                        "CAML_API_TOKEN_FILE); required off loopback. The token itself is never an option.")
    s.set_defaults(func=cmd_serve)
    g = sub.add_parser("play", help="render a pursuit test game (GIF) with its live competency overlay")
    g.add_argument("game_id", type=int, help="a test game id (data/simulate/pursuit_test.parquet)")
    g.add_argument("--out", default=None, help="the GIF to write (default pursuit_game_<id>.gif)")
    g.add_argument("--every", type=int, default=5, help="a frame every this many steps (default 5)")
    g.add_argument("--fps", type=int, default=8, help="frames per second (default 8)")
    g.add_argument("--root", default=".")
    g.set_defaults(func=cmd_play)
    args = ap.parse_args(argv)
    if getattr(args, "every", 1) < 1 or getattr(args, "fps", 1) < 1:
        ap.error("--every and --fps must be ≥ 1")
    if getattr(args, "batch", 1) < 1 or getattr(args, "max_batch", 1) < 1 or (getattr(args, "synthetic_bank", 1) or 1) < 1:
        ap.error("--batch, --max-batch and --synthetic-bank must be ≥ 1")
    if getattr(args, "max_wait_ms", 0.0) < 0:
        ap.error("--max-wait-ms must be ≥ 0")
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
