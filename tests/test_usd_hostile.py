"""Hostile UsdSkel stages: what BakeSkinning cannot use is refused by name, usd-core's own diagnostics
stay inside warp-skin's one error line, and a stage's range is bounded.

Each case edits a working stage (tests/usd_scenes.py's blend shape face) one way, then checks the
library's error and the command line's contract: exit 2, exactly one line on stderr, no output file.
"""

from __future__ import annotations

import math

import pytest
from helpers import run_cli

import warp_skin as ws

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
from pxr import Gf, Sdf, Usd, UsdSkel, Vt  # noqa: E402
from usd_scenes import blend_shape_scene  # noqa: E402

SKEL, ANIM, MESH = "/Face/Skel", "/Face/Skel/Anim", "/Face/Mesh"


def _edited(tmp_path, edit, name="face.usda"):
    path = blend_shape_scene(tmp_path / name)
    stage = Usd.Stage.Open(str(path))
    edit(stage)
    stage.GetRootLayer().Save()
    return path


def _element_size_zero(stage):
    """As a hand-edited file can say it (usd-core's own setter refuses 0): the metadata written directly."""
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH))
    for primvar in (binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()):
        primvar.GetAttr().SetMetadata("elementSize", 0)


def _element_size_not_dividing(stage):
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH))
    binding.GetJointIndicesPrimvar().SetElementSize(5)
    binding.GetJointWeightsPrimvar().SetElementSize(5)


def _one_bind_transform(stage):
    UsdSkel.Skeleton(stage.GetPrimAtPath(SKEL)).GetBindTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)]))


def _nan_bind_transform(stage):
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(SKEL))
    values = list(skel.GetBindTransformsAttr().Get())
    values[1] = Gf.Matrix4d(*([math.nan] * 16))
    skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray(values))


def _projective_rest_transform(stage):
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(SKEL))
    values = list(skel.GetRestTransformsAttr().Get())
    matrix = Gf.Matrix4d(1)
    matrix.SetColumn(3, Gf.Vec4d(0.5, 0, 0, 1))
    values[0] = matrix
    skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray(values))


def _nan_animation(stage):
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIM))
    anim.GetTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(math.nan, 0, 0), Gf.Vec3f(0, 1, 0)]), 3)


def _nan_rotation(stage):
    rotation = Gf.Quatf(1, Gf.Vec3f(0, 0, 0))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIM))
    anim.GetRotationsAttr().Set(Vt.QuatfArray([rotation, Gf.Quatf(math.nan, Gf.Vec3f(0, 0, 0))]), 2)


def _empty_joint_name(stage):
    UsdSkel.Skeleton(stage.GetPrimAtPath(SKEL)).GetJointsAttr().Set(["hip", ""])


def _repeated_joint_name(stage):
    UsdSkel.Skeleton(stage.GetPrimAtPath(SKEL)).GetJointsAttr().Set(["hip", "hip"])


def _missing_skeleton(stage):
    UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetSkeletonRel().SetTargets([Sdf.Path("/Face/Gone")])


def _zero_rate(stage):
    stage.SetTimeCodesPerSecond(0)


def _negative_fps(stage):
    stage.SetFramesPerSecond(-24)


def _index_weight_counts(stage):
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH))
    weights = list(binding.GetJointWeightsPrimvar().Get())
    binding.GetJointWeightsPrimvar().Set(Vt.FloatArray(weights[:-2]))


CASES = [
    (_element_size_zero, "/Face/Mesh.primvars:skel:jointIndices: elementSize 0 (needs 1 or more)"),
    (_element_size_not_dividing, "/Face/Mesh.primvars:skel:jointIndices: 48 values, not a multiple of elementSize 5"),
    (_one_bind_transform, "/Face/Skel.bindTransforms: 1 transforms for 2 joints"),
    (_nan_bind_transform, "/Face/Skel.bindTransforms: transform 1 ('hip/knee') is not finite"),
    (_projective_rest_transform, "/Face/Skel.restTransforms: transform 0 ('hip'): not an affine transform"),
    (_nan_animation, "/Face/Skel/Anim.translations: not finite at time 3"),
    (_nan_rotation, "/Face/Skel/Anim.rotations: not finite at time 2"),
    (_empty_joint_name, "/Face/Skel.joints: joint 1 has an empty name"),
    (_repeated_joint_name, "/Face/Skel.joints: 'hip' is named more than once"),
    (_missing_skeleton, "/Face/Mesh.skel:skeleton: /Face/Gone is not a Skeleton (no such prim)"),
    (_zero_rate, "timeCodesPerSecond = 0 (needs a positive rate)"),
    (_negative_fps, "framesPerSecond = -24"),  # usd-core's own parse error, in our line
    (
        _index_weight_counts,
        "/Face/Mesh: primvars:skel:jointIndices has 48 values of elementSize 2, primvars:skel:jointWeights 46",
    ),
]


@pytest.mark.parametrize(("edit", "message"), CASES, ids=[edit.__name__.strip("_") for edit, _ in CASES])
def test_a_binding_bakeskinning_cannot_use_is_refused_by_name(tmp_path, edit, message):
    source = _edited(tmp_path, edit)
    with pytest.raises(ws.FileFormatError, match="face.usda: ") as caught:
        ws.load_usd(source)
    assert message in str(caught.value)
    (tmp_path / "keep.usdc").write_bytes(b"earlier output")
    for command in (("bake", source, "-o", "keep.usdc", "--device", "cpu"), ("convert", source, "-o", "out")):
        result = run_cli(*command, cwd=tmp_path)
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and result.stderr.startswith("warp-skin: error: "), result.stderr
        assert message in result.stderr and result.stdout == ""
    assert (tmp_path / "keep.usdc").read_bytes() == b"earlier output"  # nothing clobbered
    assert not (tmp_path / "out").exists()


def test_a_missing_reference_is_named(tmp_path):
    shot = '#usda 1.0\ndef Xform "World" (\n    references = @./character.usda@\n)\n{\n}\n'
    (tmp_path / "shot.usda").write_text(shot)
    with pytest.raises(ws.FileFormatError, match=r"shot.usda: cannot open .*character.usda \(a sublayer, reference"):
        ws.load_usd(tmp_path / "shot.usda")
    layer = Sdf.Layer.CreateNew(str(tmp_path / "lit.usda"))
    layer.subLayerPaths.append("./lights.usda")
    layer.Save()
    result = run_cli("bake", tmp_path / "lit.usda", "-o", "x.usdc", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "lights.usda (a sublayer, reference or payload of the stage)" in result.stderr


def test_usd_core_messages_stay_inside_the_one_line(tmp_path):
    """A truncated .usda: usd-core's parse error whole, without C++ namespaces, on one line."""
    text = blend_shape_scene(tmp_path / "face.usda").read_text()
    (tmp_path / "trunc.usda").write_text(text[: len(text) // 2])
    result = run_cli("bake", tmp_path / "trunc.usda", "-o", "x.usdc", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "trunc.usda:" in result.stderr and "parse error" in result.stderr
    assert "pxrInternal" not in result.stderr and "Error in '" not in result.stderr
    assert "Failed to open layer" in result.stderr  # usd-core's second message kept, after a '; '


def test_a_warning_of_usd_core_is_never_printed_on_its_own(tmp_path):
    """jointIndices and jointWeights of different sizes: usd-core warns while computing influences; the
    warning is part of our one line, and nothing else reaches stderr."""
    source = _edited(tmp_path, _index_weight_counts)
    result = run_cli("info", source, cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr


def test_a_stage_range_past_the_limit_needs_frames(tmp_path):
    from warp_skin.io.usd_scene import MAX_STAGE_FRAMES

    source = _edited(tmp_path, lambda stage: stage.SetEndTimeCode(10**7))
    result = run_cli("bake", source, "-o", "x.usdc", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert f"--frames: {source}'s range 1-10000000 is 10000000 frames, more than {MAX_STAGE_FRAMES}" in result.stderr
    result = run_cli("bake", source, "-o", "x.usdc", "--frames", "1-3", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr


def test_no_sample_outside_the_stages_range(tmp_path):
    """An endTimeCode just short of a frame (3023.99999999994, as a DCC writes 3024) and animation samples
    past both ends: every frame and sample baked lies inside [startTimeCode, endTimeCode]."""

    def edit(stage):
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(300.99999999994)
        anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIM))
        for attribute in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetBlendShapeWeightsAttr()):
            value = attribute.Get(2)
            for time in (0, 301):
                attribute.Set(value, time)

    source = _edited(tmp_path, edit, name="long.usda")
    crate = tmp_path / "long.usdc"
    Sdf.Layer.FindOrOpen(str(source)).Export(str(crate))  # crate keeps the double exactly
    scene = ws.load_usd(crate)
    assert scene.end == 300.99999999994
    assert scene.frames()[0] == 1.0 and scene.frames()[-1] == 300.0 and len(scene.frames()) == 300
    times = scene.sample_times()
    assert times[0] == 1.0 and times[-1] == 300.0


def test_a_long_single_file_usd_cache_is_announced():
    """usd-core holds a layer's samples until it is saved: past 2 GiB of points the run says so (and
    names --chunk) before it starts; a short one, or another format, says nothing."""
    from pathlib import Path

    from warp_skin.cli.frames import usd_memory_notice

    line = usd_memory_notice(Path("shot.usdc"), 1_000_000, 200, normals=False)
    assert line.startswith("notice: shot.usdc holds every sample in memory until usd-core saves it (about 2.2 GiB")
    assert "--chunk N writes the frames as value clips" in line
    assert usd_memory_notice(Path("shot.usdc"), 1_000_000, 150, normals=False) is None
    assert usd_memory_notice(Path("shot.$F4.ply"), 1_000_000, 10_000, normals=True) is None
