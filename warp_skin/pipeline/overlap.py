"""Computing and writing side by side: the one machine every run that writes frames uses
(:func:`~warp_skin.pipeline.animation.write_frames` in process, a chunk's
:func:`~warp_skin.pipeline.cluster.render_chunk` in process or on a Dask worker).

The frames are computed on the calling thread: its Deformers are made, loaded, launched and closed there,
so no two threads load or record one kernel's launches. Each computed frame is handed to a writer thread:

- :func:`write_each`: files a frame, on a pool of :data:`WRITER_THREADS` (encoding a frame takes longer
  than deforming it; Warp, blosc, file writes and hashlib release the GIL);
- :func:`write_sequence`: one file a sequence (USD, Alembic), its writer consuming the frames on one
  thread of its own.

At most :data:`MAX_FRAMES_IN_FLIGHT` computed frames wait for a writer, so memory stays a few frames
whatever the run's length. What the writes return comes back on the calling thread, in frame order.

When something goes wrong: an error while computing lets the frames before it be written, then is raised
here (a sequence's file is discarded: its writer's frames end in an error, and its atomic write removes
the temporary); an error while writing, or an interrupt, cancels the queued writes, waits only for the
writes under way (each one whole, renamed into place) and is raised here. The computing thread's frame
iterator is closed on the computing thread either way.
"""

from __future__ import annotations

import os
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["MAX_FRAMES_IN_FLIGHT", "WRITER_THREADS", "write_each", "write_sequence"]

WRITER_THREADS = min(4, max(2, (os.cpu_count() or 2) // 4))
"""Threads that write files a frame, beside the thread that computes them: a quarter of the cores, 2 to 4
(a 16-core host wrote a 1M-point PLY cache at 17.5 ms a frame on 4 against 24.7 ms on 2:
benchmarks/RESULTS.md)."""
MAX_FRAMES_IN_FLIGHT = 2 * WRITER_THREADS
"""Computed frames waiting for a writer, at most."""

T = TypeVar("T")
R = TypeVar("R")


def _closed(frames) -> None:
    if hasattr(frames, "close"):
        frames.close()


def write_each(
    frames: Iterable[T],
    write: Callable[[T], R],
    *,
    done: Callable[[T, R], None] | None = None,
    threads: int = WRITER_THREADS,
    in_flight: int | None = None,
) -> None:
    """``write(frame)`` for every frame on ``threads`` writer threads while this thread computes the next;
    ``done(frame, result)`` here, in frame order, as each write ends.

    ``in_flight``: computed frames waiting for a writer, at most (default :data:`MAX_FRAMES_IN_FLIGHT`).
    """
    limit = MAX_FRAMES_IN_FLIGHT if in_flight is None else max(1, in_flight)
    iterator = iter(frames)
    pool = ThreadPoolExecutor(max(1, threads), thread_name_prefix="warp_skin_writer")
    pending: deque = deque()

    def finish() -> None:
        frame, future = pending.popleft()
        result = future.result()
        if done is not None:
            done(frame, result)

    try:
        while True:
            try:
                frame = next(iterator)
            except StopIteration:
                break
            except Exception:  # computing failed: the frames before it are written, then it is raised
                while pending:
                    finish()
                raise
            pending.append((frame, pool.submit(write, frame)))
            while len(pending) > limit:
                finish()
        while pending:
            finish()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # queued writes cancelled, the running ones end whole
        _closed(iterator)


class _AbortedError(Exception):
    """Raised inside a sequence writer when the frames it consumes end in an error."""


_END = object()
_ABORT = object()


def write_sequence(
    frames: Iterable[T],
    consume: Callable[[Iterator[T]], R],
    *,
    handed: Callable[[T], None] | None = None,
    in_flight: int | None = None,
) -> R:
    """``consume(frames)`` on a writer thread of its own (a sequence writer: ``write_usd``,
    ``write_alembic``), fed the frames this thread computes through a bounded queue; returns what it
    returns. ``handed(frame)`` is called here as each frame is handed over."""
    limit = MAX_FRAMES_IN_FLIGHT if in_flight is None else max(1, in_flight)
    items: queue.Queue = queue.Queue(maxsize=limit)
    outcome: dict = {}
    finished = threading.Event()

    def received() -> Iterator[T]:
        while True:
            item = items.get()
            if item is _END:
                return
            if item is _ABORT:
                raise _AbortedError("the frames ended in an error")
            yield item

    def run() -> None:
        try:
            outcome["value"] = consume(received())
        except BaseException as error:  # noqa: BLE001 (raised on the computing thread)
            outcome["error"] = error
        finally:
            finished.set()

    def put(item) -> bool:
        """Hand ``item`` over; False once the writer has stopped (it raised: see ``outcome``)."""
        while not finished.is_set():
            try:
                items.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    thread = threading.Thread(target=run, name="warp_skin_sequence_writer", daemon=True)
    thread.start()
    iterator = iter(frames)
    try:
        for frame in iterator:
            if not put(frame):
                break
            if handed is not None:
                handed(frame)
        put(_END)
    except BaseException:
        put(_ABORT)
        thread.join()
        raise
    finally:
        _closed(iterator)
    thread.join()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
