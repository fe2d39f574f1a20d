"""Skinning on a device: the skin model, made once; each call's pose data; the per-region and per-point
kernels beside the plain functions that launch them.

As mujoco_warp's ``put_model`` / ``make_data`` / ``kinematics(m, d)`` and smplx's pure ``lbs``:

- :func:`put_capture` uploads a capture and its rest points once, as a :class:`SkinModel` (indices,
  weights, rest inverses, rest points, on one device). Nothing in it changes per call.
- :func:`make_pose_data` makes the device data of calls of P poses, a :class:`PoseData` (the upload
  buffer of the region transforms, the object transforms, the per-region blend data), once per thread
  and pose count; under a tape a fresh, differentiable one a call.
- :func:`pose_arrays` fills a PoseData's blend data from its region transforms, in one small kernel per
  method; :func:`skin_points` launches the per-point kernels. Every per-call fact is an argument
  (method, normalize, group mask, blend, the output array).

Conventions: points are row vectors, ``p' = p . M`` is ``wp.vec4(p, 1.0) @ M``, matrices are row-major
with the translation in the last row, and transforms compose left to right (child first).

The per-point kernels are made per influence count K by :func:`skin_points_kernel` and friends: the K loop
is unrolled at code generation (``wp.static``), so the backward pass sees one straight-line body and the
weight normalization stays differentiable (Warp does not replay dynamic loops in the adjoint). Launch
contracts (dims, block size, layouts) are in each factory's docstring; :func:`staged_layout` picks the
staged kernel's layout. CPU launches run in point chunks on a pool (:mod:`warp_skin.device.launching`,
whose thread-safety rules every launch here keeps).
"""

import enum
import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from .. import _runtime
from ..errors import UsageError
from ..model.capture import Capture
from .launching import CPU_TILE_LOCK, LaunchCache, launch, launch_point_chunks, view
from .options import METHODS, SKINNING_METHODS, STORAGES, capture_storage, method_code, rest_point_array, stored_weights

__all__ = [
    "METHODS",
    "SKINNING_METHODS",
    "STORAGES",
    "FULL_STORAGE",
    "INDEX_TYPES",
    "WEIGHT_TYPES",
    "PoseData",
    "SkinModel",
    "capture_storage",
    "make_pose_data",
    "method_code",
    "pose_arrays",
    "prefer_staged",
    "put_capture",
    "regions_per_warp",
    "skin_points",
    "skin_state_struct",
    "squared_distance",
    "staged_layout",
]

METHOD_LINEAR = 0
METHOD_DUAL_QUATERNION = 1
METHOD_BLEND = 2


mat34 = wp.types.matrix(shape=(3, 4), dtype=wp.float32)
"""The first three columns of a row-vector 4x4, as rows: ``rows @ (p, 1)`` is ``(p, 1) @ M`` without w."""

# K up to this many influences is unrolled; Houdini's pCapt rarely goes past 16, but a capture may.
_MAX_UNROLL = 64


# --- the skin state and the per-point transforms ----------------------------------------------


@functools.cache
def _blend_scales_func(normalize: bool):
    """(scale of the blended influences, weight left at the rest pose) for a point's weight sum."""

    @wp.func
    def blend_scales(weight_sum: float):
        """Normalized: 1/sum and no residual (a zero sum stays at rest); else 1 and the residual 1 - sum."""
        if wp.static(normalize):
            has_weight = weight_sum > 0.0
            safe_sum = wp.where(has_weight, weight_sum, 1.0)
            return wp.where(has_weight, 1.0 / safe_sum, 0.0), wp.where(has_weight, 0.0, 1.0)
        return 1.0, 1.0 - weight_sum

    return blend_scales


INDEX_TYPES = {"int32": wp.int32, "uint16": wp.uint16, "uint8": wp.uint8}
"""How a capture's region indices may be stored on the device (see :func:`skin_state_struct`)."""

WEIGHT_TYPES = {"float32": wp.float32, "unorm16": wp.uint16, "float16": wp.float16}
"""How its weights may be stored: float32; unorm16 (w = q / 65535, for 0 <= w <= 1); IEEE half."""

UNORM16_SCALE = 1.0 / 65535.0

FULL_STORAGE = ("int32", "float32")
"""int32 indices (-1 allowed), float32 weights: what a tape needs."""


@functools.cache
def skin_state_struct(influence_count: int, index_type: str = "int32", weight_type: str = "float32"):
    """What every per-point kernel reads: the capture on the device and the per-pose region data.

    A struct per K and storage: each point's K indices and K weights are one vector each
    (``index_type`` / ``weight_type``, keys of :data:`INDEX_TYPES` / :data:`WEIGHT_TYPES`), read in one
    load (on the CPU faster than K scalar loads of a 2-D array: benchmarks/RESULTS.md). The
    kernels read them through :func:`stored_index` and :func:`stored_weight`, so the arithmetic stays
    float32 whatever the storage. Unsigned indices cannot hold -1: compact captures are uploaded with
    cleared padding (region 0, weight 0).

    Fields:
        indices: [point_count] vector(K, index type), the region of each influence.
        weights: [point_count] vector(K, weight type), 0 where unused.
        skin_xforms: [pose_count, region_count] mat44, O . C . X . O^-1.
        skin_rows: [pose_count, region_count] mat34, the same, columns 0-2 as rows.
        dq_real, dq_dual: [pose_count, region_count] quat, C . X as a unit dual quaternion.
        stretch: [pose_count, region_count] mat33, the symmetric stretch of C . X.
        object_xforms, object_inverses: [pose_count] mat44, the skin object's transform O and O^-1.
        blend: [point_count] float32, 0 = linear ... 1 = dual quaternion; or empty.
        point_mask: [point_count] int32, 1 = deform, 0 = copy; or empty (all).
    """
    annotations = {
        "indices": wp.array(dtype=wp.types.vector(influence_count, INDEX_TYPES[index_type])),
        "weights": wp.array(dtype=wp.types.vector(influence_count, WEIGHT_TYPES[weight_type])),
        "skin_xforms": wp.array2d(dtype=wp.mat44),
        "skin_rows": wp.array2d(dtype=mat34),
        "dq_real": wp.array2d(dtype=wp.quat),
        "dq_dual": wp.array2d(dtype=wp.quat),
        "stretch": wp.array2d(dtype=wp.mat33),
        "object_xforms": wp.array(dtype=wp.mat44),
        "object_inverses": wp.array(dtype=wp.mat44),
        "blend": wp.array(dtype=wp.float32),
        "point_mask": wp.array(dtype=wp.int32),
    }
    name = f"SkinState_{influence_count}_{index_type}_{weight_type}"
    namespace = {"__annotations__": annotations, "__module__": __name__, "__qualname__": name, "__doc__": name}
    return wp.struct(type(name, (), namespace))


@wp.func
def stored_index(raw: wp.int32):
    """A stored region index as int32."""
    return raw


@wp.func
def stored_index(raw: wp.uint16):  # noqa: F811 (a Warp overload)
    """A stored region index as int32."""
    return wp.int32(raw)


@wp.func
def stored_index(raw: wp.uint8):  # noqa: F811 (a Warp overload)
    """A stored region index as int32."""
    return wp.int32(raw)


@wp.func
def stored_weight(raw: wp.float32):
    """A stored weight as float32."""
    return raw


@wp.func
def stored_weight(raw: wp.uint16):  # noqa: F811 (a Warp overload)
    """A unorm16 weight as float32."""
    return wp.float32(raw) * UNORM16_SCALE


@wp.func
def stored_weight(raw: wp.float16):  # noqa: F811 (a Warp overload)
    """A half-precision weight as float32."""
    return wp.float32(raw)


@functools.cache
def _point_transform_func(influence_count: int, method: int, normalize: bool, storage: tuple = FULL_STORAGE):
    """The blended per-point transform for K = influence_count, a METHOD_* constant, the normalize mode and
    the capture's storage (index type, weight type)."""
    blend_scales = _blend_scales_func(normalize)
    state_type = skin_state_struct(influence_count, *storage)

    def linear_transform(state: state_type, pose: int, point: int):
        """The point's linear-blend matrix sum_k w_k (O C X O^-1)_k, normalized or with the residual at rest."""
        blended = wp.mat44(0.0)
        weight_sum = 0.0
        regions = state.indices[point]
        weights = state.weights[point]
        for k in range(wp.static(influence_count)):
            region = stored_index(regions[k])
            weight = wp.where(region >= 0, stored_weight(weights[k]), 0.0)
            blended += weight * state.skin_xforms[pose, wp.max(region, 0)]
            weight_sum += weight
        scale, residual = blend_scales(weight_sum)
        return scale * blended + residual * wp.identity(n=4, dtype=float)

    linear_transform = wp.func(linear_transform)

    def dual_quaternion_transform(state: state_type, pose: int, point: int):
        """The point's dual-quaternion-blend matrix O . S_blend . DQ_blend . O^-1 (row vectors)."""
        # Unused pairs come after the used ones, so the first pair is the point's first influence.
        regions = state.indices[point]
        weights = state.weights[point]
        pivot = state.dq_real[pose, wp.max(stored_index(regions[0]), 0)]
        real = wp.quat(0.0, 0.0, 0.0, 0.0)
        dual = wp.quat(0.0, 0.0, 0.0, 0.0)
        blended_stretch = wp.mat33(0.0)
        weight_sum = 0.0
        for k in range(wp.static(influence_count)):
            raw_region = stored_index(regions[k])
            region = wp.max(raw_region, 0)
            weight = wp.where(raw_region >= 0, stored_weight(weights[k]), 0.0)
            rotation = state.dq_real[pose, region]
            signed = wp.where(wp.dot(rotation, pivot) < 0.0, -weight, weight)
            real += signed * rotation
            dual += signed * state.dq_dual[pose, region]
            blended_stretch += weight * state.stretch[pose, region]
            weight_sum += weight
        scale, residual = blend_scales(weight_sum)
        # The residual weight keeps the rest pose: the identity dual quaternion, on the pivot's hemisphere.
        identity_sign = wp.where(pivot[3] < 0.0, -1.0, 1.0)
        real = scale * real + wp.quat(0.0, 0.0, 0.0, residual * identity_sign)
        dual = scale * dual
        blended_stretch = scale * blended_stretch + residual * wp.identity(n=3, dtype=float)
        norm = wp.length(real)
        has_rotation = norm > 0.0
        inverse_norm = wp.where(has_rotation, 1.0 / wp.where(has_rotation, norm, 1.0), 0.0)
        real = wp.where(has_rotation, real * inverse_norm, wp.quat_identity())
        dual = dual * inverse_norm
        translation_quat = 2.0 * (dual * wp.quat_inverse(real))
        translation = wp.vec3(translation_quat[0], translation_quat[1], translation_quat[2])
        # quat_to_matrix rotates column vectors; its transpose rotates row vectors.
        linear = blended_stretch @ wp.transpose(wp.quat_to_matrix(real))
        return state.object_xforms[pose] @ affine_from(linear, translation) @ state.object_inverses[pose]

    dual_quaternion_transform = wp.func(dual_quaternion_transform)

    def point_transform(state: state_type, pose: int, point: int):
        """The point's deformation matrix under the method: linear, dual quaternion, or their blend."""
        if wp.static(method == METHOD_LINEAR):
            return linear_transform(state, pose, point)
        dual_quaternion = dual_quaternion_transform(state, pose, point)
        if wp.static(method == METHOD_DUAL_QUATERNION):
            return dual_quaternion
        amount = state.blend[point]
        return (1.0 - amount) * linear_transform(state, pose, point) + amount * dual_quaternion

    return wp.func(point_transform)


def _specialized(kernel_function, backward: bool = True):
    """A Warp kernel in a module of its own, so each (K, method) specialization compiles separately.

    ``backward=False`` leaves out the adjoint, for kernels never run under a tape: it compiles faster.
    """
    options = {"max_unroll": _MAX_UNROLL, "enable_backward": backward}
    return wp.kernel(kernel_function, module="unique", module_options=options)


@functools.cache
def skin_points_kernel(
    influence_count: int,
    method: int = METHOD_DUAL_QUATERNION,
    normalize: bool = True,
    grouped: bool = False,
    storage: tuple = FULL_STORAGE,
):
    """The point-deforming kernel of the dual quaternion and blend methods (METHOD_*; linear blending has
    :func:`skin_points_linear_kernel`) for K, normalize mode, grouping and storage.

    Launch: ``dim = count`` (1-D), one pose (``pose``) over the points ``point_offset .. point_offset +
    count``; on the CPU with ``block_dim=1``, one launch per chunk of points, chunks run concurrently.
    """
    point_transform = _point_transform_func(influence_count, method, normalize, storage)
    state_type = skin_state_struct(influence_count, *storage)

    def skin_points(
        rest_points: wp.array(dtype=wp.vec3),
        state: state_type,
        pose: int,
        point_offset: int,
        # outputs
        deformed: wp.array2d(dtype=wp.vec3),
    ):
        """Deform the points of one pose; with a group, points outside it are copied unchanged."""
        point = wp.tid() + point_offset
        rest = rest_points[point]
        if wp.static(grouped):
            if state.point_mask[point] == 0:
                deformed[pose, point] = rest
                return
        q = wp.vec4(rest[0], rest[1], rest[2], 1.0) @ point_transform(state, pose, point)
        deformed[pose, point] = wp.vec3(q[0], q[1], q[2])

    return _specialized(skin_points)


def linear_array_types(influence_count: int, storage: tuple, row_layout: bool) -> tuple:
    """The array types the linear kernels take: (per-point region indices, per-point weights, the pose's
    region matrices: ``mat34`` rows or row-vector ``mat44``)."""
    index_type, weight_type = storage
    return (
        wp.array(dtype=wp.types.vector(influence_count, INDEX_TYPES[index_type])),
        wp.array(dtype=wp.types.vector(influence_count, WEIGHT_TYPES[weight_type])),
        wp.array(dtype=mat34 if row_layout else wp.mat44),
    )


def linear_chunk_views(
    model, data, rest_points, point_mask, row_layout: bool, pose: int, first: int, count: int, cache
) -> list:
    """The linear kernels' first five arguments for one pose's chunk of points: views of the rest points
    (the pose's own with blend shapes), indices, weights, the pose's matrices and the group mask."""
    mask = model.no_ints if point_mask is None else view(point_mask, None, first, count, None)
    if rest_points is None:
        rest = view(model.rest_points, None, first, count, cache)
    else:
        rest = view(rest_points, pose, first, count, cache)
    matrices = data.skin_rows if row_layout else data.skin_xforms
    return [
        rest,
        view(model.indices, None, first, count, cache),
        view(model.weights, None, first, count, cache),
        view(matrices, pose, 0, model.region_count, cache),
        mask,
    ]


@functools.cache
def skin_points_linear_kernel(
    influence_count: int,
    normalize: bool = True,
    grouped: bool = False,
    padding_cleared: bool = False,
    row_layout: bool = False,
    storage: tuple = FULL_STORAGE,
):
    """Linear blend skinning of points, the hot path, for K, normalize mode, grouping and storage.

    Its arguments are 1-D views of one pose and one chunk of points, not a struct of 2-D arrays with
    offsets: on the CPU each of those costs time (measured in benchmarks/RESULTS.md).

    Launch: ``dim = count`` (1-D), the chunk's points: ``rest_points``, ``indices``, ``weights``,
    ``point_mask`` (or empty) and ``deformed`` are views of those points (``deformed`` of one pose's
    row), ``blend_matrices`` the pose's row of region matrices. On the CPU with ``block_dim=1``, one
    launch per chunk, chunks run concurrently. ``padding_cleared``: unused pairs were uploaded as (region
    0, weight 0), so no per-influence index test; right only where no weight gradient is wanted for them.
    ``row_layout``: the matrices are ``mat34`` rows (the faster form on CUDA), else row-vector ``mat44``.
    """
    blend_scales = _blend_scales_func(normalize)
    index_array, weight_array, matrix_array = linear_array_types(influence_count, storage, row_layout)

    def skin_points_linear(
        rest_points: wp.array(dtype=wp.vec3),
        indices: index_array,
        weights: weight_array,
        blend_matrices: matrix_array,
        point_mask: wp.array(dtype=wp.int32),
        # outputs
        deformed: wp.array(dtype=wp.vec3),
    ):
        """Deform one pose's points; with a group, points outside it are copied unchanged."""
        point = wp.tid()
        rest = rest_points[point]
        if wp.static(grouped):
            if point_mask[point] == 0:
                deformed[point] = rest
                return
        rest_h = wp.vec4(rest[0], rest[1], rest[2], 1.0)
        # Transform the point by each influence and blend the results: fewer flops than blending the 4x4s
        # first, and the same sum.
        moved = wp.vec3(0.0)
        weight_sum = 0.0
        regions = indices[point]
        point_weights = weights[point]
        for k in range(wp.static(influence_count)):
            region = stored_index(regions[k])
            weight = stored_weight(point_weights[k])
            if wp.static(not padding_cleared):
                weight = wp.where(region >= 0, weight, 0.0)
                region = wp.max(region, 0)
            if wp.static(row_layout):
                moved += weight * (blend_matrices[region] @ rest_h)
            else:
                q = rest_h @ blend_matrices[region]
                moved += weight * wp.vec3(q[0], q[1], q[2])
            weight_sum += weight
        scale, residual = blend_scales(weight_sum)
        deformed[point] = scale * moved + residual * rest

    return _specialized(skin_points_linear)


STAGED_BLOCK_DIM = 256
"""Threads a block of the staged kernel on CUDA (and on the CPU with ``wp.config.enable_cpu_blocks``)."""

STAGED_SHARED_BYTES = 24576
"""Shared memory a block's staged matrices of one pose may take: 512 regions."""

STAGED_POSES_SHARED_BYTES = 49152
"""Shared memory a block's staged matrices of several poses may take (a block's static limit, 48 KiB):
16 poses of 64 regions."""

STAGED_MAX_POSE_CHUNK = 16
"""Poses a block of the staged kernel stages at most."""

STAGED_FOUR_POINTS_FROM = 4_000_000
"""From this many points a one-pose staged launch gives each thread 4 points (see :func:`staged_layout`)."""


def staged_layout(region_count: int, pose_count: int, point_count: int) -> tuple[int, int, int] | None:
    """(region capacity, pose chunk, points per thread) for :func:`skin_points_staged_kernel`, or None when
    the regions do not fit in shared memory.

    The capacity is R rounded up to 16 and the chunk a power of two up to :data:`STAGED_MAX_POSE_CHUNK`, so
    few variants compile. Many poses run best at 16 poses a block (as many as
    :data:`STAGED_POSES_SHARED_BYTES` holds) and, from 8 poses a block, 2 points a thread (each block's
    tile load then serves twice the points); one pose at 4 points a thread from
    :data:`STAGED_FOUR_POINTS_FROM` points (more threads hide the tile load below that). Measured on an
    H200: benchmarks/RESULTS.md.
    """
    capacity = -(-max(region_count, 1) // 16) * 16
    if STAGED_SHARED_BYTES // (capacity * 48) < 1:  # a 3x4 float32 matrix is 48 bytes
        return None
    fits = STAGED_POSES_SHARED_BYTES // (capacity * 48)
    chunk = 1
    while chunk * 2 <= min(STAGED_MAX_POSE_CHUNK, fits) and chunk < pose_count:
        chunk *= 2
    points_per_thread = 1
    if chunk == 1 and point_count >= STAGED_FOUR_POINTS_FROM:
        points_per_thread = 4
    elif chunk >= 8:
        points_per_thread = 2
    return capacity, chunk, points_per_thread


SCATTERED_REGIONS_PER_WARP = 16
"""Above this many distinct regions read by 32 consecutive points (one CUDA warp), influences count as
scattered: the gather kernel's reads no longer share cache lines (real skins read 5-6, random ones 56)."""


def prefer_staged(on_cuda: bool, pose_count: int, scattered: bool) -> bool:
    """Whether the staged kernel is the faster on this layout, as measured on CUDA (the figures are in
    benchmarks/RESULTS.md): on CUDA, for many poses (mesh-ordered or not) and for one pose of scattered
    influences; the gather kernel for one pose of a mesh-ordered skin. Never on the CPU, where the staged
    kernel is far slower."""
    return on_cuda and (pose_count > 1 or scattered)


def regions_per_warp(indices, windows: int = 256) -> float:
    """The mean number of distinct regions that 32 consecutive points read, over up to ``windows``
    windows spread through the points (numpy ``indices`` of shape [point_count, K], -1 unused)."""
    import numpy as np

    count = len(indices) // 32
    if count == 0:
        return float(len(np.unique(indices[indices >= 0]))) if len(indices) else 0.0
    starts = np.linspace(0, count - 1, min(windows, count)).astype(np.int64) * 32
    sizes = [len(np.unique(block[block >= 0])) for block in (indices[s : s + 32] for s in starts)]
    return float(np.mean(sizes))


@functools.cache
def skin_points_staged_kernel(
    influence_count: int,
    normalize: bool,
    grouped: bool,
    region_capacity: int,
    pose_chunk: int,
    points_per_thread: int,
    storage: tuple = FULL_STORAGE,
):
    """LBS for CUDA with each block's blend matrices staged in shared memory (launched tiled).

    Reading four of R 3x4 matrices per point from global memory is a scattered gather; from shared memory
    it is one tile load a block. A block stages ``pose_chunk`` poses (``skin_rows`` rows; a tile past the
    last pose or region reads as zeros) and each thread reads its points' indices and weights once for
    all of them. Unused pairs must have been uploaded as (region 0, weight 0); never under a tape.

    Launch: ``dim = (ceil(pose_count / pose_chunk), ceil(point_count / (block_dim * points_per_thread)),
    block_dim)``, ``block_dim = STAGED_BLOCK_DIM`` (1 on the CPU unless CPU blocks are on); the layout
    from :func:`staged_layout`. On the CPU a tiled kernel keeps its tile storage in a module-global
    static, so its launches must not run concurrently.
    """
    blend_scales = _blend_scales_func(normalize)
    index_vector = wp.types.vector(influence_count, wp.int32)
    weight_vector = wp.types.vector(influence_count, wp.float32)
    state_type = skin_state_struct(influence_count, *storage)

    def skin_points_staged(
        rest_points: wp.array(dtype=wp.vec3),
        state: state_type,
        # outputs
        deformed: wp.array2d(dtype=wp.vec3),
    ):
        """Deform a block of points for a chunk of poses; with a group, points outside it are copied."""
        chunk, block, lane = wp.tid()
        first_pose = chunk * wp.static(pose_chunk)
        rows = wp.tile_load(
            state.skin_rows, shape=(pose_chunk, region_capacity), offset=(first_pose, 0), storage="shared"
        )
        pose_count = state.skin_rows.shape[0]
        for step in range(wp.static(points_per_thread)):
            point = (block * wp.static(points_per_thread) + step) * wp.block_dim() + lane
            if point < rest_points.shape[0]:
                rest = rest_points[point]
                moves = True
                if wp.static(grouped):
                    moves = state.point_mask[point] != 0
                stored_regions = state.indices[point]
                stored_weights = state.weights[point]
                regions = index_vector()
                weights = weight_vector()
                weight_sum = 0.0
                for k in range(wp.static(influence_count)):
                    regions[k] = stored_index(stored_regions[k])
                    weights[k] = stored_weight(stored_weights[k])
                    weight_sum += weights[k]
                scale, residual = blend_scales(weight_sum)
                rest_h = wp.vec4(rest[0], rest[1], rest[2], 1.0)
                for q in range(wp.static(pose_chunk)):
                    pose = first_pose + q
                    if pose < pose_count:
                        moved = wp.vec3(0.0)
                        for k in range(wp.static(influence_count)):
                            moved += weights[k] * (wp.tile_extract(rows, q, regions[k]) @ rest_h)
                        deformed[pose, point] = wp.where(moves, scale * moved + residual * rest, rest)

    # Never under a tape (the gather kernel runs there), so no adjoint: it compiles far faster without
    # (K = 16 at 8 poses for sm_90: 6 s against 76 s).
    return _specialized(skin_points_staged, backward=False)


@wp.kernel
def squared_distance_loss(
    points: wp.array(dtype=wp.vec3),
    targets: wp.array(dtype=wp.vec3),
    # outputs
    loss: wp.array(dtype=wp.float32),
):
    """loss[0] += |points[i] - targets[i]|^2, summed over the points (a differentiable fitting loss)."""
    i = wp.tid()
    wp.atomic_add(loss, 0, wp.length_sq(points[i] - targets[i]))


# --- the model ------------------------------------------------------------------------------------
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

    device: wp.Device
    indices: wp.array
    weights: wp.array
    rest_inverse: wp.array
    rest_points: wp.array
    padding_cleared: bool
    storage: tuple[str, str]
    no_floats: wp.array
    no_ints: wp.array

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
    used = capture.indices >= 0
    indices = capture.indices if requires_grad else np.where(used, capture.indices, 0)
    # One vector of K a point (see skin_state_struct).
    k = capture.max_influences
    index_dtype = wp.types.vector(k, INDEX_TYPES[index_type])
    weight_dtype = wp.types.vector(k, WEIGHT_TYPES[weight_type])
    return SkinModel(
        device=device,
        indices=wp.array(indices.astype(index_type), dtype=index_dtype, device=device),  # numpy's names
        weights=wp.array(
            stored_weights(np.where(used, capture.weights, 0.0), weight_type),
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


# --- poses ----------------------------------------------------------------------------------------
@wp.kernel
def combine_region_xforms(
    rest_inverse: wp.array(dtype=wp.mat44),
    region_xforms: wp.array2d(dtype=wp.mat44),
    object_xforms: wp.array(dtype=wp.mat44),
    object_inverses: wp.array(dtype=wp.mat44),
    # outputs
    skin_xforms: wp.array2d(dtype=wp.mat44),
    skin_rows: wp.array2d(dtype=mat34),
):
    """Per pose and region, the linear-blend matrix O . C . X . O^-1 (row vectors), formed once per call.

    Launch: ``dim = (pose_count, region_count)``.
    """
    pose, region = wp.tid()
    m = object_xforms[pose] @ rest_inverse[region] @ region_xforms[pose, region] @ object_inverses[pose]
    skin_xforms[pose, region] = m
    # The same matrix as three rows of (column j of m): on CUDA `rows @ (p, 1)` runs faster than
    # `(p, 1) @ m`; on the CPU the 4x4 form is faster.
    skin_rows[pose, region] = mat34(
        m[0, 0], m[1, 0], m[2, 0], m[3, 0],
        m[0, 1], m[1, 1], m[2, 1], m[3, 1],
        m[0, 2], m[1, 2], m[2, 2], m[3, 2],
    )  # fmt: skip


@wp.func
def upper3(m: wp.mat44):
    """The upper-left 3x3 block of a 4x4."""
    return wp.mat33(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@wp.func
def affine_from(linear: wp.mat33, translation: wp.vec3):
    """The row-vector 4x4 ``p . linear + translation``."""
    return wp.mat44(
        linear[0, 0], linear[0, 1], linear[0, 2], 0.0,
        linear[1, 0], linear[1, 1], linear[1, 2], 0.0,
        linear[2, 0], linear[2, 1], linear[2, 2], 0.0,
        translation[0], translation[1], translation[2], 1.0,
    )  # fmt: skip


@wp.kernel
def region_dual_quaternions(
    rest_inverse: wp.array(dtype=wp.mat44),
    region_xforms: wp.array2d(dtype=wp.mat44),
    # outputs
    dq_real: wp.array2d(dtype=wp.quat),
    dq_dual: wp.array2d(dtype=wp.quat),
    stretch: wp.array2d(dtype=wp.mat33),
):
    """Per pose and region, C . X split as p . S . R + t: a unit dual quaternion (R, t) and the stretch S.

    Launch: ``dim = (pose_count, region_count)``.
    """
    pose, region = wp.tid()
    m = rest_inverse[region] @ region_xforms[pose, region]
    # Row vectors: p . A = p . S . R. In column form A^T = U diag(sigma) V^T = (U V^T)(V diag(sigma) V^T),
    # the polar decomposition: U V^T is the proper rotation, V diag(sigma) V^T the symmetric stretch.
    u, sigma, v = wp.svd3(wp.transpose(upper3(m)))
    rotation = wp.quat_from_matrix(u @ wp.transpose(v))
    translation = wp.vec3(m[3, 0], m[3, 1], m[3, 2])
    dq_real[pose, region] = rotation
    dq_dual[pose, region] = 0.5 * (wp.quat(translation[0], translation[1], translation[2], 0.0) * rotation)
    stretch[pose, region] = v @ wp.diag(sigma) @ wp.transpose(v)


# --- each call's pose data ------------------------------------------------------------------------
class Scratch(enum.Enum):
    """What a :meth:`PoseData.buffer` holds within a call: a result on its way to the host, or a
    kernel's output that the next kernel of the call reads."""

    RESULT = enum.auto()  # points, vectors or quaternions copied to the caller's host array
    NORMALS_RESULT = enum.auto()  # the normals of a points-and-normals call
    SHAPED_POINTS = enum.auto()  # each pose's rest points with the blend shapes applied
    SHAPED_NORMALS = enum.auto()  # each pose's rest normals with the shapes' normal offsets
    TARGET_WEIGHTS = enum.auto()  # each pose's blend-shape target weights
    MUSH_LINEAR = enum.auto()  # Delta Mush's linear pass, before its smoothing


@dataclass(eq=False)
class PoseData:
    """The device data of calls of P poses through one :class:`SkinModel` (as mujoco_warp's ``Data``).

    Made by :func:`make_pose_data`, once per thread and pose count (reused call after call: no
    allocation, and launches recorded against its arrays stay valid), or fresh for one call under a tape.
    A call writes its region transforms into ``region_xforms`` (or points it at the caller's Warp array)
    and its object transforms into ``object_xforms`` / ``object_inverses``; :func:`pose_arrays` then
    fills the blend data the per-point kernels read.

    Attributes:
        pose_count: P.
        differentiable: fresh arrays that require gradients (a tape records this call).
        upload: shape [P, region_count], mat44: the buffer a call's numpy region transforms go into.
        upload_host: on the CPU, a numpy view of ``upload`` ([P, region_count, 4, 4] float32), else None.
        identities: shape [P], mat44 identities: the object transforms when a call gives none.
        region_xforms: shape [P, region_count], mat44; this call's region world transforms X.
        object_xforms, object_inverses: shape [P], mat44; the skin object's transform O and O^-1.
        skin_xforms: shape [P, region_count], mat44; O . C . X . O^-1.
        skin_rows: shape [P, region_count], mat34; the same, columns 0-2 as rows (the CUDA layout).
        dq_real, dq_dual, stretch: shape [P, region_count]; C . X as a unit dual quaternion and a
            stretch (filled for the dual quaternion and blend methods only).
        state, state_fields: the kernels' skin state struct made for these arrays and the arrays it holds
            (remade when one changes), so that a replayed launch need not repack it.
        outputs: (:class:`Scratch`, items, dtype) -> device buffer, for results copied to the host or fed
            to the next kernel within a call (blend-shaped points, Delta Mush's linear pass).
    """

    pose_count: int
    differentiable: bool
    upload: wp.array
    upload_host: np.ndarray | None
    identities: wp.array
    region_xforms: wp.array
    object_xforms: wp.array
    object_inverses: wp.array
    skin_xforms: wp.array
    skin_rows: wp.array
    dq_real: wp.array
    dq_dual: wp.array
    stretch: wp.array
    state: object = None  # the skin state struct (a Warp struct instance), see skin_points
    state_fields: tuple = ()
    outputs: dict[tuple, wp.array] | None = None

    def buffer(self, purpose: Scratch, items: int, dtype):
        """A device buffer of shape [pose_count, items] kept for ``purpose`` (fresh when differentiable)."""
        if self.differentiable:
            return wp.empty((self.pose_count, items), dtype=dtype, device=self.upload.device, requires_grad=True)
        if self.outputs is None:
            self.outputs = {}
        key = (purpose, items, dtype)
        if key not in self.outputs:
            self.outputs[key] = wp.empty((self.pose_count, items), dtype=dtype, device=self.upload.device)
        return self.outputs[key]


def make_pose_data(model: SkinModel, pose_count: int, *, differentiable: bool = False) -> PoseData:
    """The device data of calls of ``pose_count`` poses through ``model`` (see :class:`PoseData`)."""
    _runtime.init_warp()
    device, shape = model.device, (pose_count, model.region_count)

    def per_region(dtype):
        return wp.empty(shape, dtype=dtype, device=device, requires_grad=differentiable)

    upload = wp.empty(shape, dtype=wp.mat44, device=device)
    upload_host = upload.numpy().reshape(pose_count, model.region_count, 4, 4) if device.is_cpu else None
    eye = np.ascontiguousarray(np.broadcast_to(np.eye(4, dtype=np.float32), (pose_count, 4, 4)))
    identities = wp.array(eye, dtype=wp.mat44, device=device)
    return PoseData(
        pose_count=pose_count,
        differentiable=differentiable,
        upload=upload,
        upload_host=upload_host,
        identities=identities,
        region_xforms=upload,
        object_xforms=identities,
        object_inverses=identities,
        skin_xforms=per_region(wp.mat44),
        skin_rows=per_region(mat34),
        dq_real=per_region(wp.quat),
        dq_dual=per_region(wp.quat),
        stretch=per_region(wp.mat33),
    )


def pose_arrays(model: SkinModel, data: PoseData, *, method: str = "linear", cache: LaunchCache | None = None) -> None:
    """Run the per-region kernels of one call: ``data``'s blend data from its region and object transforms.

    Args:
        model: the skin model.
        data: the call's pose data, its ``region_xforms`` and object transforms set.
        method: one of :data:`SKINNING_METHODS`; dual quaternions are formed only where the method needs them.
        cache: the calling thread's launch cache, or None for plain launches (a ``wp.Tape`` records them).
    """
    code = method_code(method)
    shape = (data.pose_count, model.region_count)
    combine = [model.rest_inverse, data.region_xforms, data.object_xforms, data.object_inverses]
    launch(
        combine_region_xforms,
        shape,
        [*combine, data.skin_xforms, data.skin_rows],
        model.device,
        cache=cache,
        record_key=("combine", data.pose_count),
    )
    if code != METHOD_LINEAR:
        launch(
            region_dual_quaternions,
            shape,
            [model.rest_inverse, data.region_xforms, data.dq_real, data.dq_dual, data.stretch],
            model.device,
            cache=cache,
            record_key=("dual_quaternions", data.pose_count),
        )


def skin_state(model: SkinModel, data: PoseData, blend, point_mask):
    """The kernels' skin state struct (:func:`skin_state_struct`) over the model and ``data``; the same
    object while its arrays are the same, so that a replayed launch need not repack it."""
    fields = {
        "indices": model.indices,
        "weights": model.weights,
        "skin_xforms": data.skin_xforms,
        "skin_rows": data.skin_rows,
        "dq_real": data.dq_real,
        "dq_dual": data.dq_dual,
        "stretch": data.stretch,
        "object_xforms": data.object_xforms,
        "object_inverses": data.object_inverses,
        "blend": blend if blend is not None else model.no_floats,
        "point_mask": point_mask if point_mask is not None else model.no_ints,
    }
    values = tuple(fields.values())
    if data.state is not None and len(values) == len(data.state_fields):
        if all(a is b for a, b in zip(values, data.state_fields, strict=True)):
            return data.state
    state = skin_state_struct(model.influence_count, *model.storage)()
    for name, value in fields.items():
        setattr(state, name, value)
    data.state, data.state_fields = state, values
    return state


def blend_array(method: str, blend):
    """The per-point blend array a method reads (None but for ``"blend"``, which needs one)."""
    if method != "blend":
        return None
    if blend is None:
        raise UsageError('blend: method="blend" needs a per-point blend array or attribute name')
    return blend


def skin_points(
    model: SkinModel,
    data: PoseData,
    out,
    *,
    method: str = "linear",
    normalize: bool = True,
    point_mask=None,
    blend=None,
    staged: bool = False,
    rest_points=None,
    cache: LaunchCache | None = None,
    pool=None,
) -> None:
    """Deform the rest points by every pose into ``out``.

    Args:
        model: the skin model.
        data: the call's pose data, after :func:`pose_arrays` for this method.
        out: shape [pose_count, point_count], Warp vec3 on the model's device.
        method: one of :data:`SKINNING_METHODS`.
        normalize: divide the weights by their sum; off keeps the residual at the rest position.
        point_mask: shape [point_count], Warp int32, 1 = deform, 0 = copy; None deforms every point.
        blend: shape [point_count], Warp float32, 0 = linear ... 1 = dual quaternion (``method="blend"``).
        staged: linear blending with each block's matrices staged in shared memory (CUDA; see
            :func:`skin_points_staged_kernel`), where the layout fits and no tape runs.
        rest_points: shape [pose_count, point_count], Warp vec3: each pose's own rest points (blend
            shapes applied, :func:`warp_skin.device.shapes.apply_shapes`); None: the model's, for every pose.
        cache: the calling thread's launch cache, or None under a tape (plain launches, one chunk).
        pool: a :class:`~warp_skin.device.launching.CpuPool` for concurrent CPU point chunks; None runs
            one chunk in this thread.
    """
    code = method_code(method)
    grouped = point_mask is not None
    layout = None
    if staged and code == METHOD_LINEAR and model.padding_cleared and not data.differentiable and rest_points is None:
        layout = staged_layout(model.region_count, data.pose_count, model.point_count)
    if layout is not None:
        state = skin_state(model, data, None, point_mask)
        _launch_staged(model, data.pose_count, layout, bool(normalize), grouped, state, out, cache)
        return
    if code == METHOD_LINEAR:
        row_layout = model.device.is_cuda
        kernel = skin_points_linear_kernel(
            model.influence_count, bool(normalize), grouped, model.padding_cleared, row_layout, model.storage
        )

        def params_for(pose, first, count):
            inputs = linear_chunk_views(model, data, rest_points, point_mask, row_layout, pose, first, count, cache)
            return [*inputs, view(out, pose, first, count, None)]

    else:
        state = skin_state(model, data, blend_array(method, blend), point_mask)
        kernel = skin_points_kernel(model.influence_count, code, bool(normalize), grouped, model.storage)

        def params_for(pose, first, count):
            if rest_points is None:
                return [model.rest_points, state, pose, first, out]
            return [view(rest_points, pose, 0, model.point_count, cache), state, pose, first, out]

    launch_point_chunks(kernel, model.device, model.point_count, data.pose_count, params_for, cache=cache, pool=pool)


def _launch_staged(model, pose_count, layout, normalize, grouped, state, out, cache) -> None:
    """One tiled launch of the staged kernel over every pose and point."""
    capacity, pose_chunk, points_per_thread = layout
    kernel = skin_points_staged_kernel(
        model.influence_count, normalize, grouped, capacity, pose_chunk, points_per_thread, model.storage
    )
    # CPU launches run one thread a block unless Warp's CPU blocks are on.
    block_dim = STAGED_BLOCK_DIM if model.device.is_cuda or wp.config.enable_cpu_blocks else 1
    blocks = -(-model.point_count // (block_dim * points_per_thread))
    dim = (-(-pose_count // pose_chunk), blocks, block_dim)
    params = [model.rest_points, state, out]
    options = dict(cache=cache, record_key=(kernel, pose_count, block_dim), block_dim=block_dim)
    if model.device.is_cpu:
        with CPU_TILE_LOCK:  # the CPU tile storage pointer is a module-global static
            launch(kernel, dim, params, model.device, **options)
    else:
        launch(kernel, dim, params, model.device, **options)


def squared_distance(points, targets, loss) -> None:
    """Add sum |points[i] - targets[i]|^2 into ``loss[0]`` (a differentiable fitting loss under ``wp.Tape``).

    Args:
        points, targets: shape [point_count], Warp vec3 on one device.
        loss: shape [1], Warp float32 (zeroed by the caller; ``requires_grad`` for a tape).
    """
    wp.launch(squared_distance_loss, dim=points.shape[0], inputs=[points, targets], outputs=[loss], device=loss.device)
