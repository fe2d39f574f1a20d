"""Simulation to skin: a point sequence of one topology decomposed into bones and weights (SSDR, Le and
Deng 2012, as Dem Bones and SideFX Labs' Skinning Converter do), on Warp kernels (:mod:`.bones`).

The steps: the points are clustered into ``bones`` groups, each group's rigid transform a frame fitted
and each point moved to the bone that reproduces its trajectory best (SSDR's initialization), the bones
made one split at a time as Dem Bones makes them (the worst reproduced bone split at its worst point)
and duplicate bones moved to where the error is, on :data:`INIT_FRAMES` frames spread over the sequence;
then ``iterations`` rounds of weights (K a point, non-negative, summing to 1,
Laplacian-smoothed) and transforms. The reconstruction error (RMSE over every point of every frame) is
reported after each round.

A bone's rest transform is a translation to its group's rest centroid; its world transform at frame f is
that followed by the fitted rigid motion, so that the capture (``pCaptData`` the inverse of the rest
transform) and the per-frame region transforms deform the rest points back to the sequence with the
kernels (:class:`~warp_skin.Deformer`), and export as a skeleton animation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import _runtime
from ..errors import UsageError
from ..model.capture import Capture
from ..model.checks import finite_array, finite_number, whole_number

__all__ = ["Decomposition", "decompose"]

INIT_ROUNDS = 3
"""Rounds of the clustering once every bone is seeded."""

INIT_FRAMES = 24
"""Frames the clustering fits to, spread evenly over the sequence (first and last included): which bone
a point follows shows in a few poses; the rounds after it fit every frame."""

INIT_POINTS = 4096
"""Points the clustering fits to at most, a seeded random choice: a bone needs tens of points, not
thousands; every point then goes to the bone that reproduces it best over every frame."""

SPLIT_ROUNDS = 1
"""Rounds of the clustering after each bone split."""

SPLIT_SHARE = 0.2
"""The share of a split bone's points, the nearest (at rest) to its worst reproduced point, that start the
new bone; the rounds then move every point to the bone whose motion reproduces it best."""

MOVES_PER_BONE = 2
"""Tries a bone at most of moving a duplicate bone to the worst reproduced one (:func:`_moved_bones`)."""

MOVE_PATIENCE = 4
"""Undone moves in a row that end the moves."""

MOVE_COST = 1.0
"""The most a bone may cost to lose, as a share of the clustering's total error, to be moved."""

MOVE_ROUNDS = 2
"""Rounds of the clustering after each move."""

MOVE_GAIN = 0.003
"""The share by which a move must lower the clustering's total error to be kept."""

PATIENCE = 3
"""Rounds running whose RMSE falls by less than the tolerance that end the solve (Dem Bones' patience)."""

PRECISION = 5e-5
"""The RMSE, as a fraction of the rest points' size (their bounding-box diagonal), below which the
rounds stop: 0.1 mm on a 2 m character."""


@dataclass
class Decomposition:
    """A decomposed sequence.

    Attributes:
        capture: the points' weights as a capture of one region a bone (``bone0``, ...), K a point.
        xforms: shape [F, B, 4, 4], float64, row vectors: each bone's world transform at each frame.
        rest_xforms: shape [B, 4, 4]: each bone's rest transform (a translation to its group's centroid).
        rmse: the reconstruction error after each round (the clustering's last, then each iteration's),
            in the points' units.
        size: the rest points' bounding-box diagonal (for errors relative to the size).
    """

    capture: Capture
    xforms: np.ndarray
    rest_xforms: np.ndarray
    rmse: list[float] = field(default_factory=list)
    size: float = 1.0

    def poses(self, frames) -> dict:
        """``{frame number: Pose}`` of the bones' world transforms, for pose files and exports."""
        from ..io.files import Pose

        return {
            float(frame): Pose(xforms=dict(zip(self.capture.paths, self.xforms[f], strict=True)), object_xform=None)
            for f, frame in enumerate(frames)
        }


def _check(frames, rest, bones, max_influences, iterations, smoothness, tolerance, precision, seed, faces):
    frames = finite_array("frames", frames, shape=(None, None, 3), error=UsageError)
    if len(frames) < 2:
        raise UsageError(f"frames: {len(frames)} frame; decomposing a motion needs at least 2")
    count = frames.shape[1]
    rest = frames[0] if rest is None else finite_array("rest", rest, shape=(count, 3), error=UsageError)
    bones = whole_number("bones", bones, 1, error=UsageError)
    if bones > count:
        raise UsageError(f"bones: {bones} bones for {count} points")
    max_influences = whole_number("max_influences", max_influences, 1, error=UsageError)
    from .bones import CANDIDATES

    if max_influences > CANDIDATES:
        raise UsageError(f"max_influences: {max_influences} (at most {CANDIDATES})")
    iterations = whole_number("iterations", iterations, 0, error=UsageError)
    seed = whole_number("seed", seed, 0, error=UsageError)
    smoothness = finite_number("smoothness", smoothness, error=UsageError)
    if smoothness < 0:
        raise UsageError(f"smoothness: {smoothness} (at least 0)")
    tolerance = finite_number("tolerance", tolerance, error=UsageError)
    if not 0 <= tolerance < 1:
        raise UsageError(f"tolerance: {tolerance} (0 to below 1)")
    precision = finite_number("precision", precision, error=UsageError)
    if not 0 <= precision < 1:
        raise UsageError(f"precision: {precision} (0 to below 1)")
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if faces.size and (faces.min() < 0 or faces.max() >= count):
            raise UsageError(f"faces: a corner is past the {count} points")
    k = min(max_influences, bones)
    return frames, rest, bones, k, iterations, smoothness, tolerance, precision, seed, faces


def _rounds(kernels, data, labels: np.ndarray, rounds: int) -> np.ndarray:
    """k-means-like rounds: each bone's transforms fitted to its points, then each point moved to the bone
    that reproduces it best; a bone left empty is reseeded at the point worst reproduced."""
    everyone = [np.ones(data.bone_count, np.int32)]  # one bone a point: no two overlap
    used = int(labels.max()) + 1
    for _ in range(rounds):
        kernels.set_labels(data, labels)
        kernels.fit_transforms(data, everyone)
        moved = kernels.assign_points(data)
        labels = np.where(moved < used, moved, labels)  # bones not yet seeded stay out
        empty = np.setdiff1d(np.arange(used), labels)
        if len(empty):
            kernels.set_labels(data, labels)
            worst = np.argsort(-kernels.point_errors(data))
            labels[worst[: len(empty)]] = empty
    kernels.set_labels(data, labels)
    kernels.fit_transforms(data, everyone)
    return labels


def _split(kernels, data, rest: np.ndarray, labels: np.ndarray, new: int, rng, bones: int) -> np.ndarray:
    """The bone whose points are worst reproduced gives the :data:`SPLIT_SHARE` of its points nearest (at
    rest) to its worst point to bone ``new``; the seed breaks ties among equally bad points."""
    errors = kernels.point_errors(data).astype(np.float64)
    errors += rng.uniform(0.0, 1e-12, len(errors)) * max(float(errors.max()), 1e-30)
    per_bone = np.bincount(labels, weights=errors, minlength=bones)
    per_bone[new] = -1.0  # (an emptied bone is no candidate)
    worst_bone = int(np.argmax(per_bone))
    members = np.nonzero(labels == worst_bone)[0]
    far = members[np.argmax(errors[members])]
    distances = np.linalg.norm(rest[members] - rest[far], axis=1)
    nearer = distances <= np.quantile(distances, SPLIT_SHARE)  # a blob around the worst point
    labels = labels.copy()
    labels[members[nearer]] = new
    return labels


def _split_bones(kernels, data, rest: np.ndarray, bones: int, seed: int) -> np.ndarray:
    """The clustering that starts the solve, one bone split at a time (as Dem Bones starts): all points
    on one bone; then, until there are ``bones``, the worst reproduced bone split (:func:`_split`) and a
    few rounds (:func:`_rounds`) settling every bone; then :func:`_moved_bones`."""
    rng = np.random.default_rng(seed)
    labels = np.zeros(len(rest), dtype=np.int32)
    labels = _rounds(kernels, data, labels, 1)
    for new in range(1, bones):
        labels = _split(kernels, data, rest, labels, new, rng, new + 1)
        labels = _rounds(kernels, data, labels, SPLIT_ROUNDS)
    labels = _rounds(kernels, data, labels, INIT_ROUNDS)
    return _moved_bones(kernels, data, rest, labels, bones, rng)


def _moved_bones(kernels, data, rest: np.ndarray, labels: np.ndarray, bones: int, rng) -> np.ndarray:
    """Bones that duplicate another (two on one stretch of the motion, a local minimum of the clustering)
    moved to where the error is: a bone that costs little to lose (its points to their second-best
    bones: at most :data:`MOVE_COST` of the total error) is emptied, the worst reproduced bone split into
    it and :data:`MOVE_ROUNDS` rounds run. A move is kept when the total error falls by :data:`MOVE_GAIN`
    or more, else undone and the next cheapest bone tried; at most ``MOVES_PER_BONE * bones`` tries,
    ending after :data:`MOVE_PATIENCE` undone in a row."""
    if bones < 3:
        return labels
    total = float(kernels.point_errors(data).sum())
    failed: set[int] = set()
    for _ in range(MOVES_PER_BONE * bones):
        best, best_errors, second, second_errors = kernels.assign_two(data)
        cost = np.bincount(best, weights=(second_errors - best_errors).astype(np.float64), minlength=bones)
        cost[list(failed)] = np.inf
        victim = int(np.argmin(cost))
        if not cost[victim] <= MOVE_COST * total:
            break
        moved = np.where(best == victim, second, best).astype(np.int32)
        kernels.set_labels(data, moved)
        kernels.fit_transforms(data, [np.ones(bones, np.int32)])
        moved = _rounds(kernels, data, _split(kernels, data, rest, moved, victim, rng, bones), MOVE_ROUNDS)
        after = float(kernels.point_errors(data).sum())
        if after <= (1.0 - MOVE_GAIN) * total:
            labels, total, failed = moved, after, set()
            continue
        failed.add(victim)
        _rounds(kernels, data, labels, 0)  # back to the clustering before the move
        if len(failed) >= MOVE_PATIENCE:
            break
    return labels


def decompose(
    frames,
    rest=None,
    *,
    bones: int,
    max_influences: int = 4,
    iterations: int = 30,
    faces=None,
    smoothness: float = 1e-4,
    tolerance: float = 1e-3,
    precision: float = PRECISION,
    seed: int = 0,
    device=None,
    threads: int | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Decomposition:
    """Decompose a point sequence into ``bones`` rigid bones and K sparse weights a point.

    Args:
        frames: shape [F, N, 3], the points of every frame (F >= 2), one topology.
        rest: shape [N, 3], the rest points the weights apply to; None: the first frame.
        bones: B, the bones to solve for (1 to N).
        max_influences: K, weights a point (1 to 8).
        iterations: rounds of weights and transforms after the clustering.
        faces: shape [T, 3], the mesh's triangles, for the weights' smoothness (None: no smoothing).
        smoothness: Dem Bones' Laplacian weight smoothness (relative to each point's fit; 0: none).
        tolerance: Dem Bones' convergence test: the rounds stop once the RMSE has fallen by less than this
            fraction in :data:`PATIENCE` rounds running (0: always ``iterations`` rounds).
        precision: the rounds stop once the RMSE is at most this fraction of the rest points' size (their
            bounding-box diagonal; default :data:`PRECISION`); 0: only ``iterations`` and ``tolerance``
            end them.
        seed: picks the first cluster seed; the same seed gives the same result.
        device: Warp device.
        threads: CPU cores (default: the process's); ignored on CUDA.
        progress: called with (round, RMSE) after each round.

    Returns:
        a :class:`Decomposition`.

    Raises:
        UsageError: fewer than 2 frames, frames of another point count, NaN, ``bones`` out of range.
    """
    frames, rest, bones, k, iterations, smoothness, tolerance, precision, seed, faces = _check(
        frames, rest, bones, max_influences, iterations, smoothness, tolerance, precision, seed, faces
    )
    size = float(np.linalg.norm(np.ptp(rest, axis=0)))
    _runtime.init_warp()
    from ..device.launching import default_threads
    from ..device.mush import mesh_neighbours
    from . import bones as kernels

    device = _runtime.resolve_device(device)
    n, f = frames.shape[1], frames.shape[0]
    threads = default_threads() if threads is None else whole_number("threads", threads, 1, error=UsageError)
    neighbours = (mesh_neighbours(faces, n, threads=threads) if faces is not None and len(faces)
                  else (np.zeros(n + 1, np.int32), []))  # fmt: skip
    data = kernels.make_data(rest.astype(np.float32), frames.astype(np.float32), bones, k, neighbours, device, threads)
    try:
        rmse = []

        def report(errors):
            rmse.append(float(np.sqrt(errors.sum() / (n * f))))
            if progress is not None:
                progress(len(rmse), rmse[-1])

        spread = np.unique(np.round(np.linspace(0, f - 1, min(f, INIT_FRAMES))).astype(int))
        chosen = np.arange(n)
        if n > max(INIT_POINTS, 4 * bones):
            chosen = np.sort(np.random.default_rng(seed).choice(n, max(INIT_POINTS, 4 * bones), replace=False))
        if len(spread) < f or len(chosen) < n:
            # The clustering on a few frames and points; then every frame's transforms fitted to the
            # chosen points, every point moved to its best bone and the transforms fitted again.
            few = kernels.make_data(
                rest[chosen].astype(np.float32), frames[spread][:, chosen].astype(np.float32), bones, k,
                (np.zeros(len(chosen) + 1, np.int32), []), device, data.pool.threads if data.pool is not None else 1,
            )  # fmt: skip
            try:
                chosen_labels = _split_bones(kernels, few, rest[chosen], bones, seed)
            finally:
                if few.pool is not None:
                    few.pool.close()
                del few
            labels = np.full(n, -1, np.int32)
            labels[chosen] = chosen_labels
            every_bone = [np.ones(bones, np.int32)]
            kernels.set_labels(data, labels)
            kernels.fit_transforms(data, every_bone)
            labels = kernels.assign_points(data)
            kernels.set_labels(data, labels)
            kernels.fit_transforms(data, every_bone)
        else:
            labels = _split_bones(kernels, data, rest, bones, seed)
        report(kernels.frame_errors(data))
        stalled = 0
        for _ in range(iterations):
            if rmse[-1] <= precision * size:
                break
            kernels.solve_weights(data, smoothness)
            kernels.fit_transforms(data, kernels.bone_colors(data))
            report(kernels.frame_errors(data))
            stalled = stalled + 1 if rmse[-1] > (1.0 - tolerance) * rmse[-2] else 0
            if stalled >= PATIENCE:
                break
        rotations, translations = data.rotations.numpy().astype(np.float64), data.translations.numpy()
        indices, weights = data.indices.numpy(), data.weights.numpy()
    finally:
        if data.pool is not None:
            data.pool.close()
    # Row-vector world transforms: the rest translation to the bone's centroid, then the fitted motion.
    centroids = np.stack([rest[labels == b].mean(axis=0) if np.any(labels == b) else rest.mean(axis=0)
                          for b in range(bones)])  # fmt: skip
    rest_xforms = np.tile(np.eye(4), (bones, 1, 1))
    rest_xforms[:, 3, :3] = centroids
    motion = np.tile(np.eye(4), (f, bones, 1, 1))
    motion[:, :, :3, :3] = np.swapaxes(rotations, -1, -2)
    motion[:, :, 3, :3] = translations
    xforms = rest_xforms[None] @ motion
    paths = [f"bone{b}" for b in range(bones)]
    pcapt = np.stack([indices.astype(np.float32), np.where(indices >= 0, weights, -1.0)], axis=2).reshape(n, -1)
    data_rows = np.concatenate([np.linalg.inv(rest_xforms).reshape(bones, 16), np.ones((bones, 4))], axis=1)
    capture = Capture.from_attributes(pCapt=pcapt, pCaptPath=paths, pCaptData=data_rows.reshape(-1))
    return Decomposition(capture=capture, xforms=xforms, rest_xforms=rest_xforms, rmse=rmse, size=size)
