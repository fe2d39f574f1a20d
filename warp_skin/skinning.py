"""Skinning on a device: the skin model, made once, and plain launch functions that deform with it.

As mujoco_warp's ``put_model`` / ``kinematics(m, d)`` and smplx's buffers / pure ``lbs``:

- :func:`put_capture` uploads a capture and its rest points once, as a :class:`SkinModel` (indices,
  weights, rest inverses, rest points, on one device). Nothing in it changes per call.
- :func:`pose_arrays` turns one call's region transforms into the per-region blend data (a
  :class:`PoseArrays`), in one small kernel per method.
- :func:`skin_points`, :func:`skin_vectors` and :func:`skin_quaternions` launch the per-point kernels.
  Every per-call fact is an argument (method, normalize, group mask, blend, the output array).

A :class:`Workspace` is what one thread reuses across calls: per-pose buffers, recorded launches (a
replayed launch repacks only the arguments that changed, which on small meshes costs less than
``wp.launch`` packing them all), kernel argument structs. It belongs to one thread and is never shared,
so two threads deforming through the same model never see each other's buffers.

CPU launches: Warp runs one CPU launch on one thread, so the points are split into chunks that a
:class:`CpuPool` runs concurrently (Warp's CPU launches release the GIL). Warp's CPU runtime is not
thread-safe: loading a module, looking up its kernel hooks and building a kernel's argument-struct
cache mutate shared state. So a pool thread only ever replays a launch that the calling thread recorded,
of the module variant the calling thread loaded (``block_dim=1``), whose struct types the calling
thread built (:func:`_ready_for_pool`). A tiled kernel (the staged one) keeps its CPU tile storage
pointer in a module-global static on x86-64 (NVIDIA/warp#1413): its CPU launches are serialized
(``_CPU_TILE_LOCK``). The gather kernels also store that pointer at entry but never read it, so their
concurrent stores are harmless.
"""

from __future__ import annotations

import threading
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from . import _runtime
from .capture import Capture
from .checks import finite_array
from .errors import CaptureError, UsageError

__all__ = [
    "METHODS",
    "apply_shapes",
    "STORAGES",
    "capture_storage",
    "CpuPool",
    "PoseArrays",
    "SkinModel",
    "Workspace",
    "method_code",
    "pose_arrays",
    "put_capture",
    "skin_points",
    "skin_quaternions",
    "skin_vectors",
]

METHODS = ("linear", "dual_quaternion", "blend")
"""The skinning methods: linear blend, dual quaternion, and a per-point blend of the two."""

STORAGES = ("auto", "full", "unorm16", "float16")
"""How a capture is kept on the device (see :func:`capture_storage`)."""

MIN_POINTS_PER_CHUNK = 16384
"""Below this many points a CPU chunk is not worth a thread: a launch costs microseconds, a point ~20 ns."""

_CPU_TILE_LOCK = threading.Lock()
_pool_ready: set = set()
_pool_ready_lock = threading.Lock()


# The kernels' METHOD_LINEAR, METHOD_DUAL_QUATERNION, METHOD_BLEND (checked equal in the tests); spelled
# here so that naming a method imports no Warp.
_METHOD_CODES = {"linear": 0, "dual_quaternion": 1, "blend": 2}
METHOD_LINEAR = _METHOD_CODES["linear"]


def method_code(method: str) -> int:
    """The kernels' METHOD_* constant of a method name; a UsageError names an unknown one."""
    code = _METHOD_CODES.get(method) if isinstance(method, str) else None
    if code is None:
        raise UsageError(f"method: {method!r} is not one of {', '.join(METHODS)}")
    return code


_kernel_module = None


def _kernels():
    """warp_skin.kernels, imported on first use (it imports Warp; ``import warp_skin`` must not)."""
    global _kernel_module
    if _kernel_module is None:
        from . import kernels

        _kernel_module = kernels
    return _kernel_module


# --- the model ------------------------------------------------------------------------------------
def capture_storage(capture: Capture, storage: str = "auto", *, requires_grad: bool = False) -> tuple[str, str]:
    """(index type, weight type) for keeping ``capture`` on a device, from a :data:`STORAGES` name.

    - ``"full"``: int32 indices, float32 weights (16 + 16 bytes a point at K = 4). A tape always gets this.
    - ``"auto"``: the smallest index type that holds every region (uint8 up to 256 regions, uint16 up to
      65,536), float32 weights. Lossless: the same results as ``"full"``, bit for bit.
    - ``"unorm16"``: those indices and 16-bit unsigned normalized weights (q / 65535; 4 + 8 bytes a point
      at K = 4 and R <= 256). Each weight moves by at most half a step (7.6e-6); a normalized point moves
      by at most ``2 K (0.5 / 65535) max_k |x_k - p| / sum(w)``, where x_k is the point under influence k
      (the bound the tests check). Needs every weight in [0, 1].
    - ``"float16"``: those indices and IEEE half weights (a relative error up to 2^-11 a weight: 64x
      coarser than unorm16 near 1), for weights outside [0, 1] (up to 65504).

    Raises:
        UsageError: an unknown name, a compact storage with ``requires_grad``, or weights the format
            cannot hold (naming the first point at fault).
    """
    if storage not in STORAGES:
        raise UsageError(f"storage: {storage!r} is not one of {', '.join(STORAGES)}")
    if requires_grad or storage == "full":
        if requires_grad and storage in ("unorm16", "float16"):
            raise UsageError(f"storage: {storage!r} cannot be differentiated; gradients need storage='full'")
        return ("int32", "float32")
    regions = capture.region_count
    index_type = "uint8" if regions <= 256 else "uint16" if regions <= 65536 else "int32"
    if storage == "auto":
        return (index_type, "float32")
    used = np.where(capture.indices >= 0, capture.weights, 0.0)
    if storage == "unorm16":
        bad = np.flatnonzero(((used < 0.0) | (used > 1.0)).any(axis=1))
        if bad.size:
            raise UsageError(
                f"storage: 'unorm16' holds weights in [0, 1]; point {bad[0]} has {used[bad[0]].max():g} "
                f"(min {used[bad[0]].min():g}); use storage='float16' or 'auto'"
            )
    else:
        bad = np.flatnonzero((np.abs(used) > 65504.0).any(axis=1))
        if bad.size:
            raise UsageError(f"storage: 'float16' holds weights up to 65504; point {bad[0]} has more")
    return (index_type, storage)


def _stored_weights(weights: np.ndarray, weight_type: str) -> np.ndarray:
    """The weights in their storage type (unused pairs already 0)."""
    if weight_type == "unorm16":
        return np.rint(np.clip(weights, 0.0, 1.0) * 65535.0).astype(np.uint16)
    return weights.astype(np.float16 if weight_type == "float16" else np.float32)


@dataclass(frozen=True, eq=False)
class SkinModel:
    """A capture and its rest points on one device, uploaded once (see :func:`put_capture`).

    Attributes:
        device: the Warp device every array lives on.
        indices: shape [point_count], vector(K) of the storage's index type (``.numpy()`` is [point_count, K]);
            unused pairs as region 0 when ``padding_cleared``, else -1.
        weights: shape [point_count], vector(K) of the storage's weight type; 0 where unused.
        rest_inverse: shape [region_count], mat44; the world-to-rest matrices (``pCaptData`` 0..15).
        rest_points: shape [point_count], vec3.
        padding_cleared: unused pairs are (region 0, weight 0), which the linear kernel reads without an
            index test; False keeps -1 so that a tape gives the padding no weight gradient.
        storage: (index type, weight type), from :func:`capture_storage`; the kernels read any of them
            into float32 arithmetic.
        no_floats, no_ints: empty arrays standing for "no blend" and "no group" in the kernels' state.
    """

    device: object
    indices: object
    weights: object
    rest_inverse: object
    rest_points: object
    padding_cleared: bool
    storage: tuple
    no_floats: object
    no_ints: object

    @property
    def point_count(self) -> int:
        return int(self.indices.shape[0])

    @property
    def influence_count(self) -> int:
        return int(self.indices.dtype._length_)

    @property
    def region_count(self) -> int:
        return int(self.rest_inverse.shape[0])


def put_capture(
    capture: Capture, rest_points, *, device=None, requires_grad: bool = False, storage: str = "auto"
) -> SkinModel:
    """Upload a capture and its rest points to a device.

    Args:
        capture: the capture of the mesh.
        rest_points: shape [point_count, 3]; numpy (checked: finite, float32's range, the capture's
            point count), or a Warp ``vec3`` array, used as is (its device wins).
        device: Warp device for numpy input; None is Warp's default device.
        requires_grad: make the weights (and numpy rest points) differentiable; the padding keeps -1.
        storage: how indices and weights are kept, one of :data:`STORAGES` (see :func:`capture_storage`).

    Raises:
        CaptureError: the points do not fit the capture.
        DeviceError: the device is not available.
    """
    wp = _runtime.init_warp()
    device = _runtime.resolve_device(device, rest_points)
    point_count = capture.point_count
    if _runtime.is_warp_array(rest_points):
        if rest_points.dtype != wp.vec3 or rest_points.shape != (point_count,):
            raise UsageError(
                f"rest_points: expected a Warp vec3 array of {point_count} points, got "
                f"{rest_points.dtype.__name__} {rest_points.shape}"
            )
        points = rest_points
    else:
        host = rest_point_array("rest_points", rest_points, point_count)
        points = wp.array(host.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=requires_grad)
    index_type, weight_type = capture_storage(capture, storage, requires_grad=requires_grad)
    kernels = _kernels()
    used = capture.indices >= 0
    indices = capture.indices if requires_grad else np.where(used, capture.indices, 0)
    # One vector of K a point (see kernels.skin_state_struct).
    k = capture.max_influences
    index_dtype = wp.types.vector(k, kernels.INDEX_TYPES[index_type])
    weight_dtype = wp.types.vector(k, kernels.WEIGHT_TYPES[weight_type])
    return SkinModel(
        device=device,
        indices=wp.array(indices.astype(index_type), dtype=index_dtype, device=device),  # numpy's names
        weights=wp.array(
            _stored_weights(np.where(used, capture.weights, 0.0), weight_type),
            dtype=weight_dtype,
            device=device,
            requires_grad=requires_grad,
        ),
        rest_inverse=wp.array(capture.rest_inverse.astype(np.float32), dtype=wp.mat44, device=device),
        rest_points=points,
        padding_cleared=not requires_grad,
        storage=(index_type, weight_type),
        no_floats=wp.zeros(0, dtype=wp.float32, device=device),
        no_ints=wp.zeros(0, dtype=wp.int32, device=device),
    )


def rest_point_array(where: str, values, point_count: int | None = None) -> np.ndarray:
    """shape [point_count, 3] float64, checked: finite, in float32's range, and the capture's point count."""
    array = finite_array(where, values, shape=(None, 3), error=CaptureError)
    if point_count is not None and array.shape[0] != point_count:
        raise CaptureError(
            f"{where}: {array.shape[0]} points but the capture has {point_count}: the capture was made for another mesh"
        )
    return array


# --- per-thread state -----------------------------------------------------------------------------
class Workspace:
    """Buffers and recorded launches that one thread reuses across calls; never share one between threads.

    Everything in it is a cache: a fresh Workspace gives the same results, only slower on small meshes.
    """

    def __init__(self):
        self.pose_buffers: dict = {}  # pose count -> per-region device buffers
        self.upload_buffers: dict = {}  # pose count -> (device buffer, host view or None)
        self.identities: dict = {}  # pose count -> identity object transforms
        self.recorded: dict = {}  # record key -> (recorded launch, its last parameters)
        self.states: dict = {}  # id(pose arrays) -> (key, SkinState)
        self.scratch: dict = {}  # (kind, shape) -> device output for host-bound results
        self.views: dict = {}  # (id(array), row, first, count) -> (array, its view), of long-lived arrays
        self.chunk_plans: dict = {}  # (point count, pose count, chunks) -> [(pose, first point, count)]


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


# --- launches -------------------------------------------------------------------------------------
def _recorded_launch(kernel, dim, params: list, device, record_key, workspace: Workspace, block_dim=None):
    """The launch recorded under ``record_key`` with ``params`` set (recorded on first use), not launched."""
    recorded = workspace.recorded.get(record_key)
    if recorded is None:
        wp = _runtime.init_warp()
        options = {} if block_dim is None else {"block_dim": block_dim}
        launch = wp.launch(kernel, dim=dim, inputs=params, device=device, record_cmd=True, **options)
        workspace.recorded[record_key] = (launch, list(params))
        return launch
    launch, last = recorded
    for index, (value, previous) in enumerate(zip(params, last, strict=True)):
        if value is not previous:
            launch.set_param_at_index(index, value)
            last[index] = value
    return launch


def _launch(kernel, dim, params: list, device, *, workspace: Workspace | None, record_key, block_dim=None) -> None:
    """Launch ``kernel`` (inputs then outputs in ``params``): replayed from ``workspace`` when given, else a
    plain ``wp.launch`` (under a tape, so the tape records it)."""
    if workspace is None:
        wp = _runtime.init_warp()
        options = {} if block_dim is None else {"block_dim": block_dim}
        wp.launch(kernel, dim=dim, inputs=params, device=device, **options)
        return
    _recorded_launch(kernel, dim, params, device, record_key, workspace, block_dim).launch()


def _ready_for_pool(kernel, device, launch) -> None:
    """Make ``kernel`` safe to replay from pool threads on ``device``: once per kernel and device, in the
    calling thread, load its one-thread-a-block CPU variant (``wp.load_module``) and run ``launch`` once,
    so that Warp's per-kernel argument-struct cache is built here and never raced by two workers."""
    key = (kernel, str(device))
    if key in _pool_ready:
        return
    with _pool_ready_lock:
        if key not in _pool_ready:
            wp = _runtime.init_warp()
            wp.load_module(kernel.module, device=device, block_dim=1)
            launch.launch()
            _pool_ready.add(key)


def _launch_point_chunks(kernel, model: SkinModel, pose_count: int, params_for, *, workspace, pool):
    """A per-point kernel over every pose, in concurrent point chunks on the CPU (see the module docstring).

    ``params_for(pose, first_point, count)`` gives the kernel's arguments for one chunk.
    """
    point_count = model.point_count
    chunks = 1
    if model.device.is_cpu and workspace is not None and pool is not None:
        chunks = max(1, min(pool.threads, point_count // MIN_POINTS_PER_CHUNK))
    plan = None if workspace is None else workspace.chunk_plans.get((point_count, pose_count, chunks))
    if plan is None:
        bounds = np.linspace(0, point_count, chunks + 1).astype(int)
        plan = [(p, int(bounds[c]), int(bounds[c + 1] - bounds[c])) for p in range(pose_count) for c in range(chunks)]
        if workspace is not None:
            workspace.chunk_plans[(point_count, pose_count, chunks)] = plan
    if chunks == 1:
        for pose, first, count in plan:
            params = params_for(pose, first, count)
            _launch(kernel, count, params, model.device, workspace=workspace, record_key=(kernel, pose, first, count))
        return
    # In this thread: record every launch of the variant that runs (CPU, one thread a block), which loads
    # it and packs the arguments; then make the kernel safe for the pool. Workers only replay.
    recorded = [
        _recorded_launch(
            kernel, count, params_for(pose, first, count), model.device, (kernel, pose, first, count), workspace, 1
        )
        for pose, first, count in plan
    ]
    _ready_for_pool(kernel, model.device, recorded[0])
    executor = pool.executor()
    # One wave of chunks per pose keeps every core on the same pose's data; this thread runs the first.
    for start in range(0, len(recorded), chunks):
        wave = recorded[start : start + chunks]
        futures = [executor.submit(launch.launch) for launch in wave[1:]]
        wave[0].launch()
        for future in futures:
            future.result()


# --- poses ----------------------------------------------------------------------------------------
@dataclass(eq=False)
class PoseArrays:
    """One call's poses on the device: region transforms and what the per-point kernels read of them.

    Attributes:
        pose_count: P.
        region_xforms: shape [P, region_count], mat44; the regions' world transforms X.
        object_xforms, object_inverses: shape [P], mat44; the skin object's transform O and O^-1.
        skin_xforms: shape [P, region_count], mat44; O . C . X . O^-1.
        skin_rows: shape [P, region_count], mat34; the same, columns 0-2 as rows (the CUDA layout).
        dq_real, dq_dual, stretch: shape [P, region_count]; C . X as a unit dual quaternion and a
            stretch (filled for the dual quaternion and blend methods only).
        differentiable: the arrays are fresh and require gradients (a tape records this call).
    """

    pose_count: int
    region_xforms: object
    object_xforms: object
    object_inverses: object
    skin_xforms: object
    skin_rows: object
    dq_real: object
    dq_dual: object
    stretch: object
    differentiable: bool


def _region_buffers(model: SkinModel, pose_count: int, workspace: Workspace | None) -> dict:
    """Per-region device buffers for ``pose_count`` poses: the workspace's, or fresh differentiable ones."""
    if workspace is not None and pose_count in workspace.pose_buffers:
        return workspace.pose_buffers[pose_count]
    wp, kernels = _runtime.init_warp(), _kernels()
    shape, fresh = (pose_count, model.region_count), workspace is None
    buffers = {
        name: wp.empty(shape, dtype=dtype, device=model.device, requires_grad=fresh)
        for name, dtype in (
            ("skin_xforms", wp.mat44),
            ("skin_rows", kernels.mat34),
            ("dq_real", wp.quat),
            ("dq_dual", wp.quat),
            ("stretch", wp.mat33),
        )
    }
    if workspace is not None:
        workspace.pose_buffers[pose_count] = buffers
    return buffers


def identity_xforms(model: SkinModel, pose_count: int, workspace: Workspace | None):
    """shape [pose_count], mat44 identities (kept in the workspace: no upload per call, CUDA-graph safe)."""
    if workspace is not None and pose_count in workspace.identities:
        return workspace.identities[pose_count]
    wp = _runtime.init_warp()
    eye = np.ascontiguousarray(np.broadcast_to(np.eye(4, dtype=np.float32), (pose_count, 4, 4)))
    identities = wp.array(eye, dtype=wp.mat44, device=model.device)
    if workspace is not None:
        workspace.identities[pose_count] = identities
    return identities


def pose_arrays(
    model: SkinModel,
    region_xforms,
    object_xforms,
    object_inverses,
    *,
    method: str = "linear",
    workspace: Workspace | None = None,
) -> PoseArrays:
    """Run the per-region kernels for one call's poses.

    Args:
        model: the skin model.
        region_xforms: shape [pose_count, region_count], Warp mat44, on the model's device.
        object_xforms, object_inverses: shape [pose_count], Warp mat44: O and O^-1.
        method: one of :data:`METHODS`; dual quaternions are formed only where the method needs them.
        workspace: the calling thread's workspace, or None for fresh differentiable buffers and plain
            launches (a ``wp.Tape`` records them).
    """
    kernels = _kernels()
    code = method_code(method)
    pose_count = int(region_xforms.shape[0])
    buffers = _region_buffers(model, pose_count, workspace)
    shape = (pose_count, model.region_count)
    combine = [model.rest_inverse, region_xforms, object_xforms, object_inverses]
    _launch(
        kernels.combine_region_xforms,
        shape,
        [*combine, buffers["skin_xforms"], buffers["skin_rows"]],
        model.device,
        workspace=workspace,
        record_key=("combine", pose_count),
    )
    if code != METHOD_LINEAR:
        _launch(
            kernels.region_dual_quaternions,
            shape,
            [model.rest_inverse, region_xforms, buffers["dq_real"], buffers["dq_dual"], buffers["stretch"]],
            model.device,
            workspace=workspace,
            record_key=("dual_quaternions", pose_count),
        )
    return PoseArrays(
        pose_count=pose_count,
        region_xforms=region_xforms,
        object_xforms=object_xforms,
        object_inverses=object_inverses,
        differentiable=workspace is None,
        **buffers,
    )


def _skin_state(model: SkinModel, poses: PoseArrays, blend, point_mask, workspace: Workspace | None):
    """The kernels' :class:`~warp_skin.kernels.SkinState`; the same object while its arrays are the same,
    so that a replayed launch need not repack it."""
    fields = {
        "indices": model.indices,
        "weights": model.weights,
        "skin_xforms": poses.skin_xforms,
        "skin_rows": poses.skin_rows,
        "dq_real": poses.dq_real,
        "dq_dual": poses.dq_dual,
        "stretch": poses.stretch,
        "object_xforms": poses.object_xforms,
        "object_inverses": poses.object_inverses,
        "blend": blend if blend is not None else model.no_floats,
        "point_mask": point_mask if point_mask is not None else model.no_ints,
    }
    key = tuple(map(id, fields.values()))
    if workspace is not None:
        cached = workspace.states.get(id(poses.skin_xforms))
        if cached is not None and cached[0] == key:
            return cached[1]
    state = _kernels().skin_state_struct(model.influence_count, *model.storage)()
    for name, value in fields.items():
        setattr(state, name, value)
    if workspace is not None:
        workspace.states[id(poses.skin_xforms)] = (key, state)
    return state


def _blend_array(model: SkinModel, method: str, blend):
    if method != "blend":
        return None
    if blend is None:
        raise UsageError('blend: method="blend" needs a per-point blend array or attribute name')
    return blend


def skin_points(
    model: SkinModel,
    poses: PoseArrays,
    out,
    *,
    method: str = "linear",
    normalize: bool = True,
    point_mask=None,
    blend=None,
    staged: bool = False,
    rest_points=None,
    workspace: Workspace | None = None,
    pool: CpuPool | None = None,
) -> None:
    """Deform the rest points by every pose into ``out``.

    Args:
        model: the skin model.
        poses: from :func:`pose_arrays` for this method.
        out: shape [pose_count, point_count], Warp vec3 on the model's device.
        method: one of :data:`METHODS`.
        normalize: divide the weights by their sum; off keeps the residual at the rest position.
        point_mask: shape [point_count], Warp int32, 1 = deform, 0 = copy; None deforms every point.
        blend: shape [point_count], Warp float32, 0 = linear ... 1 = dual quaternion (``method="blend"``).
        staged: linear blending with each block's matrices staged in shared memory (CUDA; see
            :func:`~warp_skin.kernels.skin_points_staged_kernel`), where the layout fits and no tape runs.
        rest_points: shape [pose_count, point_count], Warp vec3: each pose's own rest points (blend
            shapes applied, :func:`apply_shapes`); None: the model's, for every pose.
        workspace: the calling thread's workspace, or None under a tape (plain launches, one chunk).
        pool: CPU worker threads for concurrent point chunks; None runs one chunk in this thread.
    """
    kernels = _kernels()
    code = method_code(method)
    grouped = point_mask is not None
    layout = None
    if staged and code == METHOD_LINEAR and model.padding_cleared and not poses.differentiable and rest_points is None:
        layout = kernels.staged_layout(model.region_count, poses.pose_count, model.point_count)
    if layout is not None:
        state = _skin_state(model, poses, None, point_mask, workspace)
        _launch_staged(model, poses.pose_count, layout, bool(normalize), grouped, state, out, workspace)
        return
    if code == METHOD_LINEAR:
        row_layout = model.device.is_cuda
        kernel = kernels.skin_points_linear_kernel(
            model.influence_count, bool(normalize), grouped, model.padding_cleared, row_layout, model.storage
        )
        matrices = poses.skin_rows if row_layout else poses.skin_xforms
        stable = (model.indices, model.weights)

        def params_for(pose, first, count):
            mask = model.no_ints if point_mask is None else _view(point_mask, None, first, count, None)
            if rest_points is None:
                rest = _view(model.rest_points, None, first, count, workspace)
            else:
                rest = _view(rest_points, pose, first, count, workspace)
            return [
                rest,
                *(_view(array, None, first, count, workspace) for array in stable),
                _view(matrices, pose, 0, model.region_count, workspace),
                mask,
                _view(out, pose, first, count, None),
            ]

    else:
        state = _skin_state(model, poses, _blend_array(model, method, blend), point_mask, workspace)
        kernel = kernels.skin_points_kernel(model.influence_count, code, bool(normalize), grouped, model.storage)

        def params_for(pose, first, count):
            if rest_points is None:
                return [model.rest_points, state, pose, first, out]
            return [_view(rest_points, pose, 0, model.point_count, workspace), state, pose, first, out]

    _launch_point_chunks(kernel, model, poses.pose_count, params_for, workspace=workspace, pool=pool)


def _view(array, row: int | None, first: int, count: int, workspace: Workspace | None):
    """``array[first:first + count]`` (of row ``row`` of a 2-D array), sharing its memory and gradient;
    with a workspace, the same view object while the array is the same, so that a replayed launch need
    not repack it (pass None for arrays that change every call)."""
    key = (id(array), row, first, count)
    if workspace is not None:
        cached = workspace.views.get(key)
        if cached is not None and cached[0] is array:
            return cached[1]
    whole = array if row is None else array[row]
    view = whole if first == 0 and count == whole.shape[0] else whole[first : first + count]
    if workspace is not None:
        workspace.views[key] = (array, view)
    return view


def apply_shapes(tables: dict, shape_weights, base, out, *, normals: bool = False, workspace=None) -> None:
    """Blend shapes into ``out``: each pose's ``base`` plus its weighted offsets (normals: renormalized).

    Args:
        tables: :meth:`warp_skin.shapes.BlendShapes.upload` on the device (held by the Deformer).
        shape_weights: shape [pose_count, shape_count], Warp float32 (with ``requires_grad`` under a tape).
        base: shape [point_count], Warp vec3: the rest points (or normals).
        out: shape [pose_count, point_count], Warp vec3.
        normals: use the normal offsets and renormalize.
        workspace: the calling thread's workspace (its target-weight buffer), or None for fresh arrays.
    """
    wp, kernels = _runtime.init_warp(), _kernels()
    pose_count = int(shape_weights.shape[0])
    shape = (pose_count, tables["target_count"])
    key = ("target_weights", shape)
    if workspace is None:
        target_weights = wp.empty(shape, dtype=wp.float32, device=out.device, requires_grad=shape_weights.requires_grad)
    else:
        if key not in workspace.scratch:
            workspace.scratch[key] = wp.empty(shape, dtype=wp.float32, device=out.device)
        target_weights = workspace.scratch[key]
    if tables["target_count"]:
        wp.launch(
            kernels.blend_shape_target_weights,
            dim=shape,
            inputs=[shape_weights, *(tables[name] for name in ("shape", "lower", "position", "upper", "flags"))],
            outputs=[target_weights],
            device=out.device,
        )
    kind = "normals" if normals else "points"
    wp.launch(
        kernels.apply_blend_shapes,
        dim=(pose_count, int(base.shape[0])),
        inputs=[base, tables[f"{kind}_starts"], tables[f"{kind}_targets"], tables[f"{kind}_deltas"], target_weights],
        outputs=[out],
        device=out.device,
    )
    if normals:
        wp.launch(kernels.normalize_vectors, dim=out.shape, inputs=[out], outputs=[out], device=out.device)


def _launch_staged(model, pose_count, layout, normalize, grouped, state, out, workspace) -> None:
    """One tiled launch of the staged kernel over every pose and point."""
    kernels = _kernels()
    wp = _runtime.init_warp()
    capacity, pose_chunk, points_per_thread = layout
    kernel = kernels.skin_points_staged_kernel(
        model.influence_count, normalize, grouped, capacity, pose_chunk, points_per_thread, model.storage
    )
    # CPU launches run one thread a block unless Warp's CPU blocks are on.
    block_dim = kernels.STAGED_BLOCK_DIM if model.device.is_cuda or wp.config.enable_cpu_blocks else 1
    blocks = -(-model.point_count // (block_dim * points_per_thread))
    dim = (-(-pose_count // pose_chunk), blocks, block_dim)
    params = [model.rest_points, state, out]
    options = dict(workspace=workspace, record_key=(kernel, pose_count, block_dim), block_dim=block_dim)
    if model.device.is_cpu:
        with _CPU_TILE_LOCK:  # the CPU tile storage pointer is a module-global static
            _launch(kernel, dim, params, model.device, **options)
    else:
        _launch(kernel, dim, params, model.device, **options)


def skin_vectors(
    model: SkinModel,
    poses: PoseArrays,
    vectors,
    vector_points,
    out,
    *,
    kind: str = "normal",
    method: str = "linear",
    normalize: bool = True,
    point_mask=None,
    blend=None,
    normals=None,
) -> None:
    """Deform per-point vectors into ``out``: normals by the inverse transpose (renormalized), directions
    by the 3x3, tangents by the 3x3 then orthogonalized against the deformed ``normals`` and made unit.

    Args:
        vectors: shape [vector_count] or [1 or pose_count, vector_count], Warp vec3: the same vectors for
            every pose, or each pose's own (normals with blend shapes applied).
        vector_points: shape [vector_count], Warp int32: the point each vector belongs to.
        out: shape [pose_count, vector_count], Warp vec3.
        kind: ``"normal"``, ``"vector"`` or ``"tangent"``.
        normals: for tangents: shape like ``vectors``, Warp vec3, the same items' rest normals.
        model, poses, method, normalize, point_mask, blend: as for :func:`skin_points`.
    """
    kernels = _kernels()
    wp = _runtime.init_warp()
    kinds = {"normal": kernels.VECTOR_NORMAL, "vector": kernels.VECTOR_DIRECTION, "tangent": kernels.VECTOR_TANGENT}
    if kind not in kinds:
        raise UsageError(f"kind: {kind!r} is not 'normal', 'vector' or 'tangent'")
    if kind == "tangent" and normals is None:
        raise UsageError('kind="tangent" needs the normals (re-orthogonalized against their deformed selves)')
    code = method_code(method)
    state = _skin_state(model, poses, _blend_array(model, method, blend), point_mask, None)
    if vectors.ndim == 1:
        vectors = vectors.reshape((1, vectors.shape[0]))
    if normals is None:
        normals = wp.zeros((1, 0), dtype=wp.vec3, device=model.device)
    elif normals.ndim == 1:
        normals = normals.reshape((1, normals.shape[0]))
    wp.launch(
        kernels.deform_vectors_kernel(model.influence_count, code, bool(normalize), model.storage),
        dim=(poses.pose_count, int(vectors.shape[1])),
        inputs=[vectors, vector_points, state, kinds[kind], normals],
        outputs=[out],
        device=model.device,
    )


def skin_quaternions(
    model: SkinModel,
    poses: PoseArrays,
    quaternions,
    out,
    *,
    method: str = "linear",
    normalize: bool = True,
    point_mask=None,
    blend=None,
) -> None:
    """Rotate per-point quaternions (x, y, z, w) by each point's blended rotation into ``out``.

    Args:
        quaternions: shape [point_count], Warp quat.
        out: shape [pose_count, point_count], Warp quat.
        model, poses, method, normalize, point_mask, blend: as for :func:`skin_points`.
    """
    kernels = _kernels()
    wp = _runtime.init_warp()
    state = _skin_state(model, poses, _blend_array(model, method, blend), point_mask, None)
    wp.launch(
        kernels.deform_quaternions_kernel(model.influence_count, method_code(method), bool(normalize), model.storage),
        dim=(poses.pose_count, model.point_count),
        inputs=[quaternions, state],
        outputs=[out],
        device=model.device,
    )
