"""One lens model's camera as another's: a pinhole camera's radial mapping as OpenCV's fisheye.

A start (the paper's, a point start) is a pinhole camera; a fisheye fit (``--intrinsics fisheye``)
starts from the fisheye camera nearest to it. Both models map the angle ``theta`` of a ray from
the optical axis to a distorted normalised radius: the pinhole ``r_d = r (1 + k1 r^2 + k2 r^4 + k3
r^6)`` with ``r = tan(theta)``, the fisheye ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3
theta^6 + k4 theta^8)``. :func:`fisheye_like` chooses the fisheye terms that reproduce the
pinhole's ``r_d(theta)`` by linear least squares over the angles the image shows (tangential terms
have no fisheye counterpart and are dropped).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.camera import Camera, Intrinsics, image_center_px
from wandcal.calib.observations import WandObservations
from wandcal.calib.projection import normalize_pixels, pixel_rays

__all__ = ["CENTRAL_RADIUS", "central_views", "fisheye_like", "views_where", "views_within"]

CENTRAL_RADIUS = 0.6
"""A pinhole start of a fisheye rig (``wandcal bench lens``; ``--intrinsics fisheye`` starts from
:mod:`wandcal.calib.fisheye_start` instead) is made from the views whose markers all lie
within this fraction of half the image's smaller side from its centre (:func:`central_views`),
where a pinhole camera without distortion is nearest the lens. Measured on the ``wide`` preset
(8 cameras, 140-170 deg, seed 0, 1500 samples, sigma 0.5 px; load 13 on 2 cores): 30-40 % of the
views kept, the start 16 s instead of 429 s (the pairs' cost (6) fits far from any pinhole), its
worst camera 12 % / 11 deg off instead of 38 % / 36 deg, and the fisheye bundle adjustment from
either at the same minimum (0.033 % / 0.057 deg / 3.10 mm)."""

FIT_ANGLES = 200
"""Angles (evenly spaced from 0 to the image corner's) at which the two mappings are matched."""
MAX_THETA = np.radians(89.0)
"""The widest angle fitted: a pinhole's ``tan(theta)`` has no value at 90 degrees."""


def _corner_theta(intr: Intrinsics, width: int, height: int) -> float:
    """The largest ray angle (rad) of the image's corners and edge midpoints under ``intr``."""
    u = np.array([-0.5, width - 0.5, -0.5, width - 0.5, intr.cx, intr.cx, -0.5, width - 0.5])
    v = np.array([-0.5, -0.5, height - 0.5, height - 0.5, -0.5, height - 0.5, intr.cy, intr.cy])
    xy = normalize_pixels(np.stack([u, v], axis=1), intr)
    r = np.hypot(xy[:, 0], xy[:, 1])
    r = r[np.isfinite(r)]
    theta = float(np.arctan(r.max())) if r.size else MAX_THETA
    return min(max(theta, np.radians(5.0)), MAX_THETA)


def views_where(obs: WandObservations, inside) -> WandObservations:
    """``obs`` with every view left out (NaN) that shows a marker for which ``inside(camera,
    uv)`` (a camera's (n, m, 2) pixels -> (n, m) bool) is False; markers not shown do not count."""
    uv = np.array(obs.uv, dtype=np.float64)
    for k, name in enumerate(obs.camera_names):
        with np.errstate(invalid="ignore"):
            far = ~inside(name, uv[k]) & np.isfinite(uv[k, ..., 0])
        uv[k][np.any(far, axis=-1)] = np.nan
    return WandObservations(obs.camera_names, obs.frames, uv)


def central_views(obs: WandObservations, specs, radius: float = CENTRAL_RADIUS) -> WandObservations:
    """``obs`` with every view left out (NaN) but those whose markers all lie within ``radius``
    times half the smaller image side of the image centre (``specs``: the cameras' sizes, by
    name)."""
    size = {s.name: (s.width, s.height) for s in specs}

    def inside(name, uv):
        w, h = size[name]
        return np.linalg.norm(uv - image_center_px(w, h), axis=-1) <= radius * 0.5 * min(w, h)

    return views_where(obs, inside)


def views_within(obs: WandObservations, intrinsics: dict, max_deg: float) -> WandObservations:
    """``obs`` with every view left out (NaN) that has a marker whose ray lies more than
    ``max_deg`` off its camera's axis under that camera's ``intrinsics`` (``{camera: Intrinsics}``,
    either model; a pixel with no ray, past a fisheye model's inverse, is beyond)."""
    cos_limit = np.cos(np.radians(max_deg))
    return views_where(obs, lambda name, uv: pixel_rays(uv, intrinsics[name])[..., 2] >= cos_limit)


def fisheye_like(camera: Camera) -> Camera:
    """``camera`` as OpenCV's fisheye model: the same focal, principal point and pose, ``dist``
    ``(k1, k2, k3, k4)`` fitted to its pinhole radial mapping over the angles its image shows
    (module docstring). A fisheye camera is returned as it is."""
    intr = camera.intrinsics
    if intr.is_fisheye:
        return camera
    k1, k2, _, _, k3 = intr.dist
    theta = np.linspace(0.0, _corner_theta(intr, camera.width, camera.height), FIT_ANGLES)[1:]
    r = np.tan(theta)
    r2 = r * r
    r_d = r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
    design = np.stack([theta ** (2 * i + 1) for i in range(1, 5)], axis=1)
    scale = np.abs(design).max(axis=0)
    k, *_ = np.linalg.lstsq(design / scale, r_d - theta, rcond=None)
    fish = Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, k / scale, "fisheye")
    return Camera(camera.name, camera.width, camera.height, fish, camera.pose)
