"""Delta Mush (Mancewicz et al. 2014; Houdini's Delta Mush SOP, Maya's deltaMush) over linear blending.

At rest, the mesh is smoothed (``iterations`` Laplacian steps of size ``step``: each point moves toward
the mean of its edge neighbours) and each point's offset from its smoothed self is stored in the smoothed
point's frame (normal: area-weighted face normal; tangent: toward its lowest-numbered neighbour,
projected off the normal). At each pose the linear-blend result is smoothed the same way and the stored
offsets are added back in the posed frames. The smoothing takes LBS's collapsing elbows and candy
wrappers out; the offsets put the rest surface's detail back. At the rest pose the rest mesh comes back.

Pinned points are held during smoothing and keep their skinned position. Points on no face (or on
degenerate faces only) keep a world-axis frame; boundary points smooth over the neighbours they have;
islands smooth on their own. The adjacency is CSR arrays on the device, built once from the faces; the
rest offsets are computed once for each (iterations, step, pinned points).

Not differentiable (no tape through the smoothing). On the CPU each smoothing step runs in point chunks
on the Deformer's worker threads (the step's chunks all finish before the next step starts), as the
skinning does; the face normals (a scatter) and the rest offsets run in one launch.
"""

import itertools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from .. import _runtime
from ..errors import UsageError
from ..model.checks import finite_number, whole_number
from .launching import default_threads, launch_point_chunks

__all__ = [
    "KEYS_A_RANGE",
    "PARALLEL_EDGE_FACES",
    "DeltaMush",
    "device_neighbours",
    "mesh_neighbours",
    "sorted_neighbours",
    "surface_normals",
]

MAX_ITERATIONS = 10_000


PARALLEL_EDGE_FACES = 1 << 17
"""From this many triangles :func:`mesh_neighbours` sorts the edges in ranges of source points (on
threads); below it, all at once."""
KEYS_A_RANGE = 1 << 17
"""About how many edge keys a range holds (a range's sort then works in a core's cache)."""


def mesh_neighbours(
    faces: np.ndarray, point_count: int, *, threads: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(starts [point_count + 1], neighbours [E]): each point's edge neighbours over the triangles,
    ascending, as int32 CSR arrays.

    Every edge both ways is a key ``source << 32 | target``; the keys are sorted (nearly sorted already:
    numpy's stable sort is fast on them), repeats and a corner's edges to itself dropped. From
    :data:`PARALLEL_EDGE_FACES` triangles, runs of triangles are keyed and grouped by range of source
    point, then each range (about :data:`KEYS_A_RANGE` keys) sorted on its own, on ``threads`` threads
    (default: the cores this process may use; numpy releases the GIL in these loops). The arrays are the
    same either way.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= point_count):
        raise UsageError(f"faces: a corner is past the mesh's {point_count} points")
    workers = default_threads() if threads is None else whole_number("threads", threads, 1, error=UsageError)
    parts = min(max(workers, 6 * len(faces) // KEYS_A_RANGE), 255, point_count)  # uint8 range numbers
    if len(faces) < PARALLEL_EDGE_FACES or parts < 2:
        counts, targets = _range_edges(_edge_keys(faces), 0, point_count)
    else:
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="warp_skin_edges") as pool:
            counts, targets = _edges_in_ranges(faces, point_count, parts, pool)
    starts = np.zeros(point_count + 1, dtype=np.int32)
    np.cumsum(counts, out=starts[1:])
    return starts, targets


def _edge_keys(faces: np.ndarray) -> np.ndarray:
    """uint64 [6 * face_count]: every edge of ``faces`` (int64 [F, 3]) both ways, ``source << 32 | target``.
    np.unique would do what :func:`_range_edges` does but is many times slower on 10M+ keys."""
    corners = [np.ascontiguousarray(faces[:, i], dtype=np.uint64) for i in range(3)]
    keys = np.empty(6 * len(faces), dtype=np.uint64)
    for slot, (source, target) in enumerate(itertools.permutations(corners, 2)):
        part = keys[slot * len(faces) : (slot + 1) * len(faces)]
        np.left_shift(source, np.uint64(32), out=part)
        np.bitwise_or(part, target, out=part)
    return keys


def _range_edges(keys: np.ndarray, first: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(edges a point [count], int64; targets, int32, ascending a point) of points ``first .. first +
    count`` from their edges' keys (sorted here, in place)."""
    keys.sort(kind="stable")
    if len(keys):
        unique = np.empty(len(keys), dtype=bool)
        unique[0] = True
        np.not_equal(keys[1:], keys[:-1], out=unique[1:])
        keys = keys[unique]
    sources = (keys >> np.uint64(32)).astype(np.int64)
    targets = keys.astype(np.uint32)
    keep = sources != targets
    return np.bincount(sources[keep] - first, minlength=count), targets[keep].astype(np.int32)


def _edges_in_ranges(faces: np.ndarray, point_count: int, parts: int, pool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_range_edges` of the whole mesh on ``pool``: ``parts`` runs of triangles keyed and grouped by
    range of source point (a radix sort of uint8 range numbers), then each of ``parts`` point ranges
    gathered from every run and sorted (``parts`` from 2 to 255)."""
    size = -(-point_count // parts)

    def grouped(run: int) -> tuple[np.ndarray, np.ndarray]:
        keys = _edge_keys(faces[len(faces) * run // parts : len(faces) * (run + 1) // parts])
        ranges = ((keys >> np.uint64(32)) // np.uint64(size)).astype(np.uint8)
        bounds = np.zeros(parts + 1, dtype=np.int64)
        np.cumsum(np.bincount(ranges, minlength=parts), out=bounds[1:])
        return keys[np.argsort(ranges, kind="stable")], bounds

    runs = list(pool.map(grouped, range(parts)))

    def edges_of(part: int) -> tuple[np.ndarray, np.ndarray]:
        keys = np.concatenate([keys[bounds[part] : bounds[part + 1]] for keys, bounds in runs])
        first = part * size
        return _range_edges(keys, first, max(0, min(size, point_count - first)))

    ranges = list(pool.map(edges_of, range(parts)))
    return np.concatenate([counts for counts, _ in ranges]), np.concatenate([targets for _, targets in ranges])


def device_neighbours(faces: np.ndarray, point_count: int, device, *, threads: int | None = None) -> tuple:
    """(starts [point_count + 1], neighbours [E]), Warp int32 on ``device``: :func:`mesh_neighbours`'s CSR
    arrays. On CUDA they are made there (:func:`sorted_neighbours`, below 357M triangles); on the CPU
    numpy's sort of the nearly sorted keys is the faster (benchmarks/RESULTS.md), on ``threads`` cores
    (default: the process's), and its arrays are copied over."""
    wp = _runtime.init_warp()
    faces = np.asarray(faces).reshape(-1, 3)
    if device.is_cuda and 0 < 6 * len(faces) < 2**31:  # the kernels' slots are int32
        return sorted_neighbours(faces, point_count, device)
    starts, neighbours = mesh_neighbours(faces, point_count, threads=threads)
    return wp.array(starts, dtype=wp.int32, device=device), wp.array(neighbours, dtype=wp.int32, device=device)


def sorted_neighbours(faces: np.ndarray, point_count: int, device) -> tuple:
    """:func:`device_neighbours`'s arrays made by kernels on ``device`` (``faces``: [face_count >= 1, 3]):
    every edge's key radix-sorted, repeats and edges to a corner itself dropped, the targets kept in
    order and counted a source."""
    wp = _runtime.init_warp()
    point_count = int(point_count)
    if faces.min() < 0 or faces.max() >= point_count:
        raise UsageError(f"faces: a corner is past the mesh's {point_count} points")
    count = 6 * len(faces)  # every edge both ways
    sentinel = point_count * point_count  # a corner's edge to itself: after every real key
    keys = wp.empty(2 * count, dtype=wp.int64, device=device)  # the second half: the sort's scratch
    wp.launch(edge_keys, dim=len(faces), inputs=[wp.array(faces.astype(np.int32), dtype=wp.vec3i, device=device),
              point_count], outputs=[keys], device=device)  # fmt: skip
    wp.utils.radix_sort_pairs(keys, wp.empty(2 * count, dtype=wp.int32, device=device), count,
                              end_bit=max(sentinel.bit_length(), 1))  # fmt: skip
    flags, slots = wp.empty(count, dtype=wp.int32, device=device), wp.empty(count, dtype=wp.int32, device=device)
    wp.launch(first_of_runs, dim=count, inputs=[keys, sentinel], outputs=[flags], device=device)
    wp.utils.array_scan(flags, slots, inclusive=False)
    last = np.concatenate([slots[count - 1 :].numpy(), flags[count - 1 :].numpy()])
    neighbours = wp.empty(int(last.sum()), dtype=wp.int32, device=device)
    counts = wp.zeros(point_count + 1, dtype=wp.int32, device=device)  # the last stays 0: the scan's total
    starts = wp.empty(point_count + 1, dtype=wp.int32, device=device)
    wp.launch(compact_neighbours, dim=count, inputs=[keys, flags, slots, point_count], outputs=[neighbours, counts],
              device=device)  # fmt: skip
    wp.utils.array_scan(counts, starts, inclusive=False)
    return starts, neighbours


def surface_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """shape like ``points`` ([..., point_count, 3]): unit area-weighted point normals of the triangles
    (a point on no face gets (0, 0, 1))."""
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    normals = np.zeros_like(points)
    for pose_points, pose_normals in zip(
        points.reshape(-1, *points.shape[-2:]), normals.reshape(-1, *points.shape[-2:]), strict=True
    ):
        a, b, c = (pose_points[faces[:, k]] for k in range(3))
        face_normals = np.cross(b - a, c - a)
        corners = faces.reshape(-1)  # each face's normal onto its three corners (bincount: no np.add.at loop)
        for axis in range(3):
            pose_normals[:, axis] = np.bincount(
                corners, weights=np.repeat(face_normals[:, axis], 3), minlength=len(pose_points)
            )
    lengths = np.linalg.norm(normals, axis=-1, keepdims=True)
    fallback = np.broadcast_to([0.0, 0.0, 1.0], normals.shape)
    return np.where(lengths > 0, normals / np.where(lengths > 0, lengths, 1.0), fallback)


def check_settings(iterations, step, names: tuple[str, str] = ("iterations", "step")) -> tuple[int, float]:
    """(iterations, step), checked: a whole number 0..10000 and a finite step in (0, 1]; a message names
    the caller's parameter (``names``)."""
    whole = isinstance(iterations, (int, np.integer)) and not isinstance(iterations, bool)
    if not whole or not 0 <= iterations <= MAX_ITERATIONS:
        raise UsageError(f"{names[0]}: {iterations!r} (a whole number, 0 to {MAX_ITERATIONS})")
    step = finite_number(names[1], step, error=UsageError)
    if not 0.0 < step <= 1.0:
        raise UsageError(f"{names[1]}: {step:g} (greater than 0, at most 1)")
    return int(iterations), step


# --- the kernels ----------------------------------------------------------------------------------
# --- the edge lists -----------------------------------------------------------------------------------
@wp.kernel
def edge_keys(
    faces: wp.array(dtype=wp.vec3i),
    point_count: wp.int64,
    # outputs
    keys: wp.array(dtype=wp.int64),
):
    """Triangle ``tid``'s six directed edges as keys ``source * point_count + target`` at ``6 * tid``; an
    edge from a corner to itself gets ``point_count ** 2``. Launch: ``dim = face_count``."""
    face = wp.tid()
    corners = faces[face]
    for k in range(3):
        a = wp.int64(corners[k])
        b = wp.int64(corners[(k + 1) % 3])
        forward = point_count * point_count
        backward = point_count * point_count
        if a != b:
            forward = a * point_count + b
            backward = b * point_count + a
        keys[6 * face + 2 * k] = forward
        keys[6 * face + 2 * k + 1] = backward


@wp.kernel
def first_of_runs(
    keys: wp.array(dtype=wp.int64),
    sentinel: wp.int64,
    # outputs
    flags: wp.array(dtype=wp.int32),
):
    """1 where sorted key ``tid`` is below ``sentinel`` and differs from the key before, else 0.
    Launch: ``dim = key_count``."""
    i = wp.tid()
    key = keys[i]
    first = key < sentinel
    if i > 0:
        first = first and keys[i - 1] != key
    flags[i] = wp.where(first, 1, 0)


@wp.kernel
def compact_neighbours(
    keys: wp.array(dtype=wp.int64),
    flags: wp.array(dtype=wp.int32),
    slots: wp.array(dtype=wp.int32),
    point_count: wp.int64,
    # outputs
    neighbours: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """A flagged key's target at its slot (the flags' exclusive scan) and one more edge for its source.
    Launch: ``dim = key_count``."""
    i = wp.tid()
    if flags[i] != 0:
        key = keys[i]
        neighbours[slots[i]] = wp.int32(key % point_count)
        wp.atomic_add(counts, wp.int32(key / point_count), 1)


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


# --- the launches ---------------------------------------------------------------------------------
class DeltaMush:
    """Delta Mush for one mesh on one device (see the module docstring).

    Args:
        rest_points: shape [point_count], Warp vec3, on the device.
        faces: shape [face_count, 3], the triangles.
        threads: CPU cores the edge lists are made on (default: the process's); the device's own on CUDA.
    """

    def __init__(self, rest_points, faces, threads: int | None = None):
        wp = _runtime.init_warp()
        self.device = rest_points.device
        self.point_count = int(rest_points.shape[0])
        self.rest_points = rest_points
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.starts, self.neighbours = device_neighbours(faces, self.point_count, self.device, threads=threads)
        self.faces = wp.array(faces.astype(np.int32), dtype=wp.vec3i, device=self.device)
        self.no_pins = wp.zeros(0, dtype=wp.int32, device=self.device)
        self._deltas: dict = {}

    def _smoothed(self, points, iterations: int, step: float, pinned, cache=None, pool=None):
        """``points`` ([P, N] vec3) after the smoothing steps, and the smoothed surface's normals; with a
        CPU pool (and the calling thread's launch cache), each step in point chunks."""
        _runtime.init_warp()
        current, spare = points, wp.empty_like(points)
        if iterations:
            current = wp.clone(points)
        chunked = pool is not None and cache is not None and self.device.is_cpu
        for _ in range(iterations):
            if chunked:

                def params_for(pose, first, count, source=current, target=spare):
                    return [source[pose], self.starts, self.neighbours, pinned, step, first, target[pose]]

                launch_point_chunks(
                    smooth_point_chunk,
                    self.device,
                    self.point_count,
                    int(points.shape[0]),
                    params_for,
                    cache=cache,
                    pool=pool,
                )
            else:
                for pose in range(int(points.shape[0])):
                    wp.launch(
                        smooth_point_chunk,
                        dim=self.point_count,
                        inputs=[current[pose], self.starts, self.neighbours, pinned, step, 0],
                        outputs=[spare[pose]],
                        device=self.device,
                    )
            current, spare = spare, current
        normals = wp.zeros_like(points)
        if self.faces.shape[0]:
            wp.launch(
                accumulate_face_normals,
                dim=(points.shape[0], self.faces.shape[0]),
                inputs=[current, self.faces],
                outputs=[normals],
                device=self.device,
            )
        return current, normals

    def rest_deltas(self, iterations: int, step: float, pinned, pinned_key):
        """shape [point_count] vec3: each rest point's offset in its smoothed frame (computed once)."""
        key = (iterations, step, pinned_key)
        if key not in self._deltas:
            _runtime.init_warp()
            rest = self.rest_points.reshape((1, self.point_count))
            smoothed, normals = self._smoothed(rest, iterations, step, pinned)
            deltas = wp.empty(self.point_count, dtype=wp.vec3, device=self.device)
            wp.launch(
                mush_rest_deltas,
                dim=self.point_count,
                inputs=[self.rest_points, smoothed, normals, self.starts, self.neighbours],
                outputs=[deltas],
                device=self.device,
            )
            self._deltas[key] = deltas
        return self._deltas[key]

    def apply(
        self, skinned, out, iterations: int, step: float, pinned=None, pinned_key=None, *, cache=None, pool=None
    ) -> None:
        """Delta Mush of the skinned points ([P, N] vec3) into ``out`` ([P, N] vec3).

        ``pinned``: [point_count] Warp int32, 1 = pinned, or None; ``pinned_key`` identifies it (the
        rest offsets are cached per key). ``cache``, ``pool``: the calling thread's launch cache and the
        Deformer's pool, for CPU chunks of the smoothing steps.
        """
        _runtime.init_warp()
        pins = self.no_pins if pinned is None else pinned
        deltas = self.rest_deltas(iterations, step, pins, pinned_key)
        smoothed, normals = self._smoothed(skinned, iterations, step, pins, cache, pool)
        wp.launch(
            mush_apply_deltas,
            dim=skinned.shape,
            inputs=[skinned, smoothed, normals, self.starts, self.neighbours, deltas, pins],
            outputs=[out],
            device=self.device,
        )
