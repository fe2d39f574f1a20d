"""``warp-skin bake``: a UsdSkel stage's skinning baked into point caches, as UsdSkel.BakeSkinning does."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from .frames import _Progress
from .options import _add_progress_option, _device_name, _progress_every, parse_frame_range

__all__ = ["add_parser"]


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


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
    bake = commands.add_parser(
        "bake", help="bake a UsdSkel stage's skinning into point caches, as UsdSkel.BakeSkinning does"
    )
    bake.add_argument("scene", help="a UsdSkel stage (.usd, .usda, .usdc, .usdz)")
    bake.add_argument("-o", "--output", required=True, help="the baked stage (.usd, .usda, .usdc)")
    bake.add_argument("--frames", help="time codes to bake, e.g. 1-48 (default: the stage's whole range)")
    bake.add_argument("--device", default="auto", help="cpu, cuda, cuda:N, or auto (CUDA when present)")
    _add_progress_option(bake)
    bake.set_defaults(run=_cmd_bake)
