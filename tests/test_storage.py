"""Compact capture storage: lossless index types, and unorm16 / float16 weights within their stated bound.

The bound (warp_skin.device.skinning.capture_storage): with non-negative weights w_k quantized to w_k + e_k, a
normalized point moves by at most 2 (sum_k |e_k|) max_k |x_k - p| / sum_k (w_k + e_k), where x_k is the
point under influence k alone and p the exact result; unnormalized by at most sum_k |e_k| |x_k - rest|.
Every number here comes from the float64 reference, not from the kernels.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROBOT, assert_close, random_case, rigid_case, shared_asset
from reference import blended_linear_3x3, dqs, lbs_vectorized

import warp_skin as ws
from warp_skin.device import skinning

UNORM16_HALF_STEP = 0.5 / 65535.0


def influence_positions(points, indices, rest_inverse, xforms):
    """shape [N, K, 3]: each point moved by each of its influences alone (float64; padding at region 0)."""
    skin = rest_inverse @ xforms
    homogeneous = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], axis=1)
    return np.einsum("ni,nkij->nkj", homogeneous, skin[np.maximum(indices, 0)])[..., :3]


def weight_error_bound(weights, used, storage: str) -> np.ndarray:
    """shape [N, K]: the most a stored weight can differ from the capture's, a priori."""
    if storage == "unorm16":
        error = np.full(weights.shape, UNORM16_HALF_STEP)
    else:  # float16: half an ulp, 2^-11 relative, or 2^-25 among the subnormals
        error = np.maximum(np.abs(weights) * 2.0**-11, 2.0**-25)
    return np.where(used, error, 0.0)


def quantization_bound(points, indices, weights, rest_inverse, xforms, exact, storage, normalize):
    """shape [N]: the stated bound on |compact - exact| for each point, plus float32 rounding."""
    used = indices >= 0
    w = np.where(used, weights, 0.0)
    error = weight_error_bound(w, used, storage).sum(axis=1)
    moved = influence_positions(points, indices, rest_inverse, xforms)
    if normalize:
        spread = np.where(used, np.linalg.norm(moved - exact[:, None, :], axis=2), 0.0).max(axis=1)
        stored_sum = w.sum(axis=1) - error
        # A point with no influence stays at rest in both: bound 0.
        bound = np.divide(2.0 * error * spread, stored_sum, out=np.zeros(len(w)), where=used.any(axis=1))
    else:
        spread = np.where(used, np.linalg.norm(moved - np.asarray(points)[:, None, :], axis=2), 0.0).max(axis=1)
        bound = error * spread
    float32_rounding = 1e-5 * max(1.0, float(np.abs(exact).max()))
    return bound + float32_rounding


@pytest.mark.parametrize("regions, index_type", [(3, "uint8"), (256, "uint8"), (257, "uint16"), (70000, "int32")])
def test_auto_picks_the_smallest_lossless_index_type(rng, regions, index_type):
    cap, *_ = random_case(rng, 8, 2, regions)
    assert skinning.capture_storage(cap) == (index_type, "float32")
    assert skinning.capture_storage(cap, "unorm16") == (index_type, "unorm16")
    assert skinning.capture_storage(cap, "full") == ("int32", "float32")
    assert skinning.capture_storage(cap, "auto", requires_grad=True) == ("int32", "float32")


@pytest.mark.parametrize("k, r, pad", [(1, 3, 0.0), (4, 64, 0.3), (8, 300, 0.5)])
@pytest.mark.parametrize("normalize", [True, False])
def test_auto_storage_is_bit_identical_to_full(device, rng, k, r, pad, normalize):
    cap, points, xforms, *_ = random_case(rng, 2000, k, r, unnormalized=not normalize, pad_fraction=pad)
    poses = np.stack([xforms, xforms @ np.diag([1.1, 0.9, 1.0, 1.0])])
    full = ws.Deformer(cap, points, device=device, storage="full")
    auto = ws.Deformer(cap, points, device=device)
    assert auto.storage[0] == ("uint8" if r <= 256 else "uint16") and full.storage == ("int32", "float32")
    for method in ("linear", "dual_quaternion"):
        np.testing.assert_array_equal(
            auto.deform(poses, normalize=normalize, method=method),
            full.deform(poses, normalize=normalize, method=method),
        )


@pytest.mark.parametrize("storage", ["unorm16", "float16"])
@pytest.mark.parametrize("k, r", [(2, 5), (4, 64), (8, 300)])
@pytest.mark.parametrize("normalize", [True, False])
def test_compact_weights_stay_within_the_stated_bound(device, rng, storage, k, r, normalize):
    cap, points, xforms, indices, weights = random_case(rng, 3000, k, r, unnormalized=not normalize)
    poses = np.stack([xforms, xforms @ np.diag([1.3, 0.7, 1.1, 1.0]), xforms[::-1]])  # a batch of three
    deformer = ws.Deformer(cap, points, device=device, storage=storage)
    assert deformer.storage[1] == storage
    out = deformer.deform(poses, normalize=normalize)
    full = ws.Deformer(cap, points, device=device, storage="full").deform(poses, normalize=normalize)
    quantized_somewhere = False
    for pose, pose_xforms in enumerate(poses):
        exact = lbs_vectorized(points, indices, weights, cap.rest_inverse, pose_xforms, normalize=normalize)
        bound = quantization_bound(points, indices, weights, cap.rest_inverse, pose_xforms, exact, storage, normalize)
        error = np.linalg.norm(out[pose] - exact, axis=1)
        worst = int(np.argmax(error / bound))
        assert error[worst] <= bound[worst], (worst, error[worst], bound[worst])
        quantized_somewhere |= bool(np.abs(out[pose] - full[pose]).max() > 0)
    assert quantized_somewhere  # the compact path ran: it differs from float32 somewhere


def test_unorm16_on_robot_expressive_within_the_bound():
    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    for mesh in asset.meshes:
        cap = mesh.capture
        xforms = mesh.region_xforms("Wave", 0.9)
        out = ws.Deformer(cap, mesh.rest_points, device="cpu", storage="unorm16").deform(xforms)
        exact = lbs_vectorized(mesh.rest_points, cap.indices, cap.weights, cap.rest_inverse, xforms)
        bound = quantization_bound(
            mesh.rest_points, cap.indices, cap.weights, cap.rest_inverse, xforms, exact, "unorm16", True
        )
        assert (np.linalg.norm(out - exact, axis=1) <= bound).all()


def dequantized(weights, storage: str) -> np.ndarray:
    """The weights as the compact storage holds them, back in float64 (numpy's own rounding)."""
    if storage == "unorm16":
        return np.rint(np.clip(weights, 0, 1) * 65535.0) / 65535.0
    return weights.astype(np.float16).astype(np.float64)


@pytest.mark.parametrize("storage", ["unorm16", "float16"])
def test_compact_dual_quaternions_and_normals_are_those_of_the_stored_weights(device, rng, storage):
    # Dual quaternion blending is not linear in the weights, so no a-priori bound: instead the compact
    # result must be the float64 reference's for the weights as stored.
    cap, points, xforms, indices, weights = rigid_case(rng, 400, 4, 12)  # DQS's domain: rigid regions
    stored = np.where(indices >= 0, dequantized(np.where(indices >= 0, weights, 0.0), storage), -1.0)
    compact = ws.Deformer(cap, points, device=device, storage=storage)
    out = compact.deform(xforms, method="dual_quaternion")
    # 5e-5: the blended quaternion's renormalization magnifies float32 rounding where rotations nearly
    # cancel (float32 storage gives 2e-5 on such rigs, test_methods).
    assert_close(out, dqs(points, indices, stored, cap.rest_inverse, xforms), rtol=5e-5)
    assert np.abs(out - dqs(points, indices, weights, cap.rest_inverse, xforms)).max() > 1e-7
    normals = rng.normal(size=(400, 3))
    linear = blended_linear_3x3(indices, stored, cap.rest_inverse, xforms)
    expected = np.einsum("ni,nij->nj", normals, np.linalg.inv(linear).transpose(0, 2, 1))
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(compact.deform_vectors(normals, xforms), expected, atol=1e-4)


def test_bad_storage_requests(rng):
    cap, points, *_ = random_case(rng, 10, 2, 4, unnormalized=True)
    with pytest.raises(ws.UsageError, match="storage: 'tiny' is not one of auto, full, unorm16, float16"):
        ws.Deformer(cap, points, storage="tiny")
    with pytest.raises(ws.UsageError, match="cannot be differentiated"):
        ws.Deformer(cap, points, storage="unorm16", requires_grad=True)
    heavy = ws.Capture.from_attributes(
        pCapt=np.array([[0, 0.5, 1, 1.5], [1, 2e5, 0, 1.0]]), pCaptPath=["a/cregion 0", "b/cregion 0"],
        pCaptData=np.tile(np.concatenate([np.eye(4).reshape(-1), np.ones(4)]), 2),
    )  # fmt: skip
    two_points = np.zeros((2, 3))
    with pytest.raises(ws.UsageError, match=r"'unorm16' holds weights in \[0, 1\]; point 0 has 1.5"):
        ws.Deformer(heavy, two_points, storage="unorm16")
    with pytest.raises(ws.UsageError, match="'float16' holds weights up to 65504; point 1"):
        ws.Deformer(heavy, two_points, storage="float16")
    assert ws.Deformer(heavy, two_points).storage == ("uint8", "float32")
