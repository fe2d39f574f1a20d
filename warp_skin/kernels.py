"""Every Warp kernel and function of warp_skin, each with its launch contract; nothing else.

Conventions: points are row vectors, ``p' = p . M`` is ``wp.vec4(p, 1.0) @ M``, matrices are row-major
with the translation in the last row, and transforms compose left to right (child first).

The per-point kernels are made per influence count K by :func:`skin_points_kernel` and friends: the K loop
is unrolled at code generation (``wp.static``), so the backward pass sees one straight-line body and the
weight normalization stays differentiable (Warp does not replay dynamic loops in the adjoint).

Launch contracts (dims, block size, layouts) are in each factory's docstring; :func:`staged_layout` picks
the staged kernel's layout. The launchers are in :mod:`warp_skin.skinning`.
"""

from __future__ import annotations

import functools
from typing import Any  # annotations a specialization replaces (see _with_state)

import warp as wp

__all__ = [
    "FULL_STORAGE",
    "INDEX_TYPES",
    "WEIGHT_TYPES",
    "skin_state_struct",
    "stored_index",
    "stored_weight",
    "mat34",
    "normalize_vectors",
    "METHOD_BLEND",
    "METHOD_DUAL_QUATERNION",
    "METHOD_LINEAR",
    "VECTOR_NORMAL",
    "VECTOR_DIRECTION",
    "VECTOR_TANGENT",
    "apply_blend_shapes",
    "blend_shape_target_weights",
    "accumulate_face_normals",
    "capture_proximity_weights",
    "mush_apply_deltas",
    "mush_frame",
    "mush_rest_deltas",
    "smooth_point_chunk",
    "capture_region_weights",
    "combine_region_xforms",
    "deform_quaternions_kernel",
    "deform_vectors_kernel",
    "region_dual_quaternions",
    "skin_points_kernel",
    "skin_points_linear_kernel",
    "skin_points_staged_kernel",
    "squared_distance_loss",
    "staged_layout",
    "prefer_staged",
    "regions_per_warp",
    "STAGED_BLOCK_DIM",
]

METHOD_LINEAR = 0
METHOD_DUAL_QUATERNION = 1
METHOD_BLEND = 2

VECTOR_NORMAL = 0
VECTOR_DIRECTION = 1
VECTOR_TANGENT = 2

mat34 = wp.types.matrix(shape=(3, 4), dtype=wp.float32)
"""The first three columns of a row-vector 4x4, as rows: ``rows @ (p, 1)`` is ``(p, 1) @ M`` without w."""

# K up to this many influences is unrolled; Houdini's pCapt rarely goes past 16, but a capture may.
_MAX_UNROLL = 64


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
    load (on the CPU 1.2x faster than K scalar loads of a 2-D array, 1.8x with uint8 indices). The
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


def _with_state(function, state_type):
    """``function`` with its ``state`` parameter typed as ``state_type`` (a storage's struct), which a
    string annotation cannot name from inside a factory."""
    function.__annotations__["state"] = state_type
    return function


@functools.cache
def _point_transform_func(influence_count: int, method: int, normalize: bool, storage: tuple = FULL_STORAGE):
    """The blended per-point transform for K = influence_count, a METHOD_* constant, the normalize mode and
    the capture's storage (index type, weight type)."""
    blend_scales = _blend_scales_func(normalize)
    state_type = skin_state_struct(influence_count, *storage)

    def linear_transform(state: Any, pose: int, point: int):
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

    linear_transform = wp.func(_with_state(linear_transform, state_type))

    def dual_quaternion_transform(state: Any, pose: int, point: int):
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

    dual_quaternion_transform = wp.func(_with_state(dual_quaternion_transform, state_type))

    def point_transform(state: Any, pose: int, point: int):
        """The point's deformation matrix under the method: linear, dual quaternion, or their blend."""
        if wp.static(method == METHOD_LINEAR):
            return linear_transform(state, pose, point)
        dual_quaternion = dual_quaternion_transform(state, pose, point)
        if wp.static(method == METHOD_DUAL_QUATERNION):
            return dual_quaternion
        amount = state.blend[point]
        return (1.0 - amount) * linear_transform(state, pose, point) + amount * dual_quaternion

    return wp.func(_with_state(point_transform, state_type))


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

    def skin_points(
        rest_points: wp.array(dtype=wp.vec3),
        state: Any,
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

    return _specialized(_with_state(skin_points, skin_state_struct(influence_count, *storage)))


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
    offsets: on the CPU a struct argument costs 1.2x, 2-D indexing 1.5x and index offsets 1.1-1.3x
    (1M points, K = 4, one thread: 7.2 ms as here against 12.4 ms).

    Launch: ``dim = count`` (1-D), the chunk's points: ``rest_points``, ``indices``, ``weights``,
    ``point_mask`` (or empty) and ``deformed`` are views of those points (``deformed`` of one pose's
    row), ``blend_matrices`` the pose's row of region matrices. On the CPU with ``block_dim=1``, one
    launch per chunk, chunks run concurrently. ``padding_cleared``: unused pairs were uploaded as (region
    0, weight 0), so no per-influence index test; right only where no weight gradient is wanted for them.
    ``row_layout``: the matrices are ``mat34`` rows (the faster form on CUDA), else row-vector ``mat44``.
    """
    blend_scales = _blend_scales_func(normalize)
    index_type, weight_type = storage

    def skin_points_linear(
        rest_points: wp.array(dtype=wp.vec3),
        indices: Any,
        weights: Any,
        blend_matrices: Any,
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

    skin_points_linear.__annotations__.update(
        indices=wp.array(dtype=wp.types.vector(influence_count, INDEX_TYPES[index_type])),
        weights=wp.array(dtype=wp.types.vector(influence_count, WEIGHT_TYPES[weight_type])),
        blend_matrices=wp.array(dtype=mat34 if row_layout else wp.mat44),
    )
    return _specialized(skin_points_linear)


STAGED_BLOCK_DIM = 256
"""Threads a block of the staged kernel on CUDA (and on the CPU with ``wp.config.enable_cpu_blocks``)."""

STAGED_SHARED_BYTES = 24576
"""Shared memory a block's staged matrices may take: 512 regions of one pose, or 8 poses of 64 regions."""

STAGED_FOUR_POINTS_FROM = 4_000_000
"""From this many points a one-pose staged launch gives each thread 4 points (see :func:`staged_layout`)."""


def staged_layout(region_count: int, pose_count: int, point_count: int) -> tuple[int, int, int] | None:
    """(region capacity, pose chunk, points per thread) for :func:`skin_points_staged_kernel`, or None when
    the regions do not fit in shared memory.

    The capacity is R rounded up to 16 and the chunk a power of two up to 8, so few variants compile.
    Many poses run best at 8 poses a block and 1 point a thread; one pose at 4 points a thread from
    :data:`STAGED_FOUR_POINTS_FROM` points (more threads hide the tile load below that). Measured on an
    H200: benchmarks/RESULTS.md.
    """
    capacity = -(-max(region_count, 1) // 16) * 16
    fits = STAGED_SHARED_BYTES // (capacity * 48)  # a 3x4 float32 matrix is 48 bytes
    if fits < 1:
        return None
    chunk = 1
    while chunk * 2 <= min(8, fits) and chunk < pose_count:
        chunk *= 2
    points_per_thread = 4 if chunk == 1 and point_count >= STAGED_FOUR_POINTS_FROM else 1
    return capacity, chunk, points_per_thread


SCATTERED_REGIONS_PER_WARP = 16
"""Above this many distinct regions read by 32 consecutive points (one CUDA warp), influences count as
scattered: the gather kernel's reads no longer share cache lines (real skins read 5-6, random ones 56)."""


def prefer_staged(on_cuda: bool, pose_count: int, scattered: bool) -> bool:
    """Whether the staged kernel is the faster on this layout, from the H100 measurements
    (benchmarks/RESULTS.md): on CUDA, for many poses (2.5-2.8x, mesh-ordered or not) and for one pose of
    scattered influences (1.1-1.6x); the gather kernel for one pose of a mesh-ordered skin (1.08-1.11x).
    Never on the CPU, where the staged kernel is far slower."""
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

    def skin_points_staged(
        rest_points: wp.array(dtype=wp.vec3),
        state: Any,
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
    return _specialized(_with_state(skin_points_staged, skin_state_struct(influence_count, *storage)), backward=False)


@wp.func
def deformed_normal(linear: wp.mat33, normal: wp.vec3):
    """A unit normal moved by a point's 3x3 (row vectors): the renormalized inverse transpose; unchanged
    where the 3x3 collapses it."""
    # n' = n . (A^-1)^T = n . cofactor(A) / det(A); the rows of the cofactor matrix are cross products of
    # A's rows. Only det's sign matters after renormalizing, and a degenerate A stays finite this way.
    cofactor = wp.matrix_from_rows(
        wp.cross(linear[1], linear[2]), wp.cross(linear[2], linear[0]), wp.cross(linear[0], linear[1])
    )
    moved = wp.where(wp.determinant(linear) < 0.0, -1.0, 1.0) * (normal @ cofactor)
    moved_length = wp.length(moved)
    safe_length = wp.where(moved_length > 0.0, moved_length, 1.0)
    return wp.where(moved_length > 0.0, moved / safe_length, normal)


@functools.cache
def deform_vectors_kernel(
    influence_count: int, method: int = METHOD_LINEAR, normalize: bool = True, storage: tuple = FULL_STORAGE
):
    """The vector-deforming kernel for K, method and storage: normals by the inverse transpose,
    directions by the 3x3, tangents by the 3x3 and then made orthogonal to the deformed normal
    (Gram-Schmidt) and unit.

    Launch: ``dim = (pose_count, vector_count)``; ``vectors`` (and, for tangents, ``normals``: the same
    items' rest normals) have one row for all poses or one a pose.
    """
    point_transform = _point_transform_func(influence_count, method, normalize, storage)

    def deform_vectors(
        vectors: wp.array2d(dtype=wp.vec3),
        vector_points: wp.array(dtype=wp.int32),
        state: Any,
        vector_kind: int,
        normals: wp.array2d(dtype=wp.vec3),
        # outputs
        deformed: wp.array2d(dtype=wp.vec3),
    ):
        """Deform each (pose, vector) by its point's 3x3 as a VECTOR_NORMAL, _DIRECTION or _TANGENT."""
        pose, item = wp.tid()
        point = vector_points[item]
        vector = vectors[wp.min(pose, vectors.shape[0] - 1), item]  # one row for every pose, or a row a pose
        if state.point_mask.shape[0] > 0:
            if state.point_mask[point] == 0:
                deformed[pose, item] = vector
                return
        linear = upper3(point_transform(state, pose, point))
        if vector_kind == VECTOR_NORMAL:
            deformed[pose, item] = deformed_normal(linear, vector)
        elif vector_kind == VECTOR_TANGENT:
            normal = deformed_normal(linear, normals[wp.min(pose, normals.shape[0] - 1), item])
            moved = vector @ linear
            moved = moved - wp.dot(moved, normal) * normal
            moved_length = wp.length(moved)
            deformed[pose, item] = wp.where(
                moved_length > 0.0, moved / wp.where(moved_length > 0.0, moved_length, 1.0), vector
            )
        else:
            deformed[pose, item] = vector @ linear

    return _specialized(_with_state(deform_vectors, skin_state_struct(influence_count, *storage)))


@functools.cache
def deform_quaternions_kernel(
    influence_count: int, method: int = METHOD_LINEAR, normalize: bool = True, storage: tuple = FULL_STORAGE
):
    """The quaternion-attribute kernel (each rotated by its point's blended rotation) for K, method and
    storage.

    Launch: ``dim = (pose_count, point_count)``.
    """
    point_transform = _point_transform_func(influence_count, method, normalize, storage)

    def deform_quaternions(
        quaternions: wp.array(dtype=wp.quat),
        state: Any,
        # outputs
        deformed: wp.array2d(dtype=wp.quat),
    ):
        """Rotate each (pose, point) quaternion by the rotation of the point's blended 3x3 (polar part)."""
        pose, point = wp.tid()
        orient = quaternions[point]
        if state.point_mask.shape[0] > 0:
            if state.point_mask[point] == 0:
                deformed[pose, point] = orient
                return
        u, sigma, v = wp.svd3(wp.transpose(upper3(point_transform(state, pose, point))))
        deformed[pose, point] = wp.normalize(wp.quat_from_matrix(u @ wp.transpose(v)) * orient)

    return _specialized(_with_state(deform_quaternions, skin_state_struct(influence_count, *storage)))


@wp.kernel
def blend_shape_target_weights(
    shape_weights: wp.array2d(dtype=wp.float32),
    target_shape: wp.array(dtype=wp.int32),
    target_lower: wp.array(dtype=wp.float32),
    target_position: wp.array(dtype=wp.float32),
    target_upper: wp.array(dtype=wp.float32),
    target_flags: wp.array(dtype=wp.int32),
    # outputs
    target_weights: wp.array2d(dtype=wp.float32),
):
    """Each target's weight from its shape's weight: UsdSkel's piecewise-linear in-betweens, extrapolated.

    Launch: ``dim = (pose_count, target_count)``. A target at ``position`` rises from its previous
    neighbour (``lower``; the rest shape at 0 for the first) and falls to the next (``upper``); below 0
    the first segment and past 1 the last one continue linearly (flags: 1 first, 2 last, 4 next is last).
    """
    pose, target = wp.tid()
    w = shape_weights[pose, target_shape[target]]
    lower = target_lower[target]
    position = target_position[target]
    upper = target_upper[target]
    flags = target_flags[target]
    first = (flags & 1) != 0
    last = (flags & 2) != 0
    next_is_last = (flags & 4) != 0
    rising = (w - lower) / (position - lower)
    falling = (upper - w) / wp.max(upper - position, 1e-12)
    below = wp.where(first or w >= lower, rising, 0.0)
    above = wp.where(last, rising, wp.where(w <= upper or next_is_last, falling, 0.0))
    target_weights[pose, target] = wp.where(w <= position, below, above)


@wp.kernel
def apply_blend_shapes(
    rest: wp.array(dtype=wp.vec3),
    entry_starts: wp.array(dtype=wp.int32),
    entry_targets: wp.array(dtype=wp.int32),
    entry_deltas: wp.array(dtype=wp.vec3),
    target_weights: wp.array2d(dtype=wp.float32),
    # outputs
    shaped: wp.array2d(dtype=wp.vec3),
):
    """shaped[pose, i] = rest[i] + sum of target_weights[pose, t] * delta over point i's (t, delta) entries.

    Launch: ``dim = (pose_count, point_count)``. The sum goes into the output array rather than a local
    (Warp's adjoint does not replay a dynamic loop's local updates), so a tape reaches the weights.
    """
    pose, point = wp.tid()
    shaped[pose, point] = rest[point]
    for entry in range(entry_starts[point], entry_starts[point + 1]):
        wp.atomic_add(shaped, pose, point, target_weights[pose, entry_targets[entry]] * entry_deltas[entry])


@wp.kernel
def normalize_vectors(
    vectors: wp.array2d(dtype=wp.vec3),
    # outputs
    normalized: wp.array2d(dtype=wp.vec3),
):
    """Each vector scaled to unit length (a zero vector stays zero). Launch: ``dim = vectors.shape``."""
    i, j = wp.tid()
    v = vectors[i, j]
    length = wp.length(v)
    normalized[i, j] = wp.where(length > 0.0, v / wp.where(length > 0.0, length, 1.0), v)


# --- Delta Mush -------------------------------------------------------------------------------------
@wp.kernel
def smooth_point_chunk(
    points: wp.array(dtype=wp.vec3),
    neighbour_starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    pinned: wp.array(dtype=wp.int32),
    step: float,
    point_offset: int,
    # outputs
    smoothed: wp.array(dtype=wp.vec3),
):
    """One Laplacian step for one pose's points ``point_offset .. + dim``: p + step (mean of the
    neighbours - p); pinned points and points with no neighbour stay. ``points`` and ``smoothed`` are
    the pose's whole rows, ``pinned`` [point_count] or empty. Launch: ``dim = count`` (a CPU chunk, with
    ``block_dim=1``; or every point)."""
    point = wp.tid() + point_offset
    p = points[point]
    start = neighbour_starts[point]
    end = neighbour_starts[point + 1]
    held = end == start
    if pinned.shape[0] > 0:
        held = held or pinned[point] != 0
    if held:
        smoothed[point] = p
        return
    total = wp.vec3(0.0)
    for entry in range(start, end):
        total += points[neighbours[entry]]
    smoothed[point] = p + step * (total / float(end - start) - p)


@wp.kernel
def accumulate_face_normals(
    points: wp.array2d(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    # outputs
    normals: wp.array2d(dtype=wp.vec3),
):
    """Each triangle's area-weighted normal added to its three corners (``normals`` zeroed first).
    Launch: ``dim = (pose_count, face_count)``."""
    pose, face = wp.tid()
    corners = faces[face]
    a = points[pose, corners[0]]
    normal = wp.cross(points[pose, corners[1]] - a, points[pose, corners[2]] - a)
    for k in range(3):
        wp.atomic_add(normals, pose, corners[k], normal)


@wp.func
def mush_frame(
    points: wp.array2d(dtype=wp.vec3),
    pose: int,
    point: int,
    normal: wp.vec3,
    neighbour_starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
):
    """A point's orthonormal frame on the smoothed surface, as rows (tangent, bitangent, normal): the
    normal is the area-weighted face normal, the tangent points to the first neighbour (projected off
    the normal); a point with no faces gets the identity, one with no usable neighbour the world axis
    least along its normal."""
    length = wp.length(normal)
    if length <= 0.0:
        return wp.identity(n=3, dtype=float)
    n = normal / length
    axis = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(n[0]) > 0.57:
        axis = wp.vec3(0.0, 1.0, 0.0)
    start = neighbour_starts[point]
    if neighbour_starts[point + 1] > start:
        edge = points[pose, neighbours[start]] - points[pose, point]
        projected = edge - wp.dot(edge, n) * n
        if wp.length(projected) > 1e-6 * wp.length(edge):
            axis = projected
    tangent = wp.normalize(axis - wp.dot(axis, n) * n)
    return wp.matrix_from_rows(tangent, wp.cross(n, tangent), n)


@wp.kernel
def mush_rest_deltas(
    rest_points: wp.array(dtype=wp.vec3),
    smoothed: wp.array2d(dtype=wp.vec3),
    normals: wp.array2d(dtype=wp.vec3),
    neighbour_starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    # outputs
    deltas: wp.array(dtype=wp.vec3),
):
    """Each rest point's offset from its smoothed self, in the smoothed point's frame (row 0 of
    ``smoothed`` and ``normals``). Launch: ``dim = point_count``."""
    point = wp.tid()
    frame = mush_frame(smoothed, 0, point, normals[0, point], neighbour_starts, neighbours)
    deltas[point] = frame @ (rest_points[point] - smoothed[0, point])


@wp.kernel
def mush_apply_deltas(
    skinned: wp.array2d(dtype=wp.vec3),
    smoothed: wp.array2d(dtype=wp.vec3),
    normals: wp.array2d(dtype=wp.vec3),
    neighbour_starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    deltas: wp.array(dtype=wp.vec3),
    pinned: wp.array(dtype=wp.int32),
    # outputs
    deformed: wp.array2d(dtype=wp.vec3),
):
    """Delta Mush's result: the smoothed posed point plus its rest delta in the posed frame; pinned
    points keep the skinned position. Launch: ``dim = (pose_count, point_count)``."""
    pose, point = wp.tid()
    if pinned.shape[0] > 0:
        if pinned[point] != 0:
            deformed[pose, point] = skinned[pose, point]
            return
    frame = mush_frame(smoothed, pose, point, normals[pose, point], neighbour_starts, neighbours)
    deformed[pose, point] = smoothed[pose, point] + wp.transpose(frame) @ deltas[point]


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


@wp.kernel
def capture_region_weights(
    points: wp.array(dtype=wp.vec3),
    rest_inverse: wp.array(dtype=wp.mat44),
    heights: wp.array(dtype=wp.vec2),
    top_caps: wp.array(dtype=wp.vec3),
    bottom_caps: wp.array(dtype=wp.vec3),
    weight_ranges: wp.array(dtype=wp.vec2),
    # outputs
    weights: wp.array2d(dtype=wp.float32),
):
    """Capture SOP weight of each (point, region): lerp(max, min, d) inside the capped tube, 0 outside."""
    point, region = wp.tid()
    p = points[point]
    local = wp.vec4(p[0], p[1], p[2], 1.0) @ rest_inverse[region]
    x, y, z = local[0], local[1], local[2]
    top = heights[region][0]
    bottom = heights[region][1]
    top_cap = top_caps[region]
    bottom_cap = bottom_caps[region]
    # Tube part: the elliptic cross-section's radii run linearly from the bottom cap to the top cap.
    along = wp.clamp((z + bottom) / wp.max(top + bottom, 1e-12), 0.0, 1.0)
    rx = bottom_cap[0] + (top_cap[0] - bottom_cap[0]) * along
    ry = bottom_cap[1] + (top_cap[1] - bottom_cap[1]) * along
    distance = wp.sqrt((x / rx) * (x / rx) + (y / ry) * (y / ry))
    if z > top:
        q = wp.vec3(x / top_cap[0], y / top_cap[1], (z - top) / top_cap[2])
        distance = wp.length(q)
    elif z < -bottom:
        q = wp.vec3(x / bottom_cap[0], y / bottom_cap[1], (z + bottom) / bottom_cap[2])
        distance = wp.length(q)
    high = weight_ranges[region][0]
    low = weight_ranges[region][1]
    weights[point, region] = wp.where(distance <= 1.0, high + (low - high) * distance, 0.0)


@wp.kernel
def capture_proximity_weights(
    points: wp.array(dtype=wp.vec3),
    segment_starts: wp.array(dtype=wp.vec3),
    segment_ends: wp.array(dtype=wp.vec3),
    dropoff: float,
    min_distance: float,
    # outputs
    weights: wp.array2d(dtype=wp.float32),
):
    """Capture Proximity weight of each (point, region): 1 / max(d, eps)^dropoff, d to the centre segment."""
    point, region = wp.tid()
    p = points[point]
    a = segment_starts[region]
    ab = segment_ends[region] - a
    u = wp.clamp(wp.dot(p - a, ab) / wp.max(wp.dot(ab, ab), 1e-20), 0.0, 1.0)
    distance = wp.length(p - (a + u * ab))
    weights[point, region] = 1.0 / wp.pow(wp.max(distance, min_distance), dropoff)
