"""``warp-skin weights``: the weight tools (limit, prune, normalize, smooth, mirror, transfer, rename)."""

from __future__ import annotations

from pathlib import Path

from ..atomic import make_folders
from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from .options import _device_name, _OneLineParser, parse_group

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
        group = parse_group(args.group, mesh.point_count) if args.group is not None else None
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
