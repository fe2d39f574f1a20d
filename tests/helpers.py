"""Helpers the tests share (imported as a top-level module: pyproject's pytest ``pythonpath``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from reference import random_affine, random_capture_arrays, to_pcapt

import warp_skin as ws

ROOT = Path(__file__).resolve().parents[1]
SHARED_ASSETS = ROOT.parent / "shared" / "assets"  # ../shared beside the repository
ROBOT = SHARED_ASSETS / "RobotExpressive.glb"


def random_case(rng, n, k, r, unnormalized=False, pad_fraction=0.3):
    indices, weights = random_capture_arrays(rng, n, k, r, pad_fraction=pad_fraction, unnormalized=unnormalized)
    rest_world = np.stack([random_affine(rng) for _ in range(r)])
    data = np.concatenate([np.linalg.inv(rest_world).reshape(r, 16), np.ones((r, 4))], axis=1).reshape(-1)
    cap = ws.Capture.from_attributes(
        pCapt=to_pcapt(indices, weights), pCaptPath=[f"b{i}/cregion 0" for i in range(r)], pCaptData=data
    )
    points = rng.normal(scale=2.0, size=(n, 3))
    xforms = np.stack([random_affine(rng) for _ in range(r)])
    return cap, points, xforms, indices, weights


def assert_close(actual, expected, rtol=1e-5):
    # Relative to the points' magnitude: float32 kernels, float64 reference.
    scale = max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * scale)


def shared_asset(path: Path, module: str, extra: str) -> Path:
    """A file of the shared test assets, or skip the test (naming what is missing): the asset, or ``module``."""
    import pytest

    pytest.importorskip(module, reason=f"{module} is not installed (the {extra} extra)")
    if not path.is_file():
        pytest.skip(f"{path} is not here (the shared test assets beside the checkout)")
    return path


def run_cli(*args, cwd, timeout=300):
    """``warp-skin ARGS`` in a subprocess, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "warp_skin.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_one_line_error(result, match):
    """The CLI's error contract: exit 2, one line ``warp-skin: error: ...`` naming ``match``, no traceback."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("warp-skin: error: ") and match in lines[0], lines[0]
    assert "Traceback" not in result.stderr and "Warp" not in result.stderr
