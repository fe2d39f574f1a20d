"""Per-point vectors on a device: normals, directions and tangents by each point's blended 3x3, and
quaternion attributes by its rotation; the kernels beside the functions that launch them.

A normal moves by the inverse transpose (renormalized), a direction by the 3x3, a tangent by the 3x3
and is then made orthogonal to its deformed normal and unit (glTF's TANGENT). The blended transform is
the skinning method's own (:mod:`warp_skin.device.skinning`), so vectors follow the points exactly.
"""

import dataclasses
import functools

import numpy as np
import warp as wp

from ..errors import UsageError
from .launching import LaunchCache, launch_point_chunks, view
from .skinning import (
    FULL_STORAGE,
    METHOD_LINEAR,
    PoseData,
    SkinModel,
    _blend_scales_func,
    _point_transform_func,
    _specialized,
    blend_array,
    linear_array_types,
    linear_chunk_views,
    mat34,
    method_code,
    skin_state,
    skin_state_struct,
    stored_index,
    stored_weight,
    upper3,
)

__all__ = [
    "VECTOR_KINDS",
    "VectorSet",
    "deform_quaternions_kernel",
    "deform_vectors_kernel",
    "put_vectors",
    "skin_points_and_normals",
    "skin_points_normals_linear_kernel",
    "skin_quaternions",
    "skin_vectors",
]

VECTOR_NORMAL = 0
VECTOR_DIRECTION = 1
VECTOR_TANGENT = 2

VECTOR_KINDS = {"normal": VECTOR_NORMAL, "vector": VECTOR_DIRECTION, "tangent": VECTOR_TANGENT}
"""The kinds of vector :func:`skin_vectors` moves, and the kernel's code for each."""


@dataclasses.dataclass(frozen=True)
class VectorSet:
    """Rest vectors on a device with the point each belongs to, checked and uploaded once (a sequence's
    normals), so that a frame's vector launch takes them as they are: no check, upload or dtype copy."""

    vectors: wp.array
    """shape [vector_count], vec3: the rest vectors."""
    vector_points: wp.array
    """shape [vector_count], int32: the point each belongs to, each in range."""
    in_point_order: bool
    """One vector a point, vector i on point i."""

    @property
    def count(self) -> int:
        return int(self.vectors.shape[0])


def put_vectors(vectors, vector_points, point_count: int, device, names=("vectors", "vector_points")) -> VectorSet:
    """A :class:`VectorSet` on ``device``: ``vectors`` a checked host array [vector_count, 3] (uploaded
    as float32) or a 1-D Warp vec3 array on ``device`` (taken as it is); ``vector_points``
    [vector_count] (None: vector i on point i), each in ``0 .. point_count - 1``. ``names``: the two
    parameters as the caller calls them, for the errors."""
    count = int(vectors.shape[0])
    vectors_name, points_name = names
    if vector_points is None:
        if count != point_count:
            raise UsageError(
                f"{vectors_name}: {count} {vectors_name} for {point_count} points (pass {points_name} to map them)"
            )
        owners = np.arange(count, dtype=np.int64)
    else:
        owners = np.asarray(vector_points, dtype=np.int64).reshape(-1)
        if owners.shape != (count,) or (owners.size and (owners.min() < 0 or owners.max() >= point_count)):
            raise UsageError(f"{points_name}: one point number per {vectors_name[:-1]}, each in range")
    if not isinstance(vectors, wp.array):
        vectors = wp.array(np.ascontiguousarray(vectors, dtype=np.float32), dtype=wp.vec3, device=device)
    return VectorSet(
        vectors=vectors,
        vector_points=wp.array(owners.astype(np.int32), dtype=wp.int32, device=device),
        in_point_order=count == point_count and bool(np.array_equal(owners, np.arange(point_count))),
    )


@wp.func
def deformed_normal(linear: wp.mat33, normal: wp.vec3):
    """A unit normal moved by a point's 3x3 (row vectors): the renormalized inverse transpose; unchanged
    where the 3x3 collapses it."""
    # n' = n . (A^-1)^T = n . cofactor(A) / det(A), and the rows of the cofactor matrix are cross products
    # of A's rows: n . cofactor(A) = n0 (a1 x a2) + n1 (a2 x a0) + n2 (a0 x a1). Only det's sign matters
    # after renormalizing, and a degenerate A stays finite this way. Written out, not as a cofactor
    # matrix and a product: 15% less time on the CPU.
    row0, row1, row2 = linear[0], linear[1], linear[2]
    cross12 = wp.cross(row1, row2)
    moved = normal[0] * cross12 + normal[1] * wp.cross(row2, row0) + normal[2] * wp.cross(row0, row1)
    squared_length = wp.dot(moved, moved)
    has_length = squared_length > 0.0
    sign = wp.where(wp.dot(row0, cross12) < 0.0, -1.0, 1.0)  # det(A); a singular A keeps its cofactor's way
    scale = wp.where(has_length, sign / wp.sqrt(wp.where(has_length, squared_length, 1.0)), 0.0)
    return wp.where(has_length, moved * scale, normal)


@functools.cache
def deform_vectors_kernel(
    influence_count: int, method: int = METHOD_LINEAR, normalize: bool = True, storage: tuple = FULL_STORAGE
):
    """The vector-deforming kernel for K, method and storage: normals by the inverse transpose,
    directions by the 3x3, tangents by the 3x3 and then made orthogonal to the deformed normal
    (Gram-Schmidt) and unit.

    Launch: ``dim = count`` (1-D), one pose (``pose``) over the vectors ``item_offset .. item_offset +
    count``; on the CPU with ``block_dim=1``, one launch per chunk of vectors, chunks run concurrently on
    the Deformer's pool (as the points do). ``vectors`` (and, for tangents, ``normals``: the same items'
    rest normals) have one row for all poses or one a pose.
    """
    point_transform = _point_transform_func(influence_count, method, normalize, storage)
    state_type = skin_state_struct(influence_count, *storage)

    def deform_vectors(
        vectors: wp.array2d(dtype=wp.vec3),
        vector_points: wp.array(dtype=wp.int32),
        state: state_type,
        vector_kind: int,
        normals: wp.array2d(dtype=wp.vec3),
        pose: int,
        item_offset: int,
        # outputs
        deformed: wp.array2d(dtype=wp.vec3),
    ):
        """Deform one pose's vectors by their points' 3x3 as a VECTOR_NORMAL, _DIRECTION or _TANGENT."""
        item = wp.tid() + item_offset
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

    return _specialized(deform_vectors)


@wp.func
def row_linear(rows: mat34):
    """The row-vector 3x3 of a matrix stored as ``mat34`` rows (the transpose of its left 3x3)."""
    return wp.mat33(
        rows[0, 0], rows[1, 0], rows[2, 0], rows[0, 1], rows[1, 1], rows[2, 1], rows[0, 2], rows[1, 2], rows[2, 2]
    )


@functools.cache
def skin_points_normals_linear_kernel(
    influence_count: int,
    normalize: bool = True,
    grouped: bool = False,
    padding_cleared: bool = False,
    row_layout: bool = False,
    storage: tuple = FULL_STORAGE,
):
    """Linear blend skinning of points and their normals (one a point) in one pass, for K, normalize
    mode, grouping, storage and matrix layout: each influence's matrix is read once for both.

    The points are summed exactly as :func:`~warp_skin.device.skinning.skin_points_linear_kernel` sums
    them (each influence's transformed point, weighted), so they are bit-identical to its; the blended
    3x3 is summed beside them, and the normal moves by its renormalized inverse transpose
    (:func:`deformed_normal`), as :func:`deform_vectors_kernel` moves it.

    Launch: as ``skin_points_linear_kernel`` (``dim = count``, 1-D views of one pose and one chunk of
    points; CPU chunks concurrent on the pool), with ``rest_normals`` and ``deformed_normals`` views of
    the same points.
    """
    blend_scales = _blend_scales_func(normalize)
    index_array, weight_array, matrix_array = linear_array_types(influence_count, storage, row_layout)

    def skin_points_normals_linear(
        rest_points: wp.array(dtype=wp.vec3),
        indices: index_array,
        weights: weight_array,
        blend_matrices: matrix_array,
        point_mask: wp.array(dtype=wp.int32),
        rest_normals: wp.array(dtype=wp.vec3),
        # outputs
        deformed: wp.array(dtype=wp.vec3),
        deformed_normals: wp.array(dtype=wp.vec3),
    ):
        """Deform one pose's points and normals; with a group, those outside it are copied unchanged."""
        point = wp.tid()
        rest = rest_points[point]
        if wp.static(grouped):
            if point_mask[point] == 0:
                deformed[point] = rest
                deformed_normals[point] = rest_normals[point]
                return
        rest_h = wp.vec4(rest[0], rest[1], rest[2], 1.0)
        moved = wp.vec3(0.0)
        linear = wp.mat33(0.0)
        weight_sum = 0.0
        regions = indices[point]
        point_weights = weights[point]
        for k in range(wp.static(influence_count)):
            region = stored_index(regions[k])
            weight = stored_weight(point_weights[k])
            if wp.static(not padding_cleared):
                weight = wp.where(region >= 0, weight, 0.0)
                region = wp.max(region, 0)
            matrix = blend_matrices[region]
            if wp.static(row_layout):
                moved += weight * (matrix @ rest_h)
                linear += weight * row_linear(matrix)
            else:
                q = rest_h @ matrix
                moved += weight * wp.vec3(q[0], q[1], q[2])
                linear += weight * upper3(matrix)
            weight_sum += weight
        scale, residual = blend_scales(weight_sum)
        deformed[point] = scale * moved + residual * rest
        linear = scale * linear + residual * wp.identity(n=3, dtype=float)
        deformed_normals[point] = deformed_normal(linear, rest_normals[point])

    return _specialized(skin_points_normals_linear, backward=False)


def skin_points_and_normals(
    model: SkinModel,
    data: PoseData,
    rest_normals,
    points_out,
    normals_out,
    *,
    normalize: bool = True,
    point_mask=None,
    rest_points=None,
    cache: LaunchCache | None = None,
    pool=None,
) -> None:
    """Linear blend skinning of the points and their normals (one a point, in point order) by every
    pose, in one launch a chunk (:func:`skin_points_normals_linear_kernel`); not under a tape.

    Args:
        rest_normals: shape [point_count] or [1 or pose_count, point_count], Warp vec3: the rest normals,
            or each pose's own (blend shapes' normal offsets applied).
        points_out, normals_out: shape [pose_count, point_count], Warp vec3.
        model, data, normalize, point_mask, rest_points, cache, pool: as for
            :func:`~warp_skin.device.skinning.skin_points` (its linear method).
    """
    row_layout = model.device.is_cuda  # as the points kernel: mat34 rows are the faster read on CUDA
    kernel = skin_points_normals_linear_kernel(
        model.influence_count, bool(normalize), point_mask is not None, model.padding_cleared, row_layout, model.storage
    )
    normal_rows = int(rest_normals.shape[0]) if rest_normals.ndim == 2 else None

    def params_for(pose, first, count):
        inputs = linear_chunk_views(model, data, rest_points, point_mask, row_layout, pose, first, count, cache)
        normal_row = None if normal_rows is None else min(pose, normal_rows - 1)
        return [
            *inputs,
            view(rest_normals, normal_row, first, count, cache),
            view(points_out, pose, first, count, None),
            view(normals_out, pose, first, count, None),
        ]

    launch_point_chunks(kernel, model.device, model.point_count, data.pose_count, params_for, cache=cache, pool=pool)


@functools.cache
def deform_quaternions_kernel(
    influence_count: int, method: int = METHOD_LINEAR, normalize: bool = True, storage: tuple = FULL_STORAGE
):
    """The quaternion-attribute kernel (each rotated by its point's blended rotation) for K, method and
    storage.

    Launch: ``dim = (pose_count, point_count)``.
    """
    point_transform = _point_transform_func(influence_count, method, normalize, storage)
    state_type = skin_state_struct(influence_count, *storage)

    def deform_quaternions(
        quaternions: wp.array(dtype=wp.quat),
        state: state_type,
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

    return _specialized(deform_quaternions)


def skin_vectors(
    model: SkinModel,
    data: PoseData,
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
    cache: LaunchCache | None = None,
    pool=None,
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
        model, data, method, normalize, point_mask, blend, cache, pool: as for
            :func:`~warp_skin.device.skinning.skin_points` (CPU chunks of vectors on the pool).
    """
    if kind not in VECTOR_KINDS:
        raise UsageError(f"kind: {kind!r} is not 'normal', 'vector' or 'tangent'")
    if kind == "tangent" and normals is None:
        raise UsageError('kind="tangent" needs the normals (re-orthogonalized against their deformed selves)')
    code = method_code(method)
    state = skin_state(model, data, blend_array(method, blend), point_mask)
    if vectors.ndim == 1:
        vectors = vectors.reshape((1, vectors.shape[0]))
    if normals is None:
        normals = wp.zeros((1, 0), dtype=wp.vec3, device=model.device)
    elif normals.ndim == 1:
        normals = normals.reshape((1, normals.shape[0]))
    kernel = deform_vectors_kernel(model.influence_count, code, bool(normalize), model.storage)
    fixed = [vectors, vector_points, state, VECTOR_KINDS[kind], normals]

    def params_for(pose, first, count):
        return [*fixed, pose, first, out]

    item_count = int(vectors.shape[1])
    launch_point_chunks(kernel, model.device, item_count, data.pose_count, params_for, cache=cache, pool=pool)


def skin_quaternions(
    model: SkinModel,
    data: PoseData,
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
        model, data, method, normalize, point_mask, blend: as for :func:`~warp_skin.device.skinning.skin_points`.
    """
    state = skin_state(model, data, blend_array(method, blend), point_mask)
    wp.launch(
        deform_quaternions_kernel(model.influence_count, method_code(method), bool(normalize), model.storage),
        dim=(data.pose_count, model.point_count),
        inputs=[quaternions, state],
        outputs=[out],
        device=model.device,
    )
