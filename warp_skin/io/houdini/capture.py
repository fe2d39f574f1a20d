"""The capture in a Houdini file: ``boneCapture`` (Houdini 12+'s index pairs with the region table in
``objectsets``) or the Capture Attribute Unpack SOP's arrays, read into a :class:`warp_skin.Capture`
and written back, with ``pCaptFrame`` and ``pCaptSkelRoot``. The functions take a
:class:`~warp_skin.io.houdini.geometry.GeometryFile`."""

from __future__ import annotations

import numpy as np

from ...errors import (
    GeometryFormatError,
    UsageError,
)
from ...model.capture import Capture
from .attributes import _decode_values, _paged
from .bjson import Flat, _flat

CAPTURE_FORMS = ("packed", "unpacked")
"""How a capture is written into a Houdini file: ``boneCapture`` (Houdini 12+), or the Capture Attribute Unpack
SOP's point ``boneCapture_index``/``boneCapture_data`` and detail ``boneCapture_pCaptPath``/``_pCaptData``."""
_UNPACKED_POINT = ("boneCapture_index", "boneCapture_data")
_UNPACKED_DETAIL = ("boneCapture_pCaptPath", "boneCapture_pCaptData")


def _capture_fault(indices: np.ndarray, weights: np.ndarray, region_count: int, where: str) -> str | None:
    """The first point whose capture is at fault, named: a region past the table, a NaN or infinite weight."""
    past = (indices >= region_count).any(axis=1)
    if past.any():
        point = int(np.nonzero(past)[0][0])
        return f"{where}: point {point} names region {int(indices[point].max())} of {region_count}"
    broken = ~np.isfinite(weights).all(axis=1)
    if broken.any():
        return f"{where}: point {int(np.nonzero(broken)[0][0])} has a NaN or infinite weight"
    return None


def capture_form(geometry) -> str | None:
    """``"packed"`` (``boneCapture``), ``"unpacked"`` (Capture Attribute Unpack's arrays) or None."""
    if geometry.attribute("point", "boneCapture") is not None:
        return "packed"
    if any(geometry.attribute("point", name) is not None for name in _UNPACKED_POINT):
        return "unpacked"
    return None


def read_geometry_capture(geometry) -> Capture | None:
    """The capture, packed (``boneCapture``) or unpacked (``boneCapture_index``/``_data`` with detail
    ``boneCapture_pCaptPath``/``_pCaptData``), with ``pCaptFrame``, ``pCaptSkelRoot``; None without one."""
    form = capture_form(geometry)
    if form is None:
        if geometry.attribute("point", "pCapt") is not None:
            raise GeometryFormatError(
                "point attribute pCapt: Houdini 9's capture form is not read from geometry files; export "
                "it as a capture file (.json) or re-capture in Houdini 12+ (boneCapture)"
            )
        return None
    if form == "unpacked":
        return _finish_capture(geometry, *_unpacked_capture(geometry), where="unpacked capture")
    found = geometry.attribute("point", "boneCapture")
    header, body = found
    if header.get("type") != "indexpair":
        raise GeometryFormatError(f"point attribute boneCapture: type {header.get('type')!r}, expected indexpair")
    sets = list(body.get("objectsets") or [])
    if not sets:
        raise GeometryFormatError("boneCapture: no objectsets (the region table)")
    regions = _flat(sets[0])
    properties = {_flat(p).get("name"): _flat(p) for p in regions.get("properties") or []}
    region_count = int(regions.get("entries", 0))
    paths_property, data_property = properties.get("pCaptPath"), properties.get("pCaptData")
    if paths_property is None or data_property is None:
        raise GeometryFormatError("boneCapture: its region table has no pCaptPath or pCaptData")
    paths = [str(p) for p in (paths_property.get("value") or [[]])[0]]
    data = np.asarray(data_property.get("value"), dtype=np.float64)  # component-major: 20 x regions
    if data.shape != (20, region_count) or len(paths) != region_count:
        raise GeometryFormatError(
            f"boneCapture: pCaptData {data.shape} and {len(paths)} paths for {region_count} regions"
        )
    slots = int(body.get("entries", 0))
    points = geometry.point_count
    indices = _decode_values(body.get("index"), points, "boneCapture index").astype(np.int32, copy=False)
    weight_arrays = list(body.get("value") or [])
    if indices.shape[1] != slots or len(weight_arrays) != slots:
        raise GeometryFormatError(
            f"boneCapture: {indices.shape[1]} index and {len(weight_arrays)} weight slots for {slots}"
        )
    weights = np.empty((points, slots), dtype=np.float32)
    for i, values in enumerate(weight_arrays):
        weights[:, i] = _decode_values(values, points, f"boneCapture value[{i}]")[:, 0]
    return _finish_capture(geometry, indices, weights, paths, data.T, where="boneCapture")


def _unpacked_capture(geometry) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """(indices, weights, paths, region data [regions, 20]) of the unpacked form."""
    index, data = (geometry.arrays("point", name) for name in _UNPACKED_POINT)
    paths = geometry.string_arrays("detail", "boneCapture_pCaptPath")
    region_data = geometry.arrays("detail", "boneCapture_pCaptData")
    missing = [
        name
        for name, value in zip((*_UNPACKED_POINT, *_UNPACKED_DETAIL), (index, data, paths, region_data), strict=True)
        if value is None
    ]
    if missing:
        raise GeometryFormatError(
            f"unpacked capture: no {', '.join(missing)} (the Capture Attribute Unpack SOP writes all four)"
        )
    counts = np.fromiter((len(a) for a in index), dtype=np.int64, count=len(index))
    data_counts = np.fromiter((len(a) for a in data), dtype=np.int64, count=len(data))
    if not np.array_equal(counts, data_counts):
        point = int(np.nonzero(counts != data_counts)[0][0])
        raise GeometryFormatError(
            f"point attribute boneCapture_data: point {point} has {data_counts[point]} weights for "
            f"{counts[point]} regions in boneCapture_index"
        )
    slots = max(1, int(counts.max()) if counts.size else 1)
    rows = np.repeat(np.arange(len(counts)), counts)
    columns = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    indices = np.full((len(counts), slots), -1, dtype=np.int32)
    weights = np.zeros((len(counts), slots), dtype=np.float32)
    if rows.size:
        indices[rows, columns] = np.concatenate(index).reshape(-1)
        weights[rows, columns] = np.concatenate(data).reshape(-1)
    paths = paths[0]
    table = region_data[0].reshape(-1)
    if region_data[0].shape[1] != 20 or table.size != 20 * len(paths):
        raise GeometryFormatError(
            f"detail attribute boneCapture_pCaptData: {table.size} values for {len(paths)} regions "
            "(20 a region: the 4x4 world-to-capture matrix, then the tube shape)"
        )
    return indices, weights, paths, table.reshape(-1, 20).astype(np.float64)


def _finish_capture(geometry, indices, weights, paths, region_data, *, where: str) -> Capture:
    """The checks both forms share, then the Capture (with ``pCaptFrame``, ``pCaptSkelRoot``)."""
    region_count = len(paths)
    if indices.size and int(indices.min()) < -1:  # any negative index is an unused slot: -1
        indices = np.maximum(indices, -1)
    indices = indices.astype(np.int32, copy=False)
    # An unused slot before a used one, column by column (a row of K is too short an inner loop).
    if any(np.any((indices[:, k] < 0) & (indices[:, k + 1] >= 0)) for k in range(indices.shape[1] - 1)):
        # Unused slots after the used ones (a stable partition), as pCapt lays them out.
        used = indices >= 0
        order = np.argsort(~used, axis=1, kind="stable")
        indices, weights = np.take_along_axis(indices, order, 1), np.take_along_axis(weights, order, 1)
    frame = geometry.numeric("detail", "pCaptFrame")
    skel_root = geometry.string("detail", "pCaptSkelRoot")
    try:
        # Unused slots: index -1 (Capture refuses anything below); their weights are ignored.
        return Capture(
            indices=indices,
            weights=weights,
            paths=list(paths),
            rest_inverse=region_data[:, :16].reshape(-1, 4, 4),
            region_shapes=region_data[:, 16:],
            skel_root=skel_root[0] if skel_root else "",
            frame=None if frame is None else float(frame.reshape(-1)[0]),
        )
    except Exception as error:
        # Capture checked every value in one pass each; only now is the point at fault looked for.
        raise GeometryFormatError(
            _capture_fault(indices, weights, region_count, where) or f"{where}: {error}"
        ) from None


def set_geometry_capture(geometry, capture: Capture, form: str = "packed") -> None:
    """Write ``capture`` as ``boneCapture`` (``form="packed"``, Houdini 12+'s) or as the Capture
    Attribute Unpack SOP's arrays (``"unpacked"``), with ``pCaptFrame`` and ``pCaptSkelRoot``; the
    other form's attributes are removed."""
    if form not in CAPTURE_FORMS:
        raise UsageError(f"capture_form: {form!r} is not one of {', '.join(CAPTURE_FORMS)}")
    if capture.point_count != geometry.point_count:
        raise UsageError(f"capture: {capture.point_count} points for a file of {geometry.point_count}")
    geometry.remove_attribute("point", "boneCapture")
    for name in _UNPACKED_POINT:
        geometry.remove_attribute("point", name)
    for name in _UNPACKED_DETAIL:
        geometry.remove_attribute("detail", name)
    region_data = np.concatenate([capture.rest_inverse.reshape(-1, 16), capture.region_shapes], axis=1)
    if form == "unpacked":
        used = capture.indices >= 0
        # Each point's used pairs, in slot order (unused slots are always after the used ones).
        splits = np.cumsum(used.sum(axis=1))[:-1]
        geometry.set_arrays("point", "boneCapture_index", np.split(capture.indices[used], splits), storage="int32")
        geometry.set_arrays("point", "boneCapture_data", np.split(capture.weights[used], splits), storage="fpreal32")
        geometry.set_string_arrays("detail", "boneCapture_pCaptPath", [capture.paths])
        geometry.set_arrays("detail", "boneCapture_pCaptData", [region_data], storage="fpreal32", size=20)
    else:
        _set_bone_capture(geometry, capture, region_data.T)
    geometry.remove_attribute("detail", "pCaptFrame")
    if capture.frame is not None:
        geometry.set_numeric("detail", "pCaptFrame", np.array([[capture.frame]], dtype=np.float32))
    geometry.set_string("detail", "pCaptSkelRoot", capture.skel_root)


def _set_bone_capture(geometry, capture: Capture, data: np.ndarray) -> None:
    """``boneCapture`` as Houdini writes it; ``data`` component-major, [20, regions]."""
    regions = Flat([
        "entries", capture.region_count,
        "properties", Flat([
            Flat(["name", "pCaptPath", "storage", "string", "size", 1, "defaults", Flat([""]),
                  "value", Flat([Flat(capture.paths)])]),
            Flat(["name", "pCaptData", "storage", "fpreal32", "size", 20,
                  "defaults", Flat([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                    0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
                  "value", Flat([np.ascontiguousarray(row, dtype=np.float32) for row in data])]),
        ]),
    ])  # fmt: skip
    slots = capture.max_influences
    used = capture.indices >= 0
    weights = np.where(used, capture.weights, -1.0).astype(np.float32)
    index = _paged(capture.indices.astype(np.int32), "int32", packing=[1] * slots)  # as Houdini writes it
    header = Flat(["scope", "public", "type", "indexpair", "name", "boneCapture",
                   "options", {"type": {"type": "string", "value": "indexpair"}}])  # fmt: skip
    body = Flat([
        "idefault", Flat(["size", 1, "storage", "int64", "values", np.array([-1], dtype=np.int64)]),
        "vdefault", Flat(["size", 1, "storage", "fpreal64", "values", np.array([-1.0])]),
        "objectsets", Flat([regions]), "istorage", "int32", "vsize", 1, "vstorage", "fpreal32",
        "entries", slots, "index", index,
        "value", Flat([_paged(weights[:, s : s + 1], "fpreal32") for s in range(slots)]),
    ])  # fmt: skip
    geometry._attribute_list("point").append(Flat([header, body]))
