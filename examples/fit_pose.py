"""Fit region transforms to a target mesh by gradient descent through the skinning kernel (wp.Tape).

What it shows: warp_skin is differentiable. The built-in arm is bent to an unknown elbow angle to make a
target; starting from the rest pose, the two regions' 4x4 transforms are fitted by Adam on the squared
distance between the deformed and target points, with gradients from ``wp.Tape`` (no finite
differences). It prints the residual falling and the wrist position it recovers.

    python examples/fit_pose.py --num-frames 200
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo
from warp_skin.device import skinning


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=150, help="gradient steps")
    parser.add_argument("--output-dir", default="out/fit", help="folder for the fitted mesh")
    parser.add_argument("--target-angle", type=float, default=70.0, help="elbow angle that makes the target")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        from warp.optim import Adam

        points = demo.arm_points(rings=41, segments=16)
        capture = demo.arm_capture(points)
        target = ws.deform(points, capture, demo.arm_region_xforms(args.target_angle))
        deformer = ws.Deformer(capture, points)
        target_wp = wp.array(target, dtype=wp.vec3, device=deformer.device)
        xforms = wp.array(
            demo.arm_region_xforms(0.0).astype(np.float32), dtype=wp.mat44, device=deformer.device, requires_grad=True
        )
        # Adam updates flat float arrays: a float32 view of the same 2 x 16 numbers (gradients included).
        flat = wp.array(ptr=xforms.ptr, dtype=wp.float32, shape=(32,), device=deformer.device, copy=False)
        flat.grad = wp.array(ptr=xforms.grad.ptr, dtype=wp.float32, shape=(32,), device=deformer.device, copy=False)
        optimizer = Adam([flat], lr=0.02)
        loss = wp.zeros(1, dtype=wp.float32, device=deformer.device, requires_grad=True)

        for step in range(args.num_frames + 1):
            loss.zero_()
            tape = wp.Tape()
            with tape:
                deformed = deformer.deform(xforms)
                skinning.squared_distance(deformed, target_wp, loss)
            tape.backward(loss)
            residual = float(np.sqrt(loss.numpy()[0] / deformer.point_count))
            if step % max(1, args.num_frames // 10) == 0 or step == args.num_frames:
                print(f"step {step:4d}: RMS residual {residual:.6f}")
            if step < args.num_frames:
                optimizer.step([flat.grad])
            tape.zero()

        fitted = deformer.deform(xforms.numpy())
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        mesh = ws.Mesh(points=points, faces=np.zeros((0, 3), dtype=np.int64))
        ws.save_mesh(out / "fitted.ply", mesh, fitted)
        ws.save_mesh(out / "target.ply", mesh, target)
        print(f"wrist: fitted {np.round(fitted[-1], 4)}, target {np.round(target[-1], 4)}; wrote {out}/fitted.ply")


if __name__ == "__main__":
    main()
