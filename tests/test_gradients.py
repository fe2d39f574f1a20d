"""Gradients through wp.Tape against central finite differences of the float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_case
from reference import lbs

import warp_skin as ws
from warp_skin import _runtime
from warp_skin.device import skinning


def taped_loss(deformer, xforms_wp, targets_wp, normalize):
    wp = _runtime.init_warp()
    loss = wp.zeros(1, dtype=wp.float32, device=deformer.device, requires_grad=True)
    tape = wp.Tape()
    with tape:
        out = deformer.deform(xforms_wp, normalize=normalize)
        skinning.squared_distance(out, targets_wp, loss)
    tape.backward(loss)
    return tape, loss


def reference_loss(points, indices, weights, rest_inverse, xforms, targets, normalize):
    return float(((lbs(points, indices, weights, rest_inverse, xforms, normalize=normalize) - targets) ** 2).sum())


@pytest.mark.parametrize("normalize", [True, False])
def test_gradients_match_finite_differences(device, rng, normalize):
    wp = _runtime.init_warp()
    n, k, r = 40, 3, 4
    cap, points, xforms, indices, weights = random_case(rng, n, k, r, unnormalized=not normalize)
    targets = rng.normal(size=(n, 3))
    points_wp = wp.array(points.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)
    deformer = ws.Deformer(cap, points_wp, requires_grad=True)
    xforms_wp = wp.array(xforms.astype(np.float32), dtype=wp.mat44, device=device, requires_grad=True)
    targets_wp = wp.array(targets.astype(np.float32), dtype=wp.vec3, device=device)
    taped_loss(deformer, xforms_wp, targets_wp, normalize)
    used_weights = np.where(indices >= 0, weights, 0.0)
    f = lambda p, w, x: reference_loss(p, indices, w, cap.rest_inverse, x, targets, normalize)  # noqa: E731
    eps = 1e-6

    def central(perturb):
        return (f(*perturb(eps)) - f(*perturb(-eps))) / (2 * eps)

    grad_x = xforms_wp.grad.numpy()
    for region, row, col in [(0, 0, 0), (1, 2, 1), (2, 3, 2), (3, 1, 2), (0, 3, 0)]:

        def bump(e, region=region, row=row, col=col):
            x = xforms.copy()
            x[region, row, col] += e
            return points, used_weights, x

        np.testing.assert_allclose(grad_x[region, row, col], central(bump), rtol=1e-4, atol=1e-3)

    grad_p = points_wp.grad.numpy()
    for i, axis in [(0, 0), (5, 1), (17, 2), (33, 0)]:

        def bump(e, i=i, axis=axis):
            p = points.copy()
            p[i, axis] += e
            return p, used_weights, xforms

        np.testing.assert_allclose(grad_p[i, axis], central(bump), rtol=1e-4, atol=1e-3)

    grad_w = deformer.weights.grad.numpy()
    for i, slot in [(i, 0) for i in range(0, n, 7)] + [(3, 1), (8, 2)]:
        if indices[i, slot] < 0:
            assert grad_w[i, slot] == 0.0
            continue

        def bump(e, i=i, slot=slot):
            w = used_weights.copy()
            w[i, slot] += e
            return points, w, xforms

        np.testing.assert_allclose(grad_w[i, slot], central(bump), rtol=1e-4, atol=1e-3)
