"""Linear blend skinning throughput: warp_skin against numpy, PyTorch and OpenUSD's UsdSkel, in one run.

Every contender deforms the same random rig (K influences per point, R regions, transforms with scale)
from host arrays to host arrays, except the CUDA rows, which stay on the device (Warp arrays in and out).
Each cell is the median of ``--repeats`` timed runs after ``--warmup`` untimed ones. Optional
contenders (torch, usd-core: ``pip install -e .[bench]``) are skipped with a note when missing.

    python benchmarks/bench_lbs.py                       # N = 10k, 100k, 1M
    python benchmarks/bench_lbs.py --sizes 10000 100000 1000000 4000000 --poses 64
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

import warp_skin as ws
from warp_skin import _runtime

BYTES_PER_POINT = 12 + 4 * 4 + 4 * 4 + 12  # rest point, K=4 indices and weights, deformed point


def median_seconds(run, warmup: int, repeats: int, sync=None) -> float:
    for _ in range(warmup):
        run()
    if sync:
        sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        if sync:
            sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def make_rig(n: int, k: int, r: int, seed: int = 0, mesh_order: bool = False):
    """A random capture of n points (each K distinct regions of R), rest points and posed transforms.

    ``mesh_order``: the points sorted by their regions, so neighbours share influences as on a real mesh
    (runs of about n / 4096 points); otherwise every point draws its regions at random (the worst case
    for the gather of blend matrices).
    """
    rng = np.random.default_rng(seed)
    indices = np.stack([rng.choice(r, size=k, replace=False) for _ in range(min(n, 4096))])
    indices = indices[rng.integers(0, len(indices), n)].astype(np.int32)
    if mesh_order:
        indices = indices[np.lexsort(indices.T[::-1])]
    weights = rng.random((n, k)).astype(np.float32)
    weights /= weights.sum(axis=1, keepdims=True)

    def affine():
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        m = np.eye(4)
        m[:3, :3] = q * rng.uniform(0.8, 1.2, size=3)[:, None]
        m[3, :3] = rng.normal(size=3)
        return m

    rest_inverse = np.stack([np.linalg.inv(affine()) for _ in range(r)])
    pairs = np.empty((n, 2 * k), dtype=np.float32)
    pairs[:, 0::2], pairs[:, 1::2] = indices, weights
    data = np.concatenate([rest_inverse.reshape(r, 16), np.ones((r, 4))], axis=1).reshape(-1)
    capture = ws.Capture.from_attributes(pCapt=pairs, pCaptPath=[f"b{i}/cregion 0" for i in range(r)], pCaptData=data)
    points = rng.normal(size=(n, 3)).astype(np.float32)
    xforms = np.stack([affine() for _ in range(r)])
    return capture, points, xforms


def numpy_lbs(points, indices, weights, skin):
    """Vectorized numpy LBS: per influence slot, gather each point's 3x4 and accumulate."""
    out = np.zeros_like(points)
    for k in range(indices.shape[1]):
        m = skin[indices[:, k]]
        out += weights[:, k, None] * (np.einsum("ni,nij->nj", points, m[:, :3, :3]) + m[:, 3, :3])
    return out


def torch_contender(points, capture, skin, threads):
    """PyTorch dense LBS as smplx does it: dense (N, R) weights, T = W @ A, p' = T p."""
    import torch

    torch.set_num_threads(threads)
    n, r = capture.point_count, capture.region_count
    dense = torch.zeros((n, r), dtype=torch.float32)
    dense.scatter_add_(1, torch.from_numpy(capture.indices.astype(np.int64)), torch.from_numpy(capture.weights))
    homogeneous = torch.from_numpy(np.concatenate([points, np.ones((n, 1), np.float32)], axis=1))
    skin_t = torch.from_numpy(skin.astype(np.float32))

    def run():
        with torch.no_grad():
            blended = (dense @ skin_t.reshape(r, 16)).reshape(n, 4, 4)
            return torch.einsum("ni,nij->nj", homogeneous, blended)[:, :3].numpy()

    return run


def usdskel_contender(points, capture, skin, repeats):
    from pxr import Gf, UsdSkel, Vt

    joint_xforms = Vt.Matrix4dArray.FromNumpy(skin)
    indices = Vt.IntArray.FromNumpy(capture.indices.reshape(-1))
    weights = Vt.FloatArray.FromNumpy(capture.weights.reshape(-1))
    k = capture.max_influences
    # SkinPointsLBS works in place: fresh copies are made before timing, so only skinning is timed.
    copies = [Vt.Vec3fArray.FromNumpy(points) for _ in range(repeats + 2)]

    def run():
        UsdSkel.SkinPointsLBS(Gf.Matrix4d(1.0), joint_xforms, indices, weights, k, copies.pop())

    return run


def fmt_ms(seconds):
    return f"{seconds * 1e3:9.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--regions", type=int, default=64)
    parser.add_argument("--poses", type=int, default=16, help="poses for the many-poses row (0: skip)")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="CPU threads for warp_skin and torch")
    parser.add_argument("--skip", nargs="*", default=[], help="contenders to skip: numpy torch usdskel cuda")
    parser.add_argument("--scaling", action="store_true", help="also print warp_skin's per-call cost for small N")
    args = parser.parse_args()

    wp = _runtime.init_warp()
    have_cuda = wp.get_cuda_device_count() > 0 and "cuda" not in args.skip
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}, warp {wp.config.version}"
    )
    if have_cuda:
        print(f"cuda: {wp.get_device('cuda:0').name}")
    print(
        f"K={args.influences} influences, R={args.regions} regions; median of {args.repeats} after {args.warmup} "
        f"warm-up runs; times in ms; 'x' columns = contender time / warp_skin all-cores time\n"
    )

    contenders = ["warp 1 thread", f"warp {args.threads} threads"]
    notes = []
    try:
        import torch

        contenders.append(f"torch {args.threads} thr")
        notes.append(f"torch {torch.__version__}")
    except ImportError:
        notes.append("torch not installed: pip install torch (or .[bench])")
    try:
        import pxr  # noqa: F401

        contenders.append("UsdSkel C++")
    except ImportError:
        notes.append("usd-core not installed: pip install usd-core (or .[bench])")
    contenders.append("numpy")
    if have_cuda:
        contenders += ["cuda"]  # Warp arrays in and out; graphs and bandwidth: bench_cuda.py
    contenders = [c for c in contenders if c.split()[0].lower() not in args.skip]

    header = f"{'points':>9} | " + " | ".join(f"{c:>14}" for c in contenders) + " | Mpts/s best CPU"
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        capture, points, xforms = make_rig(n, args.influences, args.regions)
        skin = capture.rest_inverse @ xforms
        results = {}
        deformer_one = ws.Deformer(capture, points, device="cpu", threads=1)
        deformer_all = ws.Deformer(capture, points, device="cpu", threads=args.threads)
        results["warp 1 thread"] = median_seconds(lambda d=deformer_one: d.deform(xforms), args.warmup, args.repeats)
        results[f"warp {args.threads} threads"] = median_seconds(
            lambda d=deformer_all: d.deform(xforms), args.warmup, args.repeats
        )
        reference = deformer_all.deform(xforms)
        for name in contenders:
            if name.startswith("torch"):
                run = torch_contender(points, capture, skin, args.threads)
                assert np.allclose(run(), reference, atol=1e-3)
                results[name] = median_seconds(run, args.warmup, args.repeats)
            elif name == "UsdSkel C++":
                results[name] = median_seconds(
                    usdskel_contender(points, capture, skin, args.warmup + args.repeats), args.warmup, args.repeats
                )
            elif name == "numpy":
                indices = np.where(capture.indices >= 0, capture.indices, 0)
                run = lambda: numpy_lbs(points, indices, capture.weights, skin)  # noqa: E731
                assert np.allclose(run(), reference, atol=1e-3)
                results[name] = median_seconds(run, min(args.warmup, 1), max(3, args.repeats // 3))
            elif name == "cuda":
                device_deformer = ws.Deformer(capture, points, device="cuda:0")
                xforms_wp = wp.array(xforms.astype(np.float32), dtype=wp.mat44, device="cuda:0")
                results[name] = median_seconds(
                    lambda d=device_deformer, x=xforms_wp: d.deform(x), args.warmup, args.repeats, wp.synchronize
                )
        base = results[f"warp {args.threads} threads"]
        cells = []
        for name in contenders:
            if name not in results:
                cells.append(f"{'-':>14}")
            elif name == f"warp {args.threads} threads":
                cells.append(f"{fmt_ms(results[name])}     ")
            else:
                cells.append(f"{fmt_ms(results[name])} {results[name] / base:4.1f}x")
        print(f"{n:>9} | " + " | ".join(cells) + f" | {n / base / 1e6:8.1f}")

    if args.poses:
        n = args.sizes[-1]
        capture, points, xforms = make_rig(n, args.influences, args.regions)
        rng = np.random.default_rng(1)
        poses = xforms[None] * rng.uniform(0.9, 1.1, size=(args.poses, 1, 1, 1))
        poses[:, :, :, 3] = xforms[None, :, :, 3]
        deformer = ws.Deformer(capture, points, device="cpu", threads=args.threads)
        batched = median_seconds(lambda: deformer.deform(poses), 1, max(3, args.repeats // 3))
        looped = median_seconds(lambda: [deformer.deform(p) for p in poses], 1, max(3, args.repeats // 3))
        print(
            f"\nmany poses, CPU {args.threads} threads, {args.poses} poses x {n} points: one batched call "
            f"{batched * 1e3:.1f} ms ({args.poses * n / batched / 1e6:.1f} Mpts/s), a loop of single calls "
            f"{looped * 1e3:.1f} ms ({looped / batched:.2f}x)"
        )
    print_floor(args)
    if args.scaling:
        print_scaling(args)
    if notes:
        print("\nnotes: " + "; ".join(notes))


def print_floor(args) -> None:
    """The largest size against the memory floor: each storage, 1 and all threads, into a reused output
    (``out=``), as a ratio to ``numpy.copyto`` of 28 bytes a point (28 read + 28 written: the 56 bytes a
    point float32 skinning moves at K = 4) and to UsdSkel."""
    n = args.sizes[-1]
    capture, points, xforms = make_rig(n, args.influences, args.regions)
    source = np.ones(n * 7, dtype=np.float32)  # 28 bytes a point
    target = np.empty_like(source)
    copy = median_seconds(lambda: np.copyto(target, source), args.warmup, args.repeats * 2)
    usdskel = None
    try:
        skin = capture.rest_inverse @ xforms
        usdskel = median_seconds(
            usdskel_contender(points, capture, skin, args.warmup + args.repeats), args.warmup, args.repeats
        )
    except ImportError:
        pass
    print(
        f"\nthe memory floor, {n} points, K={args.influences}, R={args.regions}: numpy.copyto of 28 B/pt "
        f"{copy * 1e3:.2f} ms" + (f"; UsdSkel {usdskel * 1e3:.2f} ms" if usdskel else "")
    )
    print(f"{'storage':>8} {'B/pt':>5} | {'1 thread ms':>11} {'x copy':>6} | {f'{args.threads} threads ms':>11} "
          f"{'x copy':>6} | {'UsdSkel/this':>12}")  # fmt: skip
    out = np.empty((n, 3), dtype=np.float32)
    for storage in ("full", "auto", "unorm16", "float16"):
        cells = []
        for threads in (1, args.threads):
            deformer = ws.Deformer(capture, points, device="cpu", threads=threads, storage=storage)
            seconds = median_seconds(lambda d=deformer: d.deform(xforms, out=out), args.warmup, args.repeats)
            cells.append(seconds)
            deformer.close()
        index_bytes = {"int32": 4, "uint16": 2, "uint8": 1}[deformer.storage[0]]
        weight_bytes = 4 if deformer.storage[1] == "float32" else 2
        point_bytes = 24 + args.influences * (index_bytes + weight_bytes)
        versus = f"{usdskel / cells[1]:11.1f}x" if usdskel else f"{'-':>12}"
        print(
            f"{storage:>8} {point_bytes:>5} | {cells[0] * 1e3:11.2f} {cells[0] / copy:5.2f}x | "
            f"{cells[1] * 1e3:11.2f} {cells[1] / copy:5.2f}x | {versus}"
        )


def print_scaling(args) -> None:
    """Per-call time and time per point for small meshes: where the fixed cost of a call dominates."""
    print(
        "\nscaling (warp_skin CPU, numpy in and out): below the N where ns/point stops falling, the fixed cost "
        "of a call (launch, transform upload, output allocation) dominates"
    )
    print(f"{'points':>9} | {'1 thread us':>11} {'ns/pt':>7} | {f'{args.threads} threads us':>11} {'ns/pt':>7}")
    for n in (100, 1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000):
        capture, points, xforms = make_rig(n, args.influences, args.regions)
        cells = []
        for threads in (1, args.threads):
            deformer = ws.Deformer(capture, points, device="cpu", threads=threads)
            seconds = median_seconds(lambda d=deformer: d.deform(xforms), args.warmup, max(args.repeats, 15))
            cells.append(f"{seconds * 1e6:11.1f} {seconds / n * 1e9:7.1f}")
        print(f"{n:>9} | " + " | ".join(cells))


if __name__ == "__main__":
    main()
