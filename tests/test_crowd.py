"""Crowds: many skins in one call, each member against the float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROBOT, assert_close, random_case, shared_asset
from reference import lbs_vectorized

import warp_skin as ws


def test_crowd_members_match_the_reference(device, rng):
    # Different K, R and point counts, padding; one and three poses.
    cases = [random_case(rng, n, k, r) for n, k, r in [(300, 2, 5), (1200, 4, 40), (50, 1, 3), (700, 8, 300)]]
    crowd = ws.Crowd([(cap, points) for cap, points, *_ in cases], device=device)
    assert crowd.member_count == 4 and crowd.region_count == 348 and crowd.point_count == 2250
    assert crowd.deformer.storage[0] == "uint16"  # 348 regions in all
    out = crowd.deform([xforms for _, _, xforms, _, _ in cases])
    for (cap, points, xforms, indices, weights), got in zip(cases, out, strict=True):
        assert_close(got, lbs_vectorized(points, indices, weights, cap.rest_inverse, xforms))
    whole = crowd.deform([xforms for _, _, xforms, _, _ in cases], split=False)
    assert whole.shape == (crowd.point_count, 3)
    np.testing.assert_array_equal(whole[crowd.point_ranges[1][0] : crowd.point_ranges[1][1]], out[1])
    poses = [np.stack([x, x @ np.diag([1.2, 1.0, 0.8, 1.0]), x[::-1]]) for _, _, x, _, _ in cases]
    batched = crowd.deform(poses)
    for (cap, points, _, indices, weights), pose, got in zip(cases, poses, batched, strict=True):
        assert got.shape == (3, len(points), 3)
        for p in range(3):
            assert_close(got[p], lbs_vectorized(points, indices, weights, cap.rest_inverse, pose[p]))
    # Already concatenated, on the device: the same result.
    if device != "cpu":
        import warp as wp

        concatenated = wp.array(crowd.region_xforms(poses).astype(np.float32), dtype=wp.mat44, device=device)
        views = crowd.deform(concatenated)
        np.testing.assert_allclose(views[1].numpy(), batched[1], atol=1e-5)


def test_a_crowd_of_robots_in_one_call():
    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    rng = np.random.default_rng(3)
    times = rng.uniform(0, asset.durations["Wave"], 20)
    crowd = ws.Crowd([mesh for _ in times for mesh in asset.meshes], device="cpu")
    poses = [mesh.region_xforms("Wave", t) for t in times for mesh in asset.meshes]
    out = crowd.deform(poses)
    for i, (mesh, got) in enumerate(zip([m for _ in times for m in asset.meshes], out, strict=True)):
        cap = mesh.capture
        expected = lbs_vectorized(mesh.rest_points, cap.indices, cap.weights, cap.rest_inverse, poses[i])
        np.testing.assert_allclose(got, expected, atol=1e-5 * np.abs(expected).max())


def test_crowd_errors(rng):
    a, b = random_case(rng, 10, 2, 3), random_case(rng, 12, 2, 4)
    crowd = ws.Crowd([(a[0], a[1]), (b[0], b[1])])
    with pytest.raises(ws.RigError, match="1 poses for a crowd of 2"):
        crowd.deform([a[2]])
    with pytest.raises(ws.RigError, match=r"xforms\[1\]: expected shape \(4, 4, 4\)"):
        crowd.deform([a[2], a[2]])
    with pytest.raises(ws.CaptureError, match="members\\[0\\] rest points"):
        ws.Crowd([(a[0], b[1])])
    with pytest.raises(ws.UsageError, match="at least one member"):
        ws.Crowd([])
