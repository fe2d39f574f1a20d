"""Shared fixtures: the devices to run on (CPU always, CUDA when present, skipped otherwise)."""

from __future__ import annotations

import numpy as np
import pytest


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
