"""Independent float64 numpy references for the tests, written apart from the kernels from the maths in the README.

Row vectors throughout: a point p (x, y, z, 1) maps to p . M.
"""

from __future__ import annotations

import numpy as np


def random_rigid(rng: np.random.Generator, translate: float = 1.0) -> np.ndarray:
    """A random rotation and translation as a row-vector 4x4."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    matrix = np.eye(4)
    matrix[:3, :3] = q
    matrix[3, :3] = rng.normal(scale=translate, size=3)
    return matrix


def random_affine(rng: np.random.Generator, scale=(0.5, 2.0)) -> np.ndarray:
    """A random rigid transform with a non-uniform scale in front of it."""
    stretch = np.diag(np.append(rng.uniform(*scale, size=3), 1.0))
    return stretch @ random_rigid(rng)


def random_capture_arrays(rng, point_count, influence_count, region_count, pad_fraction=0.3, unnormalized=False):
    """indices (N, K) with -1 padding after the used pairs, weights (N, K), as Houdini lays out pCapt."""
    indices = np.stack(
        [
            rng.permutation(region_count)[:influence_count]
            if influence_count <= region_count
            else rng.integers(0, region_count, influence_count)
            for _ in range(point_count)
        ]
    )
    weights = rng.uniform(0.05, 1.0, size=(point_count, influence_count))
    if not unnormalized:
        weights /= weights.sum(axis=1, keepdims=True)
    used = np.full(point_count, influence_count)
    padded = rng.random(point_count) < pad_fraction
    used[padded] = rng.integers(0, influence_count, padded.sum()) if influence_count > 1 else 0
    for i in range(point_count):
        indices[i, used[i] :] = -1
        weights[i, used[i] :] = -1.0
    return indices.astype(np.int32), weights


def to_pcapt(indices, weights) -> np.ndarray:
    pairs = np.empty((indices.shape[0], 2 * indices.shape[1]))
    pairs[:, 0::2] = indices
    pairs[:, 1::2] = weights
    return pairs


def lbs(points, indices, weights, rest_inverse, xforms, object_xform=None, normalize=True):
    """p' = p . O . B . O^-1 with B = sum_k w_k C_j X_j; unnormalized keeps the residual at rest."""
    points = np.asarray(points, dtype=np.float64)
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    if object_xform is not None:
        homogeneous = homogeneous @ object_xform
    out = np.empty_like(points)
    skin = rest_inverse @ xforms  # (R, 4, 4)
    for i in range(len(points)):
        total = np.zeros(4)
        weight_sum = 0.0
        for region, weight in zip(indices[i], weights[i], strict=True):
            if region < 0:
                continue
            total += weight * (homogeneous[i] @ skin[region])
            weight_sum += weight
        if normalize:
            moved = total / weight_sum if weight_sum > 0 else homogeneous[i]
        else:
            moved = total + (1.0 - weight_sum) * homogeneous[i]
        if object_xform is not None:
            moved = moved @ np.linalg.inv(object_xform)
        out[i] = moved[:3]
    return out


def lbs_vectorized(points, indices, weights, rest_inverse, xforms, normalize=True):
    """float64 LBS without a Python loop per point, for large meshes: sum_k w_k (p, 1) C X / sum_k w_k, or
    unnormalized with the residual 1 - sum_k w_k at the rest position."""
    skin = rest_inverse @ xforms
    homogeneous = np.concatenate([np.asarray(points, dtype=np.float64), np.ones((len(points), 1))], axis=1)
    w = np.where(indices >= 0, weights, 0.0).astype(np.float64)
    total = np.zeros((len(points), 4))
    for k in range(indices.shape[1]):
        total += w[:, k, None] * np.einsum("ni,nij->nj", homogeneous, skin[np.maximum(indices[:, k], 0)])
    sums = w.sum(axis=1, keepdims=True)
    if normalize:
        moved = np.where(sums > 0, total / np.where(sums > 0, sums, 1.0), homogeneous)
    else:
        moved = total + (1.0 - sums) * homogeneous
    return moved[:, :3]


def blended_linear_3x3(indices, weights, rest_inverse, xforms, normalize=True):
    """shape [N, 3, 3]: each point's blended upper 3x3 of sum w C X (row vectors)."""
    skin = (rest_inverse @ xforms)[:, :3, :3]
    result = np.empty((len(indices), 3, 3))
    for i in range(len(indices)):
        used = indices[i] >= 0
        w = weights[i][used]
        total = np.einsum("k,kij->ij", w, skin[indices[i][used]]) if used.any() else np.zeros((3, 3))
        s = w.sum()
        if normalize:
            result[i] = total / s if s > 0 else np.eye(3)
        else:
            result[i] = total + (1 - s) * np.eye(3)
    return result


def blended_3x3(indices, weights, rest_inverse, xforms, normalize):
    """shape [N, 3, 3]: each point's blended upper 3x3 (float64, vectorized; unused pairs weigh 0)."""
    skin = (rest_inverse @ xforms)[:, :3, :3]
    used = np.where(indices >= 0, weights, 0.0)
    total = np.einsum("nk,nkij->nij", used, skin[np.maximum(indices, 0)])
    sums = used.sum(axis=1)[:, None, None]
    if normalize:
        return np.where(sums > 0, total / np.where(sums > 0, sums, 1.0), np.eye(3))
    return total + (1.0 - sums) * np.eye(3)


# --- quaternions (x, y, z, w), Hamilton product ---------------------------------------------------
def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_row_rotation(rotation):
    """The unit quaternion of a row-vector rotation matrix (p' = p . R), via the column form R^T."""
    m = rotation.T
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    q = np.array(q)
    return q / np.linalg.norm(q)


def quat_rotate(q, v):
    return quat_mul(quat_mul(q, np.append(v, 0.0)), quat_conj(q))[:3]


def polar_row(linear):
    """linear = S . R (row vectors): R a proper rotation, S symmetric, by SVD."""
    u, sigma, vt = np.linalg.svd(linear.T)
    if np.linalg.det(u @ vt) < 0:
        u[:, -1] *= -1
        sigma[-1] *= -1
    rotation_column = u @ vt
    stretch = vt.T @ np.diag(sigma) @ vt
    return stretch, rotation_column.T


def dqs(points, indices, weights, rest_inverse, xforms, object_xform=None, normalize=True):
    """Dual quaternion skinning (Kavan et al. 2008), stretch S blended linearly: p' = ((p S_b) DQ_b)."""
    points = np.asarray(points, dtype=np.float64)
    skin = rest_inverse @ xforms
    parts = []
    for m in skin:
        stretch, rotation = polar_row(m[:3, :3])
        real = quat_from_row_rotation(rotation)
        dual = 0.5 * quat_mul(np.append(m[3, :3], 0.0), real)
        parts.append((real, dual, stretch))
    out = np.empty_like(points)
    inverse_object = None if object_xform is None else np.linalg.inv(object_xform)
    for i in range(len(points)):
        p = points[i]
        if object_xform is not None:
            p = (np.append(p, 1.0) @ object_xform)[:3]
        used = [(r, w) for r, w in zip(indices[i], weights[i], strict=True) if r >= 0]
        total = sum(w for _, w in used)
        if normalize:
            if total <= 0:
                out[i] = points[i]
                continue
            used = [(r, w / total) for r, w in used]
            residual = 0.0
        else:
            residual = 1.0 - total
        pivot = parts[used[0][0]][0] if used else np.array([0, 0, 0, 1.0])
        real, dual, stretch = np.zeros(4), np.zeros(4), residual * np.eye(3)
        for region, w in used:
            r, d, s = parts[region]
            sign = -1.0 if np.dot(r, pivot) < 0 else 1.0
            real += sign * w * r
            dual += sign * w * d
            stretch += w * s
        real += residual * np.array([0, 0, 0, 1.0]) * (-1.0 if pivot[3] < 0 else 1.0)
        norm = np.linalg.norm(real)
        real, dual = real / norm, dual / norm
        translation = 2.0 * quat_mul(dual, quat_conj(real))[:3]
        moved = quat_rotate(real, p @ stretch) + translation
        if inverse_object is not None:
            moved = (np.append(moved, 1.0) @ inverse_object)[:3]
        out[i] = moved
    return out


# --- Delta Mush -------------------------------------------------------------------------------------
def delta_mush(rest, skinned, faces, iterations, step, pinned=None):
    """float64 Delta Mush as warp_skin.device.mush defines it: Laplacian smoothing over edge neighbours
    (pinned points and points with none held), rest offsets in the smoothed frame (area-weighted face
    normal; tangent toward the lowest-numbered neighbour, else the world x axis, or y where the normal is
    mostly along x), added back in the posed smoothed frame; pinned points keep ``skinned``."""
    rest = np.asarray(rest, dtype=np.float64)
    skinned = np.asarray(skinned, dtype=np.float64)
    n = len(rest)
    pinned = np.zeros(n, dtype=bool) if pinned is None else np.asarray(pinned, dtype=bool)
    neighbours = [set() for _ in range(n)]
    for a, b, c in np.asarray(faces):
        for p, q in ((a, b), (b, c), (c, a)):
            if p != q:
                neighbours[p].add(int(q))
                neighbours[q].add(int(p))
    neighbours = [sorted(s) for s in neighbours]

    def smooth(points):
        points = points.copy()
        for _ in range(iterations):
            moved = points.copy()
            for i in range(n):
                if neighbours[i] and not pinned[i]:
                    moved[i] = points[i] + step * (points[neighbours[i]].mean(axis=0) - points[i])
            points = moved
        return points

    def normals(points):
        result = np.zeros_like(points)
        for a, b, c in np.asarray(faces):
            face_normal = np.cross(points[b] - points[a], points[c] - points[a])
            result[[a, b, c]] += face_normal
        return result

    def frame(points, normal, i):
        length = np.linalg.norm(normal)
        if length <= 0:
            return np.eye(3)
        unit = normal / length
        axis = np.array([0.0, 1.0, 0.0]) if abs(unit[0]) > 0.57 else np.array([1.0, 0.0, 0.0])
        if neighbours[i]:
            edge = points[neighbours[i][0]] - points[i]
            projected = edge - edge @ unit * unit
            if np.linalg.norm(projected) > 1e-6 * np.linalg.norm(edge):
                axis = projected
        tangent = axis - axis @ unit * unit
        tangent /= np.linalg.norm(tangent)
        return np.stack([tangent, np.cross(unit, tangent), unit])

    smoothed_rest = smooth(rest)
    rest_normals = normals(smoothed_rest)
    deltas = np.stack([frame(smoothed_rest, rest_normals[i], i) @ (rest[i] - smoothed_rest[i]) for i in range(n)])
    smoothed = smooth(skinned)
    posed_normals = normals(smoothed)
    out = np.stack([smoothed[i] + frame(smoothed, posed_normals[i], i).T @ deltas[i] for i in range(n)])
    out[pinned] = skinned[pinned]
    return out


def gltf_mesh_reference(mesh, clip: str, time: float) -> np.ndarray:
    """A glTF mesh (a ``GltfMesh``) at ``time`` seconds of a clip, in float64: its morph targets at the
    clip's weights (glTF has no in-betweens: ``w * d``), then linear blending by its joints' worlds."""
    points = np.asarray(mesh.rest_points, np.float64).copy()
    weights = mesh.shape_weights(clip, time)
    if weights is not None:
        for weight, shape in zip(weights, mesh.shapes.shapes, strict=True):
            target = shape.targets[0]
            where = slice(None) if target.indices is None else target.indices
            points[where] += weight * np.asarray(target.offsets, np.float64)
    cap = mesh.capture
    return lbs_vectorized(points, cap.indices, cap.weights, cap.rest_inverse, mesh.region_xforms(clip, time))
