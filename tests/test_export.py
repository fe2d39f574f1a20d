"""Skinned characters out (``export_usd_skel``, ``warp-skin export``), checked by the owner's tool: the
exported stage baked by ``UsdSkel.BakeSkinning`` against the float64 references of tests/reference.py,
against three.js's own positions of RobotExpressive, and against the glTF spec's morph targets."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gltf_files import MORPH_DELTAS, MORPH_KEYS, two_joint_file
from helpers import ROBOT, ROOT, assert_one_line_error, run_cli, shared_asset
from reference import dqs, lbs_vectorized

import warp_skin as ws
from warp_skin import demo
from warp_skin.export.usd_skel import export_usd_skel
from warp_skin.io.files import Pose
from warp_skin.pipeline.animation import GltfSource, PoseSequenceSource, RigSource

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
from pxr import Usd, UsdSkel  # noqa: E402
from usd_reference import baked  # noqa: E402

RIG = ROOT / "examples" / "arm_rig.json"


@pytest.fixture
def arm(tmp_path):
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=41, segments=16))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    rig = ws.Rig.load(RIG)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    return mesh, rig, capture


@pytest.mark.parametrize("method", ["linear", "dual_quaternion"])
def test_a_rig_exported_bakes_to_the_reference(tmp_path, arm, method):
    mesh, rig, capture = arm
    frames = [1.0, 6.0, 12.0, 18.0, 24.0]
    report = export_usd_skel(RigSource(mesh, capture, rig), tmp_path / "arm.usda", frames, method=method)
    assert report.frames == frames and len(report.meshes) == 1
    stage = Usd.Stage.Open(str(tmp_path / "arm.usda"))
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(report.meshes[0]))
    assert binding.GetSkinningMethodAttr().Get() == ("dualQuaternion" if method != "linear" else "classicLinear")
    assert binding.GetJointIndicesPrimvar().GetElementSize() == capture.indices.shape[1]
    points = baked(tmp_path / "arm.usda", frames)[stage.GetPrimAtPath(report.meshes[0]).GetName()]
    reference = lbs_vectorized if method == "linear" else dqs
    size = np.ptp(mesh.points, axis=0).max()
    for k, frame in enumerate(frames):
        expected = reference(
            mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(frame)
        )
        np.testing.assert_allclose(points[k], expected, atol=1e-5 * size)


def test_robot_exported_bakes_as_threejs_poses_it(tmp_path):
    """RobotExpressive's 19 meshes (skinned and rigid, a morph-target head) through the exported stage:
    BakeSkinning's points against three.js's (tests/data/robot_threejs.json), at its clip times."""
    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    reference = json.loads((ROOT / "tests" / "data" / "robot_threejs.json").read_text())
    step = reference["step"]
    for p, pose in enumerate(reference["poses"]):
        clip, time = pose.split(":")
        fps = 100.0  # frame F at (F - 1) / fps: the reference's times are whole frames
        frame = round(float(time) * fps) + 1.0
        path = tmp_path / f"robot_{clip}.usdc"
        report = export_usd_skel(GltfSource(asset, clip, fps), path, [frame])
        assert len(report.meshes) == 19
        points = baked(path, [frame])
        unmatched = dict(zip([p.rsplit("/", 1)[1] for p in report.meshes], asset.meshes, strict=True))
        for theirs in reference["meshes"]:
            rest = np.asarray(theirs["rest"])
            name = next(
                n for n, m in unmatched.items()
                if len(m.rest_points) == theirs["count"]
                and np.allclose(m.rest_points[::step], rest, atol=2e-6 * max(1.0, np.abs(rest).max()))
            )  # fmt: skip
            del unmatched[name]
            expected = np.asarray(theirs["posed"][p])
            np.testing.assert_allclose(points[name][0][::step], expected, atol=2e-5 * np.abs(expected).max() + 2e-6)
        assert not unmatched


def test_morph_targets_exported_as_blend_shapes(tmp_path):
    """A glTF's morph targets become BlendShapes with their animated weights: baked, the points are the
    spec's (rest + weighted deltas, then skinned) at every frame."""
    asset = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False, morph="LINEAR"))
    fps = 4.0
    frames = [1.0, 2.0, 3.0, 5.0, 7.0, 9.0]
    export_usd_skel(GltfSource(asset, "bend", fps), tmp_path / "morph.usda", frames)
    points = next(iter(baked(tmp_path / "morph.usda", frames).values()))
    mesh = asset.meshes[0]
    for k, frame in enumerate(frames):
        time = (frame - 1) / fps
        i, u = min(int(time), 1), min(time, 2.0) - min(int(time), 1)
        weights = (1 - u) * MORPH_KEYS[i] + u * MORPH_KEYS[i + 1]
        shaped = mesh.rest_points + np.einsum("s,sij->ij", weights, MORPH_DELTAS)
        expected = lbs_vectorized(
            shaped,
            mesh.capture.indices,
            mesh.capture.weights,
            mesh.capture.rest_inverse,
            mesh.region_xforms("bend", time),
        )
        np.testing.assert_allclose(points[k], expected, atol=1e-5)


def test_what_a_skel_animation_cannot_hold_is_refused(tmp_path, arm):
    mesh, rig, capture = arm
    sheared = np.eye(4)
    sheared[1, 0] = 0.3
    rest_world = np.linalg.inv(capture.rest_inverse)
    poses = {  # a shear held from the first frame is the joint's bind; one that changes is refused
        1.0: Pose(xforms={p: sheared @ rest_world[r] for r, p in enumerate(capture.paths)}, object_xform=None),
        2.0: Pose(xforms=dict(zip(capture.paths, rest_world, strict=True)), object_xform=None),
    }
    with pytest.raises(
        ws.UsageError, match=r"frame 2: joint 'upper_cregion_0' has a transform a skinned character's joint cannot hold"
    ):
        export_usd_skel(PoseSequenceSource(mesh, capture, poses), tmp_path / "x.usda")
    moved = {1.0: Pose(xforms={p: np.eye(4) for p in capture.paths}, object_xform=np.diag([2.0, 1, 1, 1]))}
    with pytest.raises(ws.UsageError, match="has an object transform"):
        export_usd_skel(PoseSequenceSource(mesh, capture, moved), tmp_path / "x.usda")
    assert not (tmp_path / "x.usda").exists()


def test_export_cli(tmp_path, arm):
    mesh, rig, capture = arm
    ws.save_capture(capture, tmp_path / "cap.npz")
    result = run_cli(
        "export", "arm.obj", "--capture", "cap.npz", "--rig", RIG, "--frames", "1-6", "-o", "out/arm.usdc",
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "wrote out/arm.usdc: 1 skinned meshes, 1 skeletons, 6 frames at 24 fps" in result.stdout
    points = next(iter(baked(tmp_path / "out" / "arm.usdc", [6.0]).values()))[0]
    expected = lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(6))
    np.testing.assert_allclose(points, expected, atol=1e-5 * np.ptp(mesh.points, axis=0).max())
    for args, match in [
        (["arm.obj", "--capture", "cap.npz", "-o", "x.usda"], "a mesh needs --rig or --pose"),
        (["arm.obj", "--capture", "cap.npz", "--rig", RIG, "-o", "x.ply"], "a skinned character is .usd, .usda"),
        (["arm.obj", "--capture", "cap.npz", "--rig", RIG, "-o", "x.usda", "--animation", "Wave"], "picks a glTF clip"),
    ]:
        assert_one_line_error(run_cli("export", *args, cwd=tmp_path), match)
    assert not (tmp_path / "x.usda").exists()
