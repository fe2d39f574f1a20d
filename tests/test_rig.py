"""Rigs, capture regions and animation, against hand-computed matrices and the rig file's rules."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference import lbs

import warp_skin as ws
from warp_skin import demo
from warp_skin.device.capturing import region_weights
from warp_skin.model.rig import euler_matrix

EXAMPLE_RIG = Path(__file__).resolve().parents[1] / "examples" / "arm_rig.json"


def chain(rx_lower=0.0, channels=None, rord="xyz", **upper):
    document = {
        "skel_root": "/obj",
        "bones": [
            {"name": "upper", "parent": None, "length": 1.0, "rord": rord, **upper},
            {"name": "lower", "parent": "upper", "length": 1.0, "r": [rx_lower, 0, 0]},
        ],
        "channels": channels or [],
    }
    return ws.Rig.from_json(document)


def rx(deg):
    return demo.rotation_x(deg)


def test_bones_point_down_minus_z_and_children_start_at_the_tip():
    rig = chain(rx_lower=90.0)
    worlds = rig.bone_xforms(1.0)
    np.testing.assert_allclose(worlds["upper"], np.eye(4), atol=1e-12)
    # Child: local (rotate 90 about x) . T(0, 0, -1) (the parent's tip) . parent world.
    np.testing.assert_allclose(worlds["lower"], rx(90) @ demo.translation(0, 0, -1), atol=1e-12)
    tip = np.array([0, 0, -1.0, 1.0]) @ worlds["lower"]  # the child's tip, one length down its -Z
    np.testing.assert_allclose(tip[:3], [0, 1, -1], atol=1e-12)


@pytest.mark.parametrize("rord", ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx"])
def test_rotate_orders_apply_the_first_axis_first(rord):
    r = (30.0, -50.0, 70.0)
    axes = {"x": demo.rotation_x(r[0]), "y": None, "z": demo.rotation_z(r[2])}
    c, s = np.cos(np.radians(r[1])), np.sin(np.radians(r[1]))
    axes["y"] = np.array([[c, 0, -s, 0], [0, 1, 0, 0], [s, 0, c, 0], [0, 0, 0, 1.0]])
    expected = axes[rord[0]] @ axes[rord[1]] @ axes[rord[2]]
    np.testing.assert_allclose(euler_matrix(r, rord), expected, atol=1e-12)


def test_transform_order_is_scale_rotate_translate():
    rig = chain(t=[1, 2, 3], r=[90, 0, 0])
    world = rig.bone_xforms(1.0)["upper"]
    p = np.array([0, 1, 0, 1.0]) @ world  # rotate (0,1,0) about x by 90 -> (0,0,1), then translate
    np.testing.assert_allclose(p[:3], [1, 2, 4], atol=1e-12)


def test_channels_linear_cubic_constant_at_keys_and_between():
    keys = [[1, 0.0], [11, 10.0], [21, 0.0]]
    rig = chain(
        channels=[
            {"bone": "lower", "parm": "rx", "keys": keys, "interpolation": "linear"},
            {"bone": "lower", "parm": "ry", "keys": keys, "interpolation": "constant"},
            {"bone": "lower", "parm": "rz", "keys": keys, "interpolation": "cubic"},
        ]
    )
    linear, constant, cubic = (rig._channels[("lower", p)] for p in ("rx", "ry", "rz"))
    assert [linear.evaluate(f) for f in (1, 6, 11, 16, 21, 30, -5)] == [0, 5, 10, 5, 0, 0, 0]
    assert [constant.evaluate(f) for f in (1, 10.9, 11, 20, 21)] == [0, 0, 10, 10, 0]
    assert cubic.evaluate(11) == 10.0 and cubic.evaluate(1) == 0.0
    # Catmull-Rom slopes: at the middle key the slope is 0, so the curve overshoots linear before it.
    assert cubic.evaluate(6) > 5.0 and abs(cubic.evaluate(6) - cubic.evaluate(16)) < 1e-12
    # Fractional frames move the bones smoothly.
    mid = rig.bone_xforms(6.5)["lower"]
    assert not np.allclose(mid, rig.bone_xforms(6)["lower"])


def test_rest_inverse_at_capture_pose_and_rest_frame():
    rig = chain(
        channels=[{"bone": "lower", "parm": "rx", "keys": [[1, 0], [24, 90]]}],
        capture={"t": [0, 0, 0], "r": [10, 0, 0], "length": 1},
    )
    np.testing.assert_allclose(rig.rest_inverse() @ rig.region_xforms(None), np.tile(np.eye(4), (2, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.inv(rig.rest_inverse(24.0)), rig.region_xforms(24.0), atol=1e-12)
    assert rig.region_paths == ["upper/cregion 0", "lower/cregion 0"]


@pytest.mark.parametrize(
    "document, match",
    [
        ({"bones": [{"name": "a", "parent": "nope"}]}, "unknown parent 'nope'"),
        ({"bones": [{"name": "a", "parent": "b"}, {"name": "b", "parent": "a"}]}, "parent cycle"),
        ({"bones": [{"name": "a"}, {"name": "a"}]}, "duplicate bone names"),
        ({"bones": [{"name": "a"}], "channels": [{"bone": "a", "parm": "sx", "keys": [[1, 0]]}]}, "unknown parm"),
        ({"bones": [{"name": "a"}], "channels": [{"bone": "z", "parm": "rx", "keys": [[1, 0]]}]}, "unknown bone 'z'"),
        ({"bones": [{"name": "a", "rord": "xxy"}]}, "rord: 'xxy'"),
        ({"bones": [{"name": "a", "t": [0, 0]}]}, r"bones\[0\]\.t: expected 3"),
        ({"bones": [{"name": "a"}], "channels": [{"bone": "a", "parm": "rx", "keys": [[2, 0], [1, 1]]}]}, "increase"),
        ({"nothing": 1}, "not a rig file"),
    ],
)
def test_bad_rigs_name_the_fault(document, match):
    with pytest.raises(ws.RigError, match=match):
        ws.Rig.from_json(document)


@pytest.fixture
def arm():
    points = demo.arm_points(rings=41, segments=12)
    return points, ws.Rig.load(EXAMPLE_RIG)


@pytest.mark.parametrize("method", ["regions", "proximity"])
def test_capture_weights_sum_to_one_and_mid_bone_points_belong_to_their_bone(device, arm, method):
    points, rig = arm
    if method == "regions":
        cap = ws.capture_regions(points, rig, max_influences=2, device=device)
    else:
        cap = ws.capture_proximity(points, rig, max_influences=2, dropoff=4.0, device=device)
    assert cap.paths == rig.region_paths and cap.max_influences == 2 and cap.skel_root == "/obj"
    np.testing.assert_allclose(cap.weight_sums(), 1.0, atol=1e-6)
    assert np.all((cap.indices >= 0).sum(axis=1) <= 2)
    z = points[:, 2]
    for mid, region in ((-0.5, 0), (-1.5, 1)):
        rows = np.abs(z - mid) < 0.03
        first = np.where(cap.indices[rows] == region, cap.weights[rows], 0).sum(axis=1)
        assert np.all(first > 0.9), (method, mid, first.min())
    np.testing.assert_allclose(cap.rest_inverse, rig.rest_inverse(), atol=1e-12)


def test_capture_regions_max_on_the_centre_line_falling_to_the_surface(device):
    rig = ws.Rig.from_json(
        {
            "bones": [
                {
                    "name": "b",
                    "length": 2.0,
                    "regions": [
                        {
                            "center": [0, 0, -1],
                            "top_height": 1,
                            "bottom_height": 1,
                            "top_cap": [0.5, 0.5, 0.5],
                            "bottom_cap": [0.5, 0.5, 0.5],
                            "max_weight": 0.8,
                            "min_weight": 0.1,
                        }
                    ],
                },
                {"name": "c", "parent": "b"},
            ]
        }
    )
    radial = np.linspace(0, 0.6, 13)
    points = np.stack([radial, np.zeros_like(radial), np.full_like(radial, -1.0)], axis=1)
    cap = ws.capture_regions(points, rig, max_influences=2, device=device)
    raw = region_weights(points, rig, device=device)[:, 0]  # before the K largest are normalized
    np.testing.assert_allclose(raw[0], 0.8, atol=1e-6)  # on the centre line: max weight
    inside = radial <= 0.5
    np.testing.assert_allclose(raw[inside], 0.8 + (0.1 - 0.8) * radial[inside] / 0.5, atol=1e-6)
    assert np.all(np.diff(raw[inside]) < 0) and np.all(raw[~inside] == 0)
    assert np.all(cap.indices[~inside, 0] == -1)  # outside every region: left uncaptured
    nearest = ws.capture_regions(points, rig, max_influences=2, outside="nearest", device=device)
    assert np.all(nearest.indices[:, 0] >= 0)


def test_capture_pose_reproduces_rest_and_90_degree_tip_lands_where_matrices_say(device, arm):
    points, rig = arm
    tip_point = np.array([[0.0, 0.0, -2.0]])
    all_points = np.concatenate([points, tip_point])
    for cap in (
        ws.capture_regions(all_points, rig, max_influences=2, device=device),
        ws.capture_proximity(all_points, rig, max_influences=2, device=device),
    ):
        frames = dict(ws.animate(all_points, cap, rig, [1.0, 24.0], device=device))
        np.testing.assert_allclose(frames[1.0], all_points, atol=1e-5)  # frame 1 = capture pose
        # Frame 24: lower rx = 90 and upper ry back at 0, so the child's tip is where the matrices put it.
        expected_tip = (np.array([0, 0, -1.0, 1.0]) @ rig.bone_xforms(24.0)["lower"])[:3]
        np.testing.assert_allclose(expected_tip, [0, 1, -1], atol=1e-9)
        np.testing.assert_allclose(frames[24.0][-1], expected_tip, atol=1e-4)
        expected = lbs(all_points, cap.indices, cap.weights, cap.rest_inverse, rig.region_xforms(24.0))
        np.testing.assert_allclose(frames[24.0], expected, atol=1e-5)


def test_rig_file_round_trips(tmp_path):
    rig = ws.Rig.load(EXAMPLE_RIG)
    rig.save(tmp_path / "rig.json")
    again = ws.Rig.load(tmp_path / "rig.json")
    for frame in (1, 5.5, 12, 24):
        np.testing.assert_allclose(again.region_xforms(frame), rig.region_xforms(frame), atol=1e-12)


def test_cli_capture_then_animate(tmp_path):
    mesh_path = tmp_path / "arm.obj"
    mesh_path.write_text(demo.arm_obj_text(rings=21, segments=8))
    run = lambda *a: subprocess.run(
        [sys.executable, "-m", "warp_skin.cli", *map(str, a)],
        cwd=tmp_path,  # noqa: E731
        capture_output=True,
        text=True,
        timeout=300,
    )
    result = run(
        "capture", "arm.obj", "--rig", EXAMPLE_RIG, "-o", "cap.npz", "--max-influences", "2", "--device", "cpu"
    )
    assert result.returncode == 0, result.stderr
    assert "0 points outside every region" in result.stdout
    result = run(
        "animate",
        "arm.obj",
        "--capture",
        "cap.npz",
        "--rig",
        EXAMPLE_RIG,
        "--frames",
        "1-24:23",
        "-o",
        "out.$F4.ply",
        "--color",
        "--device",
        "cpu",
    )
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.glob("out.*.ply")) == ["out.0001.ply", "out.0024.ply"]
    first = ws.load_mesh(tmp_path / "out.0001.ply")
    np.testing.assert_allclose(first.points, ws.load_mesh(mesh_path).points, atol=1e-5)
    assert first.colors is not None and len(np.unique(first.colors[:, :3], axis=0)) > 2
    other = tmp_path / "other_rig.json"
    other.write_text(json.dumps({"bones": [{"name": "hand"}]}))
    bad = run("animate", "arm.obj", "--capture", "cap.npz", "--rig", other, "--frames", "1-2", "-o", "x.$F.ply")
    assert bad.returncode == 2 and bad.stderr.startswith("warp-skin: error: the capture was made for another rig")
    assert not list(tmp_path.glob("x.*"))


def test_skel_root_resolution_absolute_and_relative():
    from warp_skin.model.capture import resolve_region_path

    assert resolve_region_path("/obj", "upper/cregion 0") == "/obj/upper/cregion 0"
    assert resolve_region_path("../..", "arm/upper/cregion 2", "/obj/skin/deform1") == "/obj/arm/upper/cregion 2"
    with pytest.raises(ws.CaptureError, match=r"pCaptSkelRoot: '\.\./\.\.' is relative"):
        resolve_region_path("../..", "upper/cregion 0")
    rig = ws.Rig.load(EXAMPLE_RIG)  # skel_root /obj
    points = demo.arm_points(rings=11, segments=6)
    cap = ws.capture_regions(points, rig, max_influences=2)
    relative = ws.Capture.from_attributes(**{**cap.to_attributes(), "pCaptSkelRoot": ".."})
    rig.check_capture(relative, skin_path="/obj/skin")  # ../ of /obj/skin is /obj: the same regions
    elsewhere = ws.Capture.from_attributes(**{**cap.to_attributes(), "pCaptSkelRoot": "/obj/other_rig"})
    with pytest.raises(ws.RigError, match="made for another rig: region '/obj/other_rig/upper/cregion 0'"):
        rig.check_capture(elsewhere)
