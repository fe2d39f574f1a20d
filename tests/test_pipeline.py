"""The one pipeline: thread-safe Deformers, out=, no side effects on the host, every animate option for
every source (glTF included), output folders created, the error classes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest
from helpers import ROBOT, assert_close, assert_one_line_error, random_case, run_cli, shared_asset
from reference import gltf_mesh_reference, lbs, lbs_vectorized, random_affine

import warp_skin as ws
from warp_skin import _runtime, demo
from warp_skin.pipeline.animation import deform_gltf, gltf_deformers


@pytest.mark.parametrize("point_count", [500, 40_000])  # one chunk, and two CPU chunks
def test_two_threads_through_one_deformer_get_their_own_poses(device, rng, point_count):
    cap, points, _, indices, weights = random_case(rng, point_count, 4, 8)
    poses = [np.stack([random_affine(rng) for _ in range(8)]) for _ in range(6)]
    deformer = ws.Deformer(cap, points, device=device)
    sequential = [deformer.deform(p) for p in poses]
    results = {}
    barrier = threading.Barrier(2)

    def worker(name, chosen):
        barrier.wait()
        # Each thread deforms its poses many times, interleaved with the other thread.
        results[name] = [[deformer.deform(poses[i]) for i in chosen] for _ in range(5)]

    threads = [threading.Thread(target=worker, args=(n, c)) for n, c in (("a", [0, 2, 4]), ("b", [1, 3, 5]))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for name, chosen in (("a", [0, 2, 4]), ("b", [1, 3, 5])):
        for repeat in results[name]:
            for got, i in zip(repeat, chosen, strict=True):
                np.testing.assert_array_equal(got, sequential[i])
    expected = lbs_vectorized(points, indices, weights, cap.rest_inverse, poses[3])
    assert_close(sequential[3], expected)
    deformer.close()


def test_out_is_written_in_place_and_fresh_arrays_otherwise(device, rng):
    wp = _runtime.init_warp()
    cap, points, xforms, indices, weights = random_case(rng, 300, 4, 6)
    deformer = ws.Deformer(cap, points, device=device)
    expected = lbs(points, indices, weights, cap.rest_inverse, xforms)
    first, second = deformer.deform(xforms), deformer.deform(xforms * 1.0)
    assert first is not second and not np.shares_memory(first, second)
    out = np.zeros((300, 3), dtype=np.float32)
    assert deformer.deform(xforms, out=out) is out
    assert_close(out, expected)
    xforms_wp = wp.array(xforms.astype(np.float32), dtype=wp.mat44, device=device)
    out_wp = wp.zeros(300, dtype=wp.vec3, device=device)
    assert deformer.deform(xforms_wp, out=out_wp) is out_wp
    assert_close(out_wp.numpy(), expected)
    one, two = deformer.deform(xforms_wp), deformer.deform(xforms_wp)
    assert one.ptr != two.ptr  # a fresh Warp array per call
    with pytest.raises(ws.UsageError, match="out: expected a float32 numpy array of 300 x 3"):
        deformer.deform(xforms, out=np.zeros((299, 3), dtype=np.float32))


CHILD = """
import os, sys, threading
import numpy as np
import warp as wp
wp.config.log_level = wp.LOG_ERROR
wp.config.verbose_warnings = True
before_fd = os.fstat(2).st_ino
import warp_skin as ws
from warp_skin import demo
threads_before = threading.active_count()
points = demo.arm_points(rings=1251, segments=32)  # 40,032 points: two CPU chunks on two cores
capture = demo.arm_capture(points)
ws.deform(points, capture, demo.arm_region_xforms(60.0), device="cpu")
with ws.Deformer(capture, points, device="cpu", threads=4) as deformer:
    deformer.deform(demo.arm_region_xforms(30.0))
print(wp.config.log_level == wp.LOG_ERROR, wp.config.verbose_warnings, os.fstat(2).st_ino == before_fd,
      threading.active_count() - threads_before)
"""


def test_the_library_leaves_the_host_as_it_found_it():
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(__import__("helpers").ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    result = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr
    # wp.config as the host set it, fd 2 never pointed elsewhere, no worker thread left behind.
    assert result.stdout.split() == ["True", "True", "True", "0"], result.stdout


def test_no_function_module_name_clash():
    import importlib

    module = importlib.import_module("warp_skin.device.deformer")
    assert module.Deformer is ws.Deformer and callable(ws.deform) and module.deform is ws.deform
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("warp_skin.deform")


def test_error_kinds_stand_side_by_side_under_warp_skin_error(tmp_path):
    kinds = [ws.CaptureError, ws.FileFormatError, ws.RigError, ws.ShapeError, ws.DeviceError, ws.UsageError,
             ws.MissingPackageError]  # fmt: skip
    for kind in kinds:
        assert kind.__bases__[0] is ws.WarpSkinError and issubclass(kind, ValueError)
    assert issubclass(ws.MissingPackageError, ImportError) and issubclass(ws.GeometryFormatError, ws.FileFormatError)
    assert not any(issubclass(a, b) for a in kinds for b in kinds if a is not b)
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 x\n")
    with pytest.raises(ws.FileFormatError, match="broken.obj:1: bad 'v' line") as caught:
        ws.load_mesh(broken)
    assert not isinstance(caught.value, ws.CaptureError) and isinstance(caught.value, ws.WarpSkinError)
    with pytest.raises(ws.DeviceError, match="device 'cuda:7' is not available"):
        ws.Deformer(demo.arm_capture(demo.arm_points(3, 4)), demo.arm_points(3, 4), device="cuda:7")
    with pytest.raises(ws.UsageError, match="method: 'cubic'"):
        ws.deform(
            demo.arm_points(3, 4), demo.arm_capture(demo.arm_points(3, 4)), demo.arm_region_xforms(0), method="cubic"
        )
    with pytest.raises(ws.CaptureError, match="beyond float32's range"):
        ws.Capture.from_attributes(
            pCapt=[[0, 1e39]], pCaptPath=["a/cregion 0"], pCaptData=[*np.eye(4).ravel(), 1, 1, 1, 1]
        )


def test_output_folders_are_created(arm_rig_files):
    folder, rig, capture = arm_rig_files
    result = run_cli(
        "animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-3",
        "-o", "out/deep/skin.$F4.ply", "--device", "cpu", cwd=folder,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (folder / "out" / "deep").iterdir()) == [f"skin.000{f}.ply" for f in (1, 2, 3)]
    mesh = ws.load_mesh(folder / "arm.obj")
    expected = lbs(mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(3.0))
    np.testing.assert_allclose(ws.load_mesh(folder / "out/deep/skin.0003.ply").points, expected, atol=1e-5)


def test_output_onto_an_input_is_refused(arm_rig_files):
    folder, _, _ = arm_rig_files
    before = (folder / "arm.obj").read_bytes()
    result = run_cli(
        "animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "2", "-o", "arm.obj", cwd=folder
    )
    assert_one_line_error(result, "-o arm.obj: is an input of this command")
    assert (folder / "arm.obj").read_bytes() == before


@pytest.fixture(scope="module")
def robot():
    return ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))


def test_every_animate_option_is_honoured_for_gltf(tmp_path, robot):
    rest = np.concatenate([m.rest_points for m in robot.meshes])
    result = run_cli(
        "animate", ROBOT, "--animation", "Wave", "--fps", "24", "--frames", "1-3", "-o", "robot.$F4.ply",
        "--color", "--group", "0-5", "--no-normalize", "--batch", "2", "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    frame3 = ws.load_mesh(tmp_path / "robot.0003.ply")
    expected = np.concatenate([gltf_mesh_reference(m, "Wave", 2 / 24.0) for m in robot.meshes])
    # --group 0-5: only those points move; the rest stay at rest. --no-normalize: the asset's weights
    # sum to 1 (renormalized on load), so the moved points match the normalized reference.
    np.testing.assert_allclose(frame3.points[:6], expected[:6], atol=1e-5)
    np.testing.assert_allclose(frame3.points[6:], rest[6:], atol=1e-6)
    assert frame3.colors is not None and len(np.unique(frame3.colors[:, :3], axis=0)) > 2  # --color
    assert frame3.normals is not None  # the meshes' normals, deformed
    dq = run_cli(
        "animate", ROBOT, "--animation", "Wave", "--frames", "2", "-o", "dq.ply", "--method", "dual_quaternion",
        "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert dq.returncode == 0, dq.stderr
    moved = ws.load_mesh(tmp_path / "dq.ply").points
    linear = np.concatenate([gltf_mesh_reference(m, "Wave", 1 / 24.0) for m in robot.meshes])
    assert np.abs(moved - linear).max() < 0.05 * np.ptp(linear)  # DQS near LBS on a rigid-ish robot, not equal
    blend = run_cli(
        "animate", ROBOT, "--animation", "Wave", "--frames", "2", "-o", "b.ply", "--method", "blend", cwd=tmp_path
    )
    assert_one_line_error(blend, "--blend-attrib: the glTF RobotExpressive.glb")
    extra = run_cli("animate", ROBOT, "--animation", "Wave", "--rig", "r.json", "-o", "b.ply", cwd=tmp_path)
    assert_one_line_error(extra, "--rig: a .glb/.gltf carries its own")
    assert not list(tmp_path.glob("b.*"))


def test_gltf_deformers_made_once_give_what_fresh_ones_give(robot):
    deformers = gltf_deformers(robot, device="cpu")
    first = deform_gltf(robot, "Wave", 0.5, deformers=deformers)
    second = deform_gltf(robot, "Wave", 0.7, deformers=deformers)
    for a, b in zip(first, deform_gltf(robot, "Wave", 0.5, device="cpu"), strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(second, deform_gltf(robot, "Wave", 0.7, device="cpu"), strict=True):
        np.testing.assert_array_equal(a, b)
    for mesh, got in zip(robot.meshes, second, strict=True):
        expected = gltf_mesh_reference(mesh, "Wave", 0.7)
        np.testing.assert_allclose(got, expected, atol=2e-6 * np.abs(expected).max())
    deformers.close()


def test_pose_file_sequence_goes_through_the_pipeline(tmp_path):
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=11, segments=6))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    ws.save_capture(capture, tmp_path / "arm.json")
    frames = {f: {"xforms": dict(zip(capture.paths, demo.arm_region_xforms(20.0 * f), strict=True))} for f in (1, 2)}
    ws.save_pose(tmp_path / "seq.json", {}, frames=frames)
    mask = "0-9"
    result = run_cli(
        "deform", "arm.obj", "--capture", "arm.json", "--pose", "seq.json", "-o", "new/arm.$F.obj",
        "--group", mask, "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    second = ws.load_mesh(tmp_path / "new" / "arm.2.obj")
    expected = lbs(mesh.points, capture.indices, capture.weights, capture.rest_inverse, demo.arm_region_xforms(40.0))
    np.testing.assert_allclose(second.points[:10], expected[:10], atol=1e-5)
    np.testing.assert_allclose(second.points[10:], mesh.points[10:], atol=1e-7)
    assert json.loads((tmp_path / "seq.json").read_text())["frames"].keys() == {"1", "2"}


def test_method_codes_match_the_kernels():
    from warp_skin.device import skinning

    assert skinning.method_code("linear") == skinning.METHOD_LINEAR
    assert skinning.method_code("dual_quaternion") == skinning.METHOD_DUAL_QUATERNION
    assert skinning.method_code("blend") == skinning.METHOD_BLEND


def test_region_shape_order_is_one_constant(monkeypatch):
    # REGION_SHAPE_NAMES says where each shape float sits in pCaptData 16..19; the rig's regions follow it.
    from warp_skin.model import capture as capture_module

    rig = ws.Rig.from_json({"bones": [{"name": "b", "regions": [{"top_height": 0.7, "bottom_height": 0.2}]}]})
    assert rig.regions[0].shape_floats()[:2].tolist() == [0.7, 0.2]
    swapped = ("bottom_height", "top_height", "top_bottom_x_ratio", "top_bottom_z_ratio")
    monkeypatch.setattr(capture_module, "REGION_SHAPE_NAMES", swapped)
    monkeypatch.setattr(sys.modules["warp_skin.model.rig"], "REGION_SHAPE_NAMES", swapped)
    assert rig.regions[0].shape_floats()[:2].tolist() == [0.2, 0.7]


def test_real_skins_are_mesh_ordered(robot):
    from warp_skin.device import skinning

    for mesh in robot.meshes:  # 5-6 regions per 32 consecutive points: the gather kernel's case
        assert skinning.regions_per_warp(mesh.capture.indices) < skinning.SCATTERED_REGIONS_PER_WARP


def test_two_frames_onto_one_name_are_refused(arm_rig_files):
    folder, _, _ = arm_rig_files
    result = run_cli(
        "animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-2:0.5",
        "-o", "out/skin.$F4.ply", cwd=folder,
    )  # fmt: skip
    assert_one_line_error(result, "frames 1.5 and 2 both write out/skin.0002.ply (use $FF)")
    assert not (folder / "out").exists()


def writer_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("warp_skin_writer") or "sequence" in t.name]


@pytest.mark.parametrize(
    ("suffix", "writers"), [(".$F4.ply", 2), (".$F4.ply", 4), (".$F4.obj", 2), (".$F4.obj", 4), (".usdc", 2)]
)
def test_frames_written_beside_the_compute_match_one_thread(arm_rig_files, suffix, writers, monkeypatch):
    from warp_skin.pipeline.animation import RigSource, animate_frames, write_frames
    from warp_skin.pipeline.overlap import write_each

    # Files a frame on as many writer threads as a 16-core host takes (WRITER_THREADS) and as the VM's.
    monkeypatch.setitem(write_each.__kwdefaults__, "threads", writers)
    folder, rig, capture = arm_rig_files
    mesh = ws.load_mesh(folder / "arm.obj")
    if suffix == ".usdc":
        pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    runs = {}
    for overlap in (True, False):
        seen = []
        frames = animate_frames(RigSource(mesh, capture, rig), range(1, 20), batch=4)
        out = folder / f"overlap_{overlap}" / f"arm{suffix}"
        written = write_frames(out, mesh, frames, overlap=overlap, on_frame=lambda f, s=seen: s.append(f.frame))
        assert seen == list(range(1, 20))
        runs[overlap] = [path.read_bytes() for path in written]
    if suffix == ".usdc":  # a crate file's bytes hold no timestamps, but compare the samples, not the layout
        from pxr import Usd, UsdGeom

        stages = [Usd.Stage.Open(str(folder / f"overlap_{o}" / "arm.usdc")) for o in (True, False)]
        prims = [[p for p in s.Traverse() if p.IsA(UsdGeom.Mesh)][0] for s in stages]
        for time in range(1, 20):
            a, b = (np.array(UsdGeom.Mesh(p).GetPointsAttr().Get(time)) for p in prims)
            np.testing.assert_array_equal(a, b)
    else:
        assert runs[True] == runs[False]
    assert writer_threads() == []


@pytest.mark.parametrize("suffix", [".$F4.ply", ".usda"])
def test_frames_raise_in_order_and_stop_when_writing_stops(tmp_path, arm_rig_files, suffix):
    from warp_skin.pipeline.animation import Frame, write_frames

    if suffix == ".usda":
        pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    folder, _, _ = arm_rig_files
    mesh = ws.load_mesh(folder / "arm.obj")
    closed = []
    here = threading.current_thread().name

    def frames(failing_at):
        try:
            for number in range(1, 10):
                if number == failing_at:
                    raise ws.UsageError(f"frame {number}: no pose")
                assert threading.current_thread().name == here  # computed on the calling thread
                yield Frame(frame=number, points=mesh.points, normals=None)
        finally:
            closed.append(threading.current_thread().name)

    # An error while computing: files a frame keep the frames before it; a sequence file is not written.
    with pytest.raises(ws.UsageError, match="frame 4: no pose"):
        write_frames(tmp_path / "a" / f"x{suffix}", mesh, frames(4))
    left = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert left == (["x.0001.ply", "x.0002.ply", "x.0003.ply"] if suffix != ".usda" else [])

    # An interrupt while writing: the frames stop, their generator closed on the computing thread.
    def stop_at_two(frame):
        if frame.frame == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_frames(tmp_path / "b" / f"x{suffix}", mesh, frames(None), on_frame=stop_at_two)
    assert closed == [here, here]
    assert writer_threads() == []
    if suffix == ".usda":
        assert sorted(p.name for p in (tmp_path / "b").iterdir()) == []  # no half-written cache
