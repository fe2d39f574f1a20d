"""Baking a UsdSkel stage: ``warp_skin`` (``bake_usd``, what ``warp-skin bake`` runs) against OpenUSD's own
``UsdSkel.BakeSkinning`` plus writing its layer, and against usd-core's floor (the same time samples,
computed beforehand, set and written with no skinning at all), in one run.

The scene: one mesh of ``--points`` points, ``--joints`` joints in a chain, ``--frames`` animated frames,
``--influences`` joints a point (built with usd-core as a .usdc). Every row is end to end, file in to
file out: open, flatten, skin every frame, set the samples, write the .usdc; the median of
``--repeats`` runs after one warm-up, each writing a fresh file (the previous one removed first, and
not timed). The clip-writer rows write the point samples as value-clip layers from worker processes
(``bake_usd(clip_writers=N)``), started as the package starts them in a process that has threads.

    python benchmarks/bench_usdskel.py                       # 1M points, 64 joints, 48 frames
    python benchmarks/bench_usdskel.py --points 200000 --device cuda:0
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


def build_scene(path: Path, point_count: int, joint_count: int, frames: int, influences: int) -> Path:
    """A chain of joints up a grid of points, every joint rotating every frame."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    rng = np.random.default_rng(3)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    UsdSkel.Root.Define(stage, "/Crowd")
    skeleton = UsdSkel.Skeleton.Define(stage, "/Crowd/Skel")
    names = ["j0"]
    for i in range(1, joint_count):
        names.append(f"{names[-1]}/j{i}")
    spacing = 10.0 / joint_count
    local = [Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 0 if i == 0 else spacing, 0)) for i in range(joint_count)]
    world = [Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, i * spacing, 0)) for i in range(joint_count)]
    skeleton.CreateJointsAttr(names)
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
    animation = UsdSkel.Animation.Define(stage, "/Crowd/Skel/Anim")
    animation.CreateJointsAttr(names)
    translations = Vt.Vec3fArray([Gf.Vec3f(0, 0 if i == 0 else spacing, 0) for i in range(joint_count)])
    for frame in range(1, frames + 1):
        animation.CreateTranslationsAttr().Set(translations, frame)
        quats = [
            Gf.Quatf(Gf.Rotation(Gf.Vec3d(*rng.normal(size=3)).GetNormalized(), float(rng.uniform(-8, 8))).GetQuat())
            for _ in range(joint_count)
        ]
        animation.CreateRotationsAttr().Set(Vt.QuatfArray(quats), frame)
        animation.CreateScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * joint_count), frame)
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    side = int(np.ceil(np.sqrt(point_count)))
    xs, ys = np.meshgrid(np.linspace(-1, 1, side), np.linspace(0, 10, side))
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(side * side)], axis=1)[:point_count]
    index = np.arange(side * side).reshape(side, side)
    quads = np.stack([index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]], axis=-1).reshape(-1, 4)
    quads = quads[(quads < point_count).all(axis=1)]
    mesh = UsdGeom.Mesh.Define(stage, "/Crowd/Skin")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(quads), 4, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
    nearest = np.clip((points[:, 1] / 10.0 * joint_count).astype(int), 0, joint_count - 1)
    indices = np.clip(nearest[:, None] + (np.arange(influences) - influences // 2)[None, :], 0, joint_count - 1)
    weights = rng.uniform(0.2, 1.0, size=indices.shape)
    weights /= weights.sum(axis=1, keepdims=True)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateJointIndicesPrimvar(False, influences).Set(
        Vt.IntArray.FromNumpy(indices.reshape(-1).astype(np.int32))
    )
    binding.CreateJointWeightsPrimvar(False, influences).Set(
        Vt.FloatArray.FromNumpy(weights.reshape(-1).astype(np.float32))
    )
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    stage.GetRootLayer().Save()
    return path


def run_usdskel(source: Path, output: Path) -> None:
    """OpenUSD's way: flatten, BakeSkinning, write the layer."""
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(Usd.Stage.Open(str(source)).Flatten())
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.GetRootLayer().Export(str(output))


def run_floor(source: Path, output: Path, frames: list, samples) -> None:
    """usd-core's floor: flatten, the (already computed) numpy frames through Vt.Vec3fArray.FromNumpy
    and Set, their extents, write the layer: no skinning."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.Open(Usd.Stage.Open(str(source)).Flatten())
    geometry = UsdGeom.Mesh(stage.GetPrimAtPath("/Crowd/Skin"))
    points, extent = geometry.GetPointsAttr(), geometry.GetExtentAttr()
    for frame, array in zip(frames, samples, strict=True):
        values = Vt.Vec3fArray.FromNumpy(array)
        points.Set(values, frame)
        extent.Set(UsdGeom.PointBased.ComputeExtent(values), frame)
    stage.GetRootLayer().Export(str(output))


def median_seconds(run, output: Path, repeats: int) -> float:
    times = []
    for attempt in range(repeats + 1):
        if output.exists():
            output.unlink()
        start = time.perf_counter()
        run()
        if attempt:  # the first is the warm-up
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--joints", type=int, default=64)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--influences", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--folder", help="where the scene and outputs go (default: a temporary folder)")
    cores = min(16, os.cpu_count() or 1)
    parser.add_argument("--clip-writers", type=int, nargs="*", default=sorted({4, cores}),
                        help="a bake_usd(clip_writers=N) row each N (default 4 and the cores, to 16)")  # fmt: skip
    args = parser.parse_args()

    from pxr import Usd, UsdGeom

    from warp_skin.pipeline.bake import bake_usd

    with tempfile.TemporaryDirectory(dir=args.folder) as temporary:
        folder = Path(temporary)
        source = build_scene(folder / "scene.usdc", args.points, args.joints, args.frames, args.influences)
        ours_out, usd_out, floor_out = folder / "ours.usdc", folder / "usdskel.usdc", folder / "floor.usdc"
        ours = median_seconds(lambda: bake_usd(source, ours_out, device=args.device), ours_out, args.repeats)
        clipped = {}
        for writers in args.clip_writers:
            clips_out = folder / f"clips{writers}.usdc"
            clipped[writers] = median_seconds(
                lambda w=writers, o=clips_out: bake_usd(source, o, device=args.device, clip_writers=w), clips_out,
                args.repeats,
            )  # fmt: skip
        usdskel = median_seconds(lambda: run_usdskel(source, usd_out), usd_out, args.repeats)
        baked = Usd.Stage.Open(str(usd_out if usd_out.exists() else ours_out))
        attribute = UsdGeom.Mesh(baked.GetPrimAtPath("/Crowd/Skin")).GetPointsAttr()
        frames = attribute.GetTimeSamples()
        samples = [np.array(attribute.Get(f), dtype=np.float32) for f in frames]
        floor = median_seconds(lambda: run_floor(source, floor_out, frames, samples), floor_out, args.repeats)
        size = ours_out.stat().st_size if ours_out.exists() else 0
        if not ours_out.exists():
            bake_usd(source, ours_out, device=args.device)
            size = ours_out.stat().st_size

    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(
        f"\nbake of {args.points:,} points, {args.joints} joints, {len(frames)} frames, K={args.influences} "
        f"({size / 1e6:.0f} MB out); {machine}; device {args.device}; medians of {args.repeats} after a warm-up"
    )
    print(f"{'':40} | {'seconds':>8} | {'x ours':>7}")
    for name, seconds in (
        ("warp_skin bake_usd", ours),
        *((f"warp_skin bake_usd, {w} clip writers", t) for w, t in clipped.items()),
        ("UsdSkel.BakeSkinning + Export", usdskel),
        ("usd-core floor (FromNumpy, Set, Export)", floor),
    ):
        print(f"{name:40} | {seconds:8.3f} | {seconds / ours:7.2f}")


if __name__ == "__main__":
    main()
