"""``warp-skin animate`` and ``warp-skin bake``: frames of an animation written as files.

``animate``: a mesh through a rig's animation, a glTF clip or a UsdSkel stage, in process or in chunks
(in this process or over Dask). ``bake``: a UsdSkel stage's skinning baked into point caches, as
UsdSkel.BakeSkinning does.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..atomic import make_folders
from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from ..pipeline.animation import check_velocity_output
from .frames import _check_frame_names, _mesh_output, _Progress, _run_frames
from .options import (
    _add_capture_form_option,
    _add_method_options,
    _add_progress_option,
    _device_name,
    _is_usd_scene,
    _job,
    _progress_every,
    parse_frame_range,
)

__all__ = ["add_parser"]


def _cmd_animate(args) -> int:
    from ..pipeline.job import open_source

    usd, gltf = _is_usd_scene(args.mesh), Path(args.mesh).suffix.lower() in GLTF_SUFFIXES
    if usd:
        for option in ("capture", "rig", "animation", "shapes", "shape_target", "shape_weights"):
            if getattr(args, option):
                flag = "--" + option.replace("_", "-")
                raise UsageError(f"{flag}: a USD stage carries its own skinning and animation; leave {flag} out")
        inputs = dict(usd=args.mesh)
    elif gltf:
        for option in ("capture", "rig"):
            if getattr(args, option):
                raise UsageError(f"--{option}: a .glb/.gltf carries its own; leave --{option} out")
        if args.shapes or args.shape_target or args.shape_weights:
            raise UsageError("--shapes/--shape-target/--shape-weights: a glTF carries its morph targets and weights")
        inputs = dict(gltf=args.mesh, clip=args.animation)
    else:
        if not args.rig:
            raise UsageError("animate: a mesh needs --rig (and --capture, unless the mesh file carries one)")
        if args.animation:
            raise UsageError("--animation: picks a glTF clip; a rig's channels are its animation")
        inputs = dict(mesh=args.mesh, capture=args.capture, rig=args.rig)
    job = _job(args, args.output, **inputs)
    chunked = bool(args.scheduler or args.skip_existing or args.manifest or args.chunk or args.retries is not None)
    frames = parse_frame_range(args.frames) if args.frames is not None else None
    # The output's format checked before any input is read.
    _mesh_output(args.output, [args.mesh, args.capture, args.rig], 1 if frames is None else len(frames), chunked)
    source = open_source(job)
    frames = source.default_frames() if frames is None else frames
    output = _mesh_output(args.output, [args.mesh, args.capture, args.rig], len(frames), chunked)
    _check_frame_names(output, frames)
    if args.velocities:
        check_velocity_output(output, frames)
    if chunked:
        return _animate_chunks(args, job, frames, output)
    return _run_frames(source, frames, output, job, args)


def _animate_chunks(args, job, frames: list, output: Path) -> int:
    """``animate`` in chunks of frames: over a Dask cluster (``--scheduler``), or here with resumable,
    manifest-recorded writes."""
    import dataclasses

    from ..atomic import atomic_write
    from ..pipeline.cluster import animate_to_files, connect

    workers = int(args.scheduler.split(":")[1]) if (args.scheduler or "").startswith("local:") else 1
    device = job.device
    if device != "cpu" and args.scheduler:
        device = None  # each worker takes its own default device (one GPU a worker)
    job = dataclasses.replace(job, device=device, threads=max(1, (os.cpu_count() or 1) // workers))
    progress = _Progress(len(frames), _progress_every(args))  # its flag checked before a cluster is joined
    connection = connect(args.scheduler) if args.scheduler else None
    try:
        manifest = animate_to_files(
            job,
            frames,
            output,
            chunk=args.chunk or 16,
            client=None if connection is None else connection.client,
            retries=2 if args.retries is None else args.retries,
            skip_existing=args.skip_existing,
            gpus_per_task=args.gpus_per_task,
            on_progress=progress.update,
        )
    finally:
        progress.close()
        if connection is not None:
            connection.close()
    if args.manifest:
        make_folders(Path(args.manifest))
        with atomic_write(args.manifest, "w") as stream:
            json.dump(manifest.to_json(), stream, indent=1)
            stream.write("\n")
    print(f"warp-skin: {manifest.summary()}")
    for line in manifest.notices:
        print(f"warp-skin: {line}")
    return 1 if manifest.failed else 0


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    animate = commands.add_parser("animate", help="deform a mesh through a rig's animation, one file per frame")
    animate.add_argument(
        "mesh",
        help="rest mesh (.obj, .ply, .geo, .bgeo, .bgeo.sc), a skinned .glb/.gltf, or a UsdSkel stage "
        "(.usd, .usda, .usdc, .usdz)",
    )
    animate.add_argument("--capture", help="capture made for this mesh and rig (default: a Houdini mesh's own)")
    animate.add_argument("--rig", help="rig file (.json) with the animation channels (not for .glb/.gltf)")
    animate.add_argument("--animation", help="glTF clip to play (for .glb/.gltf)")
    animate.add_argument("--fps", type=float, help="frames per second (default: the rig's, 24 for glTF)")
    animate.add_argument("--frames", help="frame range, e.g. 1-48 or 1-48:2 (default: the channels' key range)")
    animate.add_argument(
        "-o",
        "--output",
        required=True,
        help="output pattern with $F/$F4 (.obj, .ply, .geo, .bgeo, .bgeo.sc), e.g. out/skin.$F4.ply, or one cache "
        "(.usd, .usda, .usdc, .abc); missing folders are created",
    )
    animate.add_argument("--color", action="store_true", help="write the capture weights as PLY vertex colours")
    animate.add_argument(
        "--velocities",
        action="store_true",
        help="write point velocities (units per second; central differences of the frames): PLY vx vy vz, "
        "USD velocities, Houdini v",
    )
    cluster = animate.add_argument_group("chunked and cluster runs (pip install 'warp-skin[cluster]' for Dask)")
    cluster.add_argument("--scheduler", help="a Dask scheduler, tcp://host:8786, or local:N (N worker processes)")
    cluster.add_argument("--chunk", type=int, help="frames a task (default 16)")
    cluster.add_argument("--retries", type=int, help="times a chunk's failed frames are tried again (default 2)")
    cluster.add_argument("--skip-existing", action="store_true", help="write only the frames whose file is missing")
    cluster.add_argument("--manifest", help="write frame -> path, bytes, sha256, worker, seconds here (JSON)")
    cluster.add_argument(
        "--gpus-per-task", type=int, default=0, help="Dask GPU resources a task (workers --resources GPU=1)"
    )
    _add_capture_form_option(animate)
    _add_method_options(animate)
    _add_progress_option(animate)
    animate.set_defaults(run=_cmd_animate)
    _add_bake_parser(commands)


def _cmd_bake(args) -> int:
    from ..pipeline.bake import bake_usd

    output = Path(args.output)
    if Path(args.scene).resolve() == output.resolve():
        raise UsageError(f"-o {args.output}: is the scene itself; write the baked stage somewhere else")
    frames = parse_frame_range(args.frames) if args.frames is not None else None
    progress = _Progress(None, _progress_every(args), desc="warp-skin bake")

    def frame_done(done: int, total: int) -> None:
        progress.update(1, total=total)

    try:
        report = bake_usd(args.scene, output, frames=frames, device=_device_name(args.device), progress=frame_done,
                          clip_writers=args.clip_writers)  # fmt: skip
    finally:
        progress.close()
    for notice in report.notices:
        print(f"warp-skin: notice: {notice}")
    print(
        f"warp-skin: baked {len(report.point_prims)} point prims and {len(report.xform_prims)} rigid transforms at "
        f"{len(report.frames)} frames to {report.output}"
        f"{'' if report.clips is None else f' (the point samples in value clips in {report.clips})'}{progress.rate()}"
    )
    return 0


def _add_bake_parser(commands) -> None:
    bake = commands.add_parser(
        "bake", help="bake a UsdSkel stage's skinning into point caches, as UsdSkel.BakeSkinning does"
    )
    bake.add_argument("scene", help="a UsdSkel stage (.usd, .usda, .usdc, .usdz)")
    bake.add_argument("-o", "--output", required=True, help="the baked stage (.usd, .usda, .usdc)")
    bake.add_argument("--frames", help="time codes to bake, e.g. 1-48 (default: the stage's whole range)")
    bake.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    bake.add_argument("--clip-writers", type=int, default=0, metavar="N",
                      help="write the point samples as value-clip layers in OUTPUT's .clips folder, N processes "
                      "side by side (default 0: one layer, as UsdSkel.BakeSkinning writes)")  # fmt: skip
    _add_progress_option(bake)
    bake.set_defaults(run=_cmd_bake)
