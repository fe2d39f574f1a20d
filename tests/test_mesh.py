"""Meshes: the file's points kept (count and order), faces, UVs and normals written back."""

from __future__ import annotations

import numpy as np
import pytest

import warp_skin as ws
from warp_skin import demo


@pytest.fixture
def arm_obj(tmp_path):
    path = tmp_path / "arm.obj"
    path.write_text(demo.arm_obj_text(rings=5, segments=6))
    return path


def test_obj_points_are_its_v_lines_despite_uv_seams(arm_obj):
    v_lines = [line for line in arm_obj.read_text().splitlines() if line.startswith("v ")]
    vt_lines = [line for line in arm_obj.read_text().splitlines() if line.startswith("vt ")]
    assert len(vt_lines) > len(v_lines)  # a UV seam: more UVs than points
    mesh = ws.load_mesh(arm_obj)
    assert mesh.point_count == len(v_lines) == 30
    np.testing.assert_array_equal(mesh.points, [[float(x) for x in line.split()[1:]] for line in v_lines])
    assert mesh.faces.shape == (2 * 4 * 6, 3)  # quads fan-triangulated
    assert mesh.normals.shape == (30, 3) and np.array_equal(mesh.normal_points, np.arange(30))


def test_obj_save_keeps_every_non_point_line(arm_obj, tmp_path):
    mesh = ws.load_mesh(arm_obj)
    moved = mesh.points + [1.0, 2.0, 3.0]
    out = tmp_path / "moved.obj"
    ws.save_mesh(out, mesh, moved)
    original, written = arm_obj.read_text().splitlines(), out.read_text().splitlines()
    assert len(original) == len(written)
    for before, after in zip(original, written, strict=True):
        if before.startswith("v "):
            assert after.startswith("v ")
        else:
            assert before == after  # faces with their v/vt/vn triplets, UVs, normals, names
    np.testing.assert_allclose(ws.load_mesh(out).points, moved, rtol=1e-8)


@pytest.mark.parametrize("records", [False, True])
def test_a_read_obj_is_written_back_line_for_line_with_new_records(tmp_path, monkeypatch, records):
    """Kept lines verbatim (comments, groups, UVs, faces, any UTF-8), v and vn records in place with the
    new numbers as %.9g, a v record's tail (colours) kept: against the file's own lines rewritten here."""
    rng = np.random.default_rng(3)
    lines = ["# a comment: ünïcode", "mtllib a.mtl", "o thing"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in rng.normal(size=(5, 3))]
    lines += ["vt 0.5 0.5", "vn 0 0 1", "vn 0 1 0", "g côté", "usemtl red"]
    lines += ["v 1 2 3 0.25 0.5 0.75", "v 4 5 6", "v 7 8 9 1 0 0"]  # colours after two of them
    lines += ["vn 1 0 0", "f 1/1/1 2/1/2 3/1/3", "f 4//1 5//2 6//3 7//1", "s off", "f 7 8 6"]
    source = tmp_path / "in.obj"
    source.write_text("\n".join(lines) + "\n", encoding="utf-8")
    mesh = ws.load_mesh(source)
    points, normals = rng.normal(size=(8, 3)), rng.normal(size=(3, 3))
    obj_records = None
    if records:  # the compiled formatters, forced on for a small mesh
        from warp_skin.io import mesh as mesh_io
        from warp_skin.pipeline.obj_text import prepare

        obj_records = prepare()
        monkeypatch.setattr(mesh_io, "FAST_RECORDS_FROM", 1)
    for frame in range(2):  # the template is made once, then reused
        moved = points + frame
        ws.save_mesh(tmp_path / "out.obj", mesh, moved, normals=normals, obj_records=obj_records)
        expected, v, vn = [], iter(moved), iter(normals)
        for line in lines:
            fields = line.split()
            if fields[0] == "v":
                x, y, z = next(v)
                expected.append(" ".join([f"v {x:.9g} {y:.9g} {z:.9g}", *fields[4:]]))
            elif fields[0] == "vn":
                x, y, z = next(vn)
                expected.append(f"vn {x:.9g} {y:.9g} {z:.9g}")
            else:
                expected.append(line)
        assert (tmp_path / "out.obj").read_bytes() == ("\n".join(expected) + "\n").encode("utf-8")


def test_ply_round_trip_keeps_order_normals_and_attributes(arm_obj, tmp_path):
    mesh = ws.load_mesh(arm_obj)
    rng = np.random.default_rng(1)
    points = rng.normal(size=mesh.points.shape)
    normals = rng.normal(size=mesh.points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = tmp_path / "arm.ply"
    blend = np.linspace(0, 1, 30)
    ws.save_mesh(out, mesh, points, normals=normals, point_attributes={"dqblend": blend})
    back = ws.load_mesh(out)
    np.testing.assert_allclose(back.points, points, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_allclose(back.normals, normals, atol=1e-6)
    np.testing.assert_allclose(back.point_attributes["dqblend"], blend, atol=1e-7)
    obj_again = tmp_path / "again.obj"
    ws.save_mesh(obj_again, back)
    assert ws.load_mesh(obj_again).point_count == 30


def test_bad_mesh_files(tmp_path):
    with pytest.raises(ws.FileFormatError, match="no such mesh file"):
        ws.load_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 5\n")
    with pytest.raises(ws.FileFormatError, match=r"bad.obj:3: index 5 out of range"):
        ws.load_mesh(bad)
    bad.write_text("v 0 zero 0\n")
    with pytest.raises(ws.FileFormatError, match=r"bad.obj:1: bad 'v' line"):
        ws.load_mesh(bad)
    stl = tmp_path / "mesh.stl"
    stl.write_text("solid")
    with pytest.raises(ws.FileFormatError, match="meshes are .obj, .ply, .geo, .bgeo or .bgeo.sc"):
        ws.load_mesh(stl)
    broken = tmp_path / "broken.ply"
    broken.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n")
    with pytest.raises(ws.FileFormatError, match="broken.ply: not a readable PLY"):
        ws.load_mesh(broken)


def test_the_fast_obj_reader_agrees_with_the_line_reader(tmp_path):
    # Random OBJ files of every corner form, with UVs, normals, groups, comments and odd spacing: the
    # numpy reader gives what the line-by-line reader gives, or steps aside (None) for the line reader.
    from warp_skin.io import mesh as mesh_module

    rng = np.random.default_rng(5)
    forms = ["{p}", "{p}/{t}", "{p}/{t}/{n}", "{p}//{n}"]
    taken = 0
    for trial in range(60):
        count = int(rng.integers(3, 40))
        lines = ["# a comment", "o thing"]
        lines += [f"v {x:.6g} {y:.6g} {z:.6g}" for x, y, z in rng.normal(size=(count, 3))]
        lines += [f"vt {u:.4g} {v:.4g}" for u, v in rng.random((count, 2))]
        lines += [f"vn {x:.4g} {y:.4g} {z:.4g}" for x, y, z in rng.normal(size=(count, 3))]
        form = forms[trial % 4]
        for face in range(int(rng.integers(1, 30))):
            corners = rng.choice(count, size=int(rng.integers(3, min(count, 5) + 1)), replace=False) + 1
            texts = [
                form.format(p=c, t=int(rng.integers(1, count + 1)), n=int(rng.integers(1, count + 1))) for c in corners
            ]
            if face % 7 == 3:
                lines.append("g part" if trial % 2 else "usemtl skin")
            lines.append("f " + ("  " if trial % 9 == 8 else " ").join(texts))  # double blanks now and then
        if trial % 10 == 9:
            lines.append("  v 0 0 0")  # leading blanks: the line reader's case
        if trial % 11 == 10:
            lines[3] += " 0.5 0.5 0.5"  # a vertex colour tail: the line reader's case
        path = tmp_path / f"m{trial}.obj"
        text = "\n".join(lines) + "\n"
        path.write_text(text)
        fast = mesh_module._load_obj_fast(path, text)
        slow = mesh_module._load_obj_lines(path, text)
        if fast is None:
            continue
        taken += 1
        np.testing.assert_array_equal(fast.points, slow.points)
        np.testing.assert_array_equal(fast.faces, slow.faces)
        np.testing.assert_array_equal(fast.normals, slow.normals)
        np.testing.assert_array_equal(fast.normal_points, slow.normal_points)
        assert fast._obj_lines == slow._obj_lines
    assert taken > 40  # the usual files take the fast path


@pytest.mark.parametrize(
    "text, reason",
    [
        ("v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n", "CRLF line ends"),
        ("v 0 0 0\nv 1 0 0\nv\t0 1 0\nf 1 2 3\n", "a tab"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv\nf 1 2 3\n", "a bare v"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\u2028", "a Unicode line separator"),
    ],
    ids=["crlf", "tab", "bare v", "u2028"],
)
def test_the_fast_obj_reader_hands_unusual_files_to_the_line_reader(tmp_path, text, reason):
    from warp_skin.io import mesh as mesh_module

    path = tmp_path / "odd.obj"
    path.write_text(text, newline="")
    assert mesh_module._load_obj_fast(path, text) is None, reason  # (load_mesh's read turns CRLF into LF)
    if reason == "a bare v":
        with pytest.raises(ws.FileFormatError, match=r"odd.obj:4: bad 'v' line"):
            ws.load_mesh(path)
    else:
        mesh = ws.load_mesh(path)
        np.testing.assert_array_equal(mesh.faces, [[0, 1, 2]])
        np.testing.assert_array_equal(mesh.points[1], [1, 0, 0])


@pytest.mark.parametrize("case", ["plain", "normals", "colors", "attributes", "float colors", "no faces"])
def test_the_ply_encoder_writes_what_trimesh_writes(case, rng):
    # The numpy encoder (the face element encoded once a sequence) against trimesh's export_ply, byte
    # for byte, and what trimesh reads back.
    import trimesh

    from warp_skin.io.mesh import _ply_bytes, _trimesh_ply_bytes

    n = 200
    points = rng.normal(size=(n, 3))
    faces = np.zeros((0, 3), dtype=np.int64) if case == "no faces" else rng.integers(0, n, size=(150, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    colors = {"colors": rng.integers(0, 255, (n, 4)).astype(np.uint8), "float colors": rng.random((n, 3))}.get(case)
    attributes = (
        {"part": rng.integers(0, 3, n).astype(np.int32), "vx": rng.normal(size=n)} if case == "attributes" else {}
    )
    mesh = ws.Mesh(points=points, faces=faces)
    given_normals = None if case == "plain" else normals
    ours = _ply_bytes(mesh, points, given_normals, colors, attributes)
    expected_colors = colors
    if colors is not None and colors.dtype.kind == "f":
        expected_colors = np.clip(np.round(colors * 255.0), 0, 255).astype(np.uint8)
    assert ours == _trimesh_ply_bytes(mesh, points, given_normals, expected_colors, attributes)
    assert ours == _ply_bytes(mesh, points, given_normals, colors, attributes)  # the cached face block
    back = trimesh.load(trimesh.util.wrap_as_stream(ours), file_type="ply", process=False)
    np.testing.assert_allclose(back.vertices, points.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(getattr(back, "faces", np.zeros((0, 3)))).reshape(-1, 3), faces)


def test_obj_faces_encoded_once_stay_those_of_each_file(tmp_path):
    # A sequence's OBJ frames take their f records (and g groups) from one encoding; each file must still
    # hold its own points and every mesh its own faces, with and without normals.
    one = ws.Mesh(points=np.eye(3), faces=np.array([[0, 1, 2]]))
    parted = ws.Mesh(
        points=np.concatenate([np.eye(3), np.eye(3) + 2]),
        faces=np.array([[3, 4, 5], [0, 1, 2]]),
        parts=[("left arm", 3), ("right", 3)],
    )
    for frame in range(3):
        ws.save_mesh(tmp_path / f"one.{frame}.obj", one, one.points + frame)
        ws.save_mesh(tmp_path / f"parted.{frame}.obj", parted, parted.points * (frame + 1), normals=np.ones((6, 3)))
        lines = (tmp_path / f"parted.{frame}.obj").read_text().splitlines()
        assert [x for x in lines if x[0] in "gf"] == ["g left_arm", "f 1//1 2//2 3//3", "g right", "f 4//4 5//5 6//6"]
        np.testing.assert_allclose(ws.load_mesh(tmp_path / f"parted.{frame}.obj").points, parted.points * (frame + 1))
        again = ws.load_mesh(tmp_path / f"one.{frame}.obj")
        np.testing.assert_allclose(again.points, one.points + frame)
        np.testing.assert_array_equal(again.faces, one.faces)
    # The same faces array under other part names: its own groups, not the encoding above.
    renamed = ws.Mesh(points=parted.points, faces=parted.faces, parts=[("a", 3), ("b", 3)])
    ws.save_mesh(tmp_path / "renamed.obj", renamed, renamed.points)
    groups = [x for x in (tmp_path / "renamed.obj").read_text().splitlines() if x[0] in "gf"]
    assert groups == ["g a", "f 1 2 3", "g b", "f 4 5 6"]


def _ply_file(path, endian, vertex_fields, vertex, face_fields=None, faces=None, encoding="binary"):
    """A PLY written by hand from numpy: the vertex element's (name, PLY type, numpy type) fields and
    values, then optionally a face element (its list written as ``list <count> <index> vertex_indices``)."""
    order = "<" if endian == "little" else ">"
    header = ["ply", f"format {encoding}_{endian}_endian 1.0" if encoding == "binary" else "format ascii 1.0",
              "comment written by hand", f"element vertex {len(vertex)}"]  # fmt: skip
    header += [f"property {ply} {name}" for name, ply, _ in vertex_fields]
    vertex_type = np.dtype([(name, order + kind) for name, _, kind in vertex_fields])
    records = np.zeros(len(vertex), vertex_type)
    for i, (name, _, _) in enumerate(vertex_fields):
        records[name] = vertex[:, i]
    blocks = [records.tobytes()]
    if faces is not None:
        header.append(f"element face {len(faces)}")
        fields = []
        for name, ply, kind in face_fields:
            if name == "vertex_indices":
                header.append(f"property list {ply[0]} {ply[1]} vertex_indices")
                fields += [("n", order + kind[0]), ("i", order + kind[1], (3,))]
            else:
                header.append(f"property {ply} {name}")
                fields.append((name, order + kind))
        block = np.zeros(len(faces), np.dtype(fields))
        block["n"], block["i"] = 3, faces
        for name, _, _ in face_fields:
            if name != "vertex_indices":
                block[name] = np.arange(len(faces)) % 7
        blocks.append(block.tobytes())
    path.write_bytes(("\n".join(header) + "\nend_header\n").encode() + b"".join(blocks))
    return path


_XYZ = [("x", "float", "f4"), ("y", "float", "f4"), ("z", "float", "f4")]
_TRIANGLE_LIST = [("vertex_indices", ("uchar", "int"), ("u1", "i4"))]


_NUMPY_READ = "our writer,trimesh's writer,big endian,doubles and uint indices,face scalars,int counts,no faces"


@pytest.mark.parametrize("case", [*_NUMPY_READ.split(","), "empty face element", "attributes and colours"])
def test_binary_ply_read_with_numpy_as_trimesh_reads_it(case, tmp_path, rng):
    # The numpy reader of binary triangle PLYs against trimesh's reader, field by field: the same mesh.
    import trimesh

    from warp_skin.io.mesh import _ply_mesh, _trimesh_ply
    from warp_skin.io.ply import read_binary_triangles

    n, path = 120, tmp_path / "mesh.ply"
    points, faces = rng.normal(size=(n, 3)), rng.integers(0, n, size=(200, 3))
    normals = rng.normal(size=(n, 3))
    if case == "our writer":
        ws.save_mesh(path, ws.Mesh(points=points, faces=faces), normals=normals,
                     point_attributes={"part": rng.integers(0, 3, n).astype(np.int32)})  # fmt: skip
    elif case == "trimesh's writer":
        trimesh.Trimesh(vertices=points, faces=faces, process=False).export(path)
    elif case == "attributes and colours":
        colors = rng.integers(0, 255, (n, 3))
        fields = _XYZ + [("red", "uchar", "u1"), ("green", "uchar", "u1"), ("blue", "uchar", "u1"),
                         ("weight", "double", "f8"), ("id", "short", "i2")]  # fmt: skip
        values = np.column_stack([points, colors, rng.random(n), rng.integers(-50, 50, n)])
        _ply_file(path, "little", fields, values, _TRIANGLE_LIST, faces)
    else:
        xyz = [(a, "double", "f8") for a in "xyz"] if case == "doubles and uint indices" else _XYZ
        face_list = {
            "doubles and uint indices": [("vertex_indices", ("uchar", "uint"), ("u1", "u4"))],
            "face scalars": [("flags", "int", "i4"), *_TRIANGLE_LIST, ("red", "uchar", "u1")],
            "int counts": [("vertex_indices", ("int", "int"), ("i4", "i4"))],
        }.get(case, _TRIANGLE_LIST)
        keep = {"no faces": None, "empty face element": faces[:0]}.get(case, faces)
        _ply_file(path, "big" if case == "big endian" else "little", xyz + [("nx", "float", "f4"),
                  ("ny", "float", "f4"), ("nz", "float", "f4")], np.column_stack([points, normals]),
                  face_list, keep)  # fmt: skip
    assert read_binary_triangles(path) is not None, "the numpy reader stepped aside"
    ours = ws.load_mesh(path)
    expected = _ply_mesh(path, *_trimesh_ply(path))
    np.testing.assert_array_equal(ours.points, expected.points)
    assert ours.points.dtype == expected.points.dtype == np.float64
    np.testing.assert_array_equal(ours.faces, expected.faces)
    assert ours.faces.dtype == np.int64 and ours.faces.shape[1] == 3
    for name in ("normals", "colors"):
        mine, theirs = getattr(ours, name), getattr(expected, name)
        assert (mine is None) == (theirs is None)
        if mine is not None:
            np.testing.assert_array_equal(mine, theirs)
            assert mine.dtype == theirs.dtype
    assert ours.point_attributes.keys() == expected.point_attributes.keys()
    for name, values in expected.point_attributes.items():
        np.testing.assert_array_equal(ours.point_attributes[name], values)
        assert ours.point_attributes[name].dtype == values.dtype
        assert ours.point_attributes[name].flags.writeable


@pytest.mark.parametrize("case", ["ascii", "quads", "a further element", "a vertex list", "trailing bytes"])
def test_other_plys_go_to_trimesh(case, tmp_path, rng):
    # Layouts the numpy reader does not take are trimesh's to read or refuse, as before.
    from warp_skin.io.mesh import _ply_mesh, _trimesh_ply
    from warp_skin.io.ply import read_binary_triangles

    n, path = 30, tmp_path / "mesh.ply"
    points = rng.normal(size=(n, 3))
    faces = rng.integers(0, n, size=(20, 3))
    if case == "ascii":
        lines = ["ply", "format ascii 1.0", f"element vertex {n}", "property float x", "property float y",
                 "property float z", "element face 20", "property list uchar int vertex_indices",
                 "end_header"]  # fmt: skip
        lines += [" ".join(f"{v:.6f}" for v in p) for p in points] + ["3 " + " ".join(map(str, f)) for f in faces]
        path.write_text("\n".join(lines) + "\n")
    elif case == "quads":
        _ply_file(path, "little", _XYZ, points, _TRIANGLE_LIST, faces)
        data = bytearray(path.read_bytes())
        start = data.index(b"end_header\n") + len(b"end_header\n") + 12 * n
        data[start] = 4  # the first face claims four corners: the sizes no longer add up
        data[start + 13 : start + 13] = (1).to_bytes(4, "little")
        path.write_bytes(bytes(data))
    elif case == "a further element":
        _ply_file(path, "little", _XYZ, points, _TRIANGLE_LIST, faces)
        text = path.read_bytes().replace(b"end_header\n", b"element edge 0\nproperty int vertex1\nend_header\n")
        path.write_bytes(text)
    elif case == "a vertex list":
        _ply_file(path, "little", _XYZ, points, _TRIANGLE_LIST, faces)
        listed = b"property float z\nproperty list uchar int k\n"
        path.write_bytes(path.read_bytes().replace(b"property float z\n", listed))
    else:
        _ply_file(path, "little", _XYZ, points, _TRIANGLE_LIST, faces)
        path.write_bytes(path.read_bytes() + b"\0" * 13)
    assert read_binary_triangles(path) is None
    try:
        expected = _ply_mesh(path, *_trimesh_ply(path))
    except ws.FileFormatError as error:
        with pytest.raises(ws.FileFormatError, match="mesh.ply"):
            ws.load_mesh(path)
        assert "not a readable PLY" in str(error) or "not a PLY mesh" in str(error)
        return
    ours = ws.load_mesh(path)
    np.testing.assert_array_equal(ours.points, expected.points)
    np.testing.assert_array_equal(ours.faces, expected.faces)
    if case == "ascii":
        np.testing.assert_allclose(ours.points, points, atol=1e-6)
        np.testing.assert_array_equal(ours.faces, faces)


def test_binary_ply_faults_name_the_file(tmp_path, rng):
    points, faces = rng.normal(size=(10, 3)), rng.integers(0, 10, size=(5, 3))
    path = _ply_file(tmp_path / "far.ply", "little", _XYZ, points, _TRIANGLE_LIST, np.where(faces == 0, 10, faces))
    with pytest.raises(ws.FileFormatError, match=r"far.ply: a face names vertex 10 of 10"):
        ws.load_mesh(path)
    broken = points.copy()
    broken[3, 1] = np.nan
    path = _ply_file(tmp_path / "nan.ply", "little", _XYZ, broken, _TRIANGLE_LIST, faces)
    with pytest.raises(ws.FileFormatError, match=r"nan.ply: vertex"):
        ws.load_mesh(path)
    path = _ply_file(tmp_path / "cut.ply", "little", _XYZ, points, _TRIANGLE_LIST, faces)
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(ws.FileFormatError, match=r"cut.ply: not a readable PLY"):
        ws.load_mesh(path)


def test_a_binary_triangle_ply_reads_without_trimesh(tmp_path):
    # In a fresh process, reading the layout most tools write costs no trimesh import (about 0.6 s).
    import subprocess
    import sys

    path = tmp_path / "arm.ply"
    (tmp_path / "arm.obj").write_text(demo.arm_obj_text(rings=4, segments=5))
    ws.save_mesh(path, ws.load_mesh(tmp_path / "arm.obj"))
    code = "import sys, warp_skin as ws; m = ws.load_mesh(sys.argv[1]); print(m.point_count, 'trimesh' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["20", "False"]


def test_ply_frames_written_one_after_another_keep_their_own_points(tmp_path, rng):
    # A thread reuses one vertex block for the frames it writes: each file (and each joined PLY) must still
    # hold its own frame, on the calling thread and on writer threads alike.
    from concurrent.futures import ThreadPoolExecutor

    from warp_skin.io.mesh import _ply_bytes

    mesh = ws.Mesh(points=rng.normal(size=(500, 3)), faces=rng.integers(0, 500, size=(300, 3)))
    frames = [rng.normal(size=(500, 3)) for _ in range(6)]
    normals = [rng.normal(size=(500, 3)) for _ in range(6)]
    first = _ply_bytes(mesh, frames[0], normals[0], None, {})
    for i in range(6):
        ws.save_mesh(tmp_path / f"a.{i}.ply", mesh, frames[i], normals=normals[i])
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda i: ws.save_mesh(tmp_path / f"b.{i}.ply", mesh, frames[i], normals=normals[i]), range(6)))
    assert first == _ply_bytes(mesh, frames[0], normals[0], None, {})
    for name in ("a", "b"):
        for i in range(6):
            back = ws.load_mesh(tmp_path / f"{name}.{i}.ply")
            np.testing.assert_array_equal(back.points, frames[i].astype(np.float32))
            np.testing.assert_array_equal(back.normals, normals[i].astype(np.float32))
