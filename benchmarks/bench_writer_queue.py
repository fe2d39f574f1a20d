"""The writer queue (``pipeline.overlap.write_each``): at most ``MAX_FRAMES_IN_FLIGHT`` computed frames
waiting for the writers against no bound, and against no overlap, end to end.

The arm's frames are deformed on this thread and written as PLY files on ``WRITER_THREADS`` writers;
the bound keeps memory to a few frames and lets an interrupt cancel what is queued. This measures what
the bound costs against an unbounded queue (every frame computed before the first wait) and what the
overlap gains against writing each frame between the frames, alternating the three in one process and
printing the median of ``--repeats`` runs of each.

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

from warp_skin.pipeline.animation import animate_frames, expand_frame_tokens
from warp_skin.pipeline.job import deform_options, open_source
from warp_skin.pipeline.overlap import MAX_FRAMES_IN_FLIGHT, WRITER_THREADS, write_each
from warp_skin.pipeline.writers import save_frame

UNBOUNDED = 1 << 62


def run(job, frames: list, pattern: str, in_flight: int | None) -> float:
    """Seconds to deform and write the frames: through the writer queue (``in_flight``), or without
    overlap (None)."""
    source = open_source(job)
    mesh = source.skins[0].mesh
    start = time.perf_counter()
    deformed = animate_frames(source, frames, **deform_options(job, source))

    def write(frame) -> None:
        target = Path(expand_frame_tokens(pattern, frame.frame))
        target.parent.mkdir(parents=True, exist_ok=True)
        save_frame(target, mesh, frame)

    if in_flight is None:
        for frame in deformed:
            write(frame)
    else:
        write_each(deformed, write, in_flight=in_flight)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    routes = {f"at most {MAX_FRAMES_IN_FLIGHT}": MAX_FRAMES_IN_FLIGHT, "unbounded": UNBOUNDED, "no overlap": None}
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; PLY frames,")
    print(f"{WRITER_THREADS} writer threads; median of {args.repeats} alternating runs")
    print(f"{'points':>9} | {'queue':>14} | {'median s':>8} | {'frames/s':>8} | {'x bounded':>9}")
    print("-" * 62)
    for point_count in args.points:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            mesh, _, _, job = write_arm_job(folder, point_count)
            frames = list(range(1, args.frames + 1))
            run(job, frames[:4], str(folder / "warm" / "s.$F4.ply"), MAX_FRAMES_IN_FLIGHT)  # kernels loaded
            seconds: dict[str, list[float]] = {name: [] for name in routes}
            for repeat in range(args.repeats):
                for name, in_flight in routes.items():
                    pattern = str(folder / f"r{repeat}_{name.replace(' ', '_')}" / "s.$F4.ply")
                    seconds[name].append(run(job, frames, pattern, in_flight))
            medians = {name: statistics.median(runs) for name, runs in seconds.items()}
            bounded = medians[f"at most {MAX_FRAMES_IN_FLIGHT}"]
            for name, median in medians.items():
                rate = len(frames) / median
                print(f"{mesh.point_count:>9} | {name:>14} | {median:8.2f} | {rate:8.1f} | {median / bounded:9.2f}")


if __name__ == "__main__":
    main()
