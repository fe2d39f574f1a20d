"""Delta Mush: against a float64 reference, volume kept on the elbow and candy-wrapper cases, the rest
pose reproduced, islands and boundaries."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_one_line_error, elbow_capture, posed, run_cli, tube
from reference import delta_mush, lbs_vectorized

import warp_skin as ws


def ring_area(points, ring, segments=12) -> float:
    """The area of ring ``ring``'s polygon, in its best-fit plane."""
    loop = points[ring * segments : (ring + 1) * segments]
    centred = loop - loop.mean(axis=0)
    _, _, vt = np.linalg.svd(centred)
    u, v = centred @ vt[0], centred @ vt[1]
    return 0.5 * abs(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)))


@pytest.mark.parametrize("iterations, step", [(0, 0.5), (3, 0.5), (10, 0.8)])
def test_delta_mush_matches_the_reference(device, rng, iterations, step):
    points, faces = tube(rings=9, segments=6)
    capture, rest_world = elbow_capture(points)
    xforms = posed(rest_world, "z", 70.0) @ np.diag([1.0, 1.2, 0.9, 1.0])
    pinned = np.zeros(len(points), dtype=bool)
    pinned[rng.choice(len(points), 5, replace=False)] = True
    deformer = ws.Deformer(capture, points, device=device, faces=faces)
    out = deformer.deform_delta_mush(xforms, iterations=iterations, step=step, pinned=pinned)
    skinned = lbs_vectorized(points, capture.indices, capture.weights, capture.rest_inverse, xforms)
    np.testing.assert_allclose(out, delta_mush(points, skinned, faces, iterations, step, pinned), atol=1e-4)
    np.testing.assert_allclose(out[pinned], skinned[pinned], atol=1e-5)


@pytest.mark.parametrize("route", ["default", "kernels"])
@pytest.mark.parametrize("case", ["tube", "hostile", "no edge"])
def test_edge_lists_on_the_device_match_a_set_of_edges(device, rng, case, route):
    """The CSR edge lists (the device's default: kernels on CUDA, numpy on the CPU; and the kernels on
    every device) against the edges collected into sets: ascending, each once, none to itself; points on
    no edge have none."""
    from warp_skin import _runtime
    from warp_skin.device.mush import device_neighbours, sorted_neighbours

    points, faces = tube(rings=30, segments=40)
    count = len(points) + 3  # three points on no face
    if case == "hostile":  # repeated and reversed faces, degenerate ones, a fan of 500 faces on point 0
        fan = np.stack([np.zeros(500, np.int64), rng.integers(1, count, 500), rng.integers(1, count, 500)], -1)
        faces = np.concatenate([faces, faces[:50], faces[:50, ::-1], [[5, 5, 7], [9, 9, 9]], fan])
    elif case == "no edge":
        faces = np.array([[4, 4, 4], [2, 2, 2]])
    sets = [set() for _ in range(count)]
    for face in faces:
        for a, b in ((face[0], face[1]), (face[1], face[2]), (face[2], face[0])):
            if a != b:
                sets[a].add(int(b))
                sets[b].add(int(a))
    made = device_neighbours if route == "default" else sorted_neighbours
    starts, neighbours = (a.numpy() for a in made(faces, count, _runtime.resolve_device(device)))
    assert starts.dtype == neighbours.dtype == np.int32
    assert starts.tolist() == np.concatenate([[0], np.cumsum([len(s) for s in sets])]).tolist()
    assert neighbours.tolist() == [b for s in sets for b in sorted(s)]


def hostile_faces(rng, count: int, size: int) -> np.ndarray:
    """``size`` random triangles over ``count`` points, with repeats, reversals, degenerate ones and a fan
    on point 0."""
    faces = rng.integers(0, count, (size, 3))
    fan = np.stack(
        [np.zeros(size // 10, np.int64), rng.integers(1, count, size // 10), rng.integers(1, count, size // 10)], -1
    )
    return np.concatenate([faces, faces[:50], faces[:50, ::-1], [[5, 5, 7], [9, 9, 9]], fan])


def edge_sets(faces: np.ndarray, count: int) -> tuple[list, list]:
    """The CSR arrays of the edges collected into Python sets (the reference)."""
    sets = [set() for _ in range(count)]
    for a, b, c in faces.tolist():
        for u, v in ((a, b), (b, c), (c, a)):
            if u != v:
                sets[u].add(v)
                sets[v].add(u)
    return np.concatenate([[0], np.cumsum([len(s) for s in sets])]).tolist(), [b for s in sets for b in sorted(s)]


@pytest.mark.parametrize("threads, keys_a_range", [(1, 1000), (2, 1 << 17), (3, 1 << 17), (7, 1 << 17), (2, 8)])
def test_edge_lists_in_ranges_match_a_set_of_edges(rng, monkeypatch, threads, keys_a_range):
    """The edge lists made in point ranges (a range a thread, or more: 16 on one thread, 255 at most) against
    the sets: every range, the last one short, three points on no face past the last range's corners."""
    from warp_skin.device import mush

    count = 1003
    faces = hostile_faces(rng, count - 3, 2000)
    monkeypatch.setattr(mush, "PARALLEL_EDGE_FACES", 1)
    monkeypatch.setattr(mush, "KEYS_A_RANGE", keys_a_range)
    starts, neighbours = mush.mesh_neighbours(faces, count, threads=threads)
    assert starts.dtype == neighbours.dtype == np.int32
    assert (starts.tolist(), neighbours.tolist()) == edge_sets(faces, count)


def test_edge_lists_in_ranges_at_size_match_a_set_of_edges(rng):
    """Above PARALLEL_EDGE_FACES triangles on 4 threads, 200k points in random order."""
    from warp_skin.device import mush

    count = 200_000
    faces = hostile_faces(rng, count, mush.PARALLEL_EDGE_FACES + 1000)
    starts, neighbours = mush.mesh_neighbours(faces, count, threads=4)
    expected_starts, expected = edge_sets(faces, count)
    assert starts.tolist() == expected_starts
    assert neighbours.tolist() == expected


@pytest.mark.parametrize("threads", [0, -1, 2.5, True])
def test_edge_lists_refuse_threads_that_are_not_a_count(threads):
    from warp_skin.device.mush import mesh_neighbours

    with pytest.raises(ValueError, match=r"threads: .* \(a whole number, at least 1\)"):
        mesh_neighbours(np.array([[0, 1, 2]]), 3, threads=threads)


def test_edge_lists_refuse_a_corner_past_the_points(device):
    from warp_skin import _runtime
    from warp_skin.device.mush import device_neighbours, sorted_neighbours

    for made in (device_neighbours, sorted_neighbours):
        with pytest.raises(ValueError, match="faces: a corner is past the mesh's 4 points"):
            made(np.array([[0, 1, 4]]), 4, _runtime.resolve_device(device))


@pytest.mark.parametrize("axis, degrees", [("z", 90.0), ("x", 150.0), ("x", 180.0)])  # elbow; candy wrappers
def test_delta_mush_keeps_volume_where_linear_blending_loses_it(axis, degrees):
    points, faces = tube()
    capture, rest_world = elbow_capture(points)
    deformer = ws.Deformer(capture, points, device="cpu", faces=faces)
    xforms = posed(rest_world, axis, degrees)
    elbow_ring = 12  # at x = 1, weights 0.5 / 0.5
    rest_area = ring_area(points, elbow_ring)
    lbs = deformer.deform(xforms)
    # 40 steps spread the smoothing over the blend (about 7 rings); kept area here, elbow / 150 / 180 degrees:
    # LBS 0.71 / 0.07 / 0.0, Delta Mush with 10 steps 0.82 / 0.15 / 0.26, 40 steps 0.95 / 0.83 / 0.92.
    mush = deformer.deform_delta_mush(xforms, iterations=40, step=0.5)
    lbs_kept, mush_kept = ring_area(lbs, elbow_ring) / rest_area, ring_area(mush, elbow_ring) / rest_area
    assert lbs_kept < 0.8  # linear blending collapses the cross-section
    assert abs(1.0 - mush_kept) < 0.5 * abs(1.0 - lbs_kept), (lbs_kept, mush_kept)


def test_rest_pose_islands_and_boundaries():
    first, first_faces = tube(rings=11, segments=8)
    second, second_faces = tube(rings=6, segments=5, offset=(0.0, 3.0, 0.0))
    points = np.concatenate([first, second])
    faces = np.concatenate([first_faces, second_faces + len(first)])
    loose = np.array([[5.0, 5.0, 5.0]])  # a point on no face
    points = np.concatenate([points, loose])
    capture, rest_world = elbow_capture(points)
    weights = capture.to_attributes()
    pairs = np.asarray(weights["pCapt"]).copy()
    pairs[len(first) :] = [0, 1.0, 1, 0.0]  # the second island and the loose point: only the upper region
    capture = ws.Capture.from_attributes(**{**weights, "pCapt": pairs})
    deformer = ws.Deformer(capture, points, device="cpu", faces=faces)
    rest = deformer.deform_delta_mush(rest_world, iterations=15)
    np.testing.assert_allclose(rest, points, atol=1e-5)  # the rest pose comes back
    bent = deformer.deform_delta_mush(posed(rest_world, "z", 80.0), iterations=15)
    assert np.all(np.isfinite(bent))
    # The upper region does not move: the second island and the loose point stay exactly where they were,
    # whatever the first island does.
    np.testing.assert_allclose(bent[len(first) :], points[len(first) :], atol=1e-5)


def test_delta_mush_errors(rng):
    points, faces = tube(rings=4, segments=4)
    capture, rest_world = elbow_capture(points)
    with pytest.raises(ws.UsageError, match="needs the mesh's faces"):
        ws.Deformer(capture, points).deform(rest_world, method="delta_mush")
    deformer = ws.Deformer(capture, points, faces=faces)
    with pytest.raises(ws.UsageError, match="iterations: -1"):
        deformer.deform_delta_mush(rest_world, iterations=-1)
    with pytest.raises(ws.UsageError, match="step: 1.5"):
        deformer.deform_delta_mush(rest_world, step=1.5)
    with pytest.raises(ws.UsageError, match="moves points, not vectors"):
        deformer.deform_vectors(np.zeros((len(points), 3)), rest_world, method="delta_mush")


def test_cli_delta_mush(tmp_path):
    points, faces = tube(rings=9, segments=6)
    capture, rest_world = elbow_capture(points)
    mesh = ws.Mesh(points=points, faces=faces)
    ws.save_mesh(tmp_path / "tube.ply", mesh)
    ws.save_capture(capture, tmp_path / "cap.json")
    xforms = posed(rest_world, "z", 60.0)
    ws.save_pose(tmp_path / "pose.json", dict(zip(capture.paths, xforms, strict=True)))
    base = ["deform", "tube.ply", "--capture", "cap.json", "--pose", "pose.json", "--device", "cpu"]
    result = run_cli(*base, "--method", "delta_mush", "--smooth-iterations", "6", "--smooth-step", "0.4",
                     "-o", "out.ply", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    skinned = lbs_vectorized(points, capture.indices, capture.weights, capture.rest_inverse, xforms)
    expected = delta_mush(points, skinned, faces, 6, 0.4)
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "out.ply").points, expected, atol=1e-4)
    bad = run_cli(*base, "--method", "delta_mush", "--smooth-step", "0", "-o", "bad.ply", cwd=tmp_path)
    assert_one_line_error(bad, "--smooth-step: 0")
    assert not (tmp_path / "bad.ply").exists()


CHILD = """
import sys, numpy as np, warp_skin as ws
sys.path.insert(0, sys.argv[2])
from helpers import elbow_capture, posed, tube
points, faces = tube(rings=700, segments=100, length=2.0)  # 70,000 points: 4 chunks of 16,384 or more
capture, rest_world = elbow_capture(points)
poses = np.stack([posed(rest_world, "z", 70.0), posed(rest_world, "x", 120.0)])
threaded = ws.Deformer(capture, points, device="cpu", threads=4, faces=faces)
one = ws.Deformer(capture, points, device="cpu", threads=1, faces=faces)
a = threaded.deform_delta_mush(poses, iterations=6)
b = one.deform_delta_mush(poses, iterations=6)
np.save(sys.argv[1], np.stack([a, b]))
"""


@pytest.mark.slow
def test_threaded_smoothing_in_fresh_processes(tmp_path):
    # Each step's chunks on four pool threads, in fresh processes (where a loading race would show):
    # the same result as one thread, whose path the reference test above checks.
    import subprocess
    import sys
    from pathlib import Path

    tests = str(Path(__file__).resolve().parent)
    for run in range(5):
        out = tmp_path / f"r{run}.npy"
        result = subprocess.run(
            [sys.executable, "-c", CHILD, str(out), tests], capture_output=True, text=True, timeout=300
        )
        assert result.returncode == 0, result.stderr
        threaded, single = np.load(out)
        assert np.all(np.isfinite(threaded))
        np.testing.assert_array_equal(threaded, single)
