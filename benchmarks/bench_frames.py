"""Frames per second end to end (deform + encode + write): in-process against Dask local:1 and local:2.

A tube arm of ``--points`` points, captured to the example rig, animated over ``--frames`` frames to PLY.
Rows: compute only (``animate_frames``, no file), encode only (the PLY bytes, no file), write only
(``save_mesh`` of ready points: encoding and the file), in-process
end to end (``animate_to_files``, whose writer thread writes frame n while frame n + 1 is deformed), and
the same over a local Dask cluster of 1 and 2 worker processes (started before the timing, warmed up by
one run). "overlap" = end to end / the slower of compute only and write only (1.0 is perfect overlap).

    python benchmarks/bench_frames.py --points 100000 1000000 --frames 48
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import warp_skin as ws
from warp_skin import demo
from warp_skin.io.mesh import _ply_bytes as ply_bytes  # the encoder save_mesh uses, timed alone
from warp_skin.pipeline.animation import RigSource, animate_frames
from warp_skin.pipeline.cluster import animate_to_files, connect
from warp_skin.pipeline.job import AnimateJob

RIG = Path(__file__).resolve().parents[1] / "examples" / "arm_rig.json"


def write_arm_job(folder: Path, point_count: int) -> tuple[ws.Mesh, ws.Rig, ws.Capture, AnimateJob]:
    """The tube arm of about ``point_count`` points, captured to the example rig (K=2), as job files in ``folder``.

    Returns the mesh, the rig, the capture and an in-process job on ``folder/arm.ply`` and ``folder/cap.npz``.
    """
    segments = 64
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=max(2, point_count // segments), segments=segments))
    mesh = ws.load_mesh(folder / "arm.obj")
    rig = ws.Rig.load(RIG)
    capture = ws.capture_regions(mesh.points, rig, max_influences=2)
    ws.save_capture(capture, folder / "cap.npz")
    ws.save_mesh(folder / "arm.ply", mesh)
    job = AnimateJob(mesh=str(folder / "arm.ply"), capture=str(folder / "cap.npz"), rig=str(RIG))
    return mesh, rig, capture, job


def timed(run) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--skip-cluster", action="store_true")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; PLY frames")
    print(f"{'points':>9} | {'run':>24} | {'seconds':>8} | {'frames/s':>8} | {'overlap':>7}")
    print("-" * 70)
    connections = {} if args.skip_cluster else {n: connect(f"local:{n}") for n in (1, 2)}
    clients = {n: c.client for n, c in connections.items()}
    try:
        for point_count in args.points:
            with tempfile.TemporaryDirectory() as folder:
                folder = Path(folder)
                mesh, rig, capture, job = write_arm_job(folder, point_count)
                frames = list(range(1, args.frames + 1))
                source = RigSource(mesh, capture, rig)
                list(animate_frames(source, frames[:2], device="cpu"))  # warm-up: kernels loaded
                start = time.perf_counter()
                deformed = list(animate_frames(source, frames, device="cpu"))
                compute = time.perf_counter() - start
                start = time.perf_counter()
                for frame in deformed:
                    ws.save_mesh(folder / f"w.{frame.frame:04.0f}.ply", mesh, frame.points, normals=frame.normals)
                write = time.perf_counter() - start
                start = time.perf_counter()
                for frame in deformed:  # the PLY bytes alone: the encoding share of writing
                    ply_bytes(mesh, frame.points, frame.normals, None, {})
                encode = time.perf_counter() - start
                slower = max(compute, write)
                rows = [
                    ("compute only", compute, None),
                    ("encode only (PLY)", encode, None),
                    ("write only", write, None),
                ]
                e2e = timed(lambda: animate_to_files(job, frames, folder / "a" / "s.$F4.ply", chunk=8))
                rows.append(("in-process end to end", e2e, e2e / slower))
                for workers, client in clients.items():
                    threads = max(1, (os.cpu_count() or 1) // workers)
                    cluster_job = AnimateJob(**{**job.__dict__, "threads": threads})
                    animate_to_files(cluster_job, frames[:4], folder / "warm" / "s.$F4.ply", chunk=2, client=client)
                    seconds = timed(
                        lambda c=client, j=cluster_job, w=workers: animate_to_files(
                            j, frames, folder / f"c{w}" / "s.$F4.ply", chunk=8, client=c
                        )
                    )
                    rows.append((f"Dask local:{workers}", seconds, seconds / slower))
                for name, seconds, overlap in rows:
                    ratio = f"{overlap:7.2f}" if overlap is not None else ""
                    rate = len(frames) / seconds
                    print(f"{mesh.point_count:>9} | {name:>24} | {seconds:8.2f} | {rate:8.1f} | {ratio:>7}")
    finally:
        for connection in connections.values():
            connection.close()


if __name__ == "__main__":
    main()
