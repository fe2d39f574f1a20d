"""How far the one-pass kernel's normals are from the float64 inverse transpose, against each point's
3x3 condition number (the error a float32 inverse makes is about cond(M) times float32's epsilon).

    python tools/normal_conditioning.py [--device cuda:0]

Prints, per device and normalize setting, the largest absolute error and the largest error / (cond(M) *
eps32): the constant tests/test_deform.py's tolerance uses."""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import random_case  # noqa: E402
from reference import blended_3x3, random_affine  # noqa: E402

import warp_skin as ws  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    eps = np.finfo(np.float32).eps
    for normalize in (True, False):
        worst_abs = worst_ratio = 0.0
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            n, r, pose_count = 2 * 16384 + 517, 9, 3
            cap, points, _, indices, weights = random_case(rng, n, 4, r, unnormalized=True)
            normals = rng.normal(size=(n, 3))
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            poses = np.stack([np.stack([random_affine(rng) for _ in range(r)]) for _ in range(pose_count)])
            deformer = ws.Deformer(cap, points, device=args.device)
            _, moved = deformer.deform_with_normals(poses, deformer.put_vectors(normals), normalize=normalize)
            for p in range(pose_count):
                linear = blended_3x3(indices, weights, cap.rest_inverse, poses[p], normalize)
                expected = np.einsum("ni,nji->nj", normals, np.linalg.inv(linear))
                expected /= np.linalg.norm(expected, axis=1, keepdims=True)
                error = np.abs(np.asarray(moved[p]) - expected).max(axis=1)
                ratio = error / (np.linalg.cond(linear) * eps)
                worst_abs, worst_ratio = max(worst_abs, error.max()), max(worst_ratio, ratio.max())
        ratio = f"max error / (cond * eps32) {worst_ratio:.3g}"
        print(f"{args.device} normalize={normalize}: max error {worst_abs:.3g}, {ratio}")


if __name__ == "__main__":
    main()
