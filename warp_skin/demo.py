"""Built-in demo data: a tube "arm" along -Z with an upper arm and a forearm, and its elbow poses.

Generated in code (no binary blobs): the examples, the tests and the README's quick start use it.
"""

from __future__ import annotations

import math

import numpy as np

from .model.capture import Capture
from .model.xforms import axis_rotation, rotation_x, rotation_z, translation

__all__ = [
    "ARM_LENGTH",
    "ARM_REGION_PATHS",
    "arm_capture",
    "arm_obj_text",
    "arm_points",
    "arm_region_xforms",
    "arm_twist_xforms",
    "bending_tube",
    "ring_radii",
    "rotation_x",
    "rotation_z",
    "translation",
    "tube_faces",
]

ARM_LENGTH = 2.0
"""Shoulder at z = 0, elbow at z = -1, wrist at z = -2 (bones point down -Z, as Houdini's do)."""

ARM_REGION_PATHS = ["upper/cregion 0", "lower/cregion 0"]


def arm_twist_xforms(twist_degrees: float) -> np.ndarray:
    """shape [2, 4, 4]: the forearm twisted about the arm's axis (-Z) by ``twist_degrees``, the upper arm still."""
    return np.stack([np.eye(4), rotation_z(twist_degrees) @ translation(0.0, 0.0, -ARM_LENGTH / 2.0)])


def ring_radii(points: np.ndarray, rings: int) -> np.ndarray:
    """shape [rings]: each ring's mean distance from its centroid (the tube's cross-section radius)."""
    by_ring = points.reshape(rings, -1, 3)
    centres = by_ring.mean(axis=1, keepdims=True)
    return np.linalg.norm(by_ring - centres, axis=2).mean(axis=1)


def _ring_layout(rings: int, segments: int):
    z = np.linspace(0.0, -ARM_LENGTH, rings)
    angle = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    return z, angle


def arm_points(rings: int = 81, segments: int = 32, radius: float = 0.15) -> np.ndarray:
    """shape [rings * segments, 3]: the tube's points, ring by ring from the shoulder."""
    z, angle = _ring_layout(rings, segments)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    points = np.empty((rings, segments, 3))
    points[:, :, :2] = ring[None]
    points[:, :, 2] = z[:, None]
    return points.reshape(-1, 3)


def arm_obj_text(rings: int = 81, segments: int = 32, radius: float = 0.15) -> str:
    """The arm as OBJ text: quads, UVs with a seam (u wraps), per-point normals."""
    points = arm_points(rings, segments, radius)
    lines = ["# warp_skin demo arm: shoulder at z=0, elbow at z=-1, wrist at z=-2", "o arm"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in points]
    # segments + 1 UV columns: the last column repeats the first point at u = 1, the seam.
    lines += [f"vt {u / segments:.9g} {v / (rings - 1):.9g}" for v in range(rings) for u in range(segments + 1)]
    lines += [f"vn {x / radius:.9g} {y / radius:.9g} 0" for x, y, _ in points]
    for ring in range(rings - 1):
        for seg in range(segments):
            nxt = (seg + 1) % segments
            corners = [(ring, seg, seg), (ring + 1, seg, seg), (ring + 1, nxt, seg + 1), (ring, nxt, seg + 1)]
            tokens = []
            for r, s, u in corners:
                point = r * segments + s + 1
                uv = r * (segments + 1) + u + 1
                tokens.append(f"{point}/{uv}/{point}")
            lines.append("f " + " ".join(tokens))
    return "\n".join(lines) + "\n"


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def arm_capture(points: np.ndarray, blend_width: float = 0.4) -> Capture:
    """A two-region capture of the arm: the forearm's weight rises smoothly across the elbow."""
    elbow = ARM_LENGTH / 2.0
    lower = _smoothstep((-points[:, 2] - (elbow - blend_width / 2.0)) / blend_width)
    pairs = np.column_stack([np.zeros(len(points)), 1.0 - lower, np.ones(len(points)), lower])
    # A point fully on one side keeps one influence; its unused pair is (-1, -1), after the used one.
    only_upper, only_lower = lower <= 0.0, lower >= 1.0
    pairs[only_upper, 2:] = -1.0
    pairs[only_lower] = [1.0, 1.0, -1.0, -1.0]
    rest_world = [np.eye(4), translation(0.0, 0.0, -elbow)]
    data = np.concatenate(
        [np.concatenate([np.linalg.inv(m).reshape(-1), [elbow / 2, elbow / 2, 1.0, 1.0]]) for m in rest_world]
    )
    return Capture.from_attributes(pCapt=pairs, pCaptPath=ARM_REGION_PATHS, pCaptData=data, pCaptSkelRoot="/obj")


def arm_region_xforms(elbow_degrees: float, shoulder_degrees: float = 0.0) -> np.ndarray:
    """shape [2, 4, 4]: world transforms of the two regions, child first: world = local . parent_world."""
    upper_world = rotation_x(shoulder_degrees)
    lower_world = rotation_x(elbow_degrees) @ translation(0.0, 0.0, -ARM_LENGTH / 2.0) @ upper_world
    return np.stack([upper_world, lower_world])


def tube_faces(rings: int, segments: int) -> np.ndarray:
    """shape [2 * (rings - 1) * segments, 3]: the tube's (:func:`arm_points`) quads as triangles."""
    ring = np.arange(rings - 1)[:, None] * segments
    seg = np.arange(segments)[None, :]
    a, b = ring + seg, ring + (seg + 1) % segments
    c, d = a + segments, b + segments
    return np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)])


def bending_tube(
    rings: int = 400, segments: int = 128, bones: int = 8, frames: int = 100, wave: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A point sequence to decompose: the arm's tube (2 units long) bent by a chain of ``bones`` joints
    along it, each point blended between its two nearest joints (smoothstep weights), every joint
    swinging by its own sine; ``wave`` adds a ripple running down the tube (a motion no skinning
    reproduces exactly), its height in units.

    Returns:
        (rest points [N, 3], triangles [T, 3], frames [frames, N, 3]), float64.
    """
    rest = arm_points(rings, segments)
    length = ARM_LENGTH / bones
    along = np.clip(-rest[:, 2] / length - 0.5, 0.0, bones - 1.0)  # 0 at joint 0's middle, bones - 1 at the last
    lower = np.minimum(np.floor(along).astype(int), bones - 2) if bones > 1 else np.zeros(len(rest), int)
    blend = _smoothstep(along - lower) if bones > 1 else np.zeros(len(rest))
    out = np.empty((frames, len(rest), 3))
    for f in range(frames):
        time = 2.0 * np.pi * f / max(frames, 1)
        worlds, parent = [], np.eye(4)
        for b in range(bones):
            local = axis_rotation("x", 25.0 * np.sin(time + 0.7 * b)) @ axis_rotation("y", 15.0 * np.sin(2 * time + b))
            pivot = translation(0.0, 0.0, -length * b)
            world = np.linalg.inv(pivot) @ local @ pivot @ parent if b else local
            worlds.append(world)
            parent = world
        worlds = np.stack(worlds)
        homogeneous = np.c_[rest, np.ones(len(rest))]
        first = np.einsum("ni,nij->nj", homogeneous, worlds[lower])[:, :3]
        second = np.einsum("ni,nij->nj", homogeneous, worlds[np.minimum(lower + 1, bones - 1)])[:, :3]
        points = (1.0 - blend)[:, None] * first + blend[:, None] * second
        if wave:
            radial = np.c_[rest[:, :2] / np.linalg.norm(rest[:, :2], axis=1, keepdims=True), np.zeros(len(rest))]
            points += wave * np.sin(6.0 * rest[:, 2] - time)[:, None] * radial
        out[f] = points
    return rest, tube_faces(rings, segments), out
