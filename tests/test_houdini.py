"""Houdini geometry files: the SideFX Labs sample, round trips through every format, files written by hand
in the documented layout, KineFX skeleton poses, the command line and bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import SHARED_ASSETS, assert_one_line_error, hand_written_geo, run_cli, shared_asset
from reference import lbs_vectorized, random_affine

import warp_skin as ws
from warp_skin import demo
from warp_skin.io import houdini

SAMPLE = SHARED_ASSETS / "houdini" / "grid_capture.bgeo.sc"
FORMATS = ["bgeo.sc", "bgeo", "geo", "geo.gz", "bgeo.gz"]


@pytest.fixture(scope="module")
def sample():
    return ws.load_mesh(shared_asset(SAMPLE, "blosc", "houdini"))


def test_the_sample_reads_as_houdini_wrote_it(sample):
    capture = sample.capture
    assert sample.point_count == 2508 and sample.houdini.vertex_count == 9628
    starts, counts = sample.houdini.polygons()
    assert len(counts) == 2407 and set(counts.tolist()) == {4} and sample.faces.shape == (2 * 2407, 3)
    assert capture.region_count == 100 and capture.max_influences == 19
    assert capture.paths == [f"point{i}" for i in range(100)]
    np.testing.assert_allclose(capture.weight_sums(), 1.0, atol=1e-6)
    assert capture.frame == 10.0 and capture.skel_root == ""
    # pCaptData's 16 floats are a row-vector matrix: translation in the last row, last column (0, 0, 0, 1).
    np.testing.assert_array_equal(capture.rest_inverse[:, :3, 3], 0.0)
    np.testing.assert_array_equal(capture.rest_inverse[:, 3, 3], 1.0)
    np.testing.assert_array_equal(capture.region_shapes, 1.0)
    assert len(sample.houdini.attribute_names("point")) == 27
    # Each point sits near the origin of its heaviest region's rest space (the grid is flat in local y).
    local = np.einsum("ni,nij->nj", np.c_[sample.points, np.ones(2508)], capture.rest_inverse[capture.indices[:, 0]])
    assert np.abs(local[:, 1]).mean() < 0.01


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip_changes_only_what_was_changed(sample, tmp_path, suffix):
    moved = sample.points + np.array([0.0, 1.5, 0.0])
    path = tmp_path / f"skin.{suffix}"
    ws.save_mesh(path, sample, moved)
    again = ws.load_mesh(path)
    np.testing.assert_allclose(again.points, moved.astype(np.float32), atol=0)
    original, written = sample.houdini, again.houdini
    assert written.attribute_names("point") == original.attribute_names("point")
    for klass in ("point", "primitive", "detail"):
        for name in original.attribute_names(klass):
            kind = original.attribute(klass, name)[0].get("type")
            if name == "P" or kind == "indexpair":
                continue
            if kind == "numeric":
                np.testing.assert_array_equal(written.numeric(klass, name), original.numeric(klass, name))
            elif kind == "string":
                assert written.string(klass, name) == original.string(klass, name)
    assert written.tree.get("pointgroups") == original.tree.get("pointgroups")
    for field in ("indices", "weights", "rest_inverse", "region_shapes"):
        np.testing.assert_array_equal(getattr(again.capture, field), getattr(sample.capture, field))
    assert again.capture.paths == sample.capture.paths and again.capture.frame == 10.0


def test_obj_and_capture_make_a_houdini_file_from_scratch(tmp_path):
    pytest.importorskip("blosc", reason="the houdini extra (blosc) is not installed")
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=11, segments=6))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    for suffix in FORMATS:
        path = tmp_path / f"arm.{suffix}"
        ws.save_mesh(path, mesh, capture=capture)
        again = ws.load_mesh(path)
        np.testing.assert_allclose(again.points, mesh.points, atol=1e-6)
        # The quads were fan-triangulated on the way in: the same triangles come back.
        np.testing.assert_array_equal(again.faces, mesh.faces)
        np.testing.assert_array_equal(again.capture.indices, capture.indices)
        np.testing.assert_allclose(again.capture.weights, capture.weights)
        np.testing.assert_allclose(again.capture.rest_inverse, capture.rest_inverse, atol=1e-6)
        assert again.capture.paths == capture.paths and again.capture.skel_root == "/obj"
        assert ws.load_capture(path).paths == capture.paths
    ascii_tree = json.loads((tmp_path / "arm.geo").read_text())
    assert ascii_tree[0::2][:5] == ["fileversion", "hasindex", "pointcount", "vertexcount", "primitivecount"]


def skeleton_file(path, names, xforms):
    """A KineFX skeleton: one point per joint with name, transform (3x3) and P."""
    geometry = houdini.GeometryFile.from_mesh(xforms[:, 3, :3], np.zeros((0, 3), dtype=np.int64))
    geometry.set_numeric("point", "transform", xforms[:, :3, :3].reshape(-1, 9).astype(np.float32))
    geometry.set_string("point", "name", names)
    houdini.write_geometry(path, geometry)


def test_kinefx_skeleton_poses_and_the_command_line(sample, tmp_path, rng):
    capture = sample.capture
    frames = {}
    for frame in (1, 2):
        # Rigid transforms near each region's rest pose, as an animated skeleton gives them.
        wiggle = np.stack([random_affine(rng, scale=(0.9, 1.1)) for _ in range(100)])
        xforms = np.linalg.inv(capture.rest_inverse) @ wiggle
        xforms[:, :3, 3], xforms[:, 3, 3] = 0.0, 1.0
        names = list(reversed(capture.paths))  # joints in any order, matched by name
        skeleton_file(tmp_path / f"skel.{frame:04d}.bgeo.sc", names, xforms[::-1])
        frames[frame] = xforms
    pose = ws.load_pose(tmp_path / "skel.0001.bgeo.sc", capture=capture)
    np.testing.assert_allclose(capture.resolve_xforms(pose.xforms), frames[1], atol=1e-5)
    result = run_cli(
        "deform", SAMPLE, "--pose", "skel.$F4.bgeo.sc", "--frames", "1-2", "-o", "out/skin.$F4.bgeo.sc",
        "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    for frame in (1, 2):
        written = ws.load_mesh(tmp_path / "out" / f"skin.{frame:04d}.bgeo.sc")
        expected = lbs_vectorized(
            sample.points, capture.indices, capture.weights, capture.rest_inverse, frames[frame].astype(np.float32)
        )
        np.testing.assert_allclose(written.points, expected, atol=2e-4 * max(1.0, np.abs(expected).max()))
        assert written.houdini.attribute_names("point") == sample.houdini.attribute_names("point")
        np.testing.assert_array_equal(written.capture.indices, capture.indices)
    skeleton_file(tmp_path / "short.bgeo", capture.paths[:98], frames[1][:98])
    assert_one_line_error(
        run_cli("deform", SAMPLE, "--pose", "short.bgeo", "-o", "x.bgeo", cwd=tmp_path),
        "short.bgeo: no joint for region 'point98', 'point99'",
    )
    info = run_cli("info", SAMPLE, "--json", cwd=tmp_path)
    assert info.returncode == 0 and json.loads(info.stdout)["regions"] == 100
    converted = run_cli("convert", SAMPLE, "-o", "skin.ply", cwd=tmp_path)
    assert converted.returncode == 0, converted.stderr
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "skin.ply").points, sample.points, atol=1e-6)
    ws.save_capture(capture, tmp_path / "cap.npz")
    back = run_cli("convert", "skin.ply", "--capture", "cap.npz", "-o", "back.bgeo.sc", cwd=tmp_path)
    assert back.returncode == 0, back.stderr
    np.testing.assert_array_equal(ws.load_mesh(tmp_path / "back.bgeo.sc").capture.indices, capture.indices)


def damaged(tmp_path, name, mutate):
    path, *_ = hand_written_geo(tmp_path)
    tree = json.loads(path.read_text())
    mutate(tree)
    target = tmp_path / name
    target.write_text(json.dumps(tree))
    return target


def point_attribute(tree, name):
    attributes = tree[tree.index("attributes") + 1]
    for header, body in attributes[1]:
        if header[header.index("name") + 1] == name:
            return body
    raise KeyError(name)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda t: t.__setitem__(3, 9), "2 page flags for 3 pages"),
        (
            lambda t: point_attribute(t, "boneCapture")[-1][0]["tuples"].__setitem__(2, [float("nan")]),
            "point 2 has a NaN",
        ),
        (lambda t: point_attribute(t, "boneCapture")[7]["rawpagedata"].__setitem__(0, 5), "names region 5 of 2"),
        (lambda t: t[t.index("primitives") + 1][0][0].__setitem__(1, "NURBSCurve"), "unsupported primitive type"),
        (lambda t: point_attribute(t, "P")[-1]["rawpagedata"].pop(), "16 values of paged data"),
        (lambda t: t[t.index("attributes") + 1][1][0].pop(), "point attribute 0: not a header and a body"),
    ],
    ids=["page count", "nan weight", "region index", "primitive type", "short pages", "no body"],
)
def test_bad_files_give_one_line_errors(tmp_path, mutate, match):
    path = damaged(tmp_path, "bad.geo", mutate)
    with pytest.raises(ws.FileFormatError, match=match) as caught:
        ws.load_mesh(path)
    assert str(caught.value).startswith(f"{path}: ")


def test_truncated_and_foreign_binary_files(sample, tmp_path):
    ws.save_mesh(tmp_path / "good.bgeo", sample)
    data = (tmp_path / "good.bgeo").read_bytes()
    (tmp_path / "cut.bgeo").write_bytes(data[: len(data) // 2])
    with pytest.raises(ws.FileFormatError, match=r"cut.bgeo: truncated .*at byte \d+"):
        ws.load_mesh(tmp_path / "cut.bgeo")
    (tmp_path / "cut.bgeo.sc").write_bytes(SAMPLE.read_bytes()[:-40])
    with pytest.raises(ws.FileFormatError, match="cut.bgeo.sc: not a blosc container"):
        ws.load_mesh(tmp_path / "cut.bgeo.sc")
    (tmp_path / "text.bgeo").write_bytes(b"\x7fNSJx")
    with pytest.raises(ws.FileFormatError, match="text.bgeo: bad binary JSON magic at byte 1"):
        ws.load_mesh(tmp_path / "text.bgeo")
    (tmp_path / "p.json").write_text('{"xforms": {}}')  # the pose file is there: the mesh is at fault
    before = sorted(p.name for p in tmp_path.iterdir())
    assert_one_line_error(
        run_cli("deform", "cut.bgeo", "--pose", "p.json", "-o", "x.bgeo.sc", cwd=tmp_path), "cut.bgeo: truncated"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.parametrize("source", ["arm", "rbd_strips_5chunks.bgeo.sc"])
def test_sc_chunks_taken_from_the_last_file_give_the_same_bytes(tmp_path, source):
    # A sequence's frames: chunks whose raw bytes did not change (the topology, a Houdini file's other
    # attributes) take the last file's compressed bytes. Frame 2 written after frames 0 and 1 must be the
    # very file frame 2 gives on its own (a fresh thread: nothing to take), and read back as written.
    # Sources: the arm built here (76,800 points, 4 chunks) and a SideFX file of 5 chunks.
    pytest.importorskip("blosc", reason="blosc is not installed (the houdini extra)")
    import threading

    if source == "arm":
        (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=1200, segments=64))
        mesh = ws.load_mesh(tmp_path / "arm.obj")
    else:
        mesh = ws.load_mesh(shared_asset(SHARED_ASSETS / "houdini" / source, "blosc", "houdini"))
    frames = [mesh.points + 0.25 * i for i in range(3)]
    for i, points in enumerate(frames):
        ws.save_mesh(tmp_path / f"seq.{i}.bgeo.sc", mesh, points)
    alone = threading.Thread(target=ws.save_mesh, args=(tmp_path / "alone.bgeo.sc", mesh, frames[2]))
    alone.start()
    alone.join()
    assert (tmp_path / "seq.2.bgeo.sc").read_bytes() == (tmp_path / "alone.bgeo.sc").read_bytes()
    from warp_skin.io.houdini import bjson, container

    raw = bjson._BinaryWriter()
    raw.value(bjson.Flat(houdini.read_geometry(tmp_path / "seq.2.bgeo.sc").tree))
    assert len(raw.bytes()) > 3 * container._SC_CHUNK  # several chunks, most of them reused
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "seq.2.bgeo.sc").points, frames[2], atol=1e-5)
