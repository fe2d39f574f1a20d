"""``warp-skin export``: a skin, its capture and its animation as a skinned character (UsdSkel or glTF:
joints, weights, animation) that its readers deform themselves, rather than a baked cache."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from ..pipeline.animation import has_frame_token
from .options import _fps, _is_usd_scene, parse_frame_range

__all__ = ["add_parser"]


def _export_source(args, output: Path):
    """(the pose source the arguments name, the clips to write or None): a mesh with --rig or --pose (its
    capture from --capture or its own file), a glTF asset (--animation, or every clip into glTF), or a
    UsdSkel stage."""
    from ..pipeline.animation import GltfSource
    from ..pipeline.job import AnimateJob, open_source

    glb_source = Path(args.source).suffix.lower() in GLTF_SUFFIXES
    if _is_usd_scene(args.source) or glb_source:
        for option in ("capture", "rig", "pose"):
            if getattr(args, option):
                raise UsageError(f"--{option}: {args.source} carries its own; leave --{option} out")
    if _is_usd_scene(args.source):
        if args.animation:
            raise UsageError("--animation: picks a glTF clip; a UsdSkel stage has its own animation")
        return open_source(AnimateJob(usd=args.source)), None
    if glb_source:
        from ..io.gltf import load_gltf

        asset = load_gltf(args.source)
        clips = [args.animation] if args.animation else list(asset.animations)
        if not clips:
            raise UsageError(f"{args.source}: has no animation clips to export")
        if not args.animation and output.suffix.lower() not in GLTF_SUFFIXES and len(clips) > 1:
            raise UsageError(f"--animation: a UsdSkel character holds one clip; say which ({', '.join(clips)})")
        return GltfSource(asset, clips[0], _fps(args.fps, 24.0)), clips
    if args.animation:
        raise UsageError("--animation: picks a glTF clip; a mesh is animated by --rig or --pose")
    if bool(args.rig) == bool(args.pose):
        raise UsageError("export: a mesh needs --rig or --pose (one of them), and --capture unless it carries one")
    pattern = bool(args.pose) and has_frame_token(args.pose)  # KineFX skeletons a frame
    if pattern and args.frames is None:
        raise UsageError(f"--pose {args.pose}: a skeleton sequence needs --frames (e.g. --frames 1-48)")
    frames = tuple(parse_frame_range(args.frames)) if pattern else None
    job = AnimateJob(mesh=args.source, capture=args.capture, rig=args.rig, poses=args.pose, pose_frames=frames)
    return open_source(job), None


def _cmd_export(args) -> int:
    from .. import _runtime
    from ..export.skinned import EXPORTERS, export_skinned

    _runtime.quiet_warp()  # blend shape weights are weighted by a kernel: no banner in this process

    output = Path(args.output)
    if output.suffix.lower() not in EXPORTERS:
        raise UsageError(f"-o {args.output}: a skinned character is {', '.join(EXPORTERS)}")
    written = [output] + ([output.with_suffix(".bin")] if output.suffix.lower() == ".gltf" else [])
    for name in (args.source, args.capture, args.rig, args.pose):
        for path in written:
            if name and Path(name).exists() and path.resolve() == Path(name).resolve():
                raise UsageError(f"-o {args.output}: writes {path}, an input of this command; write somewhere else")
    source, clips = _export_source(args, output)
    frames = parse_frame_range(args.frames) if args.frames is not None else None
    fps = _fps(args.fps, getattr(source, "fps", None) or 24.0)
    report = export_skinned(
        source, output, frames, fps=fps, method=args.method, clips=clips, hierarchy=not args.flat_joints
    )
    counts = {len(f) for f in report.clips.values()}
    frames_text = f"{counts.pop()} frames" if len(counts) == 1 else f"{sum(map(len, report.clips.values()))} frames"
    clips_text = f" in {len(report.clips)} clips" if len(report.clips) > 1 else ""
    print(
        f"warp-skin: wrote {output}: {len(report.meshes)} skinned meshes, {len(report.skeletons)} skeletons, "
        f"{frames_text}{clips_text} at {fps:g} fps"
    )
    return 0


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    export = commands.add_parser(
        "export", help="write a skinned character (UsdSkel or glTF: joints, weights, animation), not a baked cache"
    )
    export.add_argument(
        "source",
        help="rest mesh (.obj, .ply, .geo, .bgeo, .bgeo.sc) with --rig or --pose, a skinned .glb/.gltf, or a "
        "UsdSkel stage (.usd, .usda, .usdc, .usdz)",
    )
    export.add_argument(
        "-o",
        "--output",
        required=True,
        help="the character to write (.usd, .usda, .usdc; .glb, or .gltf with its .bin)",
    )
    export.add_argument("--capture", help="capture file (.json, .npz, Houdini); default: the mesh file's own")
    export.add_argument("--rig", help="rig file (.json): its channels are the animation")
    export.add_argument("--pose", help="pose file (.json), or KineFX skeletons (skel.$F4.bgeo.sc with --frames)")
    export.add_argument("--animation", help="glTF clip to export (default: every clip into glTF; UsdSkel needs one)")
    export.add_argument("--frames", help="frames to sample, e.g. 1-48 (default: the source's own range)")
    export.add_argument("--fps", type=float, help="time codes per second (default: the rig's, 24 otherwise)")
    export.add_argument(
        "--method",
        choices=("linear", "dual_quaternion"),
        default="linear",
        help="the skinning method the character asks its readers for (UsdSkel's skel:skinningMethod; glTF is linear)",
    )
    export.add_argument(
        "--flat-joints",
        action="store_true",
        help="write every joint a root, not in the source's hierarchy (glTF nodes, a KineFX capture's capt_parents)",
    )
    export.set_defaults(run=_cmd_export)
