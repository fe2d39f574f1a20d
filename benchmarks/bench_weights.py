"""Weight tools at 1M points: limit, prune, normalize, smooth, mirror and transfer, in one run.

The mesh is a ``--points`` grid (two triangles a square) in the x-z plane, symmetric about x = 0, with a
capture of ``--influences`` slots over ``--regions`` regions named in left/right pairs. ``transfer`` moves
the weights onto the same grid lifted by a bump, a tenth of whose points lie past the match distance and
are inpainted. Each cell is the median of ``--repeats`` runs after one warm-up (the warm-up compiles the
kernels); the device is ``--device``. On the CPU, smooth and mirror run in point chunks on every core
the process may use, and again on one thread (``threads=1``) in the same run, their ratio the last
column.

    python benchmarks/bench_weights.py                     # 1M points, 32 regions, K = 4
    python benchmarks/bench_weights.py --points 200000 --device cuda:0
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
from bench_io import median_seconds  # the same median as the other tables

import warp_skin as ws
from warp_skin.device import weights
from warp_skin.model.capture import top_pairs


def grid(point_count: int):
    side = int(np.sqrt(point_count))
    u, v = np.meshgrid(np.linspace(-1, 1, side), np.linspace(0, 2, side), indexing="ij")
    points = np.stack([u.ravel(), np.zeros(side * side), v.ravel()], axis=1)
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return points, faces


def capture_of(points: np.ndarray, regions: int, influences: int, seed: int = 0) -> ws.Capture:
    """Weights from the nearest of ``regions`` centres (half on each side, mirror images), K per point."""
    rng = np.random.default_rng(seed)
    half = regions // 2
    right = np.c_[rng.uniform(0.1, 1, half), np.zeros(half), rng.uniform(0, 2, half)]
    centres = np.concatenate([right, right * [-1, 1, 1]])
    paths = [f"R_bone{i}/cregion 0" for i in range(half)] + [f"L_bone{i}/cregion 0" for i in range(half)]
    dense = np.empty((len(points), regions), dtype=np.float32)
    for start in range(0, len(points), 1 << 16):
        chunk = points[start : start + (1 << 16)]
        d = np.linalg.norm(chunk[:, None, :] - centres[None], axis=2)
        dense[start : start + len(chunk)] = 1.0 / np.maximum(d, 1e-3) ** 4
    indices, weights_ = top_pairs(dense, influences)
    rest = np.tile(np.eye(4), (regions, 1, 1))
    return ws.Capture(
        indices=indices, weights=weights_, paths=paths, rest_inverse=rest, region_shapes=np.ones((regions, 4))
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--regions", type=int, default=32)
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=10, help="smoothing steps")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    points, faces = grid(args.points)
    capture = capture_of(points, args.regions, args.influences)
    lifted = points.copy()
    bump = np.linalg.norm(points[:, [0, 2]] - [0.5, 1.0], axis=1) < 0.36  # about a tenth of the grid
    lifted[bump, 1] += 0.5
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, device "
        f"{args.device}; {len(points)} points, {len(faces)} triangles, {args.regions} regions, K={args.influences}; "
        f"median of {args.repeats} after one warm-up"
    )
    cpu = args.device == "cpu"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    rows = [
        ("limit K=2", lambda: weights.limit(capture, 2)),
        ("prune 0.1", lambda: weights.prune(capture, 0.1)),
        ("normalize", lambda: weights.normalize(capture)),
        (f"smooth x{args.iterations}", lambda: weights.smooth(capture, faces, iterations=args.iterations,
                                                             device=args.device)),
        ("mirror x", lambda: weights.mirror(capture, points, axis="x", device=args.device)),
        *(
            [
                row
                for threads in (1, 2)
                for row in (
                    (f"smooth x{args.iterations}, {threads} thread{'s' * (threads > 1)}",
                     lambda threads=threads: weights.smooth(capture, faces, iterations=args.iterations, device="cpu",
                                                            threads=threads)),
                    (f"mirror x, {threads} thread{'s' * (threads > 1)}",
                     lambda threads=threads: weights.mirror(capture, points, axis="x", device="cpu", threads=threads)),
                )
            ]
            if cpu
            else []
        ),
        (f"transfer ({bump.mean():.0%} inpainted)",
         lambda: weights.transfer(points, faces, capture, lifted, faces, max_distance=0.05, device=args.device)),
    ]  # fmt: skip
    print()
    print(f"{'tool':>30} | {'seconds':>8} | {'M points/s':>10} | {f'x the {cores} threads':>16}")
    print("-" * 74)
    timed = {}
    for name, run in rows:
        timed[name] = seconds = median_seconds(run, args.repeats)
        every = timed.get(name.rsplit(", ", 1)[0]) if name.endswith(("thread", "threads")) else None
        ratio = f"{seconds / every:15.2f}x" if every else ""  # the 1- and 2-thread runs against every core
        print(f"{name:>30} | {seconds:8.3f} | {len(points) / seconds / 1e6:10.2f} | {ratio:>16}")


if __name__ == "__main__":
    main()
