"""Lanes: explicit task parallelism inside one frame's work (render, registration).

The closed loop's fix worker runs one exposure at a time while the loop's own process
mostly waits for it (the estimator needs the fix before it may go on). Thread pools of the
libraries (numba's, OpenMP's, OpenCV's) split every small operation and wake their threads
for each; on two cores that cost more than it gained (docs/results/closed_loop.md). A lane
is coarser: a frame's work is cut into a few large, independent pieces (the ray cast's
interleaved blocks, the registration sweep's rotations, the sensor noise of the frame) that
run at once on ``lanes()`` threads — the caller's thread and ``lanes() - 1`` pool threads —
each piece in code that releases the GIL (numba ``nogil``, OpenCV, numpy).

A piece computes exactly what it computes serially, and results are combined in a fixed
order, so a frame is the same for any lane count. One lane (the default) runs everything on
the caller's thread with no pool at all.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable, Iterable

_lock = threading.Lock()
_lanes = 1
_pool: ThreadPoolExecutor | None = None
_local = threading.local()  # ``in_lane``: this thread is one of the pool's (work it asks for runs on it, serially)


def _mark_lane() -> None:
    _local.in_lane = True


def _serial_here() -> bool:
    """One lane, or a pool thread (whose own requests must not wait for the pool it occupies)."""
    return _lanes <= 1 or getattr(_local, "in_lane", False)


def set_lanes(n: int) -> int:
    """Use ``n`` lanes (≥ 1) from now on; returns the number set."""
    global _lanes, _pool
    n = int(n)
    if n < 1:
        raise ValueError(f"lanes must be at least 1, got {n}")
    with _lock:
        if n != _lanes and _pool is not None:
            _pool.shutdown(wait=True)
            _pool = None
        _lanes = n
    return n


def lanes() -> int:
    """The number of lanes a frame's work is cut into (1: serial)."""
    return _lanes


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_lanes - 1, thread_name_prefix="navfuse-lane", initializer=_mark_lane)
        return _pool


def submit(fn: Callable[..., Any], *args: Any) -> Future:
    """``fn(*args)`` on a pool thread (one lane, or called from a pool thread: computed now, on this
    thread); returns its future."""
    if _serial_here():
        fut: Future = Future()
        try:
            fut.set_result(fn(*args))
        except BaseException as err:  # noqa: BLE001  (re-raised by result(), as a pool's future would)
            fut.set_exception(err)
        return fut
    return _executor().submit(fn, *args)


def map_ordered(fn: Callable[[Any], Any], items: Iterable[Any]) -> list[Any]:
    """``[fn(x) for x in items]``, the items dealt to the lanes (the caller's thread takes the
    first of every ``lanes()``); results in the items' order. An exception in any item is
    raised here, after every piece has finished."""
    items = list(items)
    n = _lanes
    if _serial_here() or len(items) <= 1:
        return [fn(x) for x in items]
    n = min(n, len(items))
    parts = [items[k::n] for k in range(n)]
    futures = [_executor().submit(lambda p: [fn(x) for x in p], parts[k]) for k in range(1, n)]
    first_error = None
    try:
        mine = [fn(x) for x in parts[0]]
    except BaseException as err:  # noqa: BLE001  (the other lanes must finish before we raise)
        first_error, mine = err, []
    theirs = []
    for f in futures:
        try:
            theirs.append(f.result())
        except BaseException as err:  # noqa: BLE001
            first_error = first_error or err
            theirs.append([])
    if first_error is not None:
        raise first_error
    done = [mine, *theirs]
    return [done[i % n][i // n] for i in range(len(items))]
