"""Projection of world points into pixels, with OpenCV's lens models.

Hartley & Zisserman sec. 6.1 (finite projective camera); OpenCV ``projectPoints`` for the
``"pinhole"`` model's ``(k1, k2, p1, p2, k3)`` distortion, OpenCV ``cv::fisheye::projectPoints``
for the ``"fisheye"`` model (Kannala & Brandt, IEEE TPAMI 28(8), 2006, its first four terms):
for a normalised point ``(a, b)``, ``r = |(a, b)|``, ``theta = atan(r)``,

    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),
    (x', y') = (theta_d / r) (a, b).

Every function here dispatches on the ``model`` (:data:`wandcal.calib.camera.CAMERA_MODELS`);
NaN inputs (missing observations) give NaN outputs without a warning.

Where the fisheye model has no inverse
    ``theta_d(theta)`` is increasing from 0 until its derivative ``1 + 3 k1 theta^2 + 5 k2
    theta^4 + 7 k3 theta^6 + 9 k4 theta^8`` first vanishes, and a normalised point exists only
    for ``theta < pi / 2``: the model is inverted on ``theta`` in ``[0, theta_max)``, ``theta_max``
    the smaller of ``pi / 2`` and that first root (:func:`fisheye_inverse_limit`). A distorted
    point with ``theta_d >= theta_d(theta_max)`` has no undistorted point (beyond the fold the
    model maps two angles to one radius; at ``pi / 2`` the ray is parallel to the image plane):
    :func:`undistort_normalized` and :func:`normalize_pixels` return NaN there, never a guess.
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.camera import Camera, Intrinsics, Pose

FISHEYE_MAX_ITER = 100
"""Most safeguarded Newton steps of the fisheye inverse (it stops earlier, once every step is below
:data:`FISHEYE_STEP_TOL` rad; about six are needed for a 170 degree lens)."""

FISHEYE_STEP_TOL = 1e-15
"""Newton step (rad) under which the fisheye inverse has converged: a few ulps of theta <= pi / 2."""


def distort_normalized(xy: np.ndarray, dist: np.ndarray, model: str = "pinhole") -> np.ndarray:
    """Apply the lens distortion of ``model`` to normalised image points (..., 2): OpenCV's
    radial-tangential ``(k1, k2, p1, p2, k3)`` (``"pinhole"``) or fisheye ``(k1, k2, k3, k4)``."""
    if model == "fisheye":
        return _fisheye_distort(np.asarray(xy, dtype=np.float64), dist)
    if model != "pinhole":
        raise ValueError(f"model must be one of pinhole, fisheye, got {model!r}")
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_normalized(xy_d: np.ndarray, dist: np.ndarray, n_iter: int = 20, model: str = "pinhole") -> np.ndarray:
    """Invert :func:`distort_normalized`: for ``"pinhole"`` by ``n_iter`` fixed-point iterations
    (as OpenCV ``undistortPoints``), for ``"fisheye"`` by safeguarded Newton on ``theta``
    (``n_iter`` unused; NaN where no inverse exists, module docstring)."""
    if model == "fisheye":
        return _fisheye_undistort(np.asarray(xy_d, dtype=np.float64), dist)
    if model != "pinhole":
        raise ValueError(f"model must be one of pinhole, fisheye, got {model!r}")
    dist = np.asarray(dist, dtype=np.float64)
    if not np.any(dist):
        return np.array(xy_d, dtype=np.float64)
    k1, k2, p1, p2, k3 = dist
    xy = np.array(xy_d, dtype=np.float64)
    for _ in range(n_iter):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        xy = np.stack([(xy_d[..., 0] - dx) / radial, (xy_d[..., 1] - dy) / radial], axis=-1)
    return _newton_polish(xy, np.asarray(xy_d, dtype=np.float64), dist)


PINHOLE_RESIDUAL_TOL = 1e-14
"""Distortion residual ``|d(x) - x_d|`` (normalised units: 1e-11 px at a 1000 px focal length)
above which :func:`undistort_normalized`'s fixed-point result is refined by Newton's method."""


def _newton_polish(xy: np.ndarray, xy_d: np.ndarray, dist: np.ndarray, n_iter: int = 20) -> np.ndarray:
    """Newton steps on ``d(x) = x_d`` for the points whose fixed-point solution ``xy`` has not
    converged (residual over :data:`PINHOLE_RESIDUAL_TOL`: strong distortion near the image
    corners, where 20 fixed-point iterations leave ~1e-6 px); a point's refinement is kept only
    where it lowers its residual. Points that had converged are returned bit for bit."""
    shape = xy.shape
    xy, xy_d = xy.reshape(-1, 2), xy_d.reshape(-1, 2)
    residual = np.linalg.norm(distort_normalized(xy, dist) - xy_d, axis=-1)
    todo = np.flatnonzero(residual > PINHOLE_RESIDUAL_TOL)  # not NaN
    if not todo.size:
        return xy.reshape(shape)
    k1, k2, p1, p2, k3 = dist
    p, target = xy[todo], xy_d[todo]
    for _ in range(n_iter):
        x, y = p[:, 0], p[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        slope = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        a = radial + 2.0 * x * x * slope + 2.0 * p1 * y + 6.0 * p2 * x  # d xd / dx
        b = 2.0 * x * y * slope + 2.0 * p1 * x + 2.0 * p2 * y  # d xd / dy = d yd / dx
        c = radial + 2.0 * y * y * slope + 6.0 * p1 * y + 2.0 * p2 * x  # d yd / dy
        e = distort_normalized(p, dist) - target
        with np.errstate(divide="ignore", invalid="ignore"):
            det = a * c - b * b
            step = np.stack([(c * e[:, 0] - b * e[:, 1]) / det, (a * e[:, 1] - b * e[:, 0]) / det], axis=-1)
        p = p - step
        moving = np.abs(step[np.isfinite(step).all(axis=-1)])
        if not np.any(moving > 1e-17):
            break
    with np.errstate(invalid="ignore"):
        better = np.linalg.norm(distort_normalized(p, dist) - target, axis=-1) < residual[todo]
    out = np.array(xy)
    out[todo[better]] = p[better]
    return out.reshape(shape)


def _theta_d(theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    t2 = theta * theta
    return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def _theta_d_slope(theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    t2 = theta * theta
    return 1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))


def _fisheye_coefficients(dist) -> np.ndarray:
    k = np.asarray(dist, dtype=np.float64)
    if k.shape != (4,):
        raise ValueError(f"fisheye dist must be the 4 terms k1, k2, k3, k4, got shape {k.shape}")
    return k


def fisheye_inverse_limit(dist) -> tuple[float, float]:
    """``(theta_max, theta_d_max)``: where OpenCV's fisheye model ``dist = (k1, k2, k3, k4)`` stops
    being invertible (module docstring). ``theta_max`` (rad) is the smaller of ``pi / 2`` and the
    first positive root of ``d theta_d / d theta``; distorted radii ``theta_d >= theta_d_max =
    theta_d(theta_max)`` have no undistorted point."""
    k = _fisheye_coefficients(dist)
    # d theta_d / d theta as a polynomial in s = theta^2: 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 + 9 k4 s^4
    coefficients = np.array([9.0 * k[3], 7.0 * k[2], 5.0 * k[1], 3.0 * k[0], 1.0])
    nonzero = np.flatnonzero(coefficients)
    theta_max = np.pi / 2.0
    if nonzero[0] < 4:
        s = np.roots(coefficients[nonzero[0]:])
        # a (near-)double root comes back with a small imaginary part: taken as real, which at worst
        # refuses a thin band where theta_d is flat and its inverse ill-conditioned anyway
        s = s[(np.abs(s.imag) <= 1e-6 * np.maximum(1.0, np.abs(s.real))) & (s.real > 0.0)].real
        if s.size:
            theta_max = min(theta_max, float(np.sqrt(s.min())))
    return theta_max, float(_theta_d(np.array(theta_max), k))


def _fisheye_distort(xy: np.ndarray, dist) -> np.ndarray:
    k = _fisheye_coefficients(dist)
    r = np.hypot(xy[..., 0], xy[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(r > 0.0, _theta_d(np.arctan(r), k) / r, 1.0)  # theta_d / r -> 1 as r -> 0
    return xy * scale[..., None]


def _fisheye_undistort(xy_d: np.ndarray, dist) -> np.ndarray:
    """Solve ``theta_d(theta) = |xy_d|`` on ``[0, theta_max)`` by Newton's method kept inside a
    shrinking bracket (a step that leaves it is replaced by bisection: ``theta_d`` is increasing
    there, so this always converges); NaN where no inverse exists."""
    k = _fisheye_coefficients(dist)
    theta_max, theta_d_max = fisheye_inverse_limit(k)
    target = np.hypot(xy_d[..., 0], xy_d[..., 1])
    valid = target < theta_d_max  # False for NaN too
    goal = np.where(valid, target, 0.0)
    lo, hi = np.zeros_like(goal), np.full_like(goal, theta_max)
    theta = np.minimum(goal, 0.5 * theta_max)
    for _ in range(FISHEYE_MAX_ITER):
        residual = _theta_d(theta, k) - goal
        lo = np.where(residual <= 0.0, theta, lo)
        hi = np.where(residual >= 0.0, theta, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = theta - residual / _theta_d_slope(theta, k)
        inside = (step >= lo) & (step <= hi)
        new = np.where(inside, step, 0.5 * (lo + hi))
        new = np.where(residual == 0.0, theta, new)
        done = np.abs(new - theta) <= FISHEYE_STEP_TOL
        theta = new
        if np.all(done):
            break
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(goal > 0.0, np.tan(theta) / goal, 1.0)  # tan(theta) / theta_d -> 1 as theta_d -> 0
    scale = np.where(valid, scale, np.nan)
    return xy_d * scale[..., None]


def project_points(points_world, intrinsics: Intrinsics, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Project (..., 3) world points (mm) to pixels.

    Returns
    -------
    uv : (..., 2) float64
        Pixel coordinates (OpenCV convention).
    depth : (...,) float64
        z in the camera frame (mm); points with depth <= 0 are behind the camera.
    """
    X = np.asarray(points_world, dtype=np.float64)
    Xc = X @ pose.R.T + pose.t
    depth = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = Xc[..., :2] / depth[..., None]
    xy = distort_normalized(xy, intrinsics.dist, intrinsics.model)
    uv = np.stack([intrinsics.fx * xy[..., 0] + intrinsics.cx, intrinsics.fy * xy[..., 1] + intrinsics.cy], axis=-1)
    return uv, depth


def project(points_world, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_points` for a :class:`Camera`."""
    return project_points(points_world, camera.intrinsics, camera.pose)


def normalize_pixels(uv, intrinsics: Intrinsics) -> np.ndarray:
    """Pixels (..., 2) to undistorted normalised coordinates (..., 2), ``K^-1`` then undistortion
    by the intrinsics' model (NaN for a fisheye pixel that has no undistorted point, module
    docstring)."""
    uv = np.asarray(uv, dtype=np.float64)
    xy_d = np.stack([(uv[..., 0] - intrinsics.cx) / intrinsics.fx, (uv[..., 1] - intrinsics.cy) / intrinsics.fy], axis=-1)
    return undistort_normalized(xy_d, intrinsics.dist, model=intrinsics.model)


def pixel_rays(uv, intrinsics: Intrinsics) -> np.ndarray:
    """Pixels (..., 2) to unit viewing rays (..., 3) in the camera frame (z forward), by the
    intrinsics' model: ``(x, y, 1) / |(x, y, 1)|`` of :func:`normalize_pixels`. NaN where the pixel
    has no undistorted point (a fisheye pixel past the model's inverse limit)."""
    xy = normalize_pixels(uv, intrinsics)
    rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def image_border_px(width: int, height: int, per_side: int = 16) -> np.ndarray:
    """(4 * per_side + 1, 2) pixels round the image's outer edge (the corners of the pixel
    area, ``-0.5`` to ``w - 0.5``), clockwise from the top-left corner and back to it."""
    lo_u, hi_u, lo_v, hi_v = -0.5, width - 0.5, -0.5, height - 0.5
    s = np.linspace(0.0, 1.0, per_side, endpoint=False)
    top = np.stack([lo_u + s * (hi_u - lo_u), np.full_like(s, lo_v)], axis=1)
    right = np.stack([np.full_like(s, hi_u), lo_v + s * (hi_v - lo_v)], axis=1)
    bottom = np.stack([hi_u - s * (hi_u - lo_u), np.full_like(s, hi_v)], axis=1)
    left = np.stack([np.full_like(s, lo_u), hi_v - s * (hi_v - lo_v)], axis=1)
    return np.vstack([top, right, bottom, left, [[lo_u, lo_v]]])


def in_image(uv, width: int, height: int, margin_px: float = 0.0) -> np.ndarray:
    """Boolean mask of points inside ``[-0.5 + m, w - 0.5 - m] x [-0.5 + m, h - 0.5 - m]``."""
    uv = np.asarray(uv, dtype=np.float64)
    u, v = uv[..., 0], uv[..., 1]
    lo = -0.5 + margin_px
    return (u >= lo) & (v >= lo) & (u <= width - 0.5 - margin_px) & (v <= height - 0.5 - margin_px)
