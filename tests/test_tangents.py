"""Tangents (glTF TANGENT, xyz + handedness w): deformed by the 3x3, made orthogonal to the deformed
normal and unit, w kept; against a float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_case
from reference import blended_linear_3x3

import warp_skin as ws


def reference_tangents(tangents, normals, indices, weights, rest_inverse, xforms):
    linear = blended_linear_3x3(indices, weights, rest_inverse, xforms)
    moved_normals = np.einsum("ni,nij->nj", normals, np.linalg.inv(linear).transpose(0, 2, 1))
    moved_normals /= np.linalg.norm(moved_normals, axis=1, keepdims=True)
    moved = np.einsum("ni,nij->nj", tangents[:, :3], linear)
    moved -= np.sum(moved * moved_normals, axis=1, keepdims=True) * moved_normals
    moved /= np.linalg.norm(moved, axis=1, keepdims=True)
    return np.concatenate([moved, tangents[:, 3:]], axis=1), moved_normals


def unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("k, r", [(1, 3), (4, 12)])
def test_tangents_match_the_reference(device, rng, k, r):
    n = 400
    cap, points, xforms, indices, weights = random_case(rng, n, k, r)
    normals = unit(rng, n)
    # Not orthogonal to the normals at rest (as interpolated or quantized tangents are not): a linear map
    # keeps t . n, so only Gram-Schmidt after deforming makes them orthogonal.
    tangents = np.concatenate([unit(rng, n), rng.choice([-1.0, 1.0], (n, 1))], 1)
    deformer = ws.Deformer(cap, points, device=device)
    out = deformer.deform_vectors(tangents, xforms, kind="tangent", normals=normals)
    expected, moved_normals = reference_tangents(tangents, normals, indices, weights, cap.rest_inverse, xforms)
    assert out.shape == (n, 4)
    np.testing.assert_array_equal(out[:, 3], tangents[:, 3])  # handedness kept
    np.testing.assert_allclose(out, expected, atol=2e-4)
    assert np.abs(np.sum(out[:, :3] * moved_normals, axis=1)).max() < 1e-4  # orthogonal to the moved normal
    # Plain direction deformation is not orthogonal: the re-orthogonalization did something.
    plain = deformer.deform_vectors(tangents[:, :3], xforms, kind="vector")
    plain /= np.linalg.norm(plain, axis=1, keepdims=True)
    assert np.abs(np.sum(plain * moved_normals, axis=1)).max() > 1e-2
    batch = deformer.deform_vectors(tangents, np.stack([xforms, xforms]), kind="tangent", normals=normals)
    assert batch.shape == (2, n, 4) and np.allclose(batch[1], out, atol=1e-6)


def test_tangent_errors(rng):
    cap, points, xforms, *_ = random_case(rng, 10, 2, 3)
    deformer = ws.Deformer(cap, points)
    with pytest.raises(ws.UsageError, match="needs normals="):
        deformer.deform_vectors(np.zeros((10, 4)), xforms, kind="tangent")
    with pytest.raises(ws.UsageError, match=r"tangents of shape \(n, 3\) or \(n, 4\)"):
        deformer.deform_vectors(np.zeros((10, 5)), xforms, kind="tangent", normals=np.zeros((10, 3)))
    with pytest.raises(ws.UsageError, match="'sideways' is not 'normal', 'vector' or 'tangent'"):
        deformer.deform_vectors(np.zeros((10, 3)), xforms, kind="sideways")
