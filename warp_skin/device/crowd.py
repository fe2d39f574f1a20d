"""Crowds: many skins (different captures, meshes, point counts) deformed in one launch per pose batch.

A :class:`Crowd` concatenates its members into one capture: their points one after the other, their
regions one after the other (each member's region indices offset by the regions before it), so one
:class:`~warp_skin.Deformer` does the lot: one per-region kernel and one per-point kernel a call (on the
CPU, chunks over every core) instead of a call per member, whose fixed cost (tens of microseconds)
dominates small skins. Each member has its own pose (its regions' world transforms, the instance's
placement included); results come back as one array with a view per member.

The default storage picks the index type for the whole crowd: past 65,536 regions in all (1,000 robots
of 172 regions) indices are int32.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .. import _runtime
from ..errors import RigError, UsageError
from ..model.capture import Capture, concatenate_captures
from .deformer import Deformer

__all__ = ["Crowd"]


class Crowd:
    """Many skins deformed together.

    Args:
        members: a sequence of ``(capture, rest_points)`` pairs, or of objects with ``capture`` and
            ``rest_points`` (a :class:`~warp_skin.io.gltf.GltfMesh`); rest points shape [point_count, 3].
        device, threads, storage: as for :class:`~warp_skin.Deformer`.

    Attributes:
        point_ranges: each member's (first point, end) in the concatenated points.
        region_ranges: each member's (first region, end) in the concatenated regions.
        deformer: the one Deformer over the concatenated capture.
    """

    def __init__(self, members: Sequence, *, device=None, threads: int | None = None, storage: str = "auto"):
        pairs = [(m.capture, m.rest_points) if hasattr(m, "capture") else tuple(m) for m in members]
        if not pairs:
            raise UsageError("members: a crowd needs at least one member")
        self.point_ranges, self.region_ranges = [], []
        point_start = region_start = 0
        points = []
        for i, (capture, rest_points) in enumerate(pairs):
            if not isinstance(capture, Capture):
                raise UsageError(f"members[{i}]: expected a (Capture, rest points) pair")
            member_points = np.asarray(rest_points, dtype=np.float64).reshape(-1, 3)
            capture.check_point_count(len(member_points), what=f"members[{i}] rest points")
            points.append(member_points)
            self.point_ranges.append((point_start, point_start + len(member_points)))
            self.region_ranges.append((region_start, region_start + capture.region_count))
            point_start += len(member_points)
            region_start += capture.region_count
        combined = concatenate_captures([capture for capture, _ in pairs])
        self.deformer = Deformer(combined, np.concatenate(points), device=device, threads=threads, storage=storage)
        self.device = self.deformer.device

    @property
    def member_count(self) -> int:
        return len(self.point_ranges)

    @property
    def point_count(self) -> int:
        return self.deformer.point_count

    @property
    def region_count(self) -> int:
        return self.deformer.region_count

    def close(self) -> None:
        self.deformer.close()

    def __enter__(self) -> Crowd:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def region_xforms(self, member_xforms: Sequence) -> np.ndarray:
        """shape [region_count, 4, 4] or [pose_count, region_count, 4, 4]: the members' region transforms
        (each [R_i, 4, 4], or [pose_count, R_i, 4, 4] for all members alike) concatenated."""
        if len(member_xforms) != self.member_count:
            raise RigError(f"xforms: {len(member_xforms)} poses for a crowd of {self.member_count}")
        parts = []
        for i, (xforms, (start, end)) in enumerate(zip(member_xforms, self.region_ranges, strict=True)):
            array = np.asarray(xforms, dtype=np.float64)
            if array.shape[-3:] != (end - start, 4, 4) or array.ndim not in (3, 4):
                count = end - start
                expected = f"({count}, 4, 4) or (poses, {count}, 4, 4)"
                raise RigError(f"xforms[{i}]: expected shape {expected}, got {array.shape}")
            parts.append(array)
        if len({p.ndim for p in parts}) != 1 or len({p.shape[0] for p in parts if p.ndim == 4}) > 1:
            raise RigError("xforms: every member needs the same number of poses")
        return np.concatenate(parts, axis=-3)

    def deform(self, member_xforms, *, out=None, split: bool = True, **options):
        """Deform every member, each by its own pose, in one call.

        Args:
            member_xforms: one entry a member: its regions' world transforms, shape [R_i, 4, 4] (or
                [pose_count, R_i, 4, 4]); or, already concatenated, one array of shape [region_count,
                4, 4] / [pose_count, region_count, 4, 4], or a Warp mat44 array of shape
                [region_count] / [pose_count, region_count] (no host work a call).
            out: as for :meth:`Deformer.deform`, over the concatenated points.
            split: return a view a member; False returns the one result over the concatenated points (a
                Warp view costs microseconds of Python: for thousands of members on a GPU, more than the
                deformation).
            **options: ``normalize``, ``method``, ``blend``, ``object_xform`` as for
                :meth:`Deformer.deform`.

        Returns:
            a list with one array a member (views into one result: shape [point_count_i, 3], or with a
            leading pose axis), numpy or Warp as :meth:`Deformer.deform` returns them.
        """
        concatenated = _runtime.is_warp_array(member_xforms) or (
            isinstance(member_xforms, np.ndarray) and member_xforms.shape[-3:] == (self.region_count, 4, 4)
        )
        xforms = member_xforms if concatenated else self.region_xforms(member_xforms)
        result = self.deformer.deform(xforms, out=out, **options)
        return self.split(result) if split else result

    def split(self, result) -> list:
        """The per-member views of a result over the concatenated points (numpy [..., N, 3] or Warp
        [..., N])."""
        if _runtime.is_warp_array(result):
            if result.ndim == 1:
                return [result[start:end] for start, end in self.point_ranges]
            return [result[:, start:end] for start, end in self.point_ranges]
        return [result[..., start:end, :] for start, end in self.point_ranges]
