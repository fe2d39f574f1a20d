"""The Deform SOP's methods: dual quaternion skinning, the DQ/linear blend, vectors and quaternions."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_close, random_case, rigid_case
from reference import (
    dqs,
    lbs,
    polar_row,
    quat_from_row_rotation,
    quat_mul,
    random_affine,
    random_rigid,
)

import warp_skin as ws
from warp_skin import demo


@pytest.mark.parametrize("k, r", [(1, 3), (2, 6), (4, 16), (8, 10)])
@pytest.mark.parametrize("normalize", [True, False])
def test_dqs_matches_reference_on_rigid_poses(device, rng, k, r, normalize):
    cap, points, xforms, indices, weights = rigid_case(rng, 400, k, r)
    object_xform = random_rigid(rng)
    out = ws.deform(
        points, cap, xforms, method="dual_quaternion", object_xform=object_xform, normalize=normalize, device=device
    )
    assert_close(out, dqs(points, indices, weights, cap.rest_inverse, xforms, object_xform, normalize=normalize))


def test_dqs_with_scale_and_shear_blends_the_stretch_linearly(device, rng):
    cap, points, _, indices, weights = random_case(rng, 400, 4, 8)  # rest and pose transforms carry scale
    xforms = np.stack([random_affine(rng) for _ in range(8)])
    object_xform = random_affine(rng)
    out = ws.deform(points, cap, xforms, method="dual_quaternion", object_xform=object_xform, device=device)
    assert_close(out, dqs(points, indices, weights, cap.rest_inverse, xforms, object_xform), rtol=2e-5)


def test_dqs_of_one_rigid_influence_equals_lbs(device, rng):
    cap, points, xforms, indices, weights = rigid_case(rng, 300, 1, 5, pad_fraction=0.0)
    out = ws.deform(points, cap, xforms, method="dual_quaternion", device=device)
    assert_close(out, lbs(points, indices, weights, cap.rest_inverse, xforms))


def test_blend_zero_and_one_are_the_pure_methods_and_mixes_linearly(device, rng):
    cap, points, xforms, _, _ = rigid_case(rng, 500, 4, 8)
    linear = ws.deform(points, cap, xforms, device=device)
    dual = ws.deform(points, cap, xforms, method="dual_quaternion", device=device)
    amount = rng.random(500)
    amount[:50], amount[50:100] = 0.0, 1.0
    mixed = ws.deform(points, cap, xforms, method="blend", blend=amount, device=device)
    np.testing.assert_allclose(mixed[:50], linear[:50], atol=1e-6)
    np.testing.assert_allclose(mixed[50:100], dual[50:100], atol=1e-6)
    expected = (1 - amount[:, None]) * linear.astype(np.float64) + amount[:, None] * dual
    np.testing.assert_allclose(mixed, expected, atol=2e-5 * np.abs(expected).max())
    with pytest.raises(ws.UsageError, match='method="blend" needs a per-point blend'):
        ws.deform(points, cap, xforms, method="blend", device=device)
    with pytest.raises(ws.UsageError, match="blend: 3 values for 500 points"):
        ws.deform(points, cap, xforms, method="blend", blend=[0, 1, 0], device=device)


def test_blend_read_from_a_capture_attribute(device, rng):
    cap, points, xforms, _, _ = rigid_case(rng, 200, 2, 4)
    amount = rng.random(200)
    with_attribute = ws.Capture.from_attributes(**cap.to_attributes(), dqblend=amount)
    deformer = ws.Deformer(with_attribute, points, device=device, blend="dqblend")
    linear = lbs(points, cap.indices, cap.weights, cap.rest_inverse, xforms)
    dual = dqs(points, cap.indices, cap.weights, cap.rest_inverse, xforms)
    expected = (1 - amount[:, None]) * linear + amount[:, None] * dual  # rigid influences mix linearly
    got = deformer.deform(xforms, method="blend")
    np.testing.assert_allclose(got, expected, atol=2e-5 * np.abs(expected).max())
    with pytest.raises(ws.UsageError, match="no point attribute 'nope'"):
        ws.Deformer(with_attribute, points, device=device, blend="nope")


def test_candy_wrapper_lbs_collapses_dqs_keeps_radius(device):
    rings, radius = 81, 0.15
    points = demo.arm_points(rings=rings, radius=radius)
    cap = demo.arm_capture(points)
    twisted = demo.arm_twist_xforms(180.0)
    lbs_radii = demo.ring_radii(ws.deform(points, cap, twisted, device=device), rings)
    dqs_radii = demo.ring_radii(ws.deform(points, cap, twisted, method="dual_quaternion", device=device), rings)
    elbow = rings // 2
    assert lbs_radii[elbow] < 0.05 * radius  # the candy wrapper: the cross-section collapses
    np.testing.assert_allclose(dqs_radii, radius, rtol=0.05)


@pytest.mark.parametrize("method", ["linear", "dual_quaternion"])
def test_normals_stay_unit_and_follow_the_method(device, rng, method):
    cap, points, xforms, indices, weights = rigid_case(rng, 300, 3, 6)
    normals = rng.normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = ws.deform_normals(normals, cap, xforms, method=method, device=device)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)
    if method == "dual_quaternion":
        # The DQ-blended rotation: the difference of two DQS-deformed points along the normal direction.
        eps = 1e-3
        moved = dqs(points, indices, weights, cap.rest_inverse, xforms)
        along = dqs(points + eps * normals, indices, weights, cap.rest_inverse, xforms)
        expected = (along - moved) / np.linalg.norm(along - moved, axis=1, keepdims=True)
        np.testing.assert_allclose(out, expected, atol=2e-3)  # rigid: the normal turns like any direction


def test_quaternion_attributes_rotate_with_the_point(device, rng):
    cap, points, xforms, indices, weights = rigid_case(rng, 100, 1, 4, pad_fraction=0.0)
    orient = rng.normal(size=(100, 4))
    orient /= np.linalg.norm(orient, axis=1, keepdims=True)
    out = ws.Deformer(cap, points, device=device).deform_quaternions(orient, xforms)
    skin = cap.rest_inverse @ xforms
    for i in range(100):
        _, rotation = polar_row(skin[indices[i, 0]][:3, :3])
        expected = quat_mul(quat_from_row_rotation(rotation), orient[i])
        assert min(np.abs(out[i] - expected).max(), np.abs(out[i] + expected).max()) < 1e-5
