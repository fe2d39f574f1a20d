"""``warp-skin deform`` (a mesh by a pose file) and ``warp-skin capture`` (a mesh captured to a rig)."""

from __future__ import annotations

from pathlib import Path

from ..atomic import make_folders
from ..errors import UsageError
from ..pipeline.animation import check_velocity_output, has_frame_token
from .frames import _check_frame_names, _mesh_output, _one_file, _run_frames
from .options import (
    _add_capture_form_option,
    _add_method_options,
    _add_progress_option,
    _device_name,
    _job,
    parse_frame_range,
)

__all__ = ["add_parser"]


def _mesh_and_capture(mesh_path: str, capture_path: str | None):
    """The mesh, and its capture: ``--capture``, else the one a Houdini mesh file carries."""
    from ..io.files import load_capture
    from ..io.mesh import load_mesh

    mesh = load_mesh(mesh_path)
    if capture_path:
        return mesh, load_capture(capture_path)
    if mesh.capture is None:
        raise UsageError(f"--capture: {mesh_path} carries no capture (no boneCapture); say which capture file")
    return mesh, mesh.capture


def _cmd_deform(args) -> int:
    from ..pipeline.job import open_source

    pattern = bool(Path(args.pose).suffix) and has_frame_token(args.pose)  # KineFX skeletons a frame
    if pattern and args.frames is None:
        raise UsageError(f"--pose {args.pose}: a skeleton sequence needs --frames (e.g. --frames 1-48)")
    wanted = parse_frame_range(args.frames) if args.frames is not None else None
    inputs = dict(mesh=args.mesh, capture=args.capture, poses=args.pose)
    if pattern:
        inputs["pose_frames"] = tuple(wanted)
    job = _job(args, args.output, **inputs)
    _mesh_output(args.output, [args.mesh, args.capture, args.pose], 1)  # the format, before any input is read
    source = open_source(job)
    frames = source.default_frames()
    if args.frame is not None:
        if args.frame not in frames:
            raise UsageError(f"--frame: {args.pose} has no frame {args.frame:g}")
        frames = [args.frame]
    if len(frames) > 1 and not has_frame_token(args.output) and not _one_file(args.output):
        raise UsageError(f"{args.pose} holds {len(frames)} frames: put $F or $F4 in -o, or pick one with --frame")
    output = _mesh_output(args.output, [args.mesh, args.capture, args.pose], len(frames))
    _check_frame_names(output, frames)
    if wanted is not None and not pattern:
        missing = [f for f in wanted if f not in frames]
        if missing:
            raise UsageError(f"--frames: {args.pose} has no frame {missing[0]:g}")
        frames = wanted
    if args.velocities:
        check_velocity_output(output, frames)
    return _run_frames(source, frames, output, job, args)


def _cmd_capture(args) -> int:
    from ..device.capturing import capture_proximity, capture_regions, outside_count
    from ..io.files import save_capture
    from ..io.mesh import load_mesh
    from ..model.rig import Rig

    output = Path(args.output)
    if output.suffix.lower() not in (".json", ".npz"):
        raise UsageError(f"-o {args.output}: capture files are .json or .npz")
    rig = Rig.load(args.rig)
    mesh = load_mesh(args.mesh)
    device = _device_name(args.device)
    if args.method == "regions":
        capture = capture_regions(
            mesh.points,
            rig,
            max_influences=args.max_influences,
            rest_frame=args.rest_frame,
            outside=args.outside,
            device=device,
        )
    else:
        capture = capture_proximity(
            mesh.points,
            rig,
            max_influences=args.max_influences,
            dropoff=args.dropoff,
            rest_frame=args.rest_frame,
            device=device,
        )
    make_folders(output)
    save_capture(capture, output)
    outside = outside_count(capture)
    print(
        f"warp-skin: captured {capture.point_count} points to {capture.region_count} regions "
        f"(K={capture.max_influences}, {args.method}); {outside} points outside every region"
        f"{' (left uncaptured: they do not move)' if outside else ''}; wrote {output}"
    )
    return 0


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    deform = commands.add_parser("deform", help="deform a mesh by a pose file")
    deform.add_argument("mesh", help="rest mesh (.obj, .ply, .geo, .bgeo, .bgeo.sc) the capture was made for")
    deform.add_argument("--capture", help="capture file (.json, .npz, Houdini); default: the mesh file's own")
    deform.add_argument(
        "--pose",
        required=True,
        help="pose file (.json), or a KineFX skeleton (.bgeo.sc; skel.$F4.bgeo.sc with --frames for a sequence)",
    )
    deform.add_argument("--frames", help="frames to deform, e.g. 1-48 (a skeleton sequence, or part of a pose file)")
    deform.add_argument(
        "-o",
        "--output",
        required=True,
        help="output: frames as .obj, .ply, .geo, .bgeo, .bgeo.sc ($F/$F4 for the frame), or one cache as .usd, "
        ".usda, .usdc, .abc; folders are created",
    )
    deform.add_argument("--frame", type=float, help="deform only this frame of a pose sequence")
    deform.add_argument(
        "--velocities",
        action="store_true",
        help="write point velocities of a pose sequence (units per second at --fps): PLY vx vy vz, USD, Houdini v",
    )
    deform.add_argument("--fps", type=float, help="frames per second of a pose sequence (default 24)")
    _add_capture_form_option(deform)
    _add_method_options(deform)
    _add_progress_option(deform)
    deform.set_defaults(run=_cmd_deform)

    capture = commands.add_parser("capture", help="capture a mesh to a rig's regions (Capture / Capture Proximity)")
    capture.add_argument("mesh", help="mesh at the capture pose (.obj or .ply)")
    capture.add_argument("--rig", required=True, help="rig file (.json)")
    capture.add_argument("-o", "--output", required=True, help="capture file to write (.json or .npz)")
    capture.add_argument("--method", choices=("regions", "proximity"), default="regions")
    capture.add_argument("--max-influences", type=int, default=4, help="K: regions kept per point")
    capture.add_argument("--dropoff", type=float, default=2.0, help="proximity fall-off exponent")
    capture.add_argument("--rest-frame", type=float, help="capture at this frame instead of the capture pose")
    capture.add_argument(
        "--outside",
        choices=("leave", "nearest"),
        default="leave",
        help="points outside every region: leave uncaptured, or give to the nearest region",
    )
    capture.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto")
    capture.set_defaults(run=_cmd_capture)
