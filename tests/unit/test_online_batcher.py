"""The dynamic batcher: concurrent submissions share calls of the batch function, each caller gets
its own item's answer, and one failing item fails only its own caller."""
from __future__ import annotations

import asyncio
import threading
import time

import pytest

from stages.online.batcher import Batcher


def _run(batcher: Batcher, items: list) -> list:
    async def main():
        return await asyncio.gather(*(batcher.submit(i) for i in items), return_exceptions=True)
    return asyncio.run(main())


def test_concurrent_items_share_batches_and_get_their_own_answers():
    calls = []

    def square(items):
        calls.append(list(items))
        time.sleep(0.01)          # a batch takes a while: later arrivals queue for the next one
        return [x * x for x in items]

    b = Batcher(square, max_batch=4, max_wait_s=0.005)
    out = _run(b, list(range(10)))
    assert out == [x * x for x in range(10)]
    assert sorted(x for c in calls for x in c) == list(range(10))      # each item in exactly one batch
    assert max(len(c) for c in calls) == 4 and all(len(c) <= 4 for c in calls)
    assert b.batch_sizes == [len(c) for c in calls]


def test_max_batch_one_is_one_at_a_time():
    calls = []
    b = Batcher(lambda items: calls.append(len(items)) or [x + 1 for x in items], max_batch=1)
    assert _run(b, [1, 2, 3]) == [2, 3, 4]
    assert calls == [1, 1, 1]


def test_a_lone_request_waits_at_most_max_wait():
    b = Batcher(lambda items: list(items), max_batch=16, max_wait_s=0.05)
    tic = time.perf_counter()
    assert _run(b, ["x"]) == ["x"]
    assert b.batch_sizes == [1]
    assert time.perf_counter() - tic < 5.0     # generous: it returns after max_wait, not after a full batch


def test_a_lone_client_never_waits_for_company():
    # max_wait of a minute: a request that waited for it would hit the 10 s timeout below
    b = Batcher(lambda items: [x * 2 for x in items], max_batch=16, max_wait_s=60.0)

    async def one_after_another():
        return [await asyncio.wait_for(b.submit(i), timeout=10.0) for i in range(5)]
    assert asyncio.run(one_after_another()) == [0, 2, 4, 6, 8]
    assert b.batch_sizes == [1] * 5


def test_a_failing_item_fails_only_its_caller():
    def fn(items):
        if "bad" in items:
            raise ValueError("bad item")
        return [s.upper() for s in items]

    b = Batcher(fn, max_batch=8, max_wait_s=0.01)
    out = _run(b, ["a", "bad", "c"])
    assert out[0] == "A" and out[2] == "C"
    assert isinstance(out[1], ValueError) and "bad item" in str(out[1])


def test_a_batch_function_answering_the_wrong_number_is_an_error_per_item():
    b = Batcher(lambda items: [], max_batch=4)
    out = _run(b, [1, 2])
    assert all(isinstance(o, RuntimeError) and "0 answers for 1 items" in str(o) for o in out)


def test_the_batch_function_runs_off_the_event_loop():
    loop_thread = []

    async def main():
        loop_thread.append(threading.get_ident())
        return await Batcher(lambda items: [threading.get_ident()] * len(items)).submit(0)

    assert asyncio.run(main()) != loop_thread[0]


@pytest.mark.parametrize("kw", [{"max_batch": 0}, {"max_batch": 2.5}, {"max_wait_s": -1.0}])
def test_bad_settings_are_refused_by_name(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        Batcher(lambda items: items, **kw)
