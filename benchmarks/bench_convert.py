"""``warp-skin convert`` of a many-clip glTF asset: the whole command, and its clip poses evaluated two
ways, in one run.

Rows, each the median of ``--repeats`` after a warm-up:

- the whole command in a fresh process (``python -m warp_skin.cli convert ASSET -o FOLDER``): reading,
  every mesh, capture and pose file written;
- poses per mesh and frame: ``GltfMesh.region_xforms`` for every mesh, clip and frame (the node
  hierarchy walked once for each: how convert evaluated its poses before);
- poses per clip: ``GltfAsset.node_worlds_at`` once a clip, every frame at once, each mesh's joints
  taken from it (what convert runs);
- the pose files alone: the same documents written by ``save_pose``.

    python benchmarks/bench_convert.py
    python benchmarks/bench_convert.py --asset other.glb --fps 30
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from bench_io import median_seconds  # the same median as the other tables (benchmarks/ is on the path)

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT.parent / "shared" / "assets" / "RobotExpressive.glb"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--asset", default=str(ROBOT))
    parser.add_argument("--fps", type=float, default=24.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--clips", type=int, help="time the poses of the first CLIPS clips only (default: all)")
    args = parser.parse_args()
    from warp_skin.io.files import save_pose
    from warp_skin.io.gltf import load_gltf
    from warp_skin.pipeline.animation import GltfSource

    asset = load_gltf(args.asset)
    names = asset.animations[: args.clips] if args.clips else asset.animations
    clips = {clip: GltfSource(asset, clip, args.fps).default_frames() for clip in names}
    frame_count = sum(map(len, clips.values()))
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"{Path(args.asset).name}: {len(asset.meshes)} meshes, {len(clips)} clips, {frame_count} frames at "
        f"{args.fps:g} fps; medians of {args.repeats}"
    )

    def per_mesh_and_frame():
        for mesh in asset.meshes:
            for clip, frames in clips.items():
                for frame in frames:
                    mesh.region_xforms(clip, (frame - 1.0) / args.fps)

    def per_clip():
        for clip, frames in clips.items():
            worlds = asset.node_worlds_at(clip, (np.asarray(frames) - 1.0) / args.fps)
            for mesh in asset.meshes:
                worlds[:, mesh.joint_nodes]

    with tempfile.TemporaryDirectory() as folder:
        documents = []
        for clip, frames in clips.items():
            worlds = asset.node_worlds_at(clip, (np.asarray(frames) - 1.0) / args.fps)
            for m, mesh in enumerate(asset.meshes):
                poses = {
                    f: {"xforms": dict(zip(mesh.capture.paths, x, strict=True))}
                    for f, x in zip(frames, worlds[:, mesh.joint_nodes], strict=True)
                }
                documents.append((Path(folder) / f"{m}.{len(documents)}.pose.json", poses))

        def pose_files():
            for path, poses in documents:
                save_pose(path, {}, frames=poses)

        def whole_command():
            subprocess.run(
                [sys.executable, "-m", "warp_skin.cli", "convert", args.asset, "-o", str(Path(folder) / "out")],
                check=True,
                capture_output=True,
                cwd=ROOT,
            )

        rows = [
            ("warp-skin convert, fresh process", whole_command),
            ("poses per mesh and frame (before)", per_mesh_and_frame),
            ("poses per clip (node_worlds_at)", per_clip),
            ("pose files (save_pose)", pose_files),
        ]
        print(f"{'what':>36} | {'seconds':>8}")
        print("-" * 48)
        seconds = {}
        for name, run in rows:
            seconds[name] = median_seconds(run, args.repeats)
            print(f"{name:>36} | {seconds[name]:8.3f}")
    before, after = seconds[rows[1][0]], seconds[rows[2][0]]
    print(f"poses per clip: {before / after:.0f}x faster than per mesh and frame")


if __name__ == "__main__":
    main()
