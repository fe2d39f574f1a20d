"""A frame's compute against the points kernel alone: points, then points and normals by two kernels and
by the one-pass kernel, in one run.

The tube arm of ``--points`` points (point normals, K = 2 to the example rig), ``--frames`` frames of its
animation in batches of 8 poses, as ``animate_frames`` deforms them. Rows, each the median of
``--repeats`` passes over every frame after a warm-up pass (kernels loaded, launches recorded):

- points only: ``Deformer.deform``;
- points, then normals: ``deform`` and ``deform_vectors`` of the normals put once (``put_vectors``), the
  two kernels one after the other (what ``animate_frames`` ran before the one-pass kernel);
- points and normals, one pass: ``deform_with_normals`` forced to ``skin_points_normals_linear_kernel``
  (``Deformer.one_pass_normals = True``);
- points and normals, default: ``deform_with_normals`` as the device's default route takes it (the one
  pass on the CPU, the two kernels on CUDA);
- ``animate_frames``, normals off and on: the whole compute path of ``warp-skin animate`` (poses from
  the rig, frames handed out), no file, each frame released as it comes; "reused": with the host
  buffers ``write_frames`` lets it reuse (``reuse_buffers``, page-locked on CUDA); the Deformer's set-up
  included, and "steady": from the first
  batch's last frame handed out to the last frame, over the frames after the first batch (the set-up
  and the first batch left out, as ``bench_bake.py`` times frames after the first);
- on CUDA, the first four again with Warp arrays in and out (the poses put on the device beforehand, the
  device synchronized once a pass): the kernels without the copies to the host.

The issue's target (issue 25): a frame's compute within 2x of the points kernel alone.

    python benchmarks/bench_compute.py --points 200000 1000000
    python benchmarks/bench_compute.py --device cuda:0
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
from bench_io import median_seconds  # the same median as the other tables (benchmarks/ is on the path)

import warp_skin as ws
from warp_skin import demo
from warp_skin.pipeline.animation import RigSource, animate_frames
from warp_skin.pipeline.overlap import MAX_FRAMES_IN_FLIGHT

RIG = Path(__file__).resolve().parents[1] / "examples" / "arm_rig.json"
BATCH = 8
HELD = MAX_FRAMES_IN_FLIGHT  # frames a writer keeps unreleased: animate_frames' reuse_buffers as write_frames takes it


def arm(point_count: int) -> tuple[ws.Mesh, ws.Rig, ws.Capture]:
    """The tube arm of about ``point_count`` points with point normals, and its capture to the rig (K = 2)."""
    import tempfile

    segments = 64
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "arm.obj"
        path.write_text(demo.arm_obj_text(rings=max(2, point_count // segments), segments=segments))
        mesh = ws.load_mesh(path)
    rig = ws.Rig.load(RIG)
    return mesh, rig, ws.capture_regions(mesh.points, rig, max_influences=2)


def _with_normals(deformer, normal_set, batches, one_pass) -> None:
    """``deform_with_normals`` of every batch, by the one pass (True), two kernels (False) or the default."""
    deformer.one_pass_normals = one_pass
    for xforms in batches:
        deformer.deform_with_normals(xforms, normal_set)
    deformer.one_pass_normals = None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, nargs="+", default=[200_000])
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"device {args.device}; {args.frames} frames in batches of {BATCH}, median of {args.repeats}"
    )
    print(f"{'points':>9} | {'compute':>34} | {'ms/frame':>8} | {'x points':>8}")
    print("-" * 70)
    for point_count in args.points:
        mesh, rig, capture = arm(point_count)
        frames = list(range(1, args.frames + 1))
        source = RigSource(mesh, capture, rig)
        batches = [
            np.stack([capture.resolve_xforms(source.poses(f)[0][0]) for f in frames[i : i + BATCH]])
            for i in range(0, len(frames), BATCH)
        ]
        deformer = ws.Deformer(capture, mesh.points, device=args.device)
        normal_set = deformer.put_vectors(mesh.normals, mesh.normal_points)
        assert normal_set.in_point_order, "the arm's normals are one a point"

        def points_only():
            for xforms in batches:
                deformer.deform(xforms)

        def two_kernels():
            for xforms in batches:
                deformer.deform(xforms)
                deformer.deform_vectors(normal_set, xforms, kind="normal")

        def with_normals(one_pass):
            return lambda: _with_normals(deformer, normal_set, batches, one_pass)

        steady = {}  # per (normals, reuse), per run: ms a frame from the first batch's last frame to the end

        def animate(normals: bool, reuse: bool = False):
            def run():
                stamps = []
                held = HELD if reuse else None
                for frame in animate_frames(
                    source, frames, device=args.device, normals=normals, batch=BATCH, reuse_buffers=held
                ):
                    stamps.append(time.perf_counter())
                    frame.release()  # a consumer done with the frame (write_frames releases once written)
                if len(frames) > BATCH:
                    per_frame = (stamps[-1] - stamps[BATCH - 1]) / (len(frames) - BATCH) * 1000
                    steady.setdefault((normals, reuse), []).append(per_frame)

            return run

        rows = []
        if deformer.device.is_cuda:
            import warp as wp

            device_batches = [wp.array(b.astype(np.float32), dtype=wp.mat44, device=args.device) for b in batches]

            def on_device(run):
                def timed():
                    run(device_batches)
                    wp.synchronize_device(args.device)

                return timed

            rows = [
                ("points only, Warp out", on_device(lambda bs: [deformer.deform(x) for x in bs])),
                (
                    "2 kernels, Warp out",
                    on_device(lambda bs: [(deformer.deform(x), deformer.deform_vectors(normal_set, x)) for x in bs]),
                ),
                ("one pass, Warp out", on_device(lambda bs: _with_normals(deformer, normal_set, bs, True))),
                ("normals, default, Warp out", on_device(lambda bs: _with_normals(deformer, normal_set, bs, None))),
            ]
        rows = [
            *rows,
            ("points only (deform)", points_only),
            ("points, then normals (2 kernels)", two_kernels),
            ("points and normals, one pass", with_normals(True)),
            ("points and normals, default", with_normals(None)),
            ("animate_frames, normals off", animate(False)),
            ("animate_frames, normals on", animate(True)),
            ("animate_frames, normals off, reused", animate(False, True)),
            ("animate_frames, normals on, reused", animate(True, True)),
        ]
        base = None
        for name, run in rows:
            per_frame = median_seconds(run, args.repeats) / len(frames) * 1000
            base = per_frame if name.startswith("points only") else base  # each group against its points row
            print(f"{mesh.point_count:>9} | {name:>34} | {per_frame:8.3f} | {per_frame / base:8.2f}")
        for (normals, reuse), runs in steady.items():  # steady: frames past the first batch
            per_frame = statistics.median(runs[1:])  # the first run is median_seconds' warm-up
            name = f"animate_frames, normals {'on' if normals else 'off'}{', reused' if reuse else ''}, steady"
            print(f"{mesh.point_count:>9} | {name:>34} | {per_frame:8.3f} | {per_frame / base:8.2f}")
        deformer.close()


if __name__ == "__main__":
    main()
