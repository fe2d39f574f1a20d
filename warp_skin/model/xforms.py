"""Row-vector transform maths in one place (numpy, float64): rotations, TRS, quaternions, slerp, Hermite.

Conventions, as Houdini's UT_Matrix4 and OpenUSD's GfMatrix4d: a point is a row vector, ``p' = p . M``;
a 4x4 is row-major with the translation in its last row (elements 12, 13, 14); transforms compose left
to right, child first: ``world = local . parent_world``. Angles are in degrees unless a name says
radians. Quaternions are ``(x, y, z, w)``, as glTF and Warp store them.

The rig (Houdini's ``srt`` bones), the demo arm and the glTF reader all build their matrices here.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import RigError

__all__ = [
    "ROTATE_ORDERS",
    "axis_rotation",
    "euler_matrix",
    "hermite",
    "quat_matrix",
    "rotation_x",
    "rotation_y",
    "rotation_z",
    "slerp",
    "srt_matrix",
    "translation",
    "trs_matrix",
]

ROTATE_ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")
"""Houdini's rotate orders: the first axis named applies first."""

_AXIS_PLANES = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}


def translation(x: float, y: float, z: float) -> np.ndarray:
    """shape [4, 4]: the row-vector translation by (x, y, z) (in the last row)."""
    matrix = np.eye(4)
    matrix[3, :3] = (x, y, z)
    return matrix


def axis_rotation(axis: str, degrees: float) -> np.ndarray:
    """shape [4, 4]: the row-vector rotation about ``"x"``, ``"y"`` or ``"z"``, right-handed, by ``degrees``."""
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = _AXIS_PLANES[axis]
    matrix = np.eye(4)
    # Row vectors: p' = p . M, so the sine above the diagonal turns +i toward +j.
    matrix[i, i], matrix[i, j], matrix[j, i], matrix[j, j] = c, s, -s, c
    return matrix


def rotation_x(degrees: float) -> np.ndarray:
    """shape [4, 4]: row-vector rotation about +X by ``degrees``."""
    return axis_rotation("x", degrees)


def rotation_y(degrees: float) -> np.ndarray:
    """shape [4, 4]: row-vector rotation about +Y by ``degrees``."""
    return axis_rotation("y", degrees)


def rotation_z(degrees: float) -> np.ndarray:
    """shape [4, 4]: row-vector rotation about +Z by ``degrees``."""
    return axis_rotation("z", degrees)


def euler_matrix(r, rord: str = "xyz") -> np.ndarray:
    """shape [4, 4]: row-vector rotation for degrees ``r = (rx, ry, rz)``; the first axis of ``rord`` applies first.

    Raises:
        RigError: ``rord`` is not one of :data:`ROTATE_ORDERS`.
    """
    if rord not in ROTATE_ORDERS:
        raise RigError(f"rord: {rord!r} is not one of {', '.join(ROTATE_ORDERS)}")
    matrix = np.eye(4)
    for axis in rord:
        matrix = matrix @ axis_rotation(axis, float(r["xyz".index(axis)]))
    return matrix


def srt_matrix(t, r, rord: str = "xyz", s=(1.0, 1.0, 1.0)) -> np.ndarray:
    """shape [4, 4]: Houdini's ``srt`` transform order, row vectors: scale, then rotate, then translate."""
    scale = np.diag([*map(float, s), 1.0])
    return scale @ euler_matrix(r, rord) @ translation(*np.asarray(t, dtype=np.float64))


def quat_matrix(q) -> np.ndarray:
    """shape [4, 4]: the row-vector rotation of quaternion ``q = (x, y, z, w)`` (normalized first).

    The transpose of the usual column-vector rotation matrix.
    """
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    column = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    matrix = np.eye(4)
    matrix[:3, :3] = column.T
    return matrix


def trs_matrix(t, r, s) -> np.ndarray:
    """shape [4, 4]: row-vector ``S . R . T`` from translation ``t``, quaternion ``r`` (x, y, z, w), scale ``s``.

    The same transform as glTF's column-vector ``T . R . S``.
    """
    return np.diag([*map(float, s), 1.0]) @ quat_matrix(r) @ translation(*np.asarray(t, dtype=np.float64))


def slerp(a, b, u: float) -> np.ndarray:
    """The unit quaternion a fraction ``u`` of the way from ``a`` to ``b``, on the short path."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if np.dot(a, b) < 0:
        b = -b
    dot = min(1.0, float(np.dot(a, b)))
    if dot > 0.9995:  # nearly parallel: the chord is as good and has no 0/0
        out = a + u * (b - a)
    else:
        theta = math.acos(dot)
        out = (math.sin((1 - u) * theta) * a + math.sin(u * theta) * b) / math.sin(theta)
    return out / np.linalg.norm(out)


def hermite(p0, m0, p1, m1, u: float):
    """Cubic Hermite interpolation at ``u`` in [0, 1] between values ``p0``, ``p1`` with tangents ``m0``, ``m1``.

    The tangents are per unit of ``u`` (multiply per-frame or per-second slopes by the interval first).
    """
    u2, u3 = u * u, u * u * u
    return (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
