"""Wand identification: order three collinear marker images as A, B, C.

Pure functions over pixel arrays (no I/O). The full detector (candidate triples among many blobs,
temporal tracking, confidence) is issue 5; this module holds the ordering rule it builds on.
"""

from __future__ import annotations

import numpy as np


def order_wand_triplet(points_px, b_fraction: float) -> np.ndarray:
    """Order three image points of one wand as A, B, C.

    Parameters
    ----------
    points_px : (3, 2) array_like
        The three marker centres in any order, pixels.
    b_fraction : float
        ``|AB| / |AC|`` of the wand, in (0, 1), not 0.5 (e.g. 55 / 157).

    Returns
    -------
    (3, 2) float64
        A, B, C. The two points farthest apart are the ends, the third is B; A is the end nearer
        B when ``b_fraction < 0.5`` (the farther one otherwise). Under perspective the image
        ratio differs from ``b_fraction``, but the nearer end stays the nearer one unless the
        wand points almost along the line of sight; such frames need the temporal tracking of
        the full detector.

    Raises
    ------
    ValueError
        Wrong shape, non-finite points, or ``b_fraction`` not in (0, 0.5) U (0.5, 1).
    """
    p = np.asarray(points_px, dtype=np.float64)
    if p.shape != (3, 2) or not np.all(np.isfinite(p)):
        raise ValueError(f"points_px must be three finite (u, v) points, shape (3, 2), got {p.shape}")
    if not (0.0 < b_fraction < 1.0) or b_fraction == 0.5:
        raise ValueError(f"b_fraction must be in (0, 1) and not 0.5 (|AB| = |BC| cannot be ordered), got {b_fraction}")
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    k = 3 - i - j
    near, far = (i, j) if d[i, k] <= d[j, k] else (j, i)
    a, c = (near, far) if b_fraction < 0.5 else (far, near)
    return p[[a, k, c]]
