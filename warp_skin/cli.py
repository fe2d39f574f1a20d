"""The ``warp-skin`` command line.

The only module that prints, exits or looks at the terminal. Bad input ends in one line on stderr,
``warp-skin: error: ...``, and exit status 2, with no traceback and nothing written: every file is written
to a temporary name and renamed into place, so an existing output is never clobbered by a failed run.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from .capture import CaptureError

__all__ = ["main", "expand_frame_tokens", "parse_frame_range", "parse_group"]

_FRAME_TOKEN = re.compile(r"\$\{?(FF|F(\d*))\}?")


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (the usage is one ``--help`` away)."""

    def error(self, message):
        raise CaptureError(message)


def expand_frame_tokens(pattern: str, frame: float) -> str:
    """Houdini's frame tokens: ``$F`` (integer frame), ``$F4`` (zero-padded to 4), ``$FF`` (float frame)."""

    def replace(match: re.Match) -> str:
        if match.group(1) == "FF":
            return f"{frame:g}"
        width = int(match.group(2) or 0)
        return f"{int(round(frame)):0{width}d}"

    return _FRAME_TOKEN.sub(replace, pattern)


def has_frame_token(pattern: str) -> bool:
    return bool(_FRAME_TOKEN.search(pattern))


def parse_frame_range(text: str) -> list[float]:
    """``"1-48"``, ``"1-48:2"`` (a step), ``"5"`` or ``"1,5,9"``: the frames, in order."""
    frames: list[float] = []
    for part in text.split(","):
        match = re.fullmatch(r"\s*(-?[\d.]+)\s*(?:-\s*(-?[\d.]+)\s*(?::\s*([\d.]+))?)?\s*", part)
        if not match:
            raise CaptureError(f"--frames: {text!r} is not a frame range like 1-48 or 1-48:2")
        start = float(match.group(1))
        end = float(match.group(2)) if match.group(2) else start
        step = float(match.group(3)) if match.group(3) else 1.0
        if step <= 0 or end < start:
            raise CaptureError(f"--frames: {part.strip()!r} must run forwards with a positive step")
        count = int(np.floor((end - start) / step + 1e-9)) + 1
        frames.extend(start + i * step for i in range(count))
    return frames


def parse_group(text: str, point_count: int) -> np.ndarray:
    """A group: a file of point numbers (whitespace, comma or JSON list) or ranges like ``0-99 200``."""
    path = Path(text)
    if path.is_file():
        content = path.read_text(encoding="utf-8")
        try:
            values = json.loads(content)
            numbers = [int(v) for v in (values if isinstance(values, list) else [])]
        except (json.JSONDecodeError, TypeError, ValueError):
            numbers = None
        if numbers is None:
            text = content
        else:
            return np.asarray(numbers, dtype=np.int64)
    numbers = []
    for token in re.split(r"[\s,]+", text.strip()):
        if not token:
            continue
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", token)
        if not match:
            raise CaptureError(f"--group: {token!r} is neither a point number, a range like 0-99, nor a file")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) else first
        if last < first:
            raise CaptureError(f"--group: range {token!r} runs backwards")
        numbers.extend(range(first, last + 1))
    array = np.asarray(numbers, dtype=np.int64)
    if array.size and array.max() >= point_count:
        raise CaptureError(f"--group: point {int(array.max())} is out of range for {point_count} points")
    return array


def _device_name(requested: str) -> str:
    from . import _runtime

    wp = _runtime.init_warp()
    if requested == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    return requested


def _load_mesh_checked(path: str, capture):
    from .mesh import load_mesh

    mesh = load_mesh(path)
    capture.check_point_count(mesh.point_count, what=f"mesh {path}")
    return mesh


def _check_output(path: str) -> Path:
    from .mesh import MESH_SUFFIXES

    output = Path(path)
    if output.suffix.lower() not in MESH_SUFFIXES:
        raise CaptureError(f"-o {path}: the output must end in .obj or .ply")
    return output


def _blend_values(args, mesh, capture):
    if args.method != "blend":
        return None
    name = args.blend_attrib
    if name in mesh.point_attributes:
        return np.asarray(mesh.point_attributes[name], dtype=np.float32)
    if name in capture.extra:
        return capture.extra[name]
    raise CaptureError(f"--blend-attrib: neither the mesh nor the capture has a point attribute {name!r}")


def _write_deformed(deformer, mesh, pose, output: Path, args, blend, group) -> None:
    """Deform one pose and write it: points, and normals when the mesh has them."""
    from .mesh import save_mesh

    options = dict(
        object_xform=pose.object_xform,
        normalize=not args.no_normalize,
        method=args.method,
        blend=blend,
        group=group,
    )
    points = deformer.deform(pose.xforms, **options)
    normals = None
    if mesh.has_point_normals and not args.no_normals:
        used = mesh.normal_points >= 0
        normals = mesh.normals.copy()
        if np.any(used):
            normals[used] = deformer.deform_vectors(
                mesh.normals[used], pose.xforms, kind="normal", vector_points=mesh.normal_points[used], **options
            )
    save_mesh(output, mesh, points, normals=normals)


def _add_method_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    parser.add_argument("--no-normalize", action="store_true", help="keep weights as given (residual at rest)")
    parser.add_argument(
        "--method", choices=("linear", "dual_quaternion", "blend"), default="linear", help="skinning method"
    )
    parser.add_argument("--blend-attrib", default="dqblend", help="per-point blend attribute for --method blend")
    parser.add_argument("--group", help="deform only these points: a file of point numbers or ranges like 0-99")
    parser.add_argument("--no-normals", action="store_true", help="copy normals instead of deforming them")


def _cmd_info(args) -> int:
    from .files import load_capture

    capture = load_capture(args.capture)
    summary = capture.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    per_point = summary["influences_per_point"]
    sums = summary["weight_sum"]
    print(f"capture      {args.capture}")
    print(f"points       {summary['points']}")
    print(f"regions      {summary['regions']}  (pCaptSkelRoot {summary['skel_root'] or '-'!r})")
    print(
        f"influences   K={summary['max_influences']}; used per point min {per_point['min']:g} "
        f"mean {per_point['mean']:.2f} max {per_point['max']:g}"
    )
    print(f"weight sum   min {sums['min']:.6g} mean {sums['mean']:.6g} max {sums['max']:.6g}")
    print(f"rest frame   {summary['frame'] if summary['frame'] is not None else 'capture pose'}")
    print(f"alpha        {'yes' if summary['has_alpha'] else 'no'}")
    for region, path in enumerate(capture.paths[: args.regions]):
        print(f"  region {region:4d}  {path}")
    if capture.region_count > args.regions:
        print(f"  ... {capture.region_count - args.regions} more regions (--regions N to list them)")
    print("problems     " + ("; ".join(summary["problems"]) if summary["problems"] else "none"))
    return 0


def _cmd_deform(args) -> int:
    from .deform import Deformer
    from .files import load_capture, load_pose_frames

    output = _check_output(args.output)
    capture = load_capture(args.capture)
    mesh = _load_mesh_checked(args.mesh, capture)
    poses = load_pose_frames(args.pose)
    if args.frame is not None:
        if args.frame not in poses:
            raise CaptureError(f"--frame: {args.pose} has no frame {args.frame:g}")
        poses = {args.frame: poses[args.frame]}
    if len(poses) > 1 and not has_frame_token(args.output):
        raise CaptureError(f"{args.pose} holds {len(poses)} frames: put $F or $F4 in -o, or pick one with --frame")
    group = parse_group(args.group, mesh.point_count) if args.group else None
    blend = _blend_values(args, mesh, capture)
    deformer = Deformer(capture, mesh.points, device=_device_name(args.device))
    for pose in poses.values():
        capture.resolve_xforms(pose.xforms)  # refuse a pose for another rig before anything is written
    written = []
    for frame, pose in poses.items():
        target = Path(expand_frame_tokens(str(output), frame))
        _write_deformed(deformer, mesh, pose, target, args, blend, group)
        written.append(target)
    print(
        f"warp-skin: wrote {written[0]}"
        if len(written) == 1
        else f"warp-skin: wrote {len(written)} frames {written[0]} .. {written[-1]}"
    )
    return 0


def _cmd_capture(args) -> int:
    from .capturing import capture_proximity, capture_regions, outside_count
    from .files import save_capture
    from .mesh import load_mesh
    from .rig import Rig

    output = Path(args.output)
    if output.suffix.lower() not in (".json", ".npz"):
        raise CaptureError(f"-o {args.output}: capture files are .json or .npz")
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
    save_capture(capture, output)
    outside = outside_count(capture)
    print(
        f"warp-skin: captured {capture.point_count} points to {capture.region_count} regions "
        f"(K={capture.max_influences}, {args.method}); {outside} points outside every region"
        f"{' (left uncaptured: they do not move)' if outside else ''}; wrote {output}"
    )
    return 0


def _cmd_animate(args) -> int:
    from .animation import animate, weight_colors
    from .files import load_capture
    from .mesh import save_mesh
    from .rig import Rig

    output = _check_output(args.output)
    capture = load_capture(args.capture)
    mesh = _load_mesh_checked(args.mesh, capture)
    rig = Rig.load(args.rig)
    rig.check_capture(capture)
    frames = (
        parse_frame_range(args.frames)
        if args.frames
        else list(np.arange(rig.frame_range()[0], rig.frame_range()[1] + 1))
    )
    if len(frames) > 1 and not has_frame_token(args.output):
        raise CaptureError(f"-o {args.output}: {len(frames)} frames need $F or $F4 in the output name")
    if args.color and output.suffix.lower() != ".ply":
        raise CaptureError("--color writes a PLY vertex colour: the output must be .ply")
    colors = weight_colors(capture) if args.color else None
    group = parse_group(args.group, mesh.point_count) if args.group else None
    blend = _blend_values(args, mesh, capture)
    frames_iter = animate(
        mesh.points,
        capture,
        rig,
        frames,
        batch=args.batch,
        device=_device_name(args.device),
        method=args.method,
        blend=blend,
        normalize=not args.no_normalize,
        group=group,
    )
    progress = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        progress = tqdm(total=len(frames), unit="frame", desc="warp-skin animate", leave=False)
    written = []
    for frame, points in frames_iter:
        target = Path(expand_frame_tokens(str(output), frame))
        save_mesh(target, mesh, points, colors=colors)
        written.append(target)
        if progress is not None:
            progress.update(1)
    if progress is not None:
        progress.close()
    print(f"warp-skin: wrote {len(written)} frames ({frames[0]:g}-{frames[-1]:g}) {written[0]} .. {written[-1]}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog="warp-skin",
        description="Deform skin meshes by Houdini capture attributes (pCapt, pCaptPath, pCaptData) with Warp.",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)

    info = commands.add_parser("info", help="summarize a capture file")
    info.add_argument("capture", help="capture file (.json or .npz)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--regions", type=int, default=20, help="list at most this many regions")
    info.set_defaults(run=_cmd_info)

    deform = commands.add_parser("deform", help="deform a mesh by a pose file")
    deform.add_argument("mesh", help="rest mesh (.obj or .ply) whose points the capture was made for")
    deform.add_argument("--capture", required=True, help="capture file (.json or .npz)")
    deform.add_argument("--pose", required=True, help="pose file (.json): region world transforms")
    deform.add_argument("-o", "--output", required=True, help="output mesh (.obj or .ply); $F/$F4 for frames")
    deform.add_argument("--frame", type=float, help="deform only this frame of a pose sequence")
    _add_method_options(deform)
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

    animate = commands.add_parser("animate", help="deform a mesh through a rig's animation, one file per frame")
    animate.add_argument("mesh", help="rest mesh (.obj or .ply)")
    animate.add_argument("--capture", required=True, help="capture file made for this mesh and rig")
    animate.add_argument("--rig", required=True, help="rig file (.json) with the animation channels")
    animate.add_argument("--frames", help="frame range, e.g. 1-48 or 1-48:2 (default: the channels' key range)")
    animate.add_argument("-o", "--output", required=True, help="output pattern with $F/$F4, e.g. out/skin.$F4.ply")
    animate.add_argument("--color", action="store_true", help="write the capture weights as PLY vertex colours")
    animate.add_argument("--batch", type=int, default=8, help="frames deformed per call")
    _add_method_options(animate)
    animate.set_defaults(run=_cmd_animate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, or 2 for bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.run(args)
    except CaptureError as error:
        print(f"warp-skin: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        where = f"{error.filename}: " if getattr(error, "filename", None) else ""
        print(f"warp-skin: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warp-skin: error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
