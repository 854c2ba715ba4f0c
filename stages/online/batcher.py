"""A dynamic batcher: concurrent requests share one call of a batch function.

One frame at a time, a worker pays the classifier's forward pass, the encoder's set-up, the
novelty models' and SHAP's per-call overhead once per frame; a batch of 16 pays them once per
batch (``benchmarks.online``: about 2× the frames per second on one core). Requests that arrive while a
batch runs join the next batch of at most ``max_batch``; under concurrent traffic (the last batch
held more than one request) the next batch also waits up to ``max_wait_s`` for more. A lone client
never waits: its request runs at once, as with ``max_batch`` = 1 (one frame at a time).

An asyncio queue of our own rather than Ray Serve's ``@serve.batch``: the same policy (max batch
size, max wait), but inside the uvicorn worker that already holds the loaded artifacts, with no
extra processes on a 2-core machine.

The batch function runs in a thread (it is CPU-bound and releases the GIL in torch, OpenCV and
numpy), one batch at a time per batcher. If a batch raises, each of its items is retried alone,
so one bad item fails only its own request.
"""
from __future__ import annotations

import asyncio
from typing import Any, Callable, Sequence


class Batcher:
    """``await batcher.submit(item)`` → ``fn([.., item, ..])``'s answer for ``item``."""

    def __init__(self, fn: Callable[[Sequence[Any]], Sequence[Any]], max_batch: int = 16,
                 max_wait_s: float = 0.002) -> None:
        if not (isinstance(max_batch, int) and max_batch >= 1):
            raise ValueError(f"max_batch must be an int ≥ 1, got {max_batch!r}")
        if not max_wait_s >= 0.0:
            raise ValueError(f"max_wait_s must be ≥ 0, got {max_wait_s!r}")
        self.fn, self.max_batch, self.max_wait_s = fn, max_batch, float(max_wait_s)
        self.batch_sizes: list[int] = []        # every batch run, in order (the benchmark reads it)
        self._queue: asyncio.Queue | None = None
        self._task: asyncio.Task | None = None

    async def submit(self, item: Any) -> Any:
        if self._task is None or self._task.done():
            # created on first use: the queue and the task belong to the event loop that serves
            self._queue = asyncio.Queue()
            self._task = asyncio.get_running_loop().create_task(self._run())
        fut = asyncio.get_running_loop().create_future()
        await self._queue.put((item, fut))
        return await fut

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            batch = [await self._queue.get()]
            concurrent = bool(self.batch_sizes) and self.batch_sizes[-1] > 1
            deadline = loop.time() + (self.max_wait_s if concurrent else 0.0)
            while len(batch) < self.max_batch:
                try:    # whatever is already queued joins at once; then wait out the rest of max_wait
                    batch.append(self._queue.get_nowait())
                    continue
                except asyncio.QueueEmpty:
                    pass
                left = deadline - loop.time()
                if left <= 0:
                    break
                try:
                    batch.append(await asyncio.wait_for(self._queue.get(), left))
                except asyncio.TimeoutError:
                    break
            live = [(item, fut) for item, fut in batch if not fut.cancelled()]   # a client that went away
            if not live:
                continue
            self.batch_sizes.append(len(live))
            results = await loop.run_in_executor(None, self._call, [item for item, _ in live])
            for (_, fut), (ok, value) in zip(live, results):
                if fut.cancelled():
                    continue
                if ok:
                    fut.set_result(value)
                else:
                    fut.set_exception(value)

    def _call(self, items: list) -> list[tuple[bool, Any]]:
        """(ok, answer or exception) per item: the batch at once, else each alone."""
        try:
            out = list(self.fn(items))
            if len(out) != len(items):
                raise RuntimeError(f"batch function returned {len(out)} answers for {len(items)} items")
            return [(True, o) for o in out]
        except Exception as exc:  # noqa: BLE001 - isolate the failing item(s): retry one at a time
            if len(items) == 1:
                return [(False, exc)]
            return [r for item in items for r in self._call([item])]
