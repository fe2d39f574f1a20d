"""Move the demo arm's capture weights onto a remeshed arm and a sleeve around it, and bend all three.

What it shows: ``ws.weights.transfer`` (robust weight transfer: the closest point of the source surface
within a distance and a normal angle, the rest inpainted by a harmonic solve) weighting meshes that share
no vertex with the captured one: the same arm with another tessellation, and a looser sleeve over the
elbow, open at both ends, whose rim points lie past the match distance. The three are bent through the
same elbow angles with their own captures, side by side (the copies offset along x), one PLY per mesh
and angle; the printout says how closely the remeshed arm follows the original and how far the sleeve
stays from the arm's surface.

    python examples/transfer_weights.py --output-dir out/transfer
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo


def sleeve(rings: int = 24, segments: int = 40, radius: float = 0.18, first: float = -0.55, last: float = -1.45):
    """An open tube around the elbow, a little wider than the arm (points, triangles)."""
    z = np.linspace(first, last, rings)
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    flare = 1.0 + 0.25 * np.abs(np.linspace(-1, 1, rings)) ** 4  # the rims flare out past the match distance
    points = np.stack(
        [
            np.outer(radius * flare, np.cos(angle)),
            np.outer(radius * flare, np.sin(angle)),
            np.repeat(z, segments).reshape(rings, segments),
        ],
        axis=-1,
    ).reshape(-1, 3)
    index = np.arange(rings * segments).reshape(rings, segments)
    a, b = index[:-1], np.roll(index[:-1], -1, axis=1)
    c, d = np.roll(index[1:], -1, axis=1), index[1:]
    faces = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3), np.stack([a, c, b], -1).reshape(-1, 3)])
    return points, faces


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=3, help="number of elbow angles from 0 to 90 degrees")
    parser.add_argument("--output-dir", default="out/transfer", help="folder for the meshes and captures")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "arm.obj").write_text(demo.arm_obj_text(rings=41, segments=16))
        (out / "remeshed.obj").write_text(demo.arm_obj_text(rings=57, segments=23))
        arm, remeshed = ws.load_mesh(out / "arm.obj"), ws.load_mesh(out / "remeshed.obj")
        capture = demo.arm_capture(arm.points)
        sleeve_points, sleeve_faces = sleeve()
        sleeve_mesh = ws.Mesh(points=sleeve_points, faces=sleeve_faces)
        captures = {
            "arm": capture,
            "remeshed": ws.weights.transfer(arm.points, arm.faces, capture, remeshed.points, remeshed.faces),
            "sleeve": ws.weights.transfer(
                arm.points, arm.faces, capture, sleeve_points, sleeve_faces, max_distance=0.04
            ),
        }
        meshes = {"arm": arm, "remeshed": remeshed, "sleeve": sleeve_mesh}
        for name, weights in captures.items():
            ws.save_capture(weights, out / f"{name}_capture.json")
            print(f"{name:9s} {weights.point_count:5d} points, K={weights.max_influences}, weights sum to 1: "
                  f"{np.allclose(weights.weight_sums(), 1.0, atol=1e-5)}")  # fmt: skip
        reference = demo.arm_capture(remeshed.points)  # the analytic weights the remesh should get
        error = np.abs(ws.weights.dense_weights(captures["remeshed"]) - ws.weights.dense_weights(reference)).max()
        print(f"remeshed arm: largest weight difference from the analytic capture {error:.4f}")
        for angle in np.linspace(0.0, 90.0, max(args.num_frames, 1)):
            xforms = demo.arm_region_xforms(angle)
            posed = {name: ws.deform(meshes[name].points, captures[name], xforms) for name in meshes}
            for offset, name in enumerate(meshes):
                shifted = posed[name] + np.array([0.6 * offset, 0.0, 0.0])  # side by side
                ws.save_mesh(out / f"{name}_bend_{angle:03.0f}.ply", meshes[name], shifted)
            # How far the sleeve's middle ring stays from the bent arm: it follows the elbow.
            middle = len(sleeve_points) // 2
            ring = posed["sleeve"][middle - 20 : middle + 20]
            gap = np.min(np.linalg.norm(ring[:, None, :] - posed["arm"][None], axis=2), axis=1)
            print(f"elbow {angle:5.1f} deg: sleeve's middle ring {gap.min():.3f}-{gap.max():.3f} from the arm; "
                  f"wrote {name}_bend_{angle:03.0f}.ply and its two neighbours")  # fmt: skip


if __name__ == "__main__":
    main()
