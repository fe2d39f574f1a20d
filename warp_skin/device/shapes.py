"""Blend shapes on a device: a :class:`~warp_skin.BlendShapes`' tables uploaded once (:func:`put_shapes`),
and the kernels that weight its targets and add their offsets, beside :func:`apply_shapes`, which
launches them. A Deformer holds its shapes' tables; the host model keeps none.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..model.shapes import BlendShapes

__all__ = ["ShapeTables", "apply_shapes", "put_shapes", "target_weights"]


@dataclass(frozen=True, eq=False)
class ShapeTables:
    """A BlendShapes' targets and point-major offsets on one device (see :meth:`BlendShapes.target_table`
    and :meth:`BlendShapes.point_table`).

    Attributes:
        target_count: T, every shape's targets in order.
        shape, lower, position, upper, flags: shape [T]: each target's shape, its neighbours' weights and
            its own, and its flags (1 first, 2 last, 4 next is last).
        points, normals: (starts [point_count + 1] int32, targets [E] int32, deltas [E] vec3): each point's
            (target, offset) entries, of the points and of the normals.
    """

    target_count: int
    shape: wp.array
    lower: wp.array
    position: wp.array
    upper: wp.array
    flags: wp.array
    points: tuple[wp.array, wp.array, wp.array]
    normals: tuple[wp.array, wp.array, wp.array]


def put_shapes(shapes: BlendShapes, device) -> ShapeTables:
    """Upload ``shapes``' tables to ``device`` (a fresh upload: whoever deforms with them holds them)."""
    table = shapes.target_table()
    arrays = {name: wp.array(values, device=device) for name, values in table.items()}
    per_point = {}
    for kind, normals in (("points", False), ("normals", True)):
        starts, targets, deltas = shapes.point_table(normals)
        per_point[kind] = (
            wp.array(starts, dtype=wp.int32, device=device),
            wp.array(targets, dtype=wp.int32, device=device),
            wp.array(deltas, dtype=wp.vec3, device=device),
        )
    return ShapeTables(target_count=len(table["shape"]), **arrays, **per_point)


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

    Launch: ``dim = (pose_count, target_count)``. A target at ``position`` rises from its lower neighbour
    (``lower``: a target or the rest shape at 0) and falls to its upper one; below the shape's lowest
    point and above its highest the end segment continues linearly (flags: 1 lower is the lowest, 2 the
    target is the highest, 4 upper is the highest, 8 the target is the lowest).
    """
    pose, target = wp.tid()
    w = shape_weights[pose, target_shape[target]]
    lower = target_lower[target]
    position = target_position[target]
    upper = target_upper[target]
    flags = target_flags[target]
    lower_is_lowest = (flags & 1) != 0
    highest = (flags & 2) != 0
    upper_is_highest = (flags & 4) != 0
    lowest = (flags & 8) != 0
    rising = (w - lower) / wp.max(position - lower, 1e-12)
    falling = (upper - w) / wp.max(upper - position, 1e-12)
    below = wp.where(lowest, falling, wp.where(lower_is_lowest or w >= lower, rising, 0.0))
    above = wp.where(highest, rising, wp.where(w <= upper or upper_is_highest, falling, 0.0))
    target_weights[pose, target] = wp.where(w <= position, below, above)


def target_weights(shapes: BlendShapes, shape_weights) -> np.ndarray:
    """shape [pose_count, target_count] float32: every target's weight (all shapes' targets in order) from
    the shapes' weights [pose_count, shape_count], as the kernels weight them (on the CPU)."""
    from .._runtime import init_warp

    init_warp()
    weights = np.ascontiguousarray(shape_weights, dtype=np.float32).reshape(-1, shapes.shape_count)
    table = {name: wp.array(values, device="cpu") for name, values in shapes.target_table().items()}
    out = wp.zeros((len(weights), len(table["shape"])), dtype=wp.float32, device="cpu")
    if out.size:
        wp.launch(
            blend_shape_target_weights,
            dim=out.shape,
            inputs=[wp.array(weights, dtype=wp.float32, device="cpu"), table["shape"], table["lower"]]
            + [table["position"], table["upper"], table["flags"]],
            outputs=[out],
            device="cpu",
        )
    return out.numpy()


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


def apply_shapes(tables: ShapeTables, shape_weights, base, out, *, normals: bool = False, target_weights=None) -> None:
    """Blend shapes into ``out``: each pose's ``base`` plus its weighted offsets (normals: renormalized).

    Args:
        tables: from :func:`put_shapes`, on the device.
        shape_weights: shape [pose_count, shape_count], Warp float32 (with ``requires_grad`` under a tape).
        base: shape [point_count], Warp vec3: the rest points (or normals).
        out: shape [pose_count, point_count], Warp vec3.
        normals: use the normal offsets and renormalize.
        target_weights: shape [pose_count, target_count], Warp float32, the buffer each target's weight
            goes into (the caller's, reused across calls); None: a fresh one.
    """
    pose_count = int(shape_weights.shape[0])
    shape = (pose_count, tables.target_count)
    if target_weights is None:
        target_weights = wp.empty(shape, dtype=wp.float32, device=out.device, requires_grad=shape_weights.requires_grad)
    if tables.target_count:
        wp.launch(
            blend_shape_target_weights,
            dim=shape,
            inputs=[shape_weights, tables.shape, tables.lower, tables.position, tables.upper, tables.flags],
            outputs=[target_weights],
            device=out.device,
        )
    starts, targets, deltas = tables.normals if normals else tables.points
    wp.launch(
        apply_blend_shapes,
        dim=(pose_count, int(base.shape[0])),
        inputs=[base, starts, targets, deltas, target_weights],
        outputs=[out],
        device=out.device,
    )
    if normals:
        wp.launch(normalize_vectors, dim=out.shape, inputs=[out], outputs=[out], device=out.device)
