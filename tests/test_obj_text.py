"""The OBJ writer's compiled number formatting against Python's own ``%.9g`` (C's printf), byte for byte."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import warp_skin as ws
from warp_skin.io import mesh as mesh_io

ROOT = Path(__file__).resolve().parents[1]


def printf_records(prefix: str, values: np.ndarray) -> bytes:
    rows = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    template = prefix + " ".join(["%.9g"] * rows.shape[1]) + "\n"
    return ((template * len(rows)) % tuple(rows.ravel().tolist())).encode("ascii")


def number_cases(rng) -> dict[str, np.ndarray]:
    n = 40_000  # several chunks of rows
    near_ties = (rng.integers(10**8, 10**9, size=(n, 3)) + 0.5) * 10.0 ** rng.integers(-20, 10, size=(n, 3)).astype(
        float
    )
    return {
        "unit float32": rng.normal(size=(n, 3)).astype(np.float32),
        "float32 of every exponent": (rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-45, 38, size=(n, 3))).astype(
            np.float32
        ),
        "float64 of every exponent": rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-300, 300, size=(n, 3)),
        "integers": rng.integers(-(10**12), 10**12, size=(n, 3)).astype(np.float64),
        "float64 halfway at nine digits": near_ties / 10.0**9,
        "edges": np.array(
            [
                [0.0, -0.0, 1.0],
                [1e-4, 9.99999999e-5, 1e9],
                [999999999.5, 0.1, 123456789.0],
                [np.inf, -np.inf, np.nan],
                [5e-324, 1.7e308, -1e-5],
                [np.float32(1e-45), np.float32(3.4028235e38), np.float32(1.17549435e-38)],
                [0.5, 100.0, 1e16],
            ]
        ),
    }


@pytest.mark.parametrize("threads", [1, 3])
def test_numbers_as_printf_writes_them(rng, threads):
    from warp_skin.pipeline import obj_text as text

    text.prepare()
    for name, values in number_cases(rng).items():
        got = text.format_records("vn ", values, threads=threads)
        assert got is not None
        want = printf_records("vn ", values)
        if got.tobytes() != want:
            pairs = zip(got.tobytes().split(b"\n"), want.split(b"\n"), strict=False)
            wrong = [(a, b) for a, b in pairs if a != b]
            pytest.fail(f"{name}: {len(wrong)} records differ from printf, e.g. {wrong[:3]}")
    # Records that might not fit a slot are declined, for Python's % to write.
    assert text.format_records("v ", np.zeros((10, 4))) is None
    assert text.format_records("v" * 20 + " ", np.zeros((10, 3))) is None
    # Every finite float32 reads back to itself.
    values = number_cases(rng)["float32 of every exponent"]
    lines = text.format_records("v ", values).tobytes().decode().splitlines()
    back = np.array([[float(x) for x in line.split()[1:]] for line in lines], dtype=np.float32)
    np.testing.assert_array_equal(back, values)


@pytest.mark.parametrize("with_normals", [False, True])
def test_face_records_as_printf_writes_them(rng, with_normals):
    from warp_skin.pipeline import obj_text

    obj_text.prepare()
    corners = rng.integers(1, 10 ** rng.integers(1, 11, size=(30_000, 1)), size=(30_000, 3))
    corners[:4] = [[1, 9, 10], [99, 100, 101], [9_999_999_999, 1_000_000_000, 2_147_483_648], [7, 7, 7]]
    template = "f %d//%d %d//%d %d//%d\n" if with_normals else "f %d %d %d\n"
    values = np.repeat(corners, 2, axis=1) if with_normals else corners
    want = ((template * len(corners)) % tuple(values.ravel().tolist())).encode("ascii")
    assert obj_text.format_faces(corners, with_normals, threads=2).tobytes() == want
    # Corners its slots cannot hold are declined (None: the writer formats them in Python).
    assert obj_text.format_faces(np.array([[0, 1, 2]]), with_normals) is None
    assert obj_text.format_faces(np.array([[1, 2, 10**10]]), with_normals) is None
    assert obj_text.format_faces(np.ones((5, 4), dtype=np.int64), with_normals) is None


def test_obj_files_the_same_bytes_either_way(tmp_path, rng):
    # A mesh past the kernels' threshold, written by them and by Python's % alone.
    from warp_skin.pipeline import obj_text

    records = obj_text.prepare()
    assert isinstance(records, mesh_io.ObjRecords)
    mesh = ws.Mesh(
        points=rng.normal(size=(20_000, 3)).astype(np.float32), faces=rng.integers(0, 20_000, size=(30_000, 3))
    )
    normals = rng.normal(size=(20_000, 3)).astype(np.float32)
    calls = []

    def counted(prefix, rows):
        calls.append(prefix)
        return records.numbers(prefix, rows)

    ws.save_mesh(tmp_path / "fast.obj", mesh, normals=normals, obj_records=mesh_io.ObjRecords(counted, records.faces))
    assert sorted(calls) == ["v ", "vn "]  # both blocks went to the compiled formatter
    ws.save_mesh(tmp_path / "python.obj", mesh, normals=normals)
    assert (tmp_path / "fast.obj").read_bytes() == (tmp_path / "python.obj").read_bytes()
    back = ws.load_mesh(tmp_path / "fast.obj")
    np.testing.assert_array_equal(back.points.astype(np.float32), mesh.points.astype(np.float32))


CHILD = """
import sys, threading, numpy as np
import warp_skin as ws
from warp_skin.pipeline import obj_text as text
rng = np.random.default_rng(int(sys.argv[1]))
# Before prepare(), the formatter declines; prepare() on a thread other than the main one does nothing.
assert text.format_records("v ", np.zeros((20000, 3))) is None
got = []
thread = threading.Thread(target=lambda: got.append(text.prepare()))
thread.start(); thread.join()
assert got == [None] and not text.prepared()
text.prepare()
assert text.prepared()
blocks = [rng.normal(size=(30000 + 97 * i, 3)).astype(np.float32) for i in range(4)]
results = [None] * 4
def work(i):
    for _ in range(3):
        results[i] = text.format_records("v ", blocks[i], threads=2).tobytes()
threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
for t in threads: t.start()
# The main thread deforms on its own pool meanwhile: Warp launches from every side at once.
n = 40000
capture = ws.Capture.from_attributes(pCapt=np.tile([0.0, 1.0], (n, 1)), pCaptPath=["b/cregion 0"],
                                     pCaptData=np.concatenate([np.eye(4).ravel(), np.ones(4)]))
deformer = ws.Deformer(capture, rng.normal(size=(n, 3)), threads=2)
for _ in range(20):
    deformer.deform(np.eye(4)[None])
for t in threads: t.join()
for i in range(4):
    rows = blocks[i].astype(np.float64)
    want = (("v %.9g %.9g %.9g\\n" * len(rows)) % tuple(rows.ravel().tolist())).encode()
    assert results[i] == want, i
# animate's own path: the frames computed on their thread while this one formats and writes the OBJs.
import tempfile
from pathlib import Path
from warp_skin import demo
from warp_skin.pipeline.animation import RigSource, animate_frames, write_frames
folder = Path(tempfile.mkdtemp())
(folder / "arm.obj").write_text(demo.arm_obj_text(rings=400, segments=64))
mesh = ws.load_mesh(folder / "arm.obj")
rig = ws.Rig.load(sys.argv[2])
capture = ws.capture_regions(mesh.points, rig, max_influences=2)
fast = write_frames(folder / "a" / "x.$F4.obj", mesh, animate_frames(RigSource(mesh, capture, rig), range(1, 7)))
plain = []
for frame in animate_frames(RigSource(mesh, capture, rig), range(1, 7)):  # Python's % alone
    plain.append(folder / f"x.{int(frame.frame)}.obj")
    ws.save_mesh(plain[-1], mesh, frame.points, normals=frame.normals)
assert [p.read_bytes() for p in fast] == [p.read_bytes() for p in plain]
print("ok")
"""


@pytest.mark.slow
def test_formatting_on_many_threads_in_fresh_processes():
    # Writer threads format while the main thread launches its own kernels, then animate's OBJ frames are
    # written while their own thread computes them: each run a fresh process, so the kernels load anew
    # each time, the moment a race would strike (as tests/test_threads.py).
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    for run in range(12):
        result = subprocess.run(
            [sys.executable, "-c", CHILD, str(run), str(ROOT / "examples" / "arm_rig.json")],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert result.returncode == 0 and result.stdout.strip().endswith("ok"), (run, result.stderr[-2000:])
