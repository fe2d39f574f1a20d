"""Stress the threaded CPU path: N fresh processes deform a mesh and are checked against a float64 reference.

Each run is a new Python process (so Warp loads its kernels anew, the moment a race would strike), which
deforms a random capture of ``--points`` points with every CPU chunk in use, through one of three doors:

- ``api``: ``ws.Deformer(...).deform(...)`` on a batch of poses;
- ``deform``: ``warp-skin deform MESH --capture CAP --pose POSE -o OUT.ply``;
- ``animate``: ``warp-skin animate MESH --capture CAP --rig RIG --frames 1-3 -o 'OUT.$F4.ply'``.

Every output is compared with a float64 numpy LBS written apart from the kernels. The report counts
crashes (a signal, e.g. SIGSEGV: exit -11 / 139), other failures and wrong results.

    python tools/stress_threads.py --runs 100 --points 50000 --path deform
    python tools/stress_threads.py --runs 200 --points 33000 200000 2000000 --path api deform animate
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from reference import lbs_vectorized as reference_lbs  # noqa: E402  (the tests' float64 reference)

import warp_skin as ws  # noqa: E402

REGIONS = 24
INFLUENCES = 4
TOLERANCE = 2e-4  # float32 kernels against float64, relative to the points' size


def make_case(folder: Path, point_count: int, seed: int = 7):
    """A random capture, its rest mesh (PLY), a pose file, and a rig-free frames file (3 poses)."""
    rng = np.random.default_rng(seed)
    indices = np.argsort(rng.random((point_count, REGIONS)), axis=1)[:, :INFLUENCES].astype(np.int32)
    weights = rng.uniform(0.05, 1.0, size=(point_count, INFLUENCES))
    weights /= weights.sum(axis=1, keepdims=True)
    pairs = np.empty((point_count, 2 * INFLUENCES))
    pairs[:, 0::2], pairs[:, 1::2] = indices, weights

    def affine():
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        m = np.eye(4)
        m[:3, :3] = q * rng.uniform(0.7, 1.3, size=3)[:, None]
        m[3, :3] = rng.normal(size=3)
        return m

    rest_world = np.stack([affine() for _ in range(REGIONS)])
    data = np.concatenate([np.linalg.inv(rest_world).reshape(REGIONS, 16), np.ones((REGIONS, 4))], axis=1)
    capture = ws.Capture.from_attributes(
        pCapt=pairs,
        pCaptPath=[f"bone{i}/cregion 0" for i in range(REGIONS)],
        pCaptData=data.reshape(-1),
        pCaptSkelRoot="/obj",
    )
    points = rng.normal(size=(point_count, 3)).astype(np.float32).astype(np.float64)
    poses = np.stack([np.stack([affine() for _ in range(REGIONS)]) for _ in range(3)])
    mesh = ws.Mesh(points=points, faces=np.arange(point_count - point_count % 3).reshape(-1, 3))
    ws.save_mesh(folder / "rest.ply", mesh)
    ws.save_capture(capture, folder / "capture.npz")
    frames = {frame: {"xforms": dict(zip(capture.paths, poses[frame - 1], strict=True))} for frame in (1, 2, 3)}
    ws.save_pose(folder / "frames.json", {}, frames=frames)
    ws.save_pose(folder / "pose.json", dict(zip(capture.paths, poses[0], strict=True)))
    np.save(folder / "poses.npy", poses)
    # A rig of one bone per region, each swinging over frames 1-3, for the animate path.
    bones = [
        {"name": f"bone{i}", "parent": None, "t": rng.normal(size=3).tolist(), "r": rng.uniform(-90, 90, 3).tolist()}
        for i in range(REGIONS)
    ]
    channels = [{"bone": f"bone{i}", "parm": "rx", "keys": [[1, 0], [3, 10.0 * i]]} for i in range(REGIONS)]
    (folder / "rig.json").write_text(json.dumps({"skel_root": "/obj", "bones": bones, "channels": channels}))
    rig = ws.Rig.load(folder / "rig.json")
    reference = {
        "api": poses,
        "deform": poses[:1],
        "animate": np.stack([rig.region_xforms(frame) for frame in (1, 2, 3)]),
    }
    return {
        path: np.stack(
            [reference_lbs(points, capture.indices, capture.weights, capture.rest_inverse, p) for p in xforms]
        )
        for path, xforms in reference.items()
    }


API_SCRIPT = """
import sys, numpy as np, warp_skin as ws
folder, threads = sys.argv[1], int(sys.argv[2])
mesh = ws.load_mesh(folder + "/rest.ply")
capture = ws.load_capture(folder + "/capture.npz")
poses = np.load(folder + "/poses.npy")
out = ws.Deformer(capture, mesh.points, device="cpu", threads=threads or None).deform(poses)
np.save(sys.argv[3], out)
"""


def run_once(path: str, folder: Path, run: int, threads: int) -> tuple[str, object]:
    """One fresh process; returns (outcome, detail): ("ok", its points), or ("crash" | "failed", why)."""
    out_dir = folder / path / f"run{run}"
    out_dir.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    if path == "api":
        command = [sys.executable, "-c", API_SCRIPT, str(folder), str(threads), str(out_dir / "out.npy")]
    elif path == "deform":
        command = [sys.executable, "-m", "warp_skin.cli", "deform", str(folder / "rest.ply"), "--capture",
                   str(folder / "capture.npz"), "--pose", str(folder / "frames.json"), "--device", "cpu",
                   "--frame", "1", "-o", str(out_dir / "out.ply")]  # fmt: skip
    else:
        command = [sys.executable, "-m", "warp_skin.cli", "animate", str(folder / "rest.ply"), "--capture",
                   str(folder / "capture.npz"), "--rig", str(folder / "rig.json"), "--frames", "1-3",
                   "--device", "cpu", "-o", str(out_dir / "out.$F4.ply")]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900)
    if result.returncode < 0 or result.returncode >= 128:
        number = -result.returncode if result.returncode < 0 else result.returncode - 128
        return "crash", f"signal {signal.Signals(number).name}"
    if result.returncode != 0:
        return "failed", result.stderr.strip().splitlines()[-1] if result.stderr.strip() else f"rc {result.returncode}"
    if path == "api":
        actual = np.load(out_dir / "out.npy")
    elif path == "deform":
        actual = ws.load_mesh(out_dir / "out.ply").points[None]
    else:
        actual = np.stack([ws.load_mesh(out_dir / f"out.{f:04d}.ply").points for f in (1, 2, 3)])
    return "ok", actual


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40, help="fresh processes per (size, path)")
    parser.add_argument("--points", type=int, nargs="+", default=[50_000])
    parser.add_argument("--path", nargs="+", choices=("api", "deform", "animate"), default=["deform"])
    parser.add_argument("--threads", type=int, default=0, help="CPU chunks a launch (0: the library's default)")
    parser.add_argument("--parallel", type=int, default=2, help="processes at once")
    args = parser.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    print(f"{'points':>9} {'path':>8} {'runs':>5} {'ok':>5} {'crash':>6} {'failed':>7} {'wrong':>6} {'seconds':>8}")
    bad = 0
    for point_count in args.points:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            expected = make_case(folder, point_count)
            scale = max(1.0, max(float(np.abs(e).max()) for e in expected.values()))
            for path in args.path:
                start = time.perf_counter()
                counts = collections.Counter()
                details = collections.Counter()
                with ThreadPoolExecutor(args.parallel) as pool:
                    futures = [pool.submit(run_once, path, folder, run, args.threads) for run in range(args.runs)]
                    for future in futures:
                        outcome, detail = future.result()
                        if outcome == "ok":
                            want = expected[path]
                            if detail.shape != want.shape or np.abs(detail - want).max() > TOLERANCE * scale:
                                outcome, detail = "wrong", "differs from the reference"
                        counts[outcome] += 1
                        if outcome != "ok":
                            details[detail] += 1
                seconds = time.perf_counter() - start
                print(
                    f"{point_count:>9} {path:>8} {args.runs:>5} {counts['ok']:>5} {counts['crash']:>6} "
                    f"{counts['failed']:>7} {counts['wrong']:>6} {seconds:>8.1f}"
                )
                for detail, count in details.most_common(3):
                    print(f"{'':>15} {count} x {detail}")
                bad += args.runs - counts["ok"]
    print(json.dumps({"bad_runs": bad}))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
