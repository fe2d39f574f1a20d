"""The ``.sc`` container: binary JSON in blosc1 chunks, as Houdini lays them out (see the package's
docstring for the layout)."""

from __future__ import annotations

import os
import struct
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ...errors import (
    GeometryFormatError,
    require,
)

_SC_MAGIC, _SC_TAIL = b"scf1", b"1fcs"
_SC_CHUNK = 1 << 20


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
"""Per thread: the raw 1 MiB chunks of the last ``.sc`` written and their compressed bytes (``value``),
and the two raw buffers the thread's files are joined into in turn (``buffers``)."""


def _joined(parts: list) -> memoryview:
    """The parts (bytes-like) one after another in this thread's raw buffer that the last file's chunks do
    not view (two buffers taken in turn, kept at their size: a large fresh buffer a file costs its page
    faults, more than the copy)."""
    views = [memoryview(part).cast("B") for part in parts]
    total = sum(len(view) for view in views)
    buffers = getattr(_LAST_CHUNKS, "buffers", None) or [np.empty(0, np.uint8), np.empty(0, np.uint8)]
    if len(buffers[0]) != total:
        buffers[0] = np.empty(total, np.uint8)
    raw, offset = buffers[0], 0
    for view in views:
        raw[offset : offset + len(view)] = np.frombuffer(view, np.uint8)
        offset += len(view)
    _LAST_CHUNKS.buffers = [buffers[1], buffers[0]]  # the next file's join goes into the other
    return raw.data


def _blosc(parts: list) -> list:
    """``parts`` (bytes-like, one after another: the binary JSON) in a ``.sc`` container laid out as Houdini
    writes it (see :func:`_sc_chunks`): 1 MiB chunks, blosc1 LZ4 with byte shuffle (typesize 4, one block
    a chunk, as in Houdini's files), compressed on all cores; the container's parts, in file order.

    A chunk whose bytes are those of the same chunk in the last file this thread wrote (a sequence's
    topology and unchanged attributes: only P's and N's pages change) takes that chunk's compressed bytes
    again: a comparison of 8-byte words in place of a compression (several times the cost).
    The compressor is deterministic, so the file is the same either way."""
    blosc = _blosc_module()
    last_pieces, last_chunks = getattr(_LAST_CHUNKS, "value", ((), ()))
    _LAST_CHUNKS.value = ((), ())  # none until this file's chunks are made (a failure below leaves none)
    view = _joined(parts)  # into the buffer the last file's pieces do not view
    pieces = [view[i : i + _SC_CHUNK] for i in range(0, max(len(view), 1), _SC_CHUNK)] or [view]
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
