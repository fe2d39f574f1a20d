"""Blend shapes before skinning: a biceps bulge with an in-between, driven with the elbow bend.

What it shows: a sparse blend shape (the upper arm's points only) with an in-between target at weight
0.5, applied before linear blend skinning (``Deformer(..., shapes=)`` and ``shape_weights=``), the
shapes saved to and read back from a JSON file, and the weight following the bend as a corrective
shape would. For each frame it writes a PLY file and prints the bulge's radius.

    python examples/blend_shapes.py --output-dir out/shapes
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo

RINGS, SEGMENTS, RADIUS = 41, 16, 0.15


def bulge_shapes(points: np.ndarray) -> ws.BlendShapes:
    """'biceps': the upper arm's mid rings pushed out radially; its in-between at 0.5 pushes them out
    further up the arm (so the bulge travels as it grows)."""
    radial = points * np.array([1.0, 1.0, 0.0])
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)

    def profile(centre):
        return np.exp(-(((points[:, 2] - centre) / 0.18) ** 2))

    upper = np.flatnonzero((points[:, 2] < -0.15) & (points[:, 2] > -0.85))
    full = (0.08 * profile(-0.5))[upper, None] * radial[upper]
    half = (0.05 * profile(-0.35))[upper, None] * radial[upper]
    return ws.BlendShapes.from_offsets(
        len(points),
        {
            "biceps": {
                "indices": upper,
                "offsets": full,
                "inbetweens": [{"weight": 0.5, "indices": upper, "offsets": half}],
            }
        },
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=5, help="frames from a straight arm to a 120-degree bend")
    parser.add_argument("--output-dir", default="out/shapes", help="folder for the PLY files and shapes.json")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        rest_path = out / "arm_rest.obj"
        rest_path.write_text(demo.arm_obj_text(RINGS, SEGMENTS, RADIUS))
        mesh = ws.load_mesh(rest_path)
        shapes = ws.load_shapes(ws.save_shapes(out / "shapes.json", bulge_shapes(mesh.points)), mesh.point_count)
        deformer = ws.Deformer(demo.arm_capture(mesh.points), mesh.points, shapes=shapes)
        mid = RINGS // 4  # z = -0.5, the bulge's centre at full weight
        print(f"{'bend':>6} | {'weight':>6} | {'radius at z = -0.5':>18}")
        frames = max(args.num_frames, 1)
        for frame in range(frames):
            bend = 120.0 * frame / max(frames - 1, 1)
            weight = bend / 120.0  # the corrective follows the bend
            points = deformer.deform(demo.arm_region_xforms(bend), shape_weights={"biceps": weight})
            ws.save_mesh(out / f"biceps_{frame:02d}.ply", mesh, points)
            loop = points[mid * SEGMENTS : (mid + 1) * SEGMENTS]
            print(f"{bend:5.0f}° | {weight:6.2f} | {np.linalg.norm(loop - loop.mean(0), axis=1).mean():18.4f}")
        print(f"wrote {frames} PLY files and {out / 'shapes.json'}")


if __name__ == "__main__":
    main()
