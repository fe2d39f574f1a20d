"""Point velocities from a frame sequence: central differences of the float64 reference, in every file kind."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_one_line_error, run_cli
from reference import lbs_vectorized

import warp_skin as ws

FRAMES = [1.0, 2.0, 4.0, 5.0, 8.0]  # uneven steps: the differences divide by each pair's own time
FPS = 24.0


def reference_velocities(folder, rig, capture) -> np.ndarray:
    """shape [frames, points, 3]: central differences of the float64 reference positions, one-sided at the
    ends, per second."""
    points = ws.load_mesh(folder / "arm.obj").points
    positions = np.stack(
        [
            lbs_vectorized(points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(f))
            for f in FRAMES
        ]
    )
    # The two-point central difference, (P[i+1] - P[i-1]) / (t[i+1] - t[i-1]) (np.gradient's second-order
    # form differs on uneven steps), from the reference positions.
    times = np.asarray(FRAMES) / FPS
    expected = np.empty_like(positions)
    for i in range(len(FRAMES)):
        before, after = max(i - 1, 0), min(i + 1, len(FRAMES) - 1)
        expected[i] = (positions[after] - positions[before]) / (times[after] - times[before])
    return expected


@pytest.mark.parametrize("suffix", ["ply", "bgeo.sc", "usda"])
def test_animate_writes_velocities(arm_rig_files, suffix):  # noqa: F811
    if suffix == "bgeo.sc":
        pytest.importorskip("blosc", reason="blosc is not installed (the houdini extra)")
    if suffix == "usda":
        pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    folder, rig, capture = arm_rig_files
    output = "skin.usda" if suffix == "usda" else f"skin.$F.{suffix}"
    result = run_cli(
        "animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1,2,4,5,8",
        "--fps", str(FPS), "--velocities", "-o", output, "--device", "cpu", cwd=folder,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    expected = reference_velocities(folder, rig, capture)
    scale = np.abs(expected).max()
    assert scale > 1.0  # the arm moves
    for i, frame in enumerate(FRAMES):
        if suffix == "usda":
            from pxr import Usd, UsdGeom

            stage = Usd.Stage.Open(str(folder / output))
            got = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Skin")).GetVelocitiesAttr().Get(frame))
        elif suffix == "ply":
            attributes = ws.load_mesh(folder / f"skin.{frame:g}.ply").point_attributes
            got = np.stack([attributes[f"v{axis}"] for axis in "xyz"], axis=1)
        else:
            got = ws.load_mesh(folder / f"skin.{frame:g}.bgeo.sc").houdini.numeric("point", "v")
        np.testing.assert_allclose(got, expected[i], atol=1e-4 * scale)


def test_velocities_refused_cleanly(arm_rig_files):  # noqa: F811
    folder, _, _ = arm_rig_files
    base = ["animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--velocities", "--device", "cpu"]
    assert_one_line_error(run_cli(*base, "--frames", "1-3", "-o", "s.$F.obj", cwd=folder), "OBJ files cannot hold")
    assert_one_line_error(run_cli(*base, "--frames", "2", "-o", "s.$F.ply", cwd=folder), "needs two or more frames")
    assert not list(folder.glob("s.*"))


@pytest.mark.parametrize("suffix", ["ply", "usda"])
def test_chunked_velocities_equal_one_run(arm_rig_files, suffix):  # noqa: F811
    # Chunks of 2 (with --skip-existing skipping one frame): each chunk deforms its neighbours too.
    if suffix == "usda":
        pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    folder, rig, capture = arm_rig_files
    expected = reference_velocities(folder, rig, capture)
    base = ["animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1,2,4,5,8",
            "--fps", str(FPS), "--velocities", "--device", "cpu", "--chunk", "2"]  # fmt: skip
    if suffix == "ply":
        (folder / "c.4.ply").write_text("already there")
        result = run_cli(*base, "--skip-existing", "-o", "c.$F.ply", cwd=folder)
        assert result.returncode == 0, result.stderr
        assert (folder / "c.4.ply").read_text() == "already there"
        for i, frame in enumerate(FRAMES):
            if frame == 4.0:
                continue
            attributes = ws.load_mesh(folder / f"c.{frame:g}.ply").point_attributes
            got = np.stack([attributes[f"v{axis}"] for axis in "xyz"], axis=1)
            np.testing.assert_allclose(got, expected[i], atol=1e-4 * np.abs(expected).max())
    else:
        from pxr import Usd, UsdGeom

        result = run_cli(*base, "-o", "c.usda", cwd=folder)
        assert result.returncode == 0, result.stderr
        stage = Usd.Stage.Open(str(folder / "c.usda"))
        attribute = UsdGeom.Mesh(stage.GetPrimAtPath("/Skin")).GetVelocitiesAttr()
        for i, frame in enumerate(FRAMES):
            np.testing.assert_allclose(np.array(attribute.Get(frame)), expected[i], atol=1e-4 * np.abs(expected).max())
