"""Mesh file speed: read and write a skinned mesh as .bgeo.sc, .bgeo, .geo, OBJ, PLY and NPZ, in one run.

The mesh is a grid of ``--points`` points (two triangles a grid square, so about 2 x points triangles)
with a capture of ``--influences`` slots a point. Every format is written with ``ws.save_mesh`` (the
Houdini ones with the capture as ``boneCapture``) and read with ``ws.load_mesh``; the baseline is
``np.save`` / ``np.load`` of the same arrays (points, triangles, capture indices and weights) in one
uncompressed ``.npz``. Each cell is the median of ``--repeats`` runs after one warm-up; MB/s counts the
file's bytes.

    python benchmarks/bench_io.py                    # 1M points, 2M triangles, K = 4
    python benchmarks/bench_io.py --points 200000 --skip obj
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import warp_skin as ws


def grid_mesh(point_count: int, influences: int, regions: int = 64, seed: int = 0):
    side = int(np.sqrt(point_count))
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side), indexing="ij")
    points = np.stack([u.ravel(), np.sin(6 * u.ravel()) * 0.1, v.ravel()], axis=1)
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    rng = np.random.default_rng(seed)
    indices = np.argsort(rng.random((len(points), regions)), axis=1)[:, :influences].astype(np.int32)
    weights = rng.random((len(points), influences)).astype(np.float32)
    weights /= weights.sum(axis=1, keepdims=True)
    capture = ws.Capture(
        indices=indices,
        weights=weights,
        paths=[f"bone{i}/cregion 0" for i in range(regions)],
        rest_inverse=np.tile(np.eye(4), (regions, 1, 1)),
        region_shapes=np.ones((regions, 4)),
        skel_root="/obj",
    )
    return ws.Mesh(points=points, faces=faces.astype(np.int64)), capture


def median_seconds(run, repeats: int) -> float:
    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip", nargs="*", default=[], help="formats to skip: bgeo.sc bgeo geo obj ply npz")
    args = parser.parse_args()

    mesh, capture = grid_mesh(args.points, args.influences)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy "
        f"{np.__version__}; {mesh.point_count} points, {len(mesh.faces)} triangles, K={capture.max_influences}; "
        f"median of {args.repeats} after one warm-up"
    )
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        baseline = folder / "arrays.npz"
        arrays = dict(
            points=mesh.points.astype(np.float32),
            faces=mesh.faces.astype(np.int32),
            indices=capture.indices,
            weights=capture.weights,
        )

        def save_arrays():
            np.savez(baseline, **arrays)

        def load_arrays():
            with np.load(baseline) as data:
                return {k: data[k] for k in data.files}

        write = median_seconds(save_arrays, args.repeats)
        read = median_seconds(load_arrays, args.repeats)
        rows.append(("np.save/np.load", baseline.stat().st_size, write, read))
        first_houdini = None
        for suffix in ("bgeo.sc", "bgeo", "geo", "ply", "obj"):
            if suffix in args.skip:
                continue
            path = folder / f"mesh.{suffix}"
            if suffix in ("bgeo.sc", "bgeo", "geo"):
                source = mesh if first_houdini is None else first_houdini

                def save(p=path, s=source):
                    ws.save_mesh(p, s, capture=capture if s is mesh else None)
            else:

                def save(p=path):
                    ws.save_mesh(p, mesh)

            write = median_seconds(save, args.repeats)
            read = median_seconds(lambda p=path: ws.load_mesh(p), args.repeats)
            if suffix == "bgeo.sc":
                first_houdini = ws.load_mesh(path)
                assert first_houdini.capture.region_count == capture.region_count
            rows.append((suffix, path.stat().st_size, write, read))
        if "npz" not in args.skip:
            path = folder / "capture.npz"
            write = median_seconds(lambda: ws.save_capture(capture, path), args.repeats)
            read = median_seconds(lambda: ws.load_capture(path), args.repeats)
            rows.append(("capture .npz", path.stat().st_size, write, read))

    base_write, base_read = rows[0][2], rows[0][3]
    ply = next((r for r in rows if r[0] == "ply"), None)
    print()
    print(f"{'format':>16} | {'MB':>7} | {'write s':>8} {'MB/s':>7} {'x np':>6} | {'read s':>7} {'MB/s':>7} {'x np':>6}"
          f" | {'read x PLY':>10}")  # fmt: skip
    print("-" * 92)
    for name, size, write, read in rows:
        mb = size / 1e6
        vs_ply = f"{read / ply[3]:9.2f}x" if ply else ""
        print(
            f"{name:>16} | {mb:7.1f} | {write:8.3f} {mb / write:7.0f} {write / base_write:5.1f}x | "
            f"{read:7.3f} {mb / read:7.0f} {read / base_read:5.1f}x | {vs_ply:>10}"
        )


if __name__ == "__main__":
    main()
