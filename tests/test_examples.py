"""The examples run as a user runs them (subprocesses), quickly, and write what they say."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

import warp_skin as ws

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name, *args, cwd):
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--device", "cpu", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return result


def test_deform_arm_writes_bent_meshes(tmp_path):
    result = run_example("deform_arm.py", "--num-frames", "3", "--output-dir", tmp_path / "arm", cwd=tmp_path)
    out = tmp_path / "arm"
    for angle in ("000", "060", "120"):
        assert (out / f"arm_bend_{angle}.obj").is_file() and (out / f"arm_bend_{angle}.ply").is_file()
        assert f"arm_bend_{angle}.obj" in result.stdout
    rest = ws.load_mesh(out / "arm_rest.obj")
    straight = ws.load_mesh(out / "arm_bend_000.obj")
    np.testing.assert_allclose(straight.points, rest.points, atol=1e-6)
    bent = ws.load_mesh(out / "arm_bend_120.ply")
    # The wrist ring turns 120 degrees about the elbow (x axis at z = -1): its centre lands here.
    wrist = bent.points[-32:].mean(axis=0)
    np.testing.assert_allclose(wrist, [0.0, np.sin(np.radians(120)), -1 - np.cos(np.radians(120))], atol=1e-4)


def test_twist_wrist_shows_dqs_keeping_the_radius(tmp_path):
    result = run_example("twist_wrist.py", "--num-frames", "2", "--output-dir", tmp_path / "twist", cwd=tmp_path)
    last = [line for line in result.stdout.splitlines() if line.strip().startswith("180.0")][0]
    linear, dual, blend = (float(cell) for cell in last.split("|")[1:])
    assert linear < 0.01 and abs(dual - 0.15) < 0.0075 and linear < blend < dual
    assert len(list((tmp_path / "twist").glob("twist_*.ply"))) == 6


def test_fit_pose_residual_falls(tmp_path):
    result = run_example("fit_pose.py", "--num-frames", "60", "--output-dir", tmp_path / "fit", cwd=tmp_path)
    residuals = [float(line.split()[-1]) for line in result.stdout.splitlines() if "RMS residual" in line]
    assert len(residuals) >= 3 and residuals[-1] < 0.5 * residuals[0]
    assert (tmp_path / "fit" / "fitted.ply").is_file()


def test_torch_interop_is_zero_copy(tmp_path):
    import pytest

    pytest.importorskip("torch")
    result = run_example("torch_interop.py", "--num-frames", "3", "--output-dir", tmp_path / "torch", cwd=tmp_path)
    assert "zero-copy" in result.stdout and (tmp_path / "torch" / "last_pose.ply").is_file()


def test_delta_mush_elbow_keeps_more_of_the_cross_section(tmp_path):
    result = run_example(
        "delta_mush_elbow.py",
        "--num-frames",
        "2",
        "--smooth-iterations",
        "20",
        "--output-dir",
        tmp_path / "e",
        cwd=tmp_path,
    )
    last = [line for line in result.stdout.splitlines() if line.strip().startswith("120°")][0]
    linear, dual, mush = (float(cell) for cell in last.split("|")[1:])
    assert linear < 0.6 and dual > 0.95 and linear + 0.15 < mush < 1.05
    assert len(list((tmp_path / "e").glob("elbow_*.ply"))) == 6


def test_blend_shapes_example_grows_the_bulge(tmp_path):
    result = run_example("blend_shapes.py", "--num-frames", "3", "--output-dir", tmp_path / "s", cwd=tmp_path)
    radii = [float(line.split("|")[2]) for line in result.stdout.splitlines() if "°" in line]
    # Weight 0, 0.5 (the in-between: 0.05 at its own centre, less at z = -0.5), 1 (0.08 at z = -0.5).
    assert radii[0] == 0.15 and 0.15 < radii[1] < 0.2 and abs(radii[2] - 0.23) < 1e-3
    assert ws.load_shapes(tmp_path / "s" / "shapes.json").names == ["biceps"]


def test_transfer_weights_moves_the_arms_capture(tmp_path):
    result = run_example("transfer_weights.py", "--num-frames", "2", "--output-dir", tmp_path / "t", cwd=tmp_path)
    assert result.stdout.count("weights sum to 1: True") == 3
    difference = float(result.stdout.split("analytic capture ")[1].split()[0])
    assert difference < 0.05  # the remesh gets the analytic weights of its own points, to the tessellation
    for name in ("arm", "remeshed", "sleeve"):
        assert (tmp_path / "t" / f"{name}_bend_090.ply").is_file()
    # The sleeve follows the elbow: its bent middle ring stays near the bent arm, not where it was at rest.
    gaps = [float(line.split("ring ")[1].split("-")[0]) for line in result.stdout.splitlines() if "elbow" in line]
    assert all(0.0 < gap < 0.05 for gap in gaps)
