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
from warp_skin import houdini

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
