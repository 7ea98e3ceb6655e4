"""The bundle adjustment's lens models: distorted normalised coordinates and their derivatives.

:func:`distortion` applies each observation's camera model to its normalised point (``xn, yn``,
the point in the camera frame divided by its depth) and, for the Jacobian, gives the derivatives
by the point and by the distortion terms: OpenCV's pinhole ``(k1, k2, p1, p2, k3)`` (its
``projectPoints``) and its fisheye ``(k1, k2, k3, k4)`` (``cv::fisheye::projectPoints``;
Kannala & Brandt, IEEE TPAMI 28(8), 2006), as :mod:`wandcal.calib.projection` projects them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FISHEYE_SERIES_R", "distortion"]


def distortion(xn: np.ndarray, yn: np.ndarray, dist: np.ndarray, fisheye: np.ndarray, with_jacobian: bool,
                n_dist: int):
    """Distorted normalised coordinates of ``(xn, yn)`` (m, n) by each column's ``dist`` (5, n) under
    its camera's model (``fisheye`` (n,) bool: OpenCV's fisheye, else the pinhole's): the planar
    layout of :mod:`wandcal.calib.bundle_planar`, one column per observation.

    Returns ``xd, yd, D, dist_d``: with the Jacobian, ``D = (dxd/dxn, dxd/dyn = dyd/dxn, dyd/dyn)``
    (arrays or scalars; the cross term None where it is zero by structure)
    and ``dist_d`` the derivatives ``(dxd, dyd)`` by the first ``n_dist`` distortion slots (zero
    for a slot the row's model does not have); else ``D`` and ``dist_d`` are None.
    """
    if not fisheye.any():
        return _pinhole_distortion(xn, yn, dist, with_jacobian, n_dist)
    if fisheye.all():
        return _fisheye_distortion(xn, yn, dist, with_jacobian, n_dist)
    out = [np.empty_like(xn), np.empty_like(xn)]
    D = [np.empty_like(xn) for _ in range(3)] if with_jacobian else None
    dist_d = [(np.empty_like(xn), np.empty_like(xn)) for _ in range(n_dist)] if with_jacobian else None
    for rows, fn in ((~fisheye, _pinhole_distortion), (fisheye, _fisheye_distortion)):
        xd, yd, Dr, dr = fn(xn[:, rows], yn[:, rows], dist[:, rows], with_jacobian, n_dist)
        out[0][:, rows], out[1][:, rows] = xd, yd
        if with_jacobian:
            for a, b in zip(D, Dr):
                a[:, rows] = 0.0 if b is None else b
            for (a, b), (c, d) in zip(dist_d, dr):
                a[:, rows], b[:, rows] = c, d
    return out[0], out[1], D, dist_d


def _pinhole_distortion(xn, yn, dist, with_jacobian, n_dist):
    """:func:`distortion` for OpenCV's ``(k1, k2, p1, p2, k3)``. Without distortion terms (all
    zero, none differentiated: a model that holds them at 0) the map is the identity, returned as
    such (the same values as the polynomials': ``1 + r2 0 = 1``, ``xn 1 + 0 = xn``), its Jacobian
    ``D = (1, None, 1)`` (None: the cross term is a structural zero)."""
    if n_dist == 0 and not dist[:5].any():
        return xn, yn, ((1.0, None, 1.0) if with_jacobian else None), ([] if with_jacobian else None)
    k1, k2, p1, p2, k3 = dist[:5]
    xx, yy, xy = xn * xn, yn * yn, xn * yn
    r2 = xx + yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
    yd = yn * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
    if not with_jacobian:
        return xd, yd, None, None
    g = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    D = (radial + 2.0 * xx * g + 2.0 * p1 * yn + 6.0 * p2 * xn,
         2.0 * xy * g + 2.0 * p1 * xn + 2.0 * p2 * yn,
         radial + 2.0 * yy * g + 6.0 * p1 * yn + 2.0 * p2 * xn)
    dist_d = []
    if n_dist:
        r4 = r2 * r2
        dist_d = [(xn * r2, yn * r2), (xn * r4, yn * r4), (2.0 * xy, r2 + 2.0 * yy), (r2 + 2.0 * xx, 2.0 * xy),
                  (xn * r4 * r2, yn * r4 * r2)][:n_dist]
    return xd, yd, D, dist_d


FISHEYE_SERIES_R = 1e-4
"""Below this normalised radius the fisheye Jacobian's ``(ds/dr) / r`` takes its limit
``2 (k1 - 1/3)`` (its error there is O(r^2) ~ 1e-8, times ``x^2`` ~ 1e-8); above it the closed form,
whose cancellation costs ~eps / r^2 ~ 2e-8 relative, again times ``x^2``."""


def _fisheye_distortion(xn, yn, dist, with_jacobian, n_dist):
    """:func:`distortion` for OpenCV's fisheye ``(k1, k2, k3, k4)``: ``theta = atan(r)``,
    ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ``(xd, yd) = s (xn,
    yn)`` with ``s = theta_d / r`` (1 at r = 0). Its Jacobian: ``D = s I + q (xn, yn)(xn, yn)^T``
    with ``q = (ds/dr) / r = (theta_d'(theta) / (1 + r^2) - s) / r^2``; ``d(xd, yd)/dk_i = (xn, yn)
    (theta / r) theta^(2i)``."""
    k1, k2, k3, k4 = dist[:4]
    r2 = xn * xn + yn * yn
    r = np.sqrt(r2)
    theta = np.arctan(r)
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    small = r < FISHEYE_SERIES_R
    ratio = np.where(small, 1.0 - r2 / 3.0, theta / np.where(small, 1.0, r))  # theta / r
    s = ratio * poly
    xd, yd = s * xn, s * yn
    if not with_jacobian:
        return xd, yd, None, None
    dpoly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))  # d theta_d / d theta
    safe = np.where(small, 1.0, r2)
    q = np.where(small, 2.0 * (k1 - 1.0 / 3.0), (dpoly / (1.0 + r2) - s) / safe)
    D = (s + q * xn * xn, q * xn * yn, s + q * yn * yn)
    dist_d = []
    if n_dist:
        base_x, base_y = xn * ratio, yn * ratio
        zero = np.zeros_like(xn)
        dist_d = [(base_x * t2, base_y * t2), (base_x * t2**2, base_y * t2**2), (base_x * t2**3, base_y * t2**3),
                  (base_x * t2**4, base_y * t2**4), (zero, zero)][:n_dist]
    return xd, yd, D, dist_d
