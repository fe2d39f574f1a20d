"""Houdini's binary JSON (``.bgeo``, UT_JSON's encoding) read and written, and the key/value lists
(:class:`Flat`) Houdini writes its ordered maps as."""

from __future__ import annotations

import struct

import numpy as np

from ...errors import (
    GeometryFormatError,
    UsageError,
)

_MAGIC = 0x7F
_BINARY_MAGIC = b"NSJb"

# Binary JSON token ids (UT_JSON).
_NULL, _MAP, _MAP_END, _ARRAY, _ARRAY_END = 0x00, 0x7B, 0x7D, 0x5B, 0x5D
_BOOL, _FALSE, _TRUE, _STRING, _TOKENDEF, _TOKENREF, _TOKENUNDEF, _UNIFORM = (
    0x10, 0x30, 0x31, 0x27, 0x2B, 0x26, 0x2D, 0x40,
)  # fmt: skip
_NUMBERS = {0x11: "<i1", 0x12: "<i2", 0x13: "<i4", 0x14: "<i8", 0x18: "<f2", 0x19: "<f4", 0x1A: "<f8",
            0x21: "<u1", 0x22: "<u2"}  # fmt: skip
_NUMBER_IDS = {np.dtype(v): k for k, v in _NUMBERS.items()}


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
