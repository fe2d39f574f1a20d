"""Crowds: N instances of RobotExpressive's four skinned meshes (2,216 points, 43 joints each) deformed
by one Crowd call against N x 4 separate Deformer calls, in one run.

Each instance plays the Wave clip at its own time. Host arrays in and out on the CPU; on CUDA the same,
plus a column with the crowd's concatenated transforms already on the device and the output kept there
in one array (``Crowd.deform(warp_array, out=..., split=False)``: 4,000 Warp views would cost more Python
than the deformation). Each cell is the median of ``--repeats`` timed runs after warm-up; the
correctness of the crowd against the separate calls is checked before timing.

    python benchmarks/bench_crowd.py --instances 1000
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np
from bench_lbs import median_seconds

import warp_skin as ws
from warp_skin import _runtime

ROBOT = Path(__file__).resolve().parents[2] / "shared" / "assets" / "RobotExpressive.glb"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--asset", default=str(ROBOT))
    parser.add_argument("--devices", nargs="+", default=None, help="default: cpu, and cuda:0 when present")
    args = parser.parse_args()

    wp = _runtime.init_warp()
    asset = ws.load_gltf(args.asset)
    meshes = asset.meshes
    rng = np.random.default_rng(0)
    times = rng.uniform(0.0, asset.durations["Wave"], args.instances)
    members = [mesh for _ in times for mesh in meshes]
    poses = [mesh.region_xforms("Wave", t) for t in times for mesh in meshes]
    points = sum(len(m.rest_points) for m in members)
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() else []))
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, warp {wp.config.version}; "
        f"{args.instances} instances x {len(meshes)} meshes = {len(members)} skins, {points:,} points, "
        f"{sum(m.capture.region_count for m in members):,} regions"
    )
    print(f"median of {args.repeats} after {args.warmup} warm-up runs, ms per frame of the whole crowd\n")
    header = (
        f"{'device':>8} | {'separate calls':>14} | {'one Crowd call':>14} | {'speed-up':>8} | {'crowd, on device':>16}"
    )
    print(header)
    print("-" * len(header))
    for device in devices:
        sync = (lambda d=device: wp.synchronize_device(d)) if device != "cpu" else None
        separate = [ws.Deformer(m.capture, m.rest_points, device=device) for m in meshes]
        crowd = ws.Crowd(members, device=device)
        expected = [separate[i % len(meshes)].deform(x) for i, x in enumerate(poses)]
        got = crowd.deform(poses)
        worst = max(float(np.abs(g - e).max()) for g, e in zip(got, expected, strict=True))
        assert worst < 1e-4, worst

        def run_separate():
            for i, x in enumerate(poses):
                separate[i % len(meshes)].deform(x)

        t_separate = median_seconds(run_separate, args.warmup, args.repeats, sync)
        t_crowd = median_seconds(lambda: crowd.deform(poses), args.warmup, args.repeats, sync)
        on_device = "-"
        if device != "cpu":
            concatenated = wp.array(crowd.region_xforms(poses).astype(np.float32), dtype=wp.mat44, device=device)
            out = wp.empty(crowd.point_count, dtype=wp.vec3, device=device)
            t_device = median_seconds(
                lambda: crowd.deform(concatenated, out=out, split=False), args.warmup, args.repeats, sync
            )
            on_device = f"{t_device * 1e3:.3f}"
        print(
            f"{device:>8} | {t_separate * 1e3:14.2f} | {t_crowd * 1e3:14.2f} | {t_separate / t_crowd:7.1f}x | "
            f"{on_device:>16}"
        )
        crowd.close()
        for deformer in separate:
            deformer.close()


if __name__ == "__main__":
    main()
