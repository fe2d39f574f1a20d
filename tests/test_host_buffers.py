"""Frames deformed into reused host buffers (``animate_frames(reuse_buffers=...)``): the same values as
fresh arrays and as the float64 reference, memory reused only once every frame of a batch is released,
and files written from them on writer threads the same bytes as from fresh arrays."""

from __future__ import annotations

import numpy as np
import pytest
from reference import lbs_vectorized

import warp_skin as ws
from warp_skin.errors import UsageError
from warp_skin.pipeline.animation import RigSource, animate_frames, write_frames
from warp_skin.pipeline.deforming import HostBuffers
from warp_skin.pipeline.writers import writer_for

FRAMES = list(range(1, 24))


def _source(arm_rig_files):
    folder, rig, capture = arm_rig_files
    mesh = ws.load_mesh(folder / "arm.obj")
    return RigSource(mesh, capture, rig), mesh, rig, capture


def test_reused_frames_hold_the_references_points_and_reuse_released_memory(device, arm_rig_files):
    source, mesh, rig, capture = _source(arm_rig_files)
    assert mesh.has_point_normals
    fresh = [(f.points.copy(), f.normals.copy()) for f in animate_frames(source, FRAMES, batch=3, device=device)]
    seen, addresses, out = [], [], []
    for frame in animate_frames(source, FRAMES, batch=3, device=device, reuse_buffers=2):
        assert frame.buffer is not None  # written in place, not fresh
        seen.append((frame.points.copy(), frame.normals.copy()))
        addresses.append(frame.points.__array_interface__["data"][0])
        out.append(frame)
        while len(out) > 2:  # the two latest frames held, as a consumer may
            out.pop(0).release()
    for (points, normals), (want_points, want_normals) in zip(seen, fresh, strict=True):
        np.testing.assert_array_equal(points, want_points)
        np.testing.assert_array_equal(normals, want_normals)
    # the ring's two batches taken in turn (a batch's last frames still held when the next is computed)
    assert len(set(addresses[::3])) == 2
    assert [addresses[i] for i in range(0, len(FRAMES), 3)][:4] == [addresses[0], addresses[3]] * 2
    for frame_number in FRAMES[:: len(FRAMES) // 4]:
        index = FRAMES.index(frame_number)
        want = lbs_vectorized(
            mesh.points, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(frame_number)
        )
        np.testing.assert_allclose(seen[index][0], want, atol=2e-5, err_msg=f"frame {frame_number}")


def test_frames_kept_unreleased_are_never_written_again(device, arm_rig_files):
    source, *_ = _source(arm_rig_files)
    fresh = [f.points.copy() for f in animate_frames(source, FRAMES, batch=2, device=device, normals=False)]
    kept = list(animate_frames(source, FRAMES, batch=2, device=device, normals=False, reuse_buffers=1))
    assert sum(frame.buffer is not None for frame in kept) == 4  # the ring's two batches, then fresh arrays
    for frame, want in zip(kept, fresh, strict=True):
        np.testing.assert_array_equal(frame.points, want)
    kept[0].release()  # half a batch released: the batch stays out
    assert not kept[0].buffer[0].free()
    kept[1].release()
    kept[1].release()  # twice is once
    assert kept[0].buffer[0].free()


def test_a_batch_is_lent_again_only_once_every_frame_is_released():
    ring = HostBuffers(1, pinned=False)
    batch, (points,) = ring.take(((4, 10, 3),), 4)
    assert points.shape == (4, 10, 3)
    for index in range(3):
        batch.release(index)
    assert ring.take(((4, 10, 3),), 4) is None  # one frame still out, the ring full
    batch.release(3)
    again, (shorter,) = ring.take(((4, 10, 3),), 2)  # a shorter last batch: the first rows
    assert again is batch and shorter.shape == (2, 10, 3) and np.shares_memory(shorter, points)
    assert ring.take(((4, 11, 3),), 4) is None  # other shapes: not this batch


@pytest.mark.parametrize("bad", [-1, 1.5, True, "4"])
def test_reuse_buffers_must_be_a_count_of_frames(arm_rig_files, bad):
    source, *_ = _source(arm_rig_files)
    with pytest.raises(UsageError, match="reuse_buffers"):
        next(animate_frames(source, FRAMES, reuse_buffers=bad))


@pytest.mark.parametrize("suffix", [".$F4.ply", ".$F4.obj", ".$F4.bgeo.sc"])
def test_files_written_from_reused_buffers_on_writer_threads_match_fresh_arrays(device, arm_rig_files, suffix):
    if suffix.endswith(".sc"):
        pytest.importorskip("blosc", reason="blosc is not installed (the houdini extra)")
    source, mesh, *_ = _source(arm_rig_files)
    folder = arm_rig_files[0]
    frames = list(range(1, 41))
    written = {}
    for reuse in (None, writer_for(f"a{suffix}").frames_held):
        out = folder / f"reuse_{reuse}" / f"arm{suffix}"
        # batch 1: the ring's batches written again most often, while writer threads read the last ones
        paths = write_frames(out, mesh, animate_frames(source, frames, batch=1, device=device, reuse_buffers=reuse))
        written[reuse] = [path.read_bytes() for path in paths]
    assert len(written[None]) == len(frames)
    assert written[None] == written[writer_for(f"a{suffix}").frames_held]


def test_on_cuda_the_ring_is_page_locked(arm_rig_files):
    from warp_skin import _runtime

    if _runtime.init_warp().get_cuda_device_count() == 0:
        pytest.skip("no CUDA device")
    source, *_ = _source(arm_rig_files)
    frame = next(animate_frames(source, FRAMES, device="cuda:0", reuse_buffers=4))
    owners = frame.buffer[0]._owners
    assert owners and all(owner.pinned for owner in owners)
    assert np.shares_memory(frame.points, owners[0].numpy())
