"""Independent training jobs — one per (variant, seed), or per lever — as Ray tasks, or in series.

Ray (https://docs.ray.io) runs a stage's inner jobs only; DVC still owns the stage graph and its
caching. Each task caps its own torch and BLAS threads (``threads``) and asks Ray for that many
CPUs, so a 2-core machine runs two 1-thread trainings at once and a cluster as many as it has
cores. A job is a pure function of its arguments (each training seeds SB3, the envs and the noise
from its own seed), so the results are the same whether the jobs ran in series, on local Ray
workers or on a cluster; they come back in the order of ``items``, whatever order they finish in.

Where the jobs run:

- ``executor="serial"``: in this process, one after another (no Ray).
- ``executor="ray"`` and no ``RAY_ADDRESS``: a local Ray instance on this machine's cores
  (``CAML_RAY_CPUS`` overrides how many it may use).
- ``executor="ray"`` with ``RAY_ADDRESS`` set (e.g. ``ray://head:10001`` or ``auto``): that cluster.
  The ``stages`` package is shipped with the job (Ray's ``py_modules``); the nodes need the pinned
  requirements (``pip install -r requirements.txt``). Start one with ``ray start --head`` on the head
  node and ``ray start --address=<head>:6379`` on the others.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Callable, Sequence, TypeVar

import torch as th
from threadpoolctl import threadpool_limits

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")
EXECUTORS = ("ray", "serial")
PACKAGE_DIR = Path(__file__).resolve().parents[1]       # the `stages` package, shipped to a cluster


def _capped(fn: Callable[..., R], threads: int, *args: Any) -> R:
    """Run ``fn(*args)`` with torch and the BLAS pools (numpy's, via threadpoolctl) at ``threads``."""
    th.set_num_threads(threads)
    with threadpool_limits(limits=threads):
        return fn(*args)


def _init_ray() -> Any:
    import ray

    if ray.is_initialized():
        return ray
    address = os.environ.get("RAY_ADDRESS")
    common = {"include_dashboard": False, "log_to_driver": True, "logging_level": logging.WARNING}
    if address:
        log.info("Ray: connecting to the cluster at %s", address)
        ray.init(address=address, runtime_env={"py_modules": [str(PACKAGE_DIR)]}, **common)
    else:
        cpus = int(os.environ.get("CAML_RAY_CPUS", os.cpu_count() or 1))
        # Local workers import `stages` from this checkout, as the driver does.
        root = str(PACKAGE_DIR.parent)
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        ray.init(num_cpus=cpus, runtime_env={"env_vars": {"PYTHONPATH": path}}, **common)
        log.info("Ray: local instance on %d CPUs", cpus)
    return ray


def run_jobs(fn: Callable[..., R], items: Sequence[T], *shared: Any, executor: str = "ray", threads: int = 1,
             on_done: Callable[[int, R], None] | None = None) -> list[R]:
    """``[fn(item, *shared) for item in items]``, each call a job with ``threads`` threads.

    ``shared`` arguments (params, scenarios) go to Ray's object store once, not once per job.
    ``on_done(i, result)`` is called as each job finishes (in finishing order). A job's exception is
    raised here, naming the job.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if executor == "serial":
        out = []
        for i, item in enumerate(items):
            out.append(_capped(fn, threads, item, *shared))
            if on_done is not None:
                on_done(i, out[-1])
        return out
    ray = _init_ray()
    refs = [ray.put(x) for x in shared]
    task = ray.remote(num_cpus=threads, max_retries=0)(_capped)
    pending = {task.remote(fn, threads, item, *refs): i for i, item in enumerate(items)}
    results: dict[int, R] = {}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(done[0])
            try:
                results[i] = ray.get(done[0])
            except Exception as exc:
                raise RuntimeError(f"job {items[i]!r} failed: {exc}") from exc
            if on_done is not None:
                on_done(i, results[i])
    finally:
        for ref in pending:                     # a failed or interrupted run leaves no job behind
            ray.cancel(ref, force=True)
    return [results[i] for i in range(len(items))]
