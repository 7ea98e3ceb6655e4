"""Lens geometry for the renderer: the valid field of a distorted lens and the images of spheres.

The image of a sphere is not a disk centred on the projection of the sphere's centre. The rays
that touch a sphere of radius ``R`` whose centre ``S`` lies at distance ``d`` form a circular
cone about ``S`` of half-angle ``alpha = asin(R / d)``; a ray ``P = (x, y, 1)`` through the
normalised image point ``(x, y)`` lies inside it where

    (P . s)^2 - cos^2(alpha) |P|^2 >= 0,        s = S / d,

a conic ``P^T M P >= 0`` with ``M = s s^T - cos^2(alpha) I``: an ellipse elongated away from the
principal point, whose centre lies *outside* the projection of ``S`` by about
``f tan(a) sec^2(a) (R / d)^2`` px at an angle ``a`` off the optical axis (``f (tan(a + alpha) +
tan(a - alpha)) / 2`` exactly along the radial direction). The ground truth is the projection of
the centre (what a calibration must recover); the rendered blob is this ellipse mapped through
the lens distortion, expanded to second order about its centre: the distortion's curvature
across a blob moves its centroid too (inwards for barrel distortion; 0.03 px for a 7 px blob 30
deg off axis behind ``k1 = -0.25``), and the renderer keeps that effect.

The lens is the camera's model (:attr:`wandcal.calib.camera.Intrinsics.model`): OpenCV's
radial-tangential ``"pinhole"`` model (above) or its ``"fisheye"`` model. Far off axis the
normalised plane is a poor place to expand a fisheye's map in (the ellipse there grows as
``sec^2`` of the angle while the lens shrinks it again; measured: the second-order expansion of
the pinhole path is 3e-3 px off at 80 deg and 0.04 px at 84 deg for a 10 mm sphere, f = 380 px),
so a fisheye sphere is drawn from a virtual camera aimed at its centre: there the tangent cone is
the disk ``|q| <= tan(alpha)`` about the origin, exactly, and the blob is that disk carried to the
image by the rotation back to the camera and the fisheye map, expanded to second order over a
disk of radius ``tan(alpha)`` (a hundredth of a radian), whose reference point is the ground
truth itself (the projection of the centre).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wandcal.calib.camera import Camera, Intrinsics
from wandcal.calib.projection import distort_normalized, fisheye_inverse_limit, normalize_pixels

__all__ = ["valid_field_radius", "fold_radius", "is_warped", "sphere_images", "SphereImages"]

FISHEYE_FIELD_DEG = 88.0
"""Largest angle off axis (deg) a fisheye camera draws: just inside the 90 deg where the
normalised plane ends (a sphere's tangent cone must stay clear of the plane z = 0 anyway)."""


def _monotone_radius(dist: np.ndarray) -> float:
    """Normalised radius up to which ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` increases (inf if up to 10)."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, 10.0, 20001)
    r2 = r * r
    bad = np.flatnonzero(1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3)) <= 0.0)
    return float(r[bad[0]]) if bad.size else np.inf


def fold_radius(intr: Intrinsics) -> float:
    """Normalised radius beyond which the lens stops mapping outwards (inf if it never does).

    ``"pinhole"``: where ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops increasing (searched up to
    r = 10); ``"fisheye"``: ``tan`` of the smaller of :data:`FISHEYE_FIELD_DEG` and the angle
    where ``theta_d(theta)`` stops increasing (:func:`wandcal.calib.projection.fisheye_inverse_limit`).
    """
    if intr.is_fisheye:
        theta_max, _ = fisheye_inverse_limit(intr.dist)
        return float(np.tan(min(theta_max, np.radians(FISHEYE_FIELD_DEG))))
    return _monotone_radius(intr.dist)


def is_warped(intr: Intrinsics) -> bool:
    """True when the lens map from the normalised plane is not the identity (any fisheye lens)."""
    return intr.is_fisheye or bool(np.any(intr.dist))


def valid_field_radius(cam: Camera) -> float:
    """Normalised radius ``|(x, y)| = |X_xy| / Z`` beyond which a point cannot land in the image.

    1.25 times the undistorted radius of the farthest image corner, or less where the lens
    stops mapping outwards (:func:`fold_radius`: beyond it points would fold back into the
    image). For a fisheye lens the factor 1.25 is applied to the corner's angle off axis, and a
    corner beyond the lens's field (no undistorted point) gives the fold radius itself.
    """
    intr = cam.intrinsics
    w, h = cam.width, cam.height
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    r_corners = np.linalg.norm(normalize_pixels(corners, intr), axis=1)
    if intr.is_fisheye:
        r_fold = fold_radius(intr)
        if not np.all(np.isfinite(r_corners)):
            return r_fold
        return float(min(np.tan(min(1.25 * np.arctan(np.max(r_corners)), 0.5 * np.pi)), r_fold))
    return min(1.25 * float(np.max(r_corners)), _monotone_radius(intr.dist))


def _distortion_jacobian(xy: np.ndarray, dist: np.ndarray, model: str = "pinhole") -> np.ndarray:
    """(..., 2, 2) Jacobian ``J[l, m] = dD_l / dp_m`` of :func:`wandcal.calib.projection.distort_normalized`
    by central differences."""
    e = 1e-7
    cols = []
    for step in (np.array([e, 0.0]), np.array([0.0, e])):
        cols.append((distort_normalized(xy + step, dist, model) - distort_normalized(xy - step, dist, model))
                    / (2.0 * e))
    return np.stack(cols, axis=-1)


def _distortion_hessian(xy: np.ndarray, dist: np.ndarray, model: str = "pinhole") -> np.ndarray:
    """(..., 2, 2, 2) second derivatives ``H[l, m, n] = d^2 D_l / dp_m dp_n`` by central differences."""
    h = 1e-4
    unit = np.eye(2) * h
    H = np.empty(xy.shape[:-1] + (2, 2, 2))
    for m in range(2):
        for n in range(2):
            a, b = unit[m], unit[n]
            H[..., :, m, n] = (distort_normalized(xy + a + b, dist, model) - distort_normalized(xy + a - b, dist, model)
                               - distort_normalized(xy - a + b, dist, model)
                               + distort_normalized(xy - a - b, dist, model)) / (4 * h * h)
    return H


class SphereImages(NamedTuple):
    """Images of spheres through a camera (see :func:`sphere_images`); NaN where not ``ok``.

    Attributes
    ----------
    center_px : (..., 2)
        The lens image of the perspective ellipse's centre (px): the blob's reference point.
    shape : (..., 2, 2)
        ``Q`` (px^-2): the ellipse is ``e^T Q e <= 1`` in *ideal* pixel offsets ``e = F (p - p0)``
        (``F = diag(fx, fy)``, ``p - p0`` the undistorted normalised offset from its centre); a
        fisheye lens: ``e = f q``, ``q`` the normalised coordinates of a virtual camera aimed at the
        sphere's centre, ``f = sqrt(fx fy)`` (module docstring).
    warp_linear, warp_quadratic : (..., 2, 2) and (..., 2, 2, 2)
        ``L`` and ``W`` of the local inverse lens map ``e = L d + W[d, d]`` (``W[d, d]_i =
        sum_jk W_ijk d_j d_k``), ``d`` the pixel offset from ``center_px``; ``L = I``, ``W = 0``
        without distortion.
    semi_axes_px : (..., 2)
        Largest and smallest semi-axis of the ellipse in pixels, to first order.
    ok : (...) bool
        False where the cone does not cut the image plane in a proper ellipse (centre behind,
        camera inside the sphere, or the cone's edge 87 deg or more off axis).
    """

    center_px: np.ndarray
    shape: np.ndarray
    warp_linear: np.ndarray
    warp_quadratic: np.ndarray
    semi_axes_px: np.ndarray
    ok: np.ndarray


def sphere_images(cam: Camera, centers_cam_mm, radius_mm) -> SphereImages:
    """Images of spheres of radius ``radius_mm`` centred at ``centers_cam_mm`` (..., 3), camera frame (mm).

    ``radius_mm`` is one number, or an array that broadcasts against ``centers_cam_mm[..., 0]``
    (e.g. (m,) for (n, m, 3) centres: one radius per marker slot).

    The perspective ellipse is exact (the tangent cone, module docstring); the lens distortion is
    applied to it by a second-order expansion about its centre, whose neglected third-order term
    is below 1e-3 px for blobs under 10 px behind the studio lenses (``|k1| <= 0.25``). A fisheye
    lens: the disk of a virtual camera aimed at the centre, likewise expanded (module docstring);
    ``center_px`` is then the projection of the centre.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        radius = float(radius_mm) if np.ndim(radius_mm) == 0 else np.asarray(radius_mm, dtype=np.float64)
        S = np.asarray(centers_cam_mm, dtype=np.float64)
        return _fisheye_sphere_images(cam, S, radius) if cam.intrinsics.is_fisheye else _sphere_images(cam, S, radius)


def _aimed_frames(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (..., 3) completing the unit directions ``s`` to right-handed frames."""
    helper = np.where((np.abs(s[..., 0]) < 0.9)[..., None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u1 = np.cross(helper, s)
    u1 /= np.linalg.norm(u1, axis=-1, keepdims=True)
    return u1, np.cross(s, u1)


def _fisheye_sphere_images(cam: Camera, S: np.ndarray, radius_mm) -> SphereImages:
    """:func:`sphere_images` for a fisheye lens, through a virtual camera aimed at each centre
    (module docstring): ``e = f q``, ``q`` the virtual camera's normalised coordinates, ``f`` the
    geometric mean focal length; the blob is the disk ``|e| <= f tan(alpha)``."""
    intr = cam.intrinsics
    d = np.linalg.norm(S, axis=-1)
    ok = (S[..., 2] > 0) & (d > radius_mm)
    s = S / np.where(ok, d, 1.0)[..., None]
    s = np.where(ok[..., None], s, [0.0, 0.0, 1.0])
    sin_alpha = radius_mm / np.where(ok, d, 2.0 * radius_mm)
    ok &= np.cos(np.arccos(np.clip(s[..., 2], -1.0, 1.0)) + np.arcsin(sin_alpha)) > 0.05  # as _sphere_images
    u1, u2 = _aimed_frames(s)
    f = float(np.sqrt(intr.fx * intr.fy))

    def pixel(q: np.ndarray) -> np.ndarray:  # virtual normalised (..., 2) -> pixels (..., 2)
        ray = q[..., :1] * u1 + q[..., 1:] * u2 + s
        xy = distort_normalized(ray[..., :2] / ray[..., 2:], intr.dist, "fisheye")
        return np.stack([intr.fx * xy[..., 0] + intr.cx, intr.fy * xy[..., 1] + intr.cy], axis=-1)

    zero = np.zeros(s.shape[:-1] + (2,))
    center = pixel(zero)
    e1, h = 1e-7, 1e-4  # steps in q: the Jacobian's and the Hessian's central differences
    unit = np.eye(2)
    G = np.stack([(pixel(zero + e1 * unit[m]) - pixel(zero - e1 * unit[m])) / (2.0 * e1) for m in range(2)], axis=-1)
    H = np.empty(s.shape[:-1] + (2, 2, 2))
    for m in range(2):
        for n in range(2):
            a, b = h * unit[m], h * unit[n]
            H[..., :, m, n] = (pixel(zero + a + b) - pixel(zero + a - b) - pixel(zero - a + b)
                               + pixel(zero - a - b)) / (4.0 * h * h)
    # d = A1 e + B[e, e] with e = f q: A1 = G / f, B = H / (2 f^2); inverted to second order
    eye = np.broadcast_to(np.eye(2), G.shape)
    L = np.linalg.inv(np.where(ok[..., None, None], G / f, eye))
    W = -np.einsum("...il,...lmn,...mj,...nk->...ijk", L, 0.5 * H / (f * f), L, L)
    tan_alpha = sin_alpha / np.sqrt(1.0 - sin_alpha**2)
    Q = eye / (f * tan_alpha)[..., None, None] ** 2
    return _sphere_result(center, Q, L, W, ok)


def _sphere_result(center, Q, L, W, ok) -> SphereImages:
    """The :class:`SphereImages` of centres ``center``, ideal-pixel conics ``Q``, local inverse
    distortion ``L`` and its second-order term ``W`` (NaN where not ``ok``): the semi-axes from the
    pixel conic ``L^T Q L``."""
    eye = np.broadcast_to(np.eye(2), L.shape)
    Q_px = np.swapaxes(L, -1, -2) @ Q @ L
    lam = np.linalg.eigvalsh(np.where(ok[..., None, None], Q_px, eye))  # ascending
    semi = 1.0 / np.sqrt(lam)
    nan = np.where(ok, 0.0, np.nan)
    return SphereImages(center + nan[..., None], Q + nan[..., None, None], L + nan[..., None, None],
                        W + nan[..., None, None, None], semi + nan[..., None], ok)


def _sphere_images(cam: Camera, S: np.ndarray, radius_mm) -> SphereImages:
    d = np.linalg.norm(S, axis=-1)
    ok = (S[..., 2] > 0) & (d > radius_mm)
    s = S / np.where(ok, d, 1.0)[..., None]
    sin_alpha = radius_mm / np.where(ok, d, 2.0 * radius_mm)
    # the cone must stay clear of the plane z = 0 (angle off axis + alpha < ~87 deg)
    ok &= np.cos(np.arccos(np.clip(s[..., 2], -1.0, 1.0)) + np.arcsin(sin_alpha)) > 0.05
    M = s[..., :, None] * s[..., None, :] - (1.0 - sin_alpha**2)[..., None, None] * np.eye(3)
    A, b, c = M[..., :2, :2], M[..., :2, 2], M[..., 2, 2]
    ok &= np.linalg.eigvalsh(A)[..., 1] < 0  # -A positive definite: an ellipse
    eye = np.broadcast_to(np.eye(2), A.shape)
    A = np.where(ok[..., None, None], A, -eye)
    p0 = -np.linalg.solve(A, b[..., None])[..., 0]
    k = c + np.sum(b * p0, axis=-1)
    ok &= k > 0
    p0 = np.where(ok[..., None], p0, 0.0)
    Qn = -A / np.where(ok, k, 1.0)[..., None, None]
    intr = cam.intrinsics
    f = np.array([intr.fx, intr.fy])
    Q = Qn / (f[:, None] * f[None, :])  # ideal pixels: e = F (p - p0)
    dist, model = intr.dist, intr.model
    # d = A1 e + B[e, e] with A1 = F G F^-1, B_lmn = f_l H_lmn / (2 f_m f_n); inverted to second order
    if is_warped(intr):
        A1 = f[:, None] * _distortion_jacobian(p0, dist, model) / f[None, :]
        L = np.linalg.inv(np.where(ok[..., None, None], A1, eye))
        B = 0.5 * f[:, None, None] * _distortion_hessian(p0, dist, model) / (f[None, :, None] * f[None, None, :])
        W = -np.einsum("...il,...lmn,...mj,...nk->...ijk", L, B, L, L)
    else:
        L, W = eye.copy(), np.zeros(A.shape[:-2] + (2, 2, 2))
    xy = distort_normalized(p0, dist, model)
    center = np.stack([intr.fx * xy[..., 0] + intr.cx, intr.fy * xy[..., 1] + intr.cy], axis=-1)
    return _sphere_result(center, Q, L, W, ok)
