"""Alembic caches (``.abc``, the ``alembic`` extra): written by ``write_alembic`` / ``animate -o x.abc``,
read back with the Alembic library itself (alembic3d's bindings of Alembic 1.8), checked against the
arrays given, the float64 skinning reference and the format's rules (Ogawa, clockwise polygons, sample
times in seconds, per-sample bounds)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import assert_one_line_error, run_cli
from reference import lbs

import warp_skin as ws
from warp_skin.io.alembic import write_alembic

abc = pytest.importorskip("alembic3d", reason="alembic3d is not installed (the alembic extra)")


def read_archive(path):
    """{object name: {"times": [s], "positions": [[N, 3]], "normals": [...], "velocities": [...],
    "indices": [F*3], "counts": [F], "bounds": [(min, max)]}} for every PolyMesh under the top."""
    archive = abc.Abc.IArchive(str(path))
    near = abc.Abc.ISampleSelector.TimeIndexType.kNearIndex
    meshes = {}
    top = archive.getTop()
    for child in top.children:
        assert abc.AbcGeom.IPolyMesh.matches(child.getMetaData()), child.getName()
        schema = abc.AbcGeom.IPolyMesh(top, child.getName()).getSchema()
        sampling = schema.getTimeSampling()
        times = [sampling.getSampleTime(i) for i in range(schema.getNumSamples())]
        record = {"times": times, "positions": [], "normals": [], "velocities": [], "bounds": []}
        normals_param, velocities = schema.getNormalsParam(), schema.getVelocitiesProperty()
        for seconds in times:
            selector = abc.Abc.ISampleSelector(seconds, near)
            sample = schema.getValue(selector)
            record["positions"].append(np.array(sample.getPositions(), dtype=np.float64))
            box = sample.getSelfBounds()
            record["bounds"].append((np.array(box.min()), np.array(box.max())))
            if normals_param.valid():
                record["normals"].append(np.array(normals_param.getExpandedValue(selector).getVals()))
                record["normals_scope"] = normals_param.getScope()
            if velocities.valid():
                record["velocities"].append(np.array(velocities.getValue(selector)))
        first = schema.getValue(abc.Abc.ISampleSelector(times[0], near))
        record["indices"] = np.array(first.getFaceIndices())
        record["counts"] = np.array(first.getFaceCounts())
        meshes[child.getName()] = record
    return meshes


def tetrahedron():
    """A closed tetrahedron with counter-clockwise (outward) triangles, and its outward point normals."""
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    normals = points - points.mean(axis=0)
    return ws.Mesh(points=points, faces=faces), normals / np.linalg.norm(normals, axis=1, keepdims=True)


def test_frames_come_back_as_given_with_clockwise_faces(tmp_path, rng):
    mesh, normals = tetrahedron()
    frames = [mesh.points + rng.normal(scale=0.01, size=(4, 3)) + i for i in range(5)]
    velocities = [rng.normal(size=(4, 3)) for _ in frames]
    items = [
        (float(i + 1), p, {"normals": normals, "velocities": v})
        for i, (p, v) in enumerate(zip(frames, velocities, strict=True))
    ]
    assert write_alembic(tmp_path / "t.abc", mesh, iter(items), fps=25.0) == 5
    assert (tmp_path / "t.abc").read_bytes()[:5] == b"Ogawa"
    (record,) = read_archive(tmp_path / "t.abc").values()
    np.testing.assert_allclose(record["times"], [(i + 1) / 25.0 for i in range(5)])
    for i, points in enumerate(frames):
        np.testing.assert_allclose(record["positions"][i], points, atol=1e-6)
        np.testing.assert_allclose(record["velocities"][i], velocities[i], atol=1e-6)
        np.testing.assert_allclose(record["normals"][i], normals, atol=1e-6)
        np.testing.assert_allclose(record["bounds"][i][0], points.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(record["bounds"][i][1], points.max(axis=0), atol=1e-6)
    assert str(record["normals_scope"]).endswith("kVertexScope")
    assert (record["counts"] == 3).all()
    # Alembic winds polygons clockwise: the right-hand normal of each stored triangle points inward.
    corners = record["positions"][0][record["indices"].reshape(-1, 3)]
    right_hand = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    outward = corners.mean(axis=1) - record["positions"][0].mean(axis=0)
    assert (np.einsum("ij,ij->i", right_hand, outward) < 0).all()
    assert sorted(map(tuple, np.sort(record["indices"].reshape(-1, 3), axis=1))) == sorted(
        map(tuple, np.sort(mesh.faces, axis=1))
    )


def test_uneven_frames_get_an_acyclic_sampling_and_the_rest_are_refused(tmp_path):
    mesh, _ = tetrahedron()
    numbers = [1.0, 2.0, 2.5, 7.0]
    items = [(f, mesh.points * f) for f in numbers]
    write_alembic(tmp_path / "a.abc", mesh, iter(items), fps=24.0, frame_numbers=numbers)
    (record,) = read_archive(tmp_path / "a.abc").values()
    np.testing.assert_allclose(record["times"], np.array(numbers) / 24.0)
    for f, positions in zip(numbers, record["positions"], strict=True):
        np.testing.assert_allclose(positions, mesh.points * f, atol=1e-5)
    with pytest.raises(ws.UsageError, match="frame 2.5: not evenly spaced"):
        write_alembic(tmp_path / "b.abc", mesh, iter(items), fps=24.0)
    with pytest.raises(ws.UsageError, match="frames must increase"):
        write_alembic(tmp_path / "c.abc", mesh, iter(items[::-1]), fps=24.0)
    with pytest.raises(ws.UsageError, match="3 points for a mesh of 4"):
        write_alembic(tmp_path / "d.abc", mesh, iter([(1.0, mesh.points[:3])]))
    with pytest.raises(ws.UsageError, match="end in .abc"):
        write_alembic(tmp_path / "e.usd", mesh, iter(items))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.abc"]  # nothing partial left behind


def test_each_part_is_a_polymesh_with_its_own_points(tmp_path, rng):
    one, _ = tetrahedron()
    mesh = ws.Mesh(
        points=np.concatenate([one.points, one.points + 5.0]),
        faces=np.concatenate([one.faces, one.faces + 4]),
        parts=[("/Root/Body", 4), ("/Root/Body", 4)],
    )
    points = mesh.points + rng.normal(scale=0.01, size=mesh.points.shape)
    write_alembic(tmp_path / "p.abc", mesh, iter([(1.0, points), (2.0, points + 1)]))
    meshes = read_archive(tmp_path / "p.abc")
    assert sorted(meshes) == ["Body", "Body_1"]
    np.testing.assert_allclose(meshes["Body_1"]["positions"][1], points[4:] + 1, atol=1e-6)
    assert meshes["Body_1"]["indices"].max() == 3  # each PolyMesh numbers its own points


def test_animate_writes_the_skinned_frames(arm_rig_files):
    folder, rig, capture = arm_rig_files
    result = run_cli("animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-6",
                     "-o", "out/arm.abc", "--velocities", "--fps", "30", cwd=folder)  # fmt: skip
    assert result.returncode == 0, result.stderr
    (record,) = read_archive(folder / "out" / "arm.abc").values()
    np.testing.assert_allclose(record["times"], np.arange(1, 7) / 30.0)
    rest = ws.load_mesh(folder / "arm.obj").points
    for i, frame in enumerate(range(1, 7)):
        expected = lbs(rest, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(frame))
        np.testing.assert_allclose(record["positions"][i], expected, atol=1e-4 * max(1.0, np.abs(expected).max()))
    # central differences of the frames written, in units per second
    positions = np.array(record["positions"])
    np.testing.assert_allclose(record["velocities"][2], (positions[3] - positions[1]) * 30.0 / 2.0, atol=1e-2)
    assert len(record["normals"]) == 6


def test_alembic_outputs_are_refused_where_they_cannot_be_written(arm_rig_files):
    folder, _, _ = arm_rig_files
    chunked = run_cli("animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-4",
                      "-o", "arm.abc", "--chunk", "2", cwd=folder)  # fmt: skip
    assert_one_line_error(chunked, "an Alembic cache is one file written in order")
    # Without the extra: one line naming it, exit 2, nothing written.
    script = (
        "import sys; sys.modules['alembic3d'] = None; from warp_skin.cli import main; "
        "sys.exit(main(['animate', 'arm.obj', '--capture', 'cap.npz', '--rig', 'rig.json', '--frames', '1-4', "
        "'-o', 'out/arm.abc']))"
    )
    missing = subprocess.run([sys.executable, "-c", script], cwd=folder, capture_output=True, text=True)
    assert_one_line_error(missing, "pip install 'warp-skin[alembic]'")
    assert not (folder / "out").exists()
