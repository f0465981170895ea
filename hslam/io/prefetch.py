"""Read a log on its own thread, a few scans ahead of the one that uses them.

Decoding a scan (rosbags, the CARMEN parser) is Python, and most of what SLAM does with it runs in
kernels that release the GIL, so reading the next scans while the last one is matched costs little
wall time. The scans arrive in the reader's order, each once, so the run is the same as when read
inline; an error the reader raises is raised where the next scan would have been taken.
"""

from __future__ import annotations

import queue
import threading
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")

_ITEM, _END, _ERROR = 0, 1, 2


def prefetched(items: Iterable[T], depth: int = 64) -> Iterator[T]:
    """``items``, produced by a thread that keeps up to ``depth`` of them ready. Leaving the loop early
    (or an error in it) stops the thread and closes ``items`` there."""
    if depth < 1:
        raise ValueError(f"depth must be at least 1, got {depth}")
    box: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                box.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        it = iter(items)
        try:
            for item in it:
                if not put((_ITEM, item)):
                    return
            put((_END, None))
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, raised there
            put((_ERROR, e))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    thread = threading.Thread(target=produce, name="hslam-reader", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = box.get()
            if kind == _ITEM:
                yield value
            elif kind == _END:
                return
            else:
                raise value
    finally:
        stop.set()
        thread.join()
