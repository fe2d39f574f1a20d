"""Alembic point caches out (the optional ``alembic`` extra, alembic3d): an Ogawa archive with one
``PolyMesh`` per mesh (per part of a scene's meshes) and time-sampled positions, normals and velocities.

What the writer follows of the format's rules, as Alembic's own exporters do:

- Polygons wind clockwise in Alembic (Maya's AbcExport and Blender's exporter reverse their
  counter-clockwise faces): each triangle ``(a, b, c)`` is written ``(a, c, b)``.
- Sample times are seconds, ``frame / fps`` (Maya's and Blender's convention: frame 1 at 1/24 s). Evenly
  spaced frames get a uniform time sampling; any other frames an acyclic one with their times.
- The topology is written with the first sample only; later samples set the positions (and normals and
  velocities), and Alembic repeats the topology from the previous sample. Each sample is written to the
  file as it is set: the sequence is streamed, never held.
- Normals are the ``N`` geometry parameter in vertex scope (one per point), velocities the schema's
  ``.velocities`` in units per second; the self bounds of each sample are computed by the library.

Read back in ``tests/test_alembic.py`` with the same bindings.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import UsageError, require
from .mesh import part_windows

__all__ = ["read_alembic_cache", "write_alembic"]

_FRAME_TOLERANCE = 1e-6
"""How far (in frames) a frame may sit from the uniform grid of the first two and still be uniform."""


def write_alembic(
    path,
    mesh,
    frames: Iterable[tuple[float, np.ndarray] | tuple[float, np.ndarray, dict]],
    *,
    fps: float = 24.0,
    frame_numbers: Sequence[float] | None = None,
    name: str = "Skin",
) -> int:
    """Write an Alembic point cache: ``frames`` yields ``(frame number, points [point_count, 3])``, or
    with a third item, a dict of that frame's ``normals`` and ``velocities`` (each [point_count, 3],
    float, or None).

    Args:
        path: the ``.abc`` file (Ogawa), written atomically (a temporary file renamed into place).
        mesh: a :class:`warp_skin.Mesh`; its triangles are the topology, its ``parts`` (if any) one
            ``PolyMesh`` each.
        frames: the frames, in increasing order.
        fps: frames per second: a frame's sample time is ``frame / fps`` seconds.
        frame_numbers: every frame number ``frames`` will give, when known before the first (then
            frames that are not evenly spaced get an acyclic time sampling); without it the first two
            frames set a uniform sampling and a later frame off that grid is refused.
        name: the ``PolyMesh``'s name when the mesh has no parts.

    Returns:
        the number of frames written.

    Raises:
        MissingPackageError: alembic3d is not installed (``pip install 'warp-skin[alembic]'``).
        UsageError: not a ``.abc`` path, no frames, a frame of the wrong point count, or frames that do
            not increase (or, without ``frame_numbers``, are not evenly spaced).
    """
    require("alembic3d", "alembic", "Alembic output")
    path = Path(path)
    if path.suffix.lower() != ".abc":
        raise UsageError(f"{path}: Alembic files end in .abc")
    fps = float(fps)
    frames = iter(frames)
    if frame_numbers is not None:
        pending = []
        numbers = frame_numbers = [float(f) for f in frame_numbers]
    else:  # the first two frames set a uniform sampling (the loop refuses any frame off it)
        pending = list(itertools.islice(frames, 2))
        numbers = [float(item[0]) for item in pending]
    for before, after in zip(numbers, numbers[1:], strict=False):  # before a time sampling is made of them
        if after <= before:
            raise UsageError(f"{path}: frame {after:g} after {before:g}: an Alembic cache's frames must increase")
    if not numbers:
        raise UsageError(f"{path}: no frames to write")
    sampling = _time_sampling(numbers, fps)
    with atomic_path(path) as temporary:
        count = _write(temporary, path, mesh, itertools.chain(pending, frames), sampling, fps, name, frame_numbers)
    return count


def _time_sampling(numbers: list, fps: float) -> tuple[str, float, float | list]:
    """("uniform", start seconds, step seconds) for evenly spaced frames (or one frame: a step of one
    frame), else ("acyclic", start, [every time])."""
    if len(numbers) < 2:
        return "uniform", numbers[0] / fps, 1.0 / fps
    step = numbers[1] - numbers[0]
    grid = numbers[0] + step * np.arange(len(numbers))
    if np.allclose(numbers, grid, rtol=0.0, atol=_FRAME_TOLERANCE):
        return "uniform", numbers[0] / fps, step / fps
    return "acyclic", numbers[0] / fps, [n / fps for n in numbers]


def _write(temporary: Path, path: Path, mesh, frames, sampling, fps: float, name: str, frame_numbers) -> int:
    """Write the archive at ``temporary`` (``path``'s, named in errors); every Alembic object is dropped
    before returning (the archive is finished and closed when its last reference goes)."""
    import alembic3d as abc

    archive = abc.Abc.CreateArchiveWithInfo(str(temporary), "warp_skin", "warp-skin point cache")
    kind, start, step = sampling
    if kind == "uniform":
        time_sampling = abc.AbcCoreAbstract.TimeSampling(step, start)
    else:
        vector = abc.AbcCoreAbstract.TimeVector()
        for seconds in step:
            vector.append(seconds)
        acyclic = abc.AbcCoreAbstract.TimeSamplingType(abc.AbcCoreAbstract.AcyclicFlag.kAcyclic)
        time_sampling = abc.AbcCoreAbstract.TimeSampling(acyclic, vector)
    index = archive.addTimeSampling(time_sampling)
    parts = [_Part(archive.getTop(), part_name, faces, first, count, index)
             for part_name, faces, first, count in _parts(mesh, name)]  # fmt: skip
    count, previous = 0, None
    for item in frames:
        number, points, extras = item if len(item) == 3 else (*item, {})
        number = float(number)
        if previous is not None and number <= previous:
            raise UsageError(f"{path}: frame {number:g} after {previous:g}: an Alembic cache's frames must increase")
        if frame_numbers is not None and (count >= len(frame_numbers) or number != frame_numbers[count]):
            raise UsageError(f"frame {number:g}: not the frame {count + 1} of frame_numbers")
        if frame_numbers is None and kind == "uniform" and count >= 1:
            expected = start * fps + count * step * fps
            if abs(number - expected) > _FRAME_TOLERANCE:
                raise UsageError(
                    f"frame {number:g}: not evenly spaced (expected {expected:g}); pass frame_numbers for "
                    "an acyclic time sampling"
                )
        points = np.asarray(points, dtype=np.float32)
        if points.shape != (len(mesh.points), 3):
            raise UsageError(f"frame {number:g}: {points.shape[0]} points for a mesh of {len(mesh.points)}")
        normals, velocities = extras.get("normals"), extras.get("velocities")
        if normals is not None:  # per-corner normals (an OBJ's vn) have no vertex-scope form
            normals = np.asarray(normals, dtype=np.float32) if len(normals) == len(points) else None
        if velocities is not None:
            velocities = np.asarray(velocities, dtype=np.float32)
        for part in parts:
            part.write(points, normals, velocities)
        previous = number
        count += 1
    if frame_numbers is not None and count != len(frame_numbers):
        raise UsageError(f"{count} frames written of the {len(frame_numbers)} in frame_numbers")
    del parts, archive
    return count


def _parts(mesh, name: str) -> list[tuple[str, np.ndarray, int, int]]:
    """(object name, its triangles in its own point numbers, first point, point count) per PolyMesh:
    the whole mesh, or one a part, named by the last element of the part's name (a prim path's), made
    unique among its siblings."""
    if not mesh.parts:
        ((_, first, count, faces),) = part_windows(mesh)
        return [(name, faces - first, first, count)]
    used, parts = set(), []
    for part_name, first, count, faces in part_windows(mesh):
        base = str(part_name).rstrip("/").split("/")[-1].strip() or "mesh"
        object_name, k = base, 1
        while object_name in used:
            object_name, k = f"{base}_{k}", k + 1
        used.add(object_name)
        parts.append((object_name, faces - first, first, count))
    return parts


class _Part:
    """One PolyMesh of the archive: points ``first .. first + count`` of the whole mesh's."""

    def __init__(self, parent, name: str, faces: np.ndarray, first: int, count: int, time_index: int):
        import alembic3d as abc
        import imath

        self.first, self.count = first, count
        self.schema = abc.AbcGeom.OPolyMesh(parent, name, time_index).getSchema()
        clockwise = np.ascontiguousarray(faces[:, [0, 2, 1]], dtype=np.int32).reshape(-1)
        self.indices = imath.IntArrayFromBuffer(clockwise)
        self.counts = imath.IntArrayFromBuffer(np.full(len(faces), 3, dtype=np.int32))
        self.written = 0

    def write(self, points: np.ndarray, normals: np.ndarray | None, velocities: np.ndarray | None) -> None:
        """One sample of this PolyMesh's window of the frame's float32 arrays [point_count, 3]."""
        import alembic3d as abc
        import imath

        window = slice(self.first, self.first + self.count)
        positions = imath.V3fArrayFromBuffer(np.ascontiguousarray(points[window]))
        if self.written == 0:
            sample = abc.AbcGeom.OPolyMeshSchemaSample(positions, self.indices, self.counts)
        else:  # the topology repeats from the first sample
            sample = abc.AbcGeom.OPolyMeshSchemaSample()
            sample.setPositions(positions)
        if normals is not None:
            values = imath.V3fArrayFromBuffer(np.ascontiguousarray(normals[window]))
            sample.setNormals(abc.AbcGeom.ON3fGeomParamSample(values, abc.AbcGeom.GeometryScope.kVertexScope))
        if velocities is not None:
            sample.setVelocities(imath.V3fArrayFromBuffer(np.ascontiguousarray(velocities[window])))
        self.schema.set(sample)
        self.written += 1


def read_alembic_cache(path, fps: float = 24.0) -> tuple[list[float], np.ndarray, np.ndarray]:
    """An Alembic cache's frames: every PolyMesh's points in world space (its parents' Xform samples
    applied, up to one that does not inherit), the meshes one after another in archive order, at the
    samples they share; a mesh of one sample holds still.

    Returns:
        (frame numbers = sample time x ``fps``, points [frames, point_count, 3] float64, triangles [T, 3]
        int64: the polygons fan-triangulated, their winding turned back counter-clockwise).

    Raises:
        FileFormatError: not an Alembic archive, no PolyMesh, meshes sampled differently, a changing
            point count (naming the mesh and sample).
    """
    require("alembic3d", "alembic", "reading Alembic caches")
    import alembic3d as abc

    from ..errors import FileFormatError

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    try:
        archive = abc.Abc.IArchive(str(path))
    except Exception as error:  # Alembic raises its own kinds
        raise FileFormatError(f"{path}: not an Alembic archive ({str(error).splitlines()[0][:200]})") from None
    meshes, stack = [], [archive.getTop()]
    while stack:
        node = stack.pop(0)
        if abc.AbcGeom.IPolyMesh.matches(node.getMetaData()):
            meshes.append(node)
        stack[:0] = [node.getChild(i) for i in range(node.getNumChildren())]
    if not meshes:
        raise FileFormatError(f"{path}: no PolyMesh to read points from")
    schemas = [abc.AbcGeom.IPolyMesh(m, abc.Abc.WrapExistingFlag.kWrapExisting).getSchema() for m in meshes]
    counts = {s.getNumSamples() for s in schemas} - {1}
    if len(counts) > 1:
        raise FileFormatError(f"{path}: meshes with {sorted(counts)} samples; a sequence needs one count")
    animated = next((s for s in schemas if s.getNumSamples() > 1), schemas[0])
    samples = animated.getNumSamples()
    times = [float(animated.getTimeSampling().getSampleTime(i)) for i in range(samples)]

    def world(node, time: float) -> np.ndarray:
        matrix = np.eye(4)
        parent = node.getParent()
        while parent is not None and parent.valid() and abc.AbcGeom.IXform.matches(parent.getMetaData()):
            schema = abc.AbcGeom.IXform(parent, abc.Abc.WrapExistingFlag.kWrapExisting).getSchema()
            value = schema.getValue(abc.Abc.ISampleSelector(time))
            matrix = matrix @ np.array(value.getMatrix(), dtype=np.float64).reshape(4, 4)  # Imath: row vectors
            if not value.getInheritsXforms():
                break
            parent = parent.getParent()
        return matrix

    frames, faces, offset = [], [], 0
    for node, schema in zip(meshes, schemas, strict=True):
        rows, first_counts = [], None
        for index in range(samples):
            # By time: a Python int would be taken for a time in seconds, not a sample index.
            value = schema.getValue(abc.Abc.ISampleSelector(float(times[index])))
            points = np.array(value.getPositions(), dtype=np.float64).reshape(-1, 3)
            if rows and len(points) != len(rows[0]):
                raise FileFormatError(
                    f"{path}: {node.getFullName()}: {len(points)} points at sample {index}, {len(rows[0])} at 0 "
                    "(a changing topology)"
                )
            if first_counts is None:
                first_counts = np.array(value.getFaceCounts(), dtype=np.int64)
                corners = np.array(value.getFaceIndices(), dtype=np.int64)
            matrix = world(node, times[index])
            rows.append(points @ matrix[:3, :3] + matrix[3, :3])
        starts = np.concatenate([[0], np.cumsum(first_counts)[:-1]]) if len(first_counts) else np.zeros(0, np.int64)
        for start, count in zip(starts, first_counts, strict=True):
            if count >= 3:
                polygon = np.roll(corners[start : start + count][::-1], 1)  # Alembic's clockwise, turned back
                fan = np.stack([np.full(count - 2, polygon[0]), polygon[1:-1], polygon[2:]], axis=1)
                faces.append(fan + offset)
        frames.append(np.stack(rows))
        offset += len(rows[0])
    numbers = [round(t * fps, 6) for t in times]
    return numbers, np.concatenate(frames, axis=1), np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
