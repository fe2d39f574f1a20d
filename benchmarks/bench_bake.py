"""Caches against the floor of each format: ``warp-skin animate`` end to end, one output format at a time,
beside the time of writing as many bytes the cheapest way the format allows, in one run.

For each format: the start-up is a one-frame ``warp-skin animate`` in a fresh process (process start to
that frame written, the input read included), the median of ``--repeats``, Python's bytecode cached as an
installed package has it (see :func:`child_environment`). The frames after the first
are timed in this process, warm, through the path ``animate`` runs (``animate_frames`` into
``write_frames``): first frame written to last, over frames - 1, the median of ``--repeats``. The
floors, measured here on the same bytes:

- raw: the output's bytes a frame written with ``ndarray.tofile``, one file a frame (PLY, OBJ);
- blosc: the uncompressed ``.bgeo`` bytes of a frame compressed with blosc as the ``.sc`` writer does
  (LZ4, byte shuffle, typesize 4, every core) and written, one file a frame (``.bgeo.sc``);
- usd-core: the frames' points and normals through ``Vt.Vec3fArray.FromNumpy`` and ``Set``, then
  ``Save``: one ``.usdc`` (``.usdc``);
- alembic: the frames' positions and normals through ``imath.V3fArrayFromBuffer`` and an
  ``OPolyMeshSchema``'s ``set``: one Ogawa ``.abc`` (``.abc``, the ``alembic`` extra).

Each floor is the median of ``--repeats`` runs, as the frames are. Targets (issue 36): PLY within 1.5x of
raw, OBJ within 3x, .bgeo.sc within 1.3x of blosc, .abc within 1.2x of Alembic, .usdc at most its
library's floor; start-up under 0.5 s plus the time to read the input (read in a fresh process, as the
run reads it: the reader's imports, trimesh for a PLY, are part of reading).

    python benchmarks/bench_bake.py                      # 200k points, 48 frames, every format
    python benchmarks/bench_bake.py --points 1000000 --formats ply bgeo.sc usdc
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "examples" / "arm_rig.json"
TARGETS = {
    "ply": ("raw", 1.5),
    "bgeo.sc": ("blosc", 1.3),
    "usdc": ("usd-core", 1.0),
    "abc": ("alembic", 1.2),
    "obj": ("raw", 3.0),
}
START_UP_TARGET = 0.5  # seconds beyond the fresh read
SEQUENCE_FILES = ("usdc", "abc")  # one file a sequence, written as frames come


def make_input(folder: Path, point_count: int) -> tuple[Path, Path]:
    """The tube arm of about ``point_count`` points as a PLY and its capture to the example rig (K = 2)."""
    import warp_skin as ws
    from warp_skin import demo

    segments = 64
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=max(2, point_count // segments), segments=segments))
    mesh = ws.load_mesh(folder / "arm.obj")
    capture = ws.capture_regions(mesh.points, ws.Rig.load(RIG), max_influences=2)
    ws.save_capture(capture, folder / "cap.npz")
    ws.save_mesh(folder / "arm.ply", mesh)
    return folder / "arm.ply", folder / "cap.npz"


def child_environment(folder: Path) -> dict:
    """The fresh processes' environment: this one's, with Python's bytecode cached (in ``folder``'s own
    pycache) as in an installed package, even where ``PYTHONDONTWRITEBYTECODE`` is set (so that each process
    does not compile warp_skin's and Warp's sources again)."""
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**environment, "PYTHONPYCACHEPREFIX": str(folder / "pycache")}


def run_animate(folder: Path, mesh: Path, capture: Path, suffix: str, frames: int, tag: str, device: str) -> float:
    """Seconds of one ``warp-skin animate`` process, from its start to its exit."""
    output = f"{tag}/x.{suffix}" if suffix in SEQUENCE_FILES else f"{tag}/x.$F4.{suffix}"
    command = [sys.executable, "-m", "warp_skin.cli", "animate", str(mesh), "--capture", str(capture), "--rig",
               str(RIG), "--frames", f"1-{frames}", "-o", output, "--device", device]  # fmt: skip
    start = time.perf_counter()
    result = subprocess.run(command, cwd=folder, capture_output=True, text=True, env=child_environment(folder))
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"animate failed: {result.stderr.strip()}")
    return seconds


def read_in_a_fresh_process(mesh: Path, capture: Path) -> float:
    """Seconds a fresh process takes to read the input (``load_mesh`` and ``load_capture``, the readers'
    imports included: trimesh for a PLY), from its start to its exit."""
    code = "import sys, warp_skin as ws; ws.load_mesh(sys.argv[1]); ws.load_capture(sys.argv[2])"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(mesh), str(capture)], check=True, capture_output=True,
                   env=child_environment(mesh.parent))  # fmt: skip
    return time.perf_counter() - start


def np_load_in_a_fresh_process(folder: Path, mesh: Path, capture: Path) -> float:
    """Seconds a fresh process takes to ``np.load`` the input's arrays (points, normals and faces as the
    PLY holds them, the capture's indices and weights) from one uncompressed ``.npz``: the read's floor."""
    import warp_skin as ws

    surface, weights = ws.load_mesh(mesh), ws.load_capture(capture)
    arrays = folder / "same_arrays.npz"
    np.savez(arrays, points=surface.points.astype(np.float32), faces=surface.faces.astype(np.int32),
             normals=(surface.normals if surface.normals is not None else np.zeros((0, 3))).astype(np.float32),
             indices=weights.indices, weights=weights.weights)  # fmt: skip
    code = "import sys, numpy as np; d = np.load(sys.argv[1]); [d[k] for k in d.files]"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, str(arrays)], check=True, capture_output=True,
                   env=child_environment(folder))  # fmt: skip
    return time.perf_counter() - start


def frames_after_the_first(
    folder: Path, mesh: Path, capture: Path, suffix: str, frames: int, tag: str, device: str
) -> float:
    """Seconds a frame after the first, in this (warm) process, through the same path ``animate`` runs
    (``animate_frames`` into ``write_frames``, a frame a file reusing written frames' arrays): the time from
    the first frame written to the last, over frames - 1. For a USD cache (one file, written as frames come
    and saved at the end) the whole run less a one-frame run's, over frames - 1."""
    import warp_skin as ws
    from warp_skin.pipeline.animation import RigSource, animate_frames, write_frames
    from warp_skin.pipeline.writers import writer_for

    source = RigSource(ws.load_mesh(mesh), ws.load_capture(capture), ws.Rig.load(RIG))
    output = folder / tag / (f"x.{suffix}" if suffix in SEQUENCE_FILES else f"x.$F4.{suffix}")
    reuse = writer_for(output).frames_held  # as warp-skin animate runs: written frames' arrays reused

    def run(count: int) -> tuple[float, list]:
        stamps = []
        start = time.perf_counter()
        deformed = animate_frames(source, [float(f) for f in range(1, count + 1)], device=device, reuse_buffers=reuse)
        write_frames(output, source.skins[0].mesh, deformed, on_frame=lambda frame: stamps.append(time.perf_counter()))
        return time.perf_counter() - start, stamps

    if suffix in SEQUENCE_FILES:
        return (run(frames)[0] - run(1)[0]) / (frames - 1)
    _, stamps = run(frames)
    return (stamps[-1] - stamps[0]) / (frames - 1)


def raw_floor(folder: Path, sizes: list[int]) -> float:
    """Seconds a frame to write each frame's bytes with ndarray.tofile, one file a frame."""
    buffers = [np.random.default_rng(i).integers(0, 255, size, dtype=np.uint8) for i, size in enumerate(sizes)]
    start = time.perf_counter()
    for i, data in enumerate(buffers):
        data.tofile(folder / f"raw.{i:04d}.bin")
    return (time.perf_counter() - start) / len(sizes)


def blosc_floor(folder: Path, frames: list[Path]) -> float:
    """Seconds a frame to blosc-compress each frame's uncompressed bytes as the .sc writer does, and write."""
    import blosc

    from warp_skin.io.houdini import read_geometry, write_geometry

    payloads = []
    for i, path in enumerate(frames):
        plain = folder / f"plain.{i:04d}.bgeo"
        write_geometry(plain, read_geometry(path))
        payloads.append(np.fromfile(plain, dtype=np.uint8))
    blosc.set_nthreads(os.cpu_count() or 1)
    start = time.perf_counter()
    for i, data in enumerate(payloads):
        packed = blosc.compress(data.tobytes(), typesize=4, cname="lz4", shuffle=blosc.SHUFFLE)
        with open(folder / f"blosc.{i:04d}.sc", "wb") as stream:
            stream.write(packed)
    return (time.perf_counter() - start) / len(payloads)


def usd_floor(folder: Path, cache: Path) -> float:
    """Seconds a frame for usd-core alone: the cache's frames (points and normals) through FromNumpy and
    Set, then Save."""
    from pxr import Usd, UsdGeom, Vt

    source = Usd.Stage.Open(str(cache))
    geometry = UsdGeom.Mesh(source.GetDefaultPrim())
    times = geometry.GetPointsAttr().GetTimeSamples()
    frames = [np.array(geometry.GetPointsAttr().Get(t), dtype=np.float32) for t in times]
    normal_frames = [np.array(geometry.GetNormalsAttr().Get(t), dtype=np.float32) for t in times]
    faces = geometry.GetFaceVertexIndicesAttr().Get()
    counts = geometry.GetFaceVertexCountsAttr().Get()
    start = time.perf_counter()
    stage = Usd.Stage.CreateNew(str(folder / "floor.usdc"))
    mesh = UsdGeom.Mesh.Define(stage, "/Skin")
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(faces)
    points, normals = mesh.CreatePointsAttr(), mesh.CreateNormalsAttr()
    for t, array, normal_array in zip(times, frames, normal_frames, strict=True):
        points.Set(Vt.Vec3fArray.FromNumpy(array), t)
        normals.Set(Vt.Vec3fArray.FromNumpy(normal_array), t)
    stage.GetRootLayer().Save()
    return (time.perf_counter() - start) / len(frames)


def alembic_floor(folder: Path, cache: Path) -> float:
    """Seconds a frame for the Alembic library alone: the cache's frames (positions and normals) through
    V3fArrayFromBuffer and a PolyMesh schema's set (topology with the first), the archive closed at the end."""
    import alembic3d as abc
    import imath

    top = abc.Abc.IArchive(str(cache)).getTop()
    schema = abc.AbcGeom.IPolyMesh(top, top.children[0].getName()).getSchema()
    sampling = schema.getTimeSampling()
    near = abc.Abc.ISampleSelector.TimeIndexType.kNearIndex
    samples = [schema.getValue(abc.Abc.ISampleSelector(sampling.getSampleTime(i), near))
               for i in range(schema.getNumSamples())]  # fmt: skip
    frames = [np.array(sample.getPositions(), dtype=np.float32) for sample in samples]
    normals_param = schema.getNormalsParam()
    normal_frames = [
        np.array(normals_param.getExpandedValue(abc.Abc.ISampleSelector(sampling.getSampleTime(i), near)).getVals())
        for i in range(schema.getNumSamples())
    ]
    indices, counts = samples[0].getFaceIndices(), samples[0].getFaceCounts()
    start = time.perf_counter()
    archive = abc.Abc.OArchive(str(folder / "floor.abc"))
    index = archive.addTimeSampling(abc.AbcCoreAbstract.TimeSampling(1 / 24, 1 / 24))
    out = abc.AbcGeom.OPolyMesh(archive.getTop(), "Skin", index).getSchema()
    vertex = abc.AbcGeom.GeometryScope.kVertexScope
    for i, (array, normal_array) in enumerate(zip(frames, normal_frames, strict=True)):
        positions = imath.V3fArrayFromBuffer(array)
        if i == 0:
            sample = abc.AbcGeom.OPolyMeshSchemaSample(positions, indices, counts)
        else:
            sample = abc.AbcGeom.OPolyMeshSchemaSample()
            sample.setPositions(positions)
        sample.setNormals(abc.AbcGeom.ON3fGeomParamSample(imath.V3fArrayFromBuffer(normal_array), vertex))
        out.set(sample)
    del out, archive
    return (time.perf_counter() - start) / len(frames)


def format_floor(suffix: str, folder: Path, outputs: list[Path]) -> float:
    """Seconds a frame of ``suffix``'s floor on the frames of ``outputs`` (the files of a run)."""
    if suffix == "usdc":
        return usd_floor(folder, outputs[0])
    if suffix == "abc":
        return alembic_floor(folder, outputs[0])
    if suffix == "bgeo.sc":
        return blosc_floor(folder, outputs)
    return raw_floor(folder, [path.stat().st_size for path in outputs])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--formats", nargs="+", default=list(TARGETS), choices=list(TARGETS))
    parser.add_argument("--repeats", type=int, default=3, help="processes a row, their median taken")
    parser.add_argument("--device", default="cpu", help="the Warp device animate runs on (cpu, cuda:0)")
    parser.add_argument("--folder", help="where inputs and outputs go (default: a temporary folder)")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(dir=args.folder) as temporary:
        folder = Path(temporary)
        mesh, capture = make_input(folder, args.points)
        import warp_skin as ws

        read_start = time.perf_counter()
        ws.load_mesh(mesh), ws.load_capture(capture)
        read_seconds = time.perf_counter() - read_start
        read_in_a_fresh_process(mesh, capture)  # a warm-up: the readers' bytecode cached
        fresh_read = statistics.median(read_in_a_fresh_process(mesh, capture) for _ in range(args.repeats))
        np_load_in_a_fresh_process(folder, mesh, capture)
        fresh_np_load = statistics.median(
            np_load_in_a_fresh_process(folder, mesh, capture) for _ in range(args.repeats)
        )
        points = ws.load_mesh(mesh).point_count
        for suffix in args.formats:
            # Medians of --repeats fresh processes each, after one warm-up run (Warp's kernel cache filled).
            run_animate(folder, mesh, capture, suffix, 2, f"warm_{suffix}", args.device)
            one = statistics.median(
                run_animate(folder, mesh, capture, suffix, 1, f"one_{suffix}", args.device) for _ in range(args.repeats)
            )
            # the files the floors use
            run_animate(folder, mesh, capture, suffix, args.frames, f"many_{suffix}", args.device)
            per_frame = statistics.median(
                frames_after_the_first(folder, mesh, capture, suffix, args.frames, f"in_{suffix}", args.device)
                for _ in range(args.repeats)
            )
            outputs = sorted((folder / f"many_{suffix}").iterdir())
            floor_name, target = TARGETS[suffix]
            floor = statistics.median(format_floor(suffix, folder, outputs) for _ in range(args.repeats))
            size = sum(path.stat().st_size for path in outputs) / len(
                outputs if suffix not in SEQUENCE_FILES else range(args.frames)
            )
            rows.append((suffix, size, per_frame, floor_name, floor, target, one))
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"\n{points:,} points x {args.frames} frames, device {args.device}; {machine}; medians of {args.repeats}")
    print(
        f"(reading the input: {read_seconds:.2f} s in a warm process, {fresh_read:.2f} s in a fresh one, its"
        " reader's imports included; start-up is a whole 1-frame run, its target"
        f" {START_UP_TARGET} s plus the fresh read)"
    )
    print(
        f"(np.load of the same arrays from one .npz in a fresh process: {fresh_np_load:.2f} s; the fresh read is"
        f" {fresh_read / fresh_np_load:.2f}x it, target 2x: {'met' if fresh_read <= 2 * fresh_np_load else 'not met'})"
    )
    header = f"{'format':>8} | {'MB/frame':>8} | {'s/frame':>8} | {'floor':>8} | {'floor s':>8} | {'x floor':>7} |"
    print(header + f" {'target':>6} | {'met':>4} | {'start-up s':>10} | {'less read':>9} | {'met':>4}")
    for suffix, size, per_frame, floor_name, floor, target, one in rows:
        ratio = per_frame / floor
        ours = one - fresh_read
        print(
            f"{suffix:>8} | {size / 1e6:8.2f} | {per_frame:8.4f} | {floor_name:>8} | {floor:8.4f} | {ratio:7.2f} |"
            f" {target:5.1f}x | {'yes' if ratio <= target else 'no':>4} | {one:10.2f} | {ours:9.2f} |"
            f" {'yes' if ours <= START_UP_TARGET else 'no':>4}"
        )


if __name__ == "__main__":
    main()
