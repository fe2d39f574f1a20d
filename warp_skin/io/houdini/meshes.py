"""A Houdini file as a mesh's fields and back, its capture, and what a deformation does to its other
attributes (:class:`AttributeChanges`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import (
    FileFormatError,
    GeometryFormatError,
    MissingPackageError,
    WarpSkinError,
)
from ...model.capture import Capture
from ...model.checks import finite_array
from .geometry import GeometryFile, read_geometry, write_geometry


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
