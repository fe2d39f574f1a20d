"""warp_skin on an NVIDIA GPU: LBS throughput as a fraction of a device-to-device copy, in one run.

Warp arrays in and out (no host copies). Each row is the median of CUDA-event timings after warm-up, for
a plain ``Deformer.deform`` call and for the same call replayed from a captured CUDA graph. "Effective"
bandwidth counts the bytes a point must move at least: its rest position, K indices and K weights read,
its deformed position written (56 bytes at K = 4); the copy column is ``wp.copy`` of a buffer of the same
total size (read + write), measured in the same run.

    python benchmarks/bench_cuda.py --sizes 1000000 4000000 16000000 --poses 64
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
from bench_lbs import make_rig

import warp_skin as ws
from warp_skin import _runtime


def cuda_median_ms(wp, run, device, warmup=5, repeats=21) -> float:
    for _ in range(warmup):
        run()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        start = wp.Event(device, enable_timing=True)
        end = wp.Event(device, enable_timing=True)
        wp.record_event(start)
        run()
        wp.record_event(end)
        wp.synchronize_event(end)
        times.append(wp.get_event_elapsed_time(start, end))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000_000, 4_000_000, 16_000_000])
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--regions", type=int, default=64)
    parser.add_argument("--poses", type=int, default=64, help="poses for the many-poses row at 1M points")
    parser.add_argument("--device", default="cuda:0")
    args = parser.parse_args()

    wp = _runtime.init_warp()
    device = wp.get_device(args.device)
    print(f"device: {device.name} ({device}), warp {wp.config.version}; K={args.influences}, R={args.regions}")
    bytes_per_point = 12 + 8 * args.influences + 12
    header = (
        f"{'points':>10} {'poses':>5} | {'deform ms':>9} {'GB/s':>7} | {'graph ms':>8} {'GB/s':>7} | "
        f"{'copy GB/s':>9} | {'graph/copy':>10} | {'Gpts/s':>7}"
    )
    print(header)
    print("-" * len(header))
    rows = [(n, 1) for n in args.sizes] + ([(1_000_000, args.poses)] if args.poses else [])
    for n, pose_count in rows:
        capture, points, xforms = make_rig(n, args.influences, args.regions)
        deformer = ws.Deformer(capture, points, device=device)
        rng = np.random.default_rng(2)
        poses = np.broadcast_to(xforms, (pose_count, *xforms.shape)) * rng.uniform(0.95, 1.05, (pose_count, 1, 1, 1))
        poses_wp = wp.array(np.ascontiguousarray(poses, dtype=np.float32), dtype=wp.mat44, device=device)
        plain = cuda_median_ms(wp, lambda d=deformer, x=poses_wp: d.deform(x), device)
        # Capture one call (its output buffer already exists, so the graph allocates nothing) and replay it.
        deformer.deform(poses_wp)
        with wp.ScopedCapture(device=device) as capture_scope:
            deformer.deform(poses_wp)
        graph = capture_scope.graph
        graphed = cuda_median_ms(wp, lambda g=graph: wp.capture_launch(g), device)
        total_bytes = bytes_per_point * n * pose_count
        source = wp.empty(total_bytes // 4 // 2, dtype=wp.float32, device=device)
        target = wp.empty_like(source)
        copy_ms = cuda_median_ms(wp, lambda s=source, t=target: wp.copy(t, s), device)
        copy_gbs = 2 * source.capacity / copy_ms / 1e6
        plain_gbs, graph_gbs = total_bytes / plain / 1e6, total_bytes / graphed / 1e6
        print(
            f"{n:>10} {pose_count:>5} | {plain:9.3f} {plain_gbs:7.0f} | {graphed:8.3f} {graph_gbs:7.0f} | "
            f"{copy_gbs:9.0f} | {graph_gbs / copy_gbs:9.0%} | {n * pose_count / graphed / 1e6:7.2f}"
        )
        del deformer, source, target, poses_wp
    # Correctness on the device against the CPU path, same inputs.
    capture, points, xforms = make_rig(100_000, args.influences, args.regions)
    gpu = ws.deform(points, capture, xforms, device=device)
    cpu = ws.deform(points, capture, xforms, device="cpu")
    print(f"\nmax |cuda - cpu| on 100k points: {np.abs(gpu - cpu).max():.2e}")


if __name__ == "__main__":
    main()
