"""The hostile inputs of the reliability issue, one class at a time: each gives one line naming the fault,
exit 2, and writes nothing (the hypothesis fuzzers in test_fuzz.py cover the same readers at random)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from helpers import ROBOT, ROOT, assert_one_line_error, run_cli, shared_asset
from reference import lbs_vectorized

import warp_skin as ws
from warp_skin import demo

RIG = json.loads((ROOT / "examples" / "arm_rig.json").read_text())
pytestmark = pytest.mark.slow  # a subprocess a case


@pytest.fixture
def arm(tmp_path):
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=11, segments=6))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    ws.save_capture(capture, tmp_path / "cap.json")
    ws.save_pose(tmp_path / "pose.json", dict(zip(capture.paths, demo.arm_region_xforms(30.0), strict=True)))
    (tmp_path / "keep.ply").write_text("precious")
    return tmp_path, mesh, capture


def write_json(folder, name, document):
    (folder / name).write_text(json.dumps(document))
    return name


def capture_document(folder):
    return json.loads((folder / "cap.json").read_text())


def rig_with(change):
    document = json.loads(json.dumps(RIG))
    change(document)
    return document


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d: {**d, "pCaptPath": None}, "pCaptPath: expected a list of strings, got null"),
        (lambda d: {**d, "pCaptPath": 5}, "pCaptPath: expected a list of strings, got 5"),
        (lambda d: {**d, "pCaptFrame": []}, "pCaptFrame: expected a number, got []"),
        (
            lambda d: {**d, "pCapt": [[0, 1e39]] * len(d["pCapt"])},
            "pCapt[0][1]: 1e+39 is not a finite number within float32's range",
        ),
        (
            lambda d: {**d, "pCaptData": [1e300] + d["pCaptData"][1:]},
            "pCaptData[0]: 1e+300 is not a finite number within float32's range",
        ),
        (lambda d: {**d, "pCapt": [*d["pCapt"][:-1], [0, "a"]]}, 'pCapt[{last}][1]: expected a number, got "a"'),
        (lambda d: {**d, "pCapt": [*d["pCapt"][:-1], [0]]}, "pCapt[{last}]: 1 values; expected a multiple of 2"),
        (lambda d: {**d, "pCapt": [*d["pCapt"][:-1], [0.5, 1]]}, "pCapt[{last}][0]: region 0.5 is not a region"),
        (lambda d: {**d, "pCaptPath": [*d["pCaptPath"][:-1], 7]}, "pCaptPath[{regions}]: expected a string, got 7"),
        (lambda d: {**d, "pCaptData": d["pCaptData"][:-1] + [True]}, "pCaptData[{data}]: expected a number, got true"),
    ],
    ids=[
        "paths null",
        "paths 5",
        "frame []",
        "weight 1e39",
        "rest matrix 1e300",
        "a string weight",
        "half a pair",
        "fractional region",
        "a number path",
        "a boolean in pCaptData",
    ],  # fmt: skip
)
def test_bad_capture_files(arm, make, match):
    folder, _, _ = arm
    document = capture_document(folder)
    name = write_json(folder, "bad.json", make(document))
    result = run_cli("deform", "arm.obj", "--capture", name, "--pose", "pose.json", "-o", "keep.ply", cwd=folder)
    where = {"last": len(document["pCapt"]) - 1, "regions": len(document["pCaptPath"]) - 1}
    assert_one_line_error(result, match.format(**where, data=len(document["pCaptData"]) - 1))
    assert (folder / "keep.ply").read_text() == "precious"


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda r: r["bones"][1].__setitem__("parent", ["upper"]), "bones[1].parent: expected a bone name or null"),
        (lambda r: r["channels"][0].__setitem__("keys", [["a", "b"]]), "channels[0].keys: expected numbers"),
        (lambda r: r["bones"][0].__setitem__("t", ["a", 0, 0]), "bones[0].t: expected numbers"),
        (lambda r: r["bones"][0].__setitem__("regions", 5), "bones[0].regions: expected a list of regions"),
        (lambda r: r.__setitem__("fps", 0), "fps: 0 (a positive number)"),
    ],
    ids=["parent list", "keys strings", "t string", "regions 5", "fps 0"],
)
def test_bad_rig_files(arm, change, match):
    folder, _, _ = arm
    name = write_json(folder, "rig.json", rig_with(change))
    result = run_cli("animate", "arm.obj", "--capture", "cap.json", "--rig", name, "-o", "out.$F.ply", cwd=folder)
    assert_one_line_error(result, match)
    assert not list(folder.glob("out.*"))


def test_bad_pose_files_and_deep_json(arm):
    folder, _, _ = arm
    write_json(folder, "frames5.json", {"frames": 5})
    assert_one_line_error(
        run_cli("deform", "arm.obj", "--capture", "cap.json", "--pose", "frames5.json", "-o", "x.ply", cwd=folder),
        "frames: expected {frame: pose} or a list of poses, got 5",
    )
    (folder / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    assert_one_line_error(
        run_cli("deform", "arm.obj", "--capture", "deep.json", "--pose", "pose.json", "-o", "x.ply", cwd=folder),
        "deep.json: JSON nested too deeply",
    )
    assert not (folder / "x.ply").exists()


def test_values_beyond_float32_in_a_mesh(arm):
    folder, _, _ = arm
    text = (folder / "arm.obj").read_text().replace("v 0.15 0 0", "v 1e300 0 0", 1)
    (folder / "huge.obj").write_text(text)
    assert_one_line_error(
        run_cli("deform", "huge.obj", "--capture", "cap.json", "--pose", "pose.json", "-o", "keep.ply", cwd=folder),
        "rest_points: 1e+300 is beyond float32's range",
    )
    assert (folder / "keep.ply").read_text() == "precious"


@pytest.mark.parametrize(
    "options, match",
    [
        (["--frames", "1-1000000000"], "--frames: '1-1000000000' is 1,000,000,000 frames; at most 10,000,000"),
        (["--group", "0-100000000000"], "--group: point 100000000000 is out of range for 66 points"),
        (["--batch", "0"], "--batch: 0 (at least 1)"),
        (["--batch", "-5"], "--batch: -5 (at least 1)"),
        (["--fps", "0"], "--fps: 0 (a positive number)"),
        (["--fps", "nan"], "--fps: nan (a positive number)"),
        (["--fps", "-24"], "--fps: -24 (a positive number)"),
    ],
)
def test_limits_and_options(arm, options, match):
    folder, _, _ = arm
    write_json(folder, "rig.json", RIG)
    capture = ws.capture_regions(ws.load_mesh(folder / "arm.obj").points, ws.Rig.load(folder / "rig.json"))
    ws.save_capture(capture, folder / "rigcap.json")
    result = run_cli(
        "animate", "arm.obj", "--capture", "rigcap.json", "--rig", "rig.json", "-o", "o.$F4.ply", *options, cwd=folder
    )
    assert_one_line_error(result, match)
    assert not list(folder.glob("o.*"))


def test_a_long_bone_chain_listed_child_first():
    chain = {"bones": [{"name": f"b{i}", "parent": f"b{i + 1}" if i < 1499 else None} for i in range(1500)]}
    rig = ws.Rig.from_json(chain)
    assert [b.name for b in rig.bones][:2] == ["b1499", "b1498"] and rig.region_xforms(1.0).shape == (1500, 4, 4)


def test_ascii_ply_written_by_trimesh_deforms(arm):
    import trimesh

    folder, mesh, capture = arm
    shape = trimesh.Trimesh(vertices=mesh.points, faces=mesh.faces, process=False)
    (folder / "ascii.ply").write_bytes(trimesh.exchange.ply.export_ply(shape, encoding="ascii"))
    result = run_cli(
        "deform", "ascii.ply", "--capture", "cap.json", "--pose", "pose.json", "-o", "bent.ply", cwd=folder
    )
    assert result.returncode == 0, result.stderr
    pose = demo.arm_region_xforms(30.0)
    expected = lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, pose)
    np.testing.assert_allclose(ws.load_mesh(folder / "bent.ply").points, expected, atol=1e-5)


def test_long_output_names_and_plain_permissions(arm):
    folder, _, _ = arm
    name = "b" * 250 + ".ply"  # 254 characters: legal, and the temporary name must fit too
    result = run_cli("deform", "arm.obj", "--capture", "cap.json", "--pose", "pose.json", "-o", name, cwd=folder)
    assert result.returncode == 0, result.stderr
    umask = os.umask(0)
    os.umask(umask)
    assert (folder / name).stat().st_mode & 0o777 == 0o666 & ~umask


def test_an_atomic_write_makes_its_file_and_leaves_nothing_else(tmp_path):
    from warp_skin.atomic import atomic_path

    target = tmp_path / "cache.0001.abc"
    target.write_bytes(b"earlier output")
    with atomic_path(target) as temporary:
        # No file is there yet: the writer creates one (a truncated file is written out as it closes).
        assert not temporary.exists() and temporary.name == target.name and temporary.parent.parent == tmp_path
        temporary.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == [target.name]
    with pytest.raises(RuntimeError, match="writer failed"), atomic_path(target) as temporary:
        temporary.write_bytes(b"partial")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == [target.name]


def one_key_short(gltf):
    """The first clip's first rotation sampler loses its last output key."""
    animation = gltf.animations[0]
    channel = next(c for c in animation.channels if c.target.path == "rotation")
    gltf.accessors[animation.samplers[channel.sampler].output].count -= 1


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda g: g.nodes[0].children.append(9999), "nodes[0].children: node 9999 does not exist"),
        (lambda g: setattr(next(n for n in g.nodes if n.skin is not None), "skin", 7), "skin 7 of 2 does not exist"),
        (one_key_short, "a rotation sampler has"),
    ],
    ids=["child 9999", "skin 7 of 2", "one key short"],
)
def test_bad_gltf_files(tmp_path, mutate, match):
    pygltflib = pytest.importorskip("pygltflib", reason="the gltf extra")
    gltf = pygltflib.GLTF2().load(str(shared_asset(ROBOT, "pygltflib", "gltf")))
    mutate(gltf)
    gltf.save(str(tmp_path / "bad.glb"))
    result = run_cli("animate", "bad.glb", "--animation", gltf.animations[0].name, "-o", "o.$F4.ply", cwd=tmp_path)
    assert_one_line_error(result, match)
    assert not list(tmp_path.glob("o.*"))


def test_a_nan_key_stops_a_sequence_before_its_first_frame(tmp_path):
    pygltflib = pytest.importorskip("pygltflib", reason="the gltf extra")
    gltf = pygltflib.GLTF2().load(str(shared_asset(ROBOT, "pygltflib", "gltf")))
    animation = gltf.animations[0]
    channel = next(c for c in animation.channels if c.target.path == "translation")
    accessor = gltf.accessors[animation.samplers[channel.sampler].output]
    view = gltf.bufferViews[accessor.bufferView]
    blob = bytearray(gltf.binary_blob())
    last = (view.byteOffset or 0) + (accessor.byteOffset or 0) + 12 * (accessor.count - 1)
    blob[last : last + 4] = np.float32(np.nan).tobytes()  # the clip's last translation key
    gltf.set_binary_blob(bytes(blob))
    gltf.save(str(tmp_path / "nan.glb"))
    for chunked in ([], ["--chunk", "2"]):  # in one run, and in chunks (the whole range checked up front)
        result = run_cli("animate", "nan.glb", "--animation", animation.name, "-o", "o.$F4.ply", *chunked, cwd=tmp_path)
        assert_one_line_error(result, "a translation sampler holds NaN")  # refused as the file is read
        assert not list(tmp_path.glob("o.*"))  # no frame written, not the first
