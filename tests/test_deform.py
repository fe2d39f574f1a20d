"""Linear blend skinning against the independent float64 reference, on random rigs, CPU and CUDA."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_close, random_case
from reference import blended_3x3, blended_linear_3x3, lbs, lbs_vectorized, random_affine, to_pcapt

import warp_skin as ws
from warp_skin import _runtime
from warp_skin.device import skinning


def staged_layout(deformer, pose_count):
    """The staged kernel's (capacity, pose chunk, points a thread) for an LBS call, or None (gather kernel)."""
    if not deformer.staged_matrices:
        return None
    return skinning.staged_layout(deformer.region_count, pose_count, deformer.point_count)


@pytest.mark.parametrize("k, r", [(1, 3), (2, 5), (4, 64), (8, 12), (16, 20)])
@pytest.mark.parametrize("with_object", [False, True])
def test_lbs_matches_reference(device, rng, k, r, with_object):
    cap, points, xforms, indices, weights = random_case(rng, 500, k, r)
    object_xform = random_affine(rng) if with_object else None
    out = ws.deform(points, cap, xforms, object_xform=object_xform, device=device)
    assert isinstance(out, np.ndarray) and out.shape == (500, 3) and out.dtype == np.float32
    assert_close(out, lbs(points, indices, weights, cap.rest_inverse, xforms, object_xform))


@pytest.mark.parametrize("k", [1, 4])
def test_unnormalized_keeps_residual_at_rest(device, rng, k):
    cap, points, xforms, indices, weights = random_case(rng, 400, k, 6, unnormalized=True)
    assert np.abs(cap.weight_sums() - 1).max() > 0.1
    object_xform = random_affine(rng)
    out = ws.deform(points, cap, xforms, object_xform=object_xform, normalize=False, device=device)
    assert_close(out, lbs(points, indices, weights, cap.rest_inverse, xforms, object_xform, normalize=False))
    normalized = ws.deform(points, cap, xforms, object_xform=object_xform, device=device)
    assert_close(normalized, lbs(points, indices, weights, cap.rest_inverse, xforms, object_xform))
    assert np.abs(out - normalized).max() > 1e-2


def test_points_without_influence_do_not_move(device, rng):
    cap, points, xforms, indices, weights = random_case(rng, 100, 3, 4)
    attributes = cap.to_attributes()
    attributes["pCapt"][:10] = -1
    attributes["pCapt"][10:20, 1::2] = np.where(attributes["pCapt"][10:20, 0::2] >= 0, 0.0, -1.0)  # zero sum
    cap = ws.Capture.from_attributes(**attributes)
    for normalize in (True, False):
        out = ws.deform(points, cap, xforms, normalize=normalize, device=device)
        np.testing.assert_allclose(out[:20], points[:20], atol=1e-6)


def test_identity_pose_reproduces_rest(device, rng):
    cap, points, _, _, _ = random_case(rng, 300, 4, 8)
    rest_world = np.linalg.inv(cap.rest_inverse)
    out = ws.deform(points, cap, rest_world, device=device)
    assert_close(out, points)


def test_mapping_xforms_in_pcaptpath_order(device, rng):
    cap, points, xforms, indices, weights = random_case(rng, 200, 4, 5)
    mapping = {path: xforms[i] for i, path in reversed(list(enumerate(cap.paths)))}
    out = ws.deform(points, cap, mapping, device=device)
    assert_close(out, lbs(points, indices, weights, cap.rest_inverse, xforms))
    with pytest.raises(ws.RigError, match=r"xforms: no transform for region 'b3/cregion 0'"):
        ws.deform(points, cap, {p: m for p, m in mapping.items() if p != "b3/cregion 0"}, device=device)
    with pytest.raises(ws.RigError, match=r"xforms: unknown region 'nope/cregion 0'"):
        ws.deform(points, cap, {**mapping, "nope/cregion 0": np.eye(4)}, device=device)


def test_bad_inputs(device, rng):
    cap, points, xforms, _, _ = random_case(rng, 50, 2, 4)
    with pytest.raises(ws.WarpSkinError, match="49 points but the capture has 50"):
        ws.deform(points[:49], cap, xforms, device=device)
    with pytest.raises(ws.WarpSkinError, match=r"xforms: shape \(3, 4, 4\), expected \(4, 4, 4\)"):
        ws.deform(points, cap, xforms[:3], device=device)
    bad = xforms.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ws.WarpSkinError, match="xforms: contains NaN"):
        ws.deform(points, cap, bad, device=device)
    with pytest.raises(ws.WarpSkinError, match="method: 'cubic' is not one of"):
        ws.deform(points, cap, xforms, method="cubic", device=device)
    with pytest.raises(ws.WarpSkinError, match="object_xform: singular"):
        ws.deform(points, cap, xforms, object_xform=np.zeros((4, 4)), device=device)


def test_deformer_reuses_uploads_and_batches_poses(device, rng):
    cap, points, _, indices, weights = random_case(rng, 3000, 4, 10)
    poses = np.stack([np.stack([random_affine(rng) for _ in range(10)]) for _ in range(5)])
    objects = np.stack([random_affine(rng) for _ in range(5)])
    deformer = ws.Deformer(cap, points, device=device)
    batched = deformer.deform(poses, object_xform=objects)
    assert batched.shape == (5, 3000, 3)
    for p in range(5):
        single = deformer.deform(poses[p], object_xform=objects[p])
        np.testing.assert_array_equal(batched[p], single)
        assert_close(single, lbs(points, indices, weights, cap.rest_inverse, poses[p], objects[p]))


def test_cpu_chunks_equal_one_launch(rng):
    # 200k points split over threads must give exactly what one launch gives.
    cap, points, xforms, _, _ = random_case(rng, 200_000, 4, 16, pad_fraction=0.1)
    chunked = ws.Deformer(cap, points, device="cpu", threads=4).deform(xforms)
    single = ws.Deformer(cap, points, device="cpu", threads=1).deform(xforms)
    np.testing.assert_array_equal(chunked, single)


def test_warp_in_warp_out_on_its_device(device, rng):
    wp = _runtime.init_warp()
    cap, points, xforms, indices, weights = random_case(rng, 256, 4, 6)
    points_wp = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device)
    xforms_wp = wp.array(xforms.astype(np.float32), dtype=wp.mat44, device=device)
    out = ws.deform(points_wp, cap, xforms_wp)
    assert isinstance(out, wp.array) and str(out.device) == str(wp.get_device(device)) and out.shape == (256,)
    assert_close(out.numpy(), lbs(points, indices, weights, cap.rest_inverse, xforms))
    deformer = ws.Deformer(cap, points, device=device)
    batch = deformer.deform(wp.array(np.stack([xforms, xforms]).astype(np.float32), dtype=wp.mat44, device=device))
    assert isinstance(batch, wp.array) and batch.shape == (2, 256)


def test_group_leaves_other_points_bit_identical(device, rng):
    cap, points, xforms, indices, weights = random_case(rng, 400, 4, 6)
    points32 = points.astype(np.float32)
    mask = rng.random(400) < 0.4
    expected = lbs(points32, indices, weights, cap.rest_inverse, xforms)
    for group in (mask, np.nonzero(mask)[0]):
        out = ws.deform(points32, cap, xforms, group=group, device=device)
        np.testing.assert_array_equal(out[~mask], points32[~mask])
        assert_close(out[mask], expected[mask])
    with pytest.raises(ws.UsageError, match="group: point 400 is out of range"):
        ws.deform(points, cap, xforms, group=[1, 400], device=device)


@pytest.mark.parametrize("with_object", [False, True])
def test_normals_follow_inverse_transpose(device, rng, with_object):
    cap, points, xforms, indices, weights = random_case(rng, 300, 4, 6)
    normals = rng.normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    object_xform = random_affine(rng) if with_object else None
    out = ws.deform_normals(normals, cap, xforms, object_xform=object_xform, device=device)
    linear = blended_linear_3x3(indices, weights, cap.rest_inverse, xforms)
    if object_xform is not None:
        o = object_xform[:3, :3]
        linear = o @ linear @ np.linalg.inv(o)
    expected = np.einsum("ni,nij->nj", normals, np.linalg.inv(linear).transpose(0, 2, 1))
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(out, expected, atol=2e-5)
    # Vectors: the plain 3x3, no translation, no renormalization.
    vectors = ws.deform_vectors(normals, points, cap, xforms, kind="vector", object_xform=object_xform, device=device)
    np.testing.assert_allclose(vectors, np.einsum("ni,nij->nj", normals, linear), atol=2e-5)
    # The same normals put on the device once (a sequence's), every other point's, through vector_points.
    deformer = ws.Deformer(cap, points, device=device)
    owners = np.arange(0, 300, 2)
    normal_set = deformer.put_vectors(normals[owners], vector_points=owners)
    assert not normal_set.in_point_order and deformer.put_vectors(normals).in_point_order
    for _ in range(2):
        moved = deformer.deform_vectors(normal_set, xforms, kind="normal", object_xform=object_xform)
        np.testing.assert_allclose(moved, expected[owners], atol=2e-5)
    with pytest.raises(ws.UsageError, match="vector_points: a VectorSet carries its own point numbers"):
        deformer.deform_vectors(normal_set, xforms, vector_points=owners)
    with pytest.raises(ws.UsageError, match="vector_points: one point number per vector, each in range"):
        deformer.put_vectors(normals[:2], vector_points=[0, 300])


def inverse_transpose_normals(normals, linear):
    """float64: unit normals moved by the inverse transpose of each point's 3x3 (row vectors)."""
    moved = np.einsum("ni,nji->nj", normals, np.linalg.inv(linear))
    return moved / np.linalg.norm(moved, axis=1, keepdims=True)


CONDITIONED_NORMAL_ERROR = 8.0
"""A float32 normal through the inverse transpose errs by about cond(M) * eps32, whatever the order of
its roundings (FMA contraction on CUDA changes the order, not the bound): tools/normal_conditioning.py
measured at most 2.38 cond * eps32 on the CPU and 2.46 on an H100 (10 seeds; max absolute errors 1.0e-4
and 1.2e-4, where the fixed 5e-5 this replaces failed on both). 8 leaves room above both."""


def assert_normals_close(actual, normals, linear):
    """Each normal within CONDITIONED_NORMAL_ERROR * cond(its 3x3) * eps32 (+1e-6) of the float64 one: unnormalized
    weights make some 3x3s ill-conditioned, where any float32 inverse errs more."""
    expected = inverse_transpose_normals(normals, linear)
    allowed = CONDITIONED_NORMAL_ERROR * np.linalg.cond(linear) * np.finfo(np.float32).eps + 1e-6
    error = np.abs(np.asarray(actual, dtype=np.float64) - expected).max(axis=1)
    worst = int(np.argmax(error / allowed))
    assert error[worst] <= allowed[worst], (
        f"normal {worst}: error {error[worst]:.3g} > {allowed[worst]:.3g} (cond {np.linalg.cond(linear[worst]):.3g})"
    )


@pytest.mark.parametrize("normalize", [True, False])
def test_points_and_normals_in_one_pass(device, rng, normalize):
    # Two CPU chunks at least (2 x 16384 points), three poses, padded and unnormalized weights.
    n, k, r, pose_count = 2 * 16384 + 517, 4, 9, 3
    cap, points, _, indices, weights = random_case(rng, n, k, r, unnormalized=True)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    poses = np.stack([np.stack([random_affine(rng) for _ in range(r)]) for _ in range(pose_count)])
    objects = np.stack([random_affine(rng) for _ in range(pose_count)])
    mask = rng.random(n) < 0.6
    deformer = ws.Deformer(cap, points, device=device, threads=2)
    deformer.staged_matrices = False  # the gather kernel: the points to compare bit for bit
    deformer.one_pass_normals = True  # the one-pass kernel on every device (CUDA's default is two kernels)
    normal_set = deformer.put_vectors(normals)
    for _ in range(2):  # the second call replays the recorded launches
        moved_points, moved_normals = deformer.deform_with_normals(poses, normal_set, normalize=normalize)
        assert moved_points.shape == moved_normals.shape == (pose_count, n, 3)
        # The points are summed as the points kernel sums them: the same floats.
        np.testing.assert_array_equal(moved_points, deformer.deform(poses, normalize=normalize))
        for p in range(pose_count):
            expected = lbs_vectorized(points, indices, weights, cap.rest_inverse, poses[p], normalize)
            assert_close(moved_points[p], expected)
            linear = blended_3x3(indices, weights, cap.rest_inverse, poses[p], normalize)
            assert_normals_close(moved_normals[p], normals, linear)
        by_vector_kernel = deformer.deform_vectors(normal_set, poses, normalize=normalize)
        np.testing.assert_allclose(moved_normals, by_vector_kernel, atol=2e-6)
    # The two kernels (CUDA's default route): the same normals to rounding, the points of deform.
    deformer.one_pass_normals = False
    two_points, two_normals = deformer.deform_with_normals(poses, normal_set, normalize=normalize)
    np.testing.assert_array_equal(two_points, deformer.deform(poses, normalize=normalize))
    np.testing.assert_allclose(two_normals, moved_normals, atol=2e-6)
    deformer.one_pass_normals = True
    # A group and an object transform: outside the group both are copied; inside, as the two calls give.
    grouped_points, grouped_normals = deformer.deform_with_normals(
        poses[1], normals, object_xform=objects[1], normalize=normalize, group=mask
    )
    o = objects[1][:3, :3]
    linear = o @ blended_3x3(indices, weights, cap.rest_inverse, poses[1], normalize) @ np.linalg.inv(o)
    expected = lbs(points[mask][:200], indices[mask][:200], weights[mask][:200], cap.rest_inverse, poses[1],
                   objects[1], normalize=normalize)  # fmt: skip
    assert_close(grouped_points[mask][:200], expected)
    assert_normals_close(grouped_normals[mask], normals[mask], linear[mask])
    np.testing.assert_array_equal(grouped_points[~mask], points.astype(np.float32)[~mask])
    np.testing.assert_array_equal(grouped_normals[~mask], normals.astype(np.float32)[~mask])


def test_normals_under_flattened_and_collapsed_regions(device, rng):
    # A region scaled to 0 along z (rank 2): the inverse transpose's limit as the scale goes to 0+ sends
    # each normal to +-z, its own z's sign. A region scaled to 0 (rank 0) leaves the normal as it was.
    n = 64
    points = rng.normal(size=(n, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    indices = np.where(np.arange(n)[:, None] < n // 2, 0, 1).astype(np.int32)
    data = np.concatenate([np.eye(4).reshape(1, 16).repeat(2, 0), np.ones((2, 4))], axis=1).reshape(-1)
    cap = ws.Capture.from_attributes(
        pCapt=to_pcapt(indices, np.ones((n, 1))), pCaptPath=["flat/cregion 0", "gone/cregion 0"], pCaptData=data
    )
    xforms = np.stack([np.diag([1.0, 1.0, 0.0, 1.0]), np.diag([0.0, 0.0, 0.0, 1.0])])
    deformer = ws.Deformer(cap, points, device=device)
    expected = normals.copy()
    expected[: n // 2] = np.stack([np.zeros(n // 2), np.zeros(n // 2), np.sign(normals[: n // 2, 2])], axis=1)
    by_vector_kernel = deformer.deform_vectors(normals, xforms, kind="normal")
    _, one_pass = deformer.deform_with_normals(xforms, normals)
    np.testing.assert_allclose(by_vector_kernel, expected, atol=1e-6)
    np.testing.assert_allclose(one_pass, expected, atol=1e-6)


def test_points_and_normals_off_the_one_pass_path(device, rng):
    # Dual quaternions, and normals not in point order: the two kernels one after the other, as asked.
    cap, points, xforms, _, _ = random_case(rng, 400, 3, 6)
    normals = rng.normal(size=(400, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    deformer = ws.Deformer(cap, points, device=device)
    moved_points, moved_normals = deformer.deform_with_normals(xforms, normals, method="dual_quaternion")
    np.testing.assert_array_equal(moved_points, deformer.deform(xforms, method="dual_quaternion"))
    np.testing.assert_array_equal(moved_normals, deformer.deform_vectors(normals, xforms, method="dual_quaternion"))
    owners = np.arange(1, 400, 3)
    _, some_normals = deformer.deform_with_normals(xforms, normals[owners], normal_points=owners)
    np.testing.assert_allclose(some_normals, deformer.deform_with_normals(xforms, normals)[1][owners], atol=1e-6)
    # Warp poses give Warp arrays on the device, both.
    wp = _runtime.init_warp()
    warp_poses = wp.array(xforms.astype(np.float32), dtype=wp.mat44, device=device)
    warp_points, warp_normals = deformer.deform_with_normals(warp_poses, deformer.put_vectors(normals))
    assert isinstance(warp_points, wp.array) and isinstance(warp_normals, wp.array)
    assert str(warp_normals.device) == str(deformer.device)
    np.testing.assert_allclose(warp_normals.numpy(), deformer.deform_with_normals(xforms, normals)[1], atol=1e-6)
    with pytest.raises(ws.UsageError, match="normal_points: a VectorSet carries its own point numbers"):
        deformer.deform_with_normals(xforms, deformer.put_vectors(normals), normal_points=np.arange(400))
    with pytest.raises(ws.UsageError, match=r"normals: 399 normals for 400 points \(pass normal_points"):
        deformer.deform_with_normals(xforms, normals[:399])


@pytest.mark.parametrize("staged", [False, True])
@pytest.mark.parametrize("k, r, pose_count", [(1, 5, 1), (4, 64, 1), (4, 64, 11), (16, 200, 3), (3, 600, 2)])
def test_both_lbs_kernels_match_reference(device, rng, staged, k, r, pose_count):
    # Both LBS kernels on every device: the gather kernel (the default) and the staged one (shared-memory
    # matrices, pose chunks). R = 600 is past the staged kernel's shared budget and falls back to gather.
    n = 1037  # not a multiple of any block size
    cap, points, _, indices, weights = random_case(rng, n, k, r, unnormalized=True)
    poses = np.stack([np.stack([random_affine(rng) for _ in range(r)]) for _ in range(pose_count)])
    objects = np.stack([random_affine(rng) for _ in range(pose_count)])
    mask = rng.random(n) < 0.7
    deformer = ws.Deformer(cap, points, device=device)
    deformer.staged_matrices = staged
    assert (staged_layout(deformer, pose_count) is not None) == (staged and r <= 512)
    for normalize in (True, False):
        out = deformer.deform(poses, object_xform=objects, normalize=normalize)
        grouped = deformer.deform(poses, object_xform=objects, normalize=normalize, group=mask)
        for p in range(pose_count):
            expected = lbs(points, indices, weights, cap.rest_inverse, poses[p], objects[p], normalize=normalize)
            assert_close(out[p], expected)
            assert_close(grouped[p][mask], expected[mask])
            np.testing.assert_array_equal(grouped[p][~mask], points.astype(np.float32)[~mask])


@pytest.mark.parametrize("staged", [False, True])
def test_cuda_graph_replays_new_poses(rng, staged):
    # A captured call replays with whatever the xforms array holds at launch: the documented way to cut
    # launch overhead for repeated frames. CUDA only.
    wp = _runtime.init_warp()
    if wp.get_cuda_device_count() == 0:
        pytest.skip("no CUDA device")
    cap, points, xforms, indices, weights = random_case(rng, 5000, 4, 12)
    deformer = ws.Deformer(cap, points, device="cuda:0")
    deformer.staged_matrices = staged
    poses = np.stack([np.stack([random_affine(rng) for _ in range(12)]) for _ in range(3)])
    xforms_wp = wp.array(poses.astype(np.float32), dtype=wp.mat44, device="cuda:0")
    out = deformer.deform(xforms_wp)  # first call: compile, allocate the output buffer
    with wp.ScopedCapture(device="cuda:0") as scope:
        out = deformer.deform(xforms_wp)
    later = np.stack([np.stack([random_affine(rng) for _ in range(12)]) for _ in range(3)])
    xforms_wp.assign(later.astype(np.float32))
    wp.capture_launch(scope.graph)
    for p in range(3):
        assert_close(out.numpy()[p], lbs(points, indices, weights, cap.rest_inverse, later[p]))


@pytest.mark.parametrize(
    "k, r, pose_count, four_points_a_thread, points_a_thread",
    [(4, 64, 1, False, 1), (4, 64, 1, True, 4), (4, 64, 11, False, 2), (2, 200, 3, False, 1)],
)
def test_staged_kernel_with_cpu_blocks_of_256_threads(
    rng, monkeypatch, k, r, pose_count, four_points_a_thread, points_a_thread
):
    # With Warp's CPU blocks on, the staged kernel runs on the CPU as on CUDA: 256 threads a block
    # sharing one tile of matrices, each thread on its own points (4 of them for one big pose, 2 for a
    # block of 16 poses).
    wp = _runtime.init_warp()
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    if four_points_a_thread:
        monkeypatch.setattr(skinning, "STAGED_FOUR_POINTS_FROM", 0)
    n = 2 * 256 * 4 + 37  # blocks full and one partial
    cap, points, _, indices, weights = random_case(rng, n, k, r)
    poses = np.stack([np.stack([random_affine(rng) for _ in range(r)]) for _ in range(pose_count)])
    deformer = ws.Deformer(cap, points, device="cpu")
    deformer.staged_matrices = True
    assert staged_layout(deformer, pose_count)[2] == points_a_thread
    out = deformer.deform(poses)
    for p in range(pose_count):
        assert_close(out[p], lbs(points, indices, weights, cap.rest_inverse, poses[p]))


def test_the_default_kernel_follows_the_measurements(rng):
    # On CUDA: staged for many poses or scattered influences, gather for one pose of a mesh-ordered skin;
    # the CPU always gathers. A capture where point i reads region i % m gives min(m, 32) regions a warp.
    assert not skinning.prefer_staged(False, 64, True)
    assert skinning.prefer_staged(True, 2, False) and skinning.prefer_staged(True, 1, True)
    assert not skinning.prefer_staged(True, 1, False)
    for m, expected in ((1, 1), (12, 12), (16, 16), (17, 17), (40, 32)):
        indices = np.stack([np.arange(4096) % m, np.full(4096, -1)], axis=1)
        assert skinning.regions_per_warp(indices) == expected
        assert (skinning.regions_per_warp(indices) > skinning.SCATTERED_REGIONS_PER_WARP) == (m > 16)
    cap, points, _, _, _ = random_case(rng, 5000, 4, 64)
    assert skinning.regions_per_warp(cap.indices) > 40  # random influences: scattered
    deformer = ws.Deformer(cap, points, device="cpu")
    assert deformer.staged_matrices is None and not deformer._staged(8)  # the CPU gathers


def test_default_kernel_matches_the_reference_on_every_layout(device, rng):
    # Whatever the default picks (on CUDA: staged for the scattered capture and for many poses), the
    # result is the reference's.
    cap, points, xforms, indices, weights = random_case(rng, 3000, 4, 64)
    deformer = ws.Deformer(cap, points, device=device)
    assert deformer.scattered == (device != "cpu")  # measured on CUDA only; random influences scatter
    poses = np.stack([xforms, np.stack([random_affine(rng) for _ in range(64)])])
    for p in (xforms, poses):
        out = deformer.deform(p)
        for single, pose in zip(out.reshape(-1, 3000, 3), p.reshape(-1, 64, 4, 4), strict=True):
            assert_close(single, lbs(points, indices, weights, cap.rest_inverse, pose))
