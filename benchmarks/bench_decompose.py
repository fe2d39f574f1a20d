"""Skinning decomposition: warp_skin's ``decompose`` against Dem Bones (py-dem-bones) on the same caches.

The caches are ``demo.bending_tube``: a tube 2 units long bent by a chain of joints, each point blended
between its two nearest (an exactly skinned motion), and the same with a ripple running down it
(``--wave``, a motion no skinning reproduces). Each row: RMSE over every point of every frame (and as a
fraction of the size), seconds for the whole solve (ours: clustering, rounds, the capture; Dem Bones:
its ``compute``), warm (kernels compiled), one run each. Ours runs at its defaults (30 rounds, Dem Bones'
convergence test, and the stop at an RMSE of ``PRECISION`` of the size), at 30 rounds without that
stop, and at 5; Dem Bones at 30 iterations.

    python benchmarks/bench_decompose.py                                 # 51,200 x 100 x 8 bones
    python benchmarks/bench_decompose.py --rings 1000 --segments 200 --frames 200 --bones 32 --device cuda:0
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from warp_skin import demo
from warp_skin.decomposition.solve import PRECISION, decompose


def rmse(frames, points) -> float:
    return float(np.sqrt(((points - frames) ** 2).sum(axis=2).mean()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rings", type=int, default=400)
    parser.add_argument("--segments", type=int, default=128)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--bones", type=int, default=8)
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--wave", type=float, default=0.0, help="the ripple's height (0: an exactly skinned motion)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-dem-bones", action="store_true", help="leave Dem Bones out (e.g. on the device)")
    args = parser.parse_args()
    rest, faces, frames = demo.bending_tube(args.rings, args.segments, args.bones, args.frames, args.wave)
    size = float(np.linalg.norm(np.ptp(rest, axis=0)))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"{len(rest):,} points x {args.frames} frames, {args.bones} bones, K={args.influences}, wave {args.wave:g} "
        f"(size {size:.3g}); {platform.machine()}, {cores} cores, Python {platform.python_version()}; device "
        f"{args.device}"
    )
    decompose(frames[:3], rest, bones=args.bones, iterations=1, faces=faces, device=args.device)  # compile
    rows = []
    runs = (
        ("warp_skin decompose, defaults", 30, PRECISION),
        ("warp_skin decompose, 30 rounds", 30, 0.0),
        ("warp_skin decompose, 5 rounds", 5, 0.0),
    )
    for label, iterations, precision in runs:
        start = time.perf_counter()
        result = decompose(
            frames, rest, bones=args.bones, max_influences=args.influences, iterations=iterations, faces=faces,
            precision=precision, device=args.device,
        )  # fmt: skip
        rows.append((f"{label} ({len(result.rmse) - 1} run)", time.perf_counter() - start, result.rmse[-1]))
    if not args.no_dem_bones:
        import py_dem_bones

        start = time.perf_counter()
        theirs = py_dem_bones.solve_skinning(
            rest, frames, args.bones, faces=faces, max_influences=args.influences, iterations=30
        )
        seconds = time.perf_counter() - start
        points = np.einsum("bv,fbij,vj->fvi", theirs.weights, theirs.transforms, np.c_[rest, np.ones(len(rest))])
        rows.append(("Dem Bones (py-dem-bones), 30 iterations", seconds, rmse(frames, points[..., :3])))
    reference = rows[-1][1] if not args.no_dem_bones else None
    print(f"{'':44} | {'seconds':>8} | {'RMSE':>9} | {'of size':>8} | {'x Dem Bones':>11}")
    for label, seconds, error in rows:
        ratio = f"{reference / seconds:10.2f}x" if reference else ""
        print(f"{label:44} | {seconds:8.2f} | {error:9.3g} | {error / size:8.2g} | {ratio:>11}")


if __name__ == "__main__":
    main()
