"""Deform a built-in tube "arm" through a bending elbow and write OBJ and PLY meshes.

What it shows: the whole warp_skin round trip on generated data (no input files): an OBJ with UV seams is
written and read back with its points in file order, a two-region Houdini capture (upper arm, forearm, the
weights blending across the elbow) is saved as capture attributes, and a Deformer bends the elbow through a
few angles, writing one OBJ and one PLY per pose. Then the arm is captured from its rig file
(examples/arm_rig.json: two bones, capture regions, animation channels) with the Capture SOP's regions and
animated: one PLY per frame, weights as vertex colours; frame 1 (the capture pose) is the rest mesh.
The capture and pose files it writes work with the CLI:

    python examples/deform_arm.py --output-dir out/arm
    cd out/arm && warp-skin deform arm_rest.obj --capture arm_capture.json --pose arm_pose_080.json -o bent.ply
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo
from warp_skin.pipeline.animation import weight_colors

RIG_FILE = Path(__file__).with_name("arm_rig.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=4, help="number of elbow angles from 0 to 120 degrees")
    parser.add_argument("--output-dir", default="out/arm", help="folder for the meshes, capture and poses")
    parser.add_argument("--method", default="linear", choices=ws.METHODS, help="skinning method")
    parser.add_argument("--stage-path", default=None, help="also write the rig animation as a USD point cache here")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        rest_path = out / "arm_rest.obj"
        rest_path.write_text(demo.arm_obj_text())
        mesh = ws.load_mesh(rest_path)
        capture = demo.arm_capture(mesh.points)
        ws.save_capture(capture, out / "arm_capture.json")
        print(
            f"wrote {rest_path} ({mesh.point_count} points) and {out / 'arm_capture.json'} "
            f"({capture.region_count} regions, K={capture.max_influences})"
        )

        deformer = ws.Deformer(capture, mesh.points)
        angles = np.linspace(0.0, 120.0, max(args.num_frames, 1))
        for angle in angles:
            xforms = demo.arm_region_xforms(angle)
            points = deformer.deform(xforms, method=args.method)
            normals = deformer.deform_vectors(mesh.normals, xforms, kind="normal", vector_points=mesh.normal_points)
            stem = out / f"arm_bend_{angle:03.0f}"
            ws.save_mesh(stem.with_suffix(".obj"), mesh, points, normals=normals)
            ws.save_mesh(stem.with_suffix(".ply"), mesh, points, normals=normals)
            ws.save_pose(out / f"arm_pose_{angle:03.0f}.json", dict(zip(capture.paths, xforms, strict=True)))
            wrist = points[-1]
            print(
                f"elbow {angle:5.1f} deg: wrote {stem}.obj and {stem}.ply (last wrist point at "
                f"{wrist[0]:+.3f} {wrist[1]:+.3f} {wrist[2]:+.3f})"
            )

        rig = ws.Rig.load(RIG_FILE)
        rig_capture = ws.capture_regions(mesh.points, rig, max_influences=2)
        ws.save_capture(rig_capture, out / "arm_rig_capture.json")
        first, last = rig.frame_range()
        frames = np.unique(np.round(np.linspace(first, last, max(args.num_frames, 1))))
        colors = weight_colors(rig_capture)
        for frame, points in ws.animate(mesh.points, rig_capture, rig, frames, batch=4):
            path = out / f"arm_rig.{int(frame):04d}.ply"
            ws.save_mesh(path, mesh, points, colors=colors)
            moved = np.abs(points - mesh.points).max()
            print(f"rig frame {frame:6.2f}: wrote {path} (points moved up to {moved:.3f})")

        if args.stage_path:  # needs usd-core (pip install -e ".[usd]")
            all_frames = np.arange(first, last + 1)
            ws.write_usd(
                args.stage_path, mesh, ws.animate(mesh.points, rig_capture, rig, all_frames, batch=8), fps=rig.fps
            )
            print(f"wrote {args.stage_path} ({len(all_frames)} frames at {rig.fps:g} fps)")


if __name__ == "__main__":
    main()
