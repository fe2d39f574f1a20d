"""The capture model: Houdini's capture attributes <-> a structure of arrays.

Plain numpy and no Warp, so the model can be built, validated and tested alone. Houdini writes
``pCapt`` as K ``(region index, weight)`` pairs per point, padded with ``(-1, -1)``; in memory a
capture keeps them apart as ``indices (N, K) int32`` and ``weights (N, K) float32``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import CaptureError, RigError
from .checks import finite_array

__all__ = [
    "CAPTURE_DATA_STRIDE",
    "resolve_region_path",
    "Capture",
    "CaptureError",
    "concatenate_captures",
    "ordered_pairs",
    "region_parents",
    "top_pairs",
    "REGION_SHAPE_NAMES",
    "REGION_SHAPE_OFFSET",
]

CAPTURE_DATA_STRIDE = 20
"""Floats per region in ``pCaptData``: a row-major 4x4 world-to-rest matrix, then 4 shape floats."""

REGION_SHAPE_OFFSET = 16
"""Offset of the shape floats inside one region's ``pCaptData`` block."""

REGION_SHAPE_NAMES = ("top_height", "bottom_height", "top_bottom_x_ratio", "top_bottom_z_ratio")
"""Order of the shape floats at offsets 16..19. The reference text puts the top height first; the
HDK's storage struct lists the bottom cap first. This project follows the reference text: swap the
first two names here (and nothing else) to follow the HDK instead."""

_SINGULAR_DETERMINANT = 1e-12
"""A rest matrix is singular when its 3x3's determinant is at most this much of its largest singular value
cubed: scale-free, so a matrix that also rescales (gltfpack folds a position dequantization into the
inverse bind matrices) is judged by its shape, not its size."""


def resolve_region_path(skel_root: str, entry: str, skin_path: str | None = None) -> str:
    """The absolute node path of a ``pCaptPath`` entry, as the Deform SOP resolves it.

    Args:
        skel_root: ``pCaptSkelRoot``: absolute (``/obj``) or relative (``../..``).
        entry: a ``pCaptPath`` entry, ``"<sop path> <primitive number>"``; the primitive number is kept.
        skin_path: the node the capture is evaluated in (e.g. ``/obj/skin/deform1``); a relative root is
            relative to it.

    Returns:
        ``"/obj/upper/cregion 0"`` style: the resolved SOP path, a space, the primitive number.
    """
    import posixpath

    sop, _, primitive = entry.rpartition(" ")
    if not sop or not primitive.isdigit():
        sop, primitive = entry, ""
    root = skel_root or "."
    if not root.startswith("/"):
        if skin_path is None:
            raise CaptureError(f"pCaptSkelRoot: {skel_root!r} is relative: say which node it is relative to")
        root = posixpath.join(skin_path, root)
    resolved = posixpath.normpath(posixpath.join(root, sop))
    return f"{resolved} {primitive}" if primitive else resolved


def _check_region_index_range(name: str, indices: np.ndarray, region_count: int) -> None:
    if indices.size == 0:
        return
    low, high = indices.min(), indices.max()
    if low < -1:
        raise CaptureError(f"{name}: region index {low:.0f} is below -1 (-1 marks an unused pair)")
    if high >= region_count:
        raise CaptureError(f"{name}: region index {high:.0f} is out of range for {region_count} regions in pCaptPath")


AFFINE_TOLERANCE = 1e-5
"""How far a 4x4's last column may be from (0, 0, 0, 1) and still be taken as affine (row vectors: the
translation is in the last row, the last column is the projective part, which skinning has no use for)."""


def check_affine(matrices: np.ndarray, name_of, *, error=CaptureError) -> None:
    """Refuse 4x4 row-vector matrices whose last column is not (0, 0, 0, 1) (a projective or transposed
    matrix), naming the first: ``name_of(index)`` over the last-but-two axis (a region)."""
    matrices = np.asarray(matrices)
    if matrices.size == 0:
        return
    column = matrices[..., :, 3]
    wrong = np.abs(column - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1) > AFFINE_TOLERANCE
    if wrong.any():
        where = np.argwhere(wrong)[0]
        shown = ", ".join(f"{v:g}" for v in column[tuple(where)])
        raise error(
            f"{name_of(int(where[-1]))}: not an affine transform: its last column is ({shown}), not (0, 0, 0, 1) "
            "(row vectors: translation in the last row; a column-vector matrix must be transposed)"
        )


def _check_rest_inverse(rest_inverse: np.ndarray, paths: Sequence[str]) -> None:
    check_affine(rest_inverse, lambda region: f"pCaptData: the rest matrix of region {region} ({paths[region]!r})")
    linear = rest_inverse[:, :3, :3].astype(np.float64)
    determinants = np.linalg.det(linear) if len(rest_inverse) else np.zeros(0)
    largest = np.linalg.norm(linear, ord=2, axis=(1, 2)) if len(rest_inverse) else np.zeros(0)
    for region, (determinant, size) in enumerate(zip(determinants, largest, strict=True)):
        if not abs(determinant) > _SINGULAR_DETERMINANT * size**3:
            raise CaptureError(
                f"pCaptData: the rest matrix of region {region} ({paths[region]!r}) is singular (det {determinant:.3g})"
            )


@dataclass(eq=False)
class Capture:
    """Capture weights of a skin mesh and the rest transforms of its capture regions.

    Attributes:
        indices: shape [point_count, max_influences], int32; region index of each influence, -1 unused.
        weights: shape [point_count, max_influences], float32; weight of each influence, -1 where unused
            (as Houdini pads ``pCapt``); kernels ignore weights whose index is -1.
        paths: one ``pCaptPath`` entry per region, ``"bone1/cregion 0"``.
        rest_inverse: shape [region_count, 4, 4], float64; world-to-rest matrix of each region (row vectors).
        region_shapes: shape [region_count, 4], float64; the shape floats of ``pCaptData`` 16..19.
        skel_root: ``pCaptSkelRoot``, the parent path of every ``pCaptPath`` entry.
        frame: ``pCaptFrame``, the rest frame of the capture, or None (the bones' capture pose).
        alpha: shape [point_count], float32, ``pCaptAlpha``, or None.
        extra: further point attributes kept beside the capture (e.g. a DQ blend), name -> shape [point_count].
    """

    indices: np.ndarray
    weights: np.ndarray
    paths: list[str]
    rest_inverse: np.ndarray
    region_shapes: np.ndarray
    skel_root: str = ""
    frame: float | None = None
    alpha: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.indices = np.ascontiguousarray(self.indices, dtype=np.int32)
        self.weights = np.ascontiguousarray(finite_array("pCapt", self.weights, dtype=np.float32))
        self.paths = [str(path) for path in self.paths]
        self.rest_inverse = finite_array("pCaptData", self.rest_inverse).reshape(-1, 4, 4)
        self.region_shapes = finite_array("pCaptData", self.region_shapes).reshape(-1, 4)
        self.skel_root = str(self.skel_root or "")
        if self.frame is not None:
            frame = finite_array("pCaptFrame", self.frame).reshape(-1)
            if frame.size != 1:
                raise CaptureError(f"pCaptFrame: expected one number, got {frame.size}")
            self.frame = float(frame[0])
        if self.alpha is not None:
            self.alpha = np.ascontiguousarray(finite_array("pCaptAlpha", self.alpha, dtype=np.float32).reshape(-1))
        self.extra = {
            str(name): np.ascontiguousarray(finite_array(name, value, dtype=np.float32).reshape(-1))
            for name, value in self.extra.items()
        }
        self.validate()

    # --- shape ------------------------------------------------------------------------------------
    @property
    def point_count(self) -> int:
        """Number of captured points N."""
        return int(self.indices.shape[0])

    @property
    def max_influences(self) -> int:
        """Influence pairs per point K (``pCapt`` holds 2K floats)."""
        return int(self.indices.shape[1])

    @property
    def region_count(self) -> int:
        """Number of capture regions R (``pCaptPath`` entries)."""
        return len(self.paths)

    def region_full_paths(self, skin_path: str | None = None) -> list[str]:
        """Every ``pCaptPath`` entry resolved against ``pCaptSkelRoot`` (see :func:`resolve_region_path`)."""
        return [resolve_region_path(self.skel_root, path, skin_path) for path in self.paths]

    def _path_lookup(self) -> dict[str, int]:
        return {path: region for region, path in enumerate(self.paths)}

    # --- validation -------------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise CaptureError, naming the attribute, for any inconsistency."""
        if self.indices.ndim != 2 or self.weights.shape != self.indices.shape:
            raise CaptureError(
                f"pCapt: indices {self.indices.shape} and weights {self.weights.shape} must both be (points, K)"
            )
        if self.max_influences < 1:
            raise CaptureError("pCapt: needs at least one (index, weight) pair per point")
        region_count = self.region_count
        if len(set(self.paths)) != region_count:
            duplicates = sorted({path for path in self.paths if self.paths.count(path) > 1})
            raise CaptureError(f"pCaptPath: duplicate entries {duplicates}")
        if self.rest_inverse.shape != (region_count, 4, 4) or self.region_shapes.shape != (region_count, 4):
            raise CaptureError(
                f"pCaptData: {len(self.rest_inverse)} regions of rest data for {region_count} pCaptPath entries"
            )
        _check_region_index_range("pCapt", self.indices, region_count)
        if self.weights.size and self.weights.min() < 0 and np.any((self.weights < 0) & (self.indices >= 0)):
            used = self.indices >= 0  # looked for only when some weight is negative (unused slots may be)
            point = int(np.nonzero(np.any(used & (self.weights < 0), axis=1))[0][0])
            raise CaptureError(f"pCapt: negative weight at point {point}")
        _check_rest_inverse(self.rest_inverse, self.paths)
        if self.alpha is not None and self.alpha.shape != (self.point_count,):
            raise CaptureError(f"pCaptAlpha: {self.alpha.size} values for {self.point_count} points")
        for name, values in self.extra.items():
            if values.shape != (self.point_count,):
                raise CaptureError(f"{name}: {values.size} values for {self.point_count} points")

    def check_point_count(self, point_count: int, what: str = "mesh") -> None:
        """Raise CaptureError when a mesh's point count differs from the capture's."""
        if int(point_count) != self.point_count:
            raise CaptureError(
                f"{what} has {point_count} points but the capture has {self.point_count}: "
                "the capture was made for another mesh"
            )

    # --- Houdini attributes -----------------------------------------------------------------------
    @classmethod
    def from_attributes(
        cls,
        pCapt,
        pCaptPath: Sequence[str],
        pCaptData,
        pCaptSkelRoot: str = "",
        pCaptFrame: float | None = None,
        pCaptAlpha=None,
        **extra,
    ) -> Capture:
        """Build a capture from Houdini's capture attributes.

        Args:
            pCapt: shape [point_count, 2 * max_influences] (or a ragged list of per-point lists, padded
                with (-1, -1)); K (region index, weight) pairs per point.
            pCaptPath: one entry per region, ``"<sop path> <primitive number>"``.
            pCaptData: 20 floats per region: a row-major world-to-rest 4x4, then top height, bottom height,
                top/bottom x-radius ratio, top/bottom z-radius ratio.
            pCaptSkelRoot: parent path of the ``pCaptPath`` entries.
            pCaptFrame: rest frame of the capture, or None.
            pCaptAlpha: shape [point_count], painted alpha, or None.
            **extra: further per-point float attributes to keep (e.g. a DQ blend).
        """
        if isinstance(pCaptPath, str):
            raise CaptureError("pCaptPath: expected a list of strings, got one string")
        if isinstance(pCaptPath, np.ndarray):
            pCaptPath = pCaptPath.tolist()
        if not isinstance(pCaptPath, list | tuple) or not all(isinstance(p, str) for p in pCaptPath):
            raise CaptureError(f"pCaptPath: expected a list of strings, got {_shown(pCaptPath)}")
        if not isinstance(pCaptSkelRoot, str | type(None)):
            raise CaptureError(f"pCaptSkelRoot: expected a path string, got {_shown(pCaptSkelRoot)}")
        for name, value in extra.items():
            if value is None or isinstance(value, str | dict | bool):
                raise CaptureError(f"{name}: expected one number per point, got {_shown(value)}")
        paths = list(pCaptPath)
        pairs = _pcapt_matrix(pCapt)
        indices_float = pairs[:, 0::2]
        if np.any(indices_float != np.round(indices_float)):
            raise CaptureError("pCapt: region indices must be whole numbers")
        data = finite_array("pCaptData", pCaptData).reshape(-1)
        if data.size != CAPTURE_DATA_STRIDE * len(paths):
            raise CaptureError(
                f"pCaptData: {data.size} floats, expected {CAPTURE_DATA_STRIDE} x {len(paths)} pCaptPath entries"
            )
        blocks = data.reshape(len(paths), CAPTURE_DATA_STRIDE)
        _check_region_index_range("pCapt", indices_float, len(paths))  # before an int32 cast can wrap
        return cls(
            indices=indices_float.astype(np.int32),
            weights=pairs[:, 1::2].astype(np.float32),
            paths=paths,
            rest_inverse=blocks[:, :REGION_SHAPE_OFFSET].reshape(-1, 4, 4),
            region_shapes=blocks[:, REGION_SHAPE_OFFSET:],
            skel_root=pCaptSkelRoot,
            frame=pCaptFrame,
            alpha=pCaptAlpha,
            extra=extra,
        )

    def to_attributes(self) -> dict:
        """The capture as Houdini's attributes: ``pCapt`` shape [N, 2K], ``pCaptData`` shape [20R], ..."""
        pairs = np.empty((self.point_count, 2 * self.max_influences), dtype=np.float32)
        pairs[:, 0::2] = self.indices
        pairs[:, 1::2] = np.where(self.indices >= 0, self.weights, -1.0)
        data = np.concatenate([self.rest_inverse.reshape(-1, 16), self.region_shapes.reshape(-1, 4)], axis=1).reshape(
            -1
        )
        attributes = {
            "pCapt": pairs,
            "pCaptPath": list(self.paths),
            "pCaptData": data,
            "pCaptSkelRoot": self.skel_root,
        }
        if self.frame is not None:
            attributes["pCaptFrame"] = self.frame
        if self.alpha is not None:
            attributes["pCaptAlpha"] = self.alpha.copy()
        attributes.update({name: values.copy() for name, values in self.extra.items()})
        return attributes

    # --- derived data -----------------------------------------------------------------------------
    def weight_sums(self) -> np.ndarray:
        """shape [point_count]: each point's sum of weights over its used influences."""
        return np.where(self.indices >= 0, self.weights, 0.0).sum(axis=1, dtype=np.float64)

    def region_shape(self, region: int) -> dict[str, float]:
        """The shape floats of one region, by name (see REGION_SHAPE_NAMES)."""
        return dict(zip(REGION_SHAPE_NAMES, (float(v) for v in self.region_shapes[region]), strict=True))

    def resolve_xforms(self, xforms) -> np.ndarray:
        """Region world transforms as an array: shape [region_count, 4, 4] or [pose_count, region_count, 4, 4].

        Args:
            xforms: an array of either shape, or a mapping from ``pCaptPath`` entry to a 4x4
                (every region present, no unknown key).
        """
        if isinstance(xforms, Mapping):
            lookup = self._path_lookup()
            unknown = sorted(set(xforms) - set(lookup))
            if unknown:
                raise RigError(f"xforms: unknown region {unknown[0]!r} (not in pCaptPath)")
            missing = [path for path in self.paths if path not in xforms]
            if missing:
                raise RigError(f"xforms: no transform for region {missing[0]!r}")
            stacked = [
                finite_array(f"xforms[{path!r}]", xforms[path], error=RigError).reshape(-1) for path in self.paths
            ]
            for path, values in zip(self.paths, stacked, strict=True):
                if values.size != 16:
                    raise RigError(f"xforms[{path!r}]: expected 16 numbers, got {values.size}")
            array = np.stack(stacked).reshape(-1, 4, 4) if stacked else np.zeros((0, 4, 4))
            check_affine(array, lambda region: f"xforms[{self.paths[region]!r}]", error=RigError)
            return array
        array = finite_array("xforms", xforms, error=RigError)
        if array.ndim not in (3, 4) or array.shape[-3:] != (self.region_count, 4, 4):
            raise RigError(
                f"xforms: shape {array.shape}, expected ({self.region_count}, 4, 4) "
                f"or (poses, {self.region_count}, 4, 4)"
            )
        check_affine(array, lambda region: f"xforms[{self.paths[region]!r}]", error=RigError)
        return array

    def summary(self) -> dict:
        """Statistics for ``warp-skin info``: counts, weight sums and the problems found."""
        sums = self.weight_sums()
        used = self.indices >= 0
        influence_counts = used.sum(axis=1)
        problems = []
        uncaptured = int(np.count_nonzero(influence_counts == 0))
        if uncaptured:
            problems.append(f"{uncaptured} points have no influence (they do not move)")
        off_one = int(np.count_nonzero((influence_counts > 0) & (np.abs(sums - 1.0) > 1e-3)))
        if off_one:
            problems.append(f"{off_one} points have weights not summing to 1 (normalized when deforming)")
        unused_regions = sorted(set(range(self.region_count)) - set(np.unique(self.indices[used]).tolist()))
        if unused_regions:
            problems.append(f"{len(unused_regions)} regions influence no point")

        def stats(values: np.ndarray) -> dict:
            if values.size == 0:
                return {"min": 0.0, "mean": 0.0, "max": 0.0}
            return {"min": float(values.min()), "mean": float(values.mean()), "max": float(values.max())}

        return {
            "points": self.point_count,
            "regions": self.region_count,
            "max_influences": self.max_influences,
            "influences_per_point": stats(influence_counts),
            "weight_sum": stats(sums),
            "skel_root": self.skel_root,
            "frame": self.frame,
            "has_alpha": self.alpha is not None,
            "problems": problems,
        }


def _shown(value) -> str:
    """A value for a message, cut short."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def region_parents(region_joints, joint_parents) -> np.ndarray:
    """shape [region_count], int64: each region's parent region (-1: a root), from the joint each region
    follows (``region_joints``, -1 for none) and the joints' hierarchy (``joint_parents``, -1 a root): a
    region's parent is the region of its joint's nearest ancestor that some region follows.

    Raises:
        CaptureError: the joints' hierarchy has a cycle, or a parent index out of range.
    """
    joints = np.asarray(region_joints, dtype=np.int64).reshape(-1)
    parents = np.asarray(joint_parents, dtype=np.int64).reshape(-1)
    if np.any(parents >= len(parents)) or np.any(parents < -1):
        raise CaptureError(f"joint parents: an index past the {len(parents)} joints")
    region_of = np.full(len(parents), -1, dtype=np.int64)
    for region, joint in enumerate(joints):
        if 0 <= joint < len(parents) and region_of[joint] < 0:
            region_of[joint] = region
    out = np.full(len(joints), -1, dtype=np.int64)
    for region, joint in enumerate(joints):
        if not 0 <= joint < len(parents):
            continue
        ancestor, steps = parents[joint], 0
        while ancestor >= 0 and region_of[ancestor] < 0:
            ancestor, steps = parents[ancestor], steps + 1
            if steps > len(parents):
                raise CaptureError(f"joint parents: joint {joint} is its own ancestor (a cycle)")
        if ancestor >= 0:
            out[region] = region_of[ancestor]
    state = np.zeros(len(joints), dtype=np.int8)
    for region in range(len(joints)):  # a cycle among the regions' own joints
        chain = []
        while region >= 0 and state[region] == 0:
            state[region] = 1
            chain.append(region)
            region = out[region]
        if region >= 0 and state[region] == 1:
            raise CaptureError(f"joint parents: region {region} is its own ancestor (a cycle)")
        state[chain] = 2
    return out


def concatenate_captures(captures: Sequence[Capture], labels: Sequence[str] | None = None) -> Capture:
    """Many skins' captures as one: their points one after the other, their regions one after the other
    (each capture's region indices offset by the regions before it), padded to the largest K with
    Houdini's unused ``(-1, -1)`` pairs; path ``p`` of capture ``i`` becomes ``f"{labels[i]}/{p}"``
    (labels default to ``member0``, ``member1``...). Point attributes of the captures (``extra``,
    ``alpha``) are not carried.

    Raises:
        CaptureError: no captures.
    """
    if not captures:
        raise CaptureError("captures: nothing to concatenate")
    labels = [f"member{i}" for i in range(len(captures))] if labels is None else list(labels)
    influences = max(capture.max_influences for capture in captures)
    indices, weights, paths = [], [], []
    region_start = 0
    for label, capture in zip(labels, captures, strict=True):
        pad = influences - capture.max_influences
        padded = np.pad(capture.indices, ((0, 0), (0, pad)), constant_values=-1)
        indices.append(np.where(padded >= 0, padded + region_start, -1))
        weights.append(np.pad(capture.weights, ((0, 0), (0, pad)), constant_values=-1.0))
        paths += [f"{label}/{path}" for path in capture.paths]
        region_start += capture.region_count
    return Capture(
        indices=np.concatenate(indices),
        weights=np.concatenate(weights),
        paths=paths,
        rest_inverse=np.concatenate([c.rest_inverse for c in captures]),
        region_shapes=np.concatenate([c.region_shapes for c in captures]),
    )


def ordered_pairs(indices, weights) -> tuple[np.ndarray, np.ndarray]:
    """Each point's (region, weight) pairs heaviest first and normalized to sum 1; pairs of weight 0 or
    less become Houdini's unused ``(-1, -1)``, after the used ones.

    Args:
        indices: shape [point_count, K], region numbers.
        weights: shape [point_count, K], weights (any positive scale; a point of all zeros stays unused).

    Returns:
        (indices int32, weights float32), both shape [point_count, K].
    """
    indices = np.asarray(indices, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    order = np.argsort(-weights, axis=1, kind="stable")
    indices = np.take_along_axis(indices, order, axis=1)
    weights = np.take_along_axis(weights, order, axis=1)
    used = weights > 0
    sums = np.where(used, weights, 0.0).sum(axis=1, keepdims=True)
    weights = np.where(used, weights / np.where(sums > 0, sums, 1.0), -1.0)
    return np.where(used, indices, -1).astype(np.int32), weights.astype(np.float32)


def top_pairs(dense: np.ndarray, max_influences: int) -> tuple[np.ndarray, np.ndarray]:
    """Each row of dense weights [point_count, region_count] as its K largest positive weights (heaviest
    first, normalized); unused pairs (-1, -1); K columns (padded when there are fewer regions)."""
    k = min(max_influences, dense.shape[1])
    if k == 0:  # no region: every pair unused
        shape = (len(dense), max_influences)
        return np.full(shape, -1, np.int32), np.full(shape, -1.0, np.float32)
    top = (
        np.argpartition(-dense, k - 1, axis=1)[:, :k] if k < dense.shape[1] else np.tile(np.arange(k), (len(dense), 1))
    )
    indices, weights = ordered_pairs(top, np.take_along_axis(dense, top, axis=1))
    if k < max_influences:  # fewer regions than K: pad to K
        pad = ((0, 0), (0, max_influences - k))
        indices, weights = np.pad(indices, pad, constant_values=-1), np.pad(weights, pad, constant_values=-1.0)
    return indices, weights


def _pcapt_matrix(pCapt) -> np.ndarray:
    """pCapt as a float64 [N, 2K] matrix; a ragged list of per-point lists is padded with (-1, -1)."""
    if isinstance(pCapt, np.ndarray):
        rows = pCapt
    elif isinstance(pCapt, list | tuple):
        rows = list(pCapt)
        if any(not isinstance(row, list | tuple | np.ndarray) for row in rows):
            raise CaptureError("pCapt: expected one list of (index, weight) pairs per point")
        lengths = {len(row) for row in rows}
        if len(lengths) > 1:
            width = max(lengths)
            rows = [list(row) + [-1.0] * (width - len(row)) for row in rows]
    else:
        raise CaptureError(f"pCapt: expected one list of (index, weight) pairs per point, got {_shown(pCapt)}")
    pairs = finite_array("pCapt", rows)
    if pairs.ndim == 1 and pairs.size == 0:
        pairs = pairs.reshape(0, 2)
    if pairs.ndim != 2:
        raise CaptureError(f"pCapt: expected one row of pairs per point, got shape {pairs.shape}")
    if pairs.shape[1] % 2:
        raise CaptureError(f"pCapt: {pairs.shape[1]} floats per point is odd; expected (index, weight) pairs")
    return pairs
