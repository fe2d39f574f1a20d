"""Frame ranges over a real Dask LocalCluster (two worker processes on 127.0.0.1, no mocks): the same files
as in-process, a worker killed mid-run loses no frame, --skip-existing resumes, a failing frame is reported.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from helpers import ROOT, run_cli
from reference import lbs_vectorized

import warp_skin as ws
from warp_skin import demo
from warp_skin.pipeline.cluster import AnimateJob, animate_to_files

distributed = pytest.importorskip("distributed", reason="the cluster extra (dask[distributed]) is not installed")
pytestmark = pytest.mark.slow

RIG = ROOT / "examples" / "arm_rig.json"


@pytest.fixture(scope="module")
def job_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cluster")
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=161, segments=48))
    mesh = ws.load_mesh(folder / "arm.obj")
    rig = ws.Rig.load(RIG)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2, device="cpu")
    ws.save_capture(capture, folder / "cap.npz")
    job = AnimateJob(mesh=str(folder / "arm.obj"), capture=str(folder / "cap.npz"), rig=str(RIG), threads=1)
    return folder, job, mesh, capture, rig


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None, silence_logs=50
    )
    with distributed.Client(cluster) as dask_client:
        yield dask_client
    cluster.close()


def expected_points(mesh, capture, rig, frame):
    return lbs_vectorized(mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(frame))


def test_cluster_writes_what_the_process_writes(job_files, client, tmp_path):
    folder, job, mesh, capture, rig = job_files
    frames = list(range(1, 25))
    local = animate_to_files(job, frames, tmp_path / "here" / "arm.$F4.ply", chunk=5)
    remote = animate_to_files(job, frames, tmp_path / "there" / "arm.$F4.ply", chunk=5, client=client)
    assert local.written == remote.written == 24 and not local.failed and not remote.failed
    assert {r["sha256"] for r in local.frames.values()} == {r["sha256"] for r in remote.frames.values()}
    assert len({r["worker"] for r in remote.frames.values()}) == 2  # both workers took chunks
    for frame in (1, 13, 24):
        points = ws.load_mesh(tmp_path / "there" / f"arm.{frame:04d}.ply").points
        np.testing.assert_allclose(points, expected_points(mesh, capture, rig, frame), atol=2e-5)


def test_a_worker_killed_mid_run_loses_no_frame(job_files, client, tmp_path):
    folder, job, mesh, capture, rig = job_files
    pids = list(client.run(os.getpid).values())
    killed = threading.Event()

    def kill_one_worker(done_frames):
        if not killed.is_set():  # after the first chunk comes back, the others still running or queued
            killed.set()
            os.kill(pids[0], signal.SIGKILL)

    frames = list(range(1, 49))
    manifest = animate_to_files(
        job, frames, tmp_path / "arm.$F4.ply", chunk=2, client=client, on_progress=kill_one_worker
    )
    assert killed.is_set()
    assert manifest.written == 48 and not manifest.failed, manifest.summary()
    for frame in frames:
        points = ws.load_mesh(tmp_path / f"arm.{frame:04d}.ply").points
        np.testing.assert_allclose(points, expected_points(mesh, capture, rig, frame), atol=2e-5)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed worker for the next test


def test_skip_existing_writes_only_the_missing_frames(job_files, tmp_path):
    folder, job, mesh, capture, rig = job_files
    first = animate_to_files(job, range(1, 13), tmp_path / "arm.$F4.ply", chunk=4)
    assert first.written == 12
    for frame in (3, 7, 8):
        (tmp_path / f"arm.{frame:04d}.ply").unlink()
    kept = (tmp_path / "arm.0001.ply").stat().st_mtime_ns
    again = animate_to_files(job, range(1, 13), tmp_path / "arm.$F4.ply", chunk=4, skip_existing=True)
    assert sorted(again.frames) == [3.0, 7.0, 8.0] and len(again.skipped) == 9
    assert (tmp_path / "arm.0001.ply").stat().st_mtime_ns == kept
    assert again.frames[7.0]["sha256"] == first.frames[7.0]["sha256"]


def test_a_failing_frame_is_reported_and_the_rest_written(job_files, client, tmp_path):
    folder, job, mesh, capture, rig = job_files
    (tmp_path / "arm.0005.ply").mkdir()  # frame 5 cannot be written there, on any try
    manifest = animate_to_files(job, range(1, 11), tmp_path / "arm.$F4.ply", chunk=3, client=client, retries=1)
    assert sorted(manifest.failed) == [5.0] and manifest.retried == 1 and manifest.written == 9
    assert manifest.failed_ranges() == ["5"]
    result = run_cli(
        "animate", folder / "arm.obj", "--capture", folder / "cap.npz", "--rig", RIG, "--frames", "1-10",
        "-o", tmp_path / "cli" / "arm.$F4.ply", "--scheduler", "local:2", "--chunk", "4",
        "--manifest", tmp_path / "cli" / "manifest.json", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "10 frames written, 0 skipped, 0 retried, 0 failed" in result.stdout and "Warp" not in result.stdout
    (tmp_path / "cli" / "arm.0002.ply").unlink()
    (tmp_path / "cli" / "arm.0002.ply").mkdir()
    (tmp_path / "cli" / "arm.0006.ply").unlink()
    failing = run_cli(
        "animate", folder / "arm.obj", "--capture", folder / "cap.npz", "--rig", RIG, "--frames", "1-10",
        "-o", tmp_path / "cli" / "arm.$F4.ply", "--skip-existing", "--retries", "0", cwd=tmp_path,
    )  # fmt: skip
    assert failing.returncode == 1
    assert "1 frames written, 8 skipped, 0 retried, 1 failed" in failing.stdout and "failed frames 2" in failing.stdout


def test_usd_output_is_value_clips_read_as_one_time_sampled_mesh(job_files, client, tmp_path):
    pytest.importorskip("pxr", reason="usd-core is not installed")
    from pxr import Usd, UsdGeom

    folder, job, mesh, capture, rig = job_files
    manifest = animate_to_files(job, range(1, 21), tmp_path / "wave.usd", chunk=6, client=client)
    assert manifest.written == 20 and not manifest.failed
    assert sorted(p.name for p in (tmp_path / "wave.clips").iterdir()) == [
        "wave.1-6.usdc", "wave.13-18.usdc", "wave.19-20.usdc", "wave.7-12.usdc", "wave.manifest.usda",
    ]  # fmt: skip
    stage = Usd.Stage.Open(str(tmp_path / "wave.usd"))
    points = UsdGeom.Mesh(stage.GetDefaultPrim()).GetPointsAttr()
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 20.0)
    assert len(points.GetTimeSamples()) == 20
    for frame in (1, 6, 7, 13, 20):  # both sides of every clip boundary
        np.testing.assert_allclose(np.asarray(points.Get(frame)), expected_points(mesh, capture, rig, frame), atol=2e-5)
    again = animate_to_files(job, range(1, 21), tmp_path / "wave.usd", chunk=6, skip_existing=True)
    assert again.written == 0 and len(again.skipped) == 20


def test_a_pose_file_job_to_npz_point_caches(job_files, tmp_path):
    folder, job, mesh, capture, rig = job_files
    frames = {f: {"xforms": dict(zip(capture.paths, rig.region_xforms(f), strict=True))} for f in (2, 5, 9)}
    ws.save_pose(tmp_path / "seq.json", {}, frames=frames)
    pose_job = AnimateJob(mesh=job.mesh, capture=job.capture, poses=str(tmp_path / "seq.json"), threads=1)
    manifest = animate_to_files(pose_job, [2, 5, 9], tmp_path / "cache" / "arm.$F4.npz", chunk=2)
    assert manifest.written == 3 and not manifest.failed
    with np.load(tmp_path / "cache" / "arm.0005.npz") as cache:
        np.testing.assert_allclose(cache["points"], expected_points(mesh, capture, rig, 5), atol=2e-5)
        assert float(cache["frame"]) == 5.0 and cache["normals"].shape == (len(mesh.normals), 3)
    with pytest.raises(ws.UsageError, match="a rig or a pose file"):
        animate_to_files(AnimateJob(mesh=job.mesh, rig=job.rig, poses=pose_job.poses), [1], tmp_path / "x.$F.ply")


def test_ctrl_c_during_a_local_cluster_run_is_one_line(job_files, tmp_path):
    """Ctrl-C at a terminal signals the whole process group, the cluster's worker processes too: the run
    says one line and exits 130 (no worker's traceback), and every frame file it left is whole."""
    import subprocess
    import sys
    import time

    folder, _, mesh, _, _ = job_files
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "warp_skin.cli", "animate", folder / "arm.obj", "--capture", folder / "cap.npz",
         "--rig", RIG, "--frames", "1-2000", "-o", out / "arm.$F4.ply", "--scheduler", "local:2", "--chunk", "8",
         "--device", "cpu"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,  # its own process group, as a terminal's job (the group gets the signal)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # at its default, as at a terminal
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while not (out.is_dir() and len(list(out.glob("*.ply"))) >= 8) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines() == ["warp-skin: error: interrupted"]
    written = list(out.glob("*.ply"))
    assert written and len(written) < 2000
    for path in written:
        assert ws.load_mesh(path).point_count == mesh.point_count
