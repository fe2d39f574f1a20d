"""Deformation: the Deformer and the one-shot ``deform`` / ``deform_normals`` wrappers around the kernels.

The Deformer uploads a capture once (indices, weights, rest inverse, rest points) and reuses its device
arrays; per call it uploads only the region transforms, forms the R blend matrices (or dual quaternions)
once per pose in a small kernel, then launches the per-point kernel.

On the CPU Warp runs one launch on one thread, so the points are split into one chunk per core and the
chunks are launched concurrently from a thread pool (Warp's CPU launches release the GIL). Under a
``wp.Tape`` (any input with ``requires_grad``) the work is one launch, so the tape records it whole.

numpy in gives numpy out; a Warp array in gives a Warp array out, on its device, without a host copy.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import _runtime
from .capture import Capture, CaptureError

__all__ = ["METHODS", "Deformer", "deform", "deform_normals", "deform_vectors"]

METHODS = ("linear", "dual_quaternion", "blend")
"""The skinning methods: linear blend, dual quaternion, and a per-point blend of the two."""

# Below this many points a chunk is not worth a thread: one launch costs a few microseconds, and a
# point about 20 ns on one core.
_MIN_POINTS_PER_CHUNK = 16384

# The staged LBS kernel (CUDA): threads a block, and the shared memory a block's matrices may take: up to
# 512 regions for one pose, or 8 poses of 64 regions. Beyond it the kernel reads them from global memory.
_STAGED_BLOCK_DIM = 256
_STAGED_SHARED_BYTES = 24576
# From this many points a one-pose staged launch gives each thread 4 points (measured, see _staged_layout).
_STAGED_FOUR_POINTS_FROM = 4_000_000

_pool: ThreadPoolExecutor | None = None

# A tiled kernel on the CPU keeps its tile storage pointer in a module-global static (x86-64,
# NVIDIA/warp#1413): two concurrent launches of it would read each other's stack. Held around every CPU
# launch of the staged (tiled) kernel.
_CPU_TILE_LOCK = threading.Lock()

_STATE_FIELDS = (
    "indices",
    "weights",
    "skin_xforms",
    "skin_rows",
    "dq_real",
    "dq_dual",
    "stretch",
    "object_xforms",
    "object_inverses",
    "blend",
    "point_mask",
)


_pool_ready: set = set()
_pool_ready_lock = threading.Lock()


def _ready_for_pool(kernel, device, launch) -> None:
    """Make ``kernel`` safe to replay from pool threads on ``device``: once per kernel and device, in the
    calling thread, load its one-thread-a-block CPU variant (``wp.load_module``) and run ``launch`` once,
    so that Warp's per-kernel argument-struct cache is built here and never raced by two workers.

    Warp gives no thread-safety guarantee for its CPU launches (NVIDIA/warp#224). What a pool thread may
    still do is replay a recorded launch whose module is loaded and whose struct types are cached: that
    only reads Warp's state. (Each CPU kernel's entry also stores a pointer to its stack tile storage in a
    module-global static on x86-64 (NVIDIA/warp#1413); the gather kernels never read it, so concurrent
    stores are harmless there. The tiled staged kernel does read it and is never launched concurrently:
    see ``_CPU_TILE_LOCK``.)
    """
    key = (kernel, str(device))
    if key in _pool_ready:
        return
    with _pool_ready_lock:
        if key in _pool_ready:
            return
        wp = _runtime.init_warp()
        wp.load_module(kernel.module, device=device, block_dim=1)
        launch.launch()
        _pool_ready.add(key)


def _thread_pool() -> ThreadPoolExecutor:
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix="warp_skin")
    return _pool


def _method_code(method: str) -> int:
    from . import kernels

    codes = {
        "linear": kernels.METHOD_LINEAR,
        "dual_quaternion": kernels.METHOD_DUAL_QUATERNION,
        "blend": kernels.METHOD_BLEND,
    }
    if method not in codes:
        raise CaptureError(f"method: {method!r} is not one of {', '.join(METHODS)}")
    return codes[method]


def _staged_layout(region_count: int, pose_count: int, point_count: int) -> tuple[int, int, int] | None:
    """(region capacity, pose chunk, points per thread) for the staged LBS kernel, or None if R is too big.

    The capacity is R rounded up to 16 and the chunk a power of two up to 8, so few variants compile.
    Measured on an H200 (K=4, R=64): many poses ran best at 8 poses a block and 1 point a thread; one pose
    at 4 points a thread from 4M points on (1.06x at 16M with random influences, 1.14x mesh-ordered), but
    at 1 point a thread at 1M (1.27x mesh-ordered), where 4 leave too few threads to hide the tile load.
    """
    capacity = -(-max(region_count, 1) // 16) * 16
    fits = _STAGED_SHARED_BYTES // (capacity * 48)  # a 3x4 float32 matrix is 48 bytes
    if fits < 1:
        return None
    chunk = 1
    while chunk * 2 <= min(8, fits) and chunk < pose_count:
        chunk *= 2
    points_per_thread = 4 if chunk == 1 and point_count >= _STAGED_FOUR_POINTS_FROM else 1
    return capacity, chunk, points_per_thread


def _is_warp(value) -> bool:
    import sys

    warp = sys.modules.get("warp")
    return warp is not None and isinstance(value, warp.array)


def _single_pose(xforms) -> bool:
    """Whether xforms hold one pose (results without a pose axis) rather than a (P, R) batch."""
    if _is_warp(xforms):
        return xforms.ndim == 1
    return isinstance(xforms, Mapping) or np.ndim(xforms) == 3


def _point_array(name: str, values, point_count: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise CaptureError(f"{name}: expected shape (points, 3), got {array.shape}")
    if point_count is not None and array.shape[0] != point_count:
        raise CaptureError(
            f"{name}: {array.shape[0]} points but the capture has {point_count}: the capture was made for another mesh"
        )
    if not np.all(np.isfinite(array)):
        raise CaptureError(f"{name}: contains NaN or infinite values")
    return array


class Deformer:
    """Deforms one skin mesh by its capture, many times, with the capture uploaded once.

    Args:
        capture: the capture of the mesh.
        rest_points: shape [point_count, 3]; numpy, or a Warp ``vec3`` array (whose device is used and
            whose gradient, with ``requires_grad``, is filled by ``wp.Tape.backward``).
        device: Warp device for numpy input; None means Warp's default device.
        threads: CPU launches run this many chunks concurrently (default: every core).
        requires_grad: make the uploaded weights and rest points differentiable (``deformer.weights.grad``).
        blend: shape [point_count], 0 = linear ... 1 = dual quaternion, for ``method="blend"``; or the
            name of a per-point attribute kept in ``capture.extra``.

    Attributes:
        staged_matrices: False (default): each thread reads its blend matrices from global memory, one
            launch per pose. True: linear blending stages each block's matrices in shared memory and
            deforms up to 8 poses a launch (not under a tape, nor past 512 regions; on the CPU it is far
            slower and there only for tests). On CUDA with random influences it was 1.5-1.8x faster at
            4M-16M points and 2.6x for 64 poses (an H200, benchmarks/RESULTS.md); it becomes the CUDA
            default once it has passed the CUDA tests on a GPU, which it has not yet.
    """

    def __init__(
        self,
        capture: Capture,
        rest_points,
        *,
        device=None,
        threads: int | None = None,
        requires_grad: bool = False,
        blend=None,
    ):
        wp = _runtime.init_warp()
        self.capture = capture
        self.device = _runtime.resolve_device(device, rest_points)
        self.threads = max(1, int(threads or os.cpu_count() or 1))
        self.point_count = capture.point_count
        self.region_count = capture.region_count
        self.influence_count = capture.max_influences
        self.requires_grad = bool(requires_grad)
        self._warp_points = _is_warp(rest_points)
        if self._warp_points:
            if rest_points.dtype != wp.vec3 or rest_points.shape != (self.point_count,):
                raise CaptureError(
                    f"rest_points: expected a Warp vec3 array of {self.point_count} points, got "
                    f"{rest_points.dtype.__name__} {rest_points.shape}"
                )
            self.rest_points = rest_points
        else:
            points = _point_array("rest_points", rest_points, self.point_count).astype(np.float32)
            self.rest_points = wp.array(points, dtype=wp.vec3, device=self.device, requires_grad=requires_grad)
        # Unused pairs go up as (region 0, weight 0), which the kernels can use without a test per
        # influence; with requires_grad they keep their -1, so their weights get no gradient.
        self._padding_cleared = not requires_grad
        uploaded_indices = capture.indices if requires_grad else np.maximum(capture.indices, 0)
        self.indices = wp.array(uploaded_indices, dtype=wp.int32, device=self.device)
        self.weights = wp.array(
            np.where(capture.indices >= 0, capture.weights, 0.0).astype(np.float32),
            dtype=wp.float32,
            device=self.device,
            requires_grad=requires_grad,
        )
        self.rest_inverse = wp.array(capture.rest_inverse.astype(np.float32), dtype=wp.mat44, device=self.device)
        self._empty_int = wp.zeros(0, dtype=wp.int32, device=self.device)
        self._empty_float = wp.zeros(0, dtype=wp.float32, device=self.device)
        self._identities: dict[int, object] = {}
        self._pose_buffers: dict[tuple[int, bool], dict] = {}
        self._output_buffers: dict[tuple, object] = {}
        self._xform_buffers: dict[int, object] = {}
        self._recorded: dict[tuple, tuple[list, list]] = {}
        self._states: dict[int, tuple] = {}
        self._chunk_plans: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        self.blend = self._upload_blend(blend) if blend is not None else None
        self.staged_matrices = False
        # Whether a tape may differentiate the current call; each call's set-up sets it (_pose_arrays).
        self.requires_grad_any = self.requires_grad

    # --- inputs -----------------------------------------------------------------------------------
    def _upload_blend(self, blend):
        wp = _runtime.init_warp()
        if isinstance(blend, str):
            if blend not in self.capture.extra:
                raise CaptureError(f"blend: the capture has no point attribute {blend!r}")
            blend = self.capture.extra[blend]
        if _is_warp(blend):
            if blend.shape != (self.point_count,):
                raise CaptureError(f"blend: {blend.shape[0]} values for {self.point_count} points")
            return blend
        values = np.asarray(blend, dtype=np.float32).reshape(-1)
        if values.shape != (self.point_count,):
            raise CaptureError(f"blend: {values.size} values for {self.point_count} points")
        if not np.all(np.isfinite(values)):
            raise CaptureError("blend: contains NaN or infinite values")
        return wp.array(values, dtype=wp.float32, device=self.device)

    def _upload_group(self, group):
        """A group as an int32 point mask on the device: a boolean mask or a list of point numbers."""
        wp = _runtime.init_warp()
        if group is None:
            return self._empty_int
        if _is_warp(group):
            if group.dtype != wp.int32 or group.shape != (self.point_count,):
                raise CaptureError(f"group: a Warp mask must be int32 of {self.point_count} points")
            return group
        values = np.asarray(group)
        if values.dtype == bool:
            if values.shape != (self.point_count,):
                raise CaptureError(f"group: a mask of {values.size} values for {self.point_count} points")
            mask = values.astype(np.int32)
        else:
            if values.size and not np.issubdtype(values.dtype, np.integer):
                raise CaptureError("group: expected a boolean mask or a list of point numbers")
            numbers = values.astype(np.int64).reshape(-1)
            if numbers.size and (numbers.min() < 0 or numbers.max() >= self.point_count):
                bad = numbers[(numbers < 0) | (numbers >= self.point_count)][0]
                raise CaptureError(f"group: point {bad} is out of range for {self.point_count} points")
            mask = np.zeros(self.point_count, dtype=np.int32)
            mask[numbers] = 1
        return wp.array(mask, dtype=wp.int32, device=self.device)

    def _region_xforms(self, xforms):
        """Region world transforms as a Warp mat44 array of shape [pose_count, region_count], and P."""
        wp = _runtime.init_warp()
        if _is_warp(xforms):
            if xforms.dtype != wp.mat44 or xforms.ndim not in (1, 2) or xforms.shape[-1] != self.region_count:
                raise CaptureError(
                    f"xforms: a Warp array must be mat44 of shape ({self.region_count},) or (poses, "
                    f"{self.region_count}), got {xforms.dtype.__name__} {xforms.shape}"
                )
            if str(xforms.device) != str(self.device):
                raise CaptureError(f"xforms: on {xforms.device}, but the deformer runs on {self.device}")
            if xforms.ndim == 1:
                xforms = xforms.reshape((1, self.region_count))
            return xforms, xforms.shape[0]
        array = self.capture.resolve_xforms(xforms).reshape(-1, self.region_count, 4, 4)
        pose_count = array.shape[0]
        # One upload buffer per pose count, refilled each call: no allocation, and launches recorded
        # against it stay valid.
        if pose_count not in self._xform_buffers:
            buffer = wp.empty((pose_count, self.region_count), dtype=wp.mat44, device=self.device)
            host_view = buffer.numpy().reshape(array.shape) if self.device.is_cpu else None
            self._xform_buffers[pose_count] = (buffer, host_view)
        buffer, host_view = self._xform_buffers[pose_count]
        if host_view is not None:
            host_view[...] = array
        else:
            buffer.assign(array.astype(np.float32))
        return buffer, pose_count

    def _object_xforms(self, object_xform, pose_count: int):
        """(object transforms, their inverses) as Warp mat44 arrays of length pose_count (or 1 each)."""
        wp = _runtime.init_warp()
        if object_xform is None:
            # Kept per pose count: no upload per call, so a call can be captured in a CUDA graph.
            if pose_count not in self._identities:
                eye = np.broadcast_to(np.eye(4, dtype=np.float32), (pose_count, 4, 4))
                self._identities[pose_count] = wp.array(np.ascontiguousarray(eye), dtype=wp.mat44, device=self.device)
            return self._identities[pose_count], self._identities[pose_count]
        if _is_warp(object_xform):
            raise CaptureError("object_xform: pass a numpy 4x4 (or one per pose); it is uploaded with its inverse")
        matrices = np.asarray(object_xform, dtype=np.float64)
        if matrices.shape == (4, 4):
            matrices = np.broadcast_to(matrices, (pose_count, 4, 4))
        if matrices.shape != (pose_count, 4, 4):
            raise CaptureError(f"object_xform: shape {matrices.shape}, expected (4, 4) or ({pose_count}, 4, 4)")
        if not np.all(np.isfinite(matrices)):
            raise CaptureError("object_xform: contains NaN or infinite values")
        if np.any(np.abs(np.linalg.det(matrices)) < 1e-12):
            raise CaptureError("object_xform: singular matrix")
        inverses = np.linalg.inv(matrices)
        return (
            wp.array(matrices.astype(np.float32), dtype=wp.mat44, device=self.device),
            wp.array(inverses.astype(np.float32), dtype=wp.mat44, device=self.device),
        )

    def _buffers(self, pose_count: int, fresh: bool) -> dict:
        """Per-pose-count device arrays, reused across calls; ``fresh`` (a tape records the call) gives new
        differentiable ones."""
        wp = _runtime.init_warp()
        from . import kernels

        key = (pose_count, fresh)
        if not fresh and key in self._pose_buffers:
            return self._pose_buffers[key]
        shape = (pose_count, self.region_count)
        buffers = {
            "skin_xforms": wp.empty(shape, dtype=wp.mat44, device=self.device, requires_grad=fresh),
            "skin_rows": wp.empty(shape, dtype=kernels.mat34, device=self.device, requires_grad=fresh),
            "dq_real": wp.empty(shape, dtype=wp.quat, device=self.device, requires_grad=fresh),
            "dq_dual": wp.empty(shape, dtype=wp.quat, device=self.device, requires_grad=fresh),
            "stretch": wp.empty(shape, dtype=wp.mat33, device=self.device, requires_grad=fresh),
        }
        if not fresh:
            self._pose_buffers[key] = buffers
        return buffers

    # --- the work ---------------------------------------------------------------------------------
    def _pose_arrays(self, xforms, object_xform, method_code: int):
        """Upload the poses and run the per-region kernels.

        Returns (pose count, per-region buffers, object transforms, their inverses), and sets
        ``requires_grad_any`` (whether a tape may differentiate this call), which the launches read.
        """
        _runtime.init_warp()
        from . import kernels

        region_xforms, pose_count = self._region_xforms(xforms)
        object_xforms, object_inverses = self._object_xforms(object_xform, pose_count)
        self.requires_grad_any = self.requires_grad or bool(
            region_xforms.requires_grad or self.rest_points.requires_grad
        )
        buffers = self._buffers(pose_count, fresh=self.requires_grad_any)
        shape = (pose_count, self.region_count)
        self._launch(
            kernels.combine_region_xforms,
            shape,
            [
                self.rest_inverse,
                region_xforms,
                object_xforms,
                object_inverses,
                buffers["skin_xforms"],
                buffers["skin_rows"],
            ],
            ("combine", pose_count),
        )
        if method_code != kernels.METHOD_LINEAR:
            self._launch(
                kernels.region_dual_quaternions,
                shape,
                [self.rest_inverse, region_xforms, buffers["dq_real"], buffers["dq_dual"], buffers["stretch"]],
                ("dual_quaternions", pose_count),
            )
        return pose_count, buffers, object_xforms, object_inverses

    def _blend_for(self, method_code: int, blend):
        from . import kernels

        if method_code != kernels.METHOD_BLEND:
            return self._empty_float
        chosen = self._upload_blend(blend) if blend is not None else self.blend
        if chosen is None:
            raise CaptureError('blend: method="blend" needs a per-point blend array or attribute name')
        return chosen

    def _skin_state(self, buffers, object_xforms, object_inverses, method_code: int, blend, group):
        """The kernels' :class:`~warp_skin.kernels.SkinState`, the same object while its arrays are the same
        (so a recorded launch need not re-pack it)."""
        from . import kernels

        fields = (
            self.indices,
            self.weights,
            buffers["skin_xforms"],
            buffers["skin_rows"],
            buffers["dq_real"],
            buffers["dq_dual"],
            buffers["stretch"],
            object_xforms,
            object_inverses,
            self._blend_for(method_code, blend),
            self._upload_group(group),
        )
        cached = self._states.get(id(buffers))
        if cached is not None and all(a is b for a, b in zip(cached[0], fields, strict=True)):
            return cached[1]
        state = kernels.SkinState()
        for name, value in zip(_STATE_FIELDS, fields, strict=True):
            setattr(state, name, value)
        if not self.requires_grad_any:  # taped calls get fresh buffers: nothing to reuse, nothing to keep
            self._states[id(buffers)] = (fields, state)
        return state

    def _launch(self, kernel, dim, params: list, record_key=None, block_dim: int | None = None) -> None:
        """Launch ``kernel`` with ``params`` (inputs then outputs), with ``block_dim`` threads a block if given.

        Outside a tape, launches are recorded once per ``record_key`` and replayed, re-packing only the
        parameters whose object changed since the last call: ``wp.launch`` packs every argument anew,
        which costs more than the kernel itself on small meshes. Under a tape, plain launches, so the
        tape records them.
        """
        wp = _runtime.init_warp()
        if self.requires_grad_any or record_key is None:
            options = {} if block_dim is None else {"block_dim": block_dim}
            wp.launch(kernel, dim=dim, inputs=params, device=self.device, **options)
            return
        self._recorded_launch(kernel, dim, params, record_key, block_dim).launch()

    def _recorded_launch(self, kernel, dim, params: list, record_key, block_dim: int | None = None):
        """The recorded launch of ``record_key`` with ``params`` set (recorded on first use), not launched."""
        wp = _runtime.init_warp()
        recorded = self._recorded.get(record_key)
        if recorded is None:
            options = {} if block_dim is None else {"block_dim": block_dim}
            launch = wp.launch(kernel, dim=dim, inputs=params, device=self.device, record_cmd=True, **options)
            self._recorded[record_key] = (launch, list(params))
            return launch
        launch, last = recorded
        for index, (value, previous) in enumerate(zip(params, last, strict=True)):
            if value is not previous:
                launch.set_param_at_index(index, value)
                last[index] = value
        return launch

    def _launch_points(self, kernel, pose_count: int, inputs: list, output) -> None:
        """Launch the point kernel per pose, in concurrent point chunks on the CPU unless a tape records it.

        ``inputs`` ends with the pose number and the chunk's first point, filled in here per launch.

        Warp's CPU runtime is not thread-safe (loading a module, looking up its hooks and building a
        kernel's argument-struct cache all mutate shared state), so a pool thread only replays a launch
        that this thread recorded, of a module variant this thread loaded, whose argument structs this
        thread has built: see :func:`_ready_for_pool`.
        """
        _runtime.init_warp()
        point_count = self.point_count
        chunks = 1
        if self.device.is_cpu and not self.requires_grad_any:
            chunks = max(1, min(self.threads, point_count // _MIN_POINTS_PER_CHUNK))
        launches = self._chunk_plans.get((pose_count, chunks))
        if launches is None:
            bounds = np.linspace(0, point_count, chunks + 1).astype(int)
            launches = [
                (pose, int(bounds[c]), int(bounds[c + 1] - bounds[c]))
                for pose in range(pose_count)
                for c in range(chunks)
            ]
            self._chunk_plans[(pose_count, chunks)] = launches

        def params(launch) -> tuple[list, tuple]:
            pose, first, count = launch
            return [*inputs, pose, first, output], (kernel, pose, first, count)

        if chunks == 1:
            for launch in launches:
                launch_params, key = params(launch)
                self._launch(kernel, launch[2], launch_params, key)
            return
        # In this thread: load the exact variant the chunks run (CPU: one thread a block), record every
        # launch (which packs its arguments), and replay one, which builds Warp's argument-struct cache.
        recorded = [self._recorded_launch(kernel, launch[2], *params(launch), block_dim=1) for launch in launches]
        _ready_for_pool(kernel, self.device, recorded[0])
        pool = _thread_pool()
        # One wave of `chunks` launches per pose keeps every core on the same pose's data; this thread
        # runs the wave's first chunk itself.
        for start in range(0, len(recorded), chunks):
            wave = recorded[start : start + chunks]
            futures = [pool.submit(launch.launch) for launch in wave[1:]]
            wave[0].launch()
            for future in futures:
                future.result()

    def _staged_layout_for(self, method_code: int, pose_count: int):
        """The staged kernel's layout where it runs this call (asked for, LBS, no tape, R fits), else None."""
        from . import kernels

        # Outside a tape the padding was uploaded cleared, which the staged kernel relies on.
        if not self.staged_matrices or method_code != kernels.METHOD_LINEAR or self.requires_grad_any:
            return None
        return _staged_layout(self.region_count, pose_count, self.point_count)

    def _launch_staged(self, layout, normalize: bool, grouped: bool, pose_count: int, state, output) -> None:
        """One tiled launch of the staged LBS kernel over every pose and point (one thread a block on the CPU)."""
        from . import kernels

        capacity, pose_chunk, points_per_thread = layout
        kernel = kernels.skin_points_staged_kernel(
            self.influence_count, normalize, grouped, capacity, pose_chunk, points_per_thread
        )
        wp = _runtime.init_warp()
        # CPU launches run one thread a block unless Warp's experimental CPU blocks are on.
        block_dim = _STAGED_BLOCK_DIM if self.device.is_cuda or wp.config.enable_cpu_blocks else 1
        blocks = -(-self.point_count // (block_dim * points_per_thread))
        dim = (-(-pose_count // pose_chunk), blocks, block_dim)
        record_key = (kernel, pose_count, block_dim)  # block_dim follows wp.config.enable_cpu_blocks on the CPU
        if self.device.is_cpu:
            with _CPU_TILE_LOCK:
                self._launch(kernel, dim, [self.rest_points, state, output], record_key, block_dim=block_dim)
        else:
            self._launch(kernel, dim, [self.rest_points, state, output], record_key, block_dim=block_dim)

    def _output(self, pose_count: int, items: int, dtype, fresh_numpy: bool, reuse_key: str | None = None):
        """An output array [pose_count, items]: a fresh numpy array shared zero-copy on the CPU, or a
        device buffer kept per (kind, pose count) and reused by the next call (fresh under a tape)."""
        wp = _runtime.init_warp()
        if fresh_numpy and self.device.is_cpu and not self.requires_grad_any:
            host = np.empty((pose_count, items, dtype._length_), dtype=np.float32)
            return wp.array(host, dtype=dtype, device=self.device, copy=False), host
        key = (reuse_key, pose_count, items)
        if reuse_key is not None and not self.requires_grad_any and key in self._output_buffers:
            return self._output_buffers[key], None
        array = wp.empty((pose_count, items), dtype=dtype, device=self.device, requires_grad=self.requires_grad_any)
        if reuse_key is not None and not self.requires_grad_any:
            self._output_buffers[key] = array
        return array, None

    def deform(
        self,
        xforms,
        *,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
    ):
        """Deform the rest points by region world transforms.

        Args:
            xforms: region world transforms in ``pCaptPath`` order: shape [region_count, 4, 4], or
                [pose_count, region_count, 4, 4] for many poses at once; a mapping from ``pCaptPath`` entry
                to a 4x4; or a Warp ``mat44`` array of shape [region_count] or [pose_count, region_count].
            object_xform: the skin object's world transform (4x4, or one per pose); None is the identity.
            normalize: divide weights by their sum (Houdini's "Normalize Weights"); off keeps the residual
                weight at the rest position.
            method: ``"linear"``, ``"dual_quaternion"`` or ``"blend"``.
            blend: shape [point_count] for ``method="blend"`` (overrides the deformer's own), or an
                attribute name.
            group: only these points move (a boolean mask of shape [point_count] or point numbers); the
                others are copied unchanged.

        Returns:
            shape [point_count, 3] (or [pose_count, point_count, 3] for a pose axis): a new numpy float32
            array for numpy input; for Warp input a Warp ``vec3`` array on the deformer's device, which is
            the deformer's own output buffer, overwritten by its next call (copy it to keep it), except
            under a ``wp.Tape``, where every call gets a fresh array.
        """
        wp = _runtime.init_warp()
        from . import kernels

        method_code = _method_code(method)
        single = _single_pose(xforms)
        pose_count, buffers, object_xforms, object_inverses = self._pose_arrays(xforms, object_xform, method_code)
        warp_out = _is_warp(xforms) or self._warp_points
        output, host = self._output(pose_count, self.point_count, wp.vec3, fresh_numpy=not warp_out, reuse_key="points")
        state = self._skin_state(buffers, object_xforms, object_inverses, method_code, blend, group)
        layout = self._staged_layout_for(method_code, pose_count)
        if layout is not None:
            self._launch_staged(layout, bool(normalize), group is not None, pose_count, state, output)
        else:
            kernel = kernels.skin_points_kernel(
                self.influence_count,
                method_code,
                bool(normalize),
                group is not None,
                self._padding_cleared,
                self.device.is_cuda,
            )
            self._launch_points(kernel, pose_count, [self.rest_points, state], output)
        if warp_out:
            return output[0] if single else output
        if host is None:
            host = output.numpy()
        return host[0] if single else host

    def deform_vectors(
        self,
        vectors,
        xforms,
        *,
        kind: str = "normal",
        vector_points=None,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
    ):
        """Deform per-point vectors: normals by the inverse transpose (renormalized), directions by the 3x3.

        Args:
            vectors: shape [vector_count, 3]: one per point, or per ``vector_points`` entry.
            xforms: as for :meth:`deform`.
            kind: ``"normal"`` or ``"vector"``.
            vector_points: shape [vector_count], the point each vector belongs to (default: vector i to
                point i), e.g. for an OBJ's ``vn`` list.
            object_xform, normalize, method, blend, group: as for :meth:`deform`.

        Returns:
            shape [vector_count, 3] (or with a leading pose axis), numpy or Warp as for :meth:`deform`.
        """
        wp = _runtime.init_warp()
        from . import kernels

        kinds = {"normal": kernels.VECTOR_NORMAL, "vector": kernels.VECTOR_DIRECTION}
        if kind not in kinds:
            raise CaptureError(f"kind: {kind!r} is not 'normal' or 'vector'")
        method_code = _method_code(method)
        warp_in = _is_warp(vectors)
        if warp_in:
            vector_array = vectors
        else:
            vector_array = wp.array(
                _point_array("vectors", vectors).astype(np.float32), dtype=wp.vec3, device=self.device
            )
        vector_count = vector_array.shape[0]
        if vector_points is None:
            if vector_count != self.point_count:
                raise CaptureError(
                    f"vectors: {vector_count} vectors for {self.point_count} points (pass vector_points to map them)"
                )
            vector_points = np.arange(vector_count, dtype=np.int32)
        owners = np.asarray(vector_points, dtype=np.int64).reshape(-1)
        if owners.shape != (vector_count,) or (owners.size and (owners.min() < 0 or owners.max() >= self.point_count)):
            raise CaptureError("vector_points: one point number per vector, each in range")
        single = _single_pose(xforms)
        pose_count, buffers, object_xforms, object_inverses = self._pose_arrays(xforms, object_xform, method_code)
        warp_out = warp_in or _is_warp(xforms)
        output, host = self._output(pose_count, vector_count, wp.vec3, fresh_numpy=not warp_out)
        wp.launch(
            kernels.deform_vectors_kernel(self.influence_count, method_code, bool(normalize)),
            dim=(pose_count, vector_count),
            inputs=[
                vector_array,
                wp.array(owners.astype(np.int32), dtype=wp.int32, device=self.device),
                self._skin_state(buffers, object_xforms, object_inverses, method_code, blend, group),
                kinds[kind],
            ],
            outputs=[output],
            device=self.device,
        )
        if warp_out:
            return output[0] if single else output
        if host is None:
            host = output.numpy()
        return host[0] if single else host

    def deform_quaternions(
        self,
        quaternions,
        xforms,
        *,
        object_xform=None,
        normalize: bool = True,
        method: str = "linear",
        blend=None,
        group=None,
    ):
        """Rotate per-point quaternion attributes (x, y, z, w; Houdini's ``orient``) by each point's rotation.

        Args:
            quaternions: shape [point_count, 4], (x, y, z, w).
            xforms, object_xform, normalize, method, blend, group: as for :meth:`deform`.

        Returns:
            shape [point_count, 4] unit quaternions (or with a leading pose axis), numpy.
        """
        wp = _runtime.init_warp()
        from . import kernels

        values = np.asarray(quaternions, dtype=np.float32)
        if values.shape != (self.point_count, 4):
            raise CaptureError(f"quaternions: expected shape ({self.point_count}, 4), got {values.shape}")
        method_code = _method_code(method)
        single = _single_pose(xforms)
        pose_count, buffers, object_xforms, object_inverses = self._pose_arrays(xforms, object_xform, method_code)
        output = wp.empty((pose_count, self.point_count), dtype=wp.quat, device=self.device)
        wp.launch(
            kernels.deform_quaternions_kernel(self.influence_count, method_code, bool(normalize)),
            dim=(pose_count, self.point_count),
            inputs=[
                wp.array(values, dtype=wp.quat, device=self.device),
                self._skin_state(buffers, object_xforms, object_inverses, method_code, blend, group),
            ],
            outputs=[output],
            device=self.device,
        )
        result = output.numpy()
        return result[0] if single else result


def deform(
    points,
    capture: Capture,
    xforms,
    *,
    object_xform=None,
    normalize: bool = True,
    method: str = "linear",
    blend=None,
    group=None,
    device=None,
):
    """Deform points by their capture, once (see :class:`Deformer` to deform the same mesh many times).

    Args:
        points: shape [point_count, 3], the rest points (numpy, or a Warp vec3 array).
        capture: their capture.
        xforms: region world transforms, see :meth:`Deformer.deform`.
        object_xform, normalize, method, blend, group: see :meth:`Deformer.deform`.
        device: Warp device for numpy input (None: Warp's default device).

    Returns:
        shape [point_count, 3] (or [pose_count, point_count, 3]); numpy for numpy input, Warp for Warp input.
    """
    deformer = Deformer(capture, points, device=_runtime.resolve_device(device, points, xforms))
    return deformer.deform(
        xforms, object_xform=object_xform, normalize=normalize, method=method, blend=blend, group=group
    )


def deform_vectors(vectors, points, capture: Capture, xforms, *, kind: str = "vector", device=None, **options):
    """Deform per-point vectors (``kind="vector"``: by the 3x3, no translation) or normals; see Deformer."""
    deformer = Deformer(capture, points, device=_runtime.resolve_device(device, points, xforms, vectors))
    return deformer.deform_vectors(vectors, xforms, kind=kind, **options)


def deform_normals(
    normals,
    capture: Capture,
    xforms,
    *,
    method: str = "linear",
    blend=None,
    object_xform=None,
    normalize: bool = True,
    group=None,
    vector_points: Sequence[int] | None = None,
    device=None,
):
    """Deform unit normals by the inverse transpose of each point's blended 3x3, renormalized.

    Args:
        normals: shape [point_count, 3] (or [vector_count, 3] with ``vector_points``).
        capture, xforms, method, blend, object_xform, normalize, group: see :meth:`Deformer.deform`.
        vector_points: the point of each normal, when there is not one normal per point.
        device: Warp device for numpy input.

    Returns:
        shape [point_count, 3] unit normals (numpy, or Warp for Warp input).
    """
    # Normals need no rest positions: the blended 3x3 does not depend on them.
    placeholder = np.zeros((capture.point_count, 3), dtype=np.float32)
    deformer = Deformer(capture, placeholder, device=_runtime.resolve_device(device, normals, xforms))
    return deformer.deform_vectors(
        normals,
        xforms,
        kind="normal",
        vector_points=vector_points,
        object_xform=object_xform,
        normalize=normalize,
        method=method,
        blend=blend,
        group=group,
    )
