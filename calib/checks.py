"""``check_*`` helpers: convert, validate and return, with messages that print what they got."""

from __future__ import annotations

import numpy as np


def check_array(value, shape: tuple, name: str, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape`` (``-1`` = any size).

    Raises
    ------
    ValueError
        If the shape does not match or (with ``finite``) any entry is NaN or infinite.
    """
    arr = np.asarray(value, dtype=np.float64)
    ok = arr.ndim == len(shape) and all(s == -1 or s == n for s, n in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {np.count_nonzero(~np.isfinite(arr))} NaN/inf entries")
    return arr


def check_positive(value, name: str) -> float:
    """Return ``value`` as a float, or raise ValueError if it is not finite and > 0."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not np.isfinite(x) or x <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return x
