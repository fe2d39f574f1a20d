"""Skinning decomposition (``ws.decompose``, ``warp-skin decompose``): a sequence made by skinning a known
chain is recovered and deforms back through the kernels (float64 reference and Deformer), a motion no
skinning makes decomposes with the error falling every round, Dem Bones (py-dem-bones) on the same input
ends no better, and bad input is refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_one_line_error, run_cli
from reference import lbs_vectorized

import warp_skin as ws
from warp_skin import demo
from warp_skin.decomposition.solve import decompose


@pytest.fixture(scope="module")
def tube():
    """A 4-joint chain bending a 1,920-point tube over 16 frames (the true rest given)."""
    return demo.bending_tube(rings=80, segments=24, bones=4, frames=16)


def reconstruct(result, rest):
    capture = result.capture
    return np.stack(
        [lbs_vectorized(rest, capture.indices, capture.weights, capture.rest_inverse, x) for x in result.xforms]
    )


def test_a_skinned_sequence_is_recovered_and_deforms_back(tube, device):
    rest, faces, frames = tube
    result = decompose(frames, rest, bones=4, max_influences=4, faces=faces, device=device)
    size = result.size
    assert result.rmse[-1] <= 1e-4 * size, result.rmse
    capture = result.capture
    assert capture.region_count == 4 and capture.max_influences == 4
    used = capture.indices >= 0
    assert (capture.weights[used] >= 0).all()
    np.testing.assert_allclose(capture.weight_sums(), 1.0, atol=1e-5)
    again = reconstruct(result, rest)  # float64, apart from the solver
    rmse = np.sqrt(((again - frames) ** 2).sum(axis=2).mean())
    assert rmse <= 1e-4 * size and abs(rmse - result.rmse[-1]) <= 1e-6 * size
    deformed = ws.Deformer(capture, rest, device="cpu").deform(result.xforms)  # the kernels themselves
    np.testing.assert_allclose(deformed, frames, atol=2e-3 * size)
    # The bones' rest transforms are translations to their groups, and the poses their world transforms.
    np.testing.assert_allclose(result.rest_xforms[:, :3, :3], np.tile(np.eye(3), (4, 1, 1)))
    poses = result.poses(range(1, len(frames) + 1))
    np.testing.assert_array_equal(poses[3.0].xforms["bone2"], result.xforms[2, 2])


def test_the_same_seed_gives_the_same_result(tube):
    rest, faces, frames = tube
    runs = [decompose(frames[:8], rest, bones=3, iterations=4, faces=faces, seed=7, device="cpu") for _ in range(2)]
    np.testing.assert_array_equal(runs[0].capture.indices, runs[1].capture.indices)
    np.testing.assert_array_equal(runs[0].capture.weights, runs[1].capture.weights)
    np.testing.assert_array_equal(runs[0].xforms, runs[1].xforms)


def test_a_motion_no_skinning_makes_decomposes_with_the_error_falling(device):
    rest, faces, frames = demo.bending_tube(rings=60, segments=16, bones=3, frames=12, wave=0.02)
    seen = []
    result = decompose(frames, rest, bones=5, faces=faces, iterations=12, tolerance=0.0, device=device,
                       progress=lambda number, rmse: seen.append((number, rmse)))  # fmt: skip
    assert [n for n, _ in seen] == list(range(1, 14)) and [e for _, e in seen] == result.rmse
    assert all(b <= a * (1 + 1e-4) for a, b in zip(result.rmse, result.rmse[1:], strict=False)), result.rmse
    assert result.rmse[-1] < 0.7 * result.rmse[0]


def test_the_rounds_stop_at_the_precision_asked_for(tube):
    rest, faces, frames = tube
    exact = decompose(frames, rest, bones=4, faces=faces, tolerance=0.0, precision=0.0, iterations=12, device="cpu")
    assert len(exact.rmse) == 13  # every round: neither test ends them
    for precision in (1e-3, 1e-4):
        early = decompose(frames, rest, bones=4, faces=faces, tolerance=0.0, precision=precision, device="cpu")
        assert early.rmse[-1] <= precision * early.size
        # The first round at or under the precision is the last one run.
        assert all(r > precision * early.size for r in early.rmse[:-1]), early.rmse
    with pytest.raises(ws.UsageError, match="precision: 1.5"):
        decompose(frames, rest, bones=4, precision=1.5)


def test_no_worse_than_dem_bones_on_the_same_input(tube):
    dem_bones = pytest.importorskip("py_dem_bones", reason="py-dem-bones is not installed (the test extra)")
    rest, faces, frames = tube
    theirs = dem_bones.solve_skinning(rest, frames, 4, faces=faces, max_influences=4, iterations=30)
    points = np.einsum("bv,fbij,vj->fvi", theirs.weights, theirs.transforms, np.c_[rest, np.ones(len(rest))])[..., :3]
    their_rmse = np.sqrt(((points - frames) ** 2).sum(axis=2).mean())
    ours = decompose(frames, rest, bones=4, max_influences=4, iterations=30, faces=faces, device="cpu")
    assert ours.rmse[-1] <= their_rmse, (ours.rmse[-1], their_rmse)


def test_bad_input_is_refused(tube):
    rest, faces, frames = tube
    for kwargs, match in [
        (dict(frames=frames[:1], bones=2), "frames: 1 frame; decomposing a motion needs at least 2"),
        (dict(frames=frames, bones=0), "bones"),
        (dict(frames=frames, bones=len(rest) + 1), "bones: 1921 bones for 1920 points"),
        (dict(frames=frames, bones=2, max_influences=9), "max_influences: 9 .at most 8."),
        (dict(frames=np.where(np.arange(3)[None, None] == 1, np.nan, frames), bones=2), "frames"),
        (dict(frames=frames, rest=rest[:10], bones=2), "rest"),
    ]:
        with pytest.raises(ws.UsageError, match=match):
            decompose(**kwargs)


def test_decompose_cli(tmp_path, tube):
    rest, faces, frames = tube
    mesh = ws.Mesh(points=rest, faces=faces)
    ws.save_mesh(tmp_path / "rest.ply", mesh)
    for f, points in enumerate(frames, start=1):
        ws.save_mesh(tmp_path / f"tube.{f:04d}.ply", mesh, points)
    result = run_cli(
        "decompose", "tube.$F4.ply", "--frames", f"1-{len(frames)}", "--bones", "4", "--rest", "rest.ply",
        "-o", "out/tube.glb", "--poses", "out/poses.json", "--skeleton", "out/skel.$F4.bgeo.sc", "--device", "cpu",
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert f"decomposed {len(frames)} frames of 1920 points into 4 bones" in result.stdout
    assert (tmp_path / "out" / "skel.0016.bgeo.sc").is_file()
    asset = ws.load_gltf(tmp_path / "out" / "tube.glb")
    skin = asset.meshes[0]
    size = np.linalg.norm(np.ptp(rest, axis=0))
    for f in (0, 7, 15):
        posed = lbs_vectorized(skin.rest_points, skin.capture.indices, skin.capture.weights, skin.capture.rest_inverse,
                               skin.region_xforms("animation", f / 24.0))  # fmt: skip
        np.testing.assert_allclose(posed, frames[f], atol=2e-4 * size)
    poses = ws.load_pose(tmp_path / "out" / "poses.json", frame=16)
    assert sorted(poses.xforms) == ["bone0", "bone1", "bone2", "bone3"]
    ws.save_mesh(tmp_path / "tube.0005.ply", ws.Mesh(points=rest[:-3], faces=faces[:10]))
    assert_one_line_error(
        run_cli("decompose", "tube.$F4.ply", "--frames", "1-8", "--bones", "4", "-o", "x.npz", cwd=tmp_path),
        "tube.0005.ply: 1917 points, 10 triangles; frame 1 has 1920",
    )
    for args, match in [
        (["tube.$F4.ply", "--bones", "4", "-o", "x.npz"], "--frames: tube.$F4.ply is a sequence"),
        (["tube.$F4.ply", "--frames", "1-4", "--bones", "4", "-o", "x.ply"], "-o x.ply: a capture"),
        (["tube.abc", "--bones", "4", "-o", "x.npz"], "tube.abc: no such file"),
        (["tube.$F4.ply", "--frames", "1-4", "--bones", "0", "-o", "x.npz"], "bones"),
    ]:
        assert_one_line_error(run_cli("decompose", *args, cwd=tmp_path), match)
    assert not (tmp_path / "x.npz").exists()


def test_a_usd_point_cache_decomposes(tmp_path, tube):
    """A USD cache (as ``animate -o x.usdc`` writes it) read back as the sequence: its time samples are the
    frames; the capture decomposed from it deforms the rest points back to the cache."""
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    from warp_skin.io.usd import read_point_cache, write_usd

    rest, faces, frames = tube
    mesh = ws.Mesh(points=rest, faces=faces)
    write_usd(tmp_path / "cache.usdc", mesh, [(float(f), p) for f, p in enumerate(frames[:8], start=1)])
    times, points, triangles = read_point_cache(tmp_path / "cache.usdc")
    assert times == [float(f) for f in range(1, 9)] and len(triangles) == len(faces)
    np.testing.assert_allclose(points, frames[:8], atol=1e-6)
    ws.save_mesh(tmp_path / "rest.ply", mesh)
    result = run_cli("decompose", "cache.usdc", "--bones", "4", "--rest", "rest.ply", "-o", "cap.npz",
                     "--device", "cpu", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    capture = ws.load_capture(tmp_path / "cap.npz")
    assert capture.region_count == 4 and capture.point_count == len(rest)
    assert_one_line_error(
        run_cli("decompose", "cache.usdc", "--frames", "1-20", "--bones", "4", "-o", "x.npz", cwd=tmp_path),
        "--frames: cache.usdc has no time sample 9",
    )


def test_an_alembic_cache_decomposes(tmp_path, tube):
    """An Alembic cache (as ``animate -o x.abc`` writes it: clockwise polygons, samples at frame / fps) read
    back exactly as the sequence, and decomposed from the command line."""
    pytest.importorskip("alembic3d", reason="alembic3d is not installed (the alembic extra)")
    from warp_skin.io.alembic import read_alembic_cache, write_alembic

    rest, faces, frames = tube
    mesh = ws.Mesh(points=rest, faces=faces)
    write_alembic(tmp_path / "cache.abc", mesh, [(float(f), p) for f, p in enumerate(frames[:8], start=1)], fps=24.0)
    numbers, points, triangles = read_alembic_cache(tmp_path / "cache.abc", fps=24.0)
    assert numbers == [float(f) for f in range(1, 9)]
    np.testing.assert_allclose(points, frames[:8], atol=1e-6)
    np.testing.assert_array_equal(triangles, faces)  # the winding turned back
    ws.save_mesh(tmp_path / "rest.ply", mesh)
    result = run_cli("decompose", "cache.abc", "--bones", "4", "--rest", "rest.ply", "-o", "cap.json",
                     "--device", "cpu", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert ws.load_capture(tmp_path / "cap.json").region_count == 4


def test_scenes_decompose_as_they_are_deformed(tmp_path):
    """A glTF clip (--animation) and a UsdSkel stage decompose straight from the scene (its skins deformed
    here, the first frame the rest): the capture covers every skin's points; a glTF without --animation is
    refused by the option's name."""
    from helpers import ROBOT, SHARED_ASSETS, shared_asset

    robot = shared_asset(ROBOT, "pygltflib", "gltf")
    result = run_cli("decompose", robot, "--animation", "Wave", "--frames", "1-6", "--bones", "8", "--iterations", "4",
                     "-o", "robot.npz", "--poses", "poses.json", "--device", "cpu", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    capture = ws.load_capture(tmp_path / "robot.npz")
    assert capture.point_count == sum(len(m.rest_points) for m in ws.load_gltf(robot).meshes)
    assert_one_line_error(run_cli("decompose", robot, "--bones", "4", "-o", "x.npz", cwd=tmp_path), "--animation")
    stage = shared_asset(SHARED_ASSETS / "usd" / "openusd_lbs.usda", "pxr", "usd")
    result = run_cli("decompose", stage, "--bones", "4", "--iterations", "6", "-o", "lbs.json", "--device", "cpu",
                     cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "decomposed 30 frames of 104 points into 4 bones" in result.stdout


def test_a_point_cache_usd_core_baked_reads_as_baked(tmp_path):
    """``read_point_cache`` on a cache usd-core itself wrote: ``UsdSkel.BakeSkinning`` of the shared
    openusd_lbs stage (meshes and a Points prim, time-sampled points) exported to a file reads back as
    the baked points in world space, every point-based prim, at every time code."""
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    from helpers import SHARED_ASSETS, shared_asset
    from pxr import Usd, UsdGeom, UsdSkel
    from usd_reference import baked

    from warp_skin.io.usd import read_point_cache

    source = shared_asset(SHARED_ASSETS / "usd" / "openusd_lbs.usda", "pxr", "usd")
    stage = Usd.Stage.Open(str(source))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.Export(str(tmp_path / "baked.usda"))
    times, points, _ = read_point_cache(tmp_path / "baked.usda")
    frames = [float(t) for t in range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)]
    assert times == frames
    expected = baked(source, frames)
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.PointBased)]
    np.testing.assert_allclose(points, np.concatenate([expected[p.GetName()] for p in prims], axis=1), atol=1e-5)
