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

from ...formats import HOUDINI_SUFFIXES, is_houdini_path
from .capture import CAPTURE_FORMS
from .geometry import GeometryFile, read_geometry, write_geometry
from .meshes import AttributeChanges, deformable_attributes, read_capture, read_mesh_fields, write_mesh
from .skeleton import (
    Skeleton,
    capture_hierarchy,
    load_skeleton,
    load_skeleton_pose,
    rest_skeleton,
    save_skeleton,
    skeleton_geometry,
)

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
