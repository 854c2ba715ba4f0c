"""Crash safety and determinism: ``dvc repro predict_obstacles`` SIGKILLed over and over, then
resumed, ends exactly where an uninterrupted run ends.

Every stage of the chain runs afresh in the copy (killed, resumed or restored from the copy's own
run-cache), so the final check is also the determinism check: two runs of the same code on the same
params lock the same hash for every output (the clusterer: by its fitted state, see below).

The run is a fresh copy of the reference run's repo (the ``tiny_obstacle_repo`` fixture): its first
commit (what ``copy_repo`` took from the worktree) and its tiny ``params.yaml``, so both runs have the
same code even if the worktree changes during the session. ``dvc repro`` runs in its own process
group; the whole group (dvc, the stage's shell and python) gets SIGKILL at seeded moments, and
``dvc repro`` is started again, which resumes where ``dvc.lock`` says. Per stage of the chain:

- one at a seeded 0.25 s to 80 % of the stage's duration in the reference run after "Running
  stage" (python importing, or computing),
- one 0-50 ms after a new temp file appears in the stage's output folders (mid-write),
- one 0-0.4 s after the stage's command has exited (DVC hashing the outputs, caching them),
- one 0-0.1 s after DVC prints "Updating lock file" (writing dvc.lock and .dvc/tmp/rwlock),
- and three kills during dvc's own start-up (checking the upstream stages), on runs 1, 9 and 17.
A kill whose moment never comes (the stage finished first) is not made; the report says so.

After each kill, checked (``check_after_kill``):

- every output of the chain (data, metrics, plots, dvclive) present is complete: byte-identical to
  the reference run's (the chain is deterministic: the final check), or still the copy's initial
  git-tracked version of a metric/plot; Parquet outputs open with pyarrow (metadata, CAML schema
  tag, all rows). A stage whose dvc.lock entry is written has every output, complete. Exempt:
  dvclive's per-epoch logs of an unfinished train stage (they grow by design), and the clusterer
  joblib, which is not byte-identical between two clean runs (the pickled UMAP holds numba
  dispatchers, each with a random uuid4): for it, "complete" is "joblib loads it and its fitted
  state (every array and value, numba functions by name) equals the reference run's";
- every object in ``.dvc/cache`` hashes to its name (DVC writes them as temp + rename);
- leftovers: no file in data/<chain stage>/ but outputs, ``*_timings.json`` and ``.gitignore``.
  A SIGKILL skips every ``finally``, so a writer killed mid-write leaves its temp file
  (``atomic_path``'s ``.<name>.<8 chars><suffix>.tmp``, the gallery's ``.obstacle_gallery.tmp/``)
  beside the target, never at it. Such temps must be of a known target, at most one per target
  (the next write of the target removes it), and none may be left once the run completes.
  DVC's own temps (``<name>.<22 chars>.tmp`` from its checkout copy, ``.<22 chars>.tmp`` in the
  cache) are listed;
- locks: ``.dvc/tmp/lock`` is an fcntl lock (zc.lockfile), released by the kernel with the killed
  process; the file stays and blocks nothing. ``.dvc/tmp/rwlock`` keeps the killed dvc's pid; the
  next dvc sees that the pid is gone, warns "had been killed. Auto removed it from the lock file"
  and goes on.
- DVC itself (not the stages) rewrites ``.dvc/tmp/rwlock`` and ``dvc.lock`` in place (open "w",
  then dump; about 0.1 s for this dvc.lock), so a kill in that window leaves them empty or partial.
  An empty rwlock makes every later dvc command fail ("Unable to read RWLock-file ... JSON
  structure is corrupted", treeverse/dvc#7615): the user removes ``.dvc/tmp/rwlock``, as done here
  (``user_fix``). A cut dvc.lock that no longer parses, or whose last entry is cut ("'./dvc.lock'
  validation failed"): ``git checkout dvc.lock``. A dvc.lock cut between entries silently loses the
  entries after the cut; the next run restores those stages from the run-cache (or reruns them).
  All are reported; any other failed run fails the test.

Finally the last ``dvc repro`` completes: ``dvc status`` is clean, every output re-hashed from the
workspace (files: md5; directories: DVC's .dir hash of the listing) equals dvc.lock, and dvc.lock's
output md5s equal the reference run's (the clusterer: its fitted state). ``pytest -s`` shows the
kills per stage.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import random
import re
import shutil
import signal
import subprocess
import tarfile
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest
import yaml

from tests.integration.test_pipeline import DVC, _env, git_commit, run, status

pytestmark = pytest.mark.slow

SEED = 20251214
LAUNCH_KILL_ATTEMPTS = {0, 8, 16}      # kill dvc during its start-up on these attempts
ATTEMPT_TIMEOUT_S = 600                # one `dvc repro` (the last one runs what is left of the chain)
KILL_PHASE_TIMEOUT_S = 900             # all attempts together (about 3-4 min on 2 busy cores)
MAX_ATTEMPTS = 60                      # the kills, the runs that fail at once (user_fix), the last
POLL_S = 0.02
STAGE_LINE = re.compile(r"Running stage '([^']+)'|Stage '([^']+)' is cached")
STAGE_TEMP = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}(\.[A-Za-z0-9]+)?\.tmp$")   # atomic_path (mkstemp)
DVC_TEMP = re.compile(r"^(?P<target>.*)\.[A-Za-z0-9_-]{22}\.tmp$")                 # dvc_objects tmp_fname
CACHE = Path(".dvc/cache/files/md5")
MID_KILL_CAP_S = 12.0
# outputs whose bytes differ between two clean runs: compared by their loaded fitted state
NOT_BYTE_STABLE = {"data/cluster/obstacle_clusterer.joblib"}


CHAIN = ("simulate_obstacles", "train_obstacles", "record_obstacles", "encode_obstacles", "cluster_obstacles",
         "predict_obstacles")


def locked_outs(root) -> dict[str, str]:
    """``stage:path`` → md5 of every output of the chain in ``root``'s dvc.lock."""
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    return {f"{stage}:{o['path']}": o["md5"] for stage in CHAIN for o in lock[stage]["outs"]}


# -- reference and copy -------------------------------------------------------------------------
def md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def is_temp(name: str) -> bool:
    return ".tmp" in name


def files_under(path: Path) -> list[Path]:
    """Files of an output (itself, or those in the directory), temp directories not entered."""
    if path.is_file():
        return [path]
    out = []
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = [d for d in dirnames if not is_temp(d)]
        out += [Path(dirpath) / f for f in filenames]
    return out


def dir_hash(path: Path) -> str:
    """DVC's hash of a directory: md5 of the JSON listing of its files' md5s, sorted by relpath."""
    entries = sorted(({"md5": md5(f), "relpath": f.relative_to(path).as_posix()} for f in files_under(path)),
                     key=lambda e: e["relpath"])
    return hashlib.md5(json.dumps(entries, sort_keys=True).encode()).hexdigest() + ".dir"


@dataclass
class Reference:
    """The uninterrupted run: each chain stage's outputs, every output file's md5, and how long each
    stage took (from the mtimes of its outputs, which DVC rewrites when it caches them)."""

    outs: dict[str, list[str]]
    files: dict[str, str]
    dirs: set[str]
    seconds: dict[str, float]

    @classmethod
    def of(cls, root: Path) -> "Reference":
        lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
        outs = {s: [o["path"] for o in lock[s]["outs"]] for s in CHAIN}
        files, dirs, seconds = {}, set(), {}
        last = (root / "params.yaml").stat().st_mtime + 1.5            # dvc start-up before stage 1
        for s in CHAIN:
            ends = []
            for p in outs[s]:
                if (root / p).is_dir():
                    dirs.add(p)
                for f in files_under(root / p):
                    files[f.relative_to(root).as_posix()] = md5(f)
                    ends.append(f.stat().st_mtime)
            seconds[s] = min(max(max(ends) - last, 2.0), 60.0)
            last = max(ends)
        return cls(outs, files, dirs, seconds)


def copy_of(reference: Path, dst: Path) -> Path:
    """The reference run's starting point in a fresh git repo: its first commit (the files copy_repo
    took from the worktree, with dvc.lock and .dvc/config; no cache, no tmp) and its params.yaml."""
    dst.mkdir(parents=True)
    tree = subprocess.run(["git", "archive", "HEAD"], cwd=reference, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tree)) as tar:
        tar.extractall(dst, filter="tar")
    shutil.copy2(reference / "params.yaml", dst / "params.yaml")
    assert not (dst / "data/simulate/obstacle_frames.parquet").exists() and not (dst / ".dvc/cache").exists()
    run(dst, "git", "init", "-q")
    git_commit(dst, "the reference run's starting point")
    return dst


def fitted_state(obj, depth: int = 0, seen: set | None = None):
    """A comparable form of a loaded model: arrays by dtype, shape and bytes, objects by their
    attributes, numba-compiled functions by name (their pickles carry a random uuid4)."""
    import numpy as np

    seen = set() if seen is None else seen
    if isinstance(obj, (str, bytes, int, float, bool, type(None))):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:                       # its bytes are pointers
            return ("ndarray", obj.shape, [fitted_state(v, depth + 1, seen) for v in obj.ravel().tolist()])
        return ("ndarray", str(obj.dtype), obj.shape, obj.tobytes())
    if isinstance(obj, np.generic):
        return obj.item()
    if type(obj).__module__.split(".")[0] == "numba":
        return ("numba", getattr(getattr(obj, "py_func", None), "__qualname__", type(obj).__name__))
    if id(obj) in seen or depth > 12:
        return ("...", type(obj).__qualname__)
    seen.add(id(obj))
    if isinstance(obj, dict):
        return {str(k): fitted_state(v, depth + 1, seen) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else obj
        return [fitted_state(v, depth + 1, seen) for v in items]
    if callable(obj) and not hasattr(obj, "__dict__"):
        return ("callable", getattr(obj, "__qualname__", type(obj).__qualname__))
    if hasattr(obj, "__dict__"):
        return (type(obj).__qualname__, fitted_state(vars(obj), depth + 1, seen))
    return ("object", type(obj).__qualname__, re.sub(r" at 0x[0-9a-fA-F]+", "", repr(obj))[:200])


def same_model(path: Path, ref_path: Path) -> bool:
    import joblib

    return fitted_state(joblib.load(path)) == fitted_state(joblib.load(ref_path))


# -- one dvc repro, killed or not ---------------------------------------------------------------
@dataclass
class Kill:
    attempt: int
    stage: str                 # the stage dvc last started, or "(dvc start-up)"
    trigger: str               # what the delay counted from
    delay: float
    phase: str                 # what was going on: before/during/after the stage's command
    lock_written: bool = False  # the killed stage's dvc.lock entry was already written
    then: str = ""             # what the next dvc repro did with the stage


@dataclass
class Attempt:
    number: int
    lines: list[tuple[float, str]] = field(default_factory=list)
    kill: Kill | None = None
    returncode: int | None = None
    seconds: float = 0.0
    missed: list[tuple[str, str]] = field(default_factory=list)    # (stage, trigger) not reached

    @property
    def text(self) -> str:
        return "".join(line for _, line in self.lines)


def stage_cmd_alive(proc: subprocess.Popen) -> bool:
    """The stage's ``python -m stages...`` (under dvc, maybe under its shell) is running."""
    try:
        kids = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return False
    for kid in kids:
        try:
            if kid.status() != psutil.STATUS_ZOMBIE and any("stages." in a for a in kid.cmdline()):
                return True
        except psutil.Error:
            continue
    return False


def temps_in(folders: list[Path]) -> set[str]:
    names = set()
    for folder in folders:
        try:
            names |= {f"{folder}/{e.name}" for e in os.scandir(folder) if is_temp(e.name)}
        except FileNotFoundError:
            continue
    return names


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the whole group and wait until none of it runs (zombies reaped by init don't count)."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        alive = []
        for p in psutil.process_iter():
            try:
                if os.getpgid(p.pid) == proc.pid and p.status() != psutil.STATUS_ZOMBIE:
                    alive.append(p.pid)
            except (OSError, psutil.Error):
                continue
        if not alive:
            return
        time.sleep(0.05)
    pytest.fail(f"processes of the killed group {proc.pid} still run: {alive}")


def run_attempt(root: Path, number: int, plan: dict[str, list[tuple[str, float]]],
                watch: dict[str, list[Path]], launch_kill: float | None) -> Attempt:
    """``dvc repro predict_obstacles`` until the next planned kill fires (then SIGKILL) or it exits.
    ``plan[stage]``: pending (trigger, delay) kills, in order; trigger "start" (dvc printed that it
    runs the stage), "write" (a new temp file appeared in ``watch[stage]``) or "cmd_exit" (the stage's
    command exited). A "start"/"write" kill still pending when the command exits is dropped."""
    env = _env(root)
    env["PYTHONUNBUFFERED"] = "1"          # "Running stage" reaches us when dvc prints it
    att = Attempt(number)
    t0 = time.monotonic()
    proc = subprocess.Popen([str(DVC), "repro", "predict_obstacles"], cwd=root, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def read() -> None:
        for line in proc.stdout:
            att.lines.append((time.monotonic(), line))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    seen, stage, started, cmd_seen, cmd_exit, old_temps, wrote, locking = 0, None, t0, False, None, set(), None, None
    while proc.poll() is None:
        now = time.monotonic()
        if now - t0 > ATTEMPT_TIMEOUT_S:
            kill_group(proc)
            pytest.fail(f"dvc repro ran past {ATTEMPT_TIMEOUT_S} s:\n{att.text[-6000:]}")
        for t, line in att.lines[seen:]:
            seen += 1
            m = STAGE_LINE.search(line)
            if m:
                stage, started = m.group(1) or m.group(2), t
                cmd_seen, cmd_exit, wrote, locking = False, None, None, None
                old_temps = temps_in(watch.get(stage, []))
            elif "Updating lock file" in line and stage:
                locking = t
        alive = stage_cmd_alive(proc)
        if alive:
            cmd_seen = True
        elif cmd_seen and cmd_exit is None:
            cmd_exit = now
        pending = plan.get(stage) or []
        if pending and pending[0][0] == "write" and wrote is None and alive:
            if temps_in(watch[stage]) - old_temps:
                wrote = now
        while pending and cmd_exit is not None and pending[0][0] not in ("cmd_exit", "lock"):
            att.missed.append((stage, pending.pop(0)[0]))
        phase = ("during the stage's command" if alive else "after its command (dvc commit)" if cmd_seen
                 else "before its command" if stage else "dvc start-up")
        fire = None
        if launch_kill is not None and now - t0 >= launch_kill:
            fire = ("dvc start", launch_kill)
        elif pending:
            trigger, delay = pending[0]
            since = {"start": started, "write": wrote, "cmd_exit": cmd_exit, "lock": locking}[trigger]
            if since is not None and now - since >= delay:
                fire = pending.pop(0)
        if fire:
            kill_group(proc)
            att.kill = Kill(number, stage or "(dvc start-up)", fire[0], fire[1], phase)
            break
        time.sleep(POLL_S)
    att.returncode = proc.wait()
    att.seconds = time.monotonic() - t0
    reader.join(timeout=30)
    return att


# -- the checks ---------------------------------------------------------------------------------
def lock_stages(root: Path) -> dict:
    text = (root / "dvc.lock").read_text()
    lock = yaml.safe_load(text)           # a half-written dvc.lock would raise here
    return (lock or {}).get("stages", {})


def dir_hash_ref(ref: Reference, out: str) -> str:
    entries = sorted(({"md5": m, "relpath": f[len(out) + 1:]} for f, m in ref.files.items()
                      if f.startswith(out + "/")), key=lambda e: e["relpath"])
    return hashlib.md5(json.dumps(entries, sort_keys=True).encode()).hexdigest() + ".dir"


def completed(root: Path, ref: Reference) -> set[str]:
    """Chain stages whose dvc.lock entry is the reference run's, written by this run."""
    try:
        lock = lock_stages(root)
    except Exception:                     # noqa: BLE001 - a partial dvc.lock (see user_fix): nothing locked
        return set()
    done = set()
    for s in CHAIN:
        outs = {o.get("path"): o.get("md5") for o in (lock.get(s) or {}).get("outs") or []}
        if set(outs) != set(ref.outs[s]):
            continue
        if all(outs[p] == (dir_hash_ref(ref, p) if p in ref.dirs else ref.files[p]) or
               (p in NOT_BYTE_STABLE and (root / p).is_file() and outs[p] == md5(root / p)) for p in outs):
            done.add(s)
    return done


def complete_file(root: Path, ref_root: Path, ref: Reference, rel: str) -> bool:
    """The file is the reference run's output (for a NOT_BYTE_STABLE one: the same fitted model)."""
    if md5(root / rel) == ref.files.get(rel):
        return True
    return rel in NOT_BYTE_STABLE and same_model(root / rel, ref_root / rel)


def check_parquet(path: Path) -> None:
    pf = pq.ParquetFile(path)             # footer, schema
    assert pf.metadata.num_rows >= 0
    assert b"caml.schema" in (pf.schema_arrow.metadata or {}), f"{path}: no CAML schema tag"
    assert pf.read().num_rows == pf.metadata.num_rows


def check_cache(root: Path) -> list[str]:
    """Every cache object hashes to its name; returns DVC's temp files in the cache."""
    temps = []
    for f in (root / CACHE).rglob("*"):
        if not f.is_file():
            continue
        if is_temp(f.name):
            temps.append(f.relative_to(root).as_posix())
            continue
        name = f.parent.name + f.name.removesuffix(".dir")
        assert md5(f) == name, f"corrupt cache object {f.relative_to(root)}"
    return temps


def check_temps(root: Path, ref: Reference) -> tuple[list[str], list[str]]:
    """Temp leftovers under data/, plots/, metrics/, dvclive/: (ours, dvc's). Ours must name a known
    target in their folder, at most one per target."""
    known = defaultdict(set)               # folder -> names written there
    for rel in list(ref.files) + list(ref.dirs):
        known[str(Path(rel).parent)].add(Path(rel).name)
    for s in CHAIN:
        known[f"data/{s.split('_')[0]}"].add("obstacle_timings.json")
    ours, theirs, per_target = [], [], Counter()
    for top in ("data", "plots", "metrics", "dvclive"):
        for dirpath, dirnames, filenames in os.walk(root / top):
            rel_dir = Path(dirpath).relative_to(root).as_posix()
            for name in [d for d in dirnames if is_temp(d)] + [f for f in filenames if is_temp(f)]:
                rel = f"{rel_dir}/{name}"
                m = STAGE_TEMP.match(name) or re.match(r"^\.(?P<target>.+)\.tmp$", name)
                if name.startswith(".") and m and m.group("target") in known[rel_dir]:
                    ours.append(rel)
                    per_target[f"{rel_dir}/{m.group('target')}"] += 1
                elif (d := DVC_TEMP.match(name)) and (d.group("target") in known[rel_dir] or not d.group("target")):
                    theirs.append(rel)
                else:
                    pytest.fail(f"unknown temp file {rel}")
            dirnames[:] = [d for d in dirnames if not is_temp(d)]
    piled = {t: n for t, n in per_target.items() if n > 1}
    assert not piled, f"temps of killed writers pile up (not removed by the next write): {piled}: {ours}"
    return ours, theirs


def check_after_kill(root: Path, ref_root: Path, ref: Reference, initial: dict[str, str]) -> dict:
    done = completed(root, ref)
    for s in CHAIN:
        for out in ref.outs[s]:
            path = root / out
            if s in done:
                got = sorted(f.relative_to(root).as_posix() for f in files_under(path)) if path.exists() else []
                want = sorted(f for f in ref.files if f == out or f.startswith(out + "/"))
                assert got == want and all(complete_file(root, ref_root, ref, f) for f in got), \
                    f"{s} is locked but its output {out} is not the complete one"
            elif path.exists():
                for f in files_under(path):
                    rel = f.relative_to(root).as_posix()
                    if is_temp(f.name) or (s == "train_obstacles" and rel.startswith("dvclive/")):
                        continue                  # checked by check_temps / dvclive's growing logs
                    assert complete_file(root, ref_root, ref, rel) or md5(f) == initial.get(rel), \
                        f"{rel} (stage {s}, not done) is neither the complete output nor the initial one"
            if out.endswith(".parquet") and path.exists():
                check_parquet(path)
    allowed = {Path(p).name for p in ref.files if p.startswith("data/")} | {Path(p).name for p in ref.dirs}
    for s in CHAIN:
        folder = root / "data" / s.split("_")[0]
        for entry in folder.iterdir() if folder.exists() else ():
            assert entry.name in allowed | {"obstacle_timings.json", ".gitignore"} or is_temp(entry.name), \
                f"unexpected {entry.relative_to(root)}"
    ours, theirs = check_temps(root, ref)
    cache_temps = check_cache(root)
    return {"done": done, "temps": ours, "dvc_temps": theirs + cache_temps,
            "lock_file": (root / ".dvc/tmp/lock").exists()}


def check_final(root: Path, ref_root: Path) -> None:
    assert status(root, "predict_obstacles") == {}, "dvc status not clean after the resumed run"
    lock = lock_stages(root)
    for s in CHAIN:
        for o in lock[s]["outs"]:
            path = root / o["path"]
            got = dir_hash(path) if path.is_dir() else md5(path)
            assert got == o["md5"], f"{o['path']}: workspace hash {got} != dvc.lock {o['md5']}"
    ref, ours = locked_outs(ref_root), locked_outs(root)
    assert set(ref) == set(ours) and len(ref) >= 15
    differ = sorted(k for k in ref if ref[k] != ours[k] and not (
        k.split(":", 1)[1] in NOT_BYTE_STABLE and same_model(root / k.split(":", 1)[1], ref_root / k.split(":", 1)[1])))
    assert not differ, (f"outputs that differ from the uninterrupted run: {differ} (a stage that is not "
                        "deterministic, or one that a kill left with a wrong output)")


def kill_plan(ref: Reference, rng: random.Random) -> dict[str, list[tuple[str, float]]]:
    return {s: [("start", round(rng.uniform(0.25, max(0.6, min(0.8 * ref.seconds[s], MID_KILL_CAP_S))), 2)),
                ("write", round(rng.uniform(0.0, 0.05), 3)),
                ("cmd_exit", round(rng.uniform(0.0, 0.4), 2)),
                ("lock", round(rng.uniform(0.0, 0.1), 3))] for s in CHAIN}


def lock_names(root: Path) -> set[str] | None:
    try:
        return set(lock_stages(root))
    except Exception:                     # noqa: BLE001 - any parse error: the file is partial
        return None


def user_fix(root: Path, text: str) -> str | None:
    """What a user does when ``dvc repro`` fails after a kill, for the failures DVC itself causes:
    it rewrites .dvc/tmp/rwlock and dvc.lock in place (open "w", then dump), so a kill mid-dump
    leaves them empty or partial. Safe here: no dvc of ours runs (kill_group waited for that)."""
    errors = "\n".join(line for line in text.splitlines() if line.startswith("ERROR"))
    if "Unable to read RWLock-file" in errors:          # dvc's own hint; treeverse/dvc#7615
        (root / ".dvc/tmp/rwlock").unlink()
        return "rm .dvc/tmp/rwlock (left empty/partial: 'Unable to read RWLock-file ... corrupted')"
    if "dvc.lock" in errors or "dvc.lock' validation failed" in text or lock_names(root) is None:
        why = "does not parse" if lock_names(root) is None else "an entry cut: 'validation failed'"
        run(root, "git", "checkout", "--", "dvc.lock")
        return f"git checkout dvc.lock (left partial: {why})"
    return None


def outcomes(attempts: list["Attempt"]) -> None:
    """For each kill, what the next dvc repro that reached the stage did with it."""
    for i, att in enumerate(attempts):
        k = att.kill
        if not k or k.stage not in CHAIN:
            continue
        for later in attempts[i + 1:]:
            for line, then in ((f"Stage '{k.stage}' is cached", "restored from run-cache"),
                               (f"Running stage '{k.stage}'", "reran"),
                               (f"Stage '{k.stage}' didn't change", "locked: skipped")):
                if line in later.text:
                    k.then = then
                    break
            if k.then:
                break


def watch_folders(root: Path, ref: Reference) -> dict[str, list[Path]]:
    """Where each stage's temps appear: its outputs' folders and its directory outputs."""
    return {s: sorted({root / Path(o).parent for o in ref.outs[s]} | {root / o for o in ref.outs[s] if o in ref.dirs})
            for s in CHAIN}


# -- the test -----------------------------------------------------------------------------------
def test_sigkill_anywhere_then_resume_locks_the_uninterrupted_hashes(tiny_obstacle_repo, tmp_path):
    t_start = time.monotonic()
    ref = Reference.of(tiny_obstacle_repo)
    root = copy_of(tiny_obstacle_repo, tmp_path / "repo")
    initial = {f.relative_to(root).as_posix(): md5(f)          # the git-tracked metrics and plots
               for outs in ref.outs.values() for out in outs if (root / out).exists() for f in files_under(root / out)}
    rng = random.Random(SEED)
    plan = kill_plan(ref, rng)
    watch = watch_folders(root, ref)
    attempts: list[Attempt] = []
    notes: list[str] = []
    fixes: list[str] = []
    stale_rwlock = no_lock_file = 0
    done: set[str] = set()
    deadline = time.monotonic() + KILL_PHASE_TIMEOUT_S
    for number in range(MAX_ATTEMPTS):
        assert time.monotonic() < deadline, f"the kill phase ran past {KILL_PHASE_TIMEOUT_S} s"
        for s in done:
            attempts[-1].missed += [(s, t) for t, _ in plan[s]]   # a locked stage does not run again
            plan[s] = []
        launch = round(rng.uniform(0.4, 1.2), 2) if number in LAUNCH_KILL_ATTEMPTS else None
        before = lock_names(root)
        att = run_attempt(root, number, plan, watch, launch)
        attempts.append(att)
        stale_rwlock += "had been killed. Auto removed it from the lock file" in att.text
        if att.kill is None:
            if att.returncode == 0:
                break
            fix = user_fix(root, att.text)
            assert fix, f"dvc repro (attempt {number}) failed:\n{att.text[-8000:]}"
            fixes.append(f"run {number + 1} failed at once; {fix}")
            continue
        after = lock_names(root)
        k = att.kill
        if after is None or (before and before - after):
            notes.append(f"kill {len([a for a in attempts if a.kill])} ({k.stage}, {k.trigger}+{k.delay}s) cut "
                         f"dvc.lock mid-write: " + ("unparseable" if after is None else
                                                    f"{len(before - after)} of {len(before)} entries lost"))
        state = check_after_kill(root, tiny_obstacle_repo, ref, initial)
        k.lock_written = k.stage in state["done"] - done
        done = state["done"]
        if state["temps"] or state["dvc_temps"]:
            notes.append(f"after kill {len([a for a in attempts if a.kill])} ({k.stage}, {k.trigger}, {k.phase}): "
                         f"temps left {state['temps'] + state['dvc_temps']}")
        no_lock_file += not state["lock_file"]
    else:
        pytest.fail(f"no dvc repro completed in {MAX_ATTEMPTS} attempts")
    state = check_after_kill(root, tiny_obstacle_repo, ref, initial)   # the same checks, finished run
    assert state["done"] == set(CHAIN)
    assert not state["temps"], f"temps left after the completed run: {state['temps']}"
    check_final(root, tiny_obstacle_repo)

    outcomes(attempts)
    kills = [a.kill for a in attempts if a.kill]
    by_stage = Counter(k.stage for k in kills)
    print(f"\n{len(kills)} SIGKILLs in {len(attempts)} runs of dvc repro, the last one completed; "
          f"{time.monotonic() - t_start:.0f} s (the runs {sum(a.seconds for a in attempts):.0f} s; reference "
          f"stage seconds {', '.join(f'{s} {v:.1f}' for s, v in ref.seconds.items())})")
    missed = Counter(s for a in attempts for s, _ in a.missed)
    for s in ["(dvc start-up)", *CHAIN]:
        mine = [k for k in kills if k.stage == s]
        if s == "(dvc start-up)" and not mine:
            continue
        print(f"  {s:20s} {len(mine):2d} kills: " + "; ".join(
            f"{k.trigger}+{k.delay}s {k.phase}{' (lock already written)' if k.lock_written else ''}"
            f"{' -> ' + k.then if k.then else ''}" for k in mine)
              + (f"  [{missed[s]} planned kill(s) not reached: {[t for a in attempts for x, t in a.missed if x == s]}]"
                 if missed[s] else ""))
    print(f"  .dvc/tmp/lock: left by {len(kills) - no_lock_file} of {len(kills)} kills, blocked no run (an fcntl "
          f"lock, released with the process); .dvc/tmp/rwlock: the killed dvc's pid found and removed by dvc "
          f"itself in {stale_rwlock} of {len(attempts) - 1} restarts (\"had been killed. Auto removed it\")")
    for n in fixes + notes:
        print("  " + n)
    assert len(kills) >= 20, by_stage
    assert all(by_stage[s] >= 1 for s in CHAIN), by_stage
