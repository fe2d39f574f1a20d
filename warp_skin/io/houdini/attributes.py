"""Attribute data: paged arrays (``rawpagedata``, constant pages, subvector packing) decoded and
encoded with numpy, polygon runs, array attributes' layout."""

from __future__ import annotations

import numpy as np

from ...errors import (
    GeometryFormatError,
)
from .bjson import Flat, _flat

_PAGE = 1024
_STORAGE = {"fpreal16": np.float16, "fpreal32": np.float32, "fpreal64": np.float64, "int8": np.int8,
            "uint8": np.uint8, "int16": np.int16, "int32": np.int32, "int64": np.int64}  # fmt: skip
_STORAGE_NAMES = {np.dtype(v): k for k, v in _STORAGE.items()}


# --- paged attribute data -------------------------------------------------------------------------
def _decode_values(values, count: int, where: str) -> np.ndarray:
    """A numeric attribute's ``values`` (tuples, arrays or paged raw data) as shape [count, size]."""
    values = _flat(values)
    size = int(values.get("size", 1))
    dtype = _STORAGE.get(values.get("storage", "fpreal32"), np.float32)
    if values.get("tuples") is not None:
        array = np.asarray(values.get("tuples"), dtype=dtype).reshape(-1, size)
    elif values.get("arrays") is not None:
        array = np.asarray(values.get("arrays"), dtype=dtype).reshape(size, -1).T
    elif values.get("rawpagedata") is not None:
        array = _unpage(values, size, count, where)
    else:
        raise GeometryFormatError(f"{where}: no tuples, arrays or rawpagedata")
    if array.shape[0] != count:
        raise GeometryFormatError(f"{where}: {array.shape[0]} elements for {count}")
    return array


def _unpage(values: Flat, size: int, count: int, where: str) -> np.ndarray:
    raw = np.asarray(values.get("rawpagedata"))
    page = int(values.get("pagesize", _PAGE))
    packing = [int(p) for p in np.asarray(values.get("packing", [size])).reshape(-1)]
    if sum(packing) != size or page <= 0:
        raise GeometryFormatError(f"{where}: packing {packing} does not make tuples of {size}")
    pages = -(-count // page) if count else 0
    flags = values.get("constantpageflags")
    constant = np.zeros((len(packing), pages), dtype=bool)
    if flags is not None:
        for j, flag in enumerate(list(flags)[: len(packing)]):
            flag = np.asarray(flag, dtype=bool).reshape(-1)
            if flag.size not in (0, pages):
                raise GeometryFormatError(f"{where}: {flag.size} page flags for {pages} pages")
            constant[j, : flag.size] = flag
    page_lengths = np.minimum(page, count - page * np.arange(pages))
    # Elements each (subvector, page) stores: one tuple part if constant, else the page's.
    lengths = np.where(constant, 1, page_lengths[None, :]) * np.asarray(packing)[:, None]
    if int(lengths.sum()) != raw.size:
        raise GeometryFormatError(
            f"{where}: {raw.size} values of paged data, the page layout needs {int(lengths.sum())}"
        )
    if len(packing) == 1 and not constant.any():
        return raw.reshape(count, size)  # one subvector, no constant page: the data is the tuples in order
    out = np.empty((count, size), dtype=raw.dtype)
    full = count // page
    if len(set(packing)) == 1 and full and not constant[:, :full].any():
        # Equal subvectors (boneCapture's index, one slot each): the full pages are one strided view,
        # [page, subvector, element, width] -> [page, element, subvector, width]; the rest page by page.
        width, pieces = packing[0], len(packing)
        block = raw[: full * page * size].reshape(full, pieces, page, width)
        pages_out = out[: full * page].reshape(full, page, pieces, width)
        for j in range(pieces):  # one strided copy a subvector: long inner loops
            pages_out[:, :, j] = block[:, j]
    else:
        full = 0
    starts = np.concatenate([[0], np.cumsum(lengths.T.reshape(-1))])  # page-major, then subvector
    column = np.concatenate([[0], np.cumsum(packing)])
    for p in range(full, pages):  # a loop over pages (1024 points each) and subvectors, not points
        first, n = p * page, int(page_lengths[p])
        for j, width in enumerate(packing):
            k = p * len(packing) + j
            chunk = raw[starts[k] : starts[k + 1]].reshape(-1, width)
            out[first : first + n, column[j] : column[j + 1]] = chunk  # a constant page broadcasts
    return out


def _paged(array: np.ndarray, storage: str | None = None, packing: list[int] | None = None) -> Flat:
    """Fresh paged ``values`` for shape [count, size], no constant pages; ``packing`` splits each tuple into
    subvectors (Houdini writes ``boneCapture``'s index one slot a subvector), laid out page by page."""
    array = np.asarray(array)
    array = array.reshape(len(array), -1)
    if storage is None:
        storage = _STORAGE_NAMES.get(array.dtype, "fpreal32" if array.dtype.kind == "f" else "int32")
    data = np.ascontiguousarray(array.astype(_STORAGE[storage], copy=False))
    values = Flat(["size", data.shape[1], "storage", storage, "pagesize", _PAGE])
    if packing is None or len(packing) == 1:
        return Flat([*values, "rawpagedata", data.reshape(-1)])
    bounds = np.concatenate([[0], np.cumsum(packing)])
    pieces = [
        data[first : first + _PAGE, bounds[j] : bounds[j + 1]].reshape(-1)
        for first in range(0, len(data), _PAGE)
        for j in range(len(packing))
    ]
    raw = np.concatenate(pieces) if pieces else data.reshape(-1)
    return Flat([*values, "packing", np.asarray(packing, dtype=np.uint8), "rawpagedata", raw])


# Polygon run primitive kinds, binary short and ASCII long names -> closed (polygons) or open (polylines).
_POLYGON_RUNS = {"p_r": True, "Polygon_run": True, "c_r": False, "PolygonCurve_run": False}


def _polygon_run(body: Flat) -> tuple[int, np.ndarray]:
    """(first vertex, vertex count per polygon) of a polygon run: ``s_v``/``startvertex``,
    ``n_p``/``nprimitives``, and ``r_v``/``nvertices_rle`` (count, repeat pairs) or ``n_v``/``nvertices``."""

    def field(short: str, long: str):
        value = body.get(short)
        return body.get(long) if value is None else value

    first, number = int(field("s_v", "startvertex") or 0), field("n_p", "nprimitives")
    per_polygon, run_length = field("n_v", "nvertices"), field("r_v", "nvertices_rle")
    if per_polygon is not None:
        sizes = np.asarray(per_polygon, dtype=np.int64).reshape(-1)
    elif run_length is not None:
        runs = np.asarray(run_length, dtype=np.int64).reshape(-1, 2)
        if runs.size and np.any(runs < 0):
            raise GeometryFormatError("primitives: a polygon run has negative counts")
        if runs[:, 1].sum() > 1 << 31:
            raise GeometryFormatError(f"primitives: a polygon run of {int(runs[:, 1].sum())} polygons")
        sizes = np.repeat(runs[:, 0], runs[:, 1])
    else:
        raise GeometryFormatError("primitives: a polygon run with neither r_v nor n_v vertex counts")
    if sizes.size and sizes.min() < 0:
        raise GeometryFormatError("primitives: a polygon run has negative counts")
    if number is not None and int(number) != sizes.size:
        raise GeometryFormatError(f"primitives: a polygon run of {number} polygons counts {sizes.size}")
    return first, sizes


def _array_layout(body: Flat, where: str) -> tuple[int, np.dtype]:
    """An ``arraydata`` body's tuple size and storage."""
    size, storage = body.get("size", 1), body.get("storage", "fpreal32")
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise GeometryFormatError(f"{where}: tuple size {size!r}")
    if storage not in _STORAGE:
        raise GeometryFormatError(f"{where}: storage {storage!r} is not one of {sorted(_STORAGE)}")
    return size, np.dtype(_STORAGE[storage])
