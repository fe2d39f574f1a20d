"""Helpers the tests share (imported as a top-level module: pyproject's pytest ``pythonpath``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from reference import random_affine, random_capture_arrays, random_rigid, to_pcapt

import warp_skin as ws
from warp_skin import demo

ROOT = Path(__file__).resolve().parents[1]
SHARED_ASSETS = ROOT.parent / "shared" / "assets"  # ../shared beside the repository
ROBOT = SHARED_ASSETS / "RobotExpressive.glb"


def random_case(rng, n, k, r, unnormalized=False, pad_fraction=0.3):
    indices, weights = random_capture_arrays(rng, n, k, r, pad_fraction=pad_fraction, unnormalized=unnormalized)
    rest_world = np.stack([random_affine(rng) for _ in range(r)])
    data = np.concatenate([np.linalg.inv(rest_world).reshape(r, 16), np.ones((r, 4))], axis=1).reshape(-1)
    cap = ws.Capture.from_attributes(
        pCapt=to_pcapt(indices, weights), pCaptPath=[f"b{i}/cregion 0" for i in range(r)], pCaptData=data
    )
    points = rng.normal(scale=2.0, size=(n, 3))
    xforms = np.stack([random_affine(rng) for _ in range(r)])
    return cap, points, xforms, indices, weights


def assert_close(actual, expected, rtol=1e-5):
    # Relative to the points' magnitude: float32 kernels, float64 reference.
    scale = max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale)


def shared_asset(path: Path, module: str, extra: str) -> Path:
    """A file of the shared test assets, or skip the test (naming what is missing): the asset, or ``module``."""
    import pytest

    pytest.importorskip(module, reason=f"{module} is not installed (the {extra} extra)")
    if not path.is_file():
        pytest.skip(f"{path} is not here (the shared test assets beside the checkout)")
    return path


def run_cli(*args, cwd, timeout=300):
    """``warp-skin ARGS`` in a subprocess, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "warp_skin.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_one_line_error(result, match):
    """The CLI's error contract: exit 2, one line ``warp-skin: error: ...`` naming ``match``, no traceback."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("warp-skin: error: ") and match in lines[0], lines[0]
    assert "Traceback" not in result.stderr and "Warp" not in result.stderr


def hand_written_geo(tmp_path):
    """A 6-point ASCII .geo in the documented layout, written here by hand: pages of 4, a constant page,
    a packing split, ASCII tuples, per-polygon records, and a boneCapture of 3 slots."""
    paged_p = {  # size 3 split as packing [2, 1]; page 1 (points 4-5) of subvector 1 constant (z = 7)
        "size": 3, "storage": "fpreal32", "pagesize": 4, "packing": [2, 1],
        "constantpageflags": [[False, False], [False, True]],
        "rawpagedata": [0, 1, 10, 11, 20, 21, 30, 31, 5, 6, 7, 8, 40, 41, 50, 51, 7],
    }  # fmt: skip
    expected_p = np.array([[0, 1, 5], [10, 11, 6], [20, 21, 7], [30, 31, 8], [40, 41, 7], [50, 51, 7]], float)
    bone_index = {"size": 3, "storage": "int32", "pagesize": 4, "packing": [1, 1, 1],
                  "constantpageflags": [[False, False], [False, True], [True, True]],
                  "rawpagedata": [0, 1, 0, 1, -1, -1, 1, 0, -1, 1, 0, 1, -1]}  # fmt: skip
    # Page 0: slot 0 (0 1 0 1), slot 1 (-1 -1 1 0), slot 2 constant -1; page 1: slot 0 (1 0), slot 1
    # constant 1, slot 2 constant -1.
    weights = [
        {"size": 1, "storage": "fpreal32", "tuples": [[1.0], [0.75], [0.5], [1.0], [0.25], [1.0]]},
        {"size": 1, "storage": "fpreal32", "tuples": [[-1.0], [-1.0], [0.5], [0.0], [0.75], [0.0]]},
        {"size": 1, "storage": "fpreal32", "tuples": [[-1.0]] * 6},
    ]
    rest = [np.eye(4), np.linalg.inv(np.diag([1.0, 2.0, 1.0, 1.0]) @ demo.translation(0, 0, -1))]
    capture_data = np.concatenate([np.stack([m.reshape(16) for m in rest]), np.ones((2, 4))], axis=1).T.tolist()
    tree = [
        "fileversion", "18.5.506", "pointcount", 6, "vertexcount", 7, "primitivecount", 2,
        "topology", ["pointref", ["indices", [0, 1, 2, 3, 2, 4, 5]]],
        "attributes", [
            "pointattributes", [
                [["scope", "public", "type", "numeric", "name", "P", "options", {}],
                 ["size", 3, "storage", "fpreal32", "values", paged_p]],
                [["scope", "public", "type", "numeric", "name", "mass", "options", {}],
                 ["size", 1, "storage", "fpreal32", "values", {"size": 1, "storage": "fpreal32",
                                                               "arrays": [[1, 2, 3, 4, 5, 6]]}]],
                [["scope", "public", "type", "indexpair", "name", "boneCapture", "options", {}],
                 ["idefault", ["size", 1, "storage", "int64", "values", [-1]],
                  "objectsets", [["entries", 2, "properties", [
                      ["name", "pCaptPath", "storage", "string", "size", 1, "value", [["a/cregion 0", "b/cregion 0"]]],
                      ["name", "pCaptData", "storage", "fpreal32", "size", 20, "value", capture_data]]]],
                  "entries", 3, "index", bone_index, "value", weights]],
            ],
            "globalattributes", [
                [["scope", "public", "type", "string", "name", "pCaptSkelRoot", "options", {}],
                 ["size", 1, "storage", "int32", "strings", ["/obj"], "indices", {"size": 1, "storage": "int32",
                                                                                  "arrays": [[0]]}]],
            ],
        ],
        "primitives", [
            [["type", "Poly"], ["vertex", [0, 1, 2, 3], "closed", True]],
            [["type", "Poly"], ["vertex", [4, 5, 6], "closed", True]],
        ],
    ]  # fmt: skip
    path = tmp_path / "hand.geo"
    path.write_text(json.dumps(tree))
    indices = np.array([[0, -1, -1], [1, -1, -1], [0, 1, -1], [1, 0, -1], [1, 1, -1], [0, 1, -1]])
    return path, expected_p, indices, np.array(rest)


def test_a_file_written_by_hand_in_the_documented_layout(tmp_path):
    path, expected_p, indices, rest = hand_written_geo(tmp_path)
    mesh = ws.load_mesh(path)
    np.testing.assert_array_equal(mesh.points, expected_p)
    np.testing.assert_array_equal(mesh.houdini.numeric("point", "mass").ravel(), [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [2, 4, 5]])
    capture = mesh.capture
    np.testing.assert_array_equal(capture.indices, indices)
    np.testing.assert_allclose(capture.weights[:, 0], [1.0, 0.75, 0.5, 1.0, 0.25, 1.0])
    np.testing.assert_allclose(capture.rest_inverse, rest)
    assert capture.skel_root == "/obj" and capture.frame is None
    # Written back as binary and read again: the same decoded values.
    ws.save_mesh(tmp_path / "hand.bgeo", mesh, mesh.points)
    again = ws.load_mesh(tmp_path / "hand.bgeo")
    np.testing.assert_array_equal(again.points, expected_p)
    np.testing.assert_array_equal(again.capture.indices, indices)


# --- the Delta Mush cases: a tube, an elbow capture, its poses ------------------------------------
def tube(rings=25, segments=12, length=2.0, radius=0.25, offset=(0.0, 0.0, 0.0)):
    """An open tube along x (boundary rings at both ends): points ring by ring, triangles between rings."""
    x = np.linspace(0.0, length, rings)
    angles = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    points = np.array([[xi, radius * np.cos(a), radius * np.sin(a)] for xi in x for a in angles]) + offset
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, b, d), (a, d, c)]
    return points, np.array(faces)


def elbow_capture(points, blend_width=0.3):
    """Two regions, upper (rest at x = 0) and lower (rest at x = 1, the elbow), blended across the elbow."""
    t = np.clip((points[:, 0] - (1.0 - blend_width)) / (2 * blend_width), 0.0, 1.0)
    pairs = np.stack([np.zeros(len(points)), 1.0 - t, np.ones(len(points)), t], axis=1)
    rest_world = np.stack([np.eye(4), np.eye(4)])
    rest_world[1, 3, 0] = 1.0
    data = np.concatenate([np.linalg.inv(rest_world).reshape(2, 16), np.ones((2, 4))], axis=1).ravel()
    capture = ws.Capture.from_attributes(pCapt=pairs, pCaptPath=["upper/cregion 0", "lower/cregion 0"], pCaptData=data)
    return capture, rest_world


def rotation_about(axis: str, degrees: float, pivot) -> np.ndarray:
    """Row-vector 4x4: rotate about an axis through ``pivot``."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    r = {"x": [[1, 0, 0], [0, c, s], [0, -s, c]], "z": [[c, s, 0], [-s, c, 0], [0, 0, 1]]}[axis]
    to, back, m = np.eye(4), np.eye(4), np.eye(4)
    to[3, :3], back[3, :3], m[:3, :3] = -np.asarray(pivot), pivot, r
    return to @ m @ back


def posed(rest_world, axis, degrees):
    lower = rest_world[1] @ rotation_about(axis, degrees, [1.0, 0.0, 0.0])
    return np.stack([rest_world[0], lower])


def rigid_case(rng, n, k, r, pad_fraction=0.3):
    cap, points, _, indices, weights = random_case(rng, n, k, r, pad_fraction=pad_fraction)
    rest_world = np.stack([random_rigid(rng) for _ in range(r)])
    attributes = cap.to_attributes()
    attributes["pCaptData"] = np.concatenate([np.linalg.inv(rest_world).reshape(r, 16), np.ones((r, 4))], 1).ravel()
    cap = ws.Capture.from_attributes(**attributes)
    return cap, points, np.stack([random_rigid(rng) for _ in range(r)]), indices, weights


def assert_scene_matches_threejs(asset, reference_path: Path, *, meshes: int, tolerance: float = 2e-5) -> None:
    """A glTF asset's whole-scene deformation against three.js's positions (tools/threejs_reference.mjs):
    each of three.js's meshes matched to ours by point count and rest points, every ``step``-th point
    compared at each pose, within ``tolerance`` of the posed points' size."""
    from warp_skin.pipeline.animation import deform_gltf

    reference = json.loads(reference_path.read_text())
    step = reference["step"]
    assert len(reference["meshes"]) == len(asset.meshes) == meshes
    for p, pose in enumerate(reference["poses"]):
        clip, time = pose.split(":")
        ours = deform_gltf(asset, clip, float(time), device="cpu")
        unmatched = list(range(len(asset.meshes)))
        for theirs in reference["meshes"]:
            rest = np.asarray(theirs["rest"])
            match = next(
                i for i in unmatched
                if len(asset.meshes[i].rest_points) == theirs["count"]
                and np.allclose(asset.meshes[i].rest_points[::step], rest, atol=2e-6 * max(1.0, np.abs(rest).max()))
            )  # fmt: skip
            unmatched.remove(match)
            assert asset.meshes[match].skinned == theirs["skinned"]
            expected = np.asarray(theirs["posed"][p])
            np.testing.assert_allclose(ours[match][::step], expected, atol=tolerance * np.abs(expected).max() + 2e-6)
        assert unmatched == []
