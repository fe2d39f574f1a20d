"""Houdini files as Houdini writes them: the multi-chunk ``.sc`` container checked by its layout rules alone,
the three SideFX Labs samples (1, 2 and 5 chunks, ``n_v`` polygon runs, a point array attribute), array
attributes, the unpacked capture, primitives that are not polygons."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from helpers import SHARED_ASSETS, hand_written_geo, shared_asset

import warp_skin as ws
from warp_skin.io import houdini

SAMPLES = SHARED_ASSETS / "houdini"
MiB = 1 << 20


def sc_layout(data: bytes) -> dict:
    """The ``.sc`` container parsed with the layout rules of ``houdini-geometry.md`` alone (struct and the
    blosc1 header fields; no warp_skin code): every rule asserted, the chunks' fields returned."""
    assert data[:4] == b"scf1" and data[-4:] == b"1fcs"
    assert struct.unpack(">Q", data[4:12])[0] == 0, "bytes 4-11: the first chunk's offset, 0"
    chunk_size, last_size, table = struct.unpack(">QQQ", data[-28:-4])
    assert chunk_size == MiB and table % 8 == 0
    count = table // 8 - 1
    chunks_end = len(data) - 28 - 8 * (count - 1)
    offsets = [0, *struct.unpack(f">{count - 1}Q", data[chunks_end : len(data) - 28])]
    bounds = [12 + o for o in offsets] + [chunks_end]
    headers = []
    for i in range(count):
        start, stop = bounds[i], bounds[i + 1]
        version, version_lz, flags, typesize = data[start : start + 4]
        nbytes, blocksize, cbytes = struct.unpack("<III", data[start + 4 : start + 16])
        assert cbytes == stop - start, f"chunk {i}: its header's size fills the gap to the next offset"
        assert nbytes == (last_size if i == count - 1 else chunk_size)
        headers.append(dict(version=version, version_lz=version_lz, flags=flags, typesize=typesize,
                            nbytes=nbytes, blocksize=blocksize))  # fmt: skip
    return {"count": count, "offsets": offsets, "last_size": last_size, "headers": headers, "bounds": bounds}


def sc_payload(data: bytes, layout: dict) -> bytes:
    """The container's data: each chunk decompressed by blosc itself, in order."""
    import blosc

    bounds = layout["bounds"]
    return b"".join(blosc.decompress(data[bounds[i] : bounds[i + 1]]) for i in range(layout["count"]))


@pytest.mark.parametrize(
    "name, chunks, points, polygons",
    [("grid_capture", 1, 2508, 2407), ("splatter_2chunks", 2, 13883, 12854), ("rbd_strips_5chunks", 5, 29867, 12566)],
)
def test_houdinis_own_files_open(name, chunks, points, polygons):
    path = shared_asset(SAMPLES / f"{name}.bgeo.sc", "blosc", "houdini")
    data = path.read_bytes()
    layout = sc_layout(data)
    assert layout["count"] == chunks
    payload = sc_payload(data, layout)
    assert len(payload) == (chunks - 1) * MiB + layout["last_size"] and payload[:5] == b"\x7fNSJb"
    mesh = ws.load_mesh(path)
    geometry = mesh.houdini
    assert mesh.point_count == points and len(geometry.polygons()[1]) == polygons
    starts, counts = geometry.polygons()
    assert counts.sum() == geometry.vertex_count and np.array_equal(starts, np.cumsum(counts) - counts)
    assert len(mesh.faces) == int((counts - 2).sum())
    # Houdini wrote each file's bounding box and polygon count in its info block: an outside reference.
    info = geometry.tree.get("info")
    low, high = np.asarray(info["bounds"], dtype=np.float32).reshape(3, 2).T
    np.testing.assert_array_equal(mesh.points.min(axis=0), low)
    np.testing.assert_array_equal(mesh.points.max(axis=0), high)
    assert info["primcount_summary"].split()[0].replace(",", "") == str(polygons)


def test_n_v_polygon_runs_of_many_sizes():
    mesh = ws.load_mesh(shared_asset(SAMPLES / "rbd_strips_5chunks.bgeo.sc", "blosc", "houdini"))
    run = mesh.houdini.tree.get("primitives")[0][1]
    sizes = np.asarray(run.get("n_v"))
    assert run.get("r_v") is None and sizes.dtype == np.int8 and len(sizes) == 12566
    np.testing.assert_array_equal(mesh.houdini.polygons()[1], sizes)
    # Every triangle of a polygon's fan uses the polygon's first corner and two consecutive others.
    vertex_points = mesh.houdini.vertex_points()
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    np.testing.assert_array_equal(mesh.faces[: sizes[0] - 2, 0], vertex_points[first[0]])
    assert set(np.unique(mesh.faces)) <= set(vertex_points.tolist())


@pytest.mark.parametrize("point_count, chunks", [(1000, 1), (60000, 2), (300000, 7)])
def test_files_we_write_follow_houdinis_layout(tmp_path, rng, point_count, chunks):
    pytest.importorskip("blosc", reason="the houdini extra (blosc) is not installed")
    points = rng.normal(size=(point_count, 3))
    faces = rng.integers(0, point_count, size=(point_count, 3))
    mesh = ws.Mesh(points=points, faces=faces)
    ws.save_mesh(tmp_path / "x.bgeo.sc", mesh)
    ws.save_mesh(tmp_path / "x.bgeo", mesh)
    data = (tmp_path / "x.bgeo.sc").read_bytes()
    layout = sc_layout(data)
    assert layout["count"] == chunks
    # The chunks hold exactly the binary JSON the same mesh gives as .bgeo.
    assert sc_payload(data, layout) == (tmp_path / "x.bgeo").read_bytes()
    # Each chunk's blosc header is Houdini's: blosc1 v2, LZ4 with byte shuffle, typesize 4, one block.
    houdinis = sc_layout(shared_asset(SAMPLES / "splatter_2chunks.bgeo.sc", "blosc", "houdini").read_bytes())
    reference = {k: houdinis["headers"][0][k] for k in ("version", "version_lz", "flags", "typesize")}
    for header in layout["headers"]:
        assert {k: header[k] for k in reference} == reference
        assert header["blocksize"] == header["nbytes"]
    again = ws.load_mesh(tmp_path / "x.bgeo.sc")
    np.testing.assert_array_equal(again.points, points.astype(np.float32))
    np.testing.assert_array_equal(again.faces, faces)


def test_a_houdini_file_written_back_keeps_every_attribute(tmp_path):
    """The 2-chunk sample (a point ``arraydata`` attribute, vertex N and uv, groups) through a deform-like
    save in each format: everything but P comes back as Houdini wrote it."""
    mesh = ws.load_mesh(shared_asset(SAMPLES / "splatter_2chunks.bgeo.sc", "blosc", "houdini"))
    original = mesh.houdini
    neighbors = original.arrays("point", "neighbors")
    assert len(neighbors) == 13883 and sum(len(a) for a in neighbors) == 14607
    assert neighbors[0].dtype == np.int32 and neighbors[0].shape == (0, 1)
    moved = mesh.points + 1.0
    for suffix in ("bgeo.sc", "bgeo", "geo"):
        ws.save_mesh(tmp_path / f"s.{suffix}", mesh, moved)
        written = ws.load_mesh(tmp_path / f"s.{suffix}").houdini
        np.testing.assert_allclose(written.numeric("point", "P"), moved.astype(np.float32))
        for klass in ("point", "vertex", "primitive", "detail"):
            assert written.attribute_names(klass) == original.attribute_names(klass)
            for name in original.attribute_names(klass):
                kind = original.attribute(klass, name)[0].get("type")
                if kind == "arraydata":
                    for a, b in zip(written.arrays(klass, name), original.arrays(klass, name), strict=True):
                        np.testing.assert_array_equal(a, b)
                elif kind == "string":
                    assert written.string(klass, name) == original.string(klass, name)
                elif name not in ("P", "N"):
                    np.testing.assert_array_equal(written.numeric(klass, name), original.numeric(klass, name))
        assert written.tree.get("pointgroups") == original.tree.get("pointgroups")


def test_a_primitive_that_is_not_a_polygon_is_named_and_the_points_still_read(tmp_path):
    path, expected_points, indices, _ = hand_written_geo(tmp_path)
    tree = json.loads(path.read_text())
    primitives = tree[tree.index("primitives") + 1]
    primitives.append([["type", "Sphere"], ["vertex", 0, "transform", [1, 0, 0, 0, 1, 0, 0, 0, 1]]])
    path.write_text(json.dumps(tree))
    with pytest.raises(ws.FileFormatError, match=r"sphere.geo: primitives: unsupported primitive type 'Sphere'"):
        ws.load_mesh(path.rename(tmp_path / "sphere.geo"))
    capture = ws.load_capture(tmp_path / "sphere.geo")  # no faces needed
    np.testing.assert_array_equal(capture.indices, indices)
    assert houdini.read_geometry(tmp_path / "sphere.geo").primitive_kinds() == {"Poly": 2, "Sphere": 1}


# --- the unpacked capture -------------------------------------------------------------------------
def unpacked_by_hand(path, capture, points) -> None:
    """The Capture Attribute Unpack SOP's form, written here by hand from ``houdini-geometry.md`` (ASCII
    JSON, no warp_skin writer): point ``boneCapture_index`` (int32 arraydata: a point's regions) and
    ``boneCapture_data`` (fpreal32: their weights), detail ``boneCapture_pCaptPath`` (a string array) and
    ``boneCapture_pCaptData`` (fpreal32 arraydata, T = 20)."""
    used = capture.indices >= 0
    index_lists = [row[mask].tolist() for row, mask in zip(capture.indices, used, strict=True)]
    weight_lists = [row[mask].tolist() for row, mask in zip(capture.weights, used, strict=True)]
    region_data = np.concatenate([capture.rest_inverse.reshape(-1, 16), capture.region_shapes], axis=1)
    tree = [
        "fileversion", "18.5.506", "pointcount", len(points), "vertexcount", 0, "primitivecount", 0,
        "topology", ["pointref", ["indices", []]],
        "attributes", [
            "pointattributes", [
                [["scope", "public", "type", "numeric", "name", "P", "options", {}],
                 ["size", 3, "storage", "fpreal32", "values", {"size": 3, "storage": "fpreal32",
                                                               "tuples": points.tolist()}]],
                [["scope", "public", "type", "arraydata", "name", "boneCapture_index", "options", {}],
                 ["storage", "int32", "size", 1, "values", index_lists]],
                [["scope", "public", "type", "arraydata", "name", "boneCapture_data", "options", {}],
                 ["storage", "fpreal32", "size", 1, "values", weight_lists]],
            ],
            "globalattributes", [
                [["scope", "public", "type", "stringarray", "name", "boneCapture_pCaptPath", "options", {}],
                 ["storage", "int32", "size", 1, "strings", list(capture.paths),
                  "indices", [list(range(capture.region_count))]]],
                [["scope", "public", "type", "arraydata", "name", "boneCapture_pCaptData", "options", {}],
                 ["storage", "fpreal32", "size", 20, "values", [region_data.reshape(-1).tolist()]]],
                [["scope", "public", "type", "numeric", "name", "pCaptFrame", "options", {}],
                 ["size", 1, "storage", "fpreal32", "values", {"size": 1, "storage": "fpreal32", "tuples": [[10]]}]],
            ],
        ],
        "primitives", [],
    ]  # fmt: skip
    path.write_text(json.dumps(tree))


def assert_same_capture(a, b):
    used = a.indices >= 0
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(np.where(used, a.weights, 0), np.where(used, b.weights, 0))
    np.testing.assert_allclose(a.rest_inverse, b.rest_inverse, atol=1e-6)
    np.testing.assert_array_equal(a.region_shapes, b.region_shapes)
    assert a.paths == b.paths and a.frame == b.frame


@pytest.fixture(scope="module")
def grid():
    return ws.load_mesh(shared_asset(SAMPLES / "grid_capture.bgeo.sc", "blosc", "houdini"))


def test_the_unpacked_form_reads_as_the_packed_one(grid, tmp_path):
    unpacked_by_hand(tmp_path / "unpacked.geo", grid.capture, grid.points)
    geometry = houdini.read_geometry(tmp_path / "unpacked.geo")
    assert geometry.capture_form() == "unpacked"
    assert_same_capture(ws.load_capture(tmp_path / "unpacked.geo"), grid.capture)


@pytest.mark.parametrize("suffix", ["geo", "bgeo.sc"])
def test_the_unpacked_form_is_written_on_request(grid, tmp_path, suffix):
    ws.save_mesh(tmp_path / f"u.{suffix}", grid, capture_form="unpacked")
    written = houdini.read_geometry(tmp_path / f"u.{suffix}")
    assert written.attribute("point", "boneCapture") is None
    assert [written.attribute(k, n)[0].get("type") for k, n in [
        ("point", "boneCapture_index"), ("point", "boneCapture_data"),
        ("detail", "boneCapture_pCaptPath"), ("detail", "boneCapture_pCaptData"),
    ]] == ["arraydata", "arraydata", "stringarray", "arraydata"]  # fmt: skip
    # A point's arrays hold its used pairs only, in slot order.
    used = grid.capture.indices >= 0
    index = written.arrays("point", "boneCapture_index")
    assert [len(a) for a in index] == used.sum(axis=1).tolist()
    np.testing.assert_array_equal(index[7].ravel(), grid.capture.indices[7][used[7]])
    assert_same_capture(ws.load_capture(tmp_path / f"u.{suffix}"), grid.capture)
    # ... and back to boneCapture.
    ws.save_mesh(tmp_path / f"p.{suffix}", ws.load_mesh(tmp_path / f"u.{suffix}"), capture_form="packed")
    assert houdini.read_geometry(tmp_path / f"p.{suffix}").capture_form() == "packed"
    assert_same_capture(ws.load_capture(tmp_path / f"p.{suffix}"), grid.capture)
    if suffix == "geo":  # the ASCII text holds the layout of the reference, not only what our reader takes
        tree = json.loads((tmp_path / "u.geo").read_text())
        detail = tree[tree.index("attributes") + 1]
        detail = detail[detail.index("globalattributes") + 1]
        header, body = next(a for a in detail if "boneCapture_pCaptData" in a[0])
        assert body[:4] == ["storage", "fpreal32", "size", 20] and len(body[5]) == 1
        assert len(body[5][0]) == 20 * grid.capture.region_count


def test_an_unpacked_capture_missing_an_array_is_named(grid, tmp_path):
    unpacked_by_hand(tmp_path / "u.geo", grid.capture, grid.points)
    tree = json.loads((tmp_path / "u.geo").read_text())
    detail = tree[tree.index("attributes") + 1][3]
    detail[:] = [a for a in detail if "boneCapture_pCaptData" not in a[0]]
    (tmp_path / "u.geo").write_text(json.dumps(tree))
    with pytest.raises(ws.FileFormatError, match="u.geo: unpacked capture: no boneCapture_pCaptData"):
        ws.load_capture(tmp_path / "u.geo")


# --- array attributes of a KineFX capture, skeletons ------------------------------------------------
def with_kinefx_arrays(grid, path):
    """The sample with the detail arrays a KineFX capture carries: joint names, parents (a chain), and
    each joint's rest world matrix (the inverse of its pCaptData matrix)."""
    geometry = grid.houdini.copy()
    names = list(grid.capture.paths)
    geometry.set_string_arrays("detail", "capt_names", [names])
    geometry.set_arrays("detail", "capt_parents", [np.arange(-1, len(names) - 1)], storage="int32")
    rest_world = np.linalg.inv(grid.capture.rest_inverse)
    geometry.set_arrays("detail", "capt_xforms", [rest_world.reshape(-1)], storage="fpreal32", size=16)
    houdini.write_geometry(path, geometry)
    return names, rest_world


def test_capt_arrays_survive_a_deform_round_trip(grid, tmp_path):
    from helpers import run_cli

    names, rest_world = with_kinefx_arrays(grid, tmp_path / "skin.bgeo.sc")
    assert run_cli("skeleton", "skin.bgeo.sc", "-o", "rest.bgeo.sc", cwd=tmp_path).returncode == 0
    result = run_cli(
        "deform", "skin.bgeo.sc", "--pose", "rest.bgeo.sc", "-o", "out.geo", "--device", "cpu", cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    written = houdini.read_geometry(tmp_path / "out.geo")
    assert written.string_arrays("detail", "capt_names") == [names]
    np.testing.assert_array_equal(written.arrays("detail", "capt_parents")[0].ravel(), np.arange(-1, 99))
    np.testing.assert_array_equal(
        written.arrays("detail", "capt_xforms")[0], rest_world.reshape(-1, 16).astype(np.float32)
    )


def test_the_rest_skeleton_from_capt_arrays_has_the_hierarchy(grid, tmp_path):
    from helpers import run_cli

    names, rest_world = with_kinefx_arrays(grid, tmp_path / "skin.bgeo.sc")
    result = run_cli("skeleton", "skin.bgeo.sc", "-o", "rest.geo", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    # Read as plain JSON: one point a joint, a two-point polyline from each parent to its child.
    tree = json.loads((tmp_path / "rest.geo").read_text())
    assert tree[tree.index("pointcount") + 1] == 100 and tree[tree.index("vertexcount") + 1] == 198
    pairs = np.asarray(tree[tree.index("topology") + 1][1][1]).reshape(-1, 2)
    np.testing.assert_array_equal(pairs, np.stack([np.arange(99), np.arange(1, 100)], axis=1))
    header, run = tree[tree.index("primitives") + 1][0]
    assert header == ["type", "PolygonCurve_run"]
    assert run == ["startvertex", 0, "nprimitives", 99, "nvertices_rle", [2, 99]]
    skeleton = houdini.read_geometry(tmp_path / "rest.geo")
    assert skeleton.string("point", "name") == names
    np.testing.assert_allclose(skeleton.numeric("point", "P"), rest_world[:, 3, :3], atol=1e-6)
    np.testing.assert_allclose(
        skeleton.numeric("point", "transform").reshape(-1, 3, 3), rest_world[:, :3, :3], atol=1e-6
    )
    assert len(skeleton.triangles()) == 0  # polylines have no faces
    loaded = ws.load_skeleton(tmp_path / "rest.geo")
    np.testing.assert_array_equal(loaded.parents, np.arange(-1, 99))
    assert loaded.names == names


def test_a_skin_deformed_by_its_own_rest_skeleton_stays_at_rest(grid, tmp_path):
    from helpers import run_cli

    sample = SAMPLES / "grid_capture.bgeo.sc"
    assert run_cli("skeleton", sample, "-o", "rest.bgeo.sc", cwd=tmp_path).returncode == 0
    result = run_cli("deform", sample, "--pose", "rest.bgeo.sc", "-o", "out.bgeo.sc", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "out.bgeo.sc").points, grid.points, atol=1e-5)


def test_convert_exports_the_capture_of_a_houdini_skin(grid, tmp_path):
    from helpers import run_cli

    unpacked_by_hand(tmp_path / "unpacked.geo", grid.capture, grid.points)
    for source, target in [(SAMPLES / "grid_capture.bgeo.sc", "cap.json"), ("unpacked.geo", "cap.npz")]:
        result = run_cli("convert", source, "-o", target, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        assert_same_capture(ws.load_capture(tmp_path / target), grid.capture)


def test_rig_and_gltf_skeletons_are_their_poses(tmp_path):
    from helpers import ROBOT, ROOT, run_cli

    rig = ws.Rig.load(ROOT / "examples" / "arm_rig.json")
    result = run_cli(
        "skeleton", ROOT / "examples" / "arm_rig.json", "--frames", "1-3", "-o", "s.$F4.bgeo", cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    for frame in (1, 3):
        skeleton = houdini.read_geometry(tmp_path / f"s.{frame:04d}.bgeo")
        expected = rig.region_xforms(float(frame))
        assert skeleton.string("point", "name") == list(rig.region_paths)
        np.testing.assert_allclose(skeleton.numeric("point", "P"), expected[:, 3, :3], atol=1e-5)
        np.testing.assert_allclose(
            skeleton.numeric("point", "transform").reshape(-1, 3, 3), expected[:, :3, :3], atol=1e-6
        )
    asset_path = shared_asset(ROBOT, "pygltflib", "gltf")
    result = run_cli("skeleton", asset_path, "--animation", "Wave", "--frame", "5", "-o", "w.bgeo", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    asset = ws.load_gltf(asset_path)
    mesh = asset.meshes[0]
    skeleton = houdini.read_geometry(tmp_path / "w.bgeo")
    names = skeleton.string("point", "name")
    worlds = mesh.region_xforms("Wave", 4 / 24)
    rows = [names.index(name) for name in mesh.capture.paths]
    np.testing.assert_allclose(skeleton.numeric("point", "P")[rows], worlds[:, 3, :3], atol=1e-5)


# --- vector attributes follow the deformation -----------------------------------------------------
def test_typed_vectors_are_deformed_and_rotations_dropped(grid, tmp_path, rng):
    from helpers import run_cli
    from reference import blended_linear_3x3, lbs_vectorized, random_affine

    capture = grid.capture
    geometry = grid.houdini.copy()
    velocities = rng.normal(size=(grid.point_count, 3))
    geometry.set_numeric("point", "v", velocities)  # typed vector in the sample; its values are all 0
    geometry.set_numeric("point", "orient", rng.normal(size=(grid.point_count, 4)), type_info="quaternion")
    houdini.write_geometry(tmp_path / "skin.bgeo.sc", geometry)
    xforms = np.linalg.inv(capture.rest_inverse) @ np.stack([random_affine(rng, scale=(0.8, 1.2)) for _ in range(100)])
    xforms[:, :3, 3], xforms[:, 3, 3] = 0.0, 1.0
    skeleton = houdini.skeleton_geometry(capture.paths, xforms)
    houdini.write_geometry(tmp_path / "pose.bgeo", skeleton)
    result = run_cli(
        "deform", "skin.bgeo.sc", "--pose", "pose.bgeo", "-o", "out.bgeo.sc", "--device", "cpu", cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    assert "deformed point plast, point pprevious, point v, point vprevious" in result.stdout
    assert "dropped point orient" in result.stdout and result.stderr == ""
    written = houdini.read_geometry(tmp_path / "out.bgeo.sc")
    assert written.attribute("point", "orient") is None
    xforms32 = xforms.astype(np.float32)
    linear = blended_linear_3x3(capture.indices, capture.weights, capture.rest_inverse, xforms32)
    expected_v = np.einsum("ni,nij->nj", velocities.astype(np.float32), linear)
    np.testing.assert_allclose(written.numeric("point", "v"), expected_v, atol=2e-5 * np.abs(expected_v).max())
    # A position typed as a point moves as P would (the full blended transform, translation included).
    previous = grid.houdini.numeric("point", "pprevious")
    expected_p = lbs_vectorized(previous, capture.indices, capture.weights, capture.rest_inverse, xforms32)
    np.testing.assert_allclose(written.numeric("point", "pprevious"), expected_p, atol=2e-5 * np.abs(expected_p).max())
    np.testing.assert_array_equal(written.numeric("point", "mass"), grid.houdini.numeric("point", "mass"))


def test_deform_writes_velocities_of_a_skeleton_sequence(grid, tmp_path, rng):
    from helpers import run_cli
    from reference import lbs_vectorized, random_affine

    capture = grid.capture
    posed = {}
    for frame in (1, 2, 3):
        xforms = np.linalg.inv(capture.rest_inverse) @ np.stack(
            [random_affine(rng, scale=(0.9, 1.1)) for _ in range(100)]
        )
        xforms[:, :3, 3], xforms[:, 3, 3] = 0.0, 1.0
        houdini.write_geometry(tmp_path / f"skel.{frame:04d}.bgeo", houdini.skeleton_geometry(capture.paths, xforms))
        posed[frame] = lbs_vectorized(
            grid.points, capture.indices, capture.weights, capture.rest_inverse, xforms.astype(np.float32)
        )
    result = run_cli(
        "deform", SAMPLES / "grid_capture.bgeo.sc", "--pose", "skel.$F4.bgeo", "--frames", "1-3", "--velocities",
        "--fps", "12", "-o", "out/skin.$F4.bgeo.sc", "--device", "cpu", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    scale = np.abs(posed[1]).max()
    middle = ws.load_mesh(tmp_path / "out" / "skin.0002.bgeo.sc").houdini.numeric("point", "v")
    np.testing.assert_allclose(middle, (posed[3] - posed[1]) * 12 / 2, atol=1e-4 * scale * 12)
    first = ws.load_mesh(tmp_path / "out" / "skin.0001.bgeo.sc").houdini.numeric("point", "v")
    np.testing.assert_allclose(first, (posed[2] - posed[1]) * 12, atol=1e-4 * scale * 12)


def test_chunked_runs_deform_vectors_and_write_the_capture_form_as_one_process_does(tmp_path, rng):
    from helpers import ROOT, run_cli

    pytest.importorskip("blosc", reason="the houdini extra (blosc) is not installed")
    from warp_skin import demo

    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=11, segments=6))
    mesh = ws.load_mesh(tmp_path / "arm.obj")
    rig = ws.Rig.load(ROOT / "examples" / "arm_rig.json")
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    ws.save_mesh(tmp_path / "arm.bgeo.sc", mesh, capture=capture)
    geometry = houdini.read_geometry(tmp_path / "arm.bgeo.sc")
    geometry.set_numeric("point", "up", rng.normal(size=(mesh.point_count, 3)), type_info="vector")
    geometry.set_numeric("point", "orient", rng.normal(size=(mesh.point_count, 4)), type_info="quaternion")
    houdini.write_geometry(tmp_path / "arm.bgeo.sc", geometry)
    common = (
        "animate",
        "arm.bgeo.sc",
        "--rig",
        ROOT / "examples" / "arm_rig.json",
        "--frames",
        "1-5",
        "--device",
        "cpu",
    )
    one = run_cli(*common, "-o", "one/s.$F4.bgeo.sc", cwd=tmp_path)
    chunked = run_cli(
        *common, "-o", "chunked/s.$F4.bgeo.sc", "--chunk", "2", "--capture-form", "unpacked", cwd=tmp_path
    )
    for result in (one, chunked):
        assert result.returncode == 0, result.stderr
        assert "deformed point up; dropped point orient" in result.stdout and result.stderr == ""
    for frame in range(1, 6):
        a = houdini.read_geometry(tmp_path / "one" / f"s.{frame:04d}.bgeo.sc")
        b = houdini.read_geometry(tmp_path / "chunked" / f"s.{frame:04d}.bgeo.sc")
        assert a.capture_form() == "packed" and b.capture_form() == "unpacked"
        assert a.attribute("point", "orient") is None and b.attribute("point", "orient") is None
        np.testing.assert_array_equal(a.numeric("point", "up"), b.numeric("point", "up"))
        np.testing.assert_array_equal(a.numeric("point", "P"), b.numeric("point", "P"))
    assert not np.allclose(a.numeric("point", "up"), geometry.numeric("point", "up"))
