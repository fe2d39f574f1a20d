"""Capture weight tools: limit, prune, normalize, smooth, mirror and transfer a Capture's weights.

What TDs do to captures after deforming (Houdini's Capture Layer Paint, Capture Mirror; Maya's skinCluster
prune, mirror and copy) and what ML pipelines need to weight a scan or a garment from a rigged body:

- :func:`limit`, :func:`prune`, :func:`normalize`: per point, on the host (numpy over all points at once).
- :func:`smooth`: Laplacian smoothing of the weights over the mesh's edges, points outside a group held:
  the dense rows made, smoothed step by step and cut back to each point's K heaviest pairs by kernels on
  the device (in point chunks on every core on the CPU); only the mesh's neighbour lists are made on the
  host.
- :func:`mirror`: each point on one side of a plane takes the weights of the point nearest its mirror image
  on the other side (a Warp hash-grid query), with left/right region names swapped.
- :func:`transfer`: robust weight transfer (Abdrashitov et al., SIGGRAPH Asia 2023): each target point
  matched to the closest point of the source surface (a Warp mesh query; barycentric weights of its
  triangle), accepted within a distance and a normal angle; the rest inpainted by a harmonic (uniform
  Laplacian) solve over the target mesh with the accepted points held (scipy's sparse LU, the ``weights``
  extra); islands of the target with no accepted point take their closest source point's weights.

Every tool returns a new :class:`~warp_skin.Capture` (the same regions, rest matrices and settings) whose
weights are non-negative and sum to 1 on every captured point. Kernels run on the CPU or a CUDA device,
launched from the calling thread (no worker pool).
"""

import contextlib
import dataclasses
import math
import re

import numpy as np
import warp as wp

from .. import _runtime
from ..errors import CaptureError, DeviceError, UsageError, require
from ..model.capture import Capture, ordered_pairs, top_pairs
from ..model.checks import finite_array, finite_number, whole_number
from .launching import CpuPool, LaunchCache, default_threads, launch_items, launch_point_chunks

__all__ = [
    "SIDE_PATTERNS",
    "dense_weights",
    "limit",
    "mirror",
    "mirror_paths",
    "normalize",
    "prune",
    "roughness",
    "smooth",
    "transfer",
]

SIDE_PATTERNS = (
    ("L_", "R_", "prefix"),
    ("l_", "r_", "prefix"),
    ("_L", "_R", "suffix"),
    ("_l", "_r", "suffix"),
    (".L", ".R", "suffix"),
    ("Left", "Right", "anywhere"),
    ("left", "right", "anywhere"),
    ("LEFT", "RIGHT", "anywhere"),
)
"""Left/right naming conventions :func:`mirror` swaps by default, each both ways: a prefix of a path
component (``L_arm``), a suffix of one (``arm_L``, Blender's ``arm.L``; before ``/`` or the `` cregion``
part), or a word anywhere (``LeftArm``, ``left_hand``). The first convention a region's path uses wins."""

_CONTEXT = {"prefix": (r"(?:^|(?<=/))", ""), "suffix": ("", r"(?=$|[/ ])"), "anywhere": ("", "")}


def _side_swaps(rename) -> list:
    """(left regex, right text, right regex, left text) for each convention, or for each text pair given."""
    pairs = SIDE_PATTERNS if rename is None else [(a, b, "anywhere") for a, b in rename]
    swaps = []
    for left, right, where in pairs:
        before, after = _CONTEXT[where]
        swaps.append(
            (re.compile(before + re.escape(left) + after), right, re.compile(before + re.escape(right) + after), left)
        )
    return swaps


# --- kernels --------------------------------------------------------------------------------------
@wp.kernel
def smooth_weights_step(
    starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    moving: wp.array(dtype=wp.int32),
    step: float,
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    smoothed: wp.array2d(dtype=wp.float32),
):
    """One Laplacian step of a (point, region) weight: toward the mean of the point's edge neighbours."""
    point, region = wp.tid()
    value = weights[point, region]
    first = starts[point]
    count = starts[point + 1] - first
    if moving[point] == 0 or count == 0:
        smoothed[point, region] = value
        return
    total = float(0.0)  # noqa: UP018  (a Warp variable the loop updates, not a constant)
    for k in range(count):
        total += weights[neighbours[first + k], region]
    smoothed[point, region] = (1.0 - step) * value + step * total / float(count)


@wp.kernel
def smooth_weights_rows(
    first: int,
    starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    moving: wp.array(dtype=wp.int32),
    step: float,
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    smoothed: wp.array2d(dtype=wp.float32),
):
    """:func:`smooth_weights_step` a point at a time, every region in the thread (rows read whole: the
    CPU's chunked form). Launch: ``dim = points of the chunk``, point ``first + tid``."""
    point = first + wp.tid()
    begin = starts[point]
    count = starts[point + 1] - begin
    regions = weights.shape[1]
    if moving[point] == 0 or count == 0:
        for region in range(regions):
            smoothed[point, region] = weights[point, region]
        return
    share = step / float(count)
    for region in range(regions):
        smoothed[point, region] = (1.0 - step) * weights[point, region]
    for k in range(count):
        neighbour = neighbours[begin + k]
        for region in range(regions):
            smoothed[point, region] = smoothed[point, region] + share * weights[neighbour, region]


@wp.kernel
def dense_rows(
    first: int,
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    dense: wp.array2d(dtype=wp.float32),
):
    """A point's row of every region's weight from its (index, weight) pairs (a region twice adds up),
    normalized where the point has weight (:func:`dense_weights` on the device). Launch: ``dim = points
    of the chunk``, point ``first + tid``."""
    point = first + wp.tid()
    for region in range(dense.shape[1]):
        dense[point, region] = 0.0
    total = float(0.0)  # noqa: UP018  (a Warp variable the loop updates)
    for slot in range(indices.shape[1]):
        region = indices[point, slot]
        if region >= 0:
            dense[point, region] = dense[point, region] + weights[point, slot]
            total += weights[point, slot]
    if total > 0.0:
        for region in range(dense.shape[1]):
            dense[point, region] = dense[point, region] / total


@wp.kernel
def top_rows(
    first: int,
    dense: wp.array2d(dtype=wp.float32),
    # outputs
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
):
    """A point's K heaviest positive weights of its dense row, heaviest first (ties: the lower region),
    normalized to sum 1; unused slots (-1, -1). K is the outputs' width. Launch: ``dim = points of the
    chunk``, point ``first + tid``."""
    point = first + wp.tid()
    k = indices.shape[1]
    for slot in range(k):
        indices[point, slot] = -1
        weights[point, slot] = -1.0
    filled = int(0)  # noqa: UP018  (Warp variables the loops update)
    for region in range(dense.shape[1]):
        w = dense[point, region]
        if w > 0.0 and (filled < k or w > weights[point, k - 1]):
            slot = wp.min(filled, k - 1)
            while slot > 0 and weights[point, slot - 1] < w:  # an equal weight stays ahead: the lower region
                indices[point, slot] = indices[point, slot - 1]
                weights[point, slot] = weights[point, slot - 1]
                slot -= 1
            indices[point, slot] = region
            weights[point, slot] = w
            if filled < k:
                filled += 1
    total = float(0.0)  # noqa: UP018
    for slot in range(filled):
        total += weights[point, slot]
    for slot in range(filled):
        weights[point, slot] = weights[point, slot] / total


@wp.kernel
def nearest_in_grid(
    first: int,
    grid: wp.uint64,
    grid_points: wp.array(dtype=wp.vec3),
    queries: wp.array(dtype=wp.vec3),
    radius: float,
    # outputs
    nearest: wp.array(dtype=wp.int32),
    distances: wp.array(dtype=wp.float32),
):
    """The grid point nearest each query within ``radius`` (-1 if none); ties go to the lower index.
    Launch: ``dim = queries of the chunk``, query ``first + tid``."""
    i = first + wp.tid()
    q = queries[i]
    best = int(-1)  # noqa: UP018  (Warp variables the loop updates)
    best_distance = float(radius)  # noqa: UP018
    neighbours = wp.hash_grid_query(grid, q, radius)
    for j in neighbours:
        d = wp.length(grid_points[j] - q)
        if d < best_distance or (d == best_distance and best >= 0 and j < best):
            best = j
            best_distance = d
    nearest[i] = best
    distances[i] = best_distance


@wp.kernel
def gather_points(
    first: int,
    points: wp.array(dtype=wp.vec3d),
    rows: wp.array(dtype=wp.int32),
    flip: wp.vec3,
    # outputs
    gathered: wp.array(dtype=wp.vec3),
):
    """``gathered[i] = points[rows[i]]`` scaled by ``flip`` (1 or -1 an axis: a mirror image), float32.
    Launch: ``dim = rows of the chunk``, row ``first + tid``."""
    i = first + wp.tid()
    gathered[i] = wp.cw_mul(wp.vec3(points[rows[i]]), flip)


@wp.kernel
def copy_pairs(
    first: int,
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    out_indices: wp.array2d(dtype=wp.int32),
    out_weights: wp.array2d(dtype=wp.float32),
):
    """A point's (index, weight) pairs copied. Launch: ``dim = points of the chunk``, point ``first + tid``."""
    point = first + wp.tid()
    for k in range(indices.shape[1]):
        out_indices[point, k] = indices[point, k]
        out_weights[point, k] = weights[point, k]


@wp.kernel
def mirror_influences(
    first: int,
    targets: wp.array(dtype=wp.int32),
    sources: wp.array(dtype=wp.int32),
    nearest: wp.array(dtype=wp.int32),
    partners: wp.array(dtype=wp.int32),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    # outputs: the target rows
    out_indices: wp.array2d(dtype=wp.int32),
    out_weights: wp.array2d(dtype=wp.float32),
):
    """Target point ``targets[i]`` takes the pairs of source point ``sources[nearest[i]]``, each region
    swapped for its partner (an unused slot's -1 kept). Launch: ``dim = targets of the chunk``, target
    ``first + tid``."""
    i = first + wp.tid()
    target = targets[i]
    source = sources[nearest[i]]
    for k in range(indices.shape[1]):
        region = indices[source, k]
        if region >= 0:
            region = partners[region]
        out_indices[target, k] = region
        out_weights[target, k] = weights[source, k]


@wp.kernel
def closest_on_surface(
    first: int,
    mesh: wp.uint64,
    queries: wp.array(dtype=wp.vec3),
    query_normals: wp.array(dtype=wp.vec3),
    vertex_normals: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    max_distance: float,
    min_cosine: float,
    # outputs
    faces: wp.array(dtype=wp.int32),
    barycentric: wp.array(dtype=wp.vec3),
    accepted: wp.array(dtype=wp.int32),
):
    """Each query's closest point on the mesh (face, barycentric weights of its corners); accepted when it
    lies within ``max_distance`` and the surfaces' normals within the angle whose cosine is ``min_cosine``.
    Launch: ``dim = queries of the chunk``, query ``first + tid``."""
    i = first + wp.tid()
    q = queries[i]
    hit = wp.mesh_query_point_no_sign(mesh, q, 1.0e30)
    faces[i] = -1
    accepted[i] = 0
    if not hit.result:
        return
    face = hit.face
    w = wp.vec3(hit.u, hit.v, 1.0 - hit.u - hit.v)
    faces[i] = face
    barycentric[i] = w
    closest = wp.mesh_eval_position(mesh, face, hit.u, hit.v)
    normal = (
        w[0] * vertex_normals[indices[3 * face]]
        + w[1] * vertex_normals[indices[3 * face + 1]]
        + w[2] * vertex_normals[indices[3 * face + 2]]
    )
    length = wp.length(normal)
    cosine = float(1.0)  # noqa: UP018  (a Warp variable set in a branch)
    if length > 0.0:
        cosine = wp.dot(normal / length, query_normals[i])
    if wp.length(closest - q) <= max_distance and cosine >= min_cosine:
        accepted[i] = 1


@wp.kernel
def unit_normals(
    sums: wp.array2d(dtype=wp.vec3),
    # outputs
    normals: wp.array(dtype=wp.vec3),
):
    """A point's summed face normals (row 0 of ``sums``) as a unit vector; (0, 0, 1) for a point on no
    face (as :func:`~warp_skin.device.mush.surface_normals`). Launch: ``dim = point_count``."""
    point = wp.tid()
    normal = sums[0, point]
    length = wp.length(normal)
    normals[point] = wp.where(length > 0.0, normal / length, wp.vec3(0.0, 0.0, 1.0))


@wp.kernel
def blend_corner_rows(
    first: int,
    faces: wp.array(dtype=wp.int32),
    barycentric: wp.array(dtype=wp.vec3),
    triangles: wp.array(dtype=wp.int32),
    source_rows: wp.array2d(dtype=wp.float32),
    # outputs
    rows: wp.array2d(dtype=wp.float32),
):
    """A target point's dense row: its closest source triangle's corner rows blended by the barycentric
    weights (each clamped to [0, 1]); a point with no closest face gets zeros. Launch: ``dim = points of
    the chunk``, point ``first + tid``."""
    point = first + wp.tid()
    face = faces[point]
    if face < 0:
        for region in range(rows.shape[1]):
            rows[point, region] = 0.0
        return
    w = barycentric[point]
    w0, w1, w2 = wp.clamp(w[0], 0.0, 1.0), wp.clamp(w[1], 0.0, 1.0), wp.clamp(w[2], 0.0, 1.0)
    a, b, c = triangles[3 * face], triangles[3 * face + 1], triangles[3 * face + 2]
    for region in range(rows.shape[1]):
        rows[point, region] = w0 * source_rows[a, region] + w1 * source_rows[b, region] + w2 * source_rows[c, region]


@wp.kernel
def harmonic_rhs(
    first: int,
    unknown: wp.array(dtype=wp.int32),
    starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    position: wp.array(dtype=wp.int32),
    rows: wp.array2d(dtype=wp.float32),
    # outputs
    rhs: wp.array(dtype=wp.float64),
):
    """The harmonic system's right-hand side at unknown point ``first + tid``: each region's sum of its
    known neighbours' weights (``position`` -1), written at ``region * unknown_count + i`` (a region's
    column after another). Launch: ``dim = unknown points of the chunk``."""
    i = first + wp.tid()
    point = unknown[i]
    count = unknown.shape[0]
    for region in range(rows.shape[1]):
        total = wp.float64(0.0)
        for edge in range(starts[point], starts[point + 1]):
            other = neighbours[edge]
            if position[other] < 0:
                total += wp.float64(rows[other, region])
        rhs[region * count + i] = total


@wp.kernel
def harmonic_triplets(
    first: int,
    unknown: wp.array(dtype=wp.int32),
    starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    position: wp.array(dtype=wp.int32),
    firsts: wp.array(dtype=wp.int32),
    # outputs
    rows: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
):
    """Unknown point ``first + tid``'s row of the harmonic system (the uniform Laplacian of the unknown
    points), as triplets from ``firsts[i]``: its degree on the diagonal, then an entry an edge, -1 at an
    unknown neighbour's column and 0 on the diagonal at a known one. Launch: ``dim = unknown points of
    the chunk``."""
    i = first + wp.tid()
    point = unknown[i]
    slot = firsts[i]
    rows[slot] = i
    columns[slot] = i
    values[slot] = wp.float64(starts[point + 1] - starts[point])
    for edge in range(starts[point], starts[point + 1]):
        slot += 1
        other = position[neighbours[edge]]
        rows[slot] = i
        columns[slot] = wp.where(other >= 0, other, i)
        values[slot] = wp.where(other >= 0, wp.float64(-1.0), wp.float64(0.0))


@wp.kernel
def harmonic_scatter(
    first: int,
    unknown: wp.array(dtype=wp.int32),
    solution: wp.array(dtype=wp.float64),
    # outputs
    rows: wp.array2d(dtype=wp.float32),
):
    """Unknown point ``first + tid``'s row from the solution (laid out as :func:`harmonic_rhs`'s), negative
    values clipped to 0. Launch: ``dim = unknown points of the chunk``."""
    i = first + wp.tid()
    count = unknown.shape[0]
    for region in range(rows.shape[1]):
        rows[unknown[i], region] = wp.float32(wp.max(solution[region * count + i], wp.float64(0.0)))


# --- helpers --------------------------------------------------------------------------------------
def _with_weights(capture: Capture, indices: np.ndarray, weights: np.ndarray) -> Capture:
    """A copy of ``capture`` with new (index, weight) pairs; regions, rest matrices and settings kept."""
    return dataclasses.replace(capture, indices=indices, weights=weights)


def _used_weights(capture: Capture) -> np.ndarray:
    """The weights with unused slots at 0 (float64)."""
    return np.where(capture.indices >= 0, capture.weights, 0.0).astype(np.float64)


def dense_weights(capture: Capture) -> np.ndarray:
    """shape [point_count, region_count], float32: every point's weight of every region, normalized where
    the point has weights (a point with none keeps a row of zeros)."""
    rows = np.repeat(np.arange(capture.point_count), capture.max_influences).reshape(capture.indices.shape)
    used = capture.indices >= 0
    cells = rows[used] * capture.region_count + capture.indices[used]  # a region twice in a point adds up
    size = capture.point_count * capture.region_count
    dense = np.bincount(cells, weights=capture.weights[used], minlength=size).reshape(capture.point_count, -1)
    sums = dense.sum(axis=1, keepdims=True)
    return (dense / np.where(sums > 0, sums, 1.0)).astype(np.float32)


def _spans(points: np.ndarray) -> np.ndarray:
    """float64 [3]: the points' extent along x, y and z ([count, 3], count >= 1), a column at a time
    (numpy's axis-0 reduction of an [count, 3] array is ten times slower)."""
    return np.array([float(np.ptp(points[:, axis])) for axis in range(points.shape[1])])


def _largest_span(points: np.ndarray) -> float:
    """The points' largest extent along x, y or z ([count, 3], count >= 1)."""
    return float(_spans(points).max())


def _points(name: str, points, count: int | None = None) -> np.ndarray:
    return finite_array(name, points, shape=(count, 3), error=UsageError)


def _faces(name: str, faces, point_count: int) -> np.ndarray:
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= point_count):
        raise UsageError(f"{name}: a corner is past the mesh's {point_count} points")
    return faces


def _whole(name: str, value, low: int) -> int:
    return whole_number(name, value, low, error=UsageError)


def _device(device):
    _runtime.init_warp()
    return _runtime.resolve_device(device)


# --- per point ------------------------------------------------------------------------------------
def normalize(capture: Capture) -> Capture:
    """Each point's weights divided by their sum (heaviest first); a point with no weight stays so."""
    indices, weights = ordered_pairs(np.where(capture.indices >= 0, capture.indices, 0), _used_weights(capture))
    return _with_weights(capture, indices, weights)


def limit(capture: Capture, max_influences: int) -> Capture:
    """The ``max_influences`` heaviest pairs of each point, renormalized (K becomes at most that)."""
    k = _whole("max_influences", max_influences, 1)
    indices, weights = ordered_pairs(np.where(capture.indices >= 0, capture.indices, 0), _used_weights(capture))
    k = min(k, capture.max_influences)
    indices, weights = ordered_pairs(indices[:, :k], np.where(indices[:, :k] >= 0, weights[:, :k], 0.0))
    return _with_weights(capture, indices, weights)


def prune(capture: Capture, threshold: float) -> Capture:
    """Pairs whose normalized weight is under ``threshold`` dropped and the rest renormalized; a point whose
    pairs are all under it keeps its heaviest."""
    threshold = finite_number("threshold", threshold, error=UsageError)
    if not 0 <= threshold <= 1:
        raise UsageError(f"threshold: {threshold:g} (a weight, 0 to 1)")
    indices, weights = ordered_pairs(np.where(capture.indices >= 0, capture.indices, 0), _used_weights(capture))
    keep = (indices >= 0) & (weights >= threshold)
    keep[:, 0] |= indices[:, 0] >= 0  # the heaviest always stays
    indices, weights = ordered_pairs(indices, np.where(keep, weights, 0.0))
    return _with_weights(capture, indices, weights)


# --- over the mesh --------------------------------------------------------------------------------
def roughness(capture: Capture, faces) -> float:
    """The weights' roughness over the mesh: the sum over its edges of the squared difference of the two
    points' (normalized, dense) weights."""
    from .mush import mesh_neighbours

    dense = dense_weights(capture).astype(np.float64)
    starts, neighbours = mesh_neighbours(_faces("faces", faces, capture.point_count), capture.point_count)
    sources = np.repeat(np.arange(capture.point_count), np.diff(starts))
    once = sources < neighbours
    return float(((dense[sources[once]] - dense[neighbours[once]]) ** 2).sum())


def smooth(
    capture: Capture,
    faces,
    *,
    iterations: int = 10,
    step: float = 0.5,
    group=None,
    max_influences: int | None = None,
    device=None,
    threads: int | None = None,
) -> Capture:
    """Laplacian smoothing of the weights over the mesh's edges.

    Each step moves every point's weight of every region a fraction ``step`` toward the mean of its edge
    neighbours'; the weights stay non-negative and sum to 1 (each step is a convex combination). The K
    largest are kept afterwards.

    Args:
        capture: the capture, made for the mesh's points.
        faces: shape [triangle_count, 3], the mesh's triangles.
        iterations: smoothing steps (0 to 10000).
        step: the step's size, 0 < step <= 1.
        group: point numbers or a boolean mask over the points: only these are smoothed; the others keep
            their weights unchanged (and hold their neighbours' smoothing, as a boundary).
        max_influences: K of the result (default the input's); smoothing spreads a point's weight to
            its neighbours' regions.
        device: Warp device.
        threads: CPU cores the steps run on, in point chunks (default: the process's); ignored on CUDA.

    Returns:
        a new Capture.
    """
    from .mush import check_settings, device_neighbours

    iterations, step = check_settings(iterations, step)
    k = capture.max_influences if max_influences is None else _whole("max_influences", max_influences, 1)
    k = min(k, max(1, capture.region_count))  # no more slots than regions
    n = capture.point_count
    faces = _faces("faces", faces, n)
    moving = np.ones(n, dtype=np.int32)
    if group is not None:
        mask = np.asarray(group)
        if mask.dtype == bool:
            if mask.shape != (n,):
                raise UsageError(f"group: a mask of {mask.size} for {n} points")
            moving = mask.astype(np.int32)
        else:
            numbers = np.asarray(mask, dtype=np.int64).reshape(-1)
            if numbers.size and (numbers.min() < 0 or numbers.max() >= n):
                raise UsageError(f"group: point {int(numbers.max())} is out of range for {n} points")
            moving = np.zeros(n, dtype=np.int32)
            moving[numbers] = 1
    device = _device(device)
    starts, neighbours = device_neighbours(faces, n, device, threads=threads)
    if capture.region_count:
        indices, weights = _smoothed_pairs(capture, starts, neighbours, moving, iterations, step, k, device, threads)
    else:  # no region: every pair unused
        indices, weights = top_pairs(np.zeros((n, 0), np.float32), k)
    held = moving == 0
    out_k = max(k, capture.max_influences) if held.any() else k
    if out_k > k:
        pad = ((0, 0), (0, out_k - k))
        indices, weights = np.pad(indices, pad, constant_values=-1), np.pad(weights, pad, constant_values=-1.0)
    if held.any():  # points outside the group: their own pairs, as they were
        original = ordered_pairs(np.where(capture.indices >= 0, capture.indices, 0), _used_weights(capture))
        pad = ((0, 0), (0, out_k - capture.max_influences))
        indices[held] = np.pad(original[0], pad, constant_values=-1)[held]
        weights[held] = np.pad(original[1], pad, constant_values=-1.0)[held]
    return _with_weights(capture, indices, weights)


class _RowKernels:
    """Per-point weight kernels on one device: in point chunks on a pool of ``threads`` CPU cores (default
    the process's), one launch on CUDA. A context manager: the pool ends with the block."""

    def __init__(self, device, point_count: int, threads: int | None = None):
        self.device, self.point_count, self.threads = device, point_count, threads

    def __enter__(self):
        self._chunks = _cpu_chunks(self.threads) if self.device.is_cpu else contextlib.nullcontext((None, None))
        self.cache, self.pool = self._chunks.__enter__()
        return self

    def __exit__(self, *error):
        return self._chunks.__exit__(*error)

    def per_point(self, kernel, params) -> None:
        """``kernel`` over every point; ``params()`` its arguments after the chunk's first point."""
        launch_point_chunks(kernel, self.device, self.point_count, 1, lambda _pose, first, _count: [first, *params()],
                            cache=self.cache, pool=self.pool)  # fmt: skip

    def items(self, kernel, count: int, params: list) -> None:
        """``kernel`` over ``count`` items (its first argument the chunk's first item), in chunks on the CPU."""
        launch_items(kernel, self.device, count, params, cache=self.cache, pool=self.pool)

    def dense(self, capture: Capture):
        """shape [point_count, region_count], Warp float32 on the device: :func:`dense_weights`."""
        pairs = [wp.array(capture.indices, dtype=wp.int32, device=self.device),
                 wp.array(capture.weights, dtype=wp.float32, device=self.device)]  # fmt: skip
        out = wp.empty((self.point_count, capture.region_count), dtype=wp.float32, device=self.device)
        self.per_point(dense_rows, lambda: [*pairs, out])
        return out

    def top(self, dense, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Each row's K heaviest pairs (int32 and float32, shape [point_count, K]), as
        :func:`~warp_skin.model.capture.top_pairs` (ties: the lower region), from dense rows on the device."""
        width = min(k, dense.shape[1])  # the pairs a row can fill; padded to K after
        if width == 0:  # no region: every pair unused
            return top_pairs(np.zeros((self.point_count, 0), np.float32), k)
        top = [wp.empty((self.point_count, width), dtype=wp.int32, device=self.device),
               wp.empty((self.point_count, width), dtype=wp.float32, device=self.device)]  # fmt: skip
        self.per_point(top_rows, lambda: [dense, *top])
        indices, weights = top[0].numpy(), top[1].numpy()
        if width < k:
            pad = ((0, 0), (0, k - width))
            indices, weights = np.pad(indices, pad, constant_values=-1), np.pad(weights, pad, constant_values=-1.0)
        return indices, weights


def _smoothed_pairs(capture: Capture, starts, neighbours, moving, iterations: int, step: float, k: int, device,
                    threads: int | None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The smoothed weights' K heaviest pairs a point (int32 and float32, shape [point_count, K]): the
    dense rows made, smoothed and cut back to K on the device, in point chunks on every core on the CPU
    (``starts``, ``neighbours``: the mesh's edges, Warp int32 on ``device``)."""
    n, regions = capture.point_count, capture.region_count
    inputs = [starts, neighbours, wp.array(moving, dtype=wp.int32, device=device), float(step)]
    with _RowKernels(device, n, threads) as rows:
        current = rows.dense(capture)
        other = wp.empty_like(current)
        for _ in range(iterations):
            if device.is_cuda:  # a thread a (point, region): neighbouring threads read neighbouring floats
                wp.launch(smooth_weights_step, dim=(n, regions), inputs=[*inputs, current], outputs=[other],
                          device=device)  # fmt: skip
            else:  # a thread a point
                rows.per_point(smooth_weights_rows, lambda current=current, other=other: [*inputs, current, other])
            current, other = other, current
        return rows.top(current, k)


def mirror_paths(paths, rename=None) -> list[int]:
    """For each region, the index of its mirrored partner (itself for a region of neither side).

    Args:
        paths: the capture's ``pCaptPath`` entries.
        rename: ``[(left, right), ...]`` plain text pairs swapped both ways (``("L_", "R_")``); default
            :data:`SIDE_PATTERNS`.

    Raises:
        CaptureError: a region of one side whose partner is not in the capture (named).
    """
    lookup = {path: i for i, path in enumerate(paths)}
    swaps = _side_swaps(rename)
    partners = []
    for path in paths:
        mirrored = path
        for left, right_text, right, left_text in swaps:
            if left.search(path):
                mirrored = left.sub(right_text, path)
                break
            if right.search(path):
                mirrored = right.sub(left_text, path)
                break
        if mirrored not in lookup:
            raise CaptureError(f"pCaptPath: region {path!r} has no mirrored partner (no {mirrored!r} in the capture)")
        partners.append(lookup[mirrored])
    return partners


def mirror(
    capture: Capture,
    points,
    *,
    axis: str = "x",
    source: str = "+",
    rename=None,
    tolerance: float | None = None,
    device=None,
    threads: int | None = None,
) -> Capture:
    """Mirror weights across the plane ``axis = 0``: each point on the target side takes the weights of the
    source-side point nearest its mirror image, with region names swapped; points on the plane (within
    ``tolerance``) keep theirs.

    Args:
        capture: the capture, made for ``points``.
        points: shape [point_count, 3], the rest points.
        axis: ``"x"``, ``"y"`` or ``"z"``: the plane's normal.
        source: ``"+"`` (the positive side is copied onto the negative) or ``"-"``.
        rename: text pairs swapped both ways (``[("L_", "R_")]``); default :data:`SIDE_PATTERNS`.
        tolerance: how far from the plane a point counts as on it (default 1e-5 of the mesh's size).
        device: Warp device.
        threads: CPU cores the nearest-point search runs on, in chunks (default: the process's); ignored
            on CUDA.
    """
    if axis not in ("x", "y", "z"):
        raise UsageError(f"axis: {axis!r} is not x, y or z")
    if source not in ("+", "-"):
        raise UsageError(f"source: {source!r} is not '+' or '-'")
    points = np.ascontiguousarray(_points("points", points, capture.point_count), dtype=np.float64)
    a = "xyz".index(axis)
    spans = _spans(points) if len(points) else np.ones(3)
    scale = float(spans.max())
    tolerance = (
        1e-5 * max(scale, 1e-12) if tolerance is None else finite_number("tolerance", tolerance, error=UsageError)
    )
    side = points[:, a] if source == "+" else -points[:, a]
    sources, targets = np.nonzero(side > tolerance)[0], np.nonzero(side < -tolerance)[0]
    partners = np.asarray(mirror_paths(capture.paths, rename), dtype=np.int32)
    if not len(targets):
        return _with_weights(capture, capture.indices.copy(), capture.weights.copy())
    if not len(sources):
        raise UsageError(f"source: no point on the {source}{axis} side to mirror from")
    device = _device(device)
    with _cpu_chunks(threads) if device.is_cpu else contextlib.nullcontext((None, None)) as (cache, pool):
        # The gathers, the copy and the mirrored rows are kernels (in chunks on the CPU's pool).
        host = device.is_cpu  # the host arrays themselves, not copies
        rest = wp.array(points, dtype=wp.vec3d, device=device, copy=not host)
        sources = wp.array(sources.astype(np.int32), dtype=wp.int32, device=device, copy=not host)
        targets = wp.array(targets.astype(np.int32), dtype=wp.int32, device=device, copy=not host)
        flip = wp.vec3(*(-1.0 if k == a else 1.0 for k in range(3)))
        grid_points = wp.empty(sources.shape[0], dtype=wp.vec3, device=device)
        images = wp.empty(targets.shape[0], dtype=wp.vec3, device=device)
        launch_items(gather_points, device, sources.shape[0], [rest, sources, wp.vec3(1.0, 1.0, 1.0), grid_points],
                     cache=cache, pool=pool)  # fmt: skip
        launch_items(gather_points, device, targets.shape[0], [rest, targets, flip, images], cache=cache, pool=pool)
        nearest = _nearest(grid_points, images, spans, scale, device, cache, pool)  # spans: the sources' at most
        pairs = [wp.array(capture.indices, dtype=wp.int32, device=device, copy=False),
                 wp.array(capture.weights, dtype=wp.float32, device=device, copy=False)]  # fmt: skip
        out = [wp.empty_like(pairs[0]), wp.empty_like(pairs[1])]  # the capture is left as it is
        launch_items(copy_pairs, device, capture.point_count, [*pairs, *out], cache=cache, pool=pool)
        params = [targets, sources, nearest, wp.array(partners, dtype=wp.int32, device=device), *pairs, *out]
        launch_items(mirror_influences, device, targets.shape[0], params, cache=cache, pool=pool)
        indices, weights = out[0].numpy(), out[1].numpy()
    return _with_weights(capture, indices, weights)


@contextlib.contextmanager
def _cpu_chunks(threads: int | None):
    """(a launch cache, a pool of ``threads`` workers, default the process's cores) for point chunks on
    the CPU, the pool ended when the block does."""
    pool = CpuPool(default_threads() if threads is None else _whole("threads", threads, 1))
    try:
        yield LaunchCache(), pool
    finally:
        pool.close()


MAX_GRID_CELLS = 1 << 22
"""The most cells a nearest-point hash grid has (two int32 a cell)."""


def _grid_cells(extent: np.ndarray, radius: float) -> tuple[int, int, int]:
    """A hash grid's cells an axis for points spanning ``extent`` ([3]) in cells ``radius`` wide: enough
    that no two cells the points span share a slot (a grid wraps around), the longest axis halved while
    there are more than :data:`MAX_GRID_CELLS` (a surface's points then fill few of the slots)."""
    cells = [int(min(np.ceil(span / radius) + 1, MAX_GRID_CELLS)) for span in extent]
    while cells[0] * cells[1] * cells[2] > MAX_GRID_CELLS:
        longest = int(np.argmax(cells))
        cells[longest] = max(1, cells[longest] // 2)
    return cells[0], cells[1], cells[2]


def _nearest(grid_points, queries, extent: np.ndarray, scale: float, device, cache, pool):
    """wp.array of int32 on ``device``: the index of the grid point nearest each query (``grid_points``,
    ``queries``: wp.array of vec3 on ``device``; ``extent`` [3]: the grid points' span an axis, or more; a
    hash grid, the radius doubled for queries it missed); on the CPU in query chunks on ``pool``."""
    count = grid_points.shape[0]
    radius = max(scale, 1e-6) * 2.0 / max(count, 1) ** 0.5  # a surface: spacing ~ size / sqrt(N)
    found = None  # host int32 [queries], once a pass has missed some
    pending = None  # the queries still missed (None: all of them, before the first pass)
    host_queries = None  # the queries on the host, once a pass has missed some
    while True:
        grid = wp.HashGrid(*_grid_cells(extent, radius), device=device)
        grid.build(grid_points, radius)
        asked = queries if pending is None else wp.array(host_queries[pending], dtype=wp.vec3, device=device)
        nearest = wp.empty(asked.shape[0], dtype=wp.int32, device=device)
        distances = wp.empty(asked.shape[0], dtype=wp.float32, device=device)
        params = [grid.id, grid_points, asked, float(radius), nearest, distances]
        launch_items(nearest_in_grid, device, asked.shape[0], params, cache=cache, pool=pool)
        hits = nearest.numpy()
        missed = hits < 0
        if pending is None and not missed.any():
            return nearest  # every query found in one pass: no host round trip of the result
        if found is None:
            found, pending, host_queries = hits, np.nonzero(missed)[0], queries.numpy()
        else:
            found[pending[~missed]] = hits[~missed]
            pending = pending[missed]
        if not len(pending):
            return wp.array(found, dtype=wp.int32, device=device)
        radius *= 2.0
        if radius > 4.0 * max(scale, 1e-6) + float(np.abs(host_queries).max(initial=0.0)) * 4.0:
            raise UsageError("points: a mirror image is farther from every source point than the mesh is wide")


def transfer(
    source_points,
    source_faces,
    capture: Capture,
    target_points,
    target_faces,
    *,
    max_distance: float | None = None,
    max_angle: float = 30.0,
    max_influences: int | None = None,
    device=None,
) -> Capture:
    """Robust weight transfer from a captured source mesh to a target mesh (a garment, a scan, a remesh).

    Each target point is matched to the closest point of the source surface and takes the barycentric
    blend of that triangle's corner weights, if the match lies within ``max_distance`` and the two
    surfaces' normals are within ``max_angle`` degrees. The other points are inpainted: their weights are
    the harmonic extension of the matched ones over the target's edges (uniform Laplacian, Dirichlet at the
    matched points), so they stay non-negative, sum to 1 and vary smoothly. A target island with no matched
    point takes its points' closest source points' weights.

    Args:
        source_points: shape [source_count, 3]; source_faces: [triangles, 3]; the captured mesh.
        capture: the source's capture.
        target_points: shape [target_count, 3]; target_faces: [triangles, 3]; the mesh to weight.
        max_distance: the farthest an accepted match may be (default 5% of the source's size).
        max_angle: the largest angle between the normals, in degrees (default 30).
        max_influences: K of the result (default the source capture's).
        device: Warp device.

    Returns:
        a Capture for the target's points (the source's regions and rest matrices).
    """
    source_points = _points("source_points", source_points, capture.point_count)
    target_points = _points("target_points", target_points)
    source_faces = _faces("source_faces", source_faces, len(source_points))
    target_faces = _faces("target_faces", target_faces, len(target_points))
    if not len(source_faces):
        raise UsageError("source_faces: the source mesh has no triangle to match against")
    size = _largest_span(source_points)
    max_distance = (
        0.05 * size if max_distance is None else finite_number("max_distance", max_distance, error=UsageError)
    )
    max_angle = finite_number("max_angle", max_angle, error=UsageError)
    if max_distance < 0 or not 0 <= max_angle <= 180:
        raise UsageError(
            f"max_distance, max_angle: {max_distance:g}, {max_angle:g} (a distance >= 0, 0 to 180 degrees)"
        )
    k = capture.max_influences if max_influences is None else _whole("max_influences", max_influences, 1)
    k = min(k, max(1, capture.region_count))  # no more slots than regions
    device = _device(device)
    mesh = wp.Mesh(
        points=wp.array(source_points.astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(source_faces.reshape(-1).astype(np.int32), dtype=wp.int32, device=device),
    )
    count = len(target_points)
    faces = wp.empty(count, dtype=wp.int32, device=device)
    barycentric = wp.zeros(count, dtype=wp.vec3, device=device)
    accepted = wp.empty(count, dtype=wp.int32, device=device)
    targets = wp.array(target_points.astype(np.float32), dtype=wp.vec3, device=device)
    queries = [
        mesh.id,
        targets,
        _point_normals(targets, target_faces, device),
        _point_normals(mesh.points, source_faces, device),
        mesh.indices,
        float(max_distance),
        float(math.cos(math.radians(max_angle))),
    ]
    with _RowKernels(device, capture.point_count) as rows:
        source_rows = rows.dense(capture)
    with _RowKernels(device, count) as rows:
        rows.per_point(closest_on_surface, lambda: [*queries, faces, barycentric, accepted])  # the BVH only read
        # Every target point's row from its closest source point; the unmatched ones' are solved for.
        blended = wp.empty((count, capture.region_count), dtype=wp.float32, device=device)
        rows.per_point(blend_corner_rows, lambda: [faces, barycentric, mesh.indices, source_rows, blended])
        matched = accepted.numpy().astype(bool)
        if not matched.all() and capture.region_count:
            _inpaint(blended, matched, target_faces, rows)
        indices, weights = rows.top(blended, k)
    return Capture(
        indices=indices,
        weights=weights,
        paths=list(capture.paths),
        rest_inverse=capture.rest_inverse,
        region_shapes=capture.region_shapes,
        skel_root=capture.skel_root,
        frame=capture.frame,
    )


HARMONIC_TOLERANCE = 1e-10
"""The conjugate gradients' relative residual for the harmonic inpainting on CUDA (each region's
column against its right-hand side; the weights then agree with the direct solve to about 1e-10)."""


def _point_normals(points, faces: np.ndarray, device):
    """shape [point_count], Warp vec3 on ``device``: unit area-weighted point normals of the triangles
    (``points``: a Warp vec3 array), summed by Delta Mush's face kernel. One launch, also on the CPU (its
    atomic adds are plain adds there), where it is faster than numpy's
    :func:`~warp_skin.device.mush.surface_normals` (benchmarks/RESULTS.md)."""
    from .mush import accumulate_face_normals

    count = points.shape[0]
    sums = wp.zeros((1, count), dtype=wp.vec3, device=device)
    triangles = wp.array(faces.astype(np.int32).reshape(-1, 3), dtype=wp.vec3i, device=device)
    wp.launch(accumulate_face_normals, dim=(1, len(faces)), inputs=[points.reshape((1, count)), triangles],
              outputs=[sums], device=device)  # fmt: skip
    normals = wp.empty(count, dtype=wp.vec3, device=device)
    wp.launch(unit_normals, dim=count, inputs=[sums], outputs=[normals], device=device)
    return normals


def _inpaint(rows, matched: np.ndarray, faces: np.ndarray, kernels: _RowKernels, solver: str | None = None) -> None:
    """The unmatched points' dense rows (``rows``: [point_count, region_count] Warp float32, each point's
    closest-source row) replaced in place by the harmonic extension of the matched ones over the mesh's
    edges; a connected part with no matched point keeps its closest-source rows.

    The system (the uniform Laplacian of the unknown points, Dirichlet at the known ones, a right-hand
    side a region, made on the device) is solved by ``solver``: ``"direct"``, scipy's sparse LU on the
    host; ``"cg"``, Warp's conjugate gradients (:func:`_harmonic_cg`) on the device, every region's column
    at once. None takes the faster as measured: conjugate gradients on CUDA, the LU on the CPU
    (benchmarks/RESULTS.md)."""
    require("scipy.sparse", "weights", "transfer: inpainting unmatched points")
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    from .mush import device_neighbours

    device = kernels.device
    n, regions = rows.shape
    edges = device_neighbours(faces, n, device, threads=kernels.threads)
    starts, neighbours = (a.numpy() for a in edges)
    parts, labels = connected_components(csr_matrix((np.ones(len(neighbours), np.int8), neighbours, starts),
                                                    shape=(n, n)), directed=False)  # fmt: skip
    anchored = np.bincount(labels[matched], minlength=parts) > 0
    unknown = np.nonzero(~matched & anchored[labels])[0].astype(np.int32)  # the parts with no match: as they are
    if not len(unknown):
        return
    count = len(unknown)
    position = np.full(n, -1, np.int32)
    position[unknown] = np.arange(count, dtype=np.int32)
    unknown_on, position_on = (wp.array(a, dtype=wp.int32, device=device) for a in (unknown, position))
    rhs = wp.empty(regions * count, dtype=wp.float64, device=device)
    kernels.items(harmonic_rhs, count, [unknown_on, *edges, position_on, rows, rhs])
    # The unknown points' rows of the Laplacian, as triplets: a row's first its degree on the diagonal,
    # then an entry an edge: -1 at an unknown neighbour, 0 on the diagonal at a known one.
    firsts = np.concatenate([[0], np.cumsum(np.diff(starts)[unknown] + 1)]).astype(np.int32)
    system = [wp.empty(int(firsts[-1]), dtype=dtype, device=device) for dtype in (wp.int32, wp.int32, wp.float64)]
    kernels.items(harmonic_triplets, count, [unknown_on, *edges, position_on,
                                             wp.array(firsts, dtype=wp.int32, device=device), *system])  # fmt: skip
    if solver is None:
        solver = "cg" if device.is_cuda else "direct"
    if solver == "cg":
        solution = _harmonic_cg(system, count, regions, rhs, device)
    else:
        from scipy.sparse.linalg import splu

        triplets = [a.numpy() for a in system]
        right = rhs.numpy().reshape(regions, count).T
        solved = splu(csr_matrix((triplets[2], (triplets[0], triplets[1])), shape=(count, count)).tocsc()).solve(right)
        solution = wp.array(np.ascontiguousarray(solved.T).reshape(-1), dtype=wp.float64, device=device)
    kernels.items(harmonic_scatter, count, [unknown_on, solution, rows])


def _harmonic_cg(system: list, count: int, columns: int, rhs, device):
    """shape [columns * count], Warp float64: the solution of ``system`` ((rows, columns, values) of a
    symmetric positive definite [count, count] matrix's triplets, Warp int32, int32 and float64 on
    ``device``; repeats summed) for each of ``columns`` right-hand sides (``rhs``,
    one after another) on ``device``, by Warp's batched conjugate gradients (``warp.optim.linear.cg`` on a
    :class:`~warp.optim.linear.MultiRHSOperator`, Jacobi preconditioned), to :data:`HARMONIC_TOLERANCE`.

    Raises:
        DeviceError: the iterations end with a column's residual above its tolerance.
    """
    import warp.sparse as sparse
    from warp.optim.linear import MultiRHSOperator, cg, preconditioner

    matrix = sparse.bsr_from_triplets(count, count, *system)
    solution = wp.zeros_like(rhs)
    _, residual, tolerance = cg(
        MultiRHSOperator(matrix, columns),
        rhs,
        solution,
        tol=HARMONIC_TOLERANCE,
        maxiter=max(count, 100),
        M=MultiRHSOperator(preconditioner(matrix, "diag"), columns),
        check_every=50,
    )
    if not residual <= tolerance:
        raise DeviceError(
            f"transfer: the inpainting's conjugate gradients ended at residual {residual:.3g} above {tolerance:.3g}"
        )
    return solution
