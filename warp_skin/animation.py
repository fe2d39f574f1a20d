"""Animate: frames of a rig -> deformed points, one Deformer reused for the whole sequence."""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from .capture import Capture
from .deform import Deformer
from .rig import Rig

__all__ = ["animate", "weight_colors"]


def animate(
    points, capture: Capture, rig: Rig, frames: Iterable[float], *, batch: int = 1, device=None, **options
) -> Iterator[tuple[float, np.ndarray]]:
    """Yield ``(frame, deformed points [point_count, 3])`` for each frame, deforming ``batch`` frames per call.

    Args:
        points: shape [point_count, 3], the rest points the capture was made for.
        capture: their capture, made for this rig (its ``pCaptPath`` are the rig's region paths).
        rig: the bones and their animation channels.
        frames: frame numbers (fractional frames allowed).
        batch: frames deformed together in one call (a pose axis), a speed-up for many small frames.
        device: Warp device.
        **options: ``method``, ``blend``, ``normalize``, ``group``, as for :meth:`Deformer.deform`.
    """
    rig.check_capture(capture)
    deformer = Deformer(capture, points, device=device)
    frames = [float(f) for f in frames]
    for start in range(0, len(frames), max(1, batch)):
        chunk = frames[start : start + max(1, batch)]
        poses = np.stack([rig.region_xforms(f) for f in chunk])
        deformed = deformer.deform(poses, **options)
        yield from zip(chunk, deformed, strict=True)


def weight_colors(capture: Capture) -> np.ndarray:
    """shape [point_count, 3] colours in [0, 1]: each region a colour, blended by weight (as Houdini shows it)."""
    golden = 0.61803398875
    hues = (np.arange(capture.region_count) * golden) % 1.0
    palette = np.stack([_hsv_to_rgb(h, 0.75, 1.0) for h in hues]) if capture.region_count else np.zeros((0, 3))
    used = capture.indices >= 0
    weights = np.where(used, capture.weights, 0.0)
    sums = weights.sum(axis=1, keepdims=True)
    weights = weights / np.where(sums > 0, sums, 1.0)
    colors = (
        np.einsum("nk,nkc->nc", weights, palette[np.where(used, capture.indices, 0)]) if capture.region_count else None
    )
    if colors is None:
        return np.zeros((capture.point_count, 3))
    colors[sums[:, 0] <= 0] = 0.2  # uncaptured: dark grey
    return colors


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])
