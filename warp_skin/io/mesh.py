"""Meshes in and out, with the file's points kept: same count, same order.

PLY goes through trimesh (``process=False`` keeps its vertex list as is). OBJ is the exception: trimesh
either splits a vertex at every UV or normal seam (more points than ``v`` lines) or, with
``maintain_order``, keeps the ``v`` lines and loses the seams' UVs. A capture is made for the ``v`` lines,
so warp_skin reads an OBJ's ``v``/``vt``/``vn``/``f`` records itself and rewrites the same file structure
on save, with only the ``v`` (and ``vn``) coordinates changed: faces, UVs, groups and materials are kept
line for line. ``Mesh.to_trimesh()`` gives a trimesh object for anything else.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_write, input_file
from ..errors import FileFormatError, UsageError
from ..formats import HOUDINI_SUFFIXES, MESH_SUFFIXES, has_suffix, suffix_of
from ..model.checks import finite_array

__all__ = ["FAST_RECORDS_FROM", "Mesh", "ObjRecords", "load_mesh", "mesh_suffix_ok", "save_mesh"]


def mesh_suffix_ok(path) -> bool:
    """Whether ``path`` names a mesh format warp_skin reads and writes (OBJ, PLY, Houdini geometry)."""
    return has_suffix(path, MESH_SUFFIXES)


_PLY_POSITION = ("x", "y", "z")
_PLY_NORMAL = ("nx", "ny", "nz")
_PLY_COLOR = ("red", "green", "blue", "alpha")


@dataclass(eq=False)
class Mesh:
    """A polygon mesh as its file holds it.

    Attributes:
        points: shape [point_count, 3], float64, in file order (an OBJ's ``v`` lines, a PLY's vertices).
        faces: shape [triangle_count, 3], int64: the polygons fan-triangulated, for viewers and trimesh.
        normals: shape [normal_count, 3] or None: a PLY's per-point normals, an OBJ's ``vn`` list.
        normal_points: shape [normal_count], int64, or None: the point each normal belongs to (for an OBJ,
            the point of the first face corner that uses it; -1 for an unused ``vn``).
        point_attributes: further per-point PLY properties, name -> shape [point_count] or [point_count, c].
        colors: shape [point_count, 4] uint8 RGBA, or None.
        parts: for a mesh made of several (a scene's meshes in one frame): ``((name, point_count), ...)``,
            the meshes in point order. Writers keep them apart: one USD prim per part, an OBJ group, a
            Houdini ``name`` primitive attribute, a PLY ``part`` vertex property (the part's number).
        source: the file it was read from.
        capture: the capture a Houdini file carries (``boneCapture``), or None.
        houdini: a Houdini file's whole tree (:class:`warp_skin.io.houdini.GeometryFile`), so that saving
            as Houdini geometry writes back every attribute, group and primitive as read.
    """

    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    normal_points: np.ndarray | None = None
    point_attributes: dict[str, np.ndarray] = field(default_factory=dict)
    colors: np.ndarray | None = None
    source: Path | None = None
    capture: object = None
    houdini: object = field(default=None, repr=False)
    parts: tuple | None = None
    _obj_lines: list | None = field(default=None, repr=False)
    _encoded_faces: dict = field(default_factory=dict, repr=False)  # kind -> (faces, bytes), see _encoded_once

    @property
    def point_count(self) -> int:
        return int(self.points.shape[0])

    @property
    def has_point_normals(self) -> bool:
        """Whether the mesh carries normals (PLY per point, or OBJ ``vn`` lines in use)."""
        return self.normals is not None and len(self.normals) > 0

    def to_trimesh(self, points=None):
        """A ``trimesh.Trimesh`` of this mesh (its vertices the file's points)."""
        import trimesh

        vertices = self.points if points is None else np.asarray(points)
        return trimesh.Trimesh(vertices=vertices, faces=self.faces, process=False)


def load_mesh(path) -> Mesh:
    """Read an OBJ, PLY or Houdini (``.geo``, ``.bgeo``, ``.bgeo.sc``) mesh, its points exactly the file's
    (count and order); a Houdini file's capture comes with it as ``mesh.capture``."""
    path = input_file(path, "mesh file")
    reader, _ = _mesh_format(path, "meshes are")
    return reader(path)


def save_mesh(
    path,
    mesh: Mesh,
    points=None,
    *,
    normals=None,
    colors=None,
    point_attributes=None,
    capture=None,
    velocities=None,
    capture_form: str | None = None,
    houdini_attributes: dict | None = None,
    obj_records: ObjRecords | None = None,
) -> None:
    """Write a mesh as OBJ, PLY or Houdini geometry (by extension), atomically.

    Args:
        path: the file to write (``.obj``, ``.ply``, ``.geo``, ``.bgeo``, ``.bgeo.sc``).
        mesh: the mesh whose faces, UVs and structure are written.
        points: shape [point_count, 3], the (deformed) points to write; default the mesh's own.
        normals: shape like ``mesh.normals``, (deformed) normals; default the mesh's own.
        colors: shape [point_count, 3 or 4], floats in [0, 1] or uint8, written as PLY vertex colours.
        point_attributes: further per-point PLY properties to write.
        capture: a capture to write into a Houdini file as ``boneCapture`` (default: the mesh's own,
            which a Houdini file read in keeps as it was).
        velocities: shape [point_count, 3], units per second: PLY ``vx vy vz`` properties, Houdini's
            point ``v``; OBJ cannot hold them (an error).
        capture_form: for Houdini files, ``"packed"`` (``boneCapture``, the default for a new capture) or
            ``"unpacked"`` (the Capture Attribute Unpack SOP's arrays). Given, a Houdini file read in has its
            own capture rewritten in that form; left out, it keeps the form it was read in.
        houdini_attributes: for Houdini files read in: ``{(klass, name): values or None}``, point or vertex
            attributes replaced by new values (deformed vectors) or, for None, removed (see
            :func:`warp_skin.io.houdini.deformable_attributes`).
        obj_records: for OBJ files, compiled formatters of large record blocks (:class:`ObjRecords`, from
            :func:`warp_skin.pipeline.obj_text.prepare`); None formats in Python. The same bytes either way.
    """
    path = Path(path)
    points = mesh.points if points is None else _float_rows(points)
    if points.shape[0] != mesh.point_count:
        raise UsageError(f"{path}: {points.shape[0]} points for a mesh of {mesh.point_count}")
    normals = mesh.normals if normals is None else _float_rows(normals)
    for name, values in (("points", points), ("normals", normals)):
        if values is not None and not np.all(np.isfinite(values)):
            bad = int(np.count_nonzero(~np.isfinite(values).all(axis=1)))
            raise UsageError(f"{path}: {bad} {name} are NaN or infinite; nothing written (a reader would refuse them)")
    _, writer = _mesh_format(path, "meshes are written as", error=UsageError)
    if velocities is not None:
        velocities = finite_array("velocities", velocities, shape=(mesh.point_count, 3), error=UsageError)
    houdini = has_suffix(path, HOUDINI_SUFFIXES)
    if not houdini and (capture_form is not None or houdini_attributes):
        raise UsageError(f"{path}: capture_form and houdini_attributes are for Houdini files")
    writer(
        path, mesh, points, normals=normals, colors=colors, point_attributes=point_attributes or {}, capture=capture,
        velocities=velocities, capture_form=capture_form, houdini_attributes=houdini_attributes,
        obj_records=obj_records,
    )  # fmt: skip


def _float_rows(values) -> np.ndarray:
    """shape [count, 3]: float32 or float64 values as they are (a frame's float32 arrays are not copied:
    every writer reads either exactly), anything else as float64."""
    values = np.asarray(values)
    if values.dtype not in (np.float32, np.float64):
        values = values.astype(np.float64)
    return values.reshape(-1, 3)


def _save_obj(path: Path, mesh: Mesh, points, *, normals, velocities, obj_records, **_) -> None:
    if velocities is not None:
        raise UsageError(f"{path}: OBJ files cannot hold velocities (write .ply, .usd or a Houdini file)")
    data = _obj_text(mesh, points, normals, obj_records)
    with atomic_write(path, "wb") as stream:
        stream.write(data)


def _save_ply(path: Path, mesh: Mesh, points, *, normals, colors, point_attributes, velocities, **_) -> None:
    if mesh.parts and "part" not in point_attributes:  # PLY has no strings: each point's part number
        point_attributes = {**point_attributes, "part": part_of_points(mesh.parts).astype(np.int32)}
    if velocities is not None:
        point_attributes = {**point_attributes, **{f"v{axis}": velocities[:, i] for i, axis in enumerate("xyz")}}
    blocks = _ply_parts(mesh, points, normals, colors, point_attributes)
    with atomic_write(path, "wb") as stream:
        for block in blocks:  # one after another, never joined into one copy
            stream.write(block)


def _load_houdini(path: Path) -> Mesh:
    from .houdini import read_mesh_fields

    return Mesh(**read_mesh_fields(path), source=path)


def _save_houdini(
    path: Path, mesh: Mesh, points, *, normals, capture, velocities, capture_form, houdini_attributes, **_
):
    from .houdini import write_mesh

    names = None
    if mesh.parts and mesh.houdini is None:  # each triangle named by the part it starts in, as Houdini's name
        labels = [name for name, _ in mesh.parts]
        first_corners = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)[:, 0]
        names = [labels[i] for i in part_of_points(mesh.parts)[first_corners]]
    # A new file's triangles as int32 once a faces array (a sequence's frames share them)
    faces = mesh.faces if mesh.houdini is not None else _encoded_once(("houdini",), mesh, lambda: _int32_faces(mesh))
    write_mesh(
        path, mesh.houdini, faces, points, normals=normals, capture=capture, own_capture=mesh.capture,
        velocities=velocities, capture_form=capture_form, attributes=houdini_attributes, primitive_names=names,
    )  # fmt: skip


def _int32_faces(mesh: Mesh) -> np.ndarray:
    return np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3).astype(np.int32)


def _mesh_format(path: Path, what: str, error=FileFormatError):
    """(reader, writer) of a mesh file by its suffix (the one registry ``load_mesh``/``save_mesh`` use)."""
    suffix = suffix_of(path, _MESH_FORMATS)
    if suffix is None:
        found = Path(path).suffix.lower() or "no extension"
        raise error(f"{path}: {what} .obj, .ply, .geo, .bgeo or .bgeo.sc, not {found!r}")
    return _MESH_FORMATS[suffix]


# --- OBJ ------------------------------------------------------------------------------------------
def _obj_index(token: str, count: int, path: Path, line_number: int) -> int:
    try:
        index = int(token)
    except ValueError:
        raise FileFormatError(f"{path}:{line_number}: bad index {token!r} in a face") from None
    resolved = index - 1 if index > 0 else count + index
    if index == 0 or not 0 <= resolved < count:
        raise FileFormatError(f"{path}:{line_number}: index {index} out of range ({count} defined so far)")
    return resolved


def _load_obj(path: Path) -> Mesh:
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a text OBJ file") from None
    return _load_obj_fast(path, text) or _load_obj_lines(path, text)


def _fan(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """shape [triangles, 3]: corner positions of every polygon (first corner ``starts``, ``counts`` corners)
    fan-triangulated."""
    fans = np.maximum(counts - 2, 0)
    polygon = np.repeat(np.arange(len(counts)), fans)
    step = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans)
    first = starts[polygon]
    return np.stack([first, first + step + 1, first + step + 2], axis=1)


# What str.splitlines splits on besides "\n" and the ASCII controls (in UTF-8): their files, and those with
# tabs or other control bytes, go to the line reader.
_UNICODE_BREAKS = (b"\xc2\x85", b"\xe2\x80\xa8", b"\xe2\x80\xa9")


def _load_obj_fast(path: Path, text: str) -> Mesh | None:
    """The usual OBJ (``v x y z``, ``vn``, faces of one corner format, positive indices, no leading
    blanks, no tabs, ``\\n`` line ends) parsed with numpy, lines classified by their first bytes in one
    vectorized pass and each kind's numbers parsed in C; None for anything else, which the line-by-line
    reader takes."""
    raw = text.encode("utf-8")
    data = np.frombuffer(raw + b"\n\0\0\0", dtype=np.uint8)  # a sentinel end, room for 3-byte heads
    body = data[: len(raw)]
    if np.any((body < 32) & (body != 10)) or (np.any(body >= 128) and any(m in raw for m in _UNICODE_BREAKS)):
        return None
    ends = np.flatnonzero(data[: len(raw) + 1] == 10)
    starts = np.concatenate([[0], ends[:-1] + 1])
    if len(raw) and raw.endswith(b"\n"):
        starts, ends = starts[:-1], ends[:-1]  # no empty line after the last newline (as splitlines)
    if not len(starts):
        return None
    head = data[starts], data[starts + 1], data[starts + 2]
    length = ends - starts
    if np.any((head[0] == 32) & (length > 0)):
        return None  # leading blanks: the line reader's split() handles them
    if np.any(((head[0] == ord("v")) | (head[0] == ord("f"))) & (length == 1)):
        return None  # a bare "v" or "f": the line reader names it
    is_v = (head[0] == ord("v")) & (head[1] == 32) & (length >= 2)
    is_vn = (head[0] == ord("v")) & (head[1] == ord("n")) & (length >= 2)
    is_f = (head[0] == ord("f")) & (head[1] == 32) & (length >= 2)
    if not is_v.any() or np.any(is_vn & ((head[2] != 32) | (length < 3))):
        return None
    v_lines, vn_lines, f_lines = np.flatnonzero(is_v), np.flatnonzero(is_vn), np.flatnonzero(is_f)

    def block(lines: np.ndarray, head_text: bytes) -> bytes:
        """The lines' text without their heads, one line after another: runs of consecutive lines are
        sliced whole from the file, so no Python step per line."""
        if not len(lines):
            return b""
        breaks = np.flatnonzero(np.diff(lines) != 1) + 1
        firsts, lasts = lines[np.r_[0, breaks]], lines[np.r_[breaks - 1, len(lines) - 1]]
        joined = b"\n".join(raw[starts[a] : ends[b]] for a, b in zip(firsts.tolist(), lasts.tolist(), strict=True))
        return b" " + joined.replace(b"\n" + head_text, b"\n ")[len(head_text) :]

    def numbers(text_block: bytes, dtype, expected: int):
        """The numbers of a block, parsed in C; None unless there are exactly ``expected`` of them."""
        if not expected:
            return np.zeros(0, dtype)
        try:
            with warnings.catch_warnings():  # numpy warns (or raises) where it stops early
                warnings.simplefilter("ignore")
                values = np.fromstring(text_block.decode("ascii", "replace"), dtype=dtype, sep=" ")
        except ValueError:
            return None
        return values if values.size == expected else None

    points = numbers(block(v_lines, b"v "), np.float64, 3 * len(v_lines))
    normals = numbers(block(vn_lines, b"vn "), np.float64, 3 * len(vn_lines))
    if points is None or normals is None:
        return None  # colours or other tails after x y z, or a bad number: the line reader says which
    triangles = np.zeros((0, 3), dtype=np.int64)
    owners = None if not len(vn_lines) else np.full(len(vn_lines), -1, dtype=np.int64)
    if len(f_lines):
        # Corners a face: its spaces (one between corners; extra blanks make the total disagree below).
        spaces = np.flatnonzero(data == 32)
        corners_per_face = np.searchsorted(spaces, ends[f_lines]) - np.searchsorted(spaces, starts[f_lines])
        faces_text = block(f_lines, b"f ")
        first_end = faces_text.find(b" ", 1)
        first = faces_text[1 : first_end if first_end > 0 else None].split(b"\n")[0]
        if not first:
            return None  # an empty face: the line reader names it
        width = 3 if b"//" in first else first.count(b"/") + 1
        faces_text = faces_text.replace(b"//", b"/0/").replace(b"/", b" ")
        values = numbers(faces_text, np.int64, int(width * corners_per_face.sum()))
        if values is None or np.any(corners_per_face < 3):
            return None
        values = values.reshape(-1, width)
        point_index = values[:, 0]
        # A face may only name the vertices defined above it (as the line reader checks).
        defined = np.searchsorted(v_lines, f_lines)
        face_of_corner = np.repeat(np.arange(len(f_lines)), corners_per_face)
        if point_index.min() < 1 or np.any(point_index > defined[face_of_corner]):
            return None
        corner_points = point_index - 1
        if width == 3:
            normal_index = values[:, 2]
            normals_defined = np.searchsorted(vn_lines if len(vn_lines) else np.array([len(starts)]), f_lines)
            if normal_index.min() < 1 or np.any(normal_index > normals_defined[face_of_corner]):
                return None
            unique, first_use = np.unique(normal_index - 1, return_index=True)
            owners[unique] = corner_points[first_use]
        face_starts = np.concatenate([[0], np.cumsum(corners_per_face)[:-1]])
        triangles = corner_points[_fan(face_starts, corners_per_face)]
    kept: list = text.split("\n")  # text lines kept verbatim, or ("v", i, tail) / ("vn", i) markers
    if text.endswith("\n"):
        kept.pop()
    for k, i in enumerate(v_lines.tolist()):
        kept[i] = ("v", k, "")
    for k, i in enumerate(vn_lines.tolist()):
        kept[i] = ("vn", k)
    return Mesh(
        points=points.reshape(-1, 3),
        faces=triangles.astype(np.int64).reshape(-1, 3),
        normals=normals.reshape(-1, 3) if len(vn_lines) else None,
        normal_points=owners,
        source=path,
        _obj_lines=kept,
    )


def _load_obj_lines(path: Path, text: str) -> Mesh:
    """The OBJ reader of last resort: line by line, every record form the format allows."""
    points, normals, triangles = [], [], []
    normal_points: dict[int, int] = {}
    lines: list = []  # text lines kept verbatim, or ("v", i, tail) / ("vn", i) markers
    for line_number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        kind = fields[0] if fields else ""
        try:
            if kind == "v":
                points.append([float(x) for x in fields[1:4]])
                if len(points[-1]) != 3:
                    raise ValueError
                lines.append(("v", len(points) - 1, " ".join(fields[4:])))
                continue
            if kind == "vn":
                normals.append([float(x) for x in fields[1:4]])
                if len(normals[-1]) != 3:
                    raise ValueError
                lines.append(("vn", len(normals) - 1))
                continue
        except ValueError:
            raise FileFormatError(f"{path}:{line_number}: bad {kind!r} line: {line.strip()!r}") from None
        if kind == "f":
            corners = []
            for corner in fields[1:]:
                parts = corner.split("/")
                point = _obj_index(parts[0], len(points), path, line_number)
                corners.append(point)
                if len(parts) > 2 and parts[2]:
                    normal = _obj_index(parts[2], len(normals), path, line_number)
                    normal_points.setdefault(normal, point)
            if len(corners) < 3:
                raise FileFormatError(f"{path}:{line_number}: a face needs at least 3 corners")
            triangles.extend([corners[0], corners[j], corners[j + 1]] for j in range(1, len(corners) - 1))
        lines.append(line)
    if not points:
        raise FileFormatError(f"{path}: no 'v' lines: not an OBJ mesh")
    normal_array = np.asarray(normals, dtype=np.float64).reshape(-1, 3) if normals else None
    owners = None
    if normals:
        owners = np.array([normal_points.get(i, -1) for i in range(len(normals))], dtype=np.int64)
    return Mesh(
        points=np.asarray(points, dtype=np.float64),
        faces=np.asarray(triangles, dtype=np.int64).reshape(-1, 3),
        normals=normal_array,
        normal_points=owners,
        source=path,
        _obj_lines=lines,
    )


FAST_RECORDS_FROM = 16384
"""From this many rows ``v``/``vn``/``f`` records go to an :class:`ObjRecords` formatter when a writer is
given one; below it Python's ``%`` costs less than a launch."""


@dataclass(frozen=True)
class ObjRecords:
    """Compiled formatters of large OBJ record blocks, byte for byte what Python's ``%`` writes (the I/O
    layer holds no kernels: :func:`warp_skin.pipeline.obj_text.prepare` makes one):
    ``numbers(prefix, rows) -> uint8 array or None`` for ``v``/``vn`` blocks (rows [count, 3]) and
    ``faces(corners, with_normals) -> uint8 array or None`` for ``f`` blocks (1-based corners [count, 3]);
    None from either means "format this block in Python"."""

    numbers: Callable[[str, np.ndarray], np.ndarray | None]
    faces: Callable[[np.ndarray, bool], np.ndarray | None]


def _records(kind: str, values: np.ndarray, records: ObjRecords | None) -> bytes:
    """``"v x y z"`` (or ``vn``) lines of shape [count, 3] values, %.9g each (the shortest text that reads
    back to the same float32), newline-terminated, as one ASCII block: large blocks by ``records``'
    compiled formatter when given, others by one ``%`` of a repeated template (faster than a ``%`` a line). The
    same bytes either way."""
    rows = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    if records is not None and len(rows) >= FAST_RECORDS_FROM:
        encoded = records.numbers(f"{kind} ", rows)
        if encoded is not None:
            return encoded.tobytes()
    return ((f"{kind} %.9g %.9g %.9g\n" * len(rows)) % tuple(rows.ravel().tolist())).encode("ascii")


def part_of_points(parts) -> np.ndarray:
    """shape [point_count], int64: each point's part number (parts as :attr:`Mesh.parts`)."""
    return np.repeat(np.arange(len(parts)), [count for _, count in parts])


def part_windows(mesh) -> list[tuple[str, int, int, np.ndarray]]:
    """(name, first point, point count, the part's triangles [F, 3] in the mesh's point numbers) per part
    of :attr:`Mesh.parts`, a triangle in the part of its first corner; one unnamed ("") part for a mesh
    without parts."""
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if not mesh.parts:
        return [("", 0, len(mesh.points), faces)]
    counts = [count for _, count in mesh.parts]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
    part_of_face = part_of_points(mesh.parts)[faces[:, 0]]
    return [
        (name, int(first), int(count), faces[part_of_face == number])
        for number, ((name, count), first) in enumerate(zip(mesh.parts, starts, strict=True))
    ]


def obj_group_name(name: str) -> str:
    """A part's name as one OBJ group name (no spaces: a ``g`` line's names are space-separated)."""
    return "_".join(str(name).split()) or "part"


def _face_records(faces: np.ndarray, with_normals: bool, records: ObjRecords | None) -> str:
    """``f`` lines of triangles (0-based point numbers in, 1-based out; ``a//a`` corners with per-point
    normals), newline-terminated, as one string (``records``' formatter, or one ``%`` of a repeated
    template)."""
    corners = np.asarray(faces, dtype=np.int64).reshape(-1, 3) + 1
    if records is not None and len(corners) >= FAST_RECORDS_FROM:
        encoded = records.faces(corners, with_normals)
        if encoded is not None:
            return encoded.tobytes().decode("ascii")
    if with_normals:
        return ("f %d//%d %d//%d %d//%d\n" * len(corners)) % tuple(np.repeat(corners, 2, axis=1).ravel().tolist())
    return ("f %d %d %d\n" * len(corners)) % tuple(corners.ravel().tolist())


def _obj_text(mesh: Mesh, points: np.ndarray, normals: np.ndarray | None, records: ObjRecords | None = None) -> bytes:
    """The OBJ file's bytes (UTF-8: group names and kept lines may hold any text)."""
    if mesh._obj_lines is None:
        # A mesh from a PLY (or built in code): plain v / vn / f records, one normal per point.
        per_point_normals = normals is not None and len(normals) == len(points)
        normal_block = _records("vn", normals, records) if per_point_normals else b""
        kind = ("obj", per_point_normals, tuple((str(n), int(c)) for n, c in mesh.parts or ()))  # groups' names
        faces = _encoded_once(kind, mesh, lambda: _obj_faces(mesh, per_point_normals, records).encode("utf-8"))
        return b"".join([_records("v", points, records), normal_block, faces])
    # A mesh read from an OBJ: every line as it was but the v / vn records (a v line's tail kept), from
    # the file's template made once: runs of kept lines as text, runs of records as slices of the blocks.
    blocks = {"v": _Lines(_records("v", points, records))}
    if normals is not None and len(normals):
        blocks["vn"] = _Lines(_records("vn", normals, records))
    out = []
    for segment in _encoded_once(("obj-template",), mesh, lambda: _obj_template(mesh._obj_lines)):
        if isinstance(segment, bytes):
            out.append(segment)
        else:
            kind, first, count, tail = segment
            out.append(blocks[kind].run(first, count, tail))
    return b"".join(out)


class _Lines:
    """A block of newline-terminated records, sliced by record number."""

    def __init__(self, block: bytes):
        self.block = block
        self.ends = np.flatnonzero(np.frombuffer(block, dtype=np.uint8) == 10) + 1  # one past each newline

    def run(self, first: int, count: int, tail: bytes = b"") -> bytes:
        """Records ``first .. first + count - 1``, newline-terminated; ``tail`` (one record) added after
        its text, a space between."""
        start = int(self.ends[first - 1]) if first else 0
        end = int(self.ends[first + count - 1])
        if tail:
            return self.block[start : end - 1] + b" " + tail + b"\n"
        return self.block[start:end]


def _obj_template(lines: list) -> list:
    """A read OBJ's lines as segments: ``bytes`` (kept lines, UTF-8, each newline-terminated, joined) and
    ``(kind, first, count, tail)``: ``count`` consecutive ``v`` / ``vn`` records from record ``first``
    (a ``v`` record with a tail is a run of its own)."""
    segments: list = []
    text: list[str] = []
    for line in lines:
        if isinstance(line, str):
            text.append(line)
            continue
        if text:
            segments.append(("\n".join(text) + "\n").encode("utf-8"))
            text = []
        kind, index, tail = line[0], line[1], (line[2] if len(line) > 2 else "")
        last = segments[-1] if segments else None
        if not tail and isinstance(last, tuple) and last[0] == kind and not last[3] and last[1] + last[2] == index:
            segments[-1] = (kind, last[1], last[2] + 1, b"")
        else:
            segments.append((kind, index, 1, tail.encode("utf-8")))
    if text:
        segments.append(("\n".join(text) + "\n").encode("utf-8"))
    return segments


def _obj_faces(mesh: Mesh, with_normals: bool, records: ObjRecords | None) -> str:
    """The ``f`` records of a mesh from a PLY or code: one block, or a ``g name`` group a part (a face in
    the part it starts in)."""
    if not mesh.parts:
        return _face_records(mesh.faces, with_normals, records)
    return "".join(
        f"g {obj_group_name(name)}\n" + _face_records(faces, with_normals, records)
        for name, _, _, faces in part_windows(mesh)
    )


# --- PLY ------------------------------------------------------------------------------------------
def _load_ply(path: Path) -> Mesh:
    from .ply import read_binary_triangles

    native = read_binary_triangles(path)  # None: a layout trimesh reads (and judges)
    if native is not None:
        vertex = native.vertex
        vertices, faces, vertex_data = np.column_stack([vertex[axis] for axis in _PLY_POSITION]), native.faces, vertex
    else:
        vertices, faces, vertex_data = _trimesh_ply(path)
    try:
        return _ply_mesh(path, vertices, faces, vertex_data)
    except FileFormatError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as error:  # a damaged element list
        raise FileFormatError(f"{path}: not a readable PLY mesh: {error}") from None


def _trimesh_ply(path: Path) -> tuple:
    """A PLY's (vertices, triangles, vertex element) as trimesh reads them."""
    import trimesh

    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as error:  # trimesh raises many kinds on a broken file
        raise FileFormatError(f"{path}: not a readable PLY mesh: {error}") from None
    if not hasattr(loaded, "vertices"):
        raise FileFormatError(f"{path}: not a PLY mesh (no vertex element that trimesh could read)")
    try:
        raw = loaded.metadata.get("_ply_raw", {}) if hasattr(loaded, "metadata") else {}
        faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
        return loaded.vertices, faces, raw.get("vertex", {}).get("data")
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as error:
        raise FileFormatError(f"{path}: not a readable PLY mesh: {error}") from None


def _ply_mesh(path: Path, vertices, faces: np.ndarray, vertex_data) -> Mesh:
    """A Mesh of a PLY's vertices (shape [N, 3]), triangles (shape [F, 3], int64) and vertex element (a
    structured array, or a dict of arrays as trimesh gives an ASCII file's), checked."""
    points = finite_array(f"{path}: vertex", np.asarray(vertices, dtype=np.float64), shape=(None, 3),
                          error=FileFormatError)  # fmt: skip
    if faces.size and (faces.min() < 0 or faces.max() >= len(points)):
        raise FileFormatError(f"{path}: a face names vertex {int(faces.max())} of {len(points)}")
    normals, colors, attributes = None, None, {}
    if isinstance(vertex_data, dict):  # trimesh gives an ASCII PLY's properties as a dict of arrays
        names = tuple(vertex_data)
    elif vertex_data is not None and vertex_data.dtype.names:
        names = vertex_data.dtype.names
    else:
        names = ()
    if names:
        if all(n in names for n in _PLY_NORMAL):
            normals = np.stack([vertex_data[n] for n in _PLY_NORMAL], axis=1).astype(np.float64)
        if all(n in names for n in _PLY_COLOR[:3]):
            channels = [vertex_data[n] for n in _PLY_COLOR if n in names]
            colors = np.stack(channels, axis=1).astype(np.uint8)
            if colors.shape[1] == 3:
                colors = np.concatenate([colors, np.full((len(colors), 1), 255, np.uint8)], axis=1)
        for name in names:
            if name not in _PLY_POSITION + _PLY_NORMAL + _PLY_COLOR:
                attributes[name] = np.array(vertex_data[name]).reshape(len(points), -1).squeeze(-1)
    return Mesh(
        points=points,
        faces=faces,
        normals=normals,
        normal_points=None if normals is None else np.arange(len(points), dtype=np.int64),
        point_attributes=attributes,
        colors=colors,
        source=path,
    )


_PLY_TYPES = {
    "f4": "float",
    "f8": "double",
    "i4": "int",
    "u4": "uint",
    "i2": "short",
    "u2": "ushort",
    "i1": "char",
    "u1": "uchar",
}  # numpy dtype -> PLY property type, as trimesh names them


def _ply_bytes(mesh: Mesh, points, normals, colors, point_attributes: dict) -> bytes:
    """A binary PLY of the mesh with these points (and normals, colours, per-point properties): the bytes
    trimesh's ``export_ply`` writes (see :func:`_ply_parts`), as one block."""
    return b"".join(_ply_parts(mesh, points, normals, colors, point_attributes))


def _ply_parts(mesh: Mesh, points, normals, colors, point_attributes: dict) -> list:
    """A binary PLY's bytes as the blocks that follow one another in the file (header, vertex element,
    face element), for the writer to write one after the other without joining them: trimesh's
    ``export_ply`` bytes, made with numpy (the vertex block one array, the face element encoded once per
    faces array and reused frame after frame); trimesh itself for per-point properties of more than one
    column."""
    per_point_normals = normals is not None and len(normals) == len(points)
    chosen_colors = mesh.colors if colors is None else np.asarray(colors)
    if chosen_colors is not None and chosen_colors.dtype.kind == "f":
        chosen_colors = np.clip(np.round(chosen_colors * 255.0), 0, 255).astype(np.uint8)
    attributes = {**mesh.point_attributes, **point_attributes}
    columns = []
    for name, values in attributes.items():
        values = np.asarray(values)
        if values.shape[0] != len(points):
            raise UsageError(f"point attribute {name!r}: {values.shape[0]} values for {len(points)} points")
        values = values.astype(np.float32) if values.dtype.kind == "f" else values
        if values.ndim != 1 or values.dtype.str.lstrip("<>|=") not in _PLY_TYPES:
            return [_trimesh_ply_bytes(mesh, points, normals if per_point_normals else None, chosen_colors, attributes)]
        columns.append((name, values))
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if per_point_normals:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if chosen_colors is not None:
        fields += [(channel, "u1") for channel in ("red", "green", "blue", "alpha")]
    fields += [(name, values.dtype.newbyteorder("<")) for name, values in columns]
    if chosen_colors is None and not columns:
        # Only float32 columns: the vertex element is a [count, 3 or 6] float32 array, filled a block at
        # a time (not a field at a time through strided writes).
        vertices = np.empty((len(points), len(fields)), dtype="<f4")
        triples = vertices.view(_TRIPLE)  # [count, 1 or 2]: 12-byte copies, twice numpy's 4-byte strided ones
        triples[:, 0] = _as_triples(points)
        if per_point_normals:
            triples[:, 1] = _as_triples(normals)
    else:
        vertices = _structured_vertices(points, normals if per_point_normals else None, chosen_colors, columns, fields)
    lines = ["ply", "format binary_little_endian 1.0", "comment https://github.com/mikedh/trimesh",
             f"element vertex {len(points)}"]  # fmt: skip
    lines += [f"property {_PLY_TYPES[np.dtype(kind).str.lstrip('<>|=')]} {name}" for name, kind in fields]
    faces = mesh.faces
    lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]  # as trimesh, even 0
    header = ("\n".join(lines) + "\nend_header\n").encode("ascii")
    return [header, vertices.reshape(-1).view(np.uint8), _face_block(mesh)]


_TRIPLE = np.dtype((np.void, 12))  # three float32s as one element: a vertex element's block copied a point at a time


def _as_triples(values) -> np.ndarray:
    """shape [count]: an [count, 3] array's rows as float32 triples (one 12-byte element a row)."""
    return np.ascontiguousarray(values, dtype="<f4").view(_TRIPLE).reshape(-1)


def _structured_vertices(points, normals, colors, columns, fields) -> np.ndarray:
    """The PLY vertex element as a structured array of ``fields`` (positions, normals or None, RGBA
    colours or None, then the per-point ``columns``)."""
    vertices = np.empty(len(points), dtype=np.dtype(fields))
    block = np.asarray(points, dtype=np.float32)
    vertices["x"], vertices["y"], vertices["z"] = block[:, 0], block[:, 1], block[:, 2]
    if normals is not None:
        unit = np.asarray(normals, dtype=np.float32)
        vertices["nx"], vertices["ny"], vertices["nz"] = unit[:, 0], unit[:, 1], unit[:, 2]
    if colors is not None:
        rgba = np.asarray(colors, dtype=np.uint8).reshape(len(points), -1)
        if rgba.shape[1] == 3:
            rgba = np.concatenate([rgba, np.full((len(points), 1), 255, np.uint8)], axis=1)
        for i, channel in enumerate(("red", "green", "blue", "alpha")):
            vertices[channel] = rgba[:, i]
    for name, values in columns:
        vertices[name] = values
    return vertices


def _face_block(mesh: Mesh) -> bytes:
    """A PLY face element's bytes (a uchar 3, three int32 corners a triangle), encoded once per mesh."""

    def encode() -> bytes:
        triangles = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        records = np.empty(len(triangles), dtype=np.dtype([("count", "u1"), ("corners", "<i4", (3,))]))
        records["count"] = 3
        records["corners"] = triangles
        return records.tobytes()

    return _encoded_once(("ply",), mesh, encode)


def _encoded_once(kind: tuple, mesh: Mesh, encode):
    """``encode()``, the encoded topology of ``mesh`` (a PLY face element, an OBJ's ``f`` records), kept
    on the mesh by ``kind`` while its faces array is the same and reused for every frame of a sequence
    (two writer threads may both encode it once: the same bytes)."""
    cached = mesh._encoded_faces.get(kind)
    if cached is not None and cached[0] is mesh.faces:
        return cached[1]
    encoded = encode()
    mesh._encoded_faces[kind] = (mesh.faces, encoded)
    return encoded


def _trimesh_ply_bytes(mesh: Mesh, points, normals, colors, attributes: dict) -> bytes:
    """trimesh's own PLY export, for what the numpy encoder does not write (multi-column properties)."""
    import trimesh
    from trimesh.exchange.ply import export_ply

    shape = trimesh.Trimesh(vertices=points, faces=mesh.faces, process=False)
    if normals is not None:
        shape.vertex_normals = normals
    if colors is not None:
        shape.visual.vertex_colors = colors
    for name, values in attributes.items():
        values = np.asarray(values)
        shape.vertex_attributes[name] = values.astype(np.float32) if values.dtype.kind == "f" else values
    return export_ply(shape, encoding="binary", vertex_normal=normals is not None, include_attributes=True)


# The one mesh-format registry: suffix -> (reader, writer). Houdini's compound suffixes (.bgeo.sc, .geo.gz)
# are matched whole; the container (gzip, blosc) is the Houdini module's business.
_MESH_FORMATS = {
    ".obj": (_load_obj, _save_obj),
    ".ply": (_load_ply, _save_ply),
    **{suffix: (_load_houdini, _save_houdini) for suffix in HOUDINI_SUFFIXES},
}
