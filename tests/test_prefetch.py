"""hslam.io.prefetch: a log read on its own thread gives the same scans, in order, and its errors."""

from __future__ import annotations

import threading

import pytest

from hslam.io.prefetch import prefetched


def test_every_item_in_order_whatever_the_depth():
    for depth in (1, 3, 64):
        assert list(prefetched(iter(range(500)), depth=depth)) == list(range(500))


def test_an_error_is_raised_where_the_next_item_would_be():
    def items():
        yield 1
        yield 2
        raise ValueError("line 3: bad record")

    got = []
    with pytest.raises(ValueError, match="line 3"):
        for x in prefetched(items()):
            got.append(x)
    assert got == [1, 2]


def test_leaving_early_stops_the_thread_and_closes_the_source():
    closed = threading.Event()

    def items():
        try:
            for k in range(10_000):
                yield k
        finally:
            closed.set()

    feed = prefetched(items(), depth=4)
    assert [next(feed) for _ in range(3)] == [0, 1, 2]
    feed.close()
    assert closed.is_set()
    assert not any(t.name == "hslam-reader" for t in threading.enumerate())


def test_the_source_runs_on_another_thread():
    seen = []

    def items():
        seen.append(threading.current_thread().name)
        yield 0

    assert list(prefetched(items())) == [0]
    assert seen == ["hslam-reader"]
