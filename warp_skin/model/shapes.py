"""Blend shapes (morph targets) applied before skinning: ``P' = P + sum_s w_s d_s``, then LBS or DQS.

A :class:`BlendShapes` holds S named shapes of one mesh. Each shape has a primary target (its offsets at
weight 1) and, optionally, in-between targets at other weights (any but 0 and 1: UsdSkel's own test
scenes put them at 0.5, 1.5 and -0.499), as UsdSkel defines them: for a shape weight w the offsets are
interpolated piecewise linearly between neighbouring targets, the rest shape (zero offsets) at weight 0
among them, and below the lowest or above the highest extrapolated from the end segment. With no
in-betweens that is ``w * d``, for any w.

Offsets are sparse (point numbers + deltas) or dense (one delta a point); optional normal offsets are
added to the normals, which are then renormalized (glTF's morphed NORMAL). On the device everything is
one point-major table (for each point, the (target, delta) entries that move it), so the kernel sums
each point's entries with no atomics and differentiates to the shape weights under ``wp.Tape``.

Files: :mod:`warp_skin.io.shape_files`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ShapeError
from .checks import finite_array, finite_number

__all__ = ["BlendShapes", "Shape", "ShapeTarget"]


@dataclass(frozen=True)
class ShapeTarget:
    """One target of a shape: its offsets at ``weight`` (1 for the primary target).

    Attributes:
        weight: where the target applies; 1.0 for the primary, any other weight but 0 for an in-between.
        offsets: shape [count, 3], the point deltas (model units).
        indices: shape [count], the points they move; None: dense, one delta for every point.
        normal_offsets: shape [count, 3] or None, deltas of the normals at the same points.
    """

    weight: float
    offsets: np.ndarray
    indices: np.ndarray | None = None
    normal_offsets: np.ndarray | None = None


@dataclass(frozen=True)
class Shape:
    """A named blend shape: the primary target and its in-betweens, sorted by weight."""

    name: str
    targets: tuple[ShapeTarget, ...]


@dataclass(frozen=True, eq=False)
class BlendShapes:
    """The blend shapes of one mesh of ``point_count`` points (build with :meth:`from_offsets`).

    Attributes:
        point_count: the mesh's points.
        shapes: the shapes, in weight order: ``shape_weights[..., s]`` drives ``shapes[s]``.
    """

    point_count: int
    shapes: tuple[Shape, ...]

    def transformed(self, linear) -> BlendShapes:
        """These shapes with every offset moved by ``linear`` (a 3x3, row vectors) and every normal offset
        by its inverse transpose, so that they add to rest points and normals moved the same way."""
        linear = np.asarray(linear, dtype=np.float64)
        inverse_transpose = np.linalg.inv(linear).T
        return BlendShapes(
            point_count=self.point_count,
            shapes=tuple(
                Shape(
                    name=shape.name,
                    targets=tuple(
                        replace(
                            target,
                            offsets=target.offsets @ linear,
                            normal_offsets=None
                            if target.normal_offsets is None
                            else target.normal_offsets @ inverse_transpose,
                        )
                        for target in shape.targets
                    ),
                )
                for shape in self.shapes
            ),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[tuple[BlendShapes | None, int]], labels: Sequence[str]) -> BlendShapes:
        """Many meshes' blend shapes as those of one mesh, their points one after the other.

        Args:
            parts: per mesh, its blend shapes (None: it has none) and its point count.
            labels: per mesh, the prefix of its shapes' names (``f"{label}/{name}"``).

        Every target becomes sparse over the joined points; the weights of the joined shapes are each
        mesh's :meth:`resolve_weights` side by side, in the parts' order.
        """
        shapes, start = [], 0
        for (part, point_count), label in zip(parts, labels, strict=True):
            for shape in () if part is None else part.shapes:
                targets = []
                for target in shape.targets:
                    where = np.arange(point_count) if target.indices is None else np.asarray(target.indices)
                    targets.append(replace(target, indices=where.astype(np.int64) + start))
                shapes.append(Shape(name=f"{label}/{shape.name}", targets=tuple(targets)))
            start += point_count
        return cls(point_count=start, shapes=tuple(shapes))

    @property
    def names(self) -> list[str]:
        return [shape.name for shape in self.shapes]

    @property
    def shape_count(self) -> int:
        return len(self.shapes)

    @property
    def has_normal_offsets(self) -> bool:
        return any(t.normal_offsets is not None for s in self.shapes for t in s.targets)

    @classmethod
    def from_offsets(
        cls,
        point_count: int,
        shapes: Mapping[str, object] | Sequence[tuple[str, object]],
        *,
        where: str = "shapes",
    ) -> BlendShapes:
        """Blend shapes from plain arrays, checked.

        Args:
            point_count: the mesh's points.
            shapes: name -> a dense [point_count, 3] array of offsets; or a mapping with ``offsets``,
                optional ``indices`` (sparse), ``normal_offsets`` and ``inbetweens`` (a list of mappings
                with ``weight``, ``offsets`` and optional ``indices``, ``normal_offsets``).
            where: what holds them, for messages (a file name).

        Raises:
            ShapeError: naming the shape and field at fault: shapes, point numbers past the mesh, NaN,
                an in-between at weight 0 or 1 or repeated, a name used twice.
        """
        if isinstance(point_count, bool) or not isinstance(point_count, (int, np.integer)) or point_count < 0:
            raise ShapeError(f"{where}: point_count: expected a whole number, got {point_count!r}")
        items = list(shapes.items()) if isinstance(shapes, Mapping) else list(shapes)
        built, seen = [], set()
        for position, item in enumerate(items):
            if not isinstance(item, (tuple, list)) or len(item) != 2 or not isinstance(item[0], str) or not item[0]:
                raise ShapeError(f"{where}[{position}]: expected a (name, offsets) pair with a non-empty name")
            name, spec = item
            if name in seen:
                raise ShapeError(f"{where}: shape {name!r} appears twice")
            seen.add(name)
            built.append(_shape(name, spec, int(point_count), f"{where}: shape {name!r}"))
        return cls(point_count=int(point_count), shapes=tuple(built))

    @classmethod
    def from_meshes(cls, rest_points, targets: Mapping[str, object], *, where: str = "shape targets") -> BlendShapes:
        """Blend shapes from whole target meshes, as Houdini's Blend Shapes SOP takes them: each shape's
        offsets are its target's points minus the rest points (points in the same order).

        Args:
            rest_points: shape [point_count, 3].
            targets: name -> the target's points ([point_count, 3]), or (label, points) where the
                label names the target in messages (a file's path: :func:`warp_skin.io.shape_files.shapes_of`
                reads target mesh files).
            where: for messages.

        Raises:
            ShapeError: a target with another point count (naming it), NaN.
        """
        rest = finite_array("rest_points", rest_points, shape=(None, 3), error=ShapeError)
        shapes = []
        for name, target in targets.items():
            if isinstance(target, tuple):
                label, points = target
            else:
                points, label = target, f"shape {name!r}"
            points = finite_array(label, points, shape=(None, 3), error=ShapeError)
            if len(points) != len(rest):
                raise ShapeError(f"{where}: {label} has {len(points)} points, but the mesh has {len(rest)}")
            shapes.append((name, points - rest))
        return cls.from_offsets(len(rest), shapes, where=where)

    def resolve_weights(self, weights, pose_count: int | None = None) -> np.ndarray:
        """shape [pose_count, S] float32 shape weights from [S], [P, S] or a mapping name -> weight (or
        -> P weights); shapes left out of a mapping weigh 0.

        Raises:
            ShapeError: an unknown shape name, the wrong count, NaN.
        """
        if isinstance(weights, Mapping):
            unknown = [name for name in weights if name not in self.names]
            if unknown:
                raise ShapeError(
                    f"shape_weights: no blend shape {unknown[0]!r} (shapes: {', '.join(self.names) or 'none'})"
                )
            rows = 1 if pose_count is None else pose_count
            table = np.zeros((rows, self.shape_count))
            for name, value in weights.items():
                column = finite_array(f"shape_weights[{name!r}]", value, error=ShapeError).reshape(-1)
                if column.size not in (1, rows):
                    raise ShapeError(f"shape_weights[{name!r}]: {column.size} values for {rows} poses")
                table[:, self.names.index(name)] = column
            return table.astype(np.float32)
        array = finite_array("shape_weights", weights, error=ShapeError)
        if array.ndim == 1:
            array = array[None]
        if array.ndim != 2 or array.shape[1] != self.shape_count:
            raise ShapeError(
                f"shape_weights: expected {self.shape_count} weights a pose (shapes: "
                f"{', '.join(self.names) or 'none'}), got shape {np.shape(weights)}"
            )
        if pose_count is not None and array.shape[0] not in (1, pose_count):
            raise ShapeError(f"shape_weights: {array.shape[0]} rows of weights for {pose_count} poses")
        if pose_count is not None and array.shape[0] == 1 and pose_count > 1:
            array = np.repeat(array, pose_count, axis=0)
        return array.astype(np.float32)

    # --- the device tables ------------------------------------------------------------------------
    def target_table(self) -> dict[str, np.ndarray]:
        """Per target (all shapes' targets in order): its shape, its weight, and its neighbours' weights
        along the shape, the rest shape at 0 counted among them (``lower``: the next lower point's weight,
        ``upper``: the next higher one's; the target's own where there is none), with flags: 1 the lower
        neighbour is the shape's lowest point, 2 the target is its highest, 4 the upper neighbour is its
        highest, 8 the target is its lowest (below the lowest and above the highest point the end segment
        continues)."""
        shape_of, lower, position, upper, flags = [], [], [], [], []
        for s, shape in enumerate(self.shapes):
            points = sorted([0.0, *(t.weight for t in shape.targets)])  # the rest shape among the targets
            for target in shape.targets:
                i = points.index(target.weight)
                shape_of.append(s)
                position.append(target.weight)
                lower.append(points[i - 1] if i > 0 else target.weight)
                upper.append(points[i + 1] if i + 1 < len(points) else target.weight)
                flags.append(
                    (1 if i == 1 else 0)
                    | (2 if i == len(points) - 1 else 0)
                    | (4 if i == len(points) - 2 else 0)
                    | (8 if i == 0 else 0)
                )
        return {
            "shape": np.asarray(shape_of, np.int32),
            "lower": np.asarray(lower, np.float32),
            "position": np.asarray(position, np.float32),
            "upper": np.asarray(upper, np.float32),
            "flags": np.asarray(flags, np.int32),
        }

    def point_table(self, normals: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(starts [point_count + 1], targets [E], deltas [E, 3]): for each point, the targets that move
        it and by how much (point-major, so a kernel sums a point's entries without atomics)."""
        points, targets, deltas = [], [], []
        t = 0
        for shape in self.shapes:
            for target in shape.targets:
                offsets = target.normal_offsets if normals else target.offsets
                if offsets is not None:
                    where = np.arange(self.point_count) if target.indices is None else target.indices
                    moving = np.any(offsets != 0.0, axis=1)
                    points.append(where[moving])
                    targets.append(np.full(int(moving.sum()), t, np.int32))
                    deltas.append(offsets[moving])
                t += 1
        if points:
            points_all = np.concatenate(points).astype(np.int64)
            order = np.argsort(points_all, kind="stable")
            targets_all = np.concatenate(targets)[order]
            deltas_all = np.concatenate(deltas)[order].astype(np.float32)
            counts = np.bincount(points_all, minlength=self.point_count)
        else:
            targets_all = np.zeros(0, np.int32)
            deltas_all = np.zeros((0, 3), np.float32)
            counts = np.zeros(self.point_count, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        return starts, targets_all, deltas_all


def _shape(name: str, spec, point_count: int, where: str) -> Shape:
    """One checked shape from a dense array or a mapping (see :meth:`BlendShapes.from_offsets`)."""
    if not isinstance(spec, Mapping):
        spec = {"offsets": spec}
    unknown = set(spec) - {"offsets", "indices", "normal_offsets", "inbetweens"}
    if unknown:
        raise ShapeError(f"{where}: unknown field {sorted(unknown)[0]!r}")
    if "offsets" not in spec:
        raise ShapeError(f"{where}: no offsets")
    targets = [_target(1.0, spec, point_count, where)]
    inbetweens = spec.get("inbetweens") or []
    if not isinstance(inbetweens, (list, tuple)):
        raise ShapeError(f"{where}: inbetweens: expected a list")
    for j, inbetween in enumerate(inbetweens):
        here = f"{where}: inbetweens[{j}]"
        if not isinstance(inbetween, Mapping) or "weight" not in inbetween or "offsets" not in inbetween:
            raise ShapeError(f"{here}: expected an object with weight and offsets")
        weight = finite_number(f"{here}.weight", inbetween["weight"], error=ShapeError)
        if weight in (0.0, 1.0):
            raise ShapeError(f"{here}.weight: {weight:g} is where the rest shape (0) or the primary target (1) is")
        targets.append(_target(weight, inbetween, point_count, here))
    targets.sort(key=lambda t: t.weight)
    weights = [t.weight for t in targets]
    if len(set(weights)) != len(weights):
        raise ShapeError(f"{where}: two in-betweens at weight {weights[int(np.argmin(np.diff(weights)))]:g}")
    return Shape(name=name, targets=tuple(targets))


def _target(weight: float, spec: Mapping, point_count: int, where: str) -> ShapeTarget:
    offsets = finite_array(f"{where}.offsets", spec["offsets"], shape=(None, 3), error=ShapeError)
    indices = None
    if spec.get("indices") is not None:
        try:
            raw = np.asarray(spec["indices"])
        except (ValueError, TypeError, OverflowError):  # ragged or foreign lists
            raise ShapeError(f"{where}.indices: expected a list of point numbers") from None
        if raw.ndim != 1 or (raw.size and not np.issubdtype(raw.dtype, np.integer)):
            raise ShapeError(f"{where}.indices: expected a list of point numbers")
        indices = raw.astype(np.int64)
        if indices.size != len(offsets):
            raise ShapeError(f"{where}: {indices.size} indices for {len(offsets)} offsets")
        if indices.size and (indices.min() < 0 or indices.max() >= point_count):
            bad = indices[(indices < 0) | (indices >= point_count)][0]
            raise ShapeError(f"{where}.indices: point {bad} is past the mesh's {point_count} points")
        if len(np.unique(indices)) != indices.size:
            raise ShapeError(f"{where}.indices: a point appears twice")
    elif len(offsets) != point_count:
        raise ShapeError(
            f"{where}.offsets: {len(offsets)} offsets for {point_count} points (dense offsets need one a point; "
            "give indices for sparse ones)"
        )
    normal_offsets = None
    if spec.get("normal_offsets") is not None:
        normal_offsets = finite_array(
            f"{where}.normal_offsets", spec["normal_offsets"], shape=(len(offsets), 3), error=ShapeError
        )
    return ShapeTarget(weight=weight, offsets=offsets, indices=indices, normal_offsets=normal_offsets)


# --- files ----------------------------------------------------------------------------------------
