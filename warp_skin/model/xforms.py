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
    "quat_matrices",
    "quat_matrix",
    "rotation_x",
    "rotation_y",
    "rotation_z",
    "slerp",
    "slerps",
    "srt_matrix",
    "translation",
    "trs_matrices",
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
    return quat_matrices(np.asarray(q, dtype=np.float64)[None])[0]


def quat_matrices(q) -> np.ndarray:
    """shape [..., 4, 4]: :func:`quat_matrix` of each quaternion of ``q``, shape [..., 4]."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    matrices = np.zeros((*q.shape[:-1], 4, 4))
    # Row vectors: the transpose of the column-vector rotation matrix.
    matrices[..., 0, 0] = 1 - 2 * (y * y + z * z)
    matrices[..., 1, 0] = 2 * (x * y - z * w)
    matrices[..., 2, 0] = 2 * (x * z + y * w)
    matrices[..., 0, 1] = 2 * (x * y + z * w)
    matrices[..., 1, 1] = 1 - 2 * (x * x + z * z)
    matrices[..., 2, 1] = 2 * (y * z - x * w)
    matrices[..., 0, 2] = 2 * (x * z - y * w)
    matrices[..., 1, 2] = 2 * (y * z + x * w)
    matrices[..., 2, 2] = 1 - 2 * (x * x + y * y)
    matrices[..., 3, 3] = 1.0
    return matrices


def matrix_quats(rotations) -> np.ndarray:
    """shape [..., 4]: the unit quaternions (x, y, z, w) of row-vector rotations [..., 3, 3] or [..., 4, 4]
    (the inverse of :func:`quat_matrices`), from the largest of the four candidate divisors (Shepperd's
    choice: no cancellation), with w >= 0."""
    m = np.swapaxes(np.asarray(rotations, dtype=np.float64)[..., :3, :3], -1, -2)  # column-vector form
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = np.stack(
        [
            # 4w^2, 4x^2, 4y^2, 4z^2 and, for each, the quaternion times 4 * that component
            np.stack(
                [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + trace], -1
            ),
            np.stack(
                [
                    1 + 2 * m[..., 0, 0] - trace,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - trace,
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - trace,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    diagonal = np.stack(
        [1 + trace, 1 + 2 * m[..., 0, 0] - trace, 1 + 2 * m[..., 1, 1] - trace, 1 + 2 * m[..., 2, 2] - trace], -1
    )
    best = np.argmax(diagonal, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:] < 0, -q, q)


def trs_matrix(t, r, s) -> np.ndarray:
    """shape [4, 4]: row-vector ``S . R . T`` from translation ``t``, quaternion ``r`` (x, y, z, w), scale ``s``.

    The same transform as glTF's column-vector ``T . R . S``.
    """
    return trs_matrices(
        np.asarray(t, np.float64)[None], np.asarray(r, np.float64)[None], np.asarray(s, np.float64)[None]
    )[0]


def trs_matrices(t, r, s) -> np.ndarray:
    """shape [..., 4, 4]: :func:`trs_matrix` of each translation [..., 3], quaternion [..., 4] and scale [..., 3]:
    the rotation's rows scaled, the translation in the last row (the product's exact value)."""
    matrices = quat_matrices(r)
    matrices[..., :3, :3] *= np.asarray(s, dtype=np.float64)[..., :, None]
    matrices[..., 3, :3] = t
    return matrices


def slerp(a, b, u: float) -> np.ndarray:
    """The unit quaternion a fraction ``u`` of the way from ``a`` to ``b``, on the short path."""
    return slerps(np.asarray(a, np.float64)[None], np.asarray(b, np.float64)[None], np.asarray([u], np.float64))[0]


def slerps(a, b, u) -> np.ndarray:
    """shape [n, 4]: :func:`slerp` of each pair of quaternions ``a``, ``b`` (shape [n, 4]) at ``u`` (shape [n])."""
    a, b, u = np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(u, np.float64)[:, None]
    b = np.where(np.sum(a * b, axis=1, keepdims=True) < 0, -b, b)
    dot = np.minimum(1.0, np.sum(a * b, axis=1, keepdims=True))
    near = dot > 0.9995  # nearly parallel: the chord is as good and has no 0/0
    theta = np.arccos(np.where(near, 0.5, dot))
    arc = (np.sin((1 - u) * theta) * a + np.sin(u * theta) * b) / np.sin(theta)
    out = np.where(near, a + u * (b - a), arc)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def hermite(p0, m0, p1, m1, u: float):
    """Cubic Hermite interpolation at ``u`` in [0, 1] between values ``p0``, ``p1`` with tangents ``m0``, ``m1``.

    The tangents are per unit of ``u`` (multiply per-frame or per-second slopes by the interval first).
    """
    u2, u3 = u * u, u * u * u
    return (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
