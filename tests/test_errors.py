"""The error contract everywhere: a bad value, file or folder gives exit 2 and one line ``warp-skin: error:``
naming it, with no traceback, no warning text, nothing written and nothing clobbered.

The cases of issue 27 each run the CLI in a subprocess, as a user does; the sweep of every option of every
command runs ``warp_skin.cli.app.main`` in this process (hundreds of cases), with stderr captured.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys

import numpy as np
import pytest
from helpers import ROOT, SHARED_ASSETS, assert_one_line_error, run_cli

import warp_skin as ws
from warp_skin import demo
from warp_skin.cli import app as cli
from warp_skin.cli.options import parse_frame_range, parse_shape_weights
from warp_skin.io.files import read_point_group

RIG = ROOT / "examples" / "arm_rig.json"
USD_SCENE = SHARED_ASSETS / "usd" / "openusd_lbs.usda"


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    """The demo arm: a mesh, its capture, a pose, a two-frame pose sequence, in a folder of its own."""
    folder = tmp_path_factory.mktemp("arm")
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=11, segments=6))
    mesh = ws.load_mesh(folder / "arm.obj")
    rig = ws.Rig.load(RIG)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    ws.save_capture(capture, folder / "cap.json")
    ws.save_capture(capture, folder / "cap.npz")
    xforms = dict(zip(capture.paths, rig.region_xforms(12.0), strict=True))
    ws.save_pose(folder / "pose.json", xforms)
    ws.save_pose(folder / "seq.json", {}, frames={f: {"xforms": xforms} for f in (1.0, 30.0)})
    for frame in (1, 2, 3):  # a point sequence to decompose
        ws.save_mesh(folder / f"arm.{frame:04d}.ply", mesh, mesh.points + 0.01 * frame * mesh.points[:, [1, 2, 0]])
    return folder


def outputs(folder) -> dict:
    """Every file under ``folder`` with its bytes: what a failed command must leave as it was."""
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_refused(result, match, folder, before):
    assert_one_line_error(result, match)
    assert "Warning" not in result.stderr
    assert outputs(folder) == before, "a refused command wrote or changed a file"


def edited_json(folder, source, target, edit):
    document = json.loads((folder / source).read_text())
    edit(document)
    (folder / target).write_text(json.dumps(document))
    return target


# --- the cases of the issue, one subprocess each ----------------------------------------------------
def test_a_pose_missing_a_region_names_the_file_and_frame(arm):
    edited_json(arm, "pose.json", "short.json", lambda d: d["xforms"].pop("upper/cregion 0"))
    edited_json(arm, "seq.json", "short_seq.json", lambda d: d["frames"]["30"]["xforms"].pop("upper/cregion 0"))
    before = outputs(arm)
    base = ("deform", "arm.obj", "--capture", "cap.json", "--device", "cpu")
    result = run_cli(*base, "--pose", "short.json", "-o", "x.ply", cwd=arm)
    assert_refused(result, "pose file short.json: xforms: no transform for region 'upper/cregion 0'", arm, before)
    result = run_cli(*base, "--pose", "short_seq.json", "-o", "x.$F4.ply", cwd=arm)
    assert_refused(result, "short_seq.json: frame 30: xforms: no transform for region 'upper/cregion 0'", arm, before)


def test_a_missing_gpu_is_one_line(arm):
    before = outputs(arm)
    result = run_cli("deform", "arm.obj", "--capture", "cap.json", "--pose", "pose.json", "-o", "x.ply",
                     "--device", "cuda:7", cwd=arm)  # fmt: skip
    assert_refused(result, "device 'cuda:7'", arm, before)
    assert "CUDA error" not in result.stderr


def test_unwritable_outputs_name_the_path_given(arm, tmp_path):
    (tmp_path / "afile").write_text("in the way")
    before = outputs(arm)
    base = ("deform", str(arm / "arm.obj"), "--capture", str(arm / "cap.json"), "--pose", str(arm / "pose.json"))
    result = run_cli(*base, "-o", "/proc/x.ply", cwd=tmp_path)
    assert_refused(result, "/proc/x.ply: cannot write here", arm, before)
    assert ".tmp" not in result.stderr
    result = run_cli(*base, "-o", "afile/x.ply", cwd=tmp_path)
    assert_refused(result, "afile/x.ply: cannot make its folder: afile is a file, not a folder", arm, before)
    result = run_cli(*base, "-o", "afile/deeper/x.ply", cwd=tmp_path)
    assert_refused(result, "afile is a file, not a folder", arm, before)
    (tmp_path / "folder.ply").mkdir()
    result = run_cli(*base, "-o", "folder.ply", cwd=tmp_path)
    assert_refused(result, "folder.ply: is a folder, not a file", arm, before)


def test_a_read_only_folder_and_a_full_disk(arm, tmp_path):
    if os.geteuid() == 0:
        locked = None  # root writes anywhere: the read-only case is only checked as an ordinary user
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
    base = ("deform", str(arm / "arm.obj"), "--capture", str(arm / "cap.json"), "--pose", str(arm / "pose.json"))
    if locked is not None:
        result = run_cli(*base, "-o", "locked/x.ply", cwd=tmp_path)
        assert_one_line_error(result, "locked/x.ply: cannot write here (Permission denied)")
    # A full disk, as a file-size limit: the write fails part-way; the old file stays whole, no temporary.
    (tmp_path / "old.ply").write_bytes(b"the previous frame")
    (tmp_path / "big.obj").write_text(demo.arm_obj_text(rings=80, segments=24))  # a PLY of ~70 KB

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (16384, 16384))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write(), not a killed process

    result = subprocess.run(
        [sys.executable, "-m", "warp_skin.cli", "convert", "big.obj", "-o", "old.ply"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, preexec_fn=small_files,
    )  # fmt: skip
    assert_one_line_error(result, "old.ply: cannot write (File too large); nothing was written")
    assert (tmp_path / "old.ply").read_bytes() == b"the previous frame"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".ws")) == []


def test_frame_lists_and_group_files_that_are_not_numbers(arm):
    (arm / "latin1.txt").write_bytes(b"\xff\xfe points \xe9")
    (arm / "floats.json").write_text("[1.5, 2.7]")
    before = outputs(arm)
    animate = ("animate", "arm.obj", "--capture", "cap.json", "--rig", RIG, "-o", "a.$F4.ply", "--device", "cpu")
    for frames in ("1.2.3", ".", "", "1-", "a-b", "1e400"):
        assert_refused(run_cli(*animate, "--frames", frames, cwd=arm), "--frames:", arm, before)
    deform = ("deform", "arm.obj", "--capture", "cap.json", "--pose", "pose.json", "-o", "x.ply", "--device", "cpu")
    assert_refused(run_cli(*deform, "--group", "latin1.txt", cwd=arm), "latin1.txt is not a text file", arm, before)
    assert_refused(
        run_cli(*deform, "--group", "floats.json", cwd=arm), "floats.json: 1.5 is not a point number", arm, before
    )
    assert_refused(run_cli(*deform, "--group", "", cwd=arm), "--group: empty", arm, before)


def test_capture_files_with_a_bad_frame_or_a_number_too_long(arm):
    capture = ws.load_capture(arm / "cap.npz")
    attributes = capture.to_attributes()
    np.savez(arm / "frames.npz", **{**attributes, "pCaptFrame": np.array([1.0, 2.0])})
    np.savez(arm / "word.npz", **{**attributes, "pCaptFrame": np.array("ten")})
    text = (arm / "pose.json").read_text()
    (arm / "long.json").write_text(text.replace("1.0", "9" * 5000, 1))
    before = outputs(arm)
    assert_refused(run_cli("info", "frames.npz", cwd=arm), "frames.npz: pCaptFrame: [1.0, 2.0] is not one", arm, before)
    assert_refused(run_cli("info", "word.npz", cwd=arm), "word.npz: pCaptFrame: 'ten' is not one", arm, before)
    result = run_cli("deform", "arm.obj", "--capture", "cap.json", "--pose", "long.json", "-o", "x.ply", cwd=arm)
    assert_refused(result, "long.json: a number too long to read", arm, before)


def test_matrices_that_are_not_affine_are_refused(arm):
    def projective(document):
        matrix = np.asarray(document["xforms"]["upper/cregion 0"], dtype=float).reshape(4, 4)
        matrix[0, 3] = 0.5
        document["xforms"]["upper/cregion 0"] = matrix.tolist()

    edited_json(arm, "pose.json", "projective.json", projective)
    capture = ws.load_capture(arm / "cap.json")
    attributes = capture.to_attributes()
    data = np.asarray(attributes["pCaptData"], dtype=float).reshape(-1, 20)
    data[1, 7] = 2.0  # region 1's matrix, row 1, last column
    (arm / "projective_cap.json").write_text(json.dumps({**json.loads((arm / "cap.json").read_text()),
                                                         "pCaptData": data.reshape(-1).tolist()}))  # fmt: skip
    before = outputs(arm)
    deform = ("deform", "arm.obj", "-o", "x.ply", "--device", "cpu")
    result = run_cli(*deform, "--capture", "cap.json", "--pose", "projective.json", cwd=arm)
    assert_refused(
        result, "xforms['upper/cregion 0']: not an affine transform: its last column is (0.5, 0, 0, 1)", arm, before
    )
    result = run_cli(*deform, "--capture", "projective_cap.json", "--pose", "pose.json", cwd=arm)
    assert_refused(result, "pCaptData: the rest matrix of region 1 ('lower/cregion 0'): not an affine", arm, before)


def test_info_regions_below_zero_is_refused(arm):
    before = outputs(arm)
    assert_refused(run_cli("info", "cap.json", "--regions", "-1", cwd=arm), "--regions: -1", arm, before)


def test_a_capture_of_no_region_deforms_to_the_rest_points(arm, device):
    mesh = ws.load_mesh(arm / "arm.obj")
    empty = ws.Capture(
        indices=np.full((mesh.point_count, 2), -1), weights=np.zeros((mesh.point_count, 2)), paths=[],
        rest_inverse=np.zeros((0, 4, 4)), region_shapes=np.zeros((0, 4)),
    )  # fmt: skip
    for method in ("linear", "dual_quaternion"):
        posed = ws.deform(mesh.points, empty, np.zeros((3, 0, 4, 4)), method=method, device=device)
        np.testing.assert_allclose(posed, np.broadcast_to(mesh.points, (3, *mesh.points.shape)), atol=1e-6)
    ws.save_capture(empty, arm / "empty.json")
    (arm / "nothing.json").write_text(json.dumps({"xforms": {}}))
    result = run_cli("deform", "arm.obj", "--capture", "empty.json", "--pose", "nothing.json", "-o", "rest.ply",
                     "--device", "cpu", cwd=arm)  # fmt: skip
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(ws.load_mesh(arm / "rest.ply").points, mesh.points, atol=1e-6)


def test_proximity_weights_that_would_underflow_fall_to_the_nearest_region(arm):
    rig = ws.Rig.load(RIG)
    points = ws.load_mesh(arm / "arm.obj").points
    steep = ws.capture_proximity(points, rig, dropoff=1e6, max_influences=2, device="cpu")
    # float64 reference: the nearest region's centre segment.
    worlds = rig.region_xforms(None)
    distances = []
    for world, region in zip(worlds, rig.regions, strict=True):
        a = (np.array([0, 0, -region.bottom_height, 1.0]) @ world)[:3]
        b = (np.array([0, 0, region.top_height, 1.0]) @ world)[:3]
        t = np.clip(((points - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        distances.append(np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1))
    distances = np.stack(distances, axis=1)
    clear = np.abs(distances[:, 0] - distances[:, 1]) > 1e-3 * distances.max()
    assert np.isfinite(steep.weights).all()
    np.testing.assert_array_equal(steep.indices[clear, 0], np.argmin(distances[clear], axis=1))
    np.testing.assert_allclose(steep.weights[clear, 0], 1.0)
    # An ordinary dropoff is unchanged by the per-point scaling: w = 1/d^2, normalized.
    gentle = ws.capture_proximity(points, rig, dropoff=2.0, max_influences=2, device="cpu")
    expected = (1 / distances**2) / (1 / distances**2).sum(axis=1, keepdims=True)
    dense = np.zeros_like(expected)
    np.put_along_axis(dense, np.maximum(gentle.indices, 0), np.where(gentle.indices >= 0, gentle.weights, 0), axis=1)
    np.testing.assert_allclose(dense, expected, atol=1e-4)


def test_max_influences_is_capped_at_the_region_count(arm):
    rig = ws.Rig.load(RIG)
    points = ws.load_mesh(arm / "arm.obj").points
    for capture in (
        ws.capture_regions(points, rig, max_influences=100_000, device="cpu"),
        ws.capture_proximity(points, rig, max_influences=100_000, device="cpu"),
    ):
        assert capture.max_influences == len(rig.regions) == 2


# --- every option of every command, in this process -------------------------------------------------
BASE = {
    "info": ["info", "cap.json"],
    "deform": ["deform", "arm.obj", "--capture", "cap.json", "--pose", "pose.json", "-o", "sweep/x.ply",
               "--device", "cpu"],
    "capture": ["capture", "arm.obj", "--rig", str(RIG), "-o", "sweep/c.npz", "--device", "cpu"],
    "animate": ["animate", "arm.obj", "--capture", "cap.json", "--rig", str(RIG), "--frames", "1-2",
                "-o", "sweep/a.$F4.ply", "--device", "cpu"],
    "convert": ["convert", "arm.obj", "-o", "sweep/m.ply"],
    "skeleton": ["skeleton", str(RIG), "--frame", "1", "-o", "sweep/s.bgeo"],
    "bake": ["bake", str(USD_SCENE), "-o", "sweep/b.usdc", "--device", "cpu"],
    "export": ["export", "arm.obj", "--capture", "cap.json", "--rig", str(RIG), "--frames", "1-2",
               "-o", "sweep/e.usda"],
    "decompose": ["decompose", "arm.$F4.ply", "--frames", "1-3", "--bones", "2", "--iterations", "2",
                  "-o", "sweep/d.npz", "--device", "cpu"],
    "weights limit": ["weights", "limit", "cap.json", "--max-influences", "1", "-o", "sweep/l.json"],
    "weights prune": ["weights", "prune", "cap.json", "--threshold", "0.2", "-o", "sweep/p.json"],
    "weights normalize": ["weights", "normalize", "cap.json", "-o", "sweep/n.json"],
    "weights smooth": ["weights", "smooth", "arm.obj", "--capture", "cap.json", "-o", "sweep/s.json",
                       "--device", "cpu"],
    "weights mirror": ["weights", "mirror", "arm.obj", "--capture", "cap.json", "--rename", "upper=lower",
                       "-o", "sweep/m.json", "--device", "cpu"],
    "weights transfer": ["weights", "transfer", "arm.obj", "--capture", "cap.json", "--to", "arm.obj",
                         "-o", "sweep/t.json", "--device", "cpu"],
}  # fmt: skip
BAD_NUMBERS = {int: ["-1", "abc", "1.5", "9" * 30], float: ["nan", "inf", "-1", "abc", "1e400"]}
BAD_TEXT = ["", "no/such/file.json", "1.2.3"]


def option_cases():
    parser = cli.build_parser()

    def subcommands(parser, prefix=""):
        commands = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if commands is None:
            yield prefix.strip(), parser
            return
        for name, sub in commands.choices.items():
            yield from subcommands(sub, f"{prefix} {name}")

    for name, sub in subcommands(parser):
        for action in sub._actions:
            if not action.option_strings or action.nargs == 0 or action.dest == "help":
                continue
            flag = max(action.option_strings, key=len)
            values = ["bogus"] if action.choices else BAD_NUMBERS.get(action.type, BAD_TEXT)
            for value in values:
                yield pytest.param(name, flag, value, id=f"{name} {flag} {value[:12]!r}")


def base_argv(command: str) -> list[str]:
    """A command's base arguments; ``bake`` needs the shared USD scene and usd-core, ``export`` usd-core
    (skipped without)."""
    if command == "bake" and not USD_SCENE.is_file():
        pytest.skip(f"{USD_SCENE} is not here (../shared/assets/usd)")
    if command in ("bake", "export"):
        pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    return list(BASE[command])


def run_main(argv, capsys) -> tuple[int, str]:
    code = cli.main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("command, flag, value", list(option_cases()))
def test_every_option_with_a_bad_value_is_one_line(arm, capsys, monkeypatch, command, flag, value):
    monkeypatch.chdir(arm)
    argv = base_argv(command)
    if flag in argv:  # the base command's own value replaced
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    if flag == "--frame" and "--frames" in argv:
        argv[argv.index("--frames") : argv.index("--frames") + 2] = []
    before = outputs(arm)
    code, err = run_main(argv, capsys)
    assert "Traceback" not in err and "Warning" not in err, err
    if code == 0:
        return  # the value happens to be a good one for this option (a file name, a negative frame)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warp-skin: error: "), err
    after = outputs(arm)
    assert {k: v for k, v in after.items() if k in before} == before, "a refused command changed a file"
    assert set(after) == set(before), f"a refused command wrote {sorted(set(after) - set(before))}"


MUST_FAIL = [
    ("deform", "--batch", "0"), ("deform", "--batch", "-1"), ("deform", "--smooth-step", "0"),
    ("deform", "--smooth-step", "nan"), ("deform", "--smooth-iterations", "-1"), ("deform", "--fps", "nan"),
    ("deform", "--fps", "0"), ("deform", "--frame", "nan"), ("deform", "--group", "0-999999"),
    ("capture", "--max-influences", "0"), ("capture", "--dropoff", "nan"), ("capture", "--dropoff", "-1"),
    ("capture", "--rest-frame", "inf"), ("animate", "--fps", "-1"), ("animate", "--chunk", "0"),
    ("animate", "--retries", "-1"), ("animate", "--gpus-per-task", "-1"), ("animate", "--frames", ""),
    ("info", "--regions", "-1"), ("skeleton", "--frame", "nan"), ("skeleton", "--fps", "0"),
    ("convert", "--fps", "nan"),
    ("weights smooth", "--iterations", "-1"), ("weights smooth", "--step", "0"), ("weights prune", "--threshold", "2"),
    ("weights limit", "--max-influences", "0"), ("weights transfer", "--max-angle", "nan"),
    ("weights mirror", "--rename", "L_"),
    ("decompose", "--bones", "0"), ("decompose", "--max-influences", "9"), ("decompose", "--iterations", "-1"),
    ("decompose", "--smoothness", "nan"), ("decompose", "--tolerance", "1"), ("decompose", "--rest-frame", "7"),
    ("decompose", "--fps", "0"), ("decompose", "--progress-every", "-1"),
]  # fmt: skip


@pytest.mark.parametrize("command, flag, value", MUST_FAIL, ids=[" ".join(c) for c in MUST_FAIL])
def test_values_that_cannot_be_right_are_refused_by_name(arm, capsys, monkeypatch, command, flag, value):
    monkeypatch.chdir(arm)
    argv = base_argv(command)
    if command == "deform" and flag in ("--smooth-step", "--smooth-iterations"):
        argv += ["--method", "delta_mush"]
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    if command == "skeleton" and flag == "--frame":
        argv[argv.index("--frame") + 1] = value
    code, err = run_main(argv, capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warp-skin: error: ") and flag.lstrip("-") in lines[0], err


# --- the option parser, fuzzed --------------------------------------------------------------------
hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is not installed (the test extra)")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

OPTION_TEXT = st.text(alphabet=st.sampled_from(list("0123456789-.,:e+ abnf\t")), max_size=24) | st.text(max_size=12)


@settings(max_examples=400, deadline=None)
@given(text=OPTION_TEXT)
def test_frame_lists_parse_or_are_refused(text):
    try:
        frames = parse_frame_range(text)
    except ws.UsageError as error:
        assert str(error).startswith("--frames: ")
        return
    assert frames and all(np.isfinite(frames)) and frames == sorted(frames) or "," in text


@settings(max_examples=400, deadline=None)
@given(text=OPTION_TEXT)
def test_group_specs_parse_or_are_refused(text):
    try:
        group = read_point_group(text, 1000)
    except ws.UsageError as error:
        assert str(error).startswith("group: ")
        return
    assert group.dtype == np.int64 and ((group >= 0) & (group < 1000)).all()


@settings(max_examples=400, deadline=None)
@given(text=st.text(alphabet=st.sampled_from(list("ab=,.0123456789-e n")), max_size=24) | st.text(max_size=12))
def test_shape_weights_parse_or_are_refused(text):
    try:
        weights = parse_shape_weights(text)
    except ws.UsageError as error:
        assert str(error).startswith("--shape-weights: ")
        return
    assert all(isinstance(k, str) and k and np.isfinite(v) for k, v in weights.items())


def test_a_zero_quaternion_in_a_gltf_is_named(tmp_path):
    from helpers import ROBOT, shared_asset

    pygltflib = pytest.importorskip("pygltflib", reason="the gltf extra is not installed")
    gltf = pygltflib.GLTF2().load(str(shared_asset(ROBOT, "pygltflib", "gltf")))
    node = next(i for i, n in enumerate(gltf.nodes) if n.rotation is not None)
    gltf.nodes[node].rotation = [0.0, 0.0, 0.0, 0.0]
    gltf.save(str(tmp_path / "zero.glb"))
    result = run_cli("animate", "zero.glb", "--animation", "Wave", "--frames", "1-2", "-o", "w.$F4.ply",
                     "--device", "cpu", cwd=tmp_path)  # fmt: skip
    assert_one_line_error(result, f"zero.glb: nodes[{node}].rotation is a zero quaternion")
    assert "Warning" not in result.stderr and not list(tmp_path.glob("w.*"))
