"""Houdini geometry files in and out: ``.geo`` (ASCII JSON), ``.bgeo`` (binary JSON), ``.bgeo.sc`` (blosc),
``.gz`` variants, with the capture as Houdini 12+'s ``boneCapture`` index-pair attribute.

The file is read into its JSON tree (:class:`GeometryFile`), kept whole, and decoded where warp_skin needs
it: ``P``, normals, polygons, the capture, string attributes. Writing re-encodes only what the caller
changed (``P``, ``N``, the capture) and writes every other attribute, group and primitive back as it was
read, so Houdini's File SOP sees the file it wrote with new points.

The layout, as read from Houdini 18.5's files (SideFX's ``hgeo.py`` and ``binary_json.py`` describe the
JSON schema and its binary encoding):

- The top level is a flat list of key, value pairs: ``fileversion``, ``pointcount``, ``vertexcount``,
  ``primitivecount``, ``info``, ``topology`` (``pointref`` -> ``indices``: the point of each vertex),
  ``attributes`` (``pointattributes``, ``vertexattributes``, ``primitiveattributes``,
  ``globalattributes``), ``primitives``, groups, and in binary files an ``index``.
- An attribute is ``[header, body]``. Numeric bodies hold ``values`` as ``tuples``/``arrays`` (ASCII) or
  paged ``rawpagedata``: pages of ``pagesize`` elements, each tuple split into subvectors by
  ``packing``, a constant page (``constantpageflags``) storing one subvector value. Data run page by
  page, subvector by subvector within a page.
- ``boneCapture`` (``indexpair``): ``objectsets[0]`` holds the regions (``pCaptPath`` strings and
  ``pCaptData``, 20 arrays of one component each), ``index`` one paged int array of ``entries`` slots a
  point, ``value`` one paged float array per slot. Unused slots: index -1.
- ``.sc``: ``scf1``, one 64-bit offset a chunk, blosc1 chunks of the binary JSON (1 MiB of it each), and a
  trailer of three big-endian 64-bit numbers (chunk size, total size, 16) and ``1fcs``. Read from the
  samples; the multi-chunk layout is inferred from the single-chunk sample and our reader and writer
  agree on it.

Paged arrays decode and encode with numpy (no Python loop per point). The ``houdini`` extra brings blosc
for ``.bgeo.sc``.
"""

from __future__ import annotations

import gzip
import json
import os
import struct
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import input_file
from ..errors import (
    CaptureError,
    FileFormatError,
    GeometryFormatError,
    MissingPackageError,
    RigError,
    UsageError,
    WarpSkinError,
    require,
)
from ..formats import HOUDINI_SUFFIXES, has_suffix
from ..model.capture import Capture, region_parents
from ..model.checks import finite_array

__all__ = [
    "CAPTURE_FORMS",
    "HOUDINI_SUFFIXES",
    "GeometryFile",
    "AttributeChanges",
    "capture_hierarchy",
    "deformable_attributes",
    "is_houdini_path",
    "Skeleton",
    "load_skeleton",
    "load_skeleton_pose",
    "save_skeleton",
    "read_capture",
    "read_mesh_fields",
    "read_geometry",
    "rest_skeleton",
    "skeleton_geometry",
    "write_geometry",
    "write_mesh",
]

CAPTURE_FORMS = ("packed", "unpacked")
"""How a capture is written into a Houdini file: ``boneCapture`` (Houdini 12+), or the Capture Attribute Unpack
SOP's point ``boneCapture_index``/``boneCapture_data`` and detail ``boneCapture_pCaptPath``/``_pCaptData``."""
_UNPACKED_POINT = ("boneCapture_index", "boneCapture_data")
_UNPACKED_DETAIL = ("boneCapture_pCaptPath", "boneCapture_pCaptData")

_MAGIC = 0x7F
_BINARY_MAGIC = b"NSJb"
_SC_MAGIC, _SC_TAIL = b"scf1", b"1fcs"
_SC_CHUNK = 1 << 20
_PAGE = 1024

# Binary JSON token ids (UT_JSON).
_NULL, _MAP, _MAP_END, _ARRAY, _ARRAY_END = 0x00, 0x7B, 0x7D, 0x5B, 0x5D
_BOOL, _FALSE, _TRUE, _STRING, _TOKENDEF, _TOKENREF, _TOKENUNDEF, _UNIFORM = (
    0x10, 0x30, 0x31, 0x27, 0x2B, 0x26, 0x2D, 0x40,
)  # fmt: skip
_NUMBERS = {0x11: "<i1", 0x12: "<i2", 0x13: "<i4", 0x14: "<i8", 0x18: "<f2", 0x19: "<f4", 0x1A: "<f8",
            0x21: "<u1", 0x22: "<u2"}  # fmt: skip
_NUMBER_IDS = {np.dtype(v): k for k, v in _NUMBERS.items()}
_STORAGE = {"fpreal16": np.float16, "fpreal32": np.float32, "fpreal64": np.float64, "int8": np.int8,
            "uint8": np.uint8, "int16": np.int16, "int32": np.int32, "int64": np.int64}  # fmt: skip
_STORAGE_NAMES = {np.dtype(v): k for k, v in _STORAGE.items()}


def is_houdini_path(path) -> bool:
    """Whether a file name ends in one of Houdini's geometry suffixes."""
    return has_suffix(path, HOUDINI_SUFFIXES)


class BoolArray(np.ndarray):
    """A uniform bool array (binary JSON stores it as bits), kept apart so it is written back as bits."""


class Flat(list):
    """A JSON list that is a flat key, value list (Houdini's ordered maps)."""

    def get(self, key, default=None):
        for i in range(0, len(self) - 1, 2):
            if self[i] == key:
                return self[i + 1]
        return default

    def set(self, key, value) -> None:
        for i in range(0, len(self) - 1, 2):
            if self[i] == key:
                self[i + 1] = value
                return
        self.extend([key, value])

    def remove(self, key) -> None:  # type: ignore[override]
        for i in range(0, len(self) - 1, 2):
            if self[i] == key:
                del self[i : i + 2]
                return


def _is_map(value) -> bool:
    """Whether a value is a JSON object or a key/value list."""
    return isinstance(value, dict) or (isinstance(value, list) and len(value) % 2 == 0)


def _flat(value) -> Flat:
    """A key/value list, as Houdini writes its ordered maps; a JSON object is taken as one too."""
    if isinstance(value, dict):
        return Flat(item for pair in value.items() for item in pair)
    if not isinstance(value, list) or len(value) % 2:
        raise GeometryFormatError("expected a key/value list")
    return value if isinstance(value, Flat) else Flat(value)


# --- binary JSON ----------------------------------------------------------------------------------
class _BinaryReader:
    """Decodes Houdini's binary JSON into lists, dicts, scalars and numpy arrays (uniform arrays)."""

    def __init__(self, data: bytes, offset: int = 0):
        self.data, self.pos, self.tokens = memoryview(data), offset, {}

    def fail(self, what: str):
        raise GeometryFormatError(f"{what} at byte {self.pos}")

    def byte(self) -> int:
        if self.pos >= len(self.data):
            self.fail("truncated")
        value = self.data[self.pos]
        self.pos += 1
        return value

    def length(self) -> int:
        n = self.byte()
        if n < 0xF1:
            return n
        sizes = {0xF2: "<H", 0xF4: "<I", 0xF8: "<q"}
        if n not in sizes:
            self.fail(f"bad length code {n:#x}")
        fmt = sizes[n]
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            self.fail("truncated")
        value = struct.unpack_from(fmt, self.data, self.pos)[0]
        self.pos += size
        return value

    def string(self) -> str:
        n = self.length()
        if self.pos + n > len(self.data):
            self.fail("truncated string")
        value = bytes(self.data[self.pos : self.pos + n]).decode("utf-8", "replace")
        self.pos += n
        return value

    def token(self) -> int:
        token = self.byte()
        while token in (_TOKENDEF, _TOKENUNDEF):
            key = self.length()
            if token == _TOKENDEF:
                self.tokens[key] = self.string()
            else:
                self.tokens.pop(key, None)
            token = self.byte()
        return token

    def value(self, token: int | None = None, depth: int = 0):
        if depth > 512:
            self.fail("nesting too deep")
        token = self.token() if token is None else token
        if token == _MAGIC:
            if bytes(self.data[self.pos : self.pos + 4]) != _BINARY_MAGIC:
                self.fail("bad binary JSON magic")
            self.pos += 4
            return self.value(depth=depth)
        if token == _ARRAY:
            out = Flat()
            while (token := self.token()) != _ARRAY_END:
                out.append(self.value(token, depth + 1))
            return out
        if token == _MAP:
            out = {}
            while (token := self.token()) != _MAP_END:
                key = self.value(token, depth + 1)
                out[key] = self.value(depth=depth + 1)
            return out
        if token == _STRING:
            return self.string()
        if token == _TOKENREF:
            key = self.length()
            if key not in self.tokens:
                self.fail(f"undefined string token {key}")
            return self.tokens[key]
        if token in _NUMBERS:
            dtype = np.dtype(_NUMBERS[token])
            if self.pos + dtype.itemsize > len(self.data):
                self.fail("truncated number")
            value = np.frombuffer(self.data, dtype, 1, self.pos)[0]
            self.pos += dtype.itemsize
            return value.item()
        if token in (_TRUE, _FALSE):
            return token == _TRUE
        if token == _BOOL:
            return self.byte() != 0
        if token == _NULL:
            return None
        if token == _UNIFORM:
            return self.uniform()
        self.fail(f"unknown token {token:#x}")

    def uniform(self):
        kind, n = self.byte(), self.length()
        if kind == _BOOL:
            words = (n + 31) // 32
            if self.pos + 4 * words > len(self.data):
                self.fail("truncated bool array")
            bits = np.frombuffer(self.data, "<u4", words, self.pos)
            self.pos += 4 * words
            unpacked = np.unpackbits(bits.view(np.uint8), bitorder="little")[:n].astype(bool)
            return unpacked.view(BoolArray)
        if kind in (_STRING, _TOKENREF):
            return Flat(self.string() if kind == _STRING else self.tokens.get(self.length(), "") for _ in range(n))
        if kind not in _NUMBERS:
            self.fail(f"unknown uniform array type {kind:#x}")
        dtype = np.dtype(_NUMBERS[kind])
        if self.pos + dtype.itemsize * n > len(self.data):
            self.fail("truncated array")
        # A read-only view of the file's bytes (little-endian, as this machine): nothing copied until used.
        array = np.frombuffer(self.data, dtype, n, self.pos)
        if not dtype.isnative:
            array = array.astype(dtype.newbyteorder("="))
        self.pos += dtype.itemsize * n
        return array


class _BinaryWriter:
    """Encodes a tree of lists, dicts, scalars and numpy arrays as Houdini binary JSON."""

    def __init__(self):
        self.parts: list[bytes] = [bytes([_MAGIC]) + _BINARY_MAGIC]
        self.tokens: dict[str, int] = {}

    @staticmethod
    def length(n: int) -> bytes:
        if n < 0xF1:
            return bytes([n])
        if n < 1 << 16:
            return b"\xf2" + struct.pack("<H", n)
        if n < 1 << 32:
            return b"\xf4" + struct.pack("<I", n)
        return b"\xf8" + struct.pack("<q", n)

    def string(self, value: str) -> None:
        key = self.tokens.get(value)
        if key is None:
            key = self.tokens[value] = len(self.tokens)
            raw = value.encode("utf-8")
            self.parts.append(bytes([_TOKENDEF]) + self.length(key) + self.length(len(raw)) + raw)
        self.parts.append(bytes([_TOKENREF]) + self.length(key))

    def value(self, value) -> None:
        parts = self.parts
        if isinstance(value, str):
            self.string(value)
        elif isinstance(value, bool | np.bool_):
            parts.append(bytes([_TRUE if value else _FALSE]))
        elif value is None:
            parts.append(bytes([_NULL]))
        elif isinstance(value, int | np.integer):
            value = int(value)
            for code, low, high in (
                (0x11, -(1 << 7), 1 << 7),
                (0x12, -(1 << 15), 1 << 15),
                (0x13, -(1 << 31), 1 << 31),
            ):
                if low <= value < high:
                    parts.append(bytes([code]) + np.array(value, _NUMBERS[code]).tobytes())
                    return
            parts.append(b"\x14" + struct.pack("<q", value))
        elif isinstance(value, float | np.floating):
            parts.append(b"\x1a" + struct.pack("<d", float(value)))
        elif isinstance(value, np.ndarray):
            self.array(value)
        elif isinstance(value, dict):
            parts.append(bytes([_MAP]))
            for key, item in value.items():
                self.string(str(key))
                self.value(item)
            parts.append(bytes([_MAP_END]))
        elif isinstance(value, list | tuple):
            parts.append(bytes([_ARRAY]))
            for item in value:
                self.value(item)
            parts.append(bytes([_ARRAY_END]))
        else:
            raise UsageError(f"cannot write a {type(value).__name__} into a Houdini file")

    def array(self, array: np.ndarray) -> None:
        array = np.ascontiguousarray(array).reshape(-1)
        if isinstance(array, BoolArray) or array.dtype == bool:
            bits = np.packbits(np.asarray(array, dtype=bool), bitorder="little")
            bits = np.pad(bits, (0, (-len(bits)) % 4))
            self.parts.append(bytes([_UNIFORM, _BOOL]) + self.length(len(array)) + bits.tobytes())
            return
        dtype = array.dtype.newbyteorder("<")
        if dtype not in _NUMBER_IDS:
            dtype = np.dtype("<f4") if array.dtype.kind == "f" else np.dtype("<i4")
        data = array.astype(dtype, copy=False)
        self.parts.append(bytes([_UNIFORM, _NUMBER_IDS[dtype]]) + self.length(len(data)))
        self.parts.append(memoryview(data).cast("B"))  # the array's own bytes, copied once, by the final join

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _jsonable(value):
    """The tree as plain JSON values (ASCII ``.geo``)."""
    if isinstance(value, np.ndarray):
        return [bool(v) for v in value] if value.dtype == bool else value.tolist()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _flat_tree(value, depth: int = 0):
    """A tree from ``json.loads`` with its lists as :class:`Flat` (so key lookups work the same)."""
    if depth > 512:
        raise GeometryFormatError("nesting too deep")
    if isinstance(value, list):
        return Flat(_flat_tree(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return {k: _flat_tree(v, depth + 1) for k, v in value.items()}
    return value


# --- containers -----------------------------------------------------------------------------------
def _blosc_module():
    blosc = require("blosc", "houdini", ".bgeo.sc files")
    # The _ctx entry points (thread-safe, no global lock) are the ones used once the GIL is released.
    blosc.set_releasegil(True)
    return blosc


def _chunk_workers(chunks: int) -> int:
    return max(1, min(chunks, os.cpu_count() or 1))


def _sc_chunks(data) -> tuple[int, list[tuple[int, int, int]]]:
    """The blosc container's layout, as Houdini 18.5 writes it (``houdini-geometry.md``): ``scf1``, the
    first chunk's offset (0), the chunks back to back from byte 12, then the offsets of chunks 2..n, then
    the trailer (chunk size, the last chunk's size, 8 * (n + 1), ``1fcs``); big-endian u64, offsets from
    byte 12. Returns (data size, [(file position, compressed size, data size)] per chunk), every field
    checked against the chunks' own headers before anything is allocated."""
    if len(data) < 12 + 16 + 28 or bytes(data[:4]) != _SC_MAGIC or bytes(data[-4:]) != _SC_TAIL:
        raise GeometryFormatError("not a blosc container (no scf1 ... 1fcs)")
    end = len(data) - 28
    chunk_size, last_size, table = struct.unpack_from(">QQQ", data, end)
    count = table // 8 - 1
    if table % 8 or count < 1 or chunk_size < 1 or last_size > chunk_size or 8 * (count - 1) > end - 12:
        raise GeometryFormatError(
            f"bad blosc trailer at byte {end}: chunk size {chunk_size}, last {last_size}, table {table}"
        )
    first = struct.unpack_from(">Q", data, 4)[0]
    chunks_end = end - 8 * (count - 1)
    offsets = [first, *struct.unpack_from(f">{count - 1}Q", data, chunks_end)]
    if first != 0 or any(b <= a for a, b in zip(offsets, offsets[1:], strict=False)) or 12 + offsets[-1] >= chunks_end:
        raise GeometryFormatError(
            f"blosc chunk offsets {offsets[:6]} do not fit the file's {chunks_end - 12} bytes of chunks"
        )
    spans = []
    for i, (start, stop) in enumerate(zip(offsets, [*offsets[1:], chunks_end - 12], strict=True)):
        position = 12 + start
        if stop - start < 16:
            raise GeometryFormatError(f"truncated blosc chunk at byte {position}")
        size, _, compressed = struct.unpack_from("<III", data, position + 4)
        expected = last_size if i == count - 1 else chunk_size
        if size != expected or compressed != stop - start:
            raise GeometryFormatError(
                f"blosc chunk {i + 1} of {count} at byte {position}: {size} bytes in {compressed}, "
                f"the container says {expected} in {stop - start}"
            )
        spans.append((position, compressed, size))
    return (count - 1) * chunk_size + last_size, spans


def _unblosc(data: bytes) -> memoryview:
    """The binary JSON inside a ``.sc`` container, the chunks decompressed in place on all cores."""
    blosc = _blosc_module()
    total, spans = _sc_chunks(data)
    raw = np.empty(total, dtype=np.uint8)
    view, base = memoryview(data), raw.ctypes.data

    def decompress(span_and_start) -> None:
        (position, compressed, size), start = span_and_start
        try:
            written = blosc.decompress_ptr(view[position : position + compressed], base + start)
        except Exception as error:  # blosc raises its own kinds on damaged chunks
            raise GeometryFormatError(f"damaged blosc chunk at byte {position}: {error}") from None
        if written != size:
            raise GeometryFormatError(f"blosc chunk at byte {position} decompressed to {written} bytes, not {size}")

    starts = np.concatenate([[0], np.cumsum([size for *_, size in spans])[:-1]]).tolist()
    jobs = list(zip(spans, starts, strict=True))
    if len(jobs) == 1:
        decompress(jobs[0])
    else:
        with ThreadPoolExecutor(_chunk_workers(len(jobs))) as pool:
            list(pool.map(decompress, jobs))
    return raw.data


def _same_bytes(a: memoryview, b: memoryview) -> bool:
    """Whether two byte buffers hold the same bytes (compared as numpy arrays: a memoryview's own == goes
    byte by byte through Python's struct unpacking)."""
    if len(a) != len(b):
        return False
    words = len(a) // 8 * 8  # the 8-byte words, then the tail
    return bool(
        np.array_equal(np.frombuffer(a[:words], dtype=np.uint64), np.frombuffer(b[:words], dtype=np.uint64))
        and bytes(a[words:]) == bytes(b[words:])
    )


_LAST_CHUNKS = threading.local()
"""Per thread: the raw 1 MiB chunks of the last ``.sc`` written and their compressed bytes."""


def _blosc(raw) -> list:
    """``raw`` in a ``.sc`` container laid out as Houdini writes it (see :func:`_sc_chunks`): 1 MiB chunks,
    blosc1 LZ4 with byte shuffle (typesize 4, one block a chunk, as in Houdini's files), compressed on all
    cores; the container's parts, in file order.

    A chunk whose bytes are those of the same chunk in the last file this thread wrote (a sequence's
    topology and unchanged attributes: only P's and N's pages change) takes that chunk's compressed bytes
    again: a comparison of 8-byte words in place of a compression (several times the cost).
    The compressor is deterministic, so the file is the same either way."""
    blosc = _blosc_module()
    view = memoryview(raw).cast("B")
    pieces = [view[i : i + _SC_CHUNK] for i in range(0, max(len(view), 1), _SC_CHUNK)] or [view]
    last_pieces, last_chunks = getattr(_LAST_CHUNKS, "value", ((), ()))
    chunks: list = [None] * len(pieces)
    for i, piece in enumerate(pieces):
        if i < len(last_pieces) and _same_bytes(last_pieces[i], piece):
            chunks[i] = last_chunks[i]
    todo = [i for i, chunk in enumerate(chunks) if chunk is None]

    def compress(i: int) -> bytes:
        return blosc.compress(pieces[i], typesize=4, cname="lz4", shuffle=blosc.SHUFFLE)

    if len(todo) == 1:
        chunks[todo[0]] = compress(todo[0])
    elif todo:
        with ThreadPoolExecutor(_chunk_workers(len(todo))) as pool:
            for i, chunk in zip(todo, pool.map(compress, todo), strict=True):
                chunks[i] = chunk
    _LAST_CHUNKS.value = (pieces, chunks)  # holds this frame's raw bytes until the next file
    offsets = np.cumsum([0] + [len(c) for c in chunks[:-1]]).tolist()
    # The file's parts in order, written one after another (no join of the whole container).
    return [
        _SC_MAGIC + struct.pack(">Q", 0),
        *chunks,
        struct.pack(f">{len(offsets) - 1}Q", *offsets[1:])
        + struct.pack(">QQQ", _SC_CHUNK, len(pieces[-1]), 8 * (len(chunks) + 1))
        + _SC_TAIL,
    ]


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


# --- the file -------------------------------------------------------------------------------------
_CLASSES = {"point": "pointattributes", "vertex": "vertexattributes", "primitive": "primitiveattributes",
            "detail": "globalattributes"}  # fmt: skip


@dataclass(eq=False)
class GeometryFile:
    """A Houdini geometry file's JSON tree, with accessors for what warp_skin reads and writes.

    Attributes:
        tree: the top-level key/value list, as read (attributes, groups, primitives untouched).
        source: the file it was read from, or None.
    """

    tree: Flat
    source: Path | None = None

    def copy(self) -> GeometryFile:
        """A copy whose attributes can be replaced without changing this one (arrays are shared)."""
        return GeometryFile(_copy_structure(self.tree), self.source)

    # --- counts ---
    def _count(self, key: str) -> int:
        value = self.tree.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise GeometryFormatError(f"{key}: {value!r} is not a count")
        return value

    @property
    def point_count(self) -> int:
        return self._count("pointcount")

    @property
    def vertex_count(self) -> int:
        return self._count("vertexcount")

    def _element_count(self, klass: str) -> int:
        """Elements of an attribute class: points, vertices, primitives, or the one detail."""
        if klass == "detail":
            return 1
        return self._count({"point": "pointcount", "vertex": "vertexcount", "primitive": "primitivecount"}[klass])

    # --- attributes ---
    def _attributes(self, klass: str) -> list:
        attributes = self.tree.get("attributes")
        if attributes is None:
            return []
        return list(_flat(attributes).get(_CLASSES[klass]) or [])

    def attribute(self, klass: str, name: str):
        """The ``(header, body)`` of an attribute, or None."""
        for entry in self._attributes(klass):
            header = _flat(entry[0])
            if header.get("name") == name:
                return header, _flat(entry[1])
        return None

    def attribute_names(self, klass: str) -> list[str]:
        return [_flat(entry[0]).get("name") for entry in self._attributes(klass)]

    def numeric(self, klass: str, name: str) -> np.ndarray | None:
        """A numeric attribute as shape [count, size], or None if absent."""
        found = self.attribute(klass, name)
        if found is None:
            return None
        header, body = found
        if header.get("type") != "numeric":
            raise GeometryFormatError(f"{klass} attribute {name}: type {header.get('type')!r}, expected numeric")
        return _decode_values(body.get("values"), self._element_count(klass), f"{klass} attribute {name}")

    def string(self, klass: str, name: str) -> list[str] | None:
        """A string attribute's value per element (detail: one string), or None if absent."""
        found = self.attribute(klass, name)
        if found is None:
            return None
        header, body = found
        table = list(body.get("strings") or [])
        indices = _decode_values(body.get("indices"), self._element_count(klass), f"{klass} attribute {name}")
        indices = indices.reshape(-1)
        if indices.size and int(indices.max()) >= len(table):
            raise GeometryFormatError(
                f"{klass} attribute {name}: string index {int(indices.max())} past its {len(table)} strings"
            )
        return ["" if i < 0 else table[i] for i in indices.astype(np.int64)]

    def set_numeric(self, klass: str, name: str, values: np.ndarray, *, type_info: str | None = None) -> None:
        """Replace (or add) a numeric attribute's values, keeping its header and defaults."""
        values = np.asarray(values)
        found = self.attribute(klass, name)
        if found is not None:
            header, body = found
            storage = body.get("storage", "fpreal32")
            body.set("size", int(values.reshape(len(values), -1).shape[1]))
            body.set("values", _paged(values, storage))
            return
        options = {} if type_info is None else {"type": {"type": "string", "value": type_info}}
        header = Flat(["scope", "public", "type", "numeric", "name", name, "options", options])
        width = int(values.reshape(len(values), -1).shape[1])
        storage = "fpreal32" if values.dtype.kind == "f" else "int32"
        defaults = Flat(["size", 1, "storage", "fpreal64", "values", np.zeros(1)])
        body = Flat(["size", width, "storage", storage, "defaults", defaults, "values", _paged(values, storage)])
        self._attribute_list(klass).append(Flat([header, body]))

    def set_string(self, klass: str, name: str, values) -> None:
        """Set a string attribute: one string for a detail attribute, or one per element."""
        self.remove_attribute(klass, name)
        values = [values] if isinstance(values, str) else [str(v) for v in values]
        table = sorted({v for v in values if v})
        lookup = {v: i for i, v in enumerate(table)}
        index = np.array([[lookup.get(v, -1)] for v in values], dtype=np.int32).reshape(-1, 1)
        header = Flat(["scope", "public", "type", "string", "name", name, "options", {}])
        body = Flat(["size", 1, "storage", "int32", "strings", Flat(table), "indices", _paged(index, "int32")])
        self._attribute_list(klass).append(Flat([header, body]))

    def remove_attribute(self, klass: str, name: str) -> None:
        entries = self._attribute_list(klass)
        entries[:] = [e for e in entries if _flat(e[0]).get("name") != name]

    def _attribute_list(self, klass: str) -> list:
        attributes = self.tree.get("attributes")
        if attributes is None:
            attributes = Flat()
            self.tree.set("attributes", attributes)
        attributes = _flat(attributes)
        entries = attributes.get(_CLASSES[klass])
        if entries is None:
            entries = Flat()
            attributes.set(_CLASSES[klass], entries)
        return entries

    # --- array attributes ---
    def _typed_body(self, klass: str, name: str, kind: str) -> tuple[Flat | None, str]:
        """An attribute's body if present (None if not), refused if not of ``kind``; and its name for messages."""
        where = f"{klass} attribute {name}"
        found = self.attribute(klass, name)
        if found is None:
            return None, where
        if found[0].get("type") != kind:
            raise GeometryFormatError(f"{where}: type {found[0].get('type')!r}, expected {kind}")
        return found[1], where

    def arrays(self, klass: str, name: str) -> list[np.ndarray] | None:
        """An ``arraydata`` attribute: per element (a detail attribute has one), an array of shape
        [entries, size] in the attribute's storage; None if absent."""
        body, where = self._typed_body(klass, name, "arraydata")
        if body is None:
            return None
        size, dtype = _array_layout(body, where)
        values = list(body.get("values") or [])
        if len(values) != self._element_count(klass):
            raise GeometryFormatError(f"{where}: {len(values)} arrays for {self._element_count(klass)} elements")
        out = []
        for element, value in enumerate(values):
            array = np.asarray(value, dtype=dtype).reshape(-1)
            if array.size % size:
                raise GeometryFormatError(f"{where}: element {element} holds {array.size} values, not tuples of {size}")
            out.append(array.reshape(-1, size))
        return out

    def string_arrays(self, klass: str, name: str) -> list[list[str]] | None:
        """A ``stringarray`` attribute: per element, its list of strings; None if absent."""
        body, where = self._typed_body(klass, name, "stringarray")
        if body is None:
            return None
        table = [str(s) for s in body.get("strings") or []]
        lists = list(body.get("indices") or [])
        if len(lists) != self._element_count(klass):
            raise GeometryFormatError(f"{where}: {len(lists)} arrays for {self._element_count(klass)} elements")
        out = []
        for element, value in enumerate(lists):
            indices = np.asarray(value, dtype=np.int64).reshape(-1)
            if indices.size and (indices.max() >= len(table) or indices.min() < -1):
                raise GeometryFormatError(
                    f"{where}: element {element} names string {int(indices.max())} of {len(table)}"
                )
            out.append(["" if i < 0 else table[i] for i in indices])
        return out

    def set_arrays(self, klass: str, name: str, arrays, *, storage: str = "fpreal32", size: int = 1) -> None:
        """Set an ``arraydata`` attribute: one array of ``size``-tuples per element, as Houdini writes it
        (body ``storage``, ``size``, ``values``: one flat list an element)."""
        if storage not in _STORAGE:
            raise UsageError(f"{klass} attribute {name}: storage {storage!r} is not one of {sorted(_STORAGE)}")
        values = Flat(np.ascontiguousarray(np.asarray(a, dtype=_STORAGE[storage]).reshape(-1)) for a in arrays)
        if len(values) != self._element_count(klass):
            raise UsageError(f"{klass} attribute {name}: {len(values)} arrays for {self._element_count(klass)}")
        self.remove_attribute(klass, name)
        header = Flat(["scope", "public", "type", "arraydata", "name", name, "options", {}])
        body = Flat(["storage", storage, "size", int(size), "values", values])
        self._attribute_list(klass).append(Flat([header, body]))

    def set_string_arrays(self, klass: str, name: str, lists) -> None:
        """Set a ``stringarray`` attribute: one list of strings per element (body ``storage`` int32,
        ``size`` 1, ``strings`` the table, ``indices`` one list an element)."""
        lists = [[str(s) for s in strings] for strings in lists]
        if len(lists) != self._element_count(klass):
            raise UsageError(f"{klass} attribute {name}: {len(lists)} lists for {self._element_count(klass)}")
        table = list(dict.fromkeys(s for strings in lists for s in strings))
        lookup = {s: i for i, s in enumerate(table)}
        indices = Flat(np.array([lookup[s] for s in strings], dtype=np.int32) for strings in lists)
        self.remove_attribute(klass, name)
        header = Flat(["scope", "public", "type", "stringarray", "name", name, "options", {}])
        body = Flat(["storage", "int32", "size", 1, "strings", Flat(table), "indices", indices])
        self._attribute_list(klass).append(Flat([header, body]))

    def type_info(self, klass: str, name: str) -> str | None:
        """An attribute's type info (``point``, ``vector``, ``normal``, ``quaternion``, ...), or None."""
        found = self.attribute(klass, name)
        if found is None:
            return None
        options = found[0].get("options")
        info = _flat(options).get("type") if isinstance(options, dict | list) and _is_map(options) else None
        if isinstance(info, dict | list) and _is_map(info):
            value = _flat(info).get("value")
            return value if isinstance(value, str) else None
        return None

    # --- topology and polygons ---
    def vertex_points(self) -> np.ndarray:
        """shape [vertex_count], int64: the point of each vertex."""
        topology = _flat(self.tree.get("topology") or Flat())
        pointref = _flat(topology.get("pointref") or Flat())
        indices = np.asarray(pointref.get("indices", [])).reshape(-1)
        if indices.dtype.kind not in "iu":
            indices = indices.astype(np.int64)
        if indices.size != self.vertex_count:
            raise GeometryFormatError(f"topology: {indices.size} vertex indices for vertexcount {self.vertex_count}")
        if indices.size and (indices.min() < 0 or indices.max() >= self.point_count):
            raise GeometryFormatError(f"topology: point index {int(indices.max())} past pointcount {self.point_count}")
        return indices.astype(np.int64)  # checked in the file's own width, widened once

    def polygons(self, *, closed_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(first vertex, vertex count) of every polygon, from polygon runs (``r_v`` run-length or ``n_v``
        per-polygon counts, short or long keys) and per-polygon records. Open polylines (a skeleton's
        bones) have no faces: they are left out unless ``closed_only`` is False.

        Raises:
            GeometryFormatError: a primitive kind that is not a polygon (named), or counts that do not add up.
        """
        starts, counts = [], []
        for record in self.tree.get("primitives") or []:
            if not isinstance(record, list) or len(record) != 2:
                raise GeometryFormatError("primitives: a record is not [header, body]")
            kind = _flat(record[0]).get("type")
            body = record[1]
            if kind in _POLYGON_RUNS:
                body = _flat(body)
                first, sizes = _polygon_run(body)
                if closed_only and _POLYGON_RUNS[kind] is False:
                    continue
                counts.append(sizes)
                starts.append(first + np.concatenate([[0], np.cumsum(sizes)[:-1]]) if sizes.size else sizes)
            elif kind in ("Poly", "poly"):  # ASCII per-polygon records: {"vertex": [...], "closed": ...}
                fields = _flat(body) if isinstance(body, list) else _flat(body or {})
                vertices = fields.get("vertex")
                vertices = np.asarray(vertices if vertices is not None else [], dtype=np.int64).reshape(-1)
                if vertices.size and not np.array_equal(vertices, vertices[0] + np.arange(vertices.size)):
                    raise GeometryFormatError("primitives: a polygon's vertices are not consecutive")
                if closed_only and not fields.get("closed", True):
                    continue
                starts.append(vertices[:1])
                counts.append(np.array([vertices.size]))
            else:
                raise GeometryFormatError(
                    f"primitives: unsupported primitive type {kind!r} (polygons only; its points still read "
                    "for info and captures)"
                )
        if not counts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(starts).astype(np.int64), np.concatenate(counts).astype(np.int64)

    def primitive_kinds(self) -> dict[str, int]:
        """How many primitives of each kind the file holds (a polygon run counts its polygons)."""
        kinds: dict[str, int] = {}
        for record in self.tree.get("primitives") or []:
            if not isinstance(record, list) or len(record) != 2:
                raise GeometryFormatError("primitives: a record is not [header, body]")
            kind = str(_flat(record[0]).get("type"))
            if kind in _POLYGON_RUNS:
                name = "Polygon" if _POLYGON_RUNS[kind] else "PolygonCurve"
                kinds[name] = kinds.get(name, 0) + int(_polygon_run(_flat(record[1]))[1].size)
            else:
                kinds[kind] = kinds.get(kind, 0) + 1
        return kinds

    def triangles(self) -> np.ndarray:
        """shape [triangle_count, 3]: every polygon fan-triangulated, as point numbers."""
        vertex_points = self.vertex_points()
        primitives = list(self.tree.get("primitives") or [])
        if len(primitives) == 1 and isinstance(primitives[0], list) and len(primitives[0]) == 2:
            kind, body = _flat(primitives[0][0]).get("type"), primitives[0][1]
            if _POLYGON_RUNS.get(kind) is True and isinstance(body, list) and len(body) % 2 == 0:
                run = _flat(body)
                counts = run.get("r_v") if run.get("r_v") is not None else run.get("nvertices_rle")
                counts = None if counts is None else np.asarray(counts).reshape(-1)
                first = run.get("s_v") if run.get("s_v") is not None else run.get("startvertex")
                if counts is not None and counts.size == 2 and counts[0] == 3 and not first:
                    triangle_count = int(counts[1])
                    if 3 * triangle_count > len(vertex_points):
                        raise GeometryFormatError("primitives: a polygon's vertices run past vertexcount")
                    return vertex_points[: 3 * triangle_count].reshape(-1, 3)  # one run of triangles
        starts, counts = self.polygons()
        if counts.size and (starts.min() < 0 or (starts + counts).max() > len(vertex_points)):
            raise GeometryFormatError("primitives: a polygon's vertices run past vertexcount")
        if counts.size and np.all(counts == 3) and starts[0] == 0 and np.all(np.diff(starts) == 3):
            return vertex_points[: 3 * len(counts)].reshape(-1, 3)  # a run of triangles: no fan to build
        fans = np.maximum(counts - 2, 0)
        polygon = np.repeat(np.arange(len(counts)), fans)
        step = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans)
        first = starts[polygon]
        corners = np.stack([first, first + step + 1, first + step + 2], axis=1)
        return vertex_points[corners]

    # --- capture ---
    def capture_form(self) -> str | None:
        """``"packed"`` (``boneCapture``), ``"unpacked"`` (Capture Attribute Unpack's arrays) or None."""
        if self.attribute("point", "boneCapture") is not None:
            return "packed"
        if any(self.attribute("point", name) is not None for name in _UNPACKED_POINT):
            return "unpacked"
        return None

    def capture(self) -> Capture | None:
        """The capture, packed (``boneCapture``) or unpacked (``boneCapture_index``/``_data`` with detail
        ``boneCapture_pCaptPath``/``_pCaptData``), with ``pCaptFrame``, ``pCaptSkelRoot``; None without one."""
        form = self.capture_form()
        if form is None:
            if self.attribute("point", "pCapt") is not None:
                raise GeometryFormatError(
                    "point attribute pCapt: Houdini 9's capture form is not read from geometry files; export "
                    "it as a capture file (.json) or re-capture in Houdini 12+ (boneCapture)"
                )
            return None
        if form == "unpacked":
            return self._finish_capture(*self._unpacked_capture(), where="unpacked capture")
        found = self.attribute("point", "boneCapture")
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
        points = self.point_count
        indices = _decode_values(body.get("index"), points, "boneCapture index").astype(np.int32, copy=False)
        weight_arrays = list(body.get("value") or [])
        if indices.shape[1] != slots or len(weight_arrays) != slots:
            raise GeometryFormatError(
                f"boneCapture: {indices.shape[1]} index and {len(weight_arrays)} weight slots for {slots}"
            )
        weights = np.empty((points, slots), dtype=np.float32)
        for i, values in enumerate(weight_arrays):
            weights[:, i] = _decode_values(values, points, f"boneCapture value[{i}]")[:, 0]
        return self._finish_capture(indices, weights, paths, data.T, where="boneCapture")

    def _unpacked_capture(self) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
        """(indices, weights, paths, region data [regions, 20]) of the unpacked form."""
        index, data = (self.arrays("point", name) for name in _UNPACKED_POINT)
        paths = self.string_arrays("detail", "boneCapture_pCaptPath")
        region_data = self.arrays("detail", "boneCapture_pCaptData")
        missing = [
            name
            for name, value in zip(
                (*_UNPACKED_POINT, *_UNPACKED_DETAIL), (index, data, paths, region_data), strict=True
            )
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

    def _finish_capture(self, indices, weights, paths, region_data, *, where: str) -> Capture:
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
        frame = self.numeric("detail", "pCaptFrame")
        skel_root = self.string("detail", "pCaptSkelRoot")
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

    def set_capture(self, capture: Capture, form: str = "packed") -> None:
        """Write ``capture`` as ``boneCapture`` (``form="packed"``, Houdini 12+'s) or as the Capture
        Attribute Unpack SOP's arrays (``"unpacked"``), with ``pCaptFrame`` and ``pCaptSkelRoot``; the
        other form's attributes are removed."""
        if form not in CAPTURE_FORMS:
            raise UsageError(f"capture_form: {form!r} is not one of {', '.join(CAPTURE_FORMS)}")
        if capture.point_count != self.point_count:
            raise UsageError(f"capture: {capture.point_count} points for a file of {self.point_count}")
        self.remove_attribute("point", "boneCapture")
        for name in _UNPACKED_POINT:
            self.remove_attribute("point", name)
        for name in _UNPACKED_DETAIL:
            self.remove_attribute("detail", name)
        region_data = np.concatenate([capture.rest_inverse.reshape(-1, 16), capture.region_shapes], axis=1)
        if form == "unpacked":
            used = capture.indices >= 0
            # Each point's used pairs, in slot order (unused slots are always after the used ones).
            splits = np.cumsum(used.sum(axis=1))[:-1]
            self.set_arrays("point", "boneCapture_index", np.split(capture.indices[used], splits), storage="int32")
            self.set_arrays("point", "boneCapture_data", np.split(capture.weights[used], splits), storage="fpreal32")
            self.set_string_arrays("detail", "boneCapture_pCaptPath", [capture.paths])
            self.set_arrays("detail", "boneCapture_pCaptData", [region_data], storage="fpreal32", size=20)
        else:
            self._set_bone_capture(capture, region_data.T)
        self.remove_attribute("detail", "pCaptFrame")
        if capture.frame is not None:
            self.set_numeric("detail", "pCaptFrame", np.array([[capture.frame]], dtype=np.float32))
        self.set_string("detail", "pCaptSkelRoot", capture.skel_root)

    def _set_bone_capture(self, capture: Capture, data: np.ndarray) -> None:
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
        self._attribute_list("point").append(Flat([header, body]))

    # --- building from scratch ---
    @classmethod
    def from_mesh(cls, points: np.ndarray, faces: np.ndarray) -> GeometryFile:
        """A new file of triangles: points, a polygon run of closed triangles, no other attribute."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        tree = Flat([
            "fileversion", "18.5.506", "hasindex", False,
            "pointcount", len(points), "vertexcount", faces.size, "primitivecount", len(faces),
            "info", {"software": "warp_skin", "primcount_summary": f"{len(faces):10d} Polygons\n"},
            "topology", Flat(["pointref", Flat(["indices", faces.reshape(-1).astype(np.int32)])]),
            "attributes", Flat(["pointattributes", Flat()]),
            "primitives", Flat([Flat([Flat(["type", "p_r"]), Flat(["s_v", 0, "n_p", len(faces),
                                                                  "r_v", np.array([3, len(faces)], np.int32)])])])
            if len(faces) else Flat(),
        ])  # fmt: skip
        geometry = cls(tree)
        geometry.set_numeric("point", "P", points, type_info="point")
        return geometry


def _copy_structure(value):
    """The tree's lists and dicts copied, its numpy arrays shared: cheap, and safe to edit attribute by
    attribute without touching the original."""
    if isinstance(value, dict):
        return {k: _copy_structure(v) for k, v in value.items()}
    if isinstance(value, list):
        return (
            type(value)(_copy_structure(v) for v in value)
            if isinstance(value, Flat)
            else [_copy_structure(v) for v in value]
        )
    return value


def read_geometry(path) -> GeometryFile:
    """Read a ``.geo``, ``.bgeo`` or ``.bgeo.sc`` file (``.gz`` too) into its tree.

    Raises:
        FileFormatError: the file is missing, truncated or damaged (with the byte offset in binary files).
    """
    path = input_file(path, "Houdini geometry file")
    data = path.read_bytes()
    name = path.name.lower()
    try:
        if name.endswith(".sc"):
            data = _unblosc(data)
        elif name.endswith(".gz"):
            try:
                data = gzip.decompress(data)
            except (OSError, EOFError) as error:
                raise GeometryFormatError(f"not a readable gzip file: {error}") from None
        if data[:1] == bytes([_MAGIC]):
            reader = _BinaryReader(data)
            tree = reader.value()
            if reader.pos != len(data):
                raise GeometryFormatError(f"trailing data at byte {reader.pos}")
        else:
            try:
                tree = _flat_tree(json.loads(data.decode("utf-8")))
            except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
                raise GeometryFormatError(f"neither binary nor ASCII Houdini JSON: {error}") from None
        if not isinstance(tree, list) or len(tree) % 2 or "pointcount" not in tree[0::2]:
            raise GeometryFormatError("not a Houdini geometry file (no pointcount)")
        geometry = GeometryFile(_flat(tree), source=path)
        geometry.point_count  # noqa: B018  (checks the counts once)
        return geometry
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None
    except (ValueError, TypeError, IndexError, KeyError, AttributeError, OverflowError, struct.error) as error:
        raise FileFormatError(f"{path}: damaged Houdini geometry ({type(error).__name__}: {error})") from None


def write_geometry(path, geometry: GeometryFile) -> None:
    """Write the tree as ``.geo`` (ASCII), ``.bgeo`` (binary) or ``.bgeo.sc`` (blosc), ``.gz`` too; atomic."""
    from ..atomic import atomic_write

    path = Path(path)
    name = path.name.lower()
    tree = Flat(geometry.tree)
    # Byte positions of an index would no longer hold: the file is written without one.
    tree.set("hasindex", False)
    tree.remove("index")
    tree.remove("indexposition")
    stem = name[:-3] if name.endswith((".gz", ".sc")) else name
    if stem.endswith(".bgeo"):
        writer = _BinaryWriter()
        writer.value(tree)
        data = writer.bytes()
    elif stem.endswith(".geo"):
        data = json.dumps(_jsonable(tree), separators=(",", ":")).encode("utf-8")
    else:
        raise UsageError(f"{path}: Houdini files are .geo, .bgeo or .bgeo.sc")
    parts = [data]
    if name.endswith(".sc"):
        parts = _blosc(data)
    elif name.endswith(".gz"):
        parts = [gzip.compress(data, compresslevel=6)]
    with atomic_write(path, "wb") as stream:
        for part in parts:
            stream.write(part)


def read_mesh_fields(path) -> dict:
    """A Houdini file as the fields of a :class:`warp_skin.Mesh`: ``P`` (float64), the polygons
    fan-triangulated, normals from point or vertex ``N``, the capture, and the whole tree (``houdini``)."""
    geometry = read_geometry(path)
    try:
        points = geometry.numeric("point", "P")
        if points is None or points.shape[1] != 3:
            raise GeometryFormatError("no point attribute P of 3 floats")
        faces = geometry.triangles()
        normals = normal_points = None
        point_normals = geometry.numeric("point", "N")
        if point_normals is not None:
            normals, normal_points = point_normals.astype(np.float64), np.arange(geometry.point_count)
        else:
            vertex_normals = geometry.numeric("vertex", "N")
            if vertex_normals is not None:
                normals, normal_points = vertex_normals.astype(np.float64), geometry.vertex_points()
        capture = geometry.capture()
        points = finite_array("point attribute P", points, error=GeometryFormatError)
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None
    except WarpSkinError as error:
        raise type(error)(f"{path}: {error}") from None
    except (ValueError, TypeError, IndexError, KeyError, AttributeError, OverflowError) as error:
        # The tree is JSON of any shape: a damaged file can put a string where numbers go, and so on.
        raise FileFormatError(f"{path}: damaged Houdini geometry ({type(error).__name__}: {error})") from None
    return dict(
        points=points.astype(np.float64),
        faces=faces,
        normals=normals,
        normal_points=normal_points,
        capture=capture,
        houdini=geometry,
    )


def write_mesh(
    path,
    geometry: GeometryFile | None,
    faces,
    points,
    *,
    normals=None,
    capture: Capture | None = None,
    own_capture: Capture | None = None,
    velocities=None,
    capture_form: str | None = None,
    attributes: dict | None = None,
    primitive_names: list[str] | None = None,
) -> None:
    """Write a mesh as Houdini geometry: a file read in (``geometry``) whole with only the new values, or a
    new file of ``faces`` (triangles). ``capture`` replaces the capture; ``own_capture`` (the mesh's) is
    written into a new file, or into a read-in one when ``capture_form`` asks for a form; ``attributes``:
    ``{(klass, name): values or None}`` replaced or removed; ``primitive_names``: one string a primitive,
    written as the ``name`` primitive attribute (Houdini's way of telling pieces apart)."""
    points = np.asarray(points, dtype=np.float32)
    new_file = geometry is None
    geometry = GeometryFile.from_mesh(points, faces) if new_file else geometry.copy()
    geometry.set_numeric("point", "P", points)
    if normals is not None and len(normals):
        klass = "point" if len(normals) == len(points) else "vertex"
        if klass == "vertex" and len(normals) != geometry.vertex_count:
            klass = None  # an OBJ's vn list fits neither points nor this file's vertices
        if klass is not None:
            geometry.set_numeric(klass, "N", np.asarray(normals, dtype=np.float32), type_info="normal")
    for (klass, name), values in (attributes or {}).items():
        if values is None:
            geometry.remove_attribute(klass, name)
        else:
            geometry.set_numeric(klass, name, np.asarray(values, dtype=np.float32))
    if velocities is not None:
        geometry.set_numeric("point", "v", np.asarray(velocities, dtype=np.float32), type_info="vector")
    if primitive_names is not None:
        geometry.set_string("primitive", "name", primitive_names)
    chosen = capture if capture is not None else (own_capture if new_file or capture_form is not None else None)
    if chosen is not None:
        geometry.set_capture(chosen, form=capture_form or "packed")
    write_geometry(path, geometry)


def read_capture(path, geometry: GeometryFile | None = None) -> Capture | None:
    """A Houdini file's capture (packed or unpacked) without decoding its primitives; None without one.
    ``geometry``: the file's tree when the caller has read it already (not read again).

    Raises:
        FileFormatError: the file or its capture attributes are damaged (named).
    """
    geometry = read_geometry(path) if geometry is None else geometry
    try:
        return geometry.capture()
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None
    except (ValueError, TypeError, IndexError, KeyError, AttributeError, OverflowError) as error:
        raise FileFormatError(f"{path}: damaged Houdini geometry ({type(error).__name__}: {error})") from None


# --- attributes a deformation changes -------------------------------------------------------------
DEFORMED_TYPES = ("point", "vector", "normal")
"""Type infos of 3-float point/vertex attributes deformed with P, as Houdini's Bone Deform transforms them:
positions (``pprevious``, ``rest`` typed as points) like P, directions (``v``, ``up``) by each point's
blended 3x3, normals by its inverse transpose."""
DROPPED_TYPES = ("quaternion", "matrix", "transform", "hpoint")
"""Type infos of point/vertex attributes that a deformation would leave stale and that warp_skin does not
transform (rotations, frames): removed from deformed files, with a notice, rather than written stale."""


@dataclass(frozen=True)
class AttributeChanges:
    """What deforming a Houdini file does to its point and vertex attributes besides P.

    Attributes:
        deformed: ``(klass, name, kind)`` with kind ``"point"``, ``"vector"`` or ``"normal"``.
        dropped: ``(klass, name)`` of rotation-like attributes removed from deformed files.
    """

    deformed: tuple = ()
    dropped: tuple = ()

    def notice(self, source) -> str | None:
        """One line for the user, or None when nothing but P (and N) changes."""
        parts = []
        if self.deformed:
            parts.append("deformed " + ", ".join(f"{k} {n}" for k, n, _ in self.deformed))
        if self.dropped:
            parts.append("dropped " + ", ".join(f"{k} {n}" for k, n in self.dropped) + " (rotations are not deformed)")
        return f"{source}: {'; '.join(parts)}" if parts else None


def deformable_attributes(geometry: GeometryFile, *, skip=("P", "N")) -> AttributeChanges:
    """The point and vertex attributes of ``geometry`` that deforming its points changes (by type info,
    :data:`DEFORMED_TYPES`) or makes stale (:data:`DROPPED_TYPES`); ``skip`` names those handled apart."""
    deformed, dropped = [], []
    for klass in ("point", "vertex"):
        for name in geometry.attribute_names(klass):
            if name in skip:
                continue
            header, body = geometry.attribute(klass, name)
            info = geometry.type_info(klass, name)
            if header.get("type") != "numeric" or info is None:
                continue
            storage = str(body.get("storage", "fpreal32"))
            if info in DEFORMED_TYPES and body.get("size") == 3 and storage.startswith("fpreal"):
                deformed.append((klass, name, info))
            elif info in DROPPED_TYPES:
                dropped.append((klass, name))
    return AttributeChanges(tuple(deformed), tuple(dropped))


# --- KineFX skeletons -----------------------------------------------------------------------------
def skeleton_geometry(names, xforms, parents=None) -> GeometryFile:
    """A KineFX skeleton: one point per joint (string ``name``, 3x3 ``transform``, ``P``: the joint's world
    transform, row vectors) and, where ``parents`` is given, a two-point polyline from each parent to its
    child, as Houdini's Rig SOPs lay skeletons out.

    Args:
        names: the joints' names, one a joint.
        xforms: shape [joint_count, 4, 4], world transforms (affine, row vectors).
        parents: one parent index a joint (-1: a root), or None for joints with no hierarchy.
    """
    xforms = np.asarray(xforms, dtype=np.float64).reshape(-1, 4, 4)
    names = [str(n) for n in names]
    if len(names) != len(xforms):
        raise UsageError(f"skeleton: {len(names)} names for {len(xforms)} transforms")
    geometry = GeometryFile.from_mesh(xforms[:, 3, :3], np.zeros((0, 3), dtype=np.int64))
    geometry.set_numeric("point", "transform", xforms[:, :3, :3].reshape(-1, 9).astype(np.float32))
    geometry.set_string("point", "name", names)
    if parents is not None:
        parents = np.asarray(parents, dtype=np.int64).reshape(-1)
        if len(parents) != len(names) or np.any(parents >= len(names)) or np.any(parents < -1):
            raise UsageError(f"skeleton: parents {parents.tolist()[:8]} do not index {len(names)} joints")
        children = np.nonzero(parents >= 0)[0]
        bones = np.stack([parents[children], children], axis=1).reshape(-1).astype(np.int32)
        tree = geometry.tree
        tree.set("vertexcount", int(bones.size))
        tree.set("primitivecount", len(children))
        tree.set("topology", Flat(["pointref", Flat(["indices", bones])]))
        run = Flat(
            ["startvertex", 0, "nprimitives", len(children), "nvertices_rle", np.array([2, len(children)], np.int32)]
        )
        tree.set("primitives", Flat([Flat([Flat(["type", "PolygonCurve_run"]), run])]) if len(children) else Flat())
    return geometry


def rest_skeleton(
    geometry: GeometryFile, capture: Capture | None = None
) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """A captured skin's rest skeleton: (names, world transforms [joints, 4, 4], parents or None).

    From the detail arrays a KineFX capture carries (``capt_names``, ``capt_parents``, ``capt_xforms``:
    each joint's rest world matrix, 16 floats row-major) when present; else one joint a region, named as its
    ``pCaptPath`` entry, at the inverse of its ``pCaptData`` matrix, with no hierarchy.
    """
    names = geometry.string_arrays("detail", "capt_names")
    if names is not None:
        names = names[0]
        xforms = geometry.arrays("detail", "capt_xforms")
        parents = geometry.arrays("detail", "capt_parents")
        if xforms is None or xforms[0].size != 16 * len(names):
            raise GeometryFormatError(
                f"detail attribute capt_xforms: needs 16 floats for each of the {len(names)} capt_names"
            )
        parents = None if parents is None else parents[0].reshape(-1).astype(np.int64)
        if parents is not None and (len(parents) != len(names) or parents.max(initial=-1) >= len(names)):
            raise GeometryFormatError(
                f"detail attribute capt_parents: {len(parents)} parents for {len(names)} capt_names"
            )
        return names, xforms[0].reshape(-1, 4, 4).astype(np.float64), parents
    capture = geometry.capture() if capture is None else capture
    if capture is None:
        raise GeometryFormatError("no capture (boneCapture) and no capt_names: nothing to make a rest skeleton of")
    return list(capture.paths), np.linalg.inv(capture.rest_inverse), None


@dataclass(frozen=True)
class Skeleton:
    """A KineFX skeleton: joints with names and world transforms, and their hierarchy.

    Attributes:
        names: one name a joint.
        xforms: shape [joint_count, 4, 4], world transforms, row vectors (``P`` in the last row).
        parents: shape [joint_count], int64, each joint's parent (-1: a root), or None without hierarchy.
    """

    names: list
    xforms: np.ndarray
    parents: np.ndarray | None = None


def load_skeleton(path) -> Skeleton:
    """A skeleton file's joints (points with ``name``, 3x3 ``transform``, ``P``; parents from its
    two-point polylines); or, for a captured skin, its rest skeleton (see :func:`rest_skeleton`).

    Raises:
        FileFormatError: the file is damaged, or is neither a skeleton nor a captured skin.
    """
    geometry = read_geometry(path)
    try:
        if geometry.capture_form() is not None:
            return Skeleton(*rest_skeleton(geometry))
        names = geometry.string("point", "name")
        rotation = geometry.numeric("point", "transform")
        positions = geometry.numeric("point", "P")
        if names is None or rotation is None or positions is None or rotation.shape[1] != 9:
            raise GeometryFormatError("not a KineFX skeleton (needs point attributes name, transform (3x3) and P)")
        xforms = np.zeros((len(names), 4, 4))
        xforms[:, :3, :3] = rotation.reshape(-1, 3, 3)
        xforms[:, 3, :3], xforms[:, 3, 3] = positions, 1.0
        starts, counts = geometry.polygons(closed_only=False)
        parents = None
        if counts.size:
            if np.any(counts != 2):
                raise GeometryFormatError("a skeleton's primitives are two-point polylines, parent to child")
            vertex_points = geometry.vertex_points()
            parents = np.full(len(names), -1, dtype=np.int64)
            parents[vertex_points[starts + 1]] = vertex_points[starts]
        return Skeleton(list(names), xforms, parents)
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None


def save_skeleton(path, skeleton: Skeleton) -> None:
    """Write a KineFX skeleton (see :func:`skeleton_geometry`) as ``.geo``, ``.bgeo`` or ``.bgeo.sc``."""
    write_geometry(path, skeleton_geometry(skeleton.names, skeleton.xforms, skeleton.parents))


def _joint_of_region(entry: str, joints: dict) -> int | None:
    """The joint (index in ``joints``, name -> index) a region's ``pCaptPath`` entry names: the entry
    itself, its SOP path, or the path's last component without a ``cregion`` suffix
    (``"arm/upper/cregion 0"`` -> ``upper``); None when none matches."""
    candidates = [entry, entry.split(" ")[0]]
    sop = entry.split(" ")[0].rstrip("/")
    parts = [p for p in sop.split("/") if p]
    if parts and parts[-1].startswith("cregion"):
        parts = parts[:-1]
    if parts:
        candidates.append(parts[-1])
    return next((joints[c] for c in candidates if c in joints), None)


def capture_hierarchy(geometry: GeometryFile, capture: Capture) -> np.ndarray | None:
    """shape [region_count], int64: each capture region's parent region (-1: a root), from the detail
    arrays a KineFX capture carries (``capt_names``, ``capt_parents``), regions matched to joints by name
    as :func:`load_skeleton_pose` matches them; None for a capture without them.

    Raises:
        GeometryFormatError: ``capt_parents`` not one index a ``capt_names`` entry, or a cycle.
    """
    names = geometry.string_arrays("detail", "capt_names")
    parents = geometry.arrays("detail", "capt_parents")
    if names is None or parents is None:
        return None
    names, parents = names[0], parents[0].reshape(-1).astype(np.int64)
    if len(parents) != len(names):
        raise GeometryFormatError(f"detail attribute capt_parents: {len(parents)} parents for {len(names)} capt_names")
    joints = {name: i for i, name in enumerate(names)}
    region_joints = [_joint_of_region(entry, joints) for entry in capture.paths]
    try:
        return region_parents([-1 if j is None else j for j in region_joints], parents)
    except CaptureError as error:
        raise GeometryFormatError(f"detail attribute capt_parents: {error}") from None


def load_skeleton_pose(path, capture: Capture) -> np.ndarray:
    """Region world transforms from a KineFX skeleton file: one point per joint (``name``, ``transform``
    3x3, ``P``), joints matched to ``pCaptPath`` entries by name.

    A region matches the joint named as its ``pCaptPath`` entry, or as the entry's last path component
    without a ``cregion`` suffix (``"arm/upper/cregion 0"`` -> ``upper``).

    Returns:
        shape [region_count, 4, 4], row vectors.

    Raises:
        RigError: regions with no joint (named), or a skeleton without the attributes.
    """
    geometry = read_geometry(path)
    try:
        names = geometry.string("point", "name")
        rotation = geometry.numeric("point", "transform")
        positions = geometry.numeric("point", "P")
    except MissingPackageError:  # an extra that is not installed, never damage
        raise
    except GeometryFormatError as error:
        raise GeometryFormatError(f"{path}: {error}") from None
    if names is None or rotation is None or positions is None or rotation.shape[1] != 9:
        raise RigError(f"{path}: not a KineFX skeleton (needs point attributes name, transform (3x3) and P)")
    joints = {name: i for i, name in enumerate(names)}
    xforms, missing = np.zeros((capture.region_count, 4, 4)), []
    for region, entry in enumerate(capture.paths):
        joint = _joint_of_region(entry, joints)
        if joint is None:
            missing.append(entry)
            continue
        xforms[region, :3, :3] = rotation[joint].reshape(3, 3)
        xforms[region, 3, :3] = positions[joint]
        xforms[region, 3, 3] = 1.0
    if missing:
        shown = ", ".join(repr(m) for m in missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise RigError(f"{path}: no joint for region {shown}")
    return xforms
