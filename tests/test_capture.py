"""The capture model: Houdini's attribute layout, validation errors, and file round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from reference import random_affine, random_capture_arrays, to_pcapt

import warp_skin as ws
from warp_skin.model.capture import CAPTURE_DATA_STRIDE, REGION_SHAPE_NAMES


def make_attributes(rng, n=50, k=4, r=6, alpha=True):
    indices, weights = random_capture_arrays(rng, n, k, r)
    rest_world = np.stack([random_affine(rng) for _ in range(r)])
    shapes = rng.uniform(0.5, 2.0, size=(r, 4))
    data = np.concatenate([np.linalg.inv(rest_world).reshape(r, 16), shapes], axis=1).reshape(-1)
    return dict(
        pCapt=to_pcapt(indices, weights),
        pCaptPath=[f"bone{i}/cregion 0" for i in range(r)],
        pCaptData=data,
        pCaptSkelRoot="../..",
        pCaptFrame=3.0,
        pCaptAlpha=rng.random(n) if alpha else None,
    )


def test_from_attributes_splits_pairs_in_houdini_layout(rng):
    attributes = make_attributes(rng)
    cap = ws.Capture.from_attributes(**attributes)
    assert cap.indices.dtype == np.int32 and cap.weights.dtype == np.float32
    np.testing.assert_array_equal(cap.indices, attributes["pCapt"][:, 0::2])
    np.testing.assert_allclose(cap.weights, attributes["pCapt"][:, 1::2], rtol=1e-7)
    blocks = attributes["pCaptData"].reshape(-1, CAPTURE_DATA_STRIDE)
    np.testing.assert_array_equal(cap.rest_inverse, blocks[:, :16].reshape(-1, 4, 4))
    np.testing.assert_array_equal(cap.region_shapes, blocks[:, 16:])
    assert cap.region_shape(2)[REGION_SHAPE_NAMES[0]] == blocks[2, 16]
    assert REGION_SHAPE_NAMES[:2] == ("top_height", "bottom_height")
    assert (cap.point_count, cap.max_influences, cap.region_count) == (50, 4, 6)


def test_to_attributes_round_trips_and_pads_with_minus_one(rng):
    attributes = make_attributes(rng)
    cap = ws.Capture.from_attributes(**attributes)
    back = cap.to_attributes()
    unused = back["pCapt"][:, 0::2] < 0
    assert unused.any()
    assert np.all(back["pCapt"][:, 1::2][unused] == -1.0)
    np.testing.assert_array_equal(back["pCapt"], attributes["pCapt"].astype(np.float32))
    np.testing.assert_array_equal(back["pCaptData"], attributes["pCaptData"])
    assert back["pCaptPath"] == attributes["pCaptPath"]
    assert back["pCaptSkelRoot"] == "../.." and back["pCaptFrame"] == 3.0


def test_ragged_pcapt_lists_are_padded(rng):
    cap = ws.Capture.from_attributes(
        pCapt=[[0, 1.0], [0, 0.5, 1, 0.5], []],
        pCaptPath=["a/cregion 0", "b/cregion 0"],
        pCaptData=np.tile(np.append(np.eye(4).reshape(-1), [1, 1, 1, 1]), 2),
    )
    np.testing.assert_array_equal(cap.indices, [[0, -1], [0, 1], [-1, -1]])


@pytest.mark.parametrize("k", [1, 2, 7, 16, 20])
def test_any_influence_count(rng, k):
    cap = ws.Capture.from_attributes(**make_attributes(rng, k=k, r=24))
    assert cap.max_influences == k


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.update(pCapt=a["pCapt"][:, :-1]), "pCapt: .* odd"),
        (lambda a: a["pCapt"].__setitem__((0, 0), 6), "pCapt: region index 6 is out of range"),
        (lambda a: a["pCapt"].__setitem__((0, 0), -2), "pCapt: region index -2 is below -1"),
        (lambda a: a["pCapt"].__setitem__((0, 0), 0.5), "pCapt: region indices must be whole"),
        (lambda a: a["pCapt"].__setitem__((1, 1), np.nan), "pCapt: contains NaN"),
        (lambda a: a["pCapt"].__setitem__((1, 1), np.inf), "pCapt: contains NaN or infinite"),
        (lambda a: a["pCapt"].__setitem__((2, 1), -0.5), "pCapt: negative weight at point 2"),
        (lambda a: a.update(pCaptData=a["pCaptData"][:-1]), "pCaptData: 119 floats, expected 20 x 6"),
        (lambda a: a["pCaptData"].__setitem__(slice(40, 56), 0.0), "pCaptData: the rest matrix of region 2"),
        (lambda a: a["pCaptData"].__setitem__(5, np.nan), "pCaptData: contains NaN"),
        (lambda a: a.update(pCaptPath=a["pCaptPath"][:-1]), "pCaptData: 120 floats, expected 20 x 5"),
        (lambda a: a["pCaptPath"].__setitem__(1, a["pCaptPath"][0]), "pCaptPath: duplicate entries"),
        (lambda a: a.update(pCaptPath="bone0/cregion 0"), "pCaptPath: expected a list"),
        (lambda a: a.update(pCaptAlpha=np.ones(49)), "pCaptAlpha: 49 values for 50 points"),
        (lambda a: a.update(pCaptFrame=np.nan), "pCaptFrame: contains NaN"),
    ],
)
def test_bad_attributes_raise_capture_error_naming_them(rng, change, match):
    attributes = make_attributes(rng)
    attributes["pCapt"][2, 0] = 0  # keep point 2 used for the negative-weight case
    change(attributes)
    with pytest.raises(ws.CaptureError, match=match):
        ws.Capture.from_attributes(**attributes)
    assert issubclass(ws.CaptureError, ValueError)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_capture_files_round_trip_exactly(rng, tmp_path, suffix):
    attributes = make_attributes(rng)
    cap = ws.Capture.from_attributes(**attributes, dqblend=rng.random(50))
    path = tmp_path / f"cap{suffix}"
    ws.save_capture(cap, path)
    back = ws.load_capture(path)
    for name, value in cap.to_attributes().items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(back.to_attributes()[name], value, err_msg=name)
        else:
            assert back.to_attributes()[name] == value, name
    if suffix == ".json":
        document = json.loads(path.read_text())
        assert isinstance(document["pCapt"], list) and isinstance(document["pCapt"][0], list)
        assert {"pCapt", "pCaptPath", "pCaptData", "pCaptSkelRoot", "pCaptFrame", "pCaptAlpha"} <= set(document)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_truncated_capture_file_is_refused(rng, tmp_path, suffix):
    path = tmp_path / f"cap{suffix}"
    ws.save_capture(ws.Capture.from_attributes(**make_attributes(rng)), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ws.WarpSkinError, match=f"{path.name}.*(truncated|not valid)"):
        ws.load_capture(path)


def test_foreign_files_are_refused(tmp_path):
    foreign = tmp_path / "other.json"
    foreign.write_text(json.dumps({"vertices": [1, 2, 3]}))
    with pytest.raises(ws.WarpSkinError, match="other.json: not a capture file .*pCapt"):
        ws.load_capture(foreign)
    with pytest.raises(ws.WarpSkinError, match="no such capture file"):
        ws.load_capture(tmp_path / "missing.json")
    with pytest.raises(ws.WarpSkinError, match="are .json or .npz"):
        ws.load_capture(foreign.rename(tmp_path / "other.txt"))


def test_failed_save_leaves_existing_file_untouched(rng, tmp_path):
    path = tmp_path / "cap.json"
    path.write_text("precious")
    cap = ws.Capture.from_attributes(**make_attributes(rng))
    with pytest.raises(ws.WarpSkinError):
        ws.save_capture(cap, tmp_path / "missing_folder" / "cap.json")
    with pytest.raises(ws.WarpSkinError, match="are .json or .npz"):
        ws.save_capture(cap, tmp_path / "cap.txt")
    assert path.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap.json"]


def test_summary_reports_problems(rng):
    attributes = make_attributes(rng, alpha=False)
    attributes["pCapt"][0] = -1  # point 0: no influence
    cap = ws.Capture.from_attributes(**attributes)
    summary = cap.summary()
    assert summary["points"] == 50 and summary["regions"] == 6
    uncaptured = int(np.all(attributes["pCapt"][:, 0::2] < 0, axis=1).sum())
    assert uncaptured >= 1
    assert f"{uncaptured} points have no influence (they do not move)" in summary["problems"]
    assert summary["influences_per_point"]["min"] == 0
