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


# --- the weight tools' CPU chunks ------------------------------------------------------------------
WEIGHT_RUNS = 8
GRID = 364  # 364 x 364 = 132,496 points: every one of 8 chunks of at least 16,384 points
MIRROR_HALF = 8 * 16384 + 500  # target-side points: the nearest-point queries fill 8 chunks too

WEIGHT_CHILD = """
import sys, numpy as np, warp_skin as ws
from warp_skin.device import weights as wt
data = np.load(sys.argv[1])
def capture(prefix, count):
    return ws.Capture(indices=data[prefix + "indices"], weights=data[prefix + "weights"],
                      paths=[str(p) for p in data["paths"]], rest_inverse=np.tile(np.eye(4), (8, 1, 1)),
                      region_shapes=np.ones((8, 4)))
smoothed = wt.smooth(capture("grid_", 0), data["faces"], iterations=6, step=0.5, max_influences=8, device="cpu",
                     threads=8)
mirrored = wt.mirror(capture("mirror_", 0), data["mirror_points"], axis="x", device="cpu", threads=8)
moved = wt.transfer(data["grid_points"], data["faces"], capture("xfer_", 0), data["lifted"], data["faces"],
                    max_distance=0.02, max_influences=8, device="cpu")  # chunks on the default pool
np.savez(sys.argv[2], smoothed=wt.dense_weights(smoothed), indices=mirrored.indices, weights=mirrored.weights,
         moved=wt.dense_weights(moved))
"""


def grid_faces(side: int) -> np.ndarray:
    corner = (np.arange(side - 1)[:, None] * side + np.arange(side - 1)[None, :]).reshape(-1)
    return np.concatenate([np.stack([corner, corner + 1, corner + side], 1),
                           np.stack([corner + 1, corner + side + 1, corner + side], 1)])  # fmt: skip


@pytest.mark.slow
def test_weight_tools_in_fresh_processes_use_every_chunk_and_match_the_reference(tmp_path):
    """smooth and mirror on 8 CPU threads and transfer on the default pool, every chunk in use, in fresh
    processes: the smoothed weights equal a float64 Laplacian of the same steps, the mirrored ones the
    nearest mirrored point's (k-d tree), the transferred ones the source's where a point lies on the
    source and the mean of their neighbours' where it was lifted away (inpainted)."""
    spatial = pytest.importorskip("scipy.spatial", reason="scipy is not installed (the weights extra)")
    rng = np.random.default_rng(5)
    n = GRID * GRID
    faces = grid_faces(GRID)
    grid_indices, grid_weights = random_capture_arrays(rng, n, 3, 8, pad_fraction=0.2)
    right = rng.uniform(-1, 1, size=(MIRROR_HALF, 3))
    right[:, 0] = np.abs(right[:, 0]) + 0.01
    points = np.concatenate([right, right * [-1.0, 1.0, 1.0] + rng.normal(scale=1e-4, size=right.shape)])
    mirror_indices, mirror_weights = random_capture_arrays(rng, len(points), 2, 8, pad_fraction=0.0)
    paths = np.array([f"{side}_b{i}/cregion 0" for side in ("L", "R") for i in range(4)])
    u, v = np.meshgrid(np.linspace(0, 1, GRID), np.linspace(0, 1, GRID), indexing="ij")
    grid_points = np.stack([v.ravel(), np.zeros(n), u.ravel()], axis=1)  # point i * GRID + j at (v_j, 0, u_i)
    bump = np.hypot(grid_points[:, 0] - 0.5, grid_points[:, 2] - 0.5) < 0.2
    lifted = grid_points + np.where(bump, 0.1, 0.0)[:, None] * [0.0, 1.0, 0.0]
    xfer_indices, xfer_weights = random_capture_arrays(rng, n, 3, 8, pad_fraction=0.0)  # every row sums to 1
    np.savez(tmp_path / "case.npz", grid_indices=grid_indices.astype(np.int32), grid_weights=grid_weights,
             faces=faces, mirror_indices=mirror_indices.astype(np.int32), mirror_weights=mirror_weights,
             mirror_points=points, paths=paths, grid_points=grid_points, lifted=lifted,
             xfer_indices=xfer_indices.astype(np.int32), xfer_weights=xfer_weights)  # fmt: skip
    # float64 references
    dense = np.zeros((n, 8))
    np.add.at(dense, (np.repeat(np.arange(n), 3)[grid_indices.reshape(-1) >= 0], grid_indices[grid_indices >= 0]),
              grid_weights[grid_indices >= 0])  # fmt: skip
    sums = dense.sum(axis=1, keepdims=True)
    dense /= np.where(sums > 0, sums, 1.0)
    source_dense = np.zeros((n, 8))
    np.add.at(source_dense, (np.repeat(np.arange(n), 3), xfer_indices.reshape(-1)), xfer_weights.reshape(-1))
    source_dense /= source_dense.sum(axis=1, keepdims=True)
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    both = np.concatenate([edges, edges[:, ::-1]])
    counts = np.bincount(both[:, 0], minlength=n)

    def neighbour_means(rows):
        total = np.zeros_like(rows)
        np.add.at(total, both[:, 0], rows[both[:, 1]])
        return total / np.maximum(counts, 1)[:, None]

    for _ in range(6):
        total = np.zeros_like(dense)
        np.add.at(total, both[:, 0], dense[both[:, 1]])
        dense = np.where(counts[:, None] > 0, 0.5 * dense + 0.5 * total / np.maximum(counts, 1)[:, None], dense)
    sums = dense.sum(axis=1, keepdims=True)  # the result's K = R pairs, renormalized (unweighted points add 0)
    dense /= np.where(sums > 0, sums, 1.0)
    sources, targets = np.arange(MIRROR_HALF), np.arange(MIRROR_HALF, len(points))
    _, nearest = spatial.cKDTree(points[sources]).query(points[targets] * [-1.0, 1.0, 1.0])
    partner = np.array([4, 5, 6, 7, 0, 1, 2, 3])
    expected_indices = mirror_indices.copy()
    expected_indices[targets] = partner[mirror_indices[sources[nearest]]]
    expected_weights = mirror_weights.astype(np.float32)
    expected_weights[targets] = expected_weights[sources[nearest]]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-c", WEIGHT_CHILD, str(tmp_path / "case.npz")]
    warm = subprocess.run([*command, str(tmp_path / "warm.npz")], capture_output=True, text=True, env=env, timeout=300)
    assert warm.returncode == 0, warm.stderr[-2000:]  # compiles the kernels once; the runs below load them

    def run(number):
        out = str(tmp_path / f"w{number}.npz")
        return subprocess.run([*command, out], capture_output=True, text=True, env=env, timeout=300)

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(run, range(WEIGHT_RUNS)))
    failures = [(run, r.returncode, r.stderr.strip()[-300:]) for run, r in enumerate(results) if r.returncode != 0]
    assert not failures, f"{len(failures)} of {WEIGHT_RUNS} fresh processes failed: {failures[:3]}"
    for run in range(WEIGHT_RUNS):
        out = np.load(tmp_path / f"w{run}.npz")
        np.testing.assert_allclose(out["smoothed"], dense, atol=2e-5)
        np.testing.assert_array_equal(out["indices"], expected_indices)
        np.testing.assert_array_equal(out["weights"], expected_weights)
        moved = out["moved"].astype(np.float64)
        on_source = np.abs(moved - source_dense).max(axis=1) < 1e-5
        harmonic = np.abs(moved - neighbour_means(moved)).max(axis=1) < 1e-5
        assert harmonic[bump].all() and (on_source | harmonic).all()
        assert on_source[~bump].mean() > 0.95, on_source[~bump].mean()
