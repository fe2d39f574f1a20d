"""A Houdini geometry file's JSON tree (:class:`GeometryFile`) and its accessors, read and written
whole: ``.geo`` (ASCII JSON), ``.bgeo`` (binary JSON), ``.bgeo.sc`` (blosc), ``.gz``."""

from __future__ import annotations

import gzip
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...atomic import input_file
from ...errors import (
    FileFormatError,
    GeometryFormatError,
    MissingPackageError,
    UsageError,
)
from ...model.capture import Capture
from .attributes import _POLYGON_RUNS, _STORAGE, _array_layout, _decode_values, _paged, _polygon_run
from .bjson import _MAGIC, Flat, _BinaryReader, _BinaryWriter, _flat, _flat_tree, _is_map, _jsonable
from .capture import capture_form, read_geometry_capture, set_geometry_capture
from .container import _blosc, _unblosc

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
        """The class's attributes as ``(header, body)`` pairs, each entry checked to be both."""
        attributes = self.tree.get("attributes")
        if attributes is None:
            return []
        pairs = []
        for i, entry in enumerate(_flat(attributes).get(_CLASSES[klass]) or []):
            if not isinstance(entry, list) or len(entry) != 2:
                raise GeometryFormatError(f"{klass} attribute {i}: not a header and a body")
            pairs.append((entry[0], entry[1]))
        return pairs

    def attribute(self, klass: str, name: str):
        """The ``(header, body)`` of an attribute, or None."""
        for header, body in self._attributes(klass):
            header = _flat(header)
            if header.get("name") == name:
                return header, _flat(body)
        return None

    def attribute_names(self, klass: str) -> list[str]:
        return [_flat(header).get("name") for header, _ in self._attributes(klass)]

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
        self._attributes(klass)  # every entry checked to be a header and a body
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

    # --- capture (:mod:`warp_skin.io.houdini.capture`) ---
    def capture_form(self) -> str | None:
        """``"packed"`` (``boneCapture``), ``"unpacked"`` (Capture Attribute Unpack's arrays) or None."""
        return capture_form(self)

    def capture(self) -> Capture | None:
        """The capture, packed or unpacked, with ``pCaptFrame``, ``pCaptSkelRoot``; None without one."""
        return read_geometry_capture(self)

    def set_capture(self, capture: Capture, form: str = "packed") -> None:
        """Write ``capture`` packed (``boneCapture``) or unpacked; the other form's attributes removed."""
        set_geometry_capture(self, capture, form)

    # --- building from scratch ---
    @classmethod
    def from_mesh(cls, points: np.ndarray, faces: np.ndarray) -> GeometryFile:
        """A new file of triangles: points, a polygon run of closed triangles, no other attribute."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        faces = np.asarray(faces).reshape(-1, 3)
        corners = faces.reshape(-1) if faces.dtype == np.int32 else faces.reshape(-1).astype(np.int32)
        tree = Flat([
            "fileversion", "18.5.506", "hasindex", False,
            "pointcount", len(points), "vertexcount", faces.size, "primitivecount", len(faces),
            "info", {"software": "warp_skin", "primcount_summary": f"{len(faces):10d} Polygons\n"},
            "topology", Flat(["pointref", Flat(["indices", corners])]),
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
    from ...atomic import atomic_write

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
        parts = writer.parts  # the binary JSON's pieces, joined once below only where a codec needs one block
    elif stem.endswith(".geo"):
        parts = [json.dumps(_jsonable(tree), separators=(",", ":")).encode("utf-8")]
    else:
        raise UsageError(f"{path}: Houdini files are .geo, .bgeo or .bgeo.sc")
    if name.endswith(".sc"):
        parts = _blosc(parts)
    elif name.endswith(".gz"):
        parts = [gzip.compress(b"".join(parts), compresslevel=6)]
    with atomic_write(path, "wb") as stream:
        for part in parts:
            stream.write(part)
