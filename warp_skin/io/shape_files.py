"""Blend shape files and target meshes: :func:`load_shapes` / :func:`save_shapes`, and :func:`shapes_of`,
a mesh's shapes from a file or from target meshes (the command line's and cluster jobs' way in).

Files: :func:`load_shapes` reads JSON (``{"point_count": N, "shapes": [{"name": ..., "indices": [...],
"offsets": [[x, y, z], ...], "normal_offsets": ..., "inbetweens": [{"weight": 0.5, "offsets": ...}]}]}``,
``indices`` left out for dense offsets) and NPZ with the same keys flattened (``shape_names``;
``<s>/offsets``, ``<s>/indices``, ``<s>/normal_offsets``, ``<s>/inbetween<j>/weight`` and so on, ``<s>``
the shape's position); :func:`save_shapes` writes either.
"""

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..atomic import atomic_write, read_json_document
from ..errors import FileFormatError, ShapeError, UsageError
from ..model.shapes import BlendShapes, ShapeTarget
from .mesh import load_mesh

__all__ = ["load_shapes", "save_shapes", "shapes_of"]


def shapes_of(rest_points, shapes_file=None, targets=None) -> BlendShapes | None:
    """A mesh's blend shapes from a shapes file, or from target meshes (``[(name, mesh file), ...]``), or
    None without either (the command line's ``--shapes`` / ``--shape-target``, and cluster jobs')."""
    if shapes_file and targets:
        raise UsageError("shapes, shape_targets: one or the other")
    if shapes_file:
        return load_shapes(shapes_file, point_count=len(rest_points))
    if targets:
        meshes = {name: (str(target), load_mesh(target).points) for name, target in dict(targets).items()}
        return BlendShapes.from_meshes(rest_points, meshes, where="shape_targets")
    return None


def load_shapes(path, point_count: int | None = None) -> BlendShapes:
    """Read a blend shapes file (``.json`` or ``.npz``, layout in the module docstring).

    Args:
        path: the file.
        point_count: the mesh's point count; the file's own must match (a mismatch is an error).

    Raises:
        FileFormatError: unreadable, or not the layout.
        ShapeError: bad shapes, naming the file, the shape and the field.
    """
    path = Path(path)
    if path.suffix.lower() == ".npz":
        document = _npz_document(path)
    elif path.suffix.lower() == ".json":
        document = read_json_document(path)
    else:
        raise FileFormatError(f"{path}: blend shape files are .json or .npz")
    if not isinstance(document, Mapping) or "point_count" not in document or "shapes" not in document:
        raise FileFormatError(f"{path}: expected an object with point_count and shapes")
    shapes = document["shapes"]
    if not isinstance(shapes, list):
        raise FileFormatError(f"{path}: shapes: expected a list")
    pairs = []
    for s, shape in enumerate(shapes):
        if not isinstance(shape, Mapping) or not isinstance(shape.get("name"), str):
            raise ShapeError(f"{path}: shapes[{s}]: expected an object with a name")
        pairs.append((shape["name"], {key: value for key, value in shape.items() if key != "name"}))
    result = BlendShapes.from_offsets(document["point_count"], pairs, where=str(path))
    if point_count is not None and result.point_count != point_count:
        raise ShapeError(f"{path}: shapes for {result.point_count} points, but the mesh has {point_count}")
    return result


def _npz_document(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as error:  # numpy raises several kinds on a damaged archive
        raise FileFormatError(f"{path}: not a readable .npz file: {error}") from None
    if "shape_names" not in arrays or "point_count" not in arrays:
        raise FileFormatError(f"{path}: expected arrays shape_names and point_count")
    shapes = []
    for s, name in enumerate(arrays["shape_names"].tolist()):
        shape = {"name": str(name)}
        for key in ("offsets", "indices", "normal_offsets"):
            if f"{s}/{key}" in arrays:
                shape[key] = arrays[f"{s}/{key}"]
        j, inbetweens = 0, []
        while f"{s}/inbetween{j}/weight" in arrays:
            inbetween = {"weight": float(arrays[f"{s}/inbetween{j}/weight"])}
            for key in ("offsets", "indices", "normal_offsets"):
                if f"{s}/inbetween{j}/{key}" in arrays:
                    inbetween[key] = arrays[f"{s}/inbetween{j}/{key}"]
            inbetweens.append(inbetween)
            j += 1
        shape["inbetweens"] = inbetweens
        shapes.append(shape)
    return {"point_count": int(arrays["point_count"]), "shapes": shapes}


def save_shapes(path, shapes: BlendShapes) -> Path:
    """Write blend shapes as ``.json`` or ``.npz`` (atomically); the file :func:`load_shapes` reads."""
    path = Path(path)

    def target_fields(target: ShapeTarget) -> dict:
        fields = {"offsets": target.offsets}
        if target.indices is not None:
            fields["indices"] = target.indices
        if target.normal_offsets is not None:
            fields["normal_offsets"] = target.normal_offsets
        return fields

    if path.suffix.lower() == ".npz":
        arrays = {"shape_names": np.asarray(shapes.names), "point_count": np.asarray(shapes.point_count)}
        for s, shape in enumerate(shapes.shapes):
            inbetweens = [t for t in shape.targets if t.weight != 1.0]
            primary = next(t for t in shape.targets if t.weight == 1.0)
            arrays.update({f"{s}/{key}": value for key, value in target_fields(primary).items()})
            for j, target in enumerate(inbetweens):
                arrays[f"{s}/inbetween{j}/weight"] = np.asarray(target.weight)
                arrays.update({f"{s}/inbetween{j}/{key}": value for key, value in target_fields(target).items()})
        with atomic_write(path) as stream:
            np.savez(stream, **arrays)
        return path
    if path.suffix.lower() != ".json":
        raise FileFormatError(f"{path}: blend shape files are .json or .npz")
    document = {"point_count": shapes.point_count, "shapes": []}
    for shape in shapes.shapes:
        primary = next(t for t in shape.targets if t.weight == 1.0)
        entry = {"name": shape.name, **{k: v.tolist() for k, v in target_fields(primary).items()}}
        entry["inbetweens"] = [
            {"weight": t.weight, **{k: v.tolist() for k, v in target_fields(t).items()}}
            for t in shape.targets
            if t.weight != 1.0
        ]
        document["shapes"].append(entry)
    with atomic_write(path, "w") as stream:
        json.dump(document, stream)
    return path
