"""Shared flag checks and parsers of the ``warp-skin`` commands: every numeric option checked by its
flag, frame ranges, groups and shape weights parsed strictly, the method, capture-form and progress
options, library parameter names mapped to flags.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np

from .. import _runtime
from ..errors import UsageError
from ..formats import USD_SUFFIXES
from ..model.checks import positive_number

__all__ = ["parse_frame_range", "parse_shape_weights"]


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
    "max_distance": _finite(), "max_angle": _finite(), "clip_writers": _whole(0, 256),
    "fps": _finite(positive=True), "frame": _finite(), "rest_frame": _finite(),
}  # fmt: skip


def _check_options(args, parser: argparse.ArgumentParser) -> None:
    """Refuse a bad value of any option by its flag, before anything is read or written."""
    for dest, check in _OPTION_CHECKS.items():
        value = getattr(args, dest, None)
        if value is not None and (fault := check(value)) is not None:
            raise UsageError(f"{_flag_of(parser, args, dest)}: {fault}")


# Library parameters whose command-line option has another name.
_PARAMETER_OPTIONS = {
    "clip": "animation", "blend": "blend_attrib", "shape_targets": "shape_target", "pinned": "pin", "poses": "pose",
}  # fmt: skip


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


def _device_name(requested: str) -> str:
    wp = _runtime.quiet_warp()
    if requested == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    with _runtime.silenced_stderr_fd():  # Warp's driver prints its own CUDA lines when asked for a missing GPU
        return str(_runtime.resolve_device(requested))


def _job(args, output, **inputs):
    """The run the flags describe, as a :class:`~warp_skin.pipeline.job.AnimateJob` of ``inputs`` (its
    files), the flags mapped to its options; nothing is read."""
    from ..io.houdini import is_houdini_path
    from ..pipeline.job import AnimateJob

    if args.batch < 1:
        raise UsageError(f"--batch: {args.batch} (at least 1)")
    if args.method != "delta_mush" and args.pin is not None:
        raise UsageError(f"--pin: for --method delta_mush, not {args.method}")
    shapes = getattr(args, "shapes", None)
    targets = tuple(_shape_targets(args)) if getattr(args, "shape_target", None) else None
    weights = parse_shape_weights(getattr(args, "shape_weights", None))
    if weights and not (shapes or targets):
        raise UsageError("--shape-weights: give the shapes too (--shapes FILE or --shape-target NAME=MESH)")
    return AnimateJob(
        **inputs,
        fps=args.fps,
        method=args.method,
        normalize=not args.no_normalize,
        group=args.group,
        blend=args.blend_attrib if args.method == "blend" else None,
        normals=not args.no_normals,
        batch=args.batch,
        device=_device_name(args.device),
        color=getattr(args, "color", False),
        smooth_iterations=args.smooth_iterations,
        smooth_step=args.smooth_step,
        pinned=args.pin,
        shapes=shapes,
        shape_targets=targets,
        shape_weights=tuple(sorted(weights.items())) if weights else None,
        velocities=getattr(args, "velocities", False),
        capture_form=_capture_form(args),
        houdini_attributes=is_houdini_path(output),
    )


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


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "mesh"


def _fps(value, default: float) -> float:
    return default if value is None else positive_number("fps", value, error=UsageError)


def _is_usd_scene(path: str) -> bool:
    """Whether an input is a USD stage (read as a UsdSkel scene)."""
    return Path(path).suffix.lower() in USD_SUFFIXES + (".usdz",)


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
