"""Against an outside implementation: OpenUSD's UsdSkel (usd-core), on the same joint matrices."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_case
from reference import random_rigid

import warp_skin as ws

pxr = pytest.importorskip("pxr", reason="usd-core is not installed")
from pxr import UsdSkel  # noqa: E402
from usd_reference import usdskel_skin  # noqa: E402


@pytest.mark.parametrize("k, r", [(1, 4), (4, 64), (8, 10)])
def test_lbs_matches_usdskel(device, rng, k, r):
    cap, points, xforms, _, _ = random_case(rng, 2000, k, r, pad_fraction=0.0)
    out = ws.deform(points, cap, xforms, device=device)
    expected = usdskel_skin(UsdSkel.Tokens.classicLinear, points, cap, xforms)
    np.testing.assert_allclose(out, expected, atol=1e-5 * np.abs(expected).max())


@pytest.mark.parametrize("k", [2, 4])
def test_dqs_matches_usdskel_on_rigid_poses(device, rng, k):
    r = 12
    cap, points, _, _, _ = random_case(rng, 1500, k, r, pad_fraction=0.0)
    # A rig's rest world transforms are rigid, and so are its poses.
    rest_world = np.stack([random_rigid(rng) for _ in range(r)])
    attributes = cap.to_attributes()
    # UsdSkel's pivot is the heaviest influence, ours the first pair: sort pairs heaviest first,
    # as capture tools write them, so both pick the same pivot.
    pairs = attributes["pCapt"].reshape(len(points), k, 2)
    order = np.argsort(-pairs[:, :, 1], axis=1, kind="stable")
    attributes["pCapt"] = np.take_along_axis(pairs, order[:, :, None], axis=1).reshape(len(points), 2 * k)
    attributes["pCaptData"] = np.concatenate(
        [np.linalg.inv(rest_world).reshape(r, 16), np.ones((r, 4))], axis=1
    ).reshape(-1)
    cap = ws.Capture.from_attributes(**attributes)
    xforms = np.stack([random_rigid(rng) for _ in range(r)])
    out = ws.deform(points, cap, xforms, method="dual_quaternion", device=device)
    expected = usdskel_skin(UsdSkel.Tokens.dualQuaternion, points, cap, xforms)
    np.testing.assert_allclose(out, expected, atol=1e-5 * np.abs(expected).max())
