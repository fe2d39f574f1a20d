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
        cwd=cwd, capture_output=True, text=True, timeout=600,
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
