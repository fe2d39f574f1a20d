"""``warp-skin info``: a capture, a mesh, a Houdini file, a glTF or a UsdSkel stage summarized."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import FileFormatError, GeometryFormatError, UsageError
from ..formats import GLTF_SUFFIXES
from .options import _is_usd_scene

__all__ = ["add_parser"]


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


def add_parser(commands) -> None:
    """Add this family's subcommands to the ``warp-skin`` parser's ``commands``."""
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
