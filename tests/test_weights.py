"""Weight tools against float64 numpy references written here: limit, prune and mirror exactly; smooth by
its own iteration, convexity and lower roughness; transfer exact at coinciding points, convex everywhere,
harmonic where inpainted. CPU and CUDA."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT, assert_one_line_error, run_cli

import warp_skin as ws
from warp_skin import demo
from warp_skin.device import weights as wt


def random_capture(rng, points, regions, k, paths=None):
    n = len(points)
    indices = np.stack([rng.choice(regions, size=k, replace=False) for _ in range(n)]).astype(np.int32)
    weights = rng.random((n, k)).astype(np.float32) + 0.01
    drop = rng.random((n, k)) < 0.2
    drop[:, 0] = False
    indices[drop], weights[drop] = -1, -1.0
    order = np.argsort(drop, axis=1, kind="stable")  # unused slots last
    indices, weights = np.take_along_axis(indices, order, 1), np.take_along_axis(weights, order, 1)
    return ws.Capture(
        indices=indices, weights=weights, paths=paths or [f"bone{r}/cregion 0" for r in range(regions)],
        rest_inverse=np.tile(np.eye(4), (regions, 1, 1)), region_shapes=np.ones((regions, 4)),
    )  # fmt: skip


def reference_dense(capture) -> np.ndarray:
    dense = np.zeros((capture.point_count, capture.region_count))
    for i in range(capture.point_count):
        for r, w in zip(capture.indices[i], capture.weights[i], strict=True):
            if r >= 0:
                dense[i, r] += w
    sums = dense.sum(axis=1, keepdims=True)
    return dense / np.where(sums > 0, sums, 1)


def reference_pairs(dense_row, k):
    """The k heaviest (region, weight) of one row, heaviest first (ties: lower region), renormalized."""
    order = sorted((-w, r) for r, w in enumerate(dense_row) if w > 0)[:k]
    total = sum(-w for w, _ in order)
    return [(r, -w / total) for w, r in order]


def assert_pairs(capture, expected_rows):
    for i, expected in enumerate(expected_rows):
        used = capture.indices[i] >= 0
        got = sorted(zip(capture.indices[i][used].tolist(), capture.weights[i][used].tolist(), strict=True))
        assert [r for r, _ in got] == sorted(r for r, _ in expected), i
        np.testing.assert_allclose([w for _, w in got], [w for _, w in sorted(expected)], atol=1e-6)


def edges_of(faces):
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def reference_roughness(dense, faces) -> float:
    e = edges_of(faces)
    return float(((dense[e[:, 0]] - dense[e[:, 1]]) ** 2).sum())


@pytest.fixture(scope="module")
def arm():
    rig = ws.Rig.load(ROOT / "examples" / "arm_rig.json")
    text = demo.arm_obj_text(rings=21, segments=8)
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp())
    (folder / "arm.obj").write_text(text)
    mesh = ws.load_mesh(folder / "arm.obj")
    return mesh, rig


def test_limit_prune_normalize_match_the_reference(rng):
    points = rng.normal(size=(300, 3))
    capture = random_capture(rng, points, regions=12, k=6)
    dense = reference_dense(capture)
    assert_pairs(wt.limit(capture, 3), [reference_pairs(row, 3) for row in dense])
    assert wt.limit(capture, 3).max_influences == 3 and wt.limit(capture, 50).max_influences == 6
    normalized = wt.normalize(capture)
    np.testing.assert_allclose(normalized.weight_sums(), 1.0, atol=1e-6)
    assert_pairs(normalized, [reference_pairs(row, 6) for row in dense])
    pruned = wt.prune(capture, 0.2)
    expected = []
    for row in dense:
        kept = [(r, w) for r, w in enumerate(row) if w >= 0.2] or [max(enumerate(row), key=lambda p: (p[1], -p[0]))]
        total = sum(w for _, w in kept)
        expected.append([(r, w / total) for r, w in kept])
    assert_pairs(pruned, expected)
    with pytest.raises(ws.UsageError, match="threshold: 1.5"):
        wt.prune(capture, 1.5)
    with pytest.raises(ws.UsageError, match="max_influences: 0"):
        wt.limit(capture, 0)


def test_smooth_is_its_iteration_convex_and_smoother(arm, rng, device):
    mesh, _ = arm
    capture = random_capture(rng, mesh.points, regions=5, k=3)
    iterations, step = 7, 0.4
    smoothed = wt.smooth(capture, mesh.faces, iterations=iterations, step=step, max_influences=5, device=device)
    # float64 reference of the same iteration, every region kept (K = R: nothing is cut).
    dense = reference_dense(capture)
    neighbours = [set() for _ in range(mesh.point_count)]
    for a, b in edges_of(mesh.faces):
        neighbours[a].add(b)
        neighbours[b].add(a)
    for _ in range(iterations):
        dense = np.stack([
            (1 - step) * dense[i] + step * dense[sorted(neighbours[i])].mean(axis=0) if neighbours[i] else dense[i]
            for i in range(mesh.point_count)
        ])  # fmt: skip
    np.testing.assert_allclose(wt.dense_weights(smoothed), dense, atol=2e-5)
    assert (smoothed.weights[smoothed.indices >= 0] >= 0).all()
    np.testing.assert_allclose(smoothed.weight_sums(), 1.0, atol=1e-5)
    before = reference_roughness(reference_dense(capture), mesh.faces)
    assert reference_roughness(wt.dense_weights(smoothed).astype(float), mesh.faces) < 0.5 * before
    assert abs(wt.roughness(capture, mesh.faces) - before) < 1e-6 * before


def test_smooth_holds_the_points_outside_the_group(arm, rng, device):
    mesh, _ = arm
    capture = random_capture(rng, mesh.points, regions=5, k=3)
    group = np.arange(0, mesh.point_count, 2)
    smoothed = wt.smooth(capture, mesh.faces, iterations=5, group=group, device=device)
    held = np.setdiff1d(np.arange(mesh.point_count), group)
    np.testing.assert_allclose(wt.dense_weights(smoothed)[held], reference_dense(capture)[held], atol=1e-6)
    assert not np.allclose(wt.dense_weights(smoothed)[group], reference_dense(capture)[group], atol=1e-3)


@pytest.mark.parametrize("threads", [1, None])
def test_smooth_keeps_each_points_k_heaviest_of_the_reference(arm, rng, device, threads):
    # K below the regions: the smoothed rows (float64 reference) cut to their K heaviest, renormalized.
    mesh, _ = arm
    capture = random_capture(rng, mesh.points, regions=9, k=4)
    smoothed = wt.smooth(capture, mesh.faces, iterations=3, step=0.6, max_influences=2, device=device, threads=threads)
    dense = reference_dense(capture)
    neighbours = [set() for _ in range(mesh.point_count)]
    for a, b in edges_of(mesh.faces):
        neighbours[a].add(b)
        neighbours[b].add(a)
    for _ in range(3):
        dense = np.stack([0.4 * dense[i] + 0.6 * dense[sorted(neighbours[i])].mean(axis=0) for i in range(len(dense))])
    assert smoothed.max_influences == 2
    order = np.argsort(-smoothed.weights, axis=1, kind="stable")
    assert (np.take_along_axis(smoothed.weights, order, 1) == smoothed.weights).all()  # heaviest first
    assert_pairs(smoothed, [reference_pairs(row, 2) for row in dense])


def symmetric_points(rng, half: int):
    right = rng.normal(size=(half, 3))
    right[:, 0] = np.abs(right[:, 0]) + 0.05
    left = right * np.array([-1.0, 1.0, 1.0]) + rng.normal(scale=1e-3, size=right.shape)  # nearly symmetric
    plane = rng.normal(size=(8, 3))
    plane[:, 0] = 0.0
    return np.concatenate([right, left, plane])


def test_mirror_takes_the_nearest_mirrored_point_with_names_swapped(rng, device):
    half = 400
    points = symmetric_points(rng, half)
    paths = ["L_arm/cregion 0", "R_arm/cregion 0", "spine/cregion 0", "hand.L/cregion 0", "hand.R/cregion 0"]
    capture = random_capture(rng, points, regions=5, k=3, paths=paths)
    mirrored = wt.mirror(capture, points, axis="x", device=device)
    partner = {0: 1, 1: 0, 2: 2, 3: 4, 4: 3}
    sources = np.nonzero(points[:, 0] > 1e-4)[0]
    for i in range(len(points)):
        if abs(points[i, 0]) < 1e-4 or points[i, 0] > 0:  # on the plane or the source side: unchanged
            np.testing.assert_array_equal(mirrored.indices[i], capture.indices[i])
            continue
        image = points[i] * np.array([-1.0, 1.0, 1.0])
        distances = np.linalg.norm(points[sources] - image, axis=1)
        nearest = sources[np.argmin(distances)]
        expected = [partner[r] if r >= 0 else -1 for r in capture.indices[nearest]]
        np.testing.assert_array_equal(mirrored.indices[i], expected)
        np.testing.assert_array_equal(mirrored.weights[i], capture.weights[nearest])
    with pytest.raises(ws.CaptureError, match="region 'L_leg/cregion 0' has no mirrored partner"):
        wt.mirror(random_capture(rng, points, 2, 1, paths=["L_leg/cregion 0", "spine"]), points, device=device)


@pytest.mark.parametrize("max_cells", [None, 8])
def test_mirror_finds_sources_past_the_first_search_radius(rng, device, monkeypatch, max_cells):
    """Targets whose images are far from every source (no symmetry, one point far out) are found by the
    widened searches, each the nearest source by a brute-force float64 search; also with the hash grid cut
    to 8 cells (every cell's slot shared by many)."""
    if max_cells is not None:
        monkeypatch.setattr(wt, "MAX_GRID_CELLS", max_cells)
    right = rng.normal(size=(300, 3))
    right[:, 0] = np.abs(right[:, 0]) + 0.05
    left = rng.normal(size=(300, 3))
    left[:, 0] = -np.abs(left[:, 0]) - 0.05
    far = np.array([[-40.0, 3.0, -2.0]])
    points = np.concatenate([right, left, far])
    capture = random_capture(rng, points, regions=4, k=2, paths=[f"L_{i}/cregion 0" for i in range(2)]
                             + [f"R_{i}/cregion 0" for i in range(2)])  # fmt: skip
    mirrored = wt.mirror(capture, points, axis="x", device=device)
    targets = np.arange(300, len(points))
    images = points[targets] * [-1.0, 1.0, 1.0]
    nearest = np.argmin(np.linalg.norm(right[None, :, :] - images[:, None, :], axis=2), axis=1)
    partner = np.array([2, 3, 0, 1, -1])  # an unused slot's -1 indexes the last
    np.testing.assert_array_equal(mirrored.indices[targets], partner[capture.indices[nearest]])
    np.testing.assert_array_equal(mirrored.weights[targets], capture.weights[nearest])
    np.testing.assert_array_equal(mirrored.indices[:300], capture.indices[:300])


@pytest.mark.parametrize("extent", [(2.0, 0.0, 2.0), (1.0, 2.0, 0.5), (100.0, 1e-3, 1e-3)])
def test_mirror_grid_spans_the_points_within_its_cells(extent):
    """The nearest search's hash grid: a slot a cell across the points' extent while that fits, else cut to
    no more than MAX_GRID_CELLS, and not far below it."""
    radius = 0.004
    cells = wt._grid_cells(np.array(extent), radius)
    assert np.prod(cells, dtype=np.int64) <= wt.MAX_GRID_CELLS
    spanned = [int(np.ceil(span / radius)) + 1 for span in extent]
    if np.prod(spanned, dtype=np.int64) <= wt.MAX_GRID_CELLS:
        assert list(cells) == spanned
    else:
        assert np.prod(cells, dtype=np.int64) > wt.MAX_GRID_CELLS / 3


def test_transfer_is_exact_at_coinciding_points_and_harmonic_elsewhere(arm, device):
    mesh, rig = arm
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    # The source itself: every point matches at its own vertex.
    same = wt.transfer(mesh.points, mesh.faces, capture, mesh.points, mesh.faces, device=device)
    np.testing.assert_allclose(wt.dense_weights(same), reference_dense(capture), atol=1e-5)
    # A target partly far from the source: the far points are inpainted.
    target = mesh.points.copy()
    far = target[:, 1] > np.percentile(target[:, 1], 70)
    target[far] += np.array([0.0, 0.0, 3.0])  # pushed away, beyond the default 5% distance
    moved = wt.transfer(mesh.points, mesh.faces, capture, target, mesh.faces, max_influences=2, device=device)
    dense = wt.dense_weights(moved).astype(np.float64)
    assert (moved.weights[moved.indices >= 0] >= 0).all()
    np.testing.assert_allclose(moved.weight_sums(), 1.0, atol=1e-5)
    np.testing.assert_allclose(dense[~far], reference_dense(capture)[~far], atol=1e-5)
    # Harmonic: an inpainted point's weights are the mean of its neighbours' (2 regions: nothing is cut).
    neighbours = [set() for _ in range(mesh.point_count)]
    for a, b in edges_of(mesh.faces):
        neighbours[a].add(b)
        neighbours[b].add(a)
    for i in np.nonzero(far)[0]:
        np.testing.assert_allclose(dense[i], dense[sorted(neighbours[i])].mean(axis=0), atol=1e-4)


def test_transfers_point_normals_are_the_area_weighted_normals(rng, device):
    """The device's point normals against numpy's float64 ones (``mush.surface_normals``), a point on no
    face included."""
    from warp_skin import _runtime
    from warp_skin.device.mush import surface_normals

    wp = _runtime.init_warp()
    points = rng.normal(size=(300, 3))
    faces = np.stack([rng.choice(299, size=3, replace=False) for _ in range(500)])  # point 299 on no face
    got = wt._point_normals(wp.array(points.astype(np.float32), dtype=wp.vec3, device=device), faces, device).numpy()
    np.testing.assert_allclose(got, surface_normals(points, faces), atol=2e-5)
    np.testing.assert_array_equal(got[299], [0.0, 0.0, 1.0])


@pytest.mark.parametrize("solver", ["cg", "direct"])
def test_the_inpainting_is_the_harmonic_extension_by_either_solver(rng, device, solver):
    """Both solvers of the transfer's inpainting (Warp's conjugate gradients on the device, scipy's LU)
    against the harmonic property itself: each unknown point's weights are its neighbours' mean."""
    pytest.importorskip("scipy", reason="scipy is not installed (the weights extra)")
    from warp_skin import _runtime

    side = 60
    u, v = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    matched = np.hypot(u - 30, v - 30).ravel() > 12  # a disc of about 450 unknown points
    dense = rng.random((side * side, 6))
    dense /= dense.sum(axis=1, keepdims=True)
    dense[~matched] = 0.0
    wp = _runtime.init_warp()
    rows = wp.array(dense.astype(np.float32), dtype=wp.float32, device=device)
    with wt._RowKernels(_runtime.resolve_device(device), side * side) as kernels:
        wt._inpaint(rows, matched, faces, kernels, solver=solver)
    result = rows.numpy().astype(np.float64)
    np.testing.assert_array_equal(result[matched], dense[matched].astype(np.float32))
    neighbours = [set() for _ in range(side * side)]
    for x, y in edges_of(faces):
        neighbours[x].add(y)
        neighbours[y].add(x)
    for i in np.nonzero(~matched)[0]:
        np.testing.assert_allclose(result[i], result[sorted(neighbours[i])].mean(axis=0), rtol=0, atol=1e-6)
    np.testing.assert_allclose(result.sum(axis=1), 1.0, atol=1e-6)


def test_a_target_island_with_no_match_takes_its_closest_source_points(arm, device):
    mesh, rig = arm
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    island = mesh.points + np.array([10.0, 0.0, 0.0])  # far away, so no point is accepted
    points = np.concatenate([mesh.points, island])
    faces = np.concatenate([mesh.faces, mesh.faces + mesh.point_count])
    result = wt.transfer(mesh.points, mesh.faces, capture, points, faces, device=device)
    assert result.point_count == 2 * mesh.point_count
    assert (result.indices[:, 0] >= 0).all()  # every target point ends captured
    np.testing.assert_allclose(result.weight_sums(), 1.0, atol=1e-5)


def test_the_command_line_tools(arm, tmp_path):
    mesh, rig = arm
    ws.save_mesh(tmp_path / "arm.obj", mesh)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    ws.save_capture(capture, tmp_path / "cap.json")
    ws.save_mesh(tmp_path / "arm.bgeo.sc", mesh, capture=capture)
    bent = mesh.points * np.array([1.02, 0.98, 1.0])
    ws.save_mesh(tmp_path / "garment.ply", mesh, bent)
    runs = [
        (("limit", "cap.json", "--max-influences", "1", "-o", "out/l.json"), lambda c: c.max_influences == 1),
        (("prune", "arm.bgeo.sc", "--threshold", "0.4", "-o", "out/p.npz"), lambda c: c.point_count == 168),
        (("smooth", "arm.bgeo.sc", "--iterations", "4", "-o", "out/s.bgeo.sc", "--device", "cpu"),
         lambda c: wt.roughness(c, mesh.faces) < wt.roughness(capture, mesh.faces)),
        (("transfer", "arm.obj", "--capture", "cap.json", "--to", "garment.ply", "-o", "out/t.bgeo.sc",
          "--device", "cpu"), lambda c: np.allclose(c.weight_sums(), 1, atol=1e-5)),
    ]  # fmt: skip
    for arguments, check in runs:
        result = run_cli("weights", *arguments, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        assert check(ws.load_capture(tmp_path / arguments[arguments.index("-o") + 1]))
    # The transfer's Houdini output is the target mesh, with its new capture.
    written = ws.load_mesh(tmp_path / "out" / "t.bgeo.sc")
    np.testing.assert_allclose(written.points, bent, atol=1e-6)
    np.testing.assert_allclose(wt.dense_weights(written.capture), reference_dense(capture), atol=1e-4)
    paths = ["L_arm/cregion 0", "spine/cregion 0"]
    lonely = ws.Capture(indices=capture.indices, weights=capture.weights, paths=paths,
                        rest_inverse=capture.rest_inverse, region_shapes=capture.region_shapes)  # fmt: skip
    ws.save_capture(lonely, tmp_path / "lonely.json")
    result = run_cli("weights", "mirror", "arm.obj", "--capture", "lonely.json", "-o", "m.json", cwd=tmp_path)
    assert_one_line_error(result, "region 'L_arm/cregion 0' has no mirrored partner (no 'R_arm/cregion 0'")
    assert not (tmp_path / "m.json").exists()
