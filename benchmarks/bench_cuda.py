"""warp_skin on an NVIDIA GPU: LBS throughput as a fraction of a device-to-device copy, in one run.

Warp arrays in and out (no host copies). Each row is the median of CUDA-event timings after warm-up, for
a plain ``Deformer.deform`` call and for the same call replayed from a captured CUDA graph, with the two
LBS kernels side by side: ``gather`` (each thread reads its four matrices from global memory, one launch
per pose) and ``staged`` (each block stages its blend matrices in shared memory, up to 16 poses a block);
``*`` marks the one ``Deformer.staged_matrices = None`` (the default) picks for the layout. Influences
are drawn per point at random (the worst
case for the gather) or in mesh order (neighbouring points share regions, as on a real mesh).

Each layout runs with the capture in three storages (``Deformer(storage=...)``): ``full`` (int32
indices, float32 weights), ``auto`` (the default: uint8 indices up to 256 regions, float32 weights,
lossless) and ``unorm16`` (uint8 indices, 16-bit weights).

"Effective" bandwidth counts the bytes the work must move at least: each point's rest position, K
indices and K weights read once (in the storage's types), and its deformed position written once per
pose (56 bytes at K = 4, one pose and full storage; 40 for auto, 32 for unorm16). The copy column is
``wp.copy`` of a buffer as big as 56 bytes a point and pose (read + write), measured in the same run;
"of copy" is effective bandwidth over copy bandwidth.

Each layout's rows are followed by ``reads`` (measured in the same run): a kernel making the
staged kernel's tile load, its 4 x K shared-memory matrix reads (48 bytes an influence and pose) and its
arithmetic for the same indices, writing nothing. Its time is what the kernel takes before its write
stream: where it is near the staged row, the kernel is bound by its shared-memory reads, not by memory.

    python benchmarks/bench_cuda.py --sizes 1000000 4000000 16000000 --poses 64
"""

import argparse
import statistics

import numpy as np
from bench_lbs import make_rig

import warp_skin as ws
from warp_skin import _runtime
from warp_skin.device import skinning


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


def staged_reads_kernel(wp, influence_count: int, capacity: int, pose_chunk: int, points_per_thread: int):
    """The staged kernel's tile load, shared-memory reads and arithmetic with no write: ``moved`` is
    stored only where it exceeds 1e30, which never happens, so the compiler keeps every read."""
    index_vector = wp.types.vector(influence_count, wp.int32)
    weight_vector = wp.types.vector(influence_count, wp.float32)

    def staged_reads(
        rest_points: wp.array(dtype=wp.vec3),
        indices: wp.array(dtype=index_vector),
        weights: wp.array(dtype=weight_vector),
        skin_rows: wp.array2d(dtype=skinning.mat34),
        # outputs
        never: wp.array(dtype=wp.vec3),
    ):
        chunk, block, lane = wp.tid()
        first_pose = chunk * wp.static(pose_chunk)
        rows = wp.tile_load(skin_rows, shape=(pose_chunk, capacity), offset=(first_pose, 0), storage="shared")
        for step in range(wp.static(points_per_thread)):
            point = (block * wp.static(points_per_thread) + step) * wp.block_dim() + lane
            if point < rest_points.shape[0]:
                rest = rest_points[point]
                regions = indices[point]
                point_weights = weights[point]
                rest_h = wp.vec4(rest[0], rest[1], rest[2], 1.0)
                for q in range(wp.static(pose_chunk)):
                    moved = wp.vec3(0.0)
                    for k in range(wp.static(influence_count)):
                        moved += point_weights[k] * (wp.tile_extract(rows, q, regions[k]) @ rest_h)
                    if moved[0] > 1.0e30:
                        never[0] = moved

    return wp.kernel(staged_reads, module="unique", module_options={"enable_backward": False})


def reads_ms(wp, device, capture, points, pose_count: int) -> float:
    """Median ms of :func:`staged_reads_kernel` for this capture over ``pose_count`` poses, launched as the
    staged kernel is (:func:`warp_skin.device.skinning.staged_layout`) and replayed from a CUDA graph."""
    n, k = len(points), capture.max_influences
    capacity, chunk, per_thread = skinning.staged_layout(capture.region_count, pose_count, n)
    kernel = staged_reads_kernel(wp, k, capacity, chunk, per_thread)
    indices = np.ascontiguousarray(np.maximum(capture.indices, 0), dtype=np.int32)
    weights = np.ascontiguousarray(np.maximum(capture.weights, 0), dtype=np.float32)
    rng = np.random.default_rng(3)
    args = [
        wp.array(points, dtype=wp.vec3, device=device),
        wp.array(indices, dtype=wp.types.vector(k, wp.int32), device=device),
        wp.array(weights, dtype=wp.types.vector(k, wp.float32), device=device),
        wp.array(rng.normal(size=(pose_count, capacity, 3, 4)).astype(np.float32), dtype=skinning.mat34, device=device),
        wp.zeros(1, dtype=wp.vec3, device=device),
    ]
    block = skinning.STAGED_BLOCK_DIM
    dim = (-(-pose_count // chunk), -(-n // (block * per_thread)), block)

    def run():
        wp.launch(kernel, dim=dim, inputs=args[:4], outputs=args[4:], block_dim=block, device=device)

    run()  # loaded before the capture
    with wp.ScopedCapture(device=device) as capture_scope:  # replayed as the graph ms column is
        run()
    return cuda_median_ms(wp, lambda g=capture_scope.graph: wp.capture_launch(g), device)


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
    input_bytes = 12 + 8 * args.influences
    k = args.influences
    storage_bytes = {"full": 12 + 8 * k, "auto": 12 + 5 * k, "unorm16": 12 + 3 * k}  # read a point
    header = (
        f"{'points':>10} {'poses':>5} {'influences':>10} {'storage':>7} {'kernel':>6} | {'deform ms':>9} | "
        f"{'graph ms':>8} {'GB/s':>6} | {'copy GB/s':>9} | {'of copy':>7} | {'Gpt/s':>6} | {'gather/staged':>13} | "
        f"{'full/this':>9}"
    )
    print(header)
    print("-" * len(header))
    rows = [(n, 1) for n in args.sizes] + ([(1_000_000, args.poses)] if args.poses > 1 else [])
    for n, pose_count in rows:
        # The copy baseline, once per size: 56 bytes a point and pose, half read and half written.
        source = wp.empty((input_bytes + 12) * n * pose_count // 8, dtype=wp.float32, device=device)
        target = wp.empty_like(source)
        copy_ms = cuda_median_ms(wp, lambda s=source, t=target: wp.copy(t, s), device)
        copy_gbs = 2 * source.capacity / copy_ms / 1e6
        del source, target
        for mesh_order in (False, True):
            capture, points, xforms = make_rig(n, args.influences, args.regions, mesh_order=mesh_order)
            rng = np.random.default_rng(2)
            poses = np.broadcast_to(xforms, (pose_count, *xforms.shape)) * rng.uniform(
                0.95, 1.05, (pose_count, 1, 1, 1)
            )
            poses_wp = wp.array(np.ascontiguousarray(poses, dtype=np.float32), dtype=wp.mat44, device=device)
            full_best = None
            for storage in ("full", "auto", "unorm16"):
                deformer = ws.Deformer(capture, points, device=device, storage=storage)
                layout = (n, pose_count, mesh_order, storage)
                full_best = print_rows(
                    wp, device, deformer, poses_wp, layout, storage_bytes[storage], copy_gbs, full_best
                )
                del deformer
            reads = reads_ms(wp, device, capture, points, pose_count)
            gbs = (storage_bytes["full"] + 12 * pose_count) * n / reads / 1e6
            order = "mesh" if mesh_order else "random"
            print(
                f"{n:>10} {pose_count:>5} {order:>10} {'full':>7} {'reads':>6} | {'':>9} | "
                f"{reads:8.3f} {gbs:6.0f} | "
                f"{copy_gbs:9.0f} | {gbs / copy_gbs:7.0%} | {n * pose_count / reads / 1e6:6.1f} | {'':>13} | "
                f"{full_best / reads:8.2f}x"
            )
            del poses_wp
    # Correctness on the device against the CPU path, same inputs.
    capture, points, xforms = make_rig(100_000, args.influences, args.regions)
    gpu = ws.deform(points, capture, xforms, device=device)
    cpu = ws.deform(points, capture, xforms, device="cpu")
    print(f"\nmax |cuda - cpu| on 100k points: {np.abs(gpu - cpu).max():.2e}")


def print_rows(wp, device, deformer, poses_wp, layout, input_bytes, copy_gbs, full_best):
    """Time the gather and staged kernels for one layout and storage and print their rows; returns the
    full storage's best graphed time (the last column's base)."""
    n, pose_count, mesh_order, storage = layout
    results = {}
    deformer.staged_matrices = None
    default = "staged" if deformer._staged(pose_count) else "gather"
    out = wp.empty((pose_count, n), dtype=wp.vec3, device=device)
    for kernel, staged in (("gather", False), ("staged", True)):
        deformer.staged_matrices = staged
        plain = cuda_median_ms(wp, lambda d=deformer, x=poses_wp, o=out: d.deform(x, out=o), device)
        # Capture one call into the caller's buffer (out=): the graph allocates nothing.
        deformer.deform(poses_wp, out=out)
        with wp.ScopedCapture(device=device) as capture_scope:
            deformer.deform(poses_wp, out=out)
        graph = capture_scope.graph
        graphed = cuda_median_ms(wp, lambda g=graph: wp.capture_launch(g), device)
        results[kernel] = (plain, graphed, out.numpy().copy())
    np.testing.assert_allclose(results["staged"][2], results["gather"][2], rtol=0, atol=1e-4)
    if full_best is None:
        full_best = min(graphed for _, graphed, _ in results.values())
    for kernel, (plain, graphed, _) in results.items():
        gbs = (input_bytes + 12 * pose_count) * n / graphed / 1e6
        mark = "*" if kernel == default else " "
        print(
            f"{n:>10} {pose_count:>5} {'mesh' if mesh_order else 'random':>10} {storage:>7} {kernel:>6}{mark}| "
            f"{plain:9.3f} | {graphed:8.3f} {gbs:6.0f} | {copy_gbs:9.0f} | {gbs / copy_gbs:7.0%} | "
            f"{n * pose_count / graphed / 1e6:6.1f} | {results['gather'][1] / graphed:12.2f}x | "
            f"{full_best / graphed:8.2f}x"
        )
    return full_best


if __name__ == "__main__":
    main()
