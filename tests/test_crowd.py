"""Crowds: many skins in one call, each member against the float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROBOT, assert_close, random_case, shared_asset
from reference import gltf_mesh_reference, lbs_vectorized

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


def _counted_launches(monkeypatch) -> tuple[list, dict]:
    """Every Deformer made and every kernel launched (by kernel key) from here on."""
    import collections

    import warp as wp

    from warp_skin.device import deformer as deformer_module

    made, launches = [], collections.Counter()
    plain, replay, init = wp.launch, wp.Launch.launch, deformer_module.Deformer.__init__

    def counted_launch(kernel, *args, **kwargs):
        if not kwargs.get("record_cmd"):
            launches[kernel.key] += 1
        return plain(kernel, *args, **kwargs)

    def counted_replay(self, *args, **kwargs):
        launches[self.kernel.key] += 1
        return replay(self, *args, **kwargs)

    def counted_init(self, *args, **kwargs):
        made.append(self)
        init(self, *args, **kwargs)

    monkeypatch.setattr(wp, "launch", counted_launch)
    monkeypatch.setattr(wp.Launch, "launch", counted_replay)
    monkeypatch.setattr(deformer_module.Deformer, "__init__", counted_init)
    return made, launches


def test_a_many_mesh_gltf_is_one_deformer_and_one_point_launch_a_frame(monkeypatch):
    from warp_skin.pipeline.animation import GltfSource, animate_frames

    asset = ws.load_gltf(shared_asset(ROBOT, "pygltflib", "gltf"))
    assert len(asset.meshes) == 19
    source = GltfSource(asset, "Wave")
    frames = [1.0, 5.0, 9.0, 13.0, 17.0, 21.0, 25.0]
    made, launches = _counted_launches(monkeypatch)
    out = list(animate_frames(source, frames, batch=3, threads=1, device="cpu"))
    assert len(made) == 1 and made[0].point_count == sum(len(m.rest_points) for m in asset.meshes)
    # One per-point launch a frame (points and normals in one pass), and per batch of three frames
    # one launch of the per-region kernel and of each blend-shape kernel.
    point_kernels = {k: n for k, n in launches.items() if "skin_points" in k}
    assert list(point_kernels.values()) == [len(frames)], launches
    assert sum(launches.values()) == len(frames) + 3 * 3, launches
    for frame, got in zip(frames, out, strict=True):
        time = (frame - 1.0) / 24.0
        expected = np.concatenate([gltf_mesh_reference(m, "Wave", time) for m in asset.meshes])
        np.testing.assert_allclose(got.points, expected, atol=2e-6 * np.abs(expected).max())


class _MixedSource:
    """Three skins: linear, dual quaternion (by its own method) and one with an object transform."""

    name = "mixed test source"
    fps = 24.0

    def __init__(self, rng):
        from warp_skin.io.mesh import Mesh
        from warp_skin.pipeline.animation import Skin

        self.cases = [random_case(rng, n, 3, r) for n, r in [(400, 6), (250, 4), (300, 5)]]
        self.object_xform = np.diag([1.0, 2.0, 1.0, 1.0])
        self.object_xform[3, :3] = [0.5, -1.0, 2.0]
        methods = [None, "dual_quaternion", None]
        self.skins = [
            Skin(f"skin{i}", Mesh(points=points, faces=np.zeros((0, 3), np.int64)), cap, method=method)
            for i, ((cap, points, *_), method) in enumerate(zip(self.cases, methods, strict=True))
        ]

    def poses(self, frame: float):
        scale = np.diag([1.0, 1.0 + 0.1 * frame, 1.0, 1.0])
        return [(c[2] @ scale, self.object_xform if i == 2 else None) for i, c in enumerate(self.cases)]


def test_skins_share_a_deformer_by_method_and_come_back_in_order(monkeypatch, rng):
    from reference import dqs, lbs

    from warp_skin.pipeline.animation import animate_frames

    source = _MixedSource(rng)
    made, _ = _counted_launches(monkeypatch)
    out = list(animate_frames(source, [1.0, 2.0], device="cpu"))
    assert len(made) == 3  # linear, dual quaternion, and the skin with an object transform of its own
    for frame in out:
        parts = np.split(frame.points, np.cumsum([len(c[1]) for c in source.cases])[:-1])
        for i, ((cap, points, _, indices, weights), got) in enumerate(zip(source.cases, parts, strict=True)):
            xforms, object_xform = source.poses(frame.frame)[i]
            if i == 1:
                expected = dqs(points, indices, weights, cap.rest_inverse, xforms)
            else:
                expected = lbs(points, indices, weights, cap.rest_inverse, xforms, object_xform=object_xform)
            assert_close(got, expected)
