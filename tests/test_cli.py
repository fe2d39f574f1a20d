"""The warp-skin command end to end, in subprocesses: results, one-line errors, nothing clobbered."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from helpers import assert_one_line_error, run_cli
from reference import lbs

import warp_skin as ws
from warp_skin import demo


@pytest.fixture
def arm_files(tmp_path):
    mesh_path = tmp_path / "arm.obj"
    mesh_path.write_text(demo.arm_obj_text(rings=21, segments=8))
    mesh = ws.load_mesh(mesh_path)
    capture = demo.arm_capture(mesh.points)
    ws.save_capture(capture, tmp_path / "arm.json")
    xforms = demo.arm_region_xforms(75.0, shoulder_degrees=10.0)
    ws.save_pose(tmp_path / "pose.json", dict(zip(capture.paths, xforms, strict=True)))
    return tmp_path, mesh, capture, xforms


def test_deform_writes_the_reference_result(arm_files):
    folder, mesh, capture, xforms = arm_files
    result = run_cli(
        "deform",
        "arm.obj",
        "--capture",
        "arm.json",
        "--pose",
        "pose.json",
        "-o",
        "bent.ply",
        "--device",
        "cpu",
        cwd=folder,
    )
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert "wrote bent.ply" in result.stdout and "Warp" not in result.stdout
    bent = ws.load_mesh(folder / "bent.ply")
    expected = lbs(mesh.points, capture.indices, capture.weights, capture.rest_inverse, xforms)
    np.testing.assert_allclose(bent.points, expected, atol=1e-5)
    assert bent.normals is not None and np.allclose(np.linalg.norm(bent.normals, axis=1), 1.0, atol=1e-5)


def test_deform_sequence_with_frame_tokens(arm_files):
    folder, mesh, capture, _ = arm_files
    frames = {f: {"xforms": dict(zip(capture.paths, demo.arm_region_xforms(10.0 * f), strict=True))} for f in (1, 2, 3)}
    ws.save_pose(folder / "seq.json", {}, frames=frames)
    result = run_cli(
        "deform",
        "arm.obj",
        "--capture",
        "arm.json",
        "--pose",
        "seq.json",
        "-o",
        "out/arm.$F4.obj",
        "--device",
        "cpu",
        cwd=(folder / "out").mkdir() or folder,
    )
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (folder / "out").iterdir()) == ["arm.0001.obj", "arm.0002.obj", "arm.0003.obj"]


def test_info_reports_the_capture(arm_files):
    folder, mesh, capture, _ = arm_files
    result = run_cli("info", "arm.json", "--json", cwd=folder)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["points"] == mesh.point_count and summary["regions"] == 2 and summary["max_influences"] == 2
    text = run_cli("info", "arm.json", cwd=folder)
    assert "upper/cregion 0" in text.stdout and "problems     none" in text.stdout


@pytest.mark.parametrize(
    "args, match",
    [
        (["deform", "arm.obj", "--capture", "arm.json", "--pose", "nope.json", "-o", "keep.ply"], "nope.json: no such"),
        (
            ["deform", "arm.obj", "--capture", "bad.json", "--pose", "pose.json", "-o", "keep.ply"],
            "bad.json: not valid JSON",
        ),
        (
            ["deform", "small.obj", "--capture", "arm.json", "--pose", "pose.json", "-o", "keep.ply"],
            "mesh small.obj has 3 points but the capture has 168",
        ),
        (
            ["deform", "arm.obj", "--capture", "arm.json", "--pose", "other_rig.json", "-o", "keep.ply"],
            "unknown region 'hand/cregion 0'",
        ),
        (
            ["deform", "arm.obj", "--capture", "arm.json", "--pose", "pose.json", "-o", "keep.stl"],
            "the output must end in .obj, .ply, .geo, .bgeo, .bgeo.sc, .geo.gz, .bgeo.gz, .geo.sc, .usd, .usda, "
            ".usdc, .abc or .npz",
        ),
        (["deform", "arm.obj", "--capture", "arm.json", "-o", "keep.ply"], "required: --pose"),
        (
            [
                "deform",
                "arm.obj",
                "--capture",
                "arm.json",
                "--pose",
                "pose.json",
                "-o",
                "keep.ply",
                "--device",
                "cuda:7",
            ],
            "device 'cuda:7' is not available",
        ),
        (["info", "arm.txt"], "arm.txt: info reads captures (.json, .npz), meshes (.obj, .ply)"),
        (["bogus"], "invalid choice: 'bogus'"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_clobbers_nothing(arm_files, args, match):
    folder, _, _, _ = arm_files
    (folder / "keep.ply").write_text("precious")
    (folder / "keep.stl").write_text("precious")
    (folder / "bad.json").write_text('{"pCapt": [[0, 1')
    (folder / "small.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (folder / "other_rig.json").write_text(json.dumps({"xforms": {"hand/cregion 0": np.eye(4).ravel().tolist()}}))
    before = sorted(p.name for p in folder.iterdir())
    assert_one_line_error(run_cli(*args, cwd=folder), match)
    assert (folder / "keep.ply").read_text() == "precious"
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.slow
@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGINT"])
def test_a_signal_during_animate_leaves_no_temporary_file(tmp_path, signal_name):
    import signal
    import subprocess
    import sys
    import time

    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=401, segments=128))  # ~51k points
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    ws.save_capture(demo.arm_capture(mesh.points), tmp_path / "cap.json")
    frames = {
        f: {"xforms": dict(zip(demo.ARM_REGION_PATHS, demo.arm_region_xforms(f), strict=True))} for f in range(1, 400)
    }
    ws.save_pose(tmp_path / "seq.json", {}, frames=frames)
    for trial in range(2):  # the signal lands at a different point of a write each time
        out = tmp_path / f"out{trial}"
        process = subprocess.Popen(
            [sys.executable, "-m", "warp_skin.cli", "deform", "arm.obj", "--capture", "cap.json", "--pose",
             "seq.json", "-o", f"{out.name}/arm.$F4.obj", "--device", "cpu"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            # SIGINT at its default, as at a terminal: a test run started in the background (`cmd &` in
            # a script) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler.
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
        deadline = time.monotonic() + 120
        while not (out.is_dir() and len(list(out.iterdir())) > 2 + trial) and time.monotonic() < deadline:
            time.sleep(0.02)
        process.send_signal(getattr(signal, signal_name))
        _, stderr = process.communicate(timeout=120)
        assert process.returncode in (130, 143), stderr
        assert stderr.strip().splitlines() == [
            f"warp-skin: error: {'terminated' if signal_name == 'SIGTERM' else 'interrupted'}"
        ]
        assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temporary file was left"
        for written in out.iterdir():  # every frame file that exists is whole
            assert ws.load_mesh(written).point_count == mesh.point_count


@pytest.mark.parametrize("chunked", [False, True])
def test_a_long_run_in_log_mode_reports_frames_per_second(arm_rig_files, chunked):
    # stderr is a pipe here (a farm log): lines of frames done and frames/s instead of a bar, then the
    # summary on stdout with the whole run's rate; none at all with --progress-every 0.
    folder, _, _ = arm_rig_files
    command = ["animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-40",
               "-o", "out/arm.$F4.ply", "--device", "cpu"]  # fmt: skip
    extra = ["--chunk", "5", "--manifest", "out/manifest.json"] if chunked else []
    result = run_cli(*command, *extra, "--progress-every", "0.000001", cwd=folder)
    assert result.returncode == 0, result.stderr
    lines = result.stderr.strip().splitlines()
    line = re.compile(r"warp-skin: \d+/40 frames, [\d.]+ frames/s(, about \d+ s left)?")
    assert lines and all(line.fullmatch(x) for x in lines), lines
    done = [int(x.split()[1].split("/")[0]) for x in lines]
    assert done == sorted(done) and done[-1] <= 40
    assert re.search(r"in [\d.]+ s \([\d.]+ frames/s\)", result.stdout)
    quiet = run_cli(*command, *extra, "--progress-every", "0", cwd=folder)
    assert quiet.returncode == 0 and quiet.stderr == ""
