"""A chunk's writer queue: at most ``MAX_FRAMES_IN_FLIGHT`` frames queued against no bound, end to end.

``render_chunk`` deforms frames on one thread and hands them to ``WRITER_THREADS`` writers; it holds at most
``cluster.MAX_FRAMES_IN_FLIGHT`` deformed frames queued for them, so memory stays a few frames and an
interrupt cancels what is queued. This measures what that bound costs against the unbounded queue it
replaced (every frame of the chunk submitted before the first wait), alternating the two in one process
and printing the median of ``--repeats`` runs of ``animate_to_files`` each.

    python benchmarks/bench_writer_queue.py --points 100000 1000000 --frames 24 --repeats 5
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from bench_frames import write_arm_job  # the same arm job files as bench_frames (benchmarks/ is on the path)

from warp_skin.pipeline import cluster
from warp_skin.pipeline.cluster import animate_to_files

UNBOUNDED = 1 << 62


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    bounded = cluster.MAX_FRAMES_IN_FLIGHT
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; PLY frames,")
    print(f"chunk {args.chunk}, {cluster.WRITER_THREADS} writer threads; median of {args.repeats} alternating runs")
    print(f"{'points':>9} | {'queue':>14} | {'median s':>8} | {'frames/s':>8} | {'bounded/unbounded':>17}")
    print("-" * 70)
    try:
        for point_count in args.points:
            with tempfile.TemporaryDirectory() as folder:
                folder = Path(folder)
                mesh, _, _, job = write_arm_job(folder, point_count)
                frames = list(range(1, args.frames + 1))
                animate_to_files(job, frames[:4], folder / "warm" / "s.$F4.ply", chunk=args.chunk)  # kernels loaded
                seconds: dict[int, list[float]] = {bounded: [], UNBOUNDED: []}
                for repeat in range(args.repeats):
                    for limit, runs in seconds.items():
                        cluster.MAX_FRAMES_IN_FLIGHT = limit
                        start = time.perf_counter()
                        animate_to_files(job, frames, folder / f"r{repeat}_{limit}" / "s.$F4.ply", chunk=args.chunk)
                        runs.append(time.perf_counter() - start)
                medians = {limit: statistics.median(runs) for limit, runs in seconds.items()}
                for limit, median in medians.items():
                    name = f"at most {limit}" if limit == bounded else "unbounded"
                    ratio = f"{medians[bounded] / medians[UNBOUNDED]:17.2f}" if limit == bounded else ""
                    rate = len(frames) / median
                    print(f"{mesh.point_count:>9} | {name:>14} | {median:8.2f} | {rate:8.1f} | {ratio:>17}")
    finally:
        cluster.MAX_FRAMES_IN_FLIGHT = bounded


if __name__ == "__main__":
    main()
