"""The threaded CPU path in fresh processes: every chunk in use, checked against the float64 reference.

A Warp kernel module loaded, or a launch's argument structs built, from two pool threads at once crashed
14-40% of fresh processes (issue 11). Each run here is a new process, so its kernels load anew (from Warp's
disk cache), the moment such a race strikes. A run loads eight kernel variants (K = 2..5, normalized or
not), each a chance for the race, and 30 runs make even a rare one certain to show: before the fix, this
test failed every time it was run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from reference import blended_3x3, lbs, lbs_vectorized, random_affine, random_capture_arrays, to_pcapt

import warp_skin as ws

ROOT = Path(__file__).resolve().parents[1]
RUNS = 30
THREADS = 8  # chunks a launch: 8 x 16384 points at least, so the mesh below fills every one
POINTS = 8 * 16384 + 1000
REGIONS = 16
VARIANTS = [(k, normalize) for k in (2, 3, 4, 5) for normalize in (True, False)]
VECTOR_VARIANTS = [(4, True), (4, False)]  # normals and directions: their kernel on the pool too

CHILD = f"""
import sys, numpy as np, warp_skin as ws
data = np.load(sys.argv[1])
results = []
for k, normalize in {VARIANTS}:
    capture = ws.Capture.from_attributes(pCapt=data["pCapt"][:, : 2 * k], pCaptPath=[str(p) for p in data["paths"]],
                                         pCaptData=data["pCaptData"])
    deformer = ws.Deformer(capture, data["points"], device="cpu", threads={THREADS})
    results.append(deformer.deform(data["poses"], normalize=normalize))
    if (k, normalize) in {VECTOR_VARIANTS}:
        for kind in ("normal", "vector"):
            results.append(deformer.deform_vectors(data["normals"], data["poses"], kind=kind, normalize=normalize))
        results.extend(deformer.deform_with_normals(data["poses"], data["normals"], normalize=normalize))
np.save(sys.argv[2], np.stack(results))
"""


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    rng = np.random.default_rng(11)
    indices, weights = random_capture_arrays(rng, POINTS, 6, REGIONS, pad_fraction=0.2)
    rest_world = np.stack([random_affine(rng) for _ in range(REGIONS)])
    rest_inverse = np.linalg.inv(rest_world)
    data = np.concatenate([rest_inverse.reshape(REGIONS, 16), np.ones((REGIONS, 4))], axis=1)
    points = rng.normal(size=(POINTS, 3)).astype(np.float32)
    normals = rng.normal(size=(POINTS, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    poses = np.stack([np.stack([random_affine(rng) for _ in range(REGIONS)]) for _ in range(2)])
    folder = tmp_path_factory.mktemp("threads")
    pcapt = to_pcapt(indices, weights)
    np.savez(
        folder / "case.npz",
        pCapt=pcapt,
        paths=np.array([f"b{i}/cregion 0" for i in range(REGIONS)]),
        pCaptData=data.reshape(-1),
        points=points,
        poses=poses,
        normals=normals,
    )
    expected = []
    for k, normalize in VARIANTS:
        expected.append(
            np.stack(
                [lbs_vectorized(points, indices[:, :k], weights[:, :k], rest_inverse, p, normalize) for p in poses]
            )
        )
        if (k, normalize) in VECTOR_VARIANTS:
            linear = [blended_3x3(indices[:, :k], weights[:, :k], rest_inverse, p, normalize) for p in poses]
            moved = np.stack([np.einsum("ni,nji->nj", normals, np.linalg.inv(a)) for a in linear])
            moved /= np.linalg.norm(moved, axis=2, keepdims=True)
            expected.append(moved)
            expected.append(np.stack([np.einsum("ni,nij->nj", normals, a) for a in linear]))
            expected.extend([expected[-3], moved])  # deform_with_normals: the points, then the normals
    expected = np.stack(expected)
    # Compile every variant here once, so the children only load them from Warp's disk cache.
    for k, _ in VARIANTS:
        capture = ws.Capture.from_attributes(
            pCapt=pcapt[:, : 2 * k], pCaptPath=[f"b{i}/cregion 0" for i in range(REGIONS)], pCaptData=data.reshape(-1)
        )
        for normalize in (True, False):
            deformer = ws.Deformer(capture, points, device="cpu", threads=1)
            deformer.deform(poses[0], normalize=normalize)
            if (k, normalize) in VECTOR_VARIANTS:
                deformer.deform_vectors(normals[:10], poses[0], kind="normal", vector_points=np.arange(10))
                deformer.deform_with_normals(poses[0], normals, normalize=normalize)
    return folder, expected


def run_child(folder: Path, run: int) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", CHILD, str(folder / "case.npz"), str(folder / f"out{run}.npy")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.slow
def test_fresh_processes_never_crash_and_match_the_reference(case):
    folder, expected = case
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda run: run_child(folder, run), range(RUNS)))
    failures = [(run, r.returncode, r.stderr.strip()[-300:]) for run, r in enumerate(results) if r.returncode != 0]
    assert not failures, f"{len(failures)} of {RUNS} fresh processes failed: {failures[:3]}"
    scale = max(1.0, float(np.abs(expected).max()))
    for run in range(RUNS):
        np.testing.assert_allclose(np.load(folder / f"out{run}.npy"), expected, rtol=0, atol=2e-5 * scale)


def test_vectorized_3x3_reference_equals_the_loop_reference(rng):
    from reference import blended_linear_3x3

    indices, weights = random_capture_arrays(rng, 200, 4, 7, unnormalized=True)
    rest_inverse = np.stack([np.linalg.inv(random_affine(rng)) for _ in range(7)])
    xforms = np.stack([random_affine(rng) for _ in range(7)])
    for normalize in (True, False):
        np.testing.assert_allclose(
            blended_3x3(indices, weights, rest_inverse, xforms, normalize),
            blended_linear_3x3(indices, weights, rest_inverse, xforms, normalize),
            atol=1e-10,
        )


def test_vectorized_reference_equals_the_loop_reference(rng):
    # The fast reference used above, checked against the per-point loop of tests/reference.py.
    indices, weights = random_capture_arrays(rng, 300, 4, 7, unnormalized=True)
    rest_inverse = np.stack([np.linalg.inv(random_affine(rng)) for _ in range(7)])
    xforms = np.stack([random_affine(rng) for _ in range(7)])
    points = rng.normal(size=(300, 3))
    for normalize in (True, False):
        np.testing.assert_allclose(
            lbs_vectorized(points, indices, weights, rest_inverse, xforms, normalize),
            lbs(points, indices, weights, rest_inverse, xforms, normalize=normalize),
            atol=1e-10,
        )
