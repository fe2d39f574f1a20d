"""``warp-skin weights``: the weight tools (limit, prune, normalize, smooth, mirror, transfer, rename); and
``warp-skin decompose``: weights and bones made from a point sequence of one topology (a ``$F4`` mesh
sequence, a USD or an Alembic cache; SSDR, as Dem Bones does): the capture, the bones' animation and, for
``.usd*``/``.glb``/``.gltf`` outputs, a skinned character."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from ..atomic import make_folders
from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from ..pipeline.animation import expand_frame_tokens, has_frame_token
from .options import (
    _add_progress_option,
    _device_name,
    _fps,
    _OneLineParser,
    _progress_every,
    parse_frame_range,
)

__all__ = ["add_parser"]


def _weights_source(path: str, mesh_name: str | None, capture_path: str | None, *, need_mesh: bool):
    """(mesh or None, capture) of a ``weights`` command's input: a capture file, a Houdini skin, a mesh with
    ``--capture``, or one skinned mesh of a glTF (``--mesh NAME`` where it has several)."""
    from ..io.files import load_capture
    from ..io.houdini import is_houdini_path
    from ..io.mesh import load_mesh

    suffix = Path(path).suffix.lower()
    if suffix in GLTF_SUFFIXES:
        from ..io.gltf import load_gltf

        asset = load_gltf(path)
        names = [m.name for m in asset.meshes]
        if mesh_name is None and len(names) > 1:
            raise UsageError(f"--mesh: {path} has {len(names)} skinned meshes; say which ({', '.join(names)})")
        chosen = asset.meshes[0] if mesh_name is None else next((m for m in asset.meshes if m.name == mesh_name), None)
        if chosen is None:
            raise UsageError(f"--mesh: {path} has no skinned mesh {mesh_name!r} ({', '.join(names)})")
        return chosen.to_mesh(), chosen.capture
    if mesh_name is not None:
        raise UsageError(f"--mesh: picks a glTF's skinned mesh; {path} is not a .glb/.gltf")
    if suffix in (".json", ".npz"):
        if need_mesh:
            raise UsageError(f"{path}: this command works over a mesh's edges: give the mesh, and --capture {path}")
        return None, load_capture(path)
    mesh = load_mesh(path)
    if capture_path is not None:
        capture = load_capture(capture_path)
        capture.check_point_count(mesh.point_count, what=f"mesh {path}")
        return mesh, capture
    if mesh.capture is None:
        kind = "Houdini file" if is_houdini_path(path) else "mesh"
        raise UsageError(f"--capture: the {kind} {path} carries no capture; say which capture file")
    return mesh, mesh.capture


def _write_weights(output: str, mesh, capture, inputs: list) -> None:
    """A ``weights`` result: a capture file, or a Houdini file of the mesh with the new capture."""
    from ..io.files import save_capture
    from ..io.houdini import is_houdini_path
    from ..io.mesh import save_mesh

    target = Path(output)
    for name in inputs:
        if name and Path(name).exists() and target.resolve() == Path(name).resolve():
            raise UsageError(f"-o {output}: is an input of this command; write somewhere else")
    make_folders(target)
    if target.suffix.lower() in (".json", ".npz"):
        save_capture(capture, target)
    elif is_houdini_path(target):
        if mesh is None:
            raise UsageError(f"-o {output}: a Houdini output needs a mesh input (a capture file has no points)")
        save_mesh(target, mesh, capture=capture)
    else:
        raise UsageError(f"-o {output}: weights are written as a capture file (.json, .npz) or a Houdini file")
    print(
        f"warp-skin: wrote {output} ({capture.point_count} points, {capture.region_count} regions, "
        f"K={capture.max_influences})"
    )


def _parse_renames(texts) -> list | None:
    if not texts:
        return None
    pairs = []
    for text in texts:
        left, sep, right = text.partition("=")
        if not sep or not left or not right or left == right:
            raise UsageError(f"--rename: {text!r} is not LEFT=RIGHT (e.g. L_=R_)")
        pairs.append((left, right))
    return pairs


def _cmd_weights(args) -> int:
    from ..device import weights
    from ..io.files import read_point_group

    tool = args.tool
    need_mesh = tool in ("smooth", "mirror", "transfer")
    mesh, capture = _weights_source(args.source, args.mesh, getattr(args, "capture", None), need_mesh=need_mesh)
    inputs = [args.source, getattr(args, "capture", None), getattr(args, "to", None)]
    if tool == "limit":
        result = weights.limit(capture, args.max_influences)
    elif tool == "prune":
        result = weights.prune(capture, args.threshold)
    elif tool == "normalize":
        result = weights.normalize(capture)
    elif tool == "smooth":
        group = read_point_group(args.group, mesh.point_count) if args.group is not None else None
        result = weights.smooth(
            capture, mesh.faces, iterations=args.iterations, step=args.step, group=group,
            max_influences=args.max_influences, device=_device_name(args.device),
        )  # fmt: skip
    elif tool == "mirror":
        result = weights.mirror(
            capture, mesh.points, axis=args.axis, source=args.from_side, rename=_parse_renames(args.rename),
            device=_device_name(args.device),
        )  # fmt: skip
    else:
        from ..io.mesh import load_mesh

        target = load_mesh(args.to)
        result = weights.transfer(
            mesh.points, mesh.faces, capture, target.points, target.faces, max_distance=args.max_distance,
            max_angle=args.max_angle, max_influences=args.max_influences, device=_device_name(args.device),
        )  # fmt: skip
        mesh = target
    _write_weights(args.output, mesh, result, inputs)
    return 0


def add_parser(commands) -> None:
    """Add this family's subcommands (weights, decompose) to the ``warp-skin`` parser's ``commands``."""
    _add_decompose_parser(commands)
    tools = commands.add_parser(
        "weights", help="fix capture weights: limit, prune, normalize, smooth, mirror, transfer"
    ).add_subparsers(dest="tool", required=True, parser_class=_OneLineParser)
    described = {
        "limit": "keep each point's K heaviest regions, renormalized",
        "prune": "drop weights under a threshold, renormalized (a point keeps at least its heaviest)",
        "normalize": "make each point's weights sum to 1",
        "smooth": "Laplacian smoothing of the weights over the mesh's edges",
        "mirror": "copy one side's weights onto the other across a plane, left/right regions swapped",
        "transfer": "weights from a captured mesh onto another mesh (closest point, then inpainting)",
    }
    for name, text in described.items():
        tool = tools.add_parser(name, help=text, description=text)
        mesh_tool = name in ("smooth", "mirror", "transfer")
        tool.add_argument(
            "source",
            help="a mesh (.obj, .ply, Houdini, or a skinned .glb/.gltf)" if mesh_tool
            else "a capture file (.json, .npz), a Houdini skin or a skinned .glb/.gltf",
        )  # fmt: skip
        tool.add_argument("-o", "--output", required=True, help="capture file (.json, .npz) or a Houdini file")
        tool.add_argument("--mesh", help="the skinned mesh of a glTF with several")
        if mesh_tool:
            tool.add_argument("--capture", help="capture file of the mesh (default: a Houdini or glTF mesh's own)")
            tool.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto")
        if name in ("limit", "smooth", "transfer"):
            default = "" if name == "limit" else " (default: the input's)"
            tool.add_argument(
                "--max-influences", type=int, required=name == "limit", help=f"K: regions kept a point{default}"
            )
        if name == "prune":
            tool.add_argument("--threshold", type=float, required=True, help="the smallest weight kept, 0 to 1")
        if name == "smooth":
            tool.add_argument("--iterations", type=int, default=10, help="smoothing steps (default 10)")
            tool.add_argument("--step", type=float, default=0.5, help="step size, 0 < s <= 1 (default 0.5)")
            tool.add_argument("--group", help="smooth only these points (a file of point numbers or ranges)")
        if name == "mirror":
            tool.add_argument("--axis", choices=("x", "y", "z"), default="x", help="the mirror plane's normal")
            tool.add_argument("--from", dest="from_side", choices=("+", "-"), default="+",
                              help="the side copied from (default +: positive onto negative)")  # fmt: skip
            tool.add_argument("--rename", action="append",
                              help="LEFT=RIGHT text swapped both ways in region names (repeatable; "
                              "default: L_/R_, _L/_R, .L/.R, Left/Right, left/right)")  # fmt: skip
        if name == "transfer":
            tool.add_argument("--to", required=True, help="the target mesh to weight")
            tool.add_argument(
                "--max-distance", type=float, help="farthest accepted match (default 5%% of the source's size)"
            )
            tool.add_argument("--max-angle", type=float, default=30.0, help="largest normal angle accepted, degrees")
        tool.set_defaults(run=_cmd_weights)


_CAPTURE_SUFFIXES = (".npz", ".json")
_CHARACTER_SUFFIXES = (".usd", ".usda", ".usdc", *GLTF_SUFFIXES)


def _scene_sequence(args, device: str):
    """(frame numbers, rest mesh, points [F, N, 3]) of a scene deformed here: a glTF clip (--animation) or
    a UsdSkel stage, every skin one after another (world space), the rest mesh the skins' meshes posed as
    the first frame."""
    from ..pipeline.animation import GltfSource, UsdSource, animate_frames, combined_mesh

    source_path = args.frames_source
    if Path(source_path).suffix.lower() in GLTF_SUFFIXES:
        from ..io.gltf import load_gltf

        asset = load_gltf(source_path)
        if not args.animation:
            raise UsageError(f"--animation: say which clip of {source_path} ({', '.join(asset.animations) or 'none'})")
        source = GltfSource(asset, args.animation, _fps(args.fps, 24.0))
    else:
        from ..io.usd_scene import load_usd

        if args.animation:
            raise UsageError("--animation: picks a glTF clip; a UsdSkel stage has its own animation")
        source = UsdSource(load_usd(source_path))
    frames = parse_frame_range(args.frames) if args.frames is not None else source.default_frames()
    points = np.stack([frame.points for frame in animate_frames(source, frames, normals=False, device=device)])
    points = points.astype(np.float64)
    # The rest pose is the first frame, as for a point sequence: the skins' own rest points are in their
    # bind spaces, not where the frames are.
    return frames, dataclasses.replace(combined_mesh(source.skins), points=points[0]), points


def _sequence(args, device: str):
    """(frame numbers, rest mesh, points [F, N, 3]) of the input sequence."""
    from ..io.mesh import Mesh, load_mesh

    source = args.frames_source
    suffix = Path(source).suffix.lower()
    if suffix in GLTF_SUFFIXES:
        return _scene_sequence(args, device)
    if suffix in (".usd", ".usda", ".usdc", ".usdz", ".abc") and not has_frame_token(source):
        if suffix == ".abc":
            from ..io.alembic import read_alembic_cache

            times, points, faces = read_alembic_cache(source, _fps(args.fps, 24.0))
        else:
            from ..errors import FileFormatError
            from ..io.usd import read_point_cache

            try:
                times, points, faces = read_point_cache(source)
            except FileFormatError as error:
                if "(not a cache)" not in str(error):
                    raise
                return _scene_sequence(args, device)  # static meshes: a UsdSkel stage, deformed here
        if args.frames is not None:
            wanted = parse_frame_range(args.frames)
            missing = [f for f in wanted if f not in times]
            if missing:
                raise UsageError(f"--frames: {source} has no time sample {missing[0]:g}")
            keep = [times.index(f) for f in wanted]
            times, points = wanted, points[keep]
        return times, Mesh(points=points[0], faces=faces, source=Path(source)), points
    if args.animation:
        raise UsageError("--animation: picks a glTF clip; a point sequence has no clips")
    if not has_frame_token(source):
        raise UsageError(
            f"{source}: a sequence is a $F4 file pattern (with --frames), a USD or Alembic cache, or a scene "
            "(.glb/.gltf with --animation, a UsdSkel stage)"
        )
    if args.frames is None:
        raise UsageError(f"--frames: {source} is a sequence; say which frames (e.g. --frames 1-100)")
    frames = parse_frame_range(args.frames)
    first = load_mesh(expand_frame_tokens(source, frames[0]))
    points = np.empty((len(frames), first.point_count, 3))
    points[0] = first.points
    for k, frame in enumerate(frames[1:], start=1):
        path = expand_frame_tokens(source, frame)
        mesh = load_mesh(path)
        if mesh.point_count != first.point_count or not np.array_equal(mesh.faces, first.faces):
            raise UsageError(
                f"{path}: {mesh.point_count} points, {len(mesh.faces)} triangles; frame {frames[0]:g} has "
                f"{first.point_count} and {len(first.faces)} (decomposing needs one topology)"
            )
        points[k] = mesh.points
    return frames, first, points


def _cmd_decompose(args) -> int:
    from .. import _runtime
    from ..decomposition.solve import decompose
    from ..io.files import save_capture, save_pose
    from ..io.houdini import Skeleton, is_houdini_path, save_skeleton
    from ..io.mesh import load_mesh, save_mesh

    output = Path(args.output)
    suffix = output.suffix.lower()
    if not (suffix in _CAPTURE_SUFFIXES or suffix in _CHARACTER_SUFFIXES or is_houdini_path(output)):
        raise UsageError(
            f"-o {args.output}: a capture (.npz, .json), a captured Houdini mesh (.bgeo.sc, .bgeo, .geo) or a "
            "skinned character (.usd, .usda, .usdc, .glb, .gltf)"
        )
    if args.poses and Path(args.poses).suffix.lower() != ".json":
        raise UsageError(f"--poses {args.poses}: a pose file is .json")
    if args.skeleton and (not is_houdini_path(args.skeleton) or not has_frame_token(args.skeleton)):
        raise UsageError(f"--skeleton {args.skeleton}: KineFX skeletons a frame, e.g. 'skel.$F4.bgeo.sc'")
    for name in (args.frames_source, args.rest):
        if name and Path(name).exists() and Path(name).resolve() == output.resolve():
            raise UsageError(f"-o {args.output}: is an input of this command; write somewhere else")
    every = _progress_every(args)
    device = _device_name(args.device)
    _runtime.quiet_warp()
    frames, mesh, points = _sequence(args, device)
    if args.rest:
        rest_mesh = load_mesh(args.rest)
        if rest_mesh.point_count != mesh.point_count:
            raise UsageError(f"--rest {args.rest}: {rest_mesh.point_count} points; the sequence has {mesh.point_count}")
        mesh = rest_mesh
    elif args.rest_frame is not None:
        if args.rest_frame not in frames:
            raise UsageError(f"--rest-frame: {args.rest_frame:g} is not among the frames")
        mesh.points = points[frames.index(args.rest_frame)]
    clock = {"last": time.perf_counter()}

    def progress(done: int, rmse: float) -> None:  # a line on stderr every --progress-every seconds
        now = time.perf_counter()
        if every > 0 and now - clock["last"] >= every:
            clock["last"] = now
            print(f"warp-skin: round {done - 1}/{args.iterations}, RMSE {rmse:.4g}", file=sys.stderr, flush=True)

    result = decompose(
        points, mesh.points, bones=args.bones, max_influences=args.max_influences, iterations=args.iterations,
        faces=mesh.faces, smoothness=args.smoothness, tolerance=args.tolerance, precision=args.precision,
        seed=args.seed, device=device, progress=progress,
    )  # fmt: skip
    poses = result.poses(frames)
    if suffix in _CAPTURE_SUFFIXES:  # missing folders made, as for every output here
        make_folders(output)
        save_capture(result.capture, output)
    elif is_houdini_path(output):
        make_folders(output)
        save_mesh(output, mesh, capture=result.capture)
    else:
        from ..export.skinned import export_skinned
        from ..pipeline.animation import PoseSequenceSource

        source = PoseSequenceSource(mesh, result.capture, poses, name=output.stem)
        export_skinned(source, output, frames, fps=_fps(args.fps, 24.0))
    if args.poses:
        make_folders(args.poses)
        save_pose(args.poses, {}, frames={frame: {"xforms": pose.xforms} for frame, pose in poses.items()})
    if args.skeleton:
        for frame, pose in poses.items():
            target = Path(expand_frame_tokens(args.skeleton, frame))
            make_folders(target)
            save_skeleton(target, Skeleton(list(result.capture.paths), np.stack(list(pose.xforms.values()))))
    print(
        f"warp-skin: decomposed {len(frames)} frames of {mesh.point_count} points into {args.bones} bones "
        f"(K={result.capture.max_influences}, {len(result.rmse) - 1} rounds): RMSE {result.rmse[-1]:.3g} "
        f"({result.rmse[-1] / result.size:.2g} of the size); wrote {output}"
    )
    return 0


def _add_decompose_parser(commands) -> None:
    parser = commands.add_parser(
        "decompose", help="turn a point sequence into bones and weights (skinning decomposition, as Dem Bones)"
    )
    parser.add_argument(
        "frames_source",
        metavar="FRAMES",
        help="a mesh sequence ('sim.$F4.ply'), a USD or Alembic (.abc) cache, or a scene deformed here (a "
        ".glb/.gltf clip with --animation, a UsdSkel stage)",
    )
    parser.add_argument("--animation", help="the glTF clip to decompose (for a .glb/.gltf)")
    parser.add_argument(
        "-o", "--output", required=True,
        help="the capture (.npz, .json), the rest mesh captured (.bgeo.sc, .bgeo, .geo), or a skinned character "
        "(.usd, .usda, .usdc, .glb, .gltf)",
    )  # fmt: skip
    parser.add_argument("--frames", help="frames of a $F4 sequence (or of a USD cache's samples), e.g. 1-100")
    parser.add_argument("--bones", type=int, required=True, help="bones to solve for")
    parser.add_argument("--max-influences", type=int, default=4, help="weights a point (1 to 8, default 4)")
    parser.add_argument("--iterations", type=int, default=30, help="rounds of weights and transforms (default 30)")
    parser.add_argument("--rest", help="the rest mesh the weights apply to (default: the first frame)")
    parser.add_argument("--rest-frame", type=float, help="the frame that is the rest pose (default: the first)")
    parser.add_argument("--smoothness", type=float, default=1e-4, help="Laplacian weight smoothness (default 1e-4)")
    parser.add_argument(
        "--tolerance", type=float, default=1e-3,
        help="stop once the RMSE falls by less than this fraction three rounds running (0: every round)",
    )  # fmt: skip
    parser.add_argument(
        "--precision", type=float, default=5e-5,
        help="stop once the RMSE is at most this fraction of the rest mesh's size (bounding-box diagonal; 0: off)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="the clustering's seed (the same seed, the same result)")
    parser.add_argument("--poses", help="also write the bones' world transforms a frame as a pose file (.json)")
    parser.add_argument("--skeleton", help="also write KineFX skeletons a frame ('skel.$F4.bgeo.sc')")
    parser.add_argument("--fps", type=float, help="frames per second of a skinned character (default 24)")
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    _add_progress_option(parser)
    parser.set_defaults(run=_cmd_decompose)
