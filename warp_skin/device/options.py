"""The device layer's choices that need no Warp: skinning methods and how a capture is kept on a device.

``warp-skin --help`` and a method check import this, never Warp.
"""

import numpy as np

from ..errors import CaptureError, UsageError
from ..model.capture import Capture
from ..model.checks import finite_array

__all__ = ["METHODS", "SKINNING_METHODS", "STORAGES", "capture_storage", "method_code", "rest_point_array"]

SKINNING_METHODS = ("linear", "dual_quaternion", "blend")
"""The per-point skinning methods: linear blend, dual quaternion, and a per-point blend of the two."""

METHODS = (*SKINNING_METHODS, "delta_mush")
"""Every method a :class:`~warp_skin.Deformer` runs: the skinning methods and Delta Mush over linear blending."""

STORAGES = ("auto", "full", "unorm16", "float16")
"""How a capture is kept on the device (see :func:`capture_storage`)."""

# The kernels' METHOD_LINEAR, METHOD_DUAL_QUATERNION, METHOD_BLEND (checked equal in the tests); spelled
# here so that naming a method imports no Warp.
_METHOD_CODES = {"linear": 0, "dual_quaternion": 1, "blend": 2}


def method_code(method: str) -> int:
    """The kernels' METHOD_* constant of a skinning method's name; a UsageError names an unknown one."""
    code = _METHOD_CODES.get(method) if isinstance(method, str) else None
    if code is None:
        raise UsageError(f"method: {method!r} is not one of {', '.join(SKINNING_METHODS)}")
    return code


def capture_storage(capture: Capture, storage: str = "auto", *, requires_grad: bool = False) -> tuple[str, str]:
    """(index type, weight type) for keeping ``capture`` on a device, from a :data:`STORAGES` name.

    - ``"full"``: int32 indices, float32 weights (16 + 16 bytes a point at K = 4). A tape always gets this.
    - ``"auto"``: the smallest index type that holds every region (uint8 up to 256 regions, uint16 up to
      65,536), float32 weights. Lossless: the same results as ``"full"``, bit for bit.
    - ``"unorm16"``: those indices and 16-bit unsigned normalized weights (q / 65535; 4 + 8 bytes a point
      at K = 4 and R <= 256). Each weight moves by at most half a step (7.6e-6); a normalized point moves
      by at most ``2 K (0.5 / 65535) max_k |x_k - p| / sum(w)``, where x_k is the point under influence k
      (the bound the tests check). Needs every weight in [0, 1].
    - ``"float16"``: those indices and IEEE half weights (a relative error up to 2^-11 a weight: 64x
      coarser than unorm16 near 1), for weights outside [0, 1] (up to 65504).

    Raises:
        UsageError: an unknown name, a compact storage with ``requires_grad``, or weights the format
            cannot hold (naming the first point at fault).
    """
    if storage not in STORAGES:
        raise UsageError(f"storage: {storage!r} is not one of {', '.join(STORAGES)}")
    if requires_grad or storage == "full":
        if requires_grad and storage in ("unorm16", "float16"):
            raise UsageError(f"storage: {storage!r} cannot be differentiated; gradients need storage='full'")
        return ("int32", "float32")
    regions = capture.region_count
    index_type = "uint8" if regions <= 256 else "uint16" if regions <= 65536 else "int32"
    if storage == "auto":
        return (index_type, "float32")
    used = np.where(capture.indices >= 0, capture.weights, 0.0)
    if storage == "unorm16":
        bad = np.flatnonzero(((used < 0.0) | (used > 1.0)).any(axis=1))
        if bad.size:
            raise UsageError(
                f"storage: 'unorm16' holds weights in [0, 1]; point {bad[0]} has {used[bad[0]].max():g} "
                f"(min {used[bad[0]].min():g}); use storage='float16' or 'auto'"
            )
    else:
        bad = np.flatnonzero((np.abs(used) > 65504.0).any(axis=1))
        if bad.size:
            raise UsageError(f"storage: 'float16' holds weights up to 65504; point {bad[0]} has more")
    return (index_type, storage)


def stored_weights(weights: np.ndarray, weight_type: str) -> np.ndarray:
    """The weights in their storage type (unused pairs already 0)."""
    if weight_type == "unorm16":
        return np.rint(np.clip(weights, 0.0, 1.0) * 65535.0).astype(np.uint16)
    return weights.astype(np.float16 if weight_type == "float16" else np.float32)


def rest_point_array(where: str, values, point_count: int | None = None) -> np.ndarray:
    """shape [point_count, 3] float64, checked: finite, in float32's range, and the capture's point count."""
    array = finite_array(where, values, shape=(None, 3), error=CaptureError)
    if point_count is not None and array.shape[0] != point_count:
        raise CaptureError(
            f"{where}: {array.shape[0]} points but the capture has {point_count}: the capture was made for another mesh"
        )
    return array
