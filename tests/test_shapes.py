"""Blend shapes before skinning: against a float64 reference, UsdSkel's BlendShapeQuery, and a tape."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from helpers import assert_close, random_case, rigid_case
from reference import blended_linear_3x3, dqs, lbs_vectorized

import warp_skin as ws
from warp_skin import _runtime
from warp_skin.device import skinning


def dense_offsets(point_count, spec) -> np.ndarray:
    """A target's offsets as one delta a point (float64)."""
    offsets = np.zeros((point_count, 3))
    if spec.get("indices") is None:
        offsets[:] = spec["offsets"]
    else:
        offsets[np.asarray(spec["indices"])] = spec["offsets"]
    return offsets


def shaped_reference(points, shapes: dict, weights) -> np.ndarray:
    """float64: the points plus each shape's offsets at its weight, interpolated piecewise linearly
    between the rest (0), the in-betweens and the primary (1), the end segments extrapolated."""
    result = np.array(points, dtype=np.float64)
    for weight, spec in zip(weights, shapes.values(), strict=True):
        spec = spec if isinstance(spec, dict) else {"offsets": spec}
        knots = [(0.0, np.zeros_like(result)), (1.0, dense_offsets(len(result), spec))]
        knots += [(ib["weight"], dense_offsets(len(result), ib)) for ib in spec.get("inbetweens", [])]
        knots.sort(key=lambda knot: knot[0])  # the rest at 0 among them, wherever the in-betweens are
        segment = 0
        while segment + 2 < len(knots) and weight > knots[segment + 1][0]:
            segment += 1
        (w0, d0), (w1, d1) = knots[segment], knots[segment + 1]
        u = (weight - w0) / (w1 - w0)
        result += (1.0 - u) * d0 + u * d1
    return result


def random_shapes(rng, point_count, inbetweens=True) -> dict:
    """A dense shape, a sparse one, a sparse one with two in-betweens (sharing its points), and with
    in-betweens one with them past 1 and below 0 (as OpenUSD's own test scene has them)."""
    sparse = rng.choice(point_count, size=point_count // 3, replace=False)
    moved = rng.choice(point_count, size=point_count // 4, replace=False)
    shapes = {
        "dense": rng.normal(scale=0.3, size=(point_count, 3)),
        "sparse": {"indices": sparse, "offsets": rng.normal(scale=0.5, size=(len(sparse), 3))},
        "tiered": {"indices": moved, "offsets": rng.normal(size=(len(moved), 3))},
    }
    if inbetweens:
        shapes["tiered"]["inbetweens"] = [
            {"weight": 0.7, "indices": moved, "offsets": rng.normal(size=(len(moved), 3))},
            {"weight": 0.3, "indices": moved, "offsets": rng.normal(size=(len(moved), 3))},
        ]
        shapes["wide"] = {
            "offsets": rng.normal(scale=0.3, size=(point_count, 3)),
            "inbetweens": [
                {"weight": 1.5, "offsets": rng.normal(scale=0.3, size=(point_count, 3))},
                {"weight": -0.499, "offsets": rng.normal(scale=0.3, size=(point_count, 3))},
                {"weight": 0.5, "offsets": rng.normal(scale=0.3, size=(point_count, 3))},
            ],
        }
    return shapes


# Per row: dense, sparse, tiered, and the "wide" shape's weight (in each of its segments and past both ends).
SHAPE_WEIGHTS = np.array(
    [[0.0, 0.0, 0.0, -0.8], [0.4, 1.0, 0.5, -0.2], [1.3, -0.6, 0.2, 0.3], [-0.5, 0.25, 1.7, 1.2], [0.9, 0.1, -0.4, 2.0]]
)


@pytest.mark.parametrize("method", ["linear", "dual_quaternion"])
@pytest.mark.parametrize("storage", ["auto", "full"])
def test_shapes_then_skinning_match_the_reference(device, rng, method, storage):
    n = 900
    cap, points, xforms, indices, weights = rigid_case(rng, n, 4, 7)
    spec = random_shapes(rng, n)
    shapes = ws.BlendShapes.from_offsets(n, spec)
    deformer = ws.Deformer(cap, points, device=device, shapes=shapes, storage=storage)
    poses = np.stack([xforms] * len(SHAPE_WEIGHTS))
    out = deformer.deform(poses, shape_weights=SHAPE_WEIGHTS, method=method)
    skin = lbs_vectorized if method == "linear" else dqs
    for pose, shape_weights in enumerate(SHAPE_WEIGHTS):
        shaped = shaped_reference(points, spec, shape_weights)
        assert_close(out[pose], skin(shaped, indices, weights, cap.rest_inverse, xforms), rtol=2e-5)
    # One pose, by name (shapes left out weigh 0), equals the same row given in full.
    one = deformer.deform(
        xforms, shape_weights={"sparse": -0.6, "dense": 1.3, "tiered": 0.2, "wide": 0.3}, method=method
    )
    np.testing.assert_allclose(one, out[2], atol=1e-5)
    alone = deformer.deform(xforms, shape_weights={"dense": 1.3}, method=method)
    np.testing.assert_allclose(alone, deformer.deform(xforms, shape_weights=[1.3, 0, 0, 0], method=method), atol=1e-6)


def test_shapes_on_many_threads_and_chunks(rng):
    n = 70_000  # several CPU chunks
    cap, points, xforms, indices, weights = random_case(rng, n, 4, 9)
    spec = random_shapes(rng, n, inbetweens=False)
    deformer = ws.Deformer(cap, points, device="cpu", threads=4, shapes=ws.BlendShapes.from_offsets(n, spec))
    out = deformer.deform(np.stack([xforms, xforms]), shape_weights=SHAPE_WEIGHTS[1:3, :3])
    for pose in range(2):
        shaped = shaped_reference(points, spec, SHAPE_WEIGHTS[1 + pose, :3])
        assert_close(out[pose], lbs_vectorized(shaped, indices, weights, cap.rest_inverse, xforms))


def usdskel_shaped(points, spec: dict, weights) -> np.ndarray:
    """UsdSkel.BlendShapeQuery's deformed points for the same shapes (in-betweens share the shape's
    points, as UsdSkel requires)."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Mesh")
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    targets = binding.CreateBlendShapeTargetsRel()
    for name, shape in spec.items():
        shape = shape if isinstance(shape, dict) else {"offsets": shape}
        prim = UsdSkel.BlendShape.Define(stage, f"/Root/Mesh/{name}")
        prim.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(shape["offsets"], np.float32)))
        if shape.get("indices") is not None:
            prim.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(shape["indices"], np.int32)))
        for j, inbetween in enumerate(shape.get("inbetweens", [])):
            created = prim.CreateInbetween(f"ib{j}")
            created.SetWeight(inbetween["weight"])
            created.SetOffsets(Vt.Vec3fArray.FromNumpy(np.asarray(inbetween["offsets"], np.float32)))
        targets.AddTarget(prim.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray(list(spec)))
    query = UsdSkel.BlendShapeQuery(binding)
    sub_weights, shape_indices, sub_indices = query.ComputeSubShapeWeights(Vt.FloatArray(list(map(float, weights))))
    result = Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32))
    assert query.ComputeDeformedPoints(
        sub_weights,
        shape_indices,
        sub_indices,
        query.ComputeBlendShapePointIndices(),
        query.ComputeSubShapePointOffsets(),
        result,
    )
    return np.array(result)


def test_shapes_match_usdskel_blend_shape_query(device, rng):
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    n = 300
    cap, points, *_ = random_case(rng, n, 2, 3)
    spec = random_shapes(rng, n)
    deformer = ws.Deformer(cap, points, device=device, shapes=ws.BlendShapes.from_offsets(n, spec))
    rest_pose = np.linalg.inv(cap.rest_inverse)  # every region at rest: the shapes alone move points
    for shape_weights in SHAPE_WEIGHTS:
        ours = deformer.deform(rest_pose, shape_weights=shape_weights)
        np.testing.assert_allclose(ours, usdskel_shaped(points, spec, shape_weights), atol=2e-5)


def test_normal_offsets_are_added_and_renormalized(device, rng):
    n = 200
    cap, points, xforms, indices, weights = random_case(rng, n, 3, 5)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normal_offsets = rng.normal(scale=0.4, size=(n, 3))
    spec = {"bulge": {"offsets": rng.normal(size=(n, 3)), "normal_offsets": normal_offsets}}
    deformer = ws.Deformer(cap, points, device=device, shapes=ws.BlendShapes.from_offsets(n, spec))
    out = deformer.deform_vectors(normals, xforms, shape_weights=[0.6])
    morphed = normals + 0.6 * normal_offsets
    morphed /= np.linalg.norm(morphed, axis=1, keepdims=True)
    linear = blended_linear_3x3(indices, weights, cap.rest_inverse, xforms)  # the float64 reference
    expected = np.einsum("ni,nij->nj", morphed, np.linalg.inv(linear).transpose(0, 2, 1))
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(out, expected, atol=1e-4)
    assert np.abs(out - deformer.deform_vectors(normals, xforms)).max() > 1e-2


def test_gradients_reach_the_shape_weights():
    wp = _runtime.init_warp()
    rng = np.random.default_rng(4)
    n = 120
    cap, points, xforms, *_ = random_case(rng, n, 3, 4)
    spec = random_shapes(rng, n)
    deformer = ws.Deformer(cap, points, device="cpu", shapes=ws.BlendShapes.from_offsets(n, spec), requires_grad=True)
    target = rng.normal(size=(n, 3)).astype(np.float32)
    targets = wp.array(target, dtype=wp.vec3)
    xforms_wp = wp.array(xforms.astype(np.float32), dtype=wp.mat44)
    start = np.array([[0.4, 0.6, 0.45, 1.2]], dtype=np.float32)  # inside segments: the loss is smooth there

    def loss_at(values, tape=None):
        shape_weights = wp.array(values, dtype=wp.float32, requires_grad=tape is not None)
        loss = wp.zeros(1, dtype=wp.float32, requires_grad=True)
        with tape or contextlib.nullcontext():
            out = deformer.deform(xforms_wp, shape_weights=shape_weights)
            skinning.squared_distance(out, targets, loss)
        return loss, shape_weights

    tape = wp.Tape()
    loss, shape_weights = loss_at(start, tape)
    tape.backward(loss)
    gradient = shape_weights.grad.numpy()[0]
    eps = 1e-2
    for s in range(4):
        up, down = start.copy(), start.copy()
        up[0, s] += eps
        down[0, s] -= eps
        numeric = (loss_at(up)[0].numpy()[0] - loss_at(down)[0].numpy()[0]) / (2 * eps)
        assert abs(gradient[s] - numeric) <= 1e-2 * max(1.0, abs(numeric)), (s, gradient[s], numeric)
    assert np.abs(gradient).min() > 1e-3


def test_shape_files_round_trip(tmp_path, rng):
    n = 50
    spec = random_shapes(rng, n)
    spec["sparse"]["normal_offsets"] = rng.normal(size=(len(spec["sparse"]["indices"]), 3))
    shapes = ws.BlendShapes.from_offsets(n, spec)
    cap, points, xforms, indices, weights = random_case(rng, n, 2, 3)
    shaped = shaped_reference(points, spec, SHAPE_WEIGHTS[2])
    expected = lbs_vectorized(shaped, indices, weights, cap.rest_inverse, xforms)
    for suffix in ("json", "npz"):
        path = ws.save_shapes(tmp_path / f"shapes.{suffix}", shapes)
        loaded = ws.load_shapes(path, point_count=n)
        assert loaded.names == ["dense", "sparse", "tiered", "wide"] and loaded.has_normal_offsets
        got = ws.Deformer(cap, points, shapes=loaded).deform(xforms, shape_weights=SHAPE_WEIGHTS[2])
        assert_close(got, expected)


def test_bad_shapes_are_one_clear_error(tmp_path, rng):
    n = 10
    cap, points, xforms, *_ = random_case(rng, n, 2, 3)
    with pytest.raises(ws.ShapeError, match=r"shape 'a'.offsets: 9 offsets for 10 points"):
        ws.BlendShapes.from_offsets(n, {"a": np.zeros((9, 3))})
    with pytest.raises(ws.ShapeError, match=r"shape 'a'.offsets: contains NaN"):
        ws.BlendShapes.from_offsets(n, {"a": np.full((10, 3), np.nan)})
    with pytest.raises(ws.ShapeError, match=r"shape 'a'.indices: point 12 is past the mesh's 10 points"):
        ws.BlendShapes.from_offsets(n, {"a": {"indices": [1, 12], "offsets": np.zeros((2, 3))}})
    for weight in (0.0, 1.0):
        with pytest.raises(ws.ShapeError, match=rf"inbetweens\[0\].weight: {weight:g} is where the rest shape"):
            ws.BlendShapes.from_offsets(
                n,
                {"a": {"offsets": np.zeros((10, 3)), "inbetweens": [{"weight": weight, "offsets": np.zeros((10, 3))}]}},
            )
    shapes = ws.BlendShapes.from_offsets(n, {"smile": np.zeros((n, 3))})
    deformer = ws.Deformer(cap, points, shapes=shapes)
    with pytest.raises(ws.ShapeError, match="no blend shape 'frown' \\(shapes: smile\\)"):
        deformer.deform(xforms, shape_weights={"frown": 1.0})
    with pytest.raises(ws.ShapeError, match="shape_weights: contains NaN"):
        deformer.deform(xforms, shape_weights=[np.nan])
    with pytest.raises(ws.ShapeError, match="expected 1 weights a pose"):
        deformer.deform(xforms, shape_weights=[0.1, 0.2])
    with pytest.raises(ws.ShapeError, match="blend shapes for 11 points, but the capture has 10"):
        ws.Deformer(cap, points, shapes=ws.BlendShapes.from_offsets(11, {"a": np.zeros((11, 3))}))
    with pytest.raises(ws.UsageError, match="the deformer has no blend shapes"):
        ws.Deformer(cap, points).deform(xforms, shape_weights=[1.0])
    path = ws.save_shapes(tmp_path / "s.json", shapes)
    with pytest.raises(ws.ShapeError, match="s.json: shapes for 10 points, but the mesh has 12"):
        ws.load_shapes(path, point_count=12)
    (tmp_path / "broken.json").write_text('{"point_count": 10, "shapes": [{"name": "a", "offsets": [[0, 0, "x"]]}]}')
    with pytest.raises(ws.ShapeError, match="broken.json: shape 'a'.offsets: expected numbers"):
        ws.load_shapes(tmp_path / "broken.json")


@pytest.mark.parametrize("target_suffix", ["ply", "bgeo.sc"])
def test_cli_shapes_from_target_meshes_and_files(tmp_path, rng, target_suffix):
    if target_suffix == "bgeo.sc":
        pytest.importorskip("blosc", reason="blosc is not installed (the houdini extra)")
    from helpers import assert_one_line_error, run_cli

    from warp_skin import demo

    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=9, segments=6))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    ws.save_capture(capture, tmp_path / "cap.json")
    xforms = demo.arm_region_xforms(50.0)
    ws.save_pose(tmp_path / "pose.json", dict(zip(capture.paths, xforms, strict=True)))
    offsets = rng.normal(scale=0.05, size=(mesh.point_count, 3))
    ws.save_mesh(tmp_path / f"bulge.{target_suffix}", mesh, mesh.points + offsets)  # a whole target mesh
    base = ["deform", "arm.obj", "--capture", "cap.json", "--pose", "pose.json", "--device", "cpu"]
    result = run_cli(*base, "--shape-target", f"bulge=bulge.{target_suffix}", "--shape-weights", "bulge=0.6",
                     "-o", "out.ply", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    shaped = mesh.points + 0.6 * offsets
    expected = lbs_vectorized(shaped, capture.indices, capture.weights, capture.rest_inverse, xforms)
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "out.ply").points, expected, atol=1e-5)
    # The same shapes from a shapes file.
    ws.save_shapes(tmp_path / "shapes.npz", ws.BlendShapes.from_offsets(mesh.point_count, {"bulge": offsets}))
    again = run_cli(*base, "--shapes", "shapes.npz", "--shape-weights", "bulge=0.6", "-o", "again.ply", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "again.ply").points, expected, atol=1e-5)
    unknown = run_cli(*base, "--shapes", "shapes.npz", "--shape-weights", "smile=1", "-o", "x.ply", cwd=tmp_path)
    assert_one_line_error(unknown, "no blend shape 'smile' (shapes: bulge)")
    short = ws.Mesh(points=mesh.points[:-1], faces=np.zeros((0, 3), dtype=np.int64))
    ws.save_mesh(tmp_path / "short.ply", short)
    wrong = run_cli(*base, "--shape-target", "s=short.ply", "-o", "x.ply", cwd=tmp_path)
    assert_one_line_error(wrong, f"short.ply has {mesh.point_count - 1} points, but the mesh has {mesh.point_count}")
    assert not (tmp_path / "x.ply").exists()


def test_cli_shapes_in_chunked_runs(arm_rig_files):  # noqa: F811
    from helpers import run_cli

    folder, rig, capture = arm_rig_files
    points = ws.load_mesh(folder / "arm.obj").points
    offsets = np.random.default_rng(2).normal(scale=0.05, size=(len(points), 3))
    ws.save_shapes(folder / "shapes.json", ws.BlendShapes.from_offsets(len(points), {"bulge": offsets}))
    base = ["animate", "arm.obj", "--capture", "cap.npz", "--rig", "rig.json", "--frames", "1-4", "--device", "cpu",
            "--shapes", "shapes.json", "--shape-weights", "bulge=0.8"]  # fmt: skip
    for extra, pattern in (([], "one.$F.ply"), (["--chunk", "2"], "chunk.$F.ply")):
        result = run_cli(*base, *extra, "-o", pattern, cwd=folder)
        assert result.returncode == 0, result.stderr
    for frame in (1, 4):
        expected = lbs_vectorized(
            points + 0.8 * offsets, capture.indices, capture.weights, capture.rest_inverse, rig.region_xforms(frame)
        )
        for name in ("one", "chunk"):
            np.testing.assert_allclose(ws.load_mesh(folder / f"{name}.{frame}.ply").points, expected, atol=1e-5)


def test_transformed_shapes_move_with_the_points(rng):
    # (p + sum of weighted offsets) . L, from the float64 reference, equals the shapes moved by L added
    # to p . L: what a USD prim's geomBindTransform needs.
    n = 120
    points = rng.normal(size=(n, 3))
    spec = random_shapes(rng, n)
    linear = rng.normal(size=(3, 3)) + 2.0 * np.eye(3)
    moved = ws.BlendShapes.from_offsets(n, spec).transformed(linear)
    cap = ws.Capture(indices=np.zeros((n, 1), np.int32), weights=np.ones((n, 1)), paths=["a/cregion 0"],
                     rest_inverse=np.eye(4)[None], region_shapes=np.ones((1, 4)))  # fmt: skip
    deformer = ws.Deformer(cap, points @ linear, shapes=moved, device="cpu")
    for shape_weights in SHAPE_WEIGHTS:
        expected = shaped_reference(points, spec, shape_weights) @ linear
        np.testing.assert_allclose(deformer.deform(np.eye(4)[None], shape_weights=shape_weights), expected, atol=1e-4)
