"""Skinned characters out as glTF (``export_gltf``, ``warp-skin export -o x.glb``), checked apart from the
writer: the file posed by the specification's arithmetic (tests/gltf_spec.py) against float64 references,
against three.js's positions of the source asset, against ``UsdSkel.BakeSkinning`` of the source stage,
read back by warp_skin's reader, and run through Khronos' validator and three.js where tools/node_modules
holds them."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from helpers import ROBOT, ROOT, SHARED_ASSETS, assert_one_line_error, random_case, run_cli, shared_asset
from reference import lbs_vectorized, random_capture_arrays, random_rigid

import warp_skin as ws
from warp_skin import demo
from warp_skin.io import houdini
from warp_skin.io.files import Pose
from warp_skin.pipeline.animation import GltfSource, PoseSequenceSource, UsdSource

pytest.importorskip("pygltflib", reason="pygltflib is not installed (the gltf extra)")
from gltf_spec import SpecFile  # noqa: E402

RIG = ROOT / "examples" / "arm_rig.json"
USD = SHARED_ASSETS / "usd"
NODE_MODULES = ROOT / "tools" / "node_modules"


def scaled_poses(rng, capture, frames, scaled=True) -> dict:
    """Region world transforms a frame: each region's rest world transform moved by a rigid motion, and
    (``scaled``) by a per-region scale that changes along the frames, applied first (no shear)."""
    rest_world = np.linalg.inv(capture.rest_inverse)
    poses = {}
    for f in frames:
        xforms = {}
        for r, path in enumerate(capture.paths):
            scale = np.diag([1.0 + 0.1 * np.sin(f + r), 1.0 + 0.05 * f / len(frames), 1.0, 1.0])
            xforms[path] = (scale if scaled else np.eye(4)) @ rest_world[r] @ random_rigid(rng)
        poses[f] = Pose(xforms=xforms, object_xform=None)
    return poses


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_more_than_four_influences_pose_as_the_reference(tmp_path, rng, suffix):
    """K = 6 (JOINTS_0/1, WEIGHTS_0/1), changing scales, unweighted points: the file posed by the spec and
    read back by warp_skin equal the float64 reference at every frame."""
    capture, points, _, _, _ = random_case(rng, 400, 6, 10)
    mesh = ws.Mesh(points=points, faces=np.arange(120).reshape(-1, 3))
    frames = [1.0, 2.0, 3.0, 4.0]
    poses = scaled_poses(rng, capture, frames)
    path = tmp_path / f"many{suffix}"
    report = ws.export_gltf(PoseSequenceSource(mesh, capture, poses, name="many"), path, fps=10.0)
    assert report.clips == {"animation": frames}
    spec = SpecFile(path)
    assert {"JOINTS_1", "WEIGHTS_1"} <= {
        k for k, v in vars(spec.gltf.meshes[0].primitives[0].attributes).items() if v is not None
    }
    size = np.ptp(points, axis=0).max()
    asset = ws.load_gltf(path)
    for key, frame in enumerate(frames):
        xforms = np.stack([poses[frame].xforms[p] for p in capture.paths])
        expected = lbs_vectorized(points, capture.indices, capture.weights, capture.rest_inverse, xforms)
        np.testing.assert_allclose(spec.posed("animation", key)[report.meshes[0]], expected, atol=1e-5 * size)
        ours = asset.meshes[0]
        read_back = lbs_vectorized(
            ours.rest_points, ours.capture.indices, ours.capture.weights, ours.capture.rest_inverse,
            ours.region_xforms("animation", key / 10.0),
        )  # fmt: skip
        np.testing.assert_allclose(read_back, expected, atol=1e-5 * size)


def test_robot_exported_poses_as_threejs_posed_the_source(tmp_path):
    """RobotExpressive's 19 meshes, two clips sampled at 100 fps, exported: the file posed by the spec
    equals three.js's positions of the source asset (tests/data/robot_threejs.json), and three.js's
    positions of the exported file (tests/data/robot_export_threejs.json, made by tools/threejs_reference.mjs
    from this export) equal them too."""
    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    path = tmp_path / "robot.glb"
    report = ws.export_gltf(GltfSource(asset, "Wave", 100.0), path, clips=["Wave", "Walking"])
    assert list(report.clips) == ["Wave", "Walking"] and len(report.meshes) == 19
    spec = SpecFile(path)
    source = json.loads((ROOT / "tests" / "data" / "robot_threejs.json").read_text())
    exported = json.loads((ROOT / "tests" / "data" / "robot_export_threejs.json").read_text())
    step = source["step"]
    rests = {name: spec.accessor(spec.gltf.meshes[n].primitives[0].attributes.POSITION) for n, name in
             enumerate(report.meshes)}  # fmt: skip
    for p, pose in enumerate(source["poses"]):
        clip, time = pose.split(":")
        ours = spec.posed(clip, round(float(time) * 100))
        for theirs, three_exported in zip(source["meshes"], exported["meshes"], strict=True):
            rest = np.asarray(theirs["rest"])
            name = next(
                n for n, r in rests.items()
                if len(r) == theirs["count"] and np.allclose(r[::step], rest, atol=2e-6 * max(1.0, np.abs(rest).max()))
            )  # fmt: skip
            expected = np.asarray(theirs["posed"][p])
            tolerance = 2e-5 * np.abs(expected).max() + 2e-6
            np.testing.assert_allclose(ours[name][::step], expected, atol=tolerance)
            np.testing.assert_allclose(np.asarray(three_exported["posed"][p]), expected, atol=tolerance)


@pytest.mark.skipif(not (NODE_MODULES / "three").is_dir() or not shutil.which("node"), reason="no tools/node_modules")
def test_exported_files_pass_the_validator_and_pose_in_threejs(tmp_path):
    """Khronos' validator finds no error or warning in exported files; three.js poses the exported robot
    as it posed the source."""
    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    robot = tmp_path / "robot.glb"
    ws.export_gltf(GltfSource(asset, "Wave", 100.0), robot, clips=["Wave", "Walking"])
    files = [robot]
    for name in ("openusd_lbs.usda", "openusd_blendshapes.usda", "RiggedSimple.usdz"):
        if (USD / name).is_file():
            files.append(tmp_path / f"{name.split('.')[0]}.gltf")
            ws.export_gltf(UsdSource(ws.load_usd(USD / name)), files[-1])
    result = subprocess.run(
        ["node", "gltf_validate.mjs", *map(str, files)], cwd=ROOT / "tools", capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    for line in result.stdout.splitlines():
        report = json.loads(line)
        assert report["errors"] == 0 and report["warnings"] == 0, report
    out = tmp_path / "three.json"
    result = subprocess.run(
        ["node", "threejs_reference.mjs", str(robot), str(out), "Wave:0.77", "Walking:0.4"],
        cwd=ROOT / "tools", capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    source = json.loads((ROOT / "tests" / "data" / "robot_threejs.json").read_text())
    for theirs, ours in zip(source["meshes"], json.loads(out.read_text())["meshes"], strict=True):
        expected = np.asarray(theirs["posed"])
        np.testing.assert_allclose(np.asarray(ours["posed"]), expected, atol=2e-5 * np.abs(expected).max() + 2e-6)


@pytest.mark.parametrize("name", ["openusd_lbs.usda", "openusd_blendshapes.usda", "RiggedSimple.usdz"])
def test_usd_stages_export_to_both_formats_as_bakeskinning_bakes_them(tmp_path, name):
    """A UsdSkel stage (skinned meshes and points, blend shapes with in-betweens) exported to glTF (posed by
    the spec) and again to UsdSkel (baked) equals ``UsdSkel.BakeSkinning`` of the source at every frame."""
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    from usd_reference import baked

    stage_path = shared_asset(USD / name, "pxr", "usd")
    source = UsdSource(ws.load_usd(stage_path))
    frames = source.default_frames()
    expected = baked(stage_path, frames, by_path=True)
    report = ws.export_gltf(source, tmp_path / "out.glb")
    spec = SpecFile(tmp_path / "out.glb")
    again = ws.export_usd_skel(source, tmp_path / "out.usdc")
    rebaked = baked(tmp_path / "out.usdc", frames, by_path=True)
    assert len(report.meshes) == len(source.skins)
    for skin, node, prim in zip(source.skins, report.meshes, again.meshes, strict=True):
        reference = expected[skin.name]
        size = np.ptp(reference.reshape(-1, 3), axis=0).max()
        for key in range(len(frames)):
            np.testing.assert_allclose(spec.posed("animation", key)[node], reference[key], atol=1e-5 * size)
        np.testing.assert_allclose(rebaked[prim], reference, atol=1e-5 * size)


def test_houdini_usd_gltf_houdini_keeps_every_frame(tmp_path, rng):
    """A Houdini skin (grid_capture.bgeo.sc: 19 influences a point, capture regions with non-uniform scales)
    moved rigidly, through UsdSkel, then glTF, then deformed from the glTF into a .bgeo.sc sequence by the
    command line: every frame's points equal the float64 reference of the Houdini source."""
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    mesh = ws.load_mesh(shared_asset(SHARED_ASSETS / "houdini" / "grid_capture.bgeo.sc", "blosc", "houdini"))
    capture = mesh.capture
    frames = [1.0, 2.0, 3.0, 4.0, 5.0]
    poses = scaled_poses(rng, capture, frames, scaled=False)
    ws.export_usd_skel(PoseSequenceSource(mesh, capture, poses, name="grid"), tmp_path / "grid.usda", fps=24.0)
    ws.export_gltf(UsdSource(ws.load_usd(tmp_path / "grid.usda")), tmp_path / "grid.glb")
    result = run_cli("animate", "grid.glb", "--animation", "animation", "-o", "h.$F4.bgeo.sc", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    size = np.ptp(mesh.points, axis=0).max()
    for frame in frames:
        xforms = np.stack([poses[frame].xforms[p] for p in capture.paths])
        expected = lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, xforms)
        points = ws.load_mesh(tmp_path / f"h.{int(frame):04d}.bgeo.sc").points
        np.testing.assert_allclose(points, expected, atol=1e-5 * size)


def test_a_rig_exports_from_the_command_line(tmp_path):
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=41, segments=16))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    rig = ws.Rig.load(RIG)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    ws.save_capture(capture, tmp_path / "cap.npz")
    result = run_cli("export", "arm.obj", "--capture", "cap.npz", "--rig", RIG, "--frames", "1-6", "-o", "o/arm.gltf",
                     cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "wrote o/arm.gltf: 1 skinned meshes, 1 skeletons, 6 frames at 24 fps" in result.stdout
    assert (tmp_path / "o" / "arm.bin").is_file()
    posed = SpecFile(tmp_path / "o" / "arm.gltf").posed("animation", 5)
    expected = lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(6))
    np.testing.assert_allclose(next(iter(posed.values())), expected, atol=1e-5 * np.ptp(mesh.points, axis=0).max())


def test_what_gltf_cannot_hold_is_refused(tmp_path, rng):
    capture, points, _, _, _ = random_case(rng, 50, 2, 3)
    mesh = ws.Mesh(points=points, faces=np.zeros((0, 3), np.int64))
    still = {1.0: Pose(xforms={p: np.eye(4) for p in capture.paths}, object_xform=None)}
    with pytest.raises(ws.UsageError, match="glTF skins by linear blending only"):
        ws.export_gltf(PoseSequenceSource(mesh, capture, still), tmp_path / "x.glb", method="dual_quaternion")
    sheared = np.eye(4)
    sheared[1, 0] = 0.3
    shear = {1.0: still[1.0], 2.0: Pose(xforms={p: sheared for p in capture.paths}, object_xform=None)}
    with pytest.raises(
        ws.UsageError, match=r"frame 2: joint '.*' has a transform a skinned character's joint cannot hold"
    ):
        ws.export_gltf(PoseSequenceSource(mesh, capture, shear), tmp_path / "x.glb")
    with pytest.raises(ws.UsageError, match="a glTF character is .glb or .gltf"):
        ws.export_gltf(PoseSequenceSource(mesh, capture, still), tmp_path / "x.usda")
    assert not list(tmp_path.iterdir())
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=9, segments=8))
    ws.save_capture(ws.capture_regions(ws.load_mesh(tmp_path / "arm.obj").points, ws.Rig.load(RIG)), tmp_path / "c.npz")
    for args, match in [
        (["--rig", RIG, "-o", "x.glb", "--method", "dual_quaternion"], "glTF skins by linear blending only"),
        (["--rig", RIG, "-o", "x.fbx"], "a skinned character is .usd, .usda, .usdc, .glb, .gltf"),
    ]:
        assert_one_line_error(run_cli("export", "arm.obj", "--capture", "c.npz", *args, cwd=tmp_path), match)
    assert not (tmp_path / "x.glb").exists()


def test_a_glb_exports_every_clip_and_a_usd_stage_its_own(tmp_path):
    asset_path = shared_asset(ROBOT, "pygltflib", "gltf")
    result = run_cli("export", asset_path, "--frames", "1-3", "-o", "robot.glb", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    clips = ws.load_gltf(asset_path).animations
    assert f"3 frames in {len(clips)} clips" in result.stdout
    assert [a.name for a in SpecFile(tmp_path / "robot.glb").gltf.animations] == list(clips)
    assert_one_line_error(
        run_cli("export", asset_path, "-o", "r.usda", cwd=tmp_path), "a UsdSkel character holds one clip"
    )
    assert_one_line_error(run_cli("export", asset_path, "--rig", RIG, "-o", "r.glb", cwd=tmp_path), "--rig:")
    stage = shared_asset(USD / "openusd_lbs.usda", "pxr", "usd")
    result = run_cli("export", stage, "-o", "lbs.glb", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "wrote lbs.glb: 4 skinned meshes, 4 skeletons, 30 frames at 24 fps" in result.stdout
    assert_one_line_error(run_cli("export", stage, "--animation", "Wave", "-o", "x.glb", cwd=tmp_path), "--animation")


def kinefx_skin(tmp_path, rng):
    """A Houdini skin as a KineFX capture writes it: boneCapture of 8 joints at rigid rest transforms,
    with detail ``capt_names``/``capt_parents``/``capt_xforms`` (a branching hierarchy), and joint world
    transforms a frame that compose each joint's animated local transform with its parent's world one
    (the root scaling uniformly by amounts half precision holds)."""
    grid = ws.load_mesh(shared_asset(SHARED_ASSETS / "houdini" / "grid_capture.bgeo.sc", "blosc", "houdini"))
    names, parents = [f"j{i}" for i in range(8)], np.array([-1, 0, 1, 1, 3, -1, 5, 6])
    rest_local = [random_rigid(rng, 0.5) for _ in names]
    rest_world = []
    for j, parent in enumerate(parents):
        rest_world.append(rest_local[j] if parent < 0 else rest_local[j] @ rest_world[parent])
    rest_world = np.stack(rest_world)
    indices, weights = random_capture_arrays(rng, grid.point_count, 4, 8, pad_fraction=0.2)
    pairs = np.stack([indices, weights], axis=2).reshape(grid.point_count, 8)
    data = np.concatenate([np.linalg.inv(rest_world).reshape(8, 16), np.ones((8, 4))], axis=1).reshape(-1)
    capture = ws.Capture.from_attributes(pCapt=pairs, pCaptPath=names, pCaptData=data)
    geometry = grid.houdini.copy()
    geometry.set_capture(capture)
    geometry.set_string_arrays("detail", "capt_names", [names])
    geometry.set_arrays("detail", "capt_parents", [parents], storage="int32")
    geometry.set_arrays("detail", "capt_xforms", [rest_world.reshape(-1)], storage="fpreal32", size=16)
    houdini.write_geometry(tmp_path / "kinefx.bgeo.sc", geometry)
    poses = {}
    for f, scale in zip([1.0, 2.0, 3.0, 4.0], [1.0, 1.25, 1.5, 0.75], strict=True):
        worlds = []
        for j, parent in enumerate(parents):
            local = rest_local[j] @ (random_rigid(rng, 0.1) if f > 1 else np.eye(4))
            if parent < 0:
                local = np.diag([scale, scale, scale, 1.0]) @ local
            worlds.append(local if parent < 0 else local @ worlds[parent])
        poses[f] = Pose(xforms=dict(zip(names, worlds, strict=True)), object_xform=None)
    return ws.load_mesh(tmp_path / "kinefx.bgeo.sc"), poses, parents


def test_a_kinefx_capture_exports_its_joint_hierarchy(tmp_path, rng):
    """capt_parents become the UsdSkel joint paths and the glTF node tree; baked and posed by the spec,
    both equal the float64 reference at every frame; ``hierarchy=False`` writes every joint a root."""
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    from usd_reference import baked

    mesh, poses, parents = kinefx_skin(tmp_path, rng)
    capture = mesh.capture
    source = PoseSequenceSource(mesh, capture, poses, name="kinefx")
    assert np.array_equal(source.skins[0].parents, parents)
    usd = ws.export_usd_skel(source, tmp_path / "k.usda")
    glb = ws.export_gltf(source, tmp_path / "k.glb")
    flat = ws.export_usd_skel(source, tmp_path / "flat.usda", hierarchy=False)
    from pxr import Usd, UsdSkel

    stage, flat_stage = Usd.Stage.Open(str(tmp_path / "k.usda")), Usd.Stage.Open(str(tmp_path / "flat.usda"))
    tokens = UsdSkel.Skeleton(stage.GetPrimAtPath(usd.skeletons[0])).GetJointsAttr().Get()
    hierarchy = ["j0", "j0/j1", "j0/j1/j2", "j0/j1/j3", "j0/j1/j3/j4", "j5", "j5/j6", "j5/j6/j7"]
    assert list(tokens) == hierarchy + ["rest"] * (len(tokens) - 8)
    tokens = UsdSkel.Skeleton(flat_stage.GetPrimAtPath(flat.skeletons[0])).GetJointsAttr().Get()
    assert list(tokens)[:8] == [f"j{i}" for i in range(8)]
    spec = SpecFile(tmp_path / "k.glb")
    joint = {
        node.name.rsplit("_", 1)[1]: node for node in spec.gltf.nodes if node.name.startswith(glb.meshes[0] + "_j")
    }
    assert [spec.gltf.nodes[c].name.rsplit("_", 1)[1] for c in joint["j3"].children] == ["j4"]
    assert [spec.gltf.nodes[c].name.rsplit("_", 1)[1] for c in joint["j1"].children] == ["j2", "j3"]
    size = np.ptp(mesh.points, axis=0).max()
    frames = list(poses)
    for points in (baked(tmp_path / "k.usda", frames), baked(tmp_path / "flat.usda", frames)):
        (points,) = points.values()
        for key, frame in enumerate(frames):
            xforms = np.stack([poses[frame].xforms[p] for p in capture.paths])
            expected = lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, xforms)
            np.testing.assert_allclose(points[key], expected, atol=1e-5 * size)
            np.testing.assert_allclose(spec.posed("animation", key)[glb.meshes[0]], expected, atol=1e-5 * size)


def test_uvs_go_out_in_both_formats(tmp_path, rng):
    """A skin's UVs a point out as glTF's TEXCOORD_0 (v flipped: glTF's origin is the top left) and UsdSkel's
    vertex ``primvars:st``; the GLB read back gives the same UVs to the next export."""
    capture, points, _, _, _ = random_case(rng, 60, 2, 3)
    mesh = ws.Mesh(points=points, faces=np.arange(60).reshape(-1, 3))
    still = {1.0: Pose(xforms={p: np.eye(4) for p in capture.paths}, object_xform=None)}
    source = PoseSequenceSource(mesh, capture, still, name="uv")
    uvs = rng.uniform(0.0, 1.0, size=(60, 2))
    source.skins[0].uvs = uvs
    report = ws.export_gltf(source, tmp_path / "uv.glb")
    spec = SpecFile(tmp_path / "uv.glb")
    primitive = spec.gltf.meshes[0].primitives[0]
    np.testing.assert_allclose(
        spec.accessor(primitive.attributes.TEXCOORD_0), np.c_[uvs[:, 0], 1 - uvs[:, 1]], atol=1e-6
    )
    again = GltfSource(ws.load_gltf(tmp_path / "uv.glb"), "animation")
    np.testing.assert_allclose(again.skins[0].uvs, uvs, atol=1e-6)
    assert report.meshes == ["mesh"]  # a mesh with no file: its skin is "mesh"
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    from pxr import Usd, UsdGeom

    usd = ws.export_usd_skel(source, tmp_path / "uv.usda")
    stage = Usd.Stage.Open(str(tmp_path / "uv.usda"))
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(usd.meshes[0])).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.asarray(st.Get()), uvs, atol=1e-6)
