"""Artifacts the service can trust: before ``caml`` loads a file it checks it against ``dvc.lock``.

Reads the ``dvc.lock`` of the checkout being served (``--root``) and the artifact on disk; writes
nothing (no DVC state database, no cache). A file output is checked by DVC's md5, a directory output
(``data/predict/obstacle_models``) by DVC's ``.dir`` hash, both computed with DVC's own builder
(``dvc_data.hashfile.build``, honouring the checkout's ``.dvcignore`` as ``dvc status`` does), so
"what ``caml`` loads" and "what ``dvc repro`` recorded" cannot drift apart. Several artifacts are
pickles (joblib, the SB3 zip): a file fetched from a shared remote or edited in place runs whatever it
holds when loaded, so a mismatch is refused before any byte of it is unpickled.

Hashes are cached per process, keyed by each file's (size, mtime, ctime, inode): a service start
hashes each artifact once (~0.2 s for the 110 MB classifier), a file changed afterwards is hashed
again on its next load. ``ctime`` is in the key because it cannot be set back by ``touch``.
"""
from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

import yaml

from stages.artifacts import ArtifactError

LOCK_FILE = "dvc.lock"
SHORT = 8                       # hex characters of a hash shown with each assessment


class UntrustedArtifactError(ArtifactError):
    """An artifact is not the one ``dvc.lock`` records (or is not recorded at all); names the file
    and what to run."""


@dataclass(frozen=True)
class LockedOutput:
    """One output of one stage, as ``dvc.lock`` records it."""

    path: str                   # relative to the checkout, POSIX separators, no trailing slash
    stage: str                  # e.g. "train_obstacles", "train_pursuit@full"
    md5: str                    # DVC's hash; a directory's ends in ".dir"
    hash_name: str              # "md5" (DVC 3) or "md5-dos2unix" (an entry written by DVC 2)


_lock = threading.Lock()
_build_lock = threading.Lock()      # one build at a time: DVC's ignore filter fills its tries lazily
_locks: dict[str, tuple[tuple, dict[str, LockedOutput]]] = {}
_hashes: dict[tuple[str, str], tuple[tuple, str, dict[str, str]]] = {}
_ignores: dict[str, object] = {}


def short(md5: str) -> str:
    """The first 8 hex characters of a DVC hash (".dir" dropped)."""
    return md5.removesuffix(".dir")[:SHORT]


def _stat_key(path: str) -> tuple:
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino


def _tree_key(path: str) -> tuple:
    """Every file under ``path`` with its stat key: a file added, removed or changed changes it."""
    out = []
    for d, dirs, files in os.walk(path):
        dirs.sort()
        out += [(os.path.relpath(os.path.join(d, f), path), *_stat_key(os.path.join(d, f))) for f in sorted(files)]
    return tuple(out)


def lock_outputs(root: Path) -> dict[str, LockedOutput]:
    """Every output ``root/dvc.lock`` records, by path; an ArtifactError names a missing or unreadable lock."""
    path = os.path.join(os.path.abspath(root), LOCK_FILE)
    try:
        key = _stat_key(path)
    except FileNotFoundError:
        raise UntrustedArtifactError(f"{path}: not found; caml loads only artifacts a pipeline run recorded "
                                     f"(run dvc repro in {os.path.abspath(root)})") from None
    with _lock:
        hit = _locks.get(path)
        if hit and hit[0] == key:
            return hit[1]
    try:
        doc = yaml.safe_load(Path(path).read_text())
        stages = doc["stages"]
        outs = {}
        for stage, entry in stages.items():
            for o in entry.get("outs", []):
                rel = str(o["path"]).replace("\\", "/").rstrip("/")
                # DVC 3 writes "hash: md5"; an entry without it is DVC 2's dos2unix md5
                outs[rel] = LockedOutput(rel, stage, str(o["md5"]),
                                         "md5" if o.get("hash") == "md5" else "md5-dos2unix")
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        raise UntrustedArtifactError(f"{path}: not a readable dvc.lock ({type(exc).__name__}: {exc})") from None
    with _lock:
        _locks[path] = (key, outs)
    return outs


def _ignore_filter(root: str):
    """DVC's own .dvcignore filter for the checkout (what ``dvc status`` leaves out of a directory)."""
    with _lock:
        if root not in _ignores:
            from dvc.ignore import DvcIgnoreFilter
            from dvc_objects.fs.local import LocalFileSystem

            _ignores[root] = DvcIgnoreFilter(LocalFileSystem(), root)
        return _ignores[root]


def dvc_hash(path: Path, hash_name: str = "md5", ignore=None) -> tuple[str, dict[str, str]]:
    """DVC's hash of a file or directory, and (a directory) each file's md5 by relative path.

    Built by ``dvc_data.hashfile.build`` as ``dvc commit`` builds an output, as a dry run into a
    throwaway in-memory object database: nothing is written to the checkout or its cache.
    """
    from dvc_data.hashfile.build import build
    from dvc_data.hashfile.db import HashFileDB
    from dvc_objects.fs import MemoryFileSystem
    from dvc_objects.fs.local import LocalFileSystem

    path = os.path.abspath(path)
    key = _tree_key(path) if os.path.isdir(path) else _stat_key(path)
    with _lock:
        hit = _hashes.get((path, hash_name))
        if hit and hit[0] == key:
            return hit[1], hit[2]
    with _build_lock:
        odb = HashFileDB(MemoryFileSystem(), "/caml-trust")
        _, _, obj = build(odb, path, LocalFileSystem(), hash_name, ignore=ignore, dry_run=True)
    files = {}
    if obj.hash_info.isdir:
        files = {"/".join(parts): hi.value for parts, _, hi in obj}
    with _lock:
        _hashes[(path, hash_name)] = (key, obj.hash_info.value, files)
    return obj.hash_info.value, files


def _output_of(outs: dict[str, LockedOutput], rel: str) -> LockedOutput | None:
    """The output that is ``rel`` or the directory output holding it (the longest such path)."""
    best = None
    for p, o in outs.items():
        if (rel == p or rel.startswith(p + "/")) and (best is None or len(p) > len(best.path)):
            best = o
    return best


def _changed_files(root: str, out: LockedOutput, files: dict[str, str]) -> list[str]:
    """Which files of a directory output differ from the ``.dir`` listing in the local DVC cache
    (empty when the cache does not hold it: the message then names the directory alone)."""
    digest = out.md5
    listing = Path(root, ".dvc", "cache", "files", "md5", digest[:2], digest[2:])
    try:
        recorded = {e["relpath"]: e["md5"] for e in json.loads(listing.read_text())}
    except (OSError, ValueError, KeyError, TypeError):
        return []
    return sorted(p for p in recorded.keys() | files.keys() if recorded.get(p) != files.get(p))


def verify(root: Path, path: Path) -> LockedOutput:
    """Check ``path`` (relative to ``root``, or under it) against ``root/dvc.lock``; the output it belongs
    to. A file inside a directory output checks the whole directory (its ``.dir`` hash).

    Raises UntrustedArtifactError, one line naming the file and what to run, when the lock is missing,
    the path is no recorded output, the file is missing, or its hash is not the recorded one.
    """
    root_s = os.path.abspath(root)
    abs_path = os.path.abspath(os.path.join(root_s, path))
    rel = os.path.relpath(abs_path, root_s).replace(os.sep, "/")
    outs = lock_outputs(Path(root_s))
    out = _output_of(outs, rel)
    if out is None:
        raise UntrustedArtifactError(f"{abs_path}: not an output recorded in {root_s}/{LOCK_FILE}; caml loads only "
                                     f"what the pipeline produced (run dvc repro)")
    target = os.path.join(root_s, out.path)
    fix = f"run `dvc checkout {out.path}` to restore the recorded one or `dvc repro {out.stage}` to rebuild it"
    if not os.path.exists(target):
        raise UntrustedArtifactError(f"{target}: not found ({fix})")
    got, files = dvc_hash(Path(target), out.hash_name, _ignore_filter(root_s))
    if got != out.md5:
        changed = _changed_files(root_s, out, files) if files else []
        which = f" (changed: {', '.join(changed[:5])}{' …' if len(changed) > 5 else ''})" if changed else ""
        raise UntrustedArtifactError(f"{target}: {out.hash_name} {got} is not the {out.md5} that {LOCK_FILE} records "
                                     f"for stage {out.stage}{which}; refusing to load it: {fix}")
    return out


def verify_all(root: Path, named: dict[str, Path]) -> dict[str, str]:
    """Verify each named artifact (all of them, before the caller loads any); their short hashes by name."""
    return {name: short(verify(root, path).md5) for name, path in named.items()}
