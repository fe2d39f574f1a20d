"""``warp-skin skeleton``: KineFX skeletons from a Houdini skin, a rig or a glTF clip."""

from __future__ import annotations

from pathlib import Path

from ..atomic import make_folders
from ..errors import FileFormatError, GeometryFormatError, UsageError
from ..formats import GLTF_SUFFIXES
from ..pipeline.animation import expand_frame_tokens, has_frame_token
from .frames import _check_frame_names
from .options import _fps, parse_frame_range

__all__ = ["add_parser"]


def _skeleton_frames(args, default: list[float]) -> list[float]:
    if args.frames is not None and args.frame is not None:
        raise UsageError("--frame, --frames: give one of them")
    if args.frames is not None:
        return parse_frame_range(args.frames)
    return [args.frame] if args.frame is not None else default[:1]


def _posed_skeletons(args) -> tuple[dict, str]:
    """``skeleton``'s poses, ``{frame or None: (names, xforms, parents)}``, and what they are."""
    from ..io.houdini import is_houdini_path, read_geometry, rest_skeleton

    source = Path(args.source)
    suffix = source.suffix.lower()
    if is_houdini_path(source):
        for option in ("frame", "frames", "animation"):
            if getattr(args, option) is not None:
                raise UsageError(f"--{option}: a Houdini skin gives its rest skeleton; --{option} is for rigs and glTF")
        try:
            names, xforms, parents = rest_skeleton(read_geometry(source))
        except GeometryFormatError as error:
            raise FileFormatError(f"{source}: {error}") from None
        return {None: (names, xforms, parents)}, "rest skeleton"
    if suffix in GLTF_SUFFIXES:
        from ..io.gltf import load_gltf
        from ..pipeline.animation import GltfSource

        asset = load_gltf(source)
        if not args.animation:
            raise UsageError(f"--animation: say which clip ({', '.join(asset.animations) or 'none'})")
        clip_source = GltfSource(asset, args.animation, _fps(args.fps, 24.0))
        joints = list(dict.fromkeys(j for mesh in asset.meshes for j in mesh.joint_nodes))
        parents = [asset.joint_parent(j, joints) for j in joints]
        names = [asset.node_names[j] for j in joints]
        poses = {}
        for frame in _skeleton_frames(args, clip_source.default_frames()):
            worlds = asset.node_worlds(args.animation, (frame - 1.0) / clip_source.fps)
            poses[frame] = (names, worlds[joints], parents)
        return poses, f"clip {args.animation}"
    if suffix == ".json":
        from ..model.rig import Rig

        if args.animation:
            raise UsageError("--animation: picks a glTF clip; a rig's channels are its animation")
        rig = Rig.load(source)
        parents = rig.region_parents()
        poses = {
            frame: (list(rig.region_paths), rig.region_xforms(frame), parents)
            for frame in _skeleton_frames(args, [rig.frame_range()[0]])
        }
        return poses, "rig"
    raise UsageError(f"{source}: skeletons come from a Houdini skin, a rig file (.json) or a .glb/.gltf")


def _cmd_skeleton(args) -> int:
    from ..io.houdini import Skeleton, is_houdini_path, save_skeleton

    output = Path(args.output)
    if not is_houdini_path(output):
        raise UsageError(f"-o {args.output}: skeletons are Houdini geometry (.bgeo.sc, .bgeo, .geo)")
    poses, kind = _posed_skeletons(args)
    frames = [f for f in poses if f is not None]
    if len(poses) > 1 and not has_frame_token(args.output):
        raise UsageError(f"-o {args.output}: {len(poses)} frames need $F or $F4 in the output name")
    if frames:
        _check_frame_names(output, frames)
    if Path(args.source).resolve() == output.resolve():
        raise UsageError(f"-o {args.output}: is an input of this command; write somewhere else")
    written = []
    for frame, (names, xforms, parents) in poses.items():
        target = Path(expand_frame_tokens(args.output, frame)) if frame is not None else output
        make_folders(target)
        save_skeleton(target, Skeleton(names, xforms, parents))
        written.append(target)
    joints = len(next(iter(poses.values()))[0])
    where = written[0] if len(written) == 1 else f"{written[0]} .. {written[-1]}"
    print(f"warp-skin: wrote the {kind}'s {joints} joints ({len(written)} file{'s' * (len(written) > 1)}): {where}")
    return 0


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    skeleton = commands.add_parser(
        "skeleton", help="write KineFX skeletons: a Houdini skin's rest skeleton, or a rig's or glTF clip's poses"
    )
    skeleton.add_argument(
        "source", help="a captured Houdini skin (its rest skeleton), a rig file (.json) or a skinned .glb/.gltf"
    )
    skeleton.add_argument(
        "-o", "--output", required=True, help="skeleton file (.bgeo.sc, .bgeo, .geo); $F/$F4 for several frames"
    )
    skeleton.add_argument("--frame", type=float, help="the rig's or clip's frame to pose (default: the first)")
    skeleton.add_argument("--frames", help="frames to pose, e.g. 1-48, one file each ($F4 in -o)")
    skeleton.add_argument("--animation", help="glTF clip to play (for .glb/.gltf)")
    skeleton.add_argument("--fps", type=float, help="frames per second of a glTF clip (default 24)")
    skeleton.set_defaults(run=_cmd_skeleton)
