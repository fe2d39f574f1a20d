"""Bend an elbow with linear blending, dual quaternions and Delta Mush, side by side.

What it shows: linear blend skinning pinches the elbow (the cross-section at the joint collapses), dual
quaternion skinning keeps the radius but bulges, and Delta Mush smooths the linear result and puts the
rest surface's detail back, keeping the elbow's cross-section. For each bend angle it writes the three
results as PLY files, prints the area of the elbow's cross-section against the rest area, and, with
matplotlib installed, draws the elbow rings of the last angle into a PNG.

    python examples/delta_mush_elbow.py --output-dir out/elbow
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo

RINGS, SEGMENTS, RADIUS = 41, 16, 0.15
ELBOW_RING = RINGS // 2  # at z = -1


def ring(points: np.ndarray, index: int) -> np.ndarray:
    return points[index * SEGMENTS : (index + 1) * SEGMENTS]


def ring_area(points: np.ndarray, index: int) -> float:
    """The area of a ring's polygon in its best-fit plane."""
    loop = ring(points, index)
    centred = loop - loop.mean(axis=0)
    _, _, vt = np.linalg.svd(centred)
    u, v = centred @ vt[0], centred @ vt[1]
    return 0.5 * abs(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=4, help="bend angles from 0 to 120 degrees")
    parser.add_argument("--smooth-iterations", type=int, default=30, help="Delta Mush smoothing steps")
    parser.add_argument("--output-dir", default="out/elbow", help="folder for the PLY files (and the PNG)")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        rest_path = out / "arm_rest.obj"
        rest_path.write_text(demo.arm_obj_text(RINGS, SEGMENTS, RADIUS))
        mesh = ws.load_mesh(rest_path)
        deformer = ws.Deformer(demo.arm_capture(mesh.points), mesh.points, faces=mesh.faces)
        rest_area = ring_area(mesh.points, ELBOW_RING)
        methods = ("linear", "dual_quaternion", "delta_mush")
        print(f"elbow cross-section area / rest area ({rest_area:.4f}):")
        print(f"{'bend':>6} | {'linear':>8} | {'dual quat':>9} | {'delta mush':>10}")
        results = {}
        for angle in np.linspace(0.0, 120.0, max(args.num_frames, 1)):
            xforms = demo.arm_region_xforms(angle)
            cells = []
            for method in methods:
                if method == "delta_mush":
                    points = deformer.deform_delta_mush(xforms, iterations=args.smooth_iterations)
                else:
                    points = deformer.deform(xforms, method=method)
                ws.save_mesh(out / f"elbow_{angle:03.0f}_{method}.ply", mesh, points)
                cells.append(ring_area(points, ELBOW_RING) / rest_area)
                results[method] = points
            print(f"{angle:5.0f}° | {cells[0]:8.3f} | {cells[1]:9.3f} | {cells[2]:10.3f}")
        print(f"wrote {3 * max(args.num_frames, 1)} PLY files under {out}")
        draw(results, out / "elbow_rings.png")


def draw(results: dict, path: Path) -> None:
    """The rings around the elbow of the last bend, seen from the side, one panel a method."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no PNG (pip install matplotlib)")
        return
    figure, axes = plt.subplots(1, len(results), figsize=(4 * len(results), 4), sharex=True, sharey=True)
    for axis, (method, points) in zip(axes, results.items(), strict=True):
        for index in range(ELBOW_RING - 6, ELBOW_RING + 7):
            loop = np.vstack([ring(points, index), ring(points, index)[:1]])
            axis.plot(loop[:, 1], loop[:, 2], lw=2.0 if index == ELBOW_RING else 0.7)
        axis.set_title(method)
        axis.set_aspect("equal")
    figure.savefig(path, dpi=100)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
