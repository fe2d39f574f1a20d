"""Binary PLY triangle meshes read with numpy: the layout that trimesh, Blender, MeshLab and warp_skin write
(a ``vertex`` element of scalar properties, then an optional ``face`` element whose one list is its
``vertex_indices`` with three indices a face), viewed in place as two structured arrays.

Every other PLY (ASCII, polygons of other sizes, lists among the vertex properties, further elements, a
length that does not match the header) is for trimesh's reader, which :func:`read_binary_triangles` says
by returning None: the file's meaning is then trimesh's, as before, and so are its refusals.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["PlyTriangles", "read_binary_triangles"]

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}  # PLY property type -> numpy type (the names of Turk's spec and their sized aliases)
_INDEX_NAMES = ("vertex_indices", "vertex_index")  # the face list's names trimesh reads
_BIG_ENDIAN = ["binary_big_endian", "1.0"]
_HEADER_LIMIT = 1 << 16  # bytes searched for end_header


@dataclass
class PlyTriangles:
    """A binary PLY's vertex element and its triangles.

    Attributes:
        vertex: shape [vertex_count], a structured array with a field a vertex property (file order and
            types), a view of the file's bytes.
        faces: shape [face_count, 3], int64, the faces' vertex indices as the file lists them (unchecked).
    """

    vertex: np.ndarray
    faces: np.ndarray


def read_binary_triangles(path: Path) -> PlyTriangles | None:
    """The vertex element and triangles of a binary PLY of the layout above, or None for any other file.

    Args:
        path: the PLY file.

    Returns:
        The file's :class:`PlyTriangles`; None when it is not a binary PLY of that layout, so that another
        reader judges it.
    """
    with open(path, "rb") as stream:
        head = stream.read(_HEADER_LIMIT)
        layout = _layout(head)
        if layout is None:  # judged by the header alone: a file for trimesh is not read twice
            return None
        stream.seek(0)
        data = stream.read()
    start, endian, elements = layout
    vertex_type = np.dtype([(name, endian + kind) for name, kind in elements[0][2]])
    vertex_count = elements[0][1]
    face_count, face_type = 0, None
    if len(elements) == 2:
        face_count = elements[1][1]
        face_type = np.dtype(_face_fields(elements[1][2], endian))
    face_bytes = face_count * (face_type.itemsize if face_type is not None else 0)
    if len(data) - start != vertex_count * vertex_type.itemsize + face_bytes:
        return None
    vertex = np.frombuffer(data, vertex_type, vertex_count, start)
    if face_type is None or face_count == 0:
        return PlyTriangles(vertex=vertex, faces=np.zeros((0, 3), np.int64))
    block = np.frombuffer(data, face_type, face_count, start + vertex_count * vertex_type.itemsize)
    if not (block["count"] == 3).all():
        return None
    return PlyTriangles(vertex=vertex, faces=block["indices"].astype(np.int64))


def _face_fields(properties: list, endian: str) -> list:
    """A face element's structured fields: its list as ``count`` and ``indices`` (three of them), its
    scalars by name."""
    fields = []
    for name, kind in properties:
        if isinstance(kind, tuple):
            fields += [("count", endian + kind[0]), ("indices", endian + kind[1], (3,))]
        else:
            fields.append((f"face_{name}", endian + kind))
    return fields


def _layout(data: bytes) -> tuple[int, str, list] | None:
    """(the data's first byte, '<' or '>', [(element, count, [(property, type or (count, index type))])])
    of a binary PLY whose elements are a vertex element of scalars and at most a face element with one
    index list; None for any other header."""
    end = data.find(b"end_header", 0, _HEADER_LIMIT)
    if not data.startswith(b"ply") or end < 0:
        return None
    after = end + len(b"end_header")
    if data[after : after + 2] == b"\r\n":
        start = after + 2
    elif data[after : after + 1] == b"\n":
        start = after + 1
    else:
        return None
    try:
        lines = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        return None
    if lines[0].strip() != "ply" or len(lines) < 2:
        return None
    encoding = lines[1].split()
    if encoding[:1] != ["format"] or encoding[1:] not in (["binary_little_endian", "1.0"], _BIG_ENDIAN):
        return None
    endian = "<" if encoding[1] == "binary_little_endian" else ">"
    elements: list = []
    for line in lines[2:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _TYPES:
            elements[-1][2].append((words[2], _TYPES[words[1]]))
        elif words[0] == "property" and elements and len(words) == 5 and words[1] == "list":
            if words[2] not in _TYPES or words[3] not in _TYPES or "f" in (_TYPES[words[2]][0], _TYPES[words[3]][0]):
                return None
            elements[-1][2].append((words[4], (_TYPES[words[2]], _TYPES[words[3]])))
        else:
            return None
    return (start, endian, elements) if _readable(elements) else None


def _readable(elements: list) -> bool:
    """Whether the elements are a vertex element of unique scalar properties with x, y and z, then at most
    a face element whose one list is named as trimesh reads it."""
    if not elements or elements[0][0] != "vertex" or elements[0][1] == 0 or len(elements) > 2:
        return False
    names = [name for name, _ in elements[0][2]]
    if any(isinstance(kind, tuple) for _, kind in elements[0][2]) or len(set(names)) != len(names):
        return False
    if not {"x", "y", "z"} <= set(names):
        return False
    if len(elements) == 1:
        return True
    face_name, _, properties = elements[1]
    lists = [name for name, kind in properties if isinstance(kind, tuple)]
    scalars = [name for name, kind in properties if not isinstance(kind, tuple)]
    return face_name == "face" and len(lists) == 1 and lists[0] in _INDEX_NAMES and len(set(scalars)) == len(scalars)
