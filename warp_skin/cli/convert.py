"""``warp-skin convert``: glTF skins and UsdSkel stages to meshes, captures and pose files; a mesh to
another format; a Houdini skin's capture to a capture file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import make_folders
from ..errors import UsageError
from ..formats import GLTF_SUFFIXES
from .frames import _mesh_output, _Progress
from .options import (
    _add_capture_form_option,
    _add_progress_option,
    _capture_form,
    _fps,
    _is_usd_scene,
    _progress_every,
    _safe_name,
)

__all__ = ["add_parser"]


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


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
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
