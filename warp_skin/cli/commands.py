"""The ``warp-skin`` command line.

The only module that prints, exits or looks at the terminal. Bad input ends in one line on stderr,
``warp-skin: error: ...``, and exit status 2, with no traceback and nothing written: every file is written
to a temporary name and renamed into place, so an existing output is never clobbered by a failed run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from .. import _runtime
from ..atomic import make_folders
from ..errors import FileFormatError, GeometryFormatError, UsageError, WarpSkinError, require
from ..formats import ALEMBIC_SUFFIXES, CACHE_SUFFIXES, GLTF_SUFFIXES, USD_SUFFIXES
from ..model.checks import positive_number
from ..pipeline.animation import check_velocity_output, expand_frame_tokens, has_frame_token

__all__ = ["main", "expand_frame_tokens", "parse_frame_range", "parse_group"]


def _whole(low: int, high: int | None = None):
    def check(value) -> str | None:
        if high is not None and not low <= value <= high:
            return f"{value} (a whole number, {low} to {high})"
        return f"{value} (at least {low})" if value < low else None

    return check


def _finite(positive: bool = False, at_most: float | None = None):
    def check(value) -> str | None:
        if at_most is not None and not 0 < value <= at_most:
            return f"{value:g} (greater than 0, at most {at_most:g})"
        if positive and not (math.isfinite(value) and value > 0):
            return f"{value:g} (a positive number)"
        return None if math.isfinite(value) else f"{value:g} (a finite number)"

    return check


# Every numeric option of every command, checked once before a command runs: the user's flag is named.
_OPTION_CHECKS = {
    "batch": _whole(1), "chunk": _whole(1), "retries": _whole(0), "gpus_per_task": _whole(0),
    "max_influences": _whole(1), "smooth_iterations": _whole(0, 10_000), "regions": _whole(0),
    "smooth_step": _finite(positive=True, at_most=1.0), "dropoff": _finite(positive=True),
    "iterations": _whole(0, 10_000), "step": _finite(positive=True, at_most=1.0), "threshold": _finite(),
    "max_distance": _finite(), "max_angle": _finite(),
    "fps": _finite(positive=True), "frame": _finite(), "rest_frame": _finite(),
}  # fmt: skip


def _check_options(args, parser: argparse.ArgumentParser) -> None:
    """Refuse a bad value of any option by its flag, before anything is read or written."""
    for dest, check in _OPTION_CHECKS.items():
        value = getattr(args, dest, None)
        if value is not None and (fault := check(value)) is not None:
            raise UsageError(f"{_flag_of(parser, args, dest)}: {fault}")


# Library parameters whose command-line option has another name.
_PARAMETER_OPTIONS = {"clip": "animation", "blend": "blend_attrib", "shape_targets": "shape_target"}


def _flag_of(parser: argparse.ArgumentParser, args, dest: str) -> str:
    """The command line's flag for a parameter (``smooth_step`` -> ``--smooth-step``)."""
    dest = _PARAMETER_OPTIONS.get(dest, dest)
    for action in _command_parser(parser, args)._actions:
        if action.dest == dest and action.option_strings:
            return max(action.option_strings, key=len)
    return dest


def _command_parser(parser: argparse.ArgumentParser, args) -> argparse.ArgumentParser:
    """The (sub)command's own parser: ``animate``'s, or ``weights smooth``'s."""
    for dest in ("command", "tool"):
        commands = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if commands is None or getattr(args, dest, None) not in commands.choices:
            break
        parser = commands.choices[getattr(args, dest)]
    return parser


def _in_flags(message: str, parser: argparse.ArgumentParser, args) -> str:
    """A library message names parameters (``smooth_step: ...``); on the command line, the flag is named."""
    match = re.match(r"([a-z_]+)(?:, ([a-z_]+))?:", message)
    if match and args is not None:
        flags = [_flag_of(parser, args, name) for name in match.groups() if name]
        if all(flag.startswith("--") for flag in flags):
            return ", ".join(flags) + message[match.end(len(flags)) :]
    return message


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (the usage is one ``--help`` away)."""

    def error(self, message):
        raise UsageError(message)


MAX_FRAMES = 10_000_000
"""Frames one command may take (a farm splits longer shots into --frames ranges)."""


def parse_frame_range(text: str) -> list[float]:
    """``"1-48"``, ``"1-48:2"`` (a step), ``"5"`` or ``"1,5,9"``: the frames, in order."""
    frames: list[float] = []
    number = r"(-?(?:\d+(?:\.\d*)?|\.\d+))"
    for part in text.split(","):
        match = re.fullmatch(rf"\s*{number}\s*(?:-\s*{number}\s*(?::\s*{number[:1] + number[3:]})?)?\s*", part)
        if not match or len(part) > 64:
            shown = text if len(text) <= 40 else text[:40] + "..."
            raise UsageError(f"--frames: {shown!r} is not a frame range like 1-48 or 1-48:2")
        start = float(match.group(1))
        end = float(match.group(2)) if match.group(2) else start
        step = float(match.group(3)) if match.group(3) else 1.0
        if not all(math.isfinite(v) for v in (start, end, step)):
            raise UsageError(f"--frames: {part.strip()!r} holds a number too large")
        if step <= 0 or end < start:
            raise UsageError(f"--frames: {part.strip()!r} must run forwards with a positive step")
        count = int(np.floor((end - start) / step + 1e-9)) + 1
        if count + len(frames) > MAX_FRAMES:
            raise UsageError(f"--frames: {text!r} is {count + len(frames):,} frames; at most {MAX_FRAMES:,} a run")
        frames.extend(start + i * step for i in range(count))
    return frames


def parse_group(text: str, point_count: int) -> np.ndarray:
    """A group: a file of point numbers (whitespace, comma or JSON list) or ranges like ``0-99 200``."""
    path = Path(text)
    if not text.strip():
        raise UsageError("--group: empty (point numbers, ranges like 0-99, or a file of them)")
    if path.is_file():
        try:
            content = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise UsageError(f"--group: {path} is not a text file of point numbers (not UTF-8)") from None
        try:
            values = json.loads(content)
        except (json.JSONDecodeError, ValueError, RecursionError):
            values = None
        if isinstance(values, list):
            for value in values:
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise UsageError(f"--group: {path}: {value!r} is not a point number (a whole number, 0 or more)")
                if value >= point_count:
                    raise UsageError(f"--group: {path}: point {value} is out of range for {point_count} points")
            return np.asarray(values, dtype=np.int64)
        text = content
    numbers = []
    for token in re.split(r"[\s,]+", text.strip()):
        if not token:
            continue
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", token)
        if not match or len(token) > 40:
            raise UsageError(f"--group: {token[:40]!r} is neither a point number, a range like 0-99, nor a file")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) else first
        if last < first:
            raise UsageError(f"--group: range {token!r} runs backwards")
        if last >= point_count:  # before the range is built: 0-100000000000 must not fill the memory
            raise UsageError(f"--group: point {last} is out of range for {point_count} points")
        numbers.extend(range(first, last + 1))
    array = np.asarray(numbers, dtype=np.int64)
    if array.size and array.max() >= point_count:
        raise UsageError(f"--group: point {int(array.max())} is out of range for {point_count} points")
    return array


def _device_name(requested: str) -> str:
    wp = _runtime.quiet_warp()
    if requested == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    with _runtime.silenced_stderr_fd():  # Warp's driver prints its own CUDA lines when asked for a missing GPU
        return str(_runtime.resolve_device(requested))


def _mesh_output(path: str, inputs: list, frame_count: int, chunked: bool = False) -> Path:
    """The output pattern, checked: a known format, a frame token for many frames, not onto an input."""
    from ..io.mesh import mesh_suffix_ok

    output = Path(path)
    suffix = output.suffix.lower()
    if not mesh_suffix_ok(output) and suffix not in CACHE_SUFFIXES + (".npz",):
        raise UsageError(
            f"-o {path}: the output must end in .obj, .ply, .geo, .bgeo, .bgeo.sc, .usd/.usda/.usdc or .abc"
        )
    if suffix == ".npz" and not chunked:
        raise UsageError(f"-o {path}: .npz point caches are written by chunked runs (add --chunk or --scheduler)")
    if suffix in ALEMBIC_SUFFIXES:
        require("alembic3d", "alembic", "Alembic output")  # refused before any frame is deformed
        if chunked:
            raise UsageError(
                f"-o {path}: an Alembic cache is one file written in order; chunked runs write a file a frame "
                "or a USD cache (leave out --chunk/--scheduler/--manifest/--skip-existing/--retries)"
            )
    if suffix not in CACHE_SUFFIXES and frame_count > 1 and not has_frame_token(path):
        raise UsageError(f"-o {path}: {frame_count} frames need $F or $F4 in the output name (or a .usd/.abc file)")
    for name in inputs:
        if name and Path(name).exists() and not has_frame_token(path) and output.resolve() == Path(name).resolve():
            raise UsageError(f"-o {path}: is an input of this command; write somewhere else")
    return output


def _check_frame_names(output: Path, frames: list) -> None:
    """Refuse a pattern that gives two frames one file (``$F4`` with fractional frames): one would
    overwrite the other."""
    if output.suffix.lower() in CACHE_SUFFIXES:
        return
    seen: dict = {}
    for frame in frames:
        name = expand_frame_tokens(str(output), frame)
        if name in seen:
            raise UsageError(f"-o {output}: frames {seen[name]:g} and {frame:g} both write {name} (use $FF)")
        seen[name] = frame


def _method_options(args) -> dict:
    """The deformation options every source takes, from the command line."""
    if args.batch < 1:
        raise UsageError(f"--batch: {args.batch} (at least 1)")
    options = dict(
        method=args.method,
        normalize=not args.no_normalize,
        blend=args.blend_attrib if args.method == "blend" else None,
        normals=not args.no_normals,
        batch=args.batch,
        device=_device_name(args.device),
    )
    if args.method == "delta_mush":
        options.update(smooth_iterations=args.smooth_iterations, smooth_step=args.smooth_step)
    elif args.pin is not None:
        raise UsageError(f"--pin: for --method delta_mush, not {args.method}")
    return options


def parse_shape_weights(text: str | None) -> dict | None:
    """``"smile=0.7,blink=1"`` as {name: weight}; None for None."""
    if text is None:
        return None
    weights = {}
    for part in text.split(","):
        name, equals, value = part.partition("=")
        if not equals or not name.strip():
            raise UsageError(f"--shape-weights: {part!r} is not NAME=WEIGHT")
        try:
            weights[name.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--shape-weights: {value!r} (for {name.strip()!r}) is not a number") from None
        if not math.isfinite(weights[name.strip()]):
            raise UsageError(f"--shape-weights: {value!r} (for {name.strip()!r}) is not finite")
    return weights


def _shape_targets(args) -> list[tuple[str, str]]:
    """--shape-target NAME=MESH entries as (name, path) pairs."""
    targets = []
    for entry in args.shape_target:
        name, equals, path = entry.partition("=")
        if not equals or not name or not path:
            raise UsageError(f"--shape-target: {entry!r} is not NAME=MESH")
        targets.append((name, path))
    return targets


def _attach_shapes(args, source) -> None:
    """--shapes / --shape-target: the blend shapes of a one-mesh source's skin."""
    from ..io.shape_files import shapes_of

    if not (args.shapes or args.shape_target) and args.shape_weights:
        raise UsageError("--shape-weights: give the shapes too (--shapes FILE or --shape-target NAME=MESH)")
    skin = source.skins[0]
    skin.shapes = shapes_of(skin.mesh.points, args.shapes, _shape_targets(args)) or skin.shapes


USD_HELD_NOTICE_BYTES = 2 << 30
"""A single-file USD cache holding more point samples than this gets a notice before the run starts."""


def usd_memory_notice(output: Path, point_count: int, frame_count: int, normals: bool) -> str | None:
    """The line said before a long single-file USD cache: usd-core keeps a layer's every sample in memory
    until the layer is saved, so such a run holds the whole sequence; ``--chunk`` writes value clips."""
    if output.suffix.lower() not in USD_SUFFIXES:
        return None
    held = point_count * frame_count * 12 * (2 if normals else 1)
    if held <= USD_HELD_NOTICE_BYTES:
        return None
    return (
        f"notice: {output} holds every sample in memory until usd-core saves it (about {held / 2**30:.1f} GiB "
        "of points here); --chunk N writes the frames as value clips a manifest stage joins instead"
    )


def _run_frames(source, frames: list, output: Path, args, fps: float) -> int:
    """Deform and write a source's frames: the one path every frame-producing command takes."""
    from ..pipeline.animation import animate_frames, combined_mesh, weight_colors, write_frames

    mesh = combined_mesh(source.skins)
    notice = usd_memory_notice(output, mesh.point_count, len(frames), mesh.normals is not None)
    if notice is not None:
        print(f"warp-skin: {notice}", flush=True)
    colors = None
    if getattr(args, "color", False):
        if output.suffix.lower() != ".ply":
            raise UsageError(f"--color writes PLY vertex colours: -o {output} is not a .ply")
        colors = np.concatenate([weight_colors(skin.capture) for skin in source.skins])
    group = parse_group(args.group, mesh.point_count) if args.group is not None else None
    options = _method_options(args)
    if args.pin is not None:
        options["pinned"] = parse_group(args.pin, mesh.point_count)
    shape_weights = parse_shape_weights(args.shape_weights)
    if shape_weights is not None:
        options["shape_weights"] = shape_weights
    from ..io.houdini import is_houdini_path
    from ..pipeline.animation import houdini_attribute_changes

    changes = houdini_attribute_changes(source.skins) if is_houdini_path(output) else None
    frame_iter = animate_frames(source, frames, group=group, attributes=changes is not None, **options)
    if getattr(args, "velocities", False):
        from ..pipeline.animation import with_velocities

        frame_iter = with_velocities(frame_iter, fps)
    progress = _Progress(len(frames), _progress_every(args))
    # Warp compiles the kernels on a first run (later runs load them from its cache); say so on a
    # terminal if the first frame is slow to come.
    notice = threading.Timer(
        2.0,
        lambda: print("warp-skin: compiling Warp kernels (first run only; cached afterwards)...", file=sys.stderr),
    )
    if sys.stderr.isatty():
        notice.start()

    def frame_written(frame) -> None:
        notice.cancel()
        progress.update(1)

    try:
        written = write_frames(
            output,
            mesh,
            frame_iter,
            fps=fps,
            colors=colors,
            on_frame=frame_written,
            capture_form=_capture_form(args),
            frame_numbers=frames,
        )
    finally:
        notice.cancel()
        progress.close()
    _print_written(written, frames, progress.rate() if len(frames) > 1 else "")
    for line in getattr(getattr(source, "scene", None), "notices", ()):  # a USD stage read leniently
        print(f"warp-skin: notice: {line}")
    if changes is not None and changes.notice(source.skins[0].name):  # after the run: stderr is for errors
        print(f"warp-skin: {changes.notice(source.skins[0].name)}")
    return 0


def _capture_form(args) -> str | None:
    """``--capture-form``: None (a Houdini file keeps the form it was read in) or packed/unpacked."""
    return getattr(args, "capture_form", None)


def _add_capture_form_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--capture-form",
        choices=("packed", "unpacked"),
        help="a Houdini output's capture: packed (boneCapture, Houdini 12+) or unpacked (Capture Attribute "
        "Unpack's boneCapture_index/_data arrays); default: as the input holds it, packed for a new one",
    )


def _add_method_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    parser.add_argument("--no-normalize", action="store_true", help="keep weights as given (residual at rest)")
    parser.add_argument(
        "--method",
        choices=("linear", "dual_quaternion", "blend", "delta_mush"),
        default="linear",
        help="skinning method (delta_mush: linear blending, then Delta Mush)",
    )
    parser.add_argument("--smooth-iterations", type=int, default=10, help="Delta Mush smoothing steps (default 10)")
    parser.add_argument("--smooth-step", type=float, default=0.5, help="Delta Mush step size, 0 < s <= 1 (default 0.5)")
    parser.add_argument("--pin", help="Delta Mush: points held fixed (their linear-blend position), as --group")
    parser.add_argument("--shapes", help="blend shapes file (.json, .npz) of the mesh, applied before skinning")
    parser.add_argument(
        "--shape-target",
        action="append",
        default=[],
        metavar="NAME=MESH",
        help="a blend shape from a whole target mesh (any mesh format, Houdini's too); repeat for more",
    )
    parser.add_argument("--shape-weights", help="blend shape weights for every frame: NAME=W,NAME=W (others 0)")
    parser.add_argument("--blend-attrib", default="dqblend", help="per-point blend attribute for --method blend")
    parser.add_argument("--group", help="deform only these points: a file of point numbers or ranges like 0-99")
    parser.add_argument("--no-normals", action="store_true", help="copy normals instead of deforming them")
    parser.add_argument("--batch", type=int, default=8, help="frames deformed per call (default 8)")


def _houdini_summary(path) -> tuple[dict, object]:
    """A Houdini file's geometry at a glance (counts, primitive kinds, attributes) and its capture or None;
    its primitives need not be polygons."""
    from ..io.houdini import read_capture, read_geometry

    geometry = read_geometry(path)
    try:
        summary = {
            "points": geometry.point_count,
            "vertices": geometry.vertex_count,
            "primitives": geometry.primitive_kinds(),
            "attributes": {
                klass: geometry.attribute_names(klass) for klass in ("point", "vertex", "primitive", "detail")
            },
            "capture_form": geometry.capture_form(),
        }
    except GeometryFormatError as error:
        raise FileFormatError(f"{path}: {error}") from None
    return summary, read_capture(path, geometry) if summary["capture_form"] else None


def _gltf_summary(path) -> dict:
    """A glTF scene at a glance: its meshes (skinned or rigid), joints and clips."""
    from ..io.gltf import load_gltf

    asset = load_gltf(path)
    joints = sorted({j for m in asset.meshes if m.skinned for j in m.joint_nodes})
    return {
        "meshes": [
            {
                "name": m.name,
                "points": len(m.rest_points),
                "triangles": len(m.faces),
                "kind": "skinned" if m.skinned else "rigid",
                "node": asset.node_names[m.node],
                "regions": m.capture.region_count,
                "morph_targets": m.morph_targets,
            }
            for m in asset.meshes
        ],  # fmt: skip
        "points": sum(len(m.rest_points) for m in asset.meshes),
        "joints": [asset.node_names[j] for j in joints],
        "clips": {name: round(seconds, 6) for name, seconds in asset.durations.items()},
    }


def _print_gltf_summary(path, summary: dict, regions: int) -> None:
    meshes = summary["meshes"]
    skinned = sum(m["kind"] == "skinned" for m in meshes)
    print(f"scene        {path}")
    print(f"meshes       {len(meshes)} ({skinned} skinned, {len(meshes) - skinned} rigid), {summary['points']} points")
    for mesh in meshes:
        extra = f", {mesh['morph_targets']} morph targets" if mesh["morph_targets"] else ""
        print(f"  {mesh['kind']:7s}  {mesh['name']:24s} {mesh['points']:7d} points  node {mesh['node']}{extra}")
    shown = ", ".join(summary["joints"][:regions])
    more = f" and {len(summary['joints']) - regions} more" if len(summary["joints"]) > regions else ""
    print(f"joints       {len(summary['joints'])}: {shown}{more}")
    clips = ", ".join(f"{name} ({seconds:g} s)" for name, seconds in summary["clips"].items())
    print(f"clips        {len(summary['clips'])}: {clips or 'none'}")


def _usd_summary(path) -> dict:
    """A UsdSkel stage's skinned prims, skeletons and time range, for ``info``."""
    from ..io.usd_scene import load_usd

    scene = load_usd(path, faces=False)
    prims = []
    for skin in scene.skins:
        prims.append(
            {
                "path": skin.path,
                "kind": "rigid" if skin.kind == "xform" else "points",
                "points": 0 if skin.mesh is None else skin.mesh.point_count,
                "influences": skin.capture.max_influences if skin.skinned else 0,
                "joints": skin.capture.region_count if skin.skinned else 0,
                "method": skin.method,
                "blend_shapes": [] if skin.shapes is None else skin.shapes.names,
                "normals": skin.normals_interpolation,
            }
        )
    return {
        "prims": prims,
        "skeletons": scene.skeleton_count,
        "points": sum(p["points"] for p in prims),
        "start": scene.start,
        "end": scene.end,
        "time_codes_per_second": scene.fps,
        "frames": len(scene.frames()),
    }


def _print_usd_summary(path, summary: dict) -> None:
    prims = summary["prims"]
    print(f"scene        {path}")
    print(f"skinned      {len(prims)} prims, {summary['points']} points, {summary['skeletons']} skeletons")
    for prim in prims:
        shapes = f", blend shapes {', '.join(prim['blend_shapes'])}" if prim["blend_shapes"] else ""
        normals = f", {prim['normals']} normals" if prim["normals"] else ""
        print(
            f"  {prim['kind']:6s}  {prim['path']:36s} {prim['points']:7d} points  K={prim['influences']} of "
            f"{prim['joints']} joints  {prim['method']}{normals}{shapes}"
        )
    print(
        f"time         {summary['start']:g} to {summary['end']:g} ({summary['frames']} frames, "
        f"{summary['time_codes_per_second']:g} time codes a second)"
    )


def _print_mesh_summary(args) -> int:
    """``info MESH.obj|.ply``: what the mesh has; OBJ and PLY hold no capture."""
    from ..io.mesh import load_mesh

    mesh = load_mesh(args.capture)
    summary = {
        "mesh": str(args.capture),
        "points": mesh.point_count,
        "triangles": int(len(mesh.faces)),
        "normals": mesh.normals is not None,
        "capture": None,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"mesh         {args.capture}")
    print(f"points       {summary['points']}  (triangles {summary['triangles']})")
    print(f"normals      {'yes' if summary['normals'] else 'no'}")
    print("capture      none (OBJ and PLY hold no capture: give --capture, or make one with 'warp-skin capture')")
    return 0


def _cmd_info(args) -> int:
    from ..io.files import load_capture
    from ..io.houdini import is_houdini_path

    if args.regions < 0:
        raise UsageError(f"--regions: {args.regions} (a count, 0 or more)")
    if _is_usd_scene(args.capture):
        summary = _usd_summary(args.capture)
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            _print_usd_summary(args.capture, summary)
        return 0
    if Path(args.capture).suffix.lower() in GLTF_SUFFIXES:
        summary = _gltf_summary(args.capture)
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            _print_gltf_summary(args.capture, summary, args.regions)
        return 0
    geometry, capture = None, None
    if is_houdini_path(args.capture):
        geometry, capture = _houdini_summary(args.capture)
    elif Path(args.capture).suffix.lower() in (".obj", ".ply"):
        return _print_mesh_summary(args)
    elif Path(args.capture).suffix.lower() in (".json", ".npz"):
        capture = load_capture(args.capture)
    else:
        raise UsageError(
            f"{args.capture}: info reads captures (.json, .npz), meshes (.obj, .ply), Houdini geometry "
            f"(.geo, .bgeo, .bgeo.sc), glTF (.gltf, .glb) and USD (.usd, .usda, .usdc, .usdz), not "
            f"{Path(args.capture).suffix or 'no extension'!r}"
        )
    summary = capture.summary() if capture is not None else None
    if args.json:
        document = summary if geometry is None else {"geometry": geometry, **(summary or {"capture": None})}
        print(json.dumps(document, indent=2))
        return 0
    if geometry is not None:
        kinds = ", ".join(f"{n} {k}" for k, n in geometry["primitives"].items()) or "none"
        print(f"geometry     {args.capture}")
        print(f"points       {geometry['points']}  (vertices {geometry['vertices']}; primitives: {kinds})")
        for klass, names in geometry["attributes"].items():
            if names:
                print(f"  {klass:9s}  {', '.join(names)}")
        if capture is None:
            print("capture      none (no boneCapture, nor boneCapture_index/_data)")
            return 0
        print(f"capture      {geometry['capture_form']}")
    else:
        print(f"capture      {args.capture}")
        print(f"points       {summary['points']}")
    per_point = summary["influences_per_point"]
    sums = summary["weight_sum"]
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


def _mesh_and_capture(args):
    """The mesh, and its capture: ``--capture``, else the one a Houdini mesh file carries."""
    from ..io.files import load_capture
    from ..io.mesh import load_mesh

    mesh = load_mesh(args.mesh)
    if args.capture:
        return mesh, load_capture(args.capture)
    if mesh.capture is None:
        raise UsageError(f"--capture: {args.mesh} carries no capture (no boneCapture); say which capture file")
    return mesh, mesh.capture


def _poses(args, capture) -> dict:
    """``--pose``: a pose file (one pose or a sequence), or KineFX skeleton files (``skel.$F4.bgeo.sc``)."""
    from ..io.files import Pose, load_pose, load_pose_frames
    from ..io.houdini import is_houdini_path

    if not is_houdini_path(args.pose):
        return load_pose_frames(args.pose)
    if not has_frame_token(args.pose):
        return {1.0: load_pose(args.pose, capture=capture)}
    if args.frames is None:
        raise UsageError(f"--pose {args.pose}: a skeleton sequence needs --frames (e.g. --frames 1-48)")
    poses: dict = {}
    for frame in parse_frame_range(args.frames):
        pose = load_pose(expand_frame_tokens(args.pose, frame), capture=capture)
        poses[frame] = Pose(xforms=pose.xforms, object_xform=None)
    return poses


def _cmd_deform(args) -> int:
    from ..pipeline.animation import PoseSequenceSource

    mesh, capture = _mesh_and_capture(args)
    poses = _poses(args, capture)
    if args.frame is not None:
        if args.frame not in poses:
            raise UsageError(f"--frame: {args.pose} has no frame {args.frame:g}")
        poses = {args.frame: poses[args.frame]}
    if len(poses) > 1 and not has_frame_token(args.output) and Path(args.output).suffix.lower() not in CACHE_SUFFIXES:
        raise UsageError(f"{args.pose} holds {len(poses)} frames: put $F or $F4 in -o, or pick one with --frame")
    output = _mesh_output(args.output, [args.mesh, args.capture, args.pose], len(poses))
    _check_frame_names(output, list(poses))
    if args.frames is not None and not (Path(args.pose).suffix and has_frame_token(args.pose)):
        wanted = parse_frame_range(args.frames)
        missing = [f for f in wanted if f not in poses]
        if missing:
            raise UsageError(f"--frames: {args.pose} has no frame {missing[0]:g}")
        poses = {f: poses[f] for f in wanted}
    if args.velocities:
        check_velocity_output(output, list(poses))
    source = PoseSequenceSource(mesh, capture, poses, name=f"pose file {args.pose}")
    _attach_shapes(args, source)
    return _run_frames(source, list(poses), output, args, fps=_fps(args.fps, 24.0))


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


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "mesh"


def _fps(value, default: float) -> float:
    return default if value is None else positive_number("fps", value, error=UsageError)


def _cmd_animate(args) -> int:
    from ..pipeline.animation import GltfSource, RigSource

    if _is_usd_scene(args.mesh):
        from ..io.usd_scene import load_usd
        from ..pipeline.animation import UsdSource

        for option in ("capture", "rig", "animation", "shapes", "shape_target", "shape_weights"):
            if getattr(args, option):
                flag = "--" + option.replace("_", "-")
                raise UsageError(f"{flag}: a USD stage carries its own skinning and animation; leave {flag} out")
        source = UsdSource(load_usd(args.mesh))
        if not source.skins:
            raise UsageError(f"{args.mesh}: no skinned prim with points to write ({', '.join(source.skipped)})")
        fps = _fps(args.fps, source.fps)
    elif Path(args.mesh).suffix.lower() in GLTF_SUFFIXES:
        from ..io.gltf import load_gltf

        for option in ("capture", "rig"):
            if getattr(args, option):
                raise UsageError(f"--{option}: a .glb/.gltf carries its own; leave --{option} out")
        asset = load_gltf(args.mesh)
        if not args.animation:
            raise UsageError(f"--animation: say which clip ({', '.join(asset.animations) or 'none'})")
        source = GltfSource(asset, args.animation, _fps(args.fps, 24.0))
        fps = source.fps
        if args.shapes or args.shape_target or args.shape_weights:
            raise UsageError("--shapes/--shape-target/--shape-weights: a glTF carries its morph targets and weights")
    else:
        from ..model.rig import Rig

        if not args.rig:
            raise UsageError("animate: a mesh needs --rig (and --capture, unless the mesh file carries one)")
        if args.animation:
            raise UsageError("--animation: picks a glTF clip; a rig's channels are its animation")
        mesh, capture = _mesh_and_capture(args)
        rig = Rig.load(args.rig)
        source = RigSource(mesh, capture, rig, name=f"rig {args.rig}")
        _attach_shapes(args, source)
        fps = _fps(args.fps, source.fps)
    frames = parse_frame_range(args.frames) if args.frames is not None else source.default_frames()
    chunked = bool(args.scheduler or args.skip_existing or args.manifest or args.chunk or args.retries is not None)
    output = _mesh_output(args.output, [args.mesh, args.capture, args.rig], len(frames), chunked)
    _check_frame_names(output, frames)
    if args.velocities:
        check_velocity_output(output, frames)
    if chunked:
        return _animate_chunks(args, frames, output, fps)
    return _run_frames(source, frames, output, args, fps)


def _is_usd_scene(path: str) -> bool:
    """Whether an input is a USD stage (read as a UsdSkel scene)."""
    return Path(path).suffix.lower() in USD_SUFFIXES + (".usdz",)


def _animate_chunks(args, frames: list, output: Path, fps: float) -> int:
    """``animate`` in chunks of frames: over a Dask cluster (``--scheduler``), or here with resumable,
    manifest-recorded writes."""
    from ..atomic import atomic_write
    from ..pipeline.cluster import AnimateJob, animate_to_files, connect, disconnect

    gltf = Path(args.mesh).suffix.lower() in GLTF_SUFFIXES
    houdini_attributes = _houdini_attribute_changes(args, output, gltf)
    options = _method_options(args)
    device = options.pop("device")
    if device != "cpu" and args.scheduler:
        device = None  # each worker takes its own default device (one GPU a worker)
    group = parse_group(args.group, _point_total(args, gltf)) if args.group is not None else None
    if args.pin is not None:
        options["pinned"] = tuple(int(p) for p in parse_group(args.pin, _point_total(args, gltf)))
    workers = int(args.scheduler.split(":")[1]) if (args.scheduler or "").startswith("local:") else 1
    usd = _is_usd_scene(args.mesh)
    job = AnimateJob(
        mesh=None if gltf or usd else args.mesh,
        capture=args.capture,
        rig=args.rig,
        gltf=args.mesh if gltf else None,
        usd=args.mesh if usd else None,
        clip=args.animation,
        fps=fps,
        group=None if group is None else tuple(int(g) for g in group),
        device=device,
        threads=max(1, (os.cpu_count() or 1) // workers),
        color=args.color,
        shapes=args.shapes,
        shape_targets=tuple(_shape_targets(args)) or None,
        shape_weights=tuple(sorted((parse_shape_weights(args.shape_weights) or {}).items())) or None,
        velocities=args.velocities,
        capture_form=_capture_form(args),
        houdini_attributes=houdini_attributes is not None,
        **options,
    )
    progress = _Progress(len(frames), _progress_every(args))  # its flag checked before a cluster is joined
    client = connect(args.scheduler) if args.scheduler else None
    try:
        manifest = animate_to_files(
            job,
            frames,
            output,
            chunk=args.chunk or 16,
            client=client,
            retries=2 if args.retries is None else args.retries,
            skip_existing=args.skip_existing,
            gpus_per_task=args.gpus_per_task,
            on_progress=progress.update,
        )
    finally:
        progress.close()
        if client is not None:
            disconnect(client)
    if args.manifest:
        make_folders(Path(args.manifest))
        with atomic_write(args.manifest, "w") as stream:
            json.dump(manifest.to_json(), stream, indent=1)
            stream.write("\n")
    print(f"warp-skin: {manifest.summary()}")
    if houdini_attributes is not None and houdini_attributes.notice(args.mesh):
        print(f"warp-skin: {houdini_attributes.notice(args.mesh)}")
    return 1 if manifest.failed else 0


def _houdini_attribute_changes(args, output: Path, gltf: bool):
    """What a chunked run of a Houdini skin into Houdini files does to the skin's other attributes
    (:class:`warp_skin.houdini.AttributeChanges`), or None for any other run."""
    from ..io.houdini import deformable_attributes, is_houdini_path, read_geometry

    if gltf or not (is_houdini_path(output) and is_houdini_path(args.mesh)):
        return None
    return deformable_attributes(read_geometry(args.mesh))


def _point_total(args, gltf: bool) -> int:
    """All the source's points (for --group): a mesh's, or every skinned mesh's of a glTF asset."""
    if gltf:
        from ..io.gltf import load_gltf

        return sum(len(m.rest_points) for m in load_gltf(args.mesh).meshes)
    if _is_usd_scene(args.mesh):
        from ..io.usd_scene import load_usd

        return sum(s.mesh.point_count for s in load_usd(args.mesh, faces=False).skins if s.mesh is not None)
    from ..io.mesh import load_mesh

    return load_mesh(args.mesh).point_count


class _Progress:
    """Frames done on a long run, with frames/s: a tqdm bar on a terminal; in log mode (stderr not a
    terminal: a farm job's log, a pipe) one line every ``every`` seconds (0: none), on stderr as a bar
    would be, so that stdout keeps only the run's summary."""

    def __init__(self, total: int | None, every: float, desc: str = "warp-skin"):
        self.total, self.every, self.done = total, every, 0
        self.start = self.last = time.perf_counter()
        self.bar = None
        if sys.stderr.isatty() and (total is None or total > 1):
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="frame", desc=desc, leave=False)

    def update(self, count: int = 1, total: int | None = None) -> None:
        self.done += count
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.update(count)
            return
        now = time.perf_counter()
        if self.every > 0 and now - self.last >= self.every:
            self.last = now
            rate = self.done / (now - self.start)
            left = f", about {(self.total - self.done) / rate:.0f} s left" if self.total and rate > 0 else ""
            of = f"/{self.total}" if self.total else ""
            print(f"warp-skin: {self.done}{of} frames, {rate:.1f} frames/s{left}", file=sys.stderr, flush=True)

    def rate(self) -> str:
        """`` in 2.1 s (22.9 frames/s)``: the run so far, for its summary line."""
        seconds = time.perf_counter() - self.start
        return f" in {seconds:.1f} s ({self.done / seconds if seconds > 0 else 0.0:.1f} frames/s)"

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _add_progress_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--progress-every",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="when stderr is not a terminal (a log), report frames done and frames/s this often (0: never; "
        "default 10); on a terminal a progress bar shows them",
    )


def _progress_every(args) -> float:
    every = args.progress_every
    if not np.isfinite(every) or every < 0:
        raise UsageError(f"--progress-every: {every:g} (seconds, 0 or more)")
    return every


def _print_written(written: list[Path], frames: list[float], rate: str = "") -> None:
    if len(written) == 1 and len(frames) == 1:
        print(f"warp-skin: wrote {written[0]}")
    elif len(written) == 1:
        print(f"warp-skin: wrote {len(frames)} frames ({frames[0]:g}-{frames[-1]:g}) to {written[0]}{rate}")
    else:
        span = f"{frames[0]:g}-{frames[-1]:g}"
        print(f"warp-skin: wrote {len(written)} frames ({span}) {written[0]} .. {written[-1]}{rate}")


def _export_capture(args) -> int:
    """``convert SKIN -o cap.json``: a mesh file's capture (a Houdini skin's, packed or unpacked) as a
    capture file."""
    from ..io.files import load_capture, save_capture

    if args.capture:
        raise UsageError(f"--capture: -o {args.output} is a capture file; it is written from {args.asset}'s own")
    if Path(args.output).resolve() == Path(args.asset).resolve():
        raise UsageError(f"-o {args.output}: is an input of this command; write somewhere else")
    capture = load_capture(args.asset)
    make_folders(Path(args.output))
    save_capture(capture, args.output)
    print(
        f"warp-skin: wrote {args.output} ({capture.point_count} points, {capture.region_count} regions, "
        f"K={capture.max_influences})"
    )
    return 0


def _convert_mesh(args) -> int:
    from ..io.files import load_capture
    from ..io.mesh import load_mesh, mesh_suffix_ok, save_mesh

    output = Path(args.output)
    if output.suffix.lower() in (".json", ".npz"):
        return _export_capture(args)
    if not mesh_suffix_ok(output):
        raise UsageError(f"-o {args.output}: meshes convert to .obj, .ply, .geo, .bgeo or .bgeo.sc")
    mesh = load_mesh(args.asset)
    capture = load_capture(args.capture) if args.capture else None
    if capture is not None:
        capture.check_point_count(mesh.point_count, what=f"mesh {args.asset}")
    _mesh_output(args.output, [args.asset, args.capture], 1)
    make_folders(output)
    if _capture_form(args) is not None:
        from ..io.houdini import is_houdini_path

        if not is_houdini_path(output):
            raise UsageError(f"--capture-form: -o {args.output} is not a Houdini file")
        if (capture or mesh.capture) is None:
            raise UsageError(f"--capture-form: {args.asset} carries no capture; give --capture")
        save_mesh(output, mesh, capture=capture, capture_form=_capture_form(args))
    else:
        save_mesh(output, mesh, capture=capture)
    kept = capture or mesh.capture
    detail = f" with its capture ({kept.region_count} regions)" if kept is not None and ".geo" in output.name else ""
    print(f"warp-skin: wrote {output} ({mesh.point_count} points{detail})")
    return 0


def _convert_usd(args) -> int:
    """A UsdSkel stage as files: each skinned prim's bound rest mesh, its capture (one region a joint),
    its poses at every frame (the joints' skinning transforms in world space) and its blend shapes."""
    from ..io.files import save_capture, save_pose
    from ..io.mesh import save_mesh
    from ..io.shape_files import save_shapes
    from ..io.usd_scene import load_usd
    from ..pipeline.animation import UsdSource

    if args.capture:
        raise UsageError("--capture: a USD stage carries its own")
    source = UsdSource(load_usd(args.asset))
    folder = Path(args.output)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"-o {args.output}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    frames = source.default_frames()
    poses = {frame: source.poses(frame) for frame in frames}
    written = 0
    for i, skin in enumerate(source.skins):
        name = _safe_name(skin.name)
        save_mesh(folder / f"{name}.{args.format}", skin.mesh)
        save_capture(skin.capture, folder / f"{name}.capture.{args.capture_format}")
        per_frame = {f: {"xforms": dict(zip(skin.capture.paths, poses[f][i][0], strict=True))} for f in frames}
        save_pose(folder / f"{name}.pose.json", {}, frames=per_frame)
        written += 3
        if skin.shapes is not None:
            save_shapes(folder / f"{name}.shapes.json", skin.shapes)
            written += 1
    left_out = f"; left out {len(source.skipped)} prims with no points" if source.skipped else ""
    print(
        f"warp-skin: wrote {written} files for {len(source.skins)} skinned prims at {len(frames)} frames to "
        f"{folder}{left_out}"
    )
    return 0


def _cmd_convert(args) -> int:
    if _is_usd_scene(args.asset):
        return _convert_usd(args)
    if Path(args.asset).suffix.lower() not in GLTF_SUFFIXES:
        return _convert_mesh(args)
    if args.capture:
        raise UsageError("--capture: a .glb/.gltf carries its own")
    from ..io.files import save_capture, save_pose
    from ..io.gltf import load_gltf
    from ..io.mesh import save_mesh
    from ..pipeline.animation import GltfSource

    fps = _fps(args.fps, 24.0)
    asset = load_gltf(args.asset)
    folder = Path(args.output)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"-o {args.output}: exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    names = [_safe_name(m.name) for m in asset.meshes]
    written = 0
    for name, mesh in zip(names, asset.meshes, strict=True):
        save_mesh(folder / f"{name}.{args.format}", mesh.to_mesh())
        save_capture(mesh.capture, folder / f"{name}.capture.{args.capture_format}")
        written += 2
    # Each clip's node hierarchy is evaluated once, at all its frames, for every mesh.
    clip_frames = {clip: GltfSource(asset, clip, fps).default_frames() for clip in asset.animations}
    progress = _Progress(sum(map(len, clip_frames.values())), _progress_every(args), desc="warp-skin convert")
    try:
        for clip, frames in clip_frames.items():
            worlds = asset.node_worlds_at(clip, (np.asarray(frames) - 1.0) / fps)
            for name, mesh in zip(names, asset.meshes, strict=True):
                poses = {
                    frame: {"xforms": dict(zip(mesh.capture.paths, xforms, strict=True))}
                    for frame, xforms in zip(frames, worlds[:, mesh.joint_nodes], strict=True)
                }
                save_pose(folder / f"{name}.{_safe_name(clip)}.pose.json", {}, frames=poses)
                written += 1
            progress.update(len(frames))
    finally:
        progress.close()
    for mesh in asset.meshes:
        if mesh.renormalized_points:
            print(
                f"warp-skin: {mesh.name}: {mesh.renormalized_points} points' weights did not sum to 1 "
                "and were renormalized"
            )
    print(
        f"warp-skin: wrote {written} files for {len(asset.meshes)} meshes "
        f"({sum(m.skinned for m in asset.meshes)} skinned) and "
        f"{len(asset.animations)} clips at {fps:g} fps to {folder}"
    )
    return 0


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
        report = bake_usd(args.scene, output, frames=frames, device=_device_name(args.device), progress=frame_done)
    finally:
        progress.close()
    for notice in report.notices:
        print(f"warp-skin: notice: {notice}")
    print(
        f"warp-skin: baked {len(report.point_prims)} point prims and {len(report.xform_prims)} rigid transforms at "
        f"{len(report.frames)} frames to {report.output}{progress.rate()}"
    )
    return 0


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


def _add_weights_parser(commands) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = _OneLineParser(
        prog="warp-skin",
        description="Deform skin meshes by Houdini capture attributes (pCapt, pCaptPath, pCaptData) with Warp.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"warp-skin {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)

    info = commands.add_parser(
        "info", help="summarize a capture, a mesh, a Houdini file's geometry and capture, a glTF or a USD scene"
    )
    info.add_argument(
        "capture",
        help="capture file (.json, .npz), mesh (.obj, .ply), Houdini geometry (.geo, .bgeo, .bgeo.sc: its capture, "
        "if any), a .glb/.gltf scene or a UsdSkel stage (.usd, .usda, .usdc, .usdz)",
    )
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--regions", type=int, default=20, help="list at most this many regions")
    info.set_defaults(run=_cmd_info)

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

    convert = commands.add_parser(
        "convert", help="glTF skins to meshes, captures and pose files; or a mesh to another format"
    )
    convert.add_argument(
        "asset", help="skinned .glb/.gltf, a UsdSkel stage (.usd*), or a mesh (.obj, .ply, .geo, .bgeo, .bgeo.sc)"
    )
    convert.add_argument(
        "-o",
        "--output",
        required=True,
        help="folder (glTF), or the mesh file to write (a Houdini file keeps its capture)",
    )
    convert.add_argument("--capture", help="a capture to write into a Houdini output as boneCapture")
    convert.add_argument("--format", choices=("ply", "obj"), default="ply", help="mesh format")
    convert.add_argument("--capture-format", choices=("npz", "json"), default="json", help="capture file format")
    convert.add_argument("--fps", type=float, default=24.0, help="frames per second of the pose files")
    _add_capture_form_option(convert)
    _add_progress_option(convert)
    convert.set_defaults(run=_cmd_convert)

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

    bake = commands.add_parser(
        "bake", help="bake a UsdSkel stage's skinning into point caches, as UsdSkel.BakeSkinning does"
    )
    bake.add_argument("scene", help="a UsdSkel stage (.usd, .usda, .usdc, .usdz)")
    bake.add_argument("-o", "--output", required=True, help="the baked stage (.usd, .usda, .usdc)")
    bake.add_argument("--frames", help="time codes to bake, e.g. 1-48 (default: the stage's whole range)")
    bake.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    _add_progress_option(bake)
    bake.set_defaults(run=_cmd_bake)
    _add_weights_parser(commands)
    return parser


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every open temporary file is removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, 1 when frames failed, 2 for bad input, 130/143
    when interrupted or terminated)."""
    parser = build_parser()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    args = None
    try:
        args = parser.parse_args(argv)
        _check_options(args, parser)
        # The one-line contract: numpy's floating-point warnings and Python warnings are not the user's
        # message; every value they warn of is checked where it is used and refused by name.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            return args.run(args)
    except _Terminated:
        print("warp-skin: error: terminated", file=sys.stderr)
        return 143
    except WarpSkinError as error:
        print(f"warp-skin: error: {_in_flags(str(error), parser, args)}", file=sys.stderr)
        return 2
    except OSError as error:
        where = f"{error.filename}: " if getattr(error, "filename", None) else ""
        print(f"warp-skin: error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warp-skin: error: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
