"""Skinning decomposition on a device (SSDR: Le and Deng, "Smooth Skinning Decomposition with Rigid
Bones", SIGGRAPH Asia 2012): the kernels that fit the bones' rigid transforms to a point sequence and the
points' sparse weights to the bones, beside the functions that launch them.

The model: frame ``f``'s point ``i`` is ``sum_b w_ib (R_fb p_i + t_fb)`` (column vectors here: ``R`` a
rotation, ``t`` a translation; the pipeline turns them into row-vector matrices), ``p`` the rest points,
the weights non-negative, summing to 1, at most K non-zero a point.

- :func:`fit_transforms`: every bone's transform at every frame, with the weights fixed: each bone's
  weighted Procrustes (Kabsch) fit to what the other bones leave of the frame (the residual with the
  bone's own share added back), from moments summed in point chunks (no atomics: deterministic); bones
  that share no point are fitted at once, a group at a time (a colouring of the bones' overlap), so
  that two bones never both correct the same residual.
- :func:`solve_weights`: each point's weights with the transforms fixed: the C bones that reproduce its
  trajectory best are its candidates; a projected-gradient (FISTA) solve on the simplex of the normal
  equations over them, Dem Bones' Laplacian smoothness toward the neighbours' weights added; then the K
  largest kept and solved again.
- :func:`assign_points`: each point's one best bone (the clustering that starts SSDR).
- :func:`frame_errors`: the reconstruction and its squared error, summed in point chunks.

On the CPU the per-point and per-chunk kernels run in chunks on a worker pool (Warp runs one CPU launch
on one thread); on CUDA each is one launch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..device.launching import CpuPool, LaunchCache, launch_items

__all__ = [
    "CANDIDATES",
    "DecomposeData",
    "assign_points",
    "bone_colors",
    "fit_transforms",
    "frame_errors",
    "make_data",
    "point_errors",
    "set_labels",
    "solve_weights",
]

CANDIDATES = 8
"""Bones a point's weight solve considers (its best fitting ones); K <= CANDIDATES."""

POINT_CHUNKS = 256
"""Chunks of points a frame's moments and errors are summed in (each a thread, per frame)."""

OVERLAP_WEIGHT = 0.1
"""Bones sharing a point only through a weight below this are fitted at once (a small weight's bone
corrects little of the residual the other corrects)."""

WEIGHT_CHUNK = 256
"""Points a CPU chunk of the weight solve has at least (a point's solve is microseconds)."""

# The weight solve's loops over the candidates are short and fixed: unrolled, they multiply the kernel's
# code (an 8x8 elimination inside an 8-round active set) and NVRTC's compile time with it.
wp.set_module_options({"max_unroll": 1})

vec8 = wp.types.vector(length=CANDIDATES, dtype=wp.float32)
vec8d = wp.types.vector(length=CANDIDATES, dtype=wp.float64)
ivec8 = wp.types.vector(length=CANDIDATES, dtype=wp.int32)
mat88d = wp.types.matrix(shape=(CANDIDATES, CANDIDATES), dtype=wp.float64)


@dataclass(eq=False)
class DecomposeData:
    """A point sequence and its solution on one device, made once (:func:`make_data`).

    Attributes:
        device: the Warp device.
        point_count, frame_count, bone_count, max_influences: N, F, B, K.
        rest: shape [N], vec3, the rest points.
        frames: shape [F, N], vec3, the points of every frame.
        starts, neighbours: the mesh's edge neighbours as CSR arrays (empty without faces).
        rotations: shape [F, B], mat33; translations: shape [F, B], vec3 (column vectors).
        indices: shape [N, K], int32 (-1 unused); weights: shape [N, K], float32.
        previous_indices, previous_weights: the same, the last round's (the weight solve's smoothness reads
            the neighbours' from them while it writes the new ones).
        labels: shape [N], int32, each point's one bone (the clustering).
        recon: shape [F, N], vec3, the last reconstruction.
        moments_w2: [F, chunks, B]; moments_w2p, moments_wq: [F, chunks, B] vec3; moments_wqp: mat33.
        errors: shape [F, chunks], float32.
        pair_rotation, pair_translation, pair_constant: shape [B, B], the bone pairs' frame sums
            (:func:`pair_moments_kernel`), float64.
    """

    device: wp.Device
    point_count: int
    frame_count: int
    bone_count: int
    max_influences: int
    rest: wp.array
    frames: wp.array
    starts: wp.array
    neighbours: wp.array
    rotations: wp.array
    translations: wp.array
    indices: wp.array
    weights: wp.array
    previous_indices: wp.array
    previous_weights: wp.array
    labels: wp.array
    recon: wp.array
    moments_w2: wp.array
    moments_w2p: wp.array
    moments_wq: wp.array
    moments_wqp: wp.array
    errors: wp.array
    pair_rotation: wp.array
    pair_translation: wp.array
    pair_constant: wp.array
    chunks: int
    cache: LaunchCache
    pool: CpuPool | None


def make_data(rest, frames, bones: int, max_influences: int, neighbours, device, threads: int) -> DecomposeData:
    """Upload a sequence (rest [N, 3], frames [F, N, 3], float32) and make its solution's arrays."""
    n, f = len(rest), len(frames)
    chunks = max(1, min(POINT_CHUNKS, n))
    starts, targets = neighbours
    shape = (f, chunks, bones)
    return DecomposeData(
        device=device,
        point_count=n,
        frame_count=f,
        bone_count=bones,
        max_influences=max_influences,
        rest=wp.array(rest, dtype=wp.vec3, device=device),
        frames=wp.array(frames, dtype=wp.vec3, device=device),
        starts=wp.array(starts, dtype=wp.int32, device=device),
        neighbours=wp.array(targets if len(targets) else np.zeros(1, np.int32), dtype=wp.int32, device=device),
        rotations=wp.array(np.tile(np.eye(3, dtype=np.float32), (f, bones, 1, 1)), dtype=wp.mat33, device=device),
        translations=wp.zeros((f, bones), dtype=wp.vec3, device=device),
        indices=wp.full((n, max_influences), -1, dtype=wp.int32, device=device),
        weights=wp.zeros((n, max_influences), dtype=wp.float32, device=device),
        previous_indices=wp.full((n, max_influences), -1, dtype=wp.int32, device=device),
        previous_weights=wp.zeros((n, max_influences), dtype=wp.float32, device=device),
        labels=wp.zeros(n, dtype=wp.int32, device=device),
        recon=wp.zeros((f, n), dtype=wp.vec3, device=device),
        moments_w2=wp.zeros(shape, dtype=wp.float32, device=device),
        moments_w2p=wp.zeros(shape, dtype=wp.vec3, device=device),
        moments_wq=wp.zeros(shape, dtype=wp.vec3, device=device),
        moments_wqp=wp.zeros(shape, dtype=wp.mat33, device=device),
        errors=wp.zeros((f, chunks), dtype=wp.float32, device=device),
        pair_rotation=wp.zeros((bones, bones), dtype=wp.mat33d, device=device),
        pair_translation=wp.zeros((bones, bones), dtype=wp.vec3d, device=device),
        pair_constant=wp.zeros((bones, bones), dtype=wp.float64, device=device),
        chunks=chunks,
        cache=LaunchCache(),
        pool=CpuPool(threads) if device.is_cpu and threads > 1 else None,
    )


def _launch(data: DecomposeData, kernel, count: int, params: list, min_points: int = 64) -> None:
    """A 1-D kernel over ``count`` items (its first argument the first item), on the data's device and pool."""
    launch_items(kernel, data.device, count, params, cache=data.cache, pool=data.pool, min_points=min_points)


# --- kernels ---------------------------------------------------------------------------------------
@wp.func
def _chunk_range(chunk: int, chunks: int, count: int):
    return chunk * count // chunks, (chunk + 1) * count // chunks


@wp.func
def _reconstructed(
    f: int,
    i: int,
    p: wp.vec3,
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
):
    """Point i at frame f under the current transforms: sum_k w_ik (R_fb p + t_fb)."""
    v = wp.vec3(0.0)
    for k in range(indices.shape[1]):
        b = indices[i, k]
        if b >= 0:
            v += weights[i, k] * (rotations[f, b] * p + translations[f, b])
    return v


@wp.kernel
def reconstruct_kernel(
    first: int,
    chunks: int,
    rest: wp.array(dtype=wp.vec3),
    frames: wp.array2d(dtype=wp.vec3),
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    recon: wp.array2d(dtype=wp.vec3),
    errors: wp.array2d(dtype=wp.float32),
):
    """Item ``first + tid`` = (frame, chunk): the chunk's points reconstructed, their squared error summed."""
    item = first + wp.tid()
    f = item // chunks
    chunk = item - f * chunks
    begin, end = _chunk_range(chunk, chunks, rest.shape[0])
    total = float(0.0)  # noqa: UP018
    for i in range(begin, end):
        v = _reconstructed(f, i, rest[i], rotations, translations, indices, weights)
        recon[f, i] = v
        d = frames[f, i] - v
        total += wp.dot(d, d)
    errors[f, chunk] = total


@wp.kernel
def moments_kernel(
    first: int,
    chunks: int,
    rest: wp.array(dtype=wp.vec3),
    frames: wp.array2d(dtype=wp.vec3),
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    bone_mask: wp.array(dtype=wp.int32),
    # outputs
    w2: wp.array3d(dtype=wp.float32),
    w2p: wp.array3d(dtype=wp.vec3),
    wq: wp.array3d(dtype=wp.vec3),
    wqp: wp.array3d(dtype=wp.mat33),
):
    """Item (frame, chunk): each bone's moments over the chunk's points, the target of bone b at point i
    ``q = v - recon + w_ib T_b(p)`` (what the other bones leave; the reconstruction made here, from the
    current transforms): sum w^2, w^2 p, w q, w q p^T."""
    item = first + wp.tid()
    f = item // chunks
    chunk = item - f * chunks
    for b in range(w2.shape[2]):
        w2[f, chunk, b] = 0.0
        w2p[f, chunk, b] = wp.vec3(0.0)
        wq[f, chunk, b] = wp.vec3(0.0)
        wqp[f, chunk, b] = wp.mat33(0.0)
    begin, end = _chunk_range(chunk, chunks, rest.shape[0])
    for i in range(begin, end):
        p = rest[i]
        residual = frames[f, i] - _reconstructed(f, i, p, rotations, translations, indices, weights)
        for k in range(indices.shape[1]):
            b = indices[i, k]
            w = weights[i, k]
            if b >= 0 and w > 0.0 and bone_mask[b] != 0:
                q = residual + w * (rotations[f, b] * p + translations[f, b])
                w2[f, chunk, b] = w2[f, chunk, b] + w * w
                w2p[f, chunk, b] = w2p[f, chunk, b] + (w * w) * p
                wq[f, chunk, b] = wq[f, chunk, b] + w * q
                wqp[f, chunk, b] = wqp[f, chunk, b] + w * wp.outer(q, p)


@wp.func
def _perpendicular(a: wp.vec3):
    """A unit vector perpendicular to unit ``a``."""
    other = wp.where(wp.abs(a[0]) < 0.9, wp.vec3(1.0, 0.0, 0.0), wp.vec3(0.0, 1.0, 0.0))
    return wp.normalize(wp.cross(a, other))


@wp.func
def _proper(m: wp.mat33):
    """``m``'s first two columns made orthonormal (Gram-Schmidt) and the third their cross product: a
    rotation. Kabsch's rotation is ``proper(U) . proper(V)^T`` whatever the signs of the SVD's factors,
    and a plane or line of points (zero singular values, whose columns the SVD leaves loose) still gets
    one."""
    a = wp.vec3(m[0, 0], m[1, 0], m[2, 0])
    b = wp.vec3(m[0, 1], m[1, 1], m[2, 1])
    a = wp.where(wp.length(a) > 1e-6, wp.normalize(a), wp.vec3(1.0, 0.0, 0.0))
    b = b - wp.dot(a, b) * a
    b = wp.where(wp.length(b) > 1e-6, wp.normalize(b), _perpendicular(a))
    c = wp.cross(a, b)
    return wp.mat33(a[0], b[0], c[0], a[1], b[1], c[1], a[2], b[2], c[2])


@wp.kernel
def rigid_fit_kernel(
    chunks: int,
    w2: wp.array3d(dtype=wp.float32),
    w2p: wp.array3d(dtype=wp.vec3),
    wq: wp.array3d(dtype=wp.vec3),
    wqp: wp.array3d(dtype=wp.mat33),
    bone_mask: wp.array(dtype=wp.int32),
    # outputs
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
):
    """(frame, bone): the rotation and translation minimizing sum ||q_i - w_i (R p_i + t)||^2 from the
    moments (Kabsch on the weighted cross-covariance, see :func:`_proper`). A bone no point
    weighs keeps its transform, and so does a bone outside ``bone_mask``."""
    f, b = wp.tid()
    if bone_mask[b] == 0:
        return
    s = float(0.0)  # noqa: UP018
    sp = wp.vec3(0.0)
    sq = wp.vec3(0.0)
    m = wp.mat33(0.0)
    for c in range(chunks):
        s += w2[f, c, b]
        sp += w2p[f, c, b]
        sq += wq[f, c, b]
        m += wqp[f, c, b]
    if s <= 1e-12:
        return
    p_mean = sp / s
    q_mean = sq / s
    cross = m - wp.outer(sq, p_mean)  # sum w q p^T - (sum w q) p_mean^T
    u = wp.mat33()
    sigma = wp.vec3()
    v = wp.mat33()
    wp.svd3(cross, u, sigma, v)
    rotation = _proper(u) * wp.transpose(_proper(v))
    rotations[f, b] = rotation
    translations[f, b] = q_mean - rotation * p_mean


@wp.kernel
def point_errors_kernel(
    first: int,
    frames: wp.array2d(dtype=wp.vec3),
    recon: wp.array2d(dtype=wp.vec3),
    # outputs
    errors: wp.array(dtype=wp.float32),
):
    """Point ``first + tid``: its squared error summed over the frames (``recon`` made)."""
    i = first + wp.tid()
    total = float(0.0)  # noqa: UP018
    for f in range(frames.shape[0]):
        d = frames[f, i] - recon[f, i]
        total += wp.dot(d, d)
    errors[i] = total


@wp.kernel
def assign_two_kernel(
    first: int,
    rest: wp.array(dtype=wp.vec3),
    frames: wp.array2d(dtype=wp.vec3),
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    # outputs
    labels: wp.array(dtype=wp.int32),
    best_errors: wp.array(dtype=wp.float32),
    seconds: wp.array(dtype=wp.int32),
    second_errors: wp.array(dtype=wp.float32),
):
    """Point ``first + tid``: the bone whose transforms alone reproduce its trajectory best (ties: the
    lower) and the second best, with the squared errors over the frames of each alone."""
    i = first + wp.tid()
    p = rest[i]
    best = int(0)  # noqa: UP018
    best_error = float(1e30)  # noqa: UP018
    second = int(0)  # noqa: UP018
    second_error = float(1e30)  # noqa: UP018
    for b in range(rotations.shape[1]):
        error = float(0.0)  # noqa: UP018
        for f in range(frames.shape[0]):
            d = frames[f, i] - (rotations[f, b] * p + translations[f, b])
            error += wp.dot(d, d)
        if error < best_error:
            second = best
            second_error = best_error
            best = b
            best_error = error
        elif error < second_error:
            second = b
            second_error = error
    labels[i] = best
    best_errors[i] = best_error
    seconds[i] = second
    second_errors[i] = second_error


@wp.func
def _solve_active(gram: mat88d, linear: vec8d, active: ivec8, count: int) -> vec8d:
    """min 1/2 w^T G w - g^T w with sum(w) = 1 over the active entries (the others 0): w = G^-1 (g - mu 1),
    mu making the sum 1, by Gaussian elimination with partial pivoting on the active block (float64)."""
    a = mat88d(0.0)
    rhs_g = vec8d(0.0)
    rhs_1 = vec8d(0.0)
    for r in range(CANDIDATES):
        if r < count and active[r] != 0:
            for c in range(CANDIDATES):
                if c < count and active[c] != 0:
                    a[r, c] = gram[r, c]
            rhs_g[r] = linear[r]
            rhs_1[r] = wp.float64(1.0)
        else:
            a[r, r] = wp.float64(1.0)
    for col in range(CANDIDATES):
        pivot = col
        for r in range(col + 1, CANDIDATES):
            if wp.abs(a[r, col]) > wp.abs(a[pivot, col]):
                pivot = r
        if pivot != col:
            for c in range(CANDIDATES):
                swap = a[col, c]
                a[col, c] = a[pivot, c]
                a[pivot, c] = swap
            swap_g = rhs_g[col]
            rhs_g[col] = rhs_g[pivot]
            rhs_g[pivot] = swap_g
            swap_1 = rhs_1[col]
            rhs_1[col] = rhs_1[pivot]
            rhs_1[pivot] = swap_1
        diagonal = a[col, col]
        if wp.abs(diagonal) < wp.float64(1e-300):
            diagonal = wp.float64(1e-300)
            a[col, col] = diagonal
        for r in range(col + 1, CANDIDATES):
            factor = a[r, col] / diagonal
            if factor != wp.float64(0.0):
                for c in range(col, CANDIDATES):
                    a[r, c] = a[r, c] - factor * a[col, c]
                rhs_g[r] = rhs_g[r] - factor * rhs_g[col]
                rhs_1[r] = rhs_1[r] - factor * rhs_1[col]
    x_g = vec8d(0.0)
    x_1 = vec8d(0.0)
    for step in range(CANDIDATES):
        r = CANDIDATES - 1 - step
        total_g = rhs_g[r]
        total_1 = rhs_1[r]
        for c in range(r + 1, CANDIDATES):
            total_g = total_g - a[r, c] * x_g[c]
            total_1 = total_1 - a[r, c] * x_1[c]
        x_g[r] = total_g / a[r, r]
        x_1[r] = total_1 / a[r, r]
    sum_g = wp.float64(0.0)
    sum_1 = wp.float64(0.0)
    for r in range(count):
        if active[r] != 0:
            sum_g = sum_g + x_g[r]
            sum_1 = sum_1 + x_1[r]
    mu = wp.float64(0.0)
    if wp.abs(sum_1) > wp.float64(1e-300):
        mu = (sum_g - wp.float64(1.0)) / sum_1
    out = vec8d(0.0)
    for r in range(count):
        if active[r] != 0:
            out[r] = x_g[r] - mu * x_1[r]
    return out


@wp.func
def _nonnegative(gram: mat88d, linear: vec8d, active: ivec8, count: int) -> vec8d:
    """:func:`_solve_active`, its negative entries dropped and the rest solved again until none is
    negative (the heaviest entry is never dropped: one entry left is weight 1)."""
    solution = _solve_active(gram, linear, active, count)
    for _round in range(CANDIDATES):
        heaviest = int(-1)  # noqa: UP018
        negative = int(0)  # noqa: UP018
        for r in range(count):
            if active[r] != 0:
                if heaviest < 0 or solution[r] > solution[heaviest]:
                    heaviest = r
                if solution[r] < wp.float64(0.0):
                    negative += 1
        if negative == 0:
            return solution
        for r in range(count):
            if active[r] != 0 and r != heaviest and solution[r] < wp.float64(0.0):
                active[r] = 0
        solution = _solve_active(gram, linear, active, count)
    return solution


@wp.kernel
def pair_moments_kernel(
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    # outputs
    pair_rotation: wp.array2d(dtype=wp.mat33d),
    pair_translation: wp.array2d(dtype=wp.vec3d),
    pair_constant: wp.array2d(dtype=wp.float64),
):
    """(bone a, bone c): the frame sums that give any point's normal equations without a frame loop,
    sum_f (R_a p + t_a) . (R_c p + t_c) = p^T M p + p . (u_ac + u_ca) + s: M = sum R_a^T R_c,
    u_ac = sum R_a^T t_c, s = sum t_a . t_c (float64)."""
    a, c = wp.tid()
    m = wp.mat33d(0.0)
    u = wp.vec3d(0.0)
    constant = wp.float64(0.0)
    for f in range(rotations.shape[0]):
        ra = wp.mat33d(rotations[f, a])
        m += wp.transpose(ra) * wp.mat33d(rotations[f, c])
        u += wp.transpose(ra) * wp.vec3d(translations[f, c])
        constant += wp.dot(wp.vec3d(translations[f, a]), wp.vec3d(translations[f, c]))
    pair_rotation[a, c] = m
    pair_translation[a, c] = u
    pair_constant[a, c] = constant


@wp.func
def _pair_product(
    a: int,
    c: int,
    p: wp.vec3d,
    pair_rotation: wp.array2d(dtype=wp.mat33d),
    pair_translation: wp.array2d(dtype=wp.vec3d),
    pair_constant: wp.array2d(dtype=wp.float64),
):
    return (
        wp.dot(p, pair_rotation[a, c] * p)
        + wp.dot(p, pair_translation[a, c] + pair_translation[c, a])
        + pair_constant[a, c]
    )


@wp.kernel
def weights_kernel(
    first: int,
    smoothness: float,
    candidates: int,
    rest: wp.array(dtype=wp.vec3),
    frames: wp.array2d(dtype=wp.vec3),
    rotations: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    pair_rotation: wp.array2d(dtype=wp.mat33d),
    pair_translation: wp.array2d(dtype=wp.vec3d),
    pair_constant: wp.array2d(dtype=wp.float64),
    starts: wp.array(dtype=wp.int32),
    neighbours: wp.array(dtype=wp.int32),
    previous_indices: wp.array2d(dtype=wp.int32),
    previous_weights: wp.array2d(dtype=wp.float32),
    # outputs
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
):
    """Point ``first + tid``: its K weights over its best ``candidates`` bones (see the module docstring)."""
    i = first + wp.tid()
    p = rest[i]
    bone_count = rotations.shape[1]
    frame_count = frames.shape[0]
    # Every bone's linear term g_b = sum_f (R_b p + t_b) . v_f, in one pass over the frames (float64);
    # with the pair sums, each bone's error alone, sum |v|^2 - 2 g_b + G_bb, ranks the candidates.
    pd = wp.vec3d(p)
    chosen = ivec8(-1)
    chosen_error = vec8d(wp.float64(1e300))
    chosen_linear = vec8d(0.0)
    for b in range(bone_count):
        projected = wp.vec3d(0.0)
        offset = wp.float64(0.0)
        for f in range(frame_count):
            v = wp.vec3d(frames[f, i])
            projected += wp.transpose(wp.mat33d(rotations[f, b])) * v
            offset += wp.dot(wp.vec3d(translations[f, b]), v)
        g = wp.dot(pd, projected) + offset
        error = _pair_product(b, b, pd, pair_rotation, pair_translation, pair_constant) - wp.float64(2.0) * g
        j = candidates
        while j > 0 and chosen_error[j - 1] > error:
            if j < candidates:
                chosen[j] = chosen[j - 1]
                chosen_error[j] = chosen_error[j - 1]
                chosen_linear[j] = chosen_linear[j - 1]
            j -= 1
        if j < candidates:
            chosen[j] = b
            chosen_error[j] = error
            chosen_linear[j] = g
    count = wp.min(candidates, bone_count)
    # The normal equations over the candidates, each prediction relative to the candidates' mean (the
    # weights sum to 1, so the same problem, better conditioned): G'_ac = G_ac - r_a - r_c + s.
    raw = mat88d(0.0)
    for a in range(count):
        for c in range(a, count):
            value = _pair_product(chosen[a], chosen[c], pd, pair_rotation, pair_translation, pair_constant)
            raw[a, c] = value
            raw[c, a] = value
    rows = vec8d(0.0)
    total = wp.float64(0.0)
    linear_mean = wp.float64(0.0)
    for a in range(count):
        for c in range(count):
            rows[a] = rows[a] + raw[a, c] / wp.float64(count)
        total += rows[a] / wp.float64(count)
        linear_mean += chosen_linear[a] / wp.float64(count)
    gram = mat88d(0.0)
    linear = vec8d(0.0)
    for a in range(count):
        linear[a] = chosen_linear[a] - linear_mean - rows[a] + total
        for c in range(count):
            gram[a, c] = raw[a, c] - rows[a] - rows[c] + total
    # Dem Bones' smoothness: toward the neighbours' previous weights on the candidates, and a ridge
    # (relative to the fit) that keeps a candidate no frame tells apart from another solvable.
    trace = wp.float64(0.0)
    for a in range(count):
        trace = trace + gram[a, a]
    ridge = wp.float64(1e-9) * trace / wp.float64(count) + wp.float64(1e-30)
    neighbour_count = starts[i + 1] - starts[i]
    lam = wp.float64(0.0)
    if neighbour_count > 0 and smoothness > 0.0:
        lam = wp.float64(smoothness) * trace / wp.float64(count)
    for a in range(count):
        mean = wp.float64(0.0)
        if lam > wp.float64(0.0):
            for e in range(starts[i], starts[i + 1]):
                n = neighbours[e]
                for k in range(previous_indices.shape[1]):
                    if previous_indices[n, k] == chosen[a]:
                        mean = mean + wp.float64(previous_weights[n, k]) / wp.float64(neighbour_count)
        gram[a, a] = gram[a, a] + lam + ridge
        linear[a] = linear[a] + lam * mean
    active = ivec8(0)
    for a in range(count):
        active[a] = 1
    solved = _nonnegative(gram, linear, active, count)
    # The K largest, solved again on their own.
    k_count = indices.shape[1]
    keep = ivec8(0)
    for _slot in range(wp.min(k_count, count)):
        best = int(-1)  # noqa: UP018
        for a in range(count):
            if keep[a] == 0 and (best < 0 or solved[a] > solved[best]):
                best = a
        keep[best] = 1
    solved = _nonnegative(gram, linear, keep, count)
    for slot in range(k_count):
        best = int(-1)  # noqa: UP018
        for a in range(count):
            if keep[a] != 0 and solved[a] > wp.float64(0.0) and (best < 0 or solved[a] > solved[best]):
                best = a
        if best >= 0:
            indices[i, slot] = chosen[best]
            weights[i, slot] = wp.float32(solved[best])
            keep[best] = 0
        else:
            indices[i, slot] = -1
            weights[i, slot] = 0.0


# --- launchers --------------------------------------------------------------------------------------
def frame_errors(data: DecomposeData) -> np.ndarray:
    """shape [F], float64: each frame's summed squared error of the reconstruction (``data.recon`` made)."""
    params = [data.chunks, data.rest, data.frames, data.rotations, data.translations, data.indices, data.weights]
    _launch(data, reconstruct_kernel, data.frame_count * data.chunks, [*params, data.recon, data.errors])
    return data.errors.numpy().astype(np.float64).sum(axis=1)


@wp.kernel
def overlap_kernel(
    threshold: float,
    indices: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    # outputs
    overlap: wp.array2d(dtype=wp.int32),
):
    """Point i: every pair of bones it weighs both by at least ``threshold`` marked as overlapping (every
    writer writes 1)."""
    i = wp.tid()
    for k in range(indices.shape[1]):
        a = indices[i, k]
        if a >= 0 and weights[i, k] >= threshold:
            for m in range(k + 1, indices.shape[1]):
                c = indices[i, m]
                if c >= 0 and c != a and weights[i, m] >= threshold:
                    overlap[a, c] = 1
                    overlap[c, a] = 1


def bone_colors(data: DecomposeData) -> list[np.ndarray]:
    """The bones in groups no two of which share a point by weights of :data:`OVERLAP_WEIGHT` or more
    (greedy colouring of the overlap graph, bones in order): one int32 mask [B] a group."""
    overlap = wp.zeros((data.bone_count, data.bone_count), dtype=wp.int32, device=data.device)
    wp.launch(overlap_kernel, dim=data.point_count, inputs=[OVERLAP_WEIGHT, data.indices, data.weights],
              outputs=[overlap], device=data.device)  # fmt: skip
    graph = overlap.numpy()
    colors = np.full(data.bone_count, -1)
    for b in range(data.bone_count):
        taken = set(colors[np.nonzero(graph[b])[0]].tolist())
        colors[b] = next(c for c in range(data.bone_count) if c not in taken)
    return [(colors == c).astype(np.int32) for c in range(colors.max() + 1)]


def fit_transforms(data: DecomposeData, colors: list[np.ndarray]) -> None:
    """Every bone's transform at every frame, fitted to the weights: group by group (:func:`bone_colors`),
    each group's bones fitted at once to what the others leave under the transforms so far."""
    moments = [data.moments_w2, data.moments_w2p, data.moments_wq, data.moments_wqp]
    params = [data.chunks, data.rest, data.frames, data.rotations, data.translations]
    for mask in colors:
        bone_mask = wp.array(mask, dtype=wp.int32, device=data.device)
        _launch(
            data, moments_kernel, data.frame_count * data.chunks,
            [*params, data.indices, data.weights, bone_mask, *moments],
        )  # fmt: skip
        wp.launch(
            rigid_fit_kernel,
            dim=(data.frame_count, data.bone_count),
            inputs=[data.chunks, *moments, bone_mask],
            outputs=[data.rotations, data.translations],
            device=data.device,
        )


def point_errors(data: DecomposeData) -> np.ndarray:
    """shape [N], float32: each point's squared error summed over the frames (reconstruction made anew)."""
    frame_errors(data)
    errors = wp.empty(data.point_count, dtype=wp.float32, device=data.device)
    _launch(data, point_errors_kernel, data.point_count, [data.frames, data.recon, errors], min_points=1024)
    return errors.numpy()


def assign_points(data: DecomposeData) -> np.ndarray:
    """shape [N], int32: each point's one best bone under the current transforms."""
    return assign_two(data)[0]


def assign_two(data: DecomposeData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(best bone [N] int32, its error [N], second best bone [N], its error [N]) of every point under the
    current transforms, each bone alone (errors: squared, summed over the frames)."""
    n = data.point_count
    outputs = [wp.empty(n, dtype=dtype, device=data.device) for dtype in (wp.float32, wp.int32, wp.float32)]
    params = [data.rest, data.frames, data.rotations, data.translations, data.labels, *outputs]
    _launch(data, assign_two_kernel, n, params)
    best_errors, seconds, second_errors = (a.numpy() for a in outputs)
    return data.labels.numpy(), best_errors, seconds, second_errors


def solve_weights(data: DecomposeData, smoothness: float) -> None:
    """Every point's K weights, solved under the current transforms (see :func:`weights_kernel`)."""
    previous_indices, previous_weights = data.previous_indices, data.previous_weights
    wp.copy(previous_indices, data.indices)
    wp.copy(previous_weights, data.weights)
    candidates = min(CANDIDATES, data.bone_count)
    pairs = [data.pair_rotation, data.pair_translation, data.pair_constant]
    wp.launch(
        pair_moments_kernel,
        dim=(data.bone_count, data.bone_count),
        inputs=[data.rotations, data.translations],
        outputs=pairs,
        device=data.device,
    )
    params = [float(smoothness), candidates, data.rest, data.frames, data.rotations, data.translations, *pairs]
    params += [data.starts, data.neighbours, previous_indices, previous_weights, data.indices, data.weights]
    _launch(data, weights_kernel, data.point_count, params, min_points=WEIGHT_CHUNK)


def set_labels(data: DecomposeData, labels: np.ndarray) -> None:
    """Every point bound to its one bone ``labels[i]`` at weight 1 (-1: to none, left out of the fits)."""
    indices = np.full((data.point_count, data.max_influences), -1, np.int32)
    weights = np.zeros((data.point_count, data.max_influences), np.float32)
    indices[:, 0], weights[:, 0] = labels, np.where(labels >= 0, 1.0, 0.0)
    data.indices.assign(indices)
    data.weights.assign(weights)
