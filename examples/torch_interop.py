"""Skin PyTorch tensors with warp_skin, zero-copy, on the CPU or a GPU.

What it shows: tensors go in and out of warp_skin without copies through ``wp.from_torch`` and
``wp.to_torch`` (same memory, same device). The built-in arm is deformed for a batch of elbow angles
given as a torch tensor of region transforms, and the result comes back as a torch tensor that a
training loop could use directly. Needs PyTorch (``pip install torch``).

    python examples/torch_interop.py --device cpu --num-frames 8
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import warp as wp

import warp_skin as ws
from warp_skin import demo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Override the default Warp device (cpu, cuda:0).")
    parser.add_argument("--num-frames", type=int, default=8, help="poses in the batch")
    parser.add_argument("--output-dir", default="out/torch", help="folder for the last pose's mesh")
    args = parser.parse_args()

    with wp.ScopedDevice(args.device):
        import torch

        torch_device = wp.device_to_torch(wp.get_device())  # torch and Warp share the device
        points = demo.arm_points()
        capture = demo.arm_capture(points)
        deformer = ws.Deformer(capture, points)

        angles = np.linspace(0.0, 120.0, args.num_frames)
        xforms = torch.tensor(
            np.stack([demo.arm_region_xforms(a) for a in angles]), dtype=torch.float32, device=torch_device
        )  # (poses, regions, 4, 4)
        # A (P, R, 4, 4) float32 tensor is a (P, R) array of mat44 to Warp: same memory, no copy.
        xforms_wp = wp.from_torch(xforms, dtype=wp.mat44)
        deformed_wp = deformer.deform(xforms_wp)  # Warp (P, N) vec3 on the same device
        deformed = wp.to_torch(deformed_wp)  # torch (P, N, 3), same memory
        assert deformed.data_ptr() == deformed_wp.ptr
        print(
            f"torch in {tuple(xforms.shape)} on {xforms.device} -> torch out {tuple(deformed.shape)} "
            f"on {deformed.device}, zero-copy"
        )
        wrist = deformed[:, -1]
        for angle, position in zip(angles, wrist.cpu().numpy(), strict=True):
            print(f"elbow {angle:6.1f} deg: last wrist point {np.round(position, 3)}")
        out = Path(args.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        mesh = ws.Mesh(points=points, faces=np.zeros((0, 3), dtype=np.int64))
        ws.save_mesh(out / "last_pose.ply", mesh, deformed[-1].cpu().numpy())
        print(f"wrote {out / 'last_pose.ply'}")


if __name__ == "__main__":
    main()
