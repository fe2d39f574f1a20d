"""Shared fixtures: the devices to run on (CPU always, CUDA when present, skipped otherwise)."""

from __future__ import annotations

import numpy as np
import pytest

import warp_skin as ws
from warp_skin import demo


def _cuda_available() -> bool:
    from warp_skin import _runtime

    wp = _runtime.init_warp()
    return wp.get_cuda_device_count() > 0


DEVICES = ["cpu", pytest.param("cuda:0", marks=pytest.mark.skipif(not _cuda_available(), reason="no CUDA device"))]


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(20261215)


@pytest.fixture
def arm_rig_files(tmp_path):
    mesh = tmp_path / "arm.obj"
    mesh.write_text(demo.arm_obj_text(rings=21, segments=8))
    rig = ws.Rig.load(__import__("helpers").ROOT / "examples" / "arm_rig.json")
    capture = ws.capture_regions(ws.load_mesh(mesh).points, rig, max_influences=2)
    ws.save_capture(capture, tmp_path / "cap.npz")
    rig.save(tmp_path / "rig.json")
    return tmp_path, rig, capture
