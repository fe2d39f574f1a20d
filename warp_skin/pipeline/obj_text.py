"""The OBJ frames' numbers in compiled code: CPU kernels that write ``v`` and ``vn`` records byte for byte
as C's ``printf("%.9g")`` (and so Python's ``%``) writes them, handed to the OBJ writer as an
:class:`~warp_skin.io.mesh.ObjRecords` by :func:`prepare` (the I/O layer holds no kernels). The
kernels beside the function that launches them.

Each number is scaled in float64 to nine significant digits and rounded half to even (``wp.rint``), as
printf rounds the exact binary value. For a float32 value between 1e-4 and 1e9 the scaling (by 10^k,
0 <= k <= 12) is exact, so the digits are printf's. Elsewhere, and for float64 values, the scaled value
carries a rounding error of a few float64 ulps; where it lies that close to a rounding boundary (one
number in about 10^5), the kernel leaves the record to Python's ``%`` (the same C formatting), so the
text is printf's for every value. Non-finite values go to Python too.

Threads: a Warp module loaded, or a kernel's argument structs built, on two threads at once is a race
(:mod:`warp_skin.device.launching`). :func:`prepare` loads these kernels and runs them once on the main
thread (``write_frames`` and a chunk's writer call it before any frame is written); before that,
:func:`format_records` declines (None) and the writer formats in Python: the same bytes either way.
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

from .. import _runtime
from ..io.mesh import ObjRecords

__all__ = [
    "face_records_kernel",
    "format_faces",
    "format_records",
    "gather_records_kernel",
    "prepare",
    "prepared",
    "records_kernel",
]

SLOT = 64
"""Bytes a record may take in the kernel's scratch text: ``"vn "`` and three numbers of at most 16 bytes
(``-1.23456789e-308``), two spaces and a newline take 54. :func:`format_records` declines a prefix and
column count that could pass it (the kernels do not check bounds)."""

FACE_SLOT = 80
"""Bytes a face record may take: ``"f"``, three corners of at most `` 9999999999//9999999999`` and a
newline take 71 (point numbers below 10^10)."""

_POWERS = [float(10**k) for k in range(23)]  # every 10^k, k <= 22, is exact in float64

MIN_ROWS_PER_CHUNK = 8192
"""Below this many rows a chunk is not worth a thread."""

_ready = False
_ready_lock = threading.Lock()
_powers = None  # _POWERS as a Warp CPU array, made by prepare()
_executor: ThreadPoolExecutor | None = None
_executor_lock = threading.Lock()


@wp.func
def scaled_by_power_of_ten(value: wp.float64, exponent: int, powers: wp.array(dtype=wp.float64)):
    """``value * 10^exponent`` in float64 (exact for a float32 value and 0 <= exponent <= 12)."""
    result = value
    k = exponent
    while k > 22:
        result = result * powers[22]
        k -= 22
    while k < -22:
        result = result / powers[22]
        k += 22
    return wp.where(k >= 0, result * powers[wp.max(k, 0)], result / powers[wp.max(-k, 0)])


@wp.func
def tenth(number: wp.uint64):
    """``number // 10`` for ``number < 2^32``, by a multiply and a shift (no division)."""
    return (number * wp.uint64(3435973837)) >> wp.uint64(35)


@wp.func
def write_g9(value: wp.float64, powers: wp.array(dtype=wp.float64), text: wp.array(dtype=wp.uint8), at: int):
    """Write ``value`` as ``%.9g`` at ``text[at]``; the position after it, or -1 where Python must."""
    if value == wp.float64(0.0):
        if wp.float64(1.0) / value < wp.float64(0.0):  # -0.0: printf keeps the sign
            text[at] = wp.uint8(45)
            at += 1
        text[at] = wp.uint8(48)
        return at + 1
    magnitude = wp.abs(value)
    if not wp.isfinite(value):
        return -1
    exponent = int(wp.floor(wp.log10(magnitude)))
    scaled = scaled_by_power_of_ten(magnitude, 8 - exponent, powers)
    digits = wp.rint(scaled)
    # log10 may miss by one near a power of ten, and rounding may carry to ten digits: printf takes the
    # exponent of the rounded value.
    if digits >= wp.float64(1.0e9):
        exponent += 1
        scaled = scaled_by_power_of_ten(magnitude, 8 - exponent, powers)
        digits = wp.rint(scaled)
    elif digits < wp.float64(1.0e8):
        exponent -= 1
        scaled = scaled_by_power_of_ten(magnitude, 8 - exponent, powers)
        digits = wp.rint(scaled)
    if digits >= wp.float64(1.0e9) or digits < wp.float64(1.0e8):
        return -1
    exact = exponent >= -4 and exponent <= 8 and wp.float64(wp.float32(value)) == value
    if not exact:
        if wp.abs(scaled - wp.floor(scaled) - wp.float64(0.5)) < wp.float64(4.0e-6):
            return -1  # too near a rounding boundary for an inexact scaling to decide
    number = wp.uint64(digits)
    significant = wp.int32(9)  # a dynamic variable: the loop below changes it
    shorter = tenth(number)
    while shorter * wp.uint64(10) == number:  # trailing zeros go
        number = shorter
        shorter = tenth(number)
        significant -= 1
    if value < wp.float64(0.0):
        text[at] = wp.uint8(45)
        at += 1
    fixed = exponent >= -4 and exponent < 9
    if fixed and exponent < 0:  # 0.000ddd
        text[at] = wp.uint8(48)
        text[at + 1] = wp.uint8(46)
        at += 2
        for _ in range(-exponent - 1):
            text[at] = wp.uint8(48)
            at += 1
    # The significant digits, last first, each where it goes; a point after the integer digits.
    point_after = wp.where(fixed, wp.where(exponent >= 0, exponent, 100), 0)
    length = significant + wp.where(significant - 1 > point_after, 1, 0)
    if fixed and exponent >= 0 and exponent + 1 > significant:
        length = exponent + 1  # integer digits past the significant ones are zeros
        for j in range(significant, exponent + 1):
            text[at + j] = wp.uint8(48)
    for step in range(significant):
        j = significant - 1 - step
        position = at + j + wp.where(j > point_after, 1, 0)
        shorter = tenth(number)
        text[position] = wp.uint8(wp.uint64(48) + number - shorter * wp.uint64(10))
        number = shorter
    if significant - 1 > point_after:
        text[at + point_after + 1] = wp.uint8(46)
    at += length
    if not fixed:
        text[at] = wp.uint8(101)
        text[at + 1] = wp.uint8(wp.where(exponent < 0, 45, 43))
        at += 2
        shown = wp.abs(exponent)
        if shown >= 100:
            text[at] = wp.uint8(48 + shown // 100)
            at += 1
        text[at] = wp.uint8(48 + (shown // 10) % 10)
        text[at + 1] = wp.uint8(48 + shown % 10)
        at += 2
    return at


@wp.kernel(enable_backward=False)
def records_kernel(
    values: wp.array2d(dtype=wp.float64),
    prefix: wp.array(dtype=wp.uint8),
    powers: wp.array(dtype=wp.float64),
    # outputs
    text: wp.array(dtype=wp.uint8),
    lengths: wp.array(dtype=wp.int32),
):
    """Write row r as ``prefix`` then its values, space-separated, and a newline, in slot r of ``text``."""
    row = wp.tid()
    start = row * SLOT
    at = start
    for i in range(prefix.shape[0]):
        text[at] = prefix[i]
        at += 1
    for column in range(values.shape[1]):
        if column > 0:
            text[at] = wp.uint8(32)
            at += 1
        at = write_g9(values[row, column], powers, text, at)
        if at < 0:
            lengths[row] = -1
            return
    text[at] = wp.uint8(10)
    lengths[row] = at + 1 - start


@wp.func
def write_count(value: wp.int64, text: wp.array(dtype=wp.uint8), at: int):
    """Write a positive integer's decimal digits at ``text[at]``; the position after them."""
    digits = wp.int32(1)  # a dynamic variable: the loop below changes it
    rest = value // wp.int64(10)
    while rest > wp.int64(0):
        rest = rest // wp.int64(10)
        digits += 1
    rest = value
    for step in range(digits):
        text[at + digits - 1 - step] = wp.uint8(wp.int64(48) + rest % wp.int64(10))
        rest = rest // wp.int64(10)
    return at + digits


@wp.kernel(enable_backward=False)
def face_records_kernel(
    corners: wp.array2d(dtype=wp.int64),
    with_normals: int,
    # outputs
    text: wp.array(dtype=wp.uint8),
    lengths: wp.array(dtype=wp.int32),
):
    """Write face r as ``f a b c`` (``f a//a b//b c//c`` with per-point normals) and a newline, in slot r
    of ``text`` (FACE_SLOT bytes a slot); ``corners`` are the 1-based point numbers."""
    row = wp.tid()
    start = row * FACE_SLOT
    text[start] = wp.uint8(102)
    at = start + 1
    for corner in range(corners.shape[1]):
        text[at] = wp.uint8(32)
        at = write_count(corners[row, corner], text, at + 1)
        if with_normals != 0:
            text[at] = wp.uint8(47)
            text[at + 1] = wp.uint8(47)
            at = write_count(corners[row, corner], text, at + 2)
    text[at] = wp.uint8(10)
    lengths[row] = at + 1 - start


@wp.kernel(enable_backward=False)
def gather_records_kernel(
    text: wp.array(dtype=wp.uint8),
    lengths: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int64),
    slot: int,
    # outputs
    out: wp.array(dtype=wp.uint8),
):
    """Copy each record from its slot of ``text`` to its offset in ``out``: the records back to back."""
    row = wp.tid()
    source = row * slot
    target = offsets[row]
    for i in range(lengths[row]):
        out[target + wp.int64(i)] = text[source + i]


def prepared() -> bool:
    """Whether the kernels are loaded and have run once (any thread may then use them)."""
    return _ready


def prepare() -> ObjRecords | None:
    """Load the kernels (the CPU variant that runs, one thread a block) and run them once, so that their
    argument structs are built here: the OBJ writer's formatters (``save_mesh(..., obj_records=...)``).
    On the main thread only, before threads that write start; elsewhere None (format in Python)."""
    global _ready, _powers
    if threading.current_thread() is not threading.main_thread():
        return None  # a worker's thread (a Dask task): its writes format in Python
    _runtime.init_warp()
    with _ready_lock:
        if not _ready:
            for kernel in (records_kernel, face_records_kernel, gather_records_kernel):
                wp.load_module(kernel.module, device="cpu", block_dim=1)
            _powers = wp.array(np.array(_POWERS), dtype=wp.float64, device="cpu")
            _format_numbers(np.zeros((1, 3)), b"v ", threads=1)
            _format_faces(np.ones((1, 3), dtype=np.int64), True, threads=1)
            _ready = True
    return ObjRecords(numbers=format_records, faces=format_faces)


def format_records(prefix: str, values: np.ndarray, threads: int | None = None) -> np.ndarray | None:
    """``prefix`` and each row's values as ``%.9g``, space-separated, newline-terminated, back to back:
    shape [byte_count], uint8. None before :func:`prepare` has run (see the module docstring): the caller
    then formats in Python.

    Args:
        prefix: the record's start, e.g. ``"v "``.
        values: shape [row_count, columns]: ``len(prefix) + 17 * columns`` at most 64 (three columns
            after ``"vn "``), else None.
        threads: chunks of rows formatted at once (default: the CPU count); each launch runs on one thread.
    """
    values = np.ascontiguousarray(values, dtype=np.float64)
    columns = values.shape[1] if values.ndim == 2 else 0
    if not _ready or columns == 0 or len(prefix) + 17 * columns > SLOT:
        return None  # a record that might not fit its slot: Python's % writes it
    return _format_numbers(values, prefix.encode("ascii"), threads)


def format_faces(corners: np.ndarray, with_normals: bool, threads: int | None = None) -> np.ndarray | None:
    """OBJ ``f`` records of triangles, as ``"f %d %d %d"`` (``"f %d//%d ..."`` with per-point normals)
    writes them, newline-terminated, back to back: shape [byte_count], uint8; None before :func:`prepare`
    or for a corner outside 1 .. 10^10 - 1 (the caller then formats in Python).

    Args:
        corners: shape [face_count, 3], the 1-based point numbers (1 .. 10^10 - 1).
        with_normals: write each corner as ``a//a`` (its point's normal).
        threads: as for :func:`format_records`.
    """
    corners = np.ascontiguousarray(corners, dtype=np.int64)
    if not _ready or corners.ndim != 2 or corners.shape[1] > 3:  # a record past its slot: Python writes it
        return None
    if corners.size and (corners.min() < 1 or corners.max() >= 10**10):
        return None
    return _format_faces(corners, with_normals, threads)


def _pool() -> ThreadPoolExecutor:
    global _executor
    with _executor_lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(max(1, (os.cpu_count() or 1) - 1), thread_name_prefix="warp_skin_text")
        return _executor


def _launch_in_chunks(kernel, rows: int, arrays_for, threads: int) -> None:
    """``kernel`` over ``rows`` rows in up to ``threads`` chunks: each chunk's launch recorded here (the
    module loaded and its argument structs built by :func:`prepare`), the chunks run concurrently, this
    thread running the first."""
    chunks = max(1, min(threads, rows // MIN_ROWS_PER_CHUNK))
    bounds = np.linspace(0, rows, chunks + 1).astype(int)
    commands = [
        wp.launch(kernel, dim=int(b - a), inputs=arrays_for(int(a), int(b)), device="cpu", record_cmd=True, block_dim=1)
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    futures = [_pool().submit(command.launch) for command in commands[1:]]
    commands[0].launch()
    for future in futures:
        future.result()


def _host_array(array: np.ndarray, dtype) -> "wp.array":
    """A Warp CPU array over ``array``'s memory (no copy)."""
    return wp.array(array, dtype=dtype, device="cpu", copy=False)


def _packed(rows: int, slot: int, threads: int | None, kernel, arrays_for, redo) -> np.ndarray:
    """Records made by ``kernel`` in slots of ``slot`` bytes (its inputs for a chunk of rows
    ``arrays_for(first, last)``, then the chunk's text and lengths), the rows it leaves at length -1 made
    by ``redo(row) -> bytes``, then packed back to back by :func:`gather_records_kernel`."""
    if rows == 0:
        return np.empty(0, dtype=np.uint8)
    threads = threads or os.cpu_count() or 1
    text = np.empty((rows, slot), dtype=np.uint8)
    lengths = np.empty(rows, dtype=np.int32)

    def record_arrays(first: int, last: int) -> list:
        views = [_host_array(text[first:last].reshape(-1), wp.uint8), _host_array(lengths[first:last], wp.int32)]
        return [*arrays_for(first, last), *views]

    _launch_in_chunks(kernel, rows, record_arrays, threads)
    for row in np.flatnonzero(lengths < 0):
        record = redo(row)
        text[row, : len(record)] = np.frombuffer(record, dtype=np.uint8)
        lengths[row] = len(record)
    offsets = np.zeros(rows, dtype=np.int64)
    np.cumsum(lengths[:-1], out=offsets[1:])
    out = np.empty(int(offsets[-1] + lengths[-1]), dtype=np.uint8)
    slots, lengths_array, out_array = (
        _host_array(text.reshape(-1), wp.uint8),
        _host_array(lengths, wp.int32),
        _host_array(out, wp.uint8),
    )

    def gather_arrays(first: int, last: int) -> list:
        # Each chunk reads its own rows' slots and writes where its rows' offsets say (disjoint ranges).
        offsets_view = _host_array(offsets[first:last], wp.int64)
        return [slots[first * slot : last * slot], lengths_array[first:last], offsets_view, slot, out_array]

    _launch_in_chunks(gather_records_kernel, rows, gather_arrays, threads)
    return out


def _format_numbers(values: np.ndarray, prefix: bytes, threads: int | None) -> np.ndarray:
    prefix_array = wp.array(np.frombuffer(prefix, dtype=np.uint8), dtype=wp.uint8, device="cpu")
    template = prefix.decode("ascii") + " ".join(["%.9g"] * values.shape[1]) + "\n"

    def arrays_for(first: int, last: int) -> list:
        return [_host_array(values[first:last], wp.float64), prefix_array, _powers]

    def redo(row: int) -> bytes:  # near a rounding boundary, or not finite: Python's printf
        return (template % tuple(values[row])).encode("ascii")

    return _packed(values.shape[0], SLOT, threads, records_kernel, arrays_for, redo)


def _format_faces(corners: np.ndarray, with_normals: bool, threads: int | None) -> np.ndarray:
    flag = 1 if with_normals else 0

    def arrays_for(first: int, last: int) -> list:
        return [_host_array(corners[first:last], wp.int64), flag]

    def redo(row: int) -> bytes:  # never: every face fits its slot
        raise AssertionError(f"face {row} was not written")

    return _packed(corners.shape[0], FACE_SLOT, threads, face_records_kernel, arrays_for, redo)
