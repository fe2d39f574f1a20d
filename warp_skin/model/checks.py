"""One checked conversion of user numbers to arrays, used by every reader and front door.

The kernels run in float32, so a value finite in float64 but past float32's range (1e39, 1e300) would
come out of them as inf or NaN; it is refused here, with the name of what holds it.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import CaptureError

__all__ = ["FLOAT32_MAX", "finite_array", "finite_number", "positive_number", "whole_number"]

FLOAT32_MAX = float(np.finfo(np.float32).max)


def positive_number(where: str, value, *, error=CaptureError) -> float:
    """``value`` as a finite float above 0 (an fps, a size); ``error`` names ``where`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise error(f"{where}: {value!r} (a positive number)")
    if not (math.isfinite(value) and value > 0):
        raise error(f"{where}: {value:g} (a positive number)")
    return float(value)


def whole_number(where: str, value, low: int, high: int | None = None, *, error=CaptureError) -> int:
    """``value`` as an int in [low, high] (booleans and floats refused); ``error`` names ``where`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        bound = f"at least {low}" if high is None else f"{low} to {high}"
        raise error(f"{where}: {value!r} (a whole number, {bound})")
    if high is not None and value > high:
        raise error(f"{where}: {value!r} (a whole number, {low} to {high})")
    return int(value)


def finite_number(where: str, value, *, error=CaptureError) -> float:
    """``value`` as a finite float (booleans refused); ``error`` names ``where`` otherwise."""
    if isinstance(value, bool):
        raise error(f"{where}: expected a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise error(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(number):
        raise error(f"{where}: expected a finite number, got {value!r}")
    return number


def finite_array(where: str, value, *, dtype=np.float64, shape=None, float32: bool = True, error=CaptureError):
    """``value`` as a numpy array of ``dtype``, every element finite (and within float32's range).

    Args:
        where: what the value is, for the message (``"pCaptData"``, ``"rig.json: bones[3].t"``).
        value: anything numpy turns into an array of numbers.
        dtype: the array's dtype.
        shape: the expected shape, with ``None`` for any length on an axis; None accepts any shape.
        float32: refuse magnitudes float32 cannot hold.
        error: the exception class to raise.

    Raises:
        error: not numbers, the wrong shape, NaN or infinite, or past float32's range.
    """
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        array = value  # already floats: checked as they are, no float64 copy of a large array
    else:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as caught:
            raise error(f"{where}: expected numbers ({caught})") from None
    if shape is not None and (
        array.ndim != len(shape)
        or any(want is not None and got != want for got, want in zip(array.shape, shape, strict=True))
    ):
        expected = "(" + ", ".join("n" if want is None else str(want) for want in shape) + ")"
        raise error(f"{where}: expected shape {expected}, got {array.shape}")
    if array.size:
        largest = max(float(array.max()), -float(array.min()))  # NaN and inf fail the comparison below too
        if not largest <= (FLOAT32_MAX if float32 else np.inf):
            if not np.all(np.isfinite(array)):
                raise error(f"{where}: contains NaN or infinite values")
            raise error(f"{where}: {largest:.3g} is beyond float32's range (the kernels' precision)")
    return array.astype(dtype, copy=False)
