"""A many-mesh scene a frame: RobotExpressive's 19 meshes through the Wave clip as ``warp-skin animate``
deforms them (``animate_frames``: the meshes joined into one Deformer, one per-point launch a frame)
against a Deformer a mesh (19 calls a batch, the frame joined on the host), in one run.

Both are whole runs: the poses evaluated and checked once (``frame_poses``), the Deformers made, the
frames deformed to host arrays, nothing written; each cell is the median of ``--repeats`` runs over the
clip's frames after warm-up, in ms a frame. The two routes' points
are compared before timing.

    python benchmarks/bench_scene.py
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

import warp_skin as ws
from warp_skin import _runtime
from warp_skin.pipeline.animation import GltfSource, animate_frames
from warp_skin.pipeline.scene import frame_poses

ROBOT = Path(__file__).resolve().parents[2] / "shared" / "assets" / "RobotExpressive.glb"


def per_mesh(source, frames: list, batch: int, normals: bool, device) -> list:
    """The frames as a Deformer a mesh makes them: the poses evaluated once, a Deformer made a mesh, each
    mesh's batch deformed by its own call and the frame joined on the host."""
    poses = frame_poses(source, frames)
    deformers = [ws.Deformer(s.capture, s.mesh.points, device=device, shapes=s.shapes) for s in source.skins]
    for deformer, skin in zip(deformers, source.skins, strict=True):
        deformer.normal_set = deformer.put_vectors(skin.mesh.normals, skin.mesh.normal_points)
    out = []
    for start in range(0, len(poses), batch):
        chunk = poses[start : start + batch]
        parts = []
        for i, (skin, deformer) in enumerate(zip(source.skins, deformers, strict=True)):
            xforms = np.stack([p.xforms[i] for p in chunk])
            options = {}
            if skin.shapes is not None and any(p.shape_weights[i] is not None for p in chunk):
                options["shape_weights"] = np.stack([p.shape_weights[i] for p in chunk])
            if normals:
                parts.append(deformer.deform_with_normals(xforms, deformer.normal_set, **options)[0])
            else:
                parts.append(deformer.deform(xforms, **options))
        out += list(np.concatenate(parts, axis=1))
    for deformer in deformers:
        deformer.close()
    return out


def median_ms(run, frames: int, repeats: int, warmup: int, sync) -> float:
    for _ in range(warmup):
        run()
    times = []
    for _ in range(repeats):
        sync()
        start = time.perf_counter()
        run()
        sync()
        times.append(time.perf_counter() - start)
    return 1000.0 * float(np.median(times)) / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--asset", default=str(ROBOT))
    parser.add_argument("--devices", nargs="+", default=None, help="default: cpu, and cuda:0 when present")
    args = parser.parse_args()

    wp = _runtime.init_warp()
    source = GltfSource(ws.load_gltf(args.asset), "Wave")
    frames = source.default_frames()
    points = sum(skin.mesh.point_count for skin in source.skins)
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() else []))
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, warp {wp.config.version}; "
        f"{len(source.skins)} meshes, {points:,} points, {len(frames)} frames in batches of {args.batch}"
    )
    print(f"median of {args.repeats} after {args.warmup} warm-up runs, ms a frame (host arrays out)\n")
    header = f"{'device':>8} | {'normals':>7} | {'a Deformer a mesh':>17} | {'one Deformer':>12} | {'speed-up':>8}"
    print(header)
    print("-" * len(header))
    for device in devices:
        sync = (lambda d=device: wp.synchronize_device(d)) if device != "cpu" else (lambda: None)
        for normals in (False, True):

            def joined(normals=normals, device=device):
                run = animate_frames(source, frames, batch=args.batch, device=device, normals=normals)
                return [f.points for f in run]

            def separate(normals=normals, device=device):
                return per_mesh(source, frames, args.batch, normals, device)

            np.testing.assert_allclose(np.stack(joined()), np.stack(separate()), atol=1e-5)
            one = median_ms(joined, len(frames), args.repeats, args.warmup, sync)
            many = median_ms(separate, len(frames), args.repeats, args.warmup, sync)
            print(f"{device:>8} | {'on' if normals else 'off':>7} | {many:>17.3f} | {one:>12.3f} | {many / one:>7.2f}x")


if __name__ == "__main__":
    main()
