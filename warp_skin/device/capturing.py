"""Making capture weights from a rig: the Capture SOP (regions) and the Capture Proximity SOP.

Both compute a dense (point, region) weight in a Warp kernel, keep each point's K largest, normalize,
and write the whole attribute set: ``pCapt``, ``pCaptPath``, ``pCaptData`` (rest inverse at the capture
pose, or at the rest frame, and the region shape floats), ``pCaptSkelRoot``, ``pCaptFrame`` when a rest
frame was used.

Points outside every region (Capture SOP only; proximity reaches every point): by default they are left
uncaptured, as Houdini leaves them, so they do not move; ``outside="nearest"`` gives them to the nearest
region instead. :func:`outside_count` counts them; ``warp-skin capture`` and ``Capture.summary()``
report the count.
"""

import numpy as np
import warp as wp

from .. import _runtime
from ..errors import UsageError
from ..model.capture import Capture, top_pairs
from ..model.checks import finite_array
from ..model.rig import Rig

__all__ = ["capture_proximity", "capture_regions", "outside_count", "region_weights"]

_CHUNK_POINTS = 1 << 18  # dense weights are computed this many points at a time: bounded memory


# --- the kernels ----------------------------------------------------------------------------------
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


# --- the launches ---------------------------------------------------------------------------------
def _points(points) -> np.ndarray:
    return finite_array("points", points, shape=(None, 3), error=UsageError)


def _dense(kernel_inputs_for, points: np.ndarray, region_count: int, kernel, device) -> np.ndarray:
    wp = _runtime.init_warp()
    dense = np.empty((len(points), region_count), dtype=np.float32)
    for start in range(0, len(points), _CHUNK_POINTS):
        chunk = points[start : start + _CHUNK_POINTS]
        points_wp = wp.array(chunk.astype(np.float32), dtype=wp.vec3, device=device)
        out = wp.empty((len(chunk), region_count), dtype=wp.float32, device=device)
        wp.launch(
            kernel,
            dim=(len(chunk), region_count),
            inputs=[points_wp, *kernel_inputs_for(device)],
            outputs=[out],
            device=device,
        )
        dense[start : start + len(chunk)] = out.numpy()
    return dense


def _finish(rig: Rig, dense: np.ndarray, max_influences: int, rest_frame, outside: str, proximity=None) -> Capture:
    if max_influences < 1:
        raise UsageError(f"max_influences: {max_influences} (at least 1)")
    # No more slots than regions: a point cannot have more influences than there are regions.
    max_influences = min(max_influences, max(1, dense.shape[1]))
    if outside not in ("leave", "nearest"):
        raise UsageError(f"outside: {outside!r} is not 'leave' or 'nearest'")
    indices, weights = top_pairs(dense, max_influences)
    if outside == "nearest" and proximity is not None:
        lost = indices[:, 0] < 0
        indices[lost, 0] = np.argmax(proximity[lost], axis=1)
        weights[lost, 0] = 1.0
    rest_inverse = rig.rest_inverse(rest_frame)
    shapes = np.stack([region.shape_floats() for region in rig.regions]) if rig.regions else np.zeros((0, 4))
    return Capture(
        indices=indices,
        weights=weights,
        paths=list(rig.region_paths),
        rest_inverse=rest_inverse,
        region_shapes=shapes,
        skel_root=rig.skel_root,
        frame=rest_frame,
    )


def _segments(rig: Rig, rest_frame) -> tuple[np.ndarray, np.ndarray]:
    worlds = rig.region_xforms(rest_frame)
    starts, ends = [], []
    for world, region in zip(worlds, rig.regions, strict=True):
        starts.append((np.array([0, 0, -region.bottom_height, 1.0]) @ world)[:3])
        ends.append((np.array([0, 0, region.top_height, 1.0]) @ world)[:3])
    return np.array(starts), np.array(ends)


def _proximity_dense(points, rig, rest_frame, dropoff, device):
    wp = _runtime.init_warp()
    starts, ends = _segments(rig, rest_frame)
    scale = max(float(np.ptp(points, axis=0).max()) if len(points) else 1.0, 1e-12)

    def inputs(device):
        return [
            wp.array(starts.astype(np.float32), dtype=wp.vec3, device=device),
            wp.array(ends.astype(np.float32), dtype=wp.vec3, device=device),
            1.0,  # 1 / d: the nearest region's is the largest
            1e-6 * scale,
        ]

    inverse_distances = _dense(inputs, points, len(rig.regions), capture_proximity_weights, device)
    # w = 1 / d^dropoff, scaled per point by its nearest region's d^dropoff (the same weights once
    # normalized): (d_nearest / d)^dropoff lies in [0, 1], 1 for the nearest, so no dropoff overflows; a
    # dropoff so large that every other region's weight underflows to 0 leaves the point to its nearest
    # region alone, as the Capture Proximity SOP does.
    nearest = inverse_distances.max(axis=1, keepdims=True) if inverse_distances.size else inverse_distances
    with np.errstate(under="ignore"):
        return np.power(inverse_distances / nearest, np.float32(dropoff), dtype=np.float32)


def region_weights(points, rig: Rig, *, rest_frame: float | None = None, device=None) -> np.ndarray:
    """shape [point_count, region_count]: each region's raw Capture SOP weight of each point.

    ``lerp(max_weight, min_weight, d)`` with ``d`` the normalized distance inside the capped tube (0 on the
    centre line, 1 at the surface), 0 outside; before the K largest are kept and normalized.
    """
    wp = _runtime.init_warp()
    device = _runtime.resolve_device(device)
    points = _points(points)
    regions = rig.regions
    if not regions:
        raise UsageError("rig: no capture regions")
    rest_inverse = rig.rest_inverse(rest_frame)

    def inputs(device):
        def upload(values, dtype):
            return wp.array(np.asarray(values, dtype=np.float32), dtype=dtype, device=device)

        return [
            upload(rest_inverse, wp.mat44),
            upload([[r.top_height, r.bottom_height] for r in regions], wp.vec2),
            upload([r.top_cap for r in regions], wp.vec3),
            upload([r.bottom_cap for r in regions], wp.vec3),
            upload([[r.max_weight, r.min_weight] for r in regions], wp.vec2),
        ]

    return _dense(inputs, points, len(regions), capture_region_weights, device)


def capture_regions(
    points, rig: Rig, *, max_influences: int = 4, rest_frame: float | None = None, outside: str = "leave", device=None
) -> Capture:
    """Capture SOP: weights from each region's capped tube, max weight on the centre line to min at the surface.

    Args:
        points: shape [point_count, 3], the skin's points at the capture pose (world space).
        rig: the bones and their regions.
        max_influences: K, the most regions a point keeps (its K largest weights, normalized).
        rest_frame: capture at this frame of the animation instead of the bones' capture pose
            (written as ``pCaptFrame``).
        outside: ``"leave"`` (points outside every region stay uncaptured and do not move) or
            ``"nearest"`` (they go wholly to the nearest region's centre segment).
        device: Warp device for the kernels.
    """
    device = _runtime.resolve_device(device)
    points = _points(points)
    dense = region_weights(points, rig, rest_frame=rest_frame, device=device)
    proximity = _proximity_dense(points, rig, rest_frame, 2.0, device) if outside == "nearest" else None
    return _finish(rig, dense, max_influences, rest_frame, outside, proximity)


def capture_proximity(
    points, rig: Rig, *, max_influences: int = 4, dropoff: float = 2.0, rest_frame: float | None = None, device=None
) -> Capture:
    """Capture Proximity SOP: ``w = 1 / max(d, eps)^dropoff`` from each region's centre segment.

    Args:
        points: shape [point_count, 3], the skin's points at the capture pose (world space).
        rig: the bones and their regions.
        max_influences: K, the most regions a point keeps.
        dropoff: how fast weight falls with distance (Houdini's default is 2... higher is stiffer).
        rest_frame: capture at this frame instead of the capture pose.
        device: Warp device for the kernels.
    """
    if not dropoff > 0:
        raise UsageError(f"dropoff: {dropoff} (must be positive)")
    device = _runtime.resolve_device(device)
    points = _points(points)
    if not rig.regions:
        raise UsageError("rig: no capture regions")
    dense = _proximity_dense(points, rig, rest_frame, dropoff, device)
    return _finish(rig, dense, max_influences, rest_frame, "leave")


def outside_count(capture: Capture) -> int:
    """How many points have no influence (outside every region)."""
    return int(np.count_nonzero(np.all(capture.indices < 0, axis=1)))
