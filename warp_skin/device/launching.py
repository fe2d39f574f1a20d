"""How the device layer launches: recorded launches a thread replays, CPU point chunks on a worker pool,
and the rules that keep Warp's CPU runtime safe under them. Every feature module launches through here.

CPU launches: Warp runs one CPU launch on one thread, so the points are split into chunks that a
:class:`CpuPool` runs concurrently (Warp's CPU launches release the GIL). Warp's CPU runtime is not
thread-safe: loading a module, looking up its kernel hooks and building a kernel's argument-struct
cache mutate shared state. So a pool thread only ever replays a launch that the calling thread recorded,
of the module variant the calling thread loaded (``block_dim=1``), whose struct types the calling
thread built (:func:`ready_for_pool`). A tiled kernel (the staged one) keeps its CPU tile storage
pointer in a module-global static on x86-64 (NVIDIA/warp#1413): its CPU launches are serialized
(:data:`CPU_TILE_LOCK`). The gather kernels also store that pointer at entry but never read it, so their
concurrent stores are harmless.

A :class:`LaunchCache` is what one thread reuses across calls: recorded launches (a replayed launch
repacks only the arguments that changed, which on small meshes costs less than ``wp.launch`` packing
them all), argument views and chunk plans. It belongs to one thread and is never shared.
"""

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .. import _runtime

__all__ = [
    "CPU_TILE_LOCK",
    "MIN_POINTS_PER_CHUNK",
    "CpuPool",
    "LaunchCache",
    "default_threads",
    "launch",
    "launch_items",
    "launch_point_chunks",
    "view",
]

MIN_POINTS_PER_CHUNK = 16384
"""Below this many points a CPU chunk is not worth a thread: a launch costs microseconds, a point ~20 ns."""

CPU_TILE_LOCK = threading.Lock()
"""Held around a tiled kernel's CPU launch: its tile storage pointer is a module-global static."""

_pool_ready: set = set()
_pool_ready_lock = threading.Lock()


def default_threads() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


class LaunchCache:
    """Recorded launches, argument views and chunk plans one thread reuses; never share one between threads.

    Everything in it is a cache: a fresh one gives the same results, only slower on small meshes.

    Attributes:
        recorded: record key (the kernel and the launch's place) -> (recorded launch, its last parameters).
        views: (array identity, row, first, count) -> (array, its view), for long-lived arrays.
        chunk_plans: (point count, pose count, chunks) -> [(pose, first point, count)].
    """

    def __init__(self):
        self.recorded: dict[tuple, tuple] = {}
        self.views: dict[tuple, tuple] = {}
        self.chunk_plans: dict[tuple, list[tuple[int, int, int]]] = {}


class CpuPool:
    """Worker threads for CPU point chunks, owned by whoever made it; :meth:`close` ends them.

    Threads start on first use. A garbage-collected owner ends them too (``weakref.finalize``), so no
    thread outlives the Deformer that used it.
    """

    def __init__(self, threads: int):
        self.threads = max(1, int(threads))
        self._executor: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def executor(self) -> ThreadPoolExecutor:
        with self._lock:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=self.threads - 1, thread_name_prefix="warp_skin")
            return self._executor

    def close(self) -> None:
        """End the worker threads (waiting for running chunks); the pool starts anew if used again."""
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True)

    def close_with(self, owner) -> None:
        """End the threads when ``owner`` is garbage-collected."""
        weakref.finalize(owner, self.close)


def recorded_launch(kernel, dim, params: list, device, record_key, cache: LaunchCache, block_dim=None):
    """The launch recorded under ``record_key`` with ``params`` set (recorded on first use), not launched."""
    recorded = cache.recorded.get(record_key)
    if recorded is None:
        wp = _runtime.init_warp()
        options = {} if block_dim is None else {"block_dim": block_dim}
        command = wp.launch(kernel, dim=dim, inputs=params, device=device, record_cmd=True, **options)
        cache.recorded[record_key] = (command, list(params))
        return command
    command, last = recorded
    for index, (value, previous) in enumerate(zip(params, last, strict=True)):
        if value is not previous:
            command.set_param_at_index(index, value)
            last[index] = value
    return command


def launch(kernel, dim, params: list, device, *, cache: LaunchCache | None, record_key, block_dim=None) -> None:
    """Launch ``kernel`` (inputs then outputs in ``params``): replayed from ``cache`` when given, else a
    plain ``wp.launch`` (under a tape, so the tape records it)."""
    if cache is None:
        wp = _runtime.init_warp()
        options = {} if block_dim is None else {"block_dim": block_dim}
        wp.launch(kernel, dim=dim, inputs=params, device=device, **options)
        return
    recorded_launch(kernel, dim, params, device, record_key, cache, block_dim).launch()


def ready_for_pool(kernel, device, command) -> None:
    """Make ``kernel`` safe to replay from pool threads on ``device``: once per kernel and device, in the
    calling thread, load its one-thread-a-block CPU variant (``wp.load_module``) and run ``command`` once,
    so that Warp's per-kernel argument-struct cache is built here and never raced by two workers."""
    key = (kernel, str(device))
    if key in _pool_ready:
        return
    with _pool_ready_lock:
        if key not in _pool_ready:
            wp = _runtime.init_warp()
            wp.load_module(kernel.module, device=device, block_dim=1)
            command.launch()
            _pool_ready.add(key)


def launch_point_chunks(
    kernel,
    device,
    point_count: int,
    pose_count: int,
    params_for,
    *,
    cache: LaunchCache | None,
    pool,
    min_points: int = MIN_POINTS_PER_CHUNK,
) -> None:
    """A per-point kernel over every pose, in concurrent point chunks on the CPU (see the module docstring).

    ``params_for(pose, first_point, count)`` gives the kernel's arguments for one chunk; a chunk has at
    least ``min_points`` points (fewer for a kernel that does more a point). Without a cache (under a
    tape) or a pool, one chunk a pose in this thread.
    """
    chunks = 1
    if device.is_cpu and cache is not None and pool is not None:
        chunks = max(1, min(pool.threads, point_count // max(1, min_points)))
    plan = None if cache is None else cache.chunk_plans.get((point_count, pose_count, chunks))
    if plan is None:
        bounds = np.linspace(0, point_count, chunks + 1).astype(int)
        plan = [(p, int(bounds[c]), int(bounds[c + 1] - bounds[c])) for p in range(pose_count) for c in range(chunks)]
        if cache is not None:
            cache.chunk_plans[(point_count, pose_count, chunks)] = plan
    if chunks == 1:
        for pose, first, count in plan:
            launch(
                kernel,
                count,
                params_for(pose, first, count),
                device,
                cache=cache,
                record_key=(kernel, pose, first, count),
            )
        return
    # In this thread: record every launch of the variant that runs (CPU, one thread a block), which loads
    # it and packs the arguments; then make the kernel safe for the pool. Workers only replay.
    commands = [
        recorded_launch(kernel, count, params_for(pose, first, count), device, (kernel, pose, first, count), cache, 1)
        for pose, first, count in plan
    ]
    ready_for_pool(kernel, device, commands[0])
    executor = pool.executor()
    # One wave of chunks per pose keeps every core on the same pose's data; this thread runs the first.
    for start in range(0, len(commands), chunks):
        wave = commands[start : start + chunks]
        futures = [executor.submit(command.launch) for command in wave[1:]]
        wave[0].launch()
        for future in futures:
            future.result()


def launch_items(
    kernel, device, count: int, params: list, *, cache: LaunchCache | None, pool, min_points: int = MIN_POINTS_PER_CHUNK
) -> None:
    """A 1-D kernel over ``count`` items whose first argument is the first item it handles (its item is
    ``first + tid``): one launch on CUDA; on the CPU, chunks of at least ``min_points`` items on ``pool``
    (see :func:`launch_point_chunks`)."""
    if device.is_cuda:
        wp = _runtime.init_warp()
        wp.launch(kernel, dim=count, inputs=[0, *params], device=device)
        return
    launch_point_chunks(
        kernel, device, count, 1, lambda _pose, first, _count: [first, *params], cache=cache, pool=pool,
        min_points=min_points,
    )  # fmt: skip


def view(array, row: int | None, first: int, count: int, cache: LaunchCache | None):
    """``array[first:first + count]`` (of row ``row`` of a 2-D array), sharing its memory and gradient;
    with a cache, the same view object while the array is the same, so that a replayed launch need not
    repack it (pass None for arrays that change every call)."""
    key = (id(array), row, first, count)
    if cache is not None:
        cached = cache.views.get(key)
        if cached is not None and cached[0] is array:
            return cached[1]
    whole = array if row is None else array[row]
    sliced = whole if first == 0 and count == whole.shape[0] else whole[first : first + count]
    if cache is not None:
        cache.views[key] = (array, sliced)
    return sliced
