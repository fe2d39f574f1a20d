"""Twist a wrist with linear blend skinning and with dual quaternion skinning, side by side.

What it shows: the candy-wrapper artefact. The forearm of the built-in tube arm is twisted about the
arm's own axis; linear blend skinning averages the two regions' matrices across the joint and the tube's
cross-section collapses, while dual quaternion skinning blends the rotations and keeps the radius. For
each twist angle it writes the LBS result, the DQS result and a 50/50 blend as PLY files and prints the
smallest cross-section radius of each.

    python examples/twist_wrist.py --output-dir out/twist
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo

RINGS, SEGMENTS, RADIUS = 81, 32, 0.15


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=4, help="twist angles from 0 to 180 degrees")
    parser.add_argument("--output-dir", default="out/twist", help="folder for the PLY files")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        rest_path = out / "arm_rest.obj"
        rest_path.write_text(demo.arm_obj_text(RINGS, SEGMENTS, RADIUS))
        mesh = ws.load_mesh(rest_path)
        capture = demo.arm_capture(mesh.points)
        deformer = ws.Deformer(capture, mesh.points, blend=np.full(mesh.point_count, 0.5))

        print(f"rest radius {RADIUS:.4f}; smallest cross-section radius after the twist:")
        print(f"{'twist':>7} | {'linear':>8} | {'dual quat':>9} | {'blend 0.5':>9}")
        for angle in np.linspace(0.0, 180.0, max(args.num_frames, 1)):
            xforms = demo.arm_twist_xforms(angle)
            radii = []
            for method in ("linear", "dual_quaternion", "blend"):
                points = deformer.deform(xforms, method=method)
                ws.save_mesh(out / f"twist_{angle:03.0f}_{method}.ply", mesh, points)
                radii.append(demo.ring_radii(points, RINGS).min())
            print(f"{angle:6.1f}° | {radii[0]:8.4f} | {radii[1]:9.4f} | {radii[2]:9.4f}")
        print(f"wrote {3 * max(args.num_frames, 1)} PLY files under {out}")


if __name__ == "__main__":
    main()
