"""A source's skins on a device, made once and deformed batch after batch: :class:`SceneDeformer`, a
:class:`~warp_skin.Deformer` a skin group (:func:`~warp_skin.pipeline.scene.skin_groups`), and what a
batch of checked poses (:class:`~warp_skin.pipeline.scene.FramePoses`) makes of them: the points (and
normals) of every skin. ``animate_frames`` and ``deform_gltf`` deform through it.

:class:`HostBuffers` are the host arrays ``animate_frames(reuse_buffers=...)`` deforms into, reused
batch after batch: a batch's points (and normals) are written into a :class:`HostBatch`'s arrays, and each
frame of the batch is a view of them. Once every frame of a batch is released (``Frame.release``, which
``write_frames`` calls when a frame's file is written, on the writer thread), a later batch is written
into the same arrays. A fresh large array costs its page faults, and a copy from a CUDA device into
pageable memory goes through the driver's staging buffer, so on CUDA the arrays are page-locked (made
once, copied into at the bus's speed; the figures are in benchmarks/RESULTS.md). Nothing waits for a
release: when no batch is free and the ring is full, :meth:`HostBuffers.take` returns None and the batch
gets fresh arrays, as without reuse. So frames that are never released (kept by the caller) stay valid;
only a released frame's memory is written again.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np

from ..errors import UsageError
from .scene import FramePoses, SkinGroup

__all__ = ["PINNED_LIMIT", "HostBatch", "HostBuffers", "SceneDeformer"]


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    """The skins' arrays of a frame as one: the one skin's own array (a view, no copy), or joined."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class SceneDeformer:
    """A Deformer a skin group, with what every batch shares (blend amounts, rest normals), made once.

    Args:
        groups: from :func:`~warp_skin.pipeline.scene.skin_groups`.
        device, threads: as for :class:`~warp_skin.Deformer`.
        blends: per skin of the source, its blend amounts (``method="blend"``), or None.
        mush: Delta Mush (the groups' faces go to their Deformers).
        normals: deform the skins' normals (every skin has point normals).
    """

    def __init__(self, groups: list[SkinGroup], *, device=None, threads=None, blends=None, mush=False, normals=False):
        from ..device.deformer import Deformer  # imports Warp: not at this module's import

        self.groups = groups
        self.mush, self.normals = mush, normals
        self.skin_count = sum(len(g.members) for g in groups)
        self.skins = [None] * self.skin_count  # the source's skins, in its order
        for group in groups:
            for member, part in zip(group.members, group.parts, strict=True):
                self.skins[member] = part
        self.deformers = []
        try:
            for group in groups:
                self.deformers.append(
                    Deformer(
                        group.skin.capture,
                        group.skin.mesh.points,
                        device=device,
                        threads=threads,
                        blend=None if blends is None else _joined([blends[m] for m in group.members]),
                        shapes=group.skin.shapes,
                        faces=group.skin.mesh.faces if mush else None,
                    )
                )
            self.rest_normals = [
                _rest_normals(deformer, group.skin.mesh) if normals and not mush else None
                for group, deformer in zip(groups, self.deformers, strict=True)
            ]
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for deformer in self.deformers:
            deformer.close()

    def options(self, g: int, poses: Sequence[FramePoses], *, normalize: bool = True, masks=None) -> dict:
        """Group ``g``'s Deformer options for a batch of poses (object transforms, method, group mask,
        blend shape weights; no method for Delta Mush, no shape weights for it either)."""
        group = self.groups[g]
        options = dict(
            object_xform=group.objects(poses),
            normalize=normalize,
            group=None if masks is None else _joined([masks[m] for m in group.members]),
        )
        if not self.mush:
            options["method"] = group.method
            weights = group.shape_weights(poses)
            if weights is not None:
                options["shape_weights"] = weights
        return options

    def out_shapes(self, count: int) -> tuple[tuple[int, int, int], ...] | None:
        """The shapes of a batch of ``count`` frames' results ((points,) or (points, normals), each
        [count, items, 3]) where :meth:`deform` writes them into arrays it is given (``out``): one group,
        no Delta Mush, and every normal a point's; else None (the results are made by joining or
        copying)."""
        if len(self.groups) != 1 or self.mush:
            return None
        points = (count, self.groups[0].skin.mesh.point_count, 3)
        if not self.normals:
            return (points,)
        normal_set, used = self.rest_normals[0]
        if normal_set is None or used is not None:
            return None
        return points, (count, len(self.groups[0].skin.mesh.normals), 3)

    def deform(
        self,
        poses: Sequence[FramePoses],
        *,
        normalize: bool = True,
        masks=None,
        pins=None,
        smoothing=(10, 0.5),
        out: tuple[np.ndarray, ...] | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """A batch: (points [batch, point_count, 3], normals [batch, normal_count, 3] or None), float32,
        every skin's in the source's order (one group's own result as it is: a source of one group is
        the common case; several groups' results are joined). Normals are None unless the
        SceneDeformer deforms them.

        Args:
            poses: the batch's checked poses.
            normalize: as for :meth:`~warp_skin.Deformer.deform`.
            masks, pins: per skin, the points that move and (Delta Mush) the points held, or None.
            smoothing: Delta Mush's (iterations, step).
            out: float32 arrays of :meth:`out_shapes` to write the results into, or None (fresh arrays).
        """
        if out is not None and self.out_shapes(len(poses)) != tuple(a.shape for a in out):
            raise UsageError(f"out: {[a.shape for a in out]}, expected {self.out_shapes(len(poses))}")
        points, normals = [], []
        for g, (group, deformer) in enumerate(zip(self.groups, self.deformers, strict=True)):
            xforms = group.xforms(poses)
            options = self.options(g, poses, normalize=normalize, masks=masks)
            if self.mush:
                held = None if pins is None else _joined([pins[m] for m in group.members])
                iterations, step = smoothing
                points.append(
                    deformer.deform_delta_mush(xforms, iterations=iterations, step=step, pinned=held, **options)
                )
                if self.normals:
                    normals.append(_surface_normals(group.skin.mesh, points[-1]))
            elif self.normals:
                moved_points, moved_normals = _deformed_with_normals(
                    deformer, group.skin.mesh, self.rest_normals[g], xforms, options, out
                )
                points.append(moved_points)
                normals.append(moved_normals)
            else:
                points.append(deformer.deform(xforms, out=None if out is None else out[0], **options))
        if len(self.groups) == 1:  # every skin, in the source's order
            return points[0], normals[0] if self.normals else None
        joined_points = np.concatenate(self._in_skin_order(points, "point_ranges"), axis=1)
        if not self.normals:
            return joined_points, None
        return joined_points, np.concatenate(self._in_skin_order(normals, "normal_ranges"), axis=1)

    def _in_skin_order(self, results: list, ranges: str) -> list:
        """Per skin in the source's order, its view of its group's batch result ([batch, items, 3])."""
        out = [None] * self.skin_count
        for group, result in zip(self.groups, results, strict=True):
            for member, (first, end) in zip(group.members, getattr(group, ranges), strict=True):
                out[member] = result[:, first:end]
        return out


def _surface_normals(mesh, points: np.ndarray) -> np.ndarray:
    """shape [batch, normal_count, 3]: normals of the deformed surface (Delta Mush's), per point, taken
    through the mesh's normal-to-point map (an OBJ's ``vn`` lines get their point's)."""
    from ..device.mush import surface_normals

    normals = surface_normals(points, mesh.faces).astype(np.float32)
    used = mesh.normal_points >= 0
    out = np.broadcast_to(mesh.normals, (len(points), *mesh.normals.shape)).astype(np.float32)
    out[:, used] = normals[:, mesh.normal_points[used]]
    return out


def _rest_normals(deformer, mesh):
    """(the mesh's used normals on the Deformer's device, made once a sequence; the mask of used
    normals, or None when every one is used). An OBJ ``vn`` line no face corner names is unused."""
    used = mesh.normal_points >= 0
    if not np.any(used):
        return None, used
    normal_set = deformer.put_vectors(mesh.normals[used], mesh.normal_points[used])
    return normal_set, None if used.all() else used


def _deformed_with_normals(deformer, mesh, rest_normals, xforms: np.ndarray, options: dict, out=None):
    """(points, normals) of a batch, shape [batch, point_count, 3] and [batch, normal_count, 3], float32:
    through ``deform_with_normals`` where every normal is used (into ``out``, where given); unused OBJ
    ``vn`` lines are copied as they are."""
    normal_set, used = rest_normals
    if normal_set is not None and used is None:
        return deformer.deform_with_normals(xforms, normal_set, out=out, **options)
    points = deformer.deform(xforms, **options)
    normals = np.broadcast_to(mesh.normals, (len(xforms), *mesh.normals.shape)).astype(np.float32)
    if normal_set is not None:
        normals[:, used] = deformer.deform_vectors(normal_set, xforms, kind="normal", **options)
    return points, normals


# --- host batches reused ---------------------------------------------------------------------------
PINNED_LIMIT = 1 << 30
"""Bytes of page-locked memory a ring may hold, at most; past it the ring's arrays are pageable."""


class HostBatch:
    """One batch's host arrays (points [batch, point_count, 3], normals [batch, normal_count, 3] or
    absent), float32, and the frames of the batch not yet released."""

    def __init__(self, arrays: tuple[np.ndarray, ...], owners: tuple = ()):
        self.arrays = arrays
        self._owners = owners  # the page-locked Warp arrays behind ``arrays``, kept alive with them
        self._out: set[int] = set()
        self._lock = threading.Lock()

    def lend(self, count: int) -> tuple[np.ndarray, ...]:
        """The arrays for a batch of ``count`` frames (views of the first ``count`` rows), all out."""
        with self._lock:
            self._out = set(range(count))
        return tuple(array[:count] for array in self.arrays)

    def release(self, index: int) -> None:
        """Frame ``index`` of the batch is done with (twice is once)."""
        with self._lock:
            self._out.discard(index)

    def free(self) -> bool:
        with self._lock:
            return not self._out


class HostBuffers:
    """A ring of at most ``slots`` :class:`HostBatch`es of one run's shapes, made as needed.

    Args:
        slots: batches held at most; :meth:`for_frames` sizes it from the frames a consumer keeps.
        pinned: page-locked arrays (a CUDA device's copies), while the ring stays within
            :data:`PINNED_LIMIT`.
    """

    def __init__(self, slots: int, *, pinned: bool):
        self.slots = max(1, int(slots))
        self.pinned = pinned
        self.batches: list[HostBatch] = []

    @classmethod
    def for_frames(cls, held: int, batch: int, *, pinned: bool) -> HostBuffers:
        """A ring for a consumer that keeps up to ``held`` frames unreleased while the next batch of
        ``batch`` frames is computed: the batches those frames span, and one to compute into."""
        return cls(math.ceil(max(1, held) / max(1, batch)) + 1, pinned=pinned)

    def take(self, shapes: tuple[tuple[int, int, int], ...], count: int) -> tuple[HostBatch, tuple] | None:
        """A free batch with room for ``count`` frames of these array shapes ([batch, items, 3] each) and
        its arrays lent for them, a new one while the ring has room, or None (fresh arrays, then)."""
        for batch in self.batches:
            if len(batch.arrays) == len(shapes) and all(
                a.shape[1:] == s[1:] and a.shape[0] >= count for a, s in zip(batch.arrays, shapes, strict=True)
            ):
                if batch.free():
                    return batch, batch.lend(count)
        if len(self.batches) >= self.slots:
            return None
        made = self._made(shapes)
        self.batches.append(made)
        return made, made.lend(count)

    def _made(self, shapes) -> HostBatch:
        size = sum(math.prod(shape) * 4 for shape in shapes)
        if not (self.pinned and size * self.slots <= PINNED_LIMIT):
            return HostBatch(tuple(np.empty(shape, dtype=np.float32) for shape in shapes))
        from .. import _runtime

        wp = _runtime.init_warp()
        owners = tuple(wp.empty(shape, dtype=wp.float32, device="cpu", pinned=True) for shape in shapes)
        return HostBatch(tuple(owner.numpy() for owner in owners), owners)
