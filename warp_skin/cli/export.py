"""``warp-skin export``: a skin, its capture and its animation as a UsdSkel character (joints, weights,
animation) that UsdSkel readers deform themselves, rather than a baked cache."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from .deform import _mesh_and_capture, _poses
from .options import _fps, _is_usd_scene, parse_frame_range

__all__ = ["add_parser"]


def _export_source(args):
    """The pose source the arguments name: a mesh with --rig or --pose (its capture from --capture or its
    own file), or a glTF clip (--animation)."""
    from ..pipeline.animation import GltfSource, PoseSequenceSource, RigSource

    if _is_usd_scene(args.source):
        raise UsageError(f"{args.source}: a UsdSkel stage is a skinned character already; export reads meshes and glTF")
    if Path(args.source).suffix.lower() in GLTF_SUFFIXES:
        from ..io.gltf import load_gltf

        for option in ("capture", "rig", "pose"):
            if getattr(args, option):
                raise UsageError(f"--{option}: a .glb/.gltf carries its own; leave --{option} out")
        asset = load_gltf(args.source)
        if not args.animation:
            raise UsageError(f"--animation: say which clip ({', '.join(asset.animations) or 'none'})")
        return GltfSource(asset, args.animation, _fps(args.fps, 24.0))
    if args.animation:
        raise UsageError("--animation: picks a glTF clip; a mesh is animated by --rig or --pose")
    if bool(args.rig) == bool(args.pose):
        raise UsageError("export: a mesh needs --rig or --pose (one of them), and --capture unless it carries one")
    mesh, capture = _mesh_and_capture(args.source, args.capture)
    if args.rig:
        from ..model.rig import Rig

        return RigSource(mesh, capture, Rig.load(args.rig), name=Path(args.source).stem)
    return PoseSequenceSource(mesh, capture, _poses(args, capture), name=Path(args.source).stem)


def _cmd_export(args) -> int:
    from ..pipeline.export import USD_EXPORT_SUFFIXES, export_usd_skel

    output = Path(args.output)
    if output.suffix.lower() in GLTF_SUFFIXES:
        raise UsageError(f"-o {args.output}: export writes UsdSkel (.usd, .usda, .usdc); glTF output is not written")
    if output.suffix.lower() not in USD_EXPORT_SUFFIXES:
        raise UsageError(f"-o {args.output}: a UsdSkel character is .usd, .usda or .usdc")
    for name in (args.source, args.capture, args.rig, args.pose):
        if name and Path(name).exists() and output.resolve() == Path(name).resolve():
            raise UsageError(f"-o {args.output}: is an input of this command; write somewhere else")
    source = _export_source(args)
    frames = parse_frame_range(args.frames) if args.frames is not None else None
    fps = _fps(args.fps, getattr(source, "fps", None) or 24.0)
    report = export_usd_skel(source, output, frames, fps=fps, method=args.method)
    print(
        f"warp-skin: wrote {output}: {len(report.meshes)} skinned meshes, {len(report.skeletons)} skeletons, "
        f"{len(report.frames)} frames at {fps:g} fps"
    )
    return 0


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    export = commands.add_parser(
        "export", help="write a skinned character (UsdSkel: joints, weights, animation), not a baked cache"
    )
    export.add_argument(
        "source", help="rest mesh (.obj, .ply, .geo, .bgeo, .bgeo.sc) with --rig or --pose, or a skinned .glb/.gltf"
    )
    export.add_argument("-o", "--output", required=True, help="the character to write (.usd, .usda, .usdc)")
    export.add_argument("--capture", help="capture file (.json, .npz, Houdini); default: the mesh file's own")
    export.add_argument("--rig", help="rig file (.json): its channels are the animation")
    export.add_argument("--pose", help="pose file (.json), or KineFX skeletons (skel.$F4.bgeo.sc with --frames)")
    export.add_argument("--animation", help="glTF clip to export (for .glb/.gltf)")
    export.add_argument("--frames", help="frames to sample, e.g. 1-48 (default: the source's own range)")
    export.add_argument("--fps", type=float, help="time codes per second (default: the rig's, 24 otherwise)")
    export.add_argument(
        "--method",
        choices=("linear", "dual_quaternion"),
        default="linear",
        help="the skinning method the character asks its readers for (skel:skinningMethod)",
    )
    export.set_defaults(run=_cmd_export)
