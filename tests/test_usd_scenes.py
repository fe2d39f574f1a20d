"""UsdSkel scenes: ``bake_usd`` / ``warp-skin bake`` against ``UsdSkel.BakeSkinning`` itself, in world
space at every whole frame, on OpenUSD's and usd-wg's test files and on scenes built with usd-core that
use each feature (tests/usd_scenes.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED_ASSETS, assert_one_line_error, run_cli

import warp_skin as ws

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
from pxr import Usd, UsdGeom, UsdSkel  # noqa: E402
from usd_scenes import (  # noqa: E402
    blend_shape_scene,
    features_scene,
    package_usdz,
    several_roots_scene,
)

from warp_skin.pipeline.bake import bake_usd  # noqa: E402

USD_ASSETS = SHARED_ASSETS / "usd"
SHARED_FILES = ["openusd_lbs.usda", "openusd_blendshapes.usda", "RiggedSimple.usdz"]


def baked_by_usd(source):
    """The stage as UsdSkel.BakeSkinning leaves it (on a flattened copy, in memory)."""
    stage = Usd.Stage.Open(Usd.Stage.Open(str(source)).Flatten())
    assert UsdSkel.BakeSkinning(stage.Traverse())
    return stage


def world_points(stage, path, time):
    prim = stage.GetPrimAtPath(path)
    cache = UsdGeom.XformCache(Usd.TimeCode(time))
    matrix = np.asarray(cache.GetLocalToWorldTransform(prim))
    geometry = UsdGeom.PointBased(prim)
    points = np.asarray(geometry.GetPointsAttr().Get(time), dtype=np.float64)
    world = np.c_[points, np.ones(len(points))] @ matrix
    normals = geometry.GetNormalsAttr().Get(time)
    if normals is not None and len(normals):
        normals = np.asarray(normals, dtype=np.float64) @ np.linalg.inv(matrix[:3, :3]).T
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    else:
        normals = None
    return world[:, :3], normals, matrix


def assert_bakes_agree(source, tmp_path, *, suffix=".usdc", device="cpu", clip_writers=0):
    """Ours and BakeSkinning's agree in world space within 1e-5 of the scene's size at every whole frame
    (with ``clip_writers``, also halfway between samples, where clips meet): points, normals (to 1e-4 in
    direction) and rigid transforms; the points' samples and defaults are BakeSkinning's. Returns the report."""
    report = bake_usd(source, tmp_path / f"ours{suffix}", device=device, clip_writers=clip_writers)
    ours = Usd.Stage.Open(str(report.output))
    reference = baked_by_usd(source)
    assert report.point_prims or report.xform_prims
    for path in report.point_prims:  # the same samples: a reader between them interpolates the same
        theirs = UsdGeom.PointBased(reference.GetPrimAtPath(path)).GetPointsAttr()
        mine = UsdGeom.PointBased(ours.GetPrimAtPath(path)).GetPointsAttr()
        assert mine.GetTimeSamples() == theirs.GetTimeSamples()
        default = np.asarray(theirs.Get(), dtype=np.float64)  # the rest points, or a still prim's skinned ones
        size = max(1e-9, float(np.ptp(default, axis=0).max()))
        np.testing.assert_allclose(np.asarray(mine.Get()), default, atol=1e-5 * size, err_msg=f"{path} default")
    whole = np.arange(np.ceil(ours.GetStartTimeCode()), np.floor(ours.GetEndTimeCode()) + 1)
    times = set(report.frames) | {float(f) for f in whole}
    if clip_writers:
        times |= {(a + b) / 2 for a, b in zip(report.frames, report.frames[1:], strict=False)}
    for time in sorted(times):
        for path in report.point_prims:
            mine, my_normals, _ = world_points(ours, path, time)
            theirs, their_normals, _ = world_points(reference, path, time)
            size = max(1e-9, float(np.ptp(theirs, axis=0).max()))
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-5 * size, err_msg=f"{path} at {time}")
            if their_normals is not None:
                np.testing.assert_allclose(my_normals, their_normals, atol=1e-4, err_msg=f"{path} normals at {time}")
        for path in report.xform_prims:
            _, _, mine = world_points_or_xform(ours, path, time)
            _, _, theirs = world_points_or_xform(reference, path, time)
            np.testing.assert_allclose(mine, theirs, atol=1e-5 * max(1.0, np.abs(theirs).max()))
    # The bindings are off, as BakeSkinning leaves them: no SkelRoot, no baked prim binding a skeleton.
    assert not [p for p in ours.Traverse() if p.IsA(UsdSkel.Root)]
    for path in report.point_prims + report.xform_prims:
        assert not UsdSkel.BindingAPI(ours.GetPrimAtPath(path)).GetSkeletonRel().GetTargets()
    return report


def world_points_or_xform(stage, path, time):
    prim = stage.GetPrimAtPath(path)
    matrix = np.asarray(UsdGeom.XformCache(Usd.TimeCode(time)).GetLocalToWorldTransform(prim))
    return None, None, matrix


@pytest.mark.parametrize("name", SHARED_FILES)
def test_shared_usd_files_bake_as_usdskel_does(name, tmp_path):
    source = USD_ASSETS / name
    if not source.is_file():
        pytest.skip(f"{source} is not here (../shared/assets/usd)")
    report = assert_bakes_agree(source, tmp_path)
    if name == "openusd_lbs.usda":  # meshes with vertex and faceVarying normals, curves, implicit gprims
        assert len(report.point_prims) == 4 and len(report.xform_prims) == 3
        assert len(report.frames) == 30


@pytest.mark.parametrize("method", ["classicLinear", "dualQuaternion"])
def test_a_scene_of_every_binding_feature_bakes_as_usdskel_does(method, tmp_path):
    # Element size 3, a skel:joints subset in its own order, geomBindTransform, the mesh's, the
    # skeleton's and the root's own (animated) transforms, an inherited skel:skeleton, a rigid mesh
    # and a rigid Sphere, samples between frames, 30 time codes a second. Dual quaternions get
    # rigid joint animation (UsdSkel's DQS and ours split scale apart differently).
    source = features_scene(tmp_path / "features.usda", method=method, rigid_anim=method == "dualQuaternion")
    report = assert_bakes_agree(source, tmp_path)
    assert report.point_prims == ("/World/Character/Body",)
    assert report.xform_prims == ("/World/Character/Plate", "/World/Character/Ball")  # rigid, as BakeSkinning
    scene = ws.load_usd(source)
    assert scene.fps == 30.0 and [s.rigid for s in scene.skins] == [False, True, True]
    assert scene.skins[0].capture.max_influences == 3 and scene.skins[0].capture.paths[0] == "hip/knee/ankle"


def test_blend_shapes_with_inbetweens_and_negative_weights_bake_as_usdskel_does(tmp_path):
    source = blend_shape_scene(tmp_path / "face.usda")
    assert_bakes_agree(source, tmp_path)
    skin = ws.load_usd(source).skins[0]
    assert skin.shapes.names == ["idle", "dense", "sparse"]
    assert [t.weight for t in skin.shapes.shapes[2].targets] == [0.5, 1.0, 1.5]


def test_several_skel_roots_and_crate_and_usdz_sources(tmp_path):
    crate = several_roots_scene(tmp_path / "two.usdc")
    report = assert_bakes_agree(crate, tmp_path, suffix=".usda")
    assert report.point_prims == ("/Left/Mesh", "/Right/Mesh")
    package_usdz(crate, tmp_path / "two.usdz")
    assert_bakes_agree(tmp_path / "two.usdz", tmp_path)


@pytest.mark.parametrize("odd", [(0.5,), (0.5, 0.7, 0.9)])
def test_a_blend_shape_weight_sample_of_the_wrong_length_bakes_as_usdskel_does(tmp_path, odd):
    """BakeSkinning bakes a stage with a malformed weights sample: the weights go to the shapes in order as
    far as both reach (measured: 1 weight of 2 drives the first shape alone; 3 of 2 drop the last), and
    usd-core holds the earlier sample between two of different sizes. We do the same, and say so."""
    source = blend_shape_scene(tmp_path / "odd.usda", weights_per_time={1: (0.5, 0.5), 3: odd, 5: (1.0, 0.25)})
    report = assert_bakes_agree(source, tmp_path)
    assert len(report.notices) == 2  # at 3 and at 4 (which holds 3's sample)
    assert report.notices[0].endswith(
        f"/Face/Skel/Anim.blendShapeWeights: {len(odd)} weights at time 3 for 2 blendShapes: the first "
        f"{min(len(odd), 2)} applied in order, as UsdSkel.BakeSkinning does"
    )
    result = run_cli("bake", source, "-o", "out.usdc", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert f"warp-skin: notice: {report.notices[0]}" in result.stdout


def test_zero_weights_are_no_influence_and_the_used_pairs_come_first():
    """openusd_lbs.usda's meshes have zero weights among their influences: each point's capture holds the
    file's non-zero (joint, weight) pairs, in the file's order, then unused slots (-1, 0)."""
    source = USD_ASSETS / "openusd_lbs.usda"
    if not source.exists():
        pytest.skip(f"{source} is not in the shared assets")
    stage = Usd.Stage.Open(str(source))
    for skin in ws.load_usd(source).skins:
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(skin.path))
        k = skin.capture.indices.shape[1]
        joints = np.asarray(binding.GetJointIndicesPrimvar().Get()).reshape(-1, k)
        weights = np.asarray(binding.GetJointWeightsPrimvar().Get()).reshape(-1, k)
        joints = np.broadcast_to(joints, skin.capture.indices.shape)  # a constant binding: one row for all
        weights = np.broadcast_to(weights, skin.capture.indices.shape)
        for point in range(skin.capture.point_count):
            used = weights[point] != 0
            expected = list(zip(joints[point][used], weights[point][used], strict=True))
            expected += [(-1, 0.0)] * (k - len(expected))
            got = list(zip(skin.capture.indices[point], skin.capture.weights[point], strict=True))
            assert [(int(j), float(w)) for j, w in got] == [(int(j), float(w)) for j, w in expected], (skin.path, point)


def test_the_bake_command(tmp_path):
    source = features_scene(tmp_path / "features.usda")
    result = run_cli("bake", source, "-o", "baked.usda", "--frames", "2-4", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert "warp-skin: baked 1 point prims and 2 rigid transforms at 3 frames" in result.stdout
    stage = Usd.Stage.Open(str(tmp_path / "baked.usda"))
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Character/Body")).GetPointsAttr()
    assert points.GetTimeSamples() == [2.0, 3.0, 4.0]
    for bad, message in [
        (("missing.usda", "-o", "x.usdc"), "missing.usda: no such file"),
        ((source, "-o", "x.ply"), "--output: x.ply: a baked stage is .usd, .usda, .usdc"),
        ((source, "-o", str(source)), "is the scene itself"),
    ]:
        assert_one_line_error(run_cli("bake", *bad, cwd=tmp_path), message)


def test_load_usd_errors(tmp_path):
    (tmp_path / "plain.usda").write_text('#usda 1.0\ndef Xform "A" {}\n')
    with pytest.raises(ws.FileFormatError, match="plain.usda: no skinned prim"):
        ws.load_usd(tmp_path / "plain.usda")
    (tmp_path / "broken.usda").write_text("#usda 1.0\ndef Xform {{{\n")
    with pytest.raises(ws.FileFormatError, match="broken.usda: not a USD stage"):
        ws.load_usd(tmp_path / "broken.usda")
    with pytest.raises(ws.UsageError, match="USD scenes are"):
        ws.load_usd(tmp_path / "scene.obj")


@pytest.mark.parametrize("name", SHARED_FILES)
def test_animate_writes_the_scene_in_world_space_as_usdskel_poses_it(name, tmp_path):
    source = USD_ASSETS / name
    if not source.is_file():
        pytest.skip(f"{source} is not here (../shared/assets/usd)")
    result = run_cli("animate", source, "--frames", "1-3", "-o", "out/x.$F4.ply", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    reference = baked_by_usd(source)
    scene = ws.load_usd(source)
    point_prims = [s.path for s in scene.skins if s.mesh is not None]
    for frame in (1, 2, 3):
        written = ws.load_mesh(tmp_path / "out" / f"x.{frame:04d}.ply").points
        expected = []
        for path in point_prims:
            prim = reference.GetPrimAtPath(path)
            if UsdGeom.PointBased(prim).GetPointsAttr().GetNumTimeSamples():
                expected.append(world_points(reference, path, frame)[0])
            else:  # rigid: BakeSkinning moved its transform, not its points
                matrix = np.asarray(UsdGeom.XformCache(Usd.TimeCode(frame)).GetLocalToWorldTransform(prim))
                rest = np.asarray(UsdGeom.PointBased(prim).GetPointsAttr().Get(), dtype=np.float64)
                expected.append((np.c_[rest, np.ones(len(rest))] @ matrix)[:, :3])
        expected = np.concatenate(expected)
        size = float(np.ptp(expected, axis=0).max())
        np.testing.assert_allclose(written, expected, atol=1e-5 * size)


def test_animate_a_usd_scene_in_chunks_and_to_houdini(tmp_path):
    source = features_scene(tmp_path / "features.usda")
    plain = run_cli("animate", source, "--frames", "1-4", "-o", "a/x.$F4.bgeo.sc", "--device", "cpu", cwd=tmp_path)
    chunked = run_cli(
        "animate", source, "--frames", "1-4", "--chunk", "2", "-o", "b/x.$F4.bgeo.sc", "--device", "cpu", cwd=tmp_path
    )
    assert plain.returncode == 0 and chunked.returncode == 0, plain.stderr + chunked.stderr
    for frame in range(1, 5):
        a = ws.load_mesh(tmp_path / "a" / f"x.{frame:04d}.bgeo.sc").points
        b = ws.load_mesh(tmp_path / "b" / f"x.{frame:04d}.bgeo.sc").points
        np.testing.assert_array_equal(a, b)
    bad = run_cli("animate", source, "--rig", "r.json", "-o", "c.ply", cwd=tmp_path)
    assert_one_line_error(bad, "--rig: a USD stage carries its own skinning")


def test_info_lists_a_stages_skinned_prims_and_time_range(tmp_path):
    source = features_scene(tmp_path / "features.usda")
    result = run_cli("info", source, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "skinned      3 prims" in result.stdout and "1 skeletons" in result.stdout
    assert "/World/Character/Body" in result.stdout and "K=3 of 3 joints" in result.stdout
    assert "time         1 to 6 (5 frames, 30 time codes a second)" in result.stdout  # 24 frames a second
    summary = __import__("json").loads(run_cli("info", source, "--json", cwd=tmp_path).stdout)
    assert [p["kind"] for p in summary["prims"]] == ["points", "rigid", "rigid"]


def test_instanced_skel_roots_are_baked_not_skipped(tmp_path):
    from usd_scenes import instanced_scene

    character = several_roots_scene(tmp_path / "character.usda")
    instanced = instanced_scene(tmp_path / "instanced.usda", character)
    plain = instanced_scene(tmp_path / "plain.usda", character, instanceable=False)
    stage = Usd.Stage.Open(str(instanced))
    meshes = [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == 2 and all(p.IsInstanceProxy() for p in meshes)
    report = bake_usd(instanced, tmp_path / "baked.usdc", device="cpu")
    assert report.point_prims == ("/Crowd/P0/C/Mesh", "/Crowd/P1/C/Mesh")
    ours = Usd.Stage.Open(str(report.output))
    reference = baked_by_usd(plain)  # BakeSkinning skips instances: the same scene without them
    for time in report.frames:
        for path in report.point_prims:
            np.testing.assert_allclose(
                world_points(ours, path, time)[0], world_points(reference, path, time)[0], atol=1e-5
            )


def test_a_scenes_frames_keep_its_meshes_apart(tmp_path):
    # USD: one prim a mesh (at its own prim path, in world space); Houdini: a name primitive attribute;
    # OBJ: a group a mesh; PLY: each point's part number.
    source = USD_ASSETS / "openusd_lbs.usda"
    if not source.is_file():
        pytest.skip(f"{source} is not here (../shared/assets/usd)")
    for output in ("o/all.usda", "o/x.$F4.bgeo.sc", "o/x.$F4.obj", "o/x.$F4.ply"):
        result = run_cli("animate", source, "--frames", "1-2", "-o", output, "--device", "cpu", cwd=tmp_path)
        assert result.returncode == 0, result.stderr
    reference = baked_by_usd(source)
    stage = Usd.Stage.Open(str(tmp_path / "o" / "all.usda"))
    paths = ["/Root/Mesh", "/Root/MeshWithFaceVaryingNormals", "/Root/MeshWithNormals", "/Root/Curves"]
    assert [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)] == paths
    for path in paths:
        written = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(2), dtype=np.float64)
        np.testing.assert_allclose(written, world_points(reference, path, 2)[0], atol=1e-5)
    from warp_skin.io.houdini import read_geometry

    geometry = read_geometry(tmp_path / "o" / "x.0002.bgeo.sc")
    names = geometry.string("primitive", "name")
    assert sorted(set(names)) == sorted(paths[:3])  # the curves have no faces to name
    obj = (tmp_path / "o" / "x.0002.obj").read_text()
    assert [line for line in obj.splitlines() if line.startswith("g ")] == [f"g {p}" for p in paths]
    ply = ws.load_mesh(tmp_path / "o" / "x.0002.ply")
    assert np.bincount(ply.point_attributes["part"].astype(int)).tolist() == [40, 12, 12, 40]


def test_convert_writes_each_prims_mesh_capture_and_poses(tmp_path):
    source = features_scene(tmp_path / "features.usda")
    result = run_cli("convert", source, "-o", "parts", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "for 2 skinned prims at 5 frames" in result.stdout and "left out 1 prims with no points" in result.stdout
    body = "World_Character_Body"
    again = run_cli(
        "deform", f"parts/{body}.ply", "--capture", f"parts/{body}.capture.json", "--pose", f"parts/{body}.pose.json",
        "--frame", "1", "-o", "body1.ply", "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    expected = world_points(baked_by_usd(source), "/World/Character/Body", 1.0)[0]
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "body1.ply").points, expected, atol=1e-5)


def test_a_scene_nothing_animates_bakes_its_default_as_usdskel_does(tmp_path):
    """Skinning that does not vary (the animation's values set once, no samples): BakeSkinning writes the
    skinned points as the default value and no samples; so do we (a reader at the default time gets the
    posed mesh, not the rest one)."""
    source = blend_shape_scene(tmp_path / "still.usda")
    stage = Usd.Stage.Open(str(source))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Face/Skel/Anim"))
    for attribute in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr(),
                      anim.GetBlendShapeWeightsAttr()):  # fmt: skip
        value = attribute.Get(2)
        attribute.Clear()
        attribute.Set(value)
    stage.GetRootLayer().Save()
    report = assert_bakes_agree(source, tmp_path)
    assert report.frames == ()
    ours = Usd.Stage.Open(str(report.output))
    points = UsdGeom.Mesh(ours.GetPrimAtPath("/Face/Mesh")).GetPointsAttr()
    reference = baked_by_usd(source)  # held: the flattened stage lives as long as this name
    theirs = UsdGeom.Mesh(reference.GetPrimAtPath("/Face/Mesh")).GetPointsAttr()
    assert points.GetTimeSamples() == [] == theirs.GetTimeSamples()
    np.testing.assert_allclose(np.asarray(points.Get()), np.asarray(theirs.Get()), atol=1e-5)


# --- value clips written by worker processes (bake_usd(clip_writers=N), warp-skin bake --clip-writers) ---
def test_a_bake_written_as_value_clips_opens_as_usdskels_stage(tmp_path):
    # Four point prims (vertex and faceVarying normals, curves), three rigid ones, 30 frames in two clips.
    source = USD_ASSETS / "openusd_lbs.usda"
    if not source.is_file():
        pytest.skip(f"{source} is not here (../shared/assets/usd)")
    shared = Path("/dev/shm")
    chunks_before = set(shared.glob("warp_skin_clips_*")) if shared.is_dir() else set()
    report = assert_bakes_agree(source, tmp_path, clip_writers=2)
    assert report.clips == tmp_path / "ours.clips"
    assert sorted(p.name for p in report.clips.iterdir()) == [
        "ours.1-15.usdc", "ours.16-30.usdc", "ours.manifest.usda", "ours.rest.usdc"
    ]  # fmt: skip
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    if shared.is_dir():  # the chunks' shared buffers are gone
        assert set(shared.glob("warp_skin_clips_*")) == chunks_before


def test_value_clips_of_a_frame_each_samples_between_frames_and_a_usda_output(tmp_path, monkeypatch, device):
    from warp_skin.pipeline.bake import clips

    # A chunk a frame (more chunks than writers can hold at once), samples between whole frames, 30 fps;
    # each layer's last sample read from the next chunk's file; on CUDA through page-locked staging.
    monkeypatch.setattr(clips, "CHUNK_BYTES", 1)
    source = features_scene(tmp_path / "features.usda", method="classicLinear")
    report = assert_bakes_agree(source, tmp_path, suffix=".usda", device=device, clip_writers=2)
    layers = sorted(p.name for p in report.clips.iterdir() if p.name not in ("ours.manifest.usda", "ours.rest.usdc"))
    assert len(layers) == len(report.frames) > 4
    (tmp_path / "two").mkdir()
    assert_bakes_agree(several_roots_scene(tmp_path / "two.usdc"), tmp_path / "two", device=device, clip_writers=3)


def test_a_failed_clip_bake_leaves_an_older_output_and_its_clips_as_they_were(tmp_path, monkeypatch):
    from warp_skin.pipeline.bake import clips, usdskel

    source = several_roots_scene(tmp_path / "two.usda")
    bake_usd(source, tmp_path / "out.usdc", device="cpu", clip_writers=2)
    before = {p.name: p.read_bytes() for p in [tmp_path / "out.usdc", *(tmp_path / "out.clips").iterdir()]}
    monkeypatch.setattr(clips, "CHUNK_BYTES", 1)  # a layer a frame: some written before the fault
    frame = usdskel._clip_frame
    monkeypatch.setattr(usdskel, "_clip_frame", lambda w, b, time: frame(w, b, time) if time < 3 else _fault())
    with pytest.raises(OSError, match="disk full"):
        bake_usd(source, tmp_path / "out.usdc", device="cpu", clip_writers=2)
    after = {p.name: p.read_bytes() for p in [tmp_path / "out.usdc", *(tmp_path / "out.clips").iterdir()]}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.clips", "out.usdc", "two.usda"]
    with pytest.raises(ws.UsageError, match="clip_writers: -1"):
        bake_usd(source, tmp_path / "x.usdc", clip_writers=-1)


def _fault():
    raise OSError(28, "disk full")


def test_clip_chunks_go_to_the_temporary_folder_where_shared_memory_has_no_room(tmp_path, monkeypatch):
    import tempfile

    from warp_skin.pipeline.bake import clips

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(clips, "SHARED_MEMORY", tmp_path / "no-shm")  # no such folder: no room
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    chosen = []
    folder_for = clips._scratch_folder
    monkeypatch.setattr(clips, "_scratch_folder", lambda needed: chosen.append(folder_for(needed)) or chosen[-1])
    (tmp_path / "out").mkdir()
    assert_bakes_agree(several_roots_scene(tmp_path / "two.usda"), tmp_path / "out", clip_writers=2)
    assert [folder.parent for folder in chosen] == [scratch]
    assert list(scratch.iterdir()) == []  # the chunks gone with the bake


def test_a_chunk_with_no_room_is_one_error_naming_its_folder_and_nothing_is_written(tmp_path, monkeypatch):
    from warp_skin.pipeline.bake import clips

    def no_room(handle, rows, offset):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(clips, "_write_rows", no_room)
    source = several_roots_scene(tmp_path / "two.usda")
    with pytest.raises(ws.FileFormatError, match=r"warp_skin_clips_\w+: no room for a \d+ MB chunk of clip frames "
                       r"\(No space left on device\)"):  # fmt: skip
        bake_usd(source, tmp_path / "out.usdc", device="cpu", clip_writers=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.usda"]


def test_the_bake_command_writes_value_clips(tmp_path):
    source = several_roots_scene(tmp_path / "two.usda")
    result = run_cli("bake", source, "-o", "baked.usdc", "--clip-writers", "2", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0 and result.stderr == "", result.stderr
    assert "(the point samples in value clips in baked.clips)" in result.stdout
    reference = baked_by_usd(source)
    ours = Usd.Stage.Open(str(tmp_path / "baked.usdc"))
    for time in (1.0, 2.5, 4.0):
        for path in ("/Left/Mesh", "/Right/Mesh"):
            np.testing.assert_allclose(
                world_points(ours, path, time)[0], world_points(reference, path, time)[0], atol=1e-5
            )
    assert_one_line_error(
        run_cli("bake", source, "-o", "x.usdc", "--clip-writers", "-2", cwd=tmp_path),
        "--clip-writers: -2 (a whole number, 0 to 256)",
    )


def test_a_script_baking_with_clip_writers_outside_a_main_guard_bakes_once(tmp_path):
    # Writers from the fork server start without the script's main module, so they do not run the
    # script (and its bake) again as a process pool's children otherwise do: one bake, BakeSkinning's.
    source = several_roots_scene(tmp_path / "two.usda")
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import threading, time\n"
        "threading.Thread(target=time.sleep, args=(60,), daemon=True).start()  # a thread: the fork server\n"
        "print('script started')\n"
        "from warp_skin.pipeline.bake import bake_usd\n"
        f"bake_usd({str(source)!r}, 'out.usdc', device='cpu', clip_writers=2)\n"
    )
    result = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("script started") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.clips", "out.usdc", "two.usda", "unguarded.py"]
    ours, reference = Usd.Stage.Open(str(tmp_path / "out.usdc")), baked_by_usd(source)
    for time in (1.0, 2.5, 4.0):
        for path in ("/Left/Mesh", "/Right/Mesh"):
            np.testing.assert_allclose(
                world_points(ours, path, time)[0], world_points(reference, path, time)[0], atol=1e-5
            )
