"""The origin capture: a static right-angle triangle of three markers filmed by the same rig.

The triangle has its corner ``O`` and one marker at the end of each leg, ``X`` (``leg_x_mm``
along the triangle's x axis) and ``Y`` (``leg_y_mm`` along its y axis). It lies flat: its plane
is the world's ``z = position_mm[2]`` plane (Z up), ``O`` at ``position_mm``, and its x axis
turned by ``yaw_deg`` about world Z from world X. With the defaults it *is* the world frame
``"origin"`` (corner at the world origin, legs along world X and Y); a preset whose cameras do
not see the world origin puts it on the floor of its capture volume instead, and
``ground_truth/origin.json`` records where (the marker centres in world mm and
``world_from_triangle``).

The capture is ``n_frames`` frames per camera of the same scene without the wand: background,
vignetting, the session's static distractors and camera rings, the three markers, and fresh
sensor noise in every frame (no spurious blobs, drops or occlusions). A marker is observed by the
rule of the session (:mod:`wandcal.renders.render`): drawable, its whole blob in the image and
clear of the other blobs; its ground truth is the distorted projection of its centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Camera
from wandcal.renders.faults import Blobs
from wandcal.renders.fields import convert_fields
from wandcal.renders.frames import add_blob
from wandcal.renders.marker_images import marker_images, separation
from wandcal.renders.optics import is_warped

__all__ = ["OriginConfig", "OriginCameraPlan", "ORIGIN_MARKERS", "triangle_pose", "triangle_markers_mm",
           "plan_origin", "draw_triangle", "origin_record"]

ORIGIN_MARKERS = ("O", "X", "Y")
"""Names of the triangle's markers: the right-angle corner, the end of the x leg, of the y leg."""


@dataclass(frozen=True)
class OriginConfig:
    """The origin triangle and its capture.

    Attributes
    ----------
    leg_x_mm, leg_y_mm : float
        Leg lengths (mm, > 0), from the corner ``O`` to ``X`` and to ``Y``; default 400 and 300.
    position_mm : (float, float, float)
        Corner ``O`` in the world frame (mm), default the world origin.
    yaw_deg : float
        Angle (deg) from world X to the x leg, about world Z; default 0.
    n_frames : int
        Frames of the origin capture per camera (>= 0; 0 writes no capture), default 10.
    """

    leg_x_mm: float = 400.0
    leg_y_mm: float = 300.0
    position_mm: tuple = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    n_frames: int = 10

    def __post_init__(self):
        convert_fields(self, {"leg_x_mm": "positive", "leg_y_mm": "positive", "position_mm": "vector3",
                            "yaw_deg": "number", "n_frames": "count"})


def triangle_pose(config: OriginConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of ``world_from_triangle``: ``X_world = R X_triangle + t`` (mm)."""
    a = np.radians(config.yaw_deg)
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R, np.array(config.position_mm, dtype=np.float64)


def triangle_markers_mm(config: OriginConfig) -> np.ndarray:
    """(3, 3) world positions (mm) of ``O``, ``X``, ``Y`` (rows, in :data:`ORIGIN_MARKERS` order)."""
    R, t = triangle_pose(config)
    local = np.array([[0.0, 0.0, 0.0], [config.leg_x_mm, 0.0, 0.0], [0.0, config.leg_y_mm, 0.0]])
    return local @ R.T + t


@dataclass(frozen=True, eq=False)
class OriginCameraPlan:
    """The triangle in one camera (the same in every frame of the capture).

    Attributes
    ----------
    camera : Camera
    uv : (3, 2) float64
        Ground truth: distorted projections of the marker centres (px); NaN where not drawable.
    blob_uv, shape, warp_linear, warp_quadratic, radius_px, level_dn
        The drawn blobs, as in :class:`wandcal.renders.render.CameraPlan` (first axis: marker).
    drawn, observed, inside, merged, near_other : (3,) bool
        As in :class:`wandcal.renders.render.CameraPlan`.
    """

    camera: Camera
    uv: np.ndarray
    blob_uv: np.ndarray
    shape: np.ndarray
    warp_linear: np.ndarray
    warp_quadratic: np.ndarray
    radius_px: np.ndarray
    level_dn: np.ndarray
    drawn: np.ndarray
    observed: np.ndarray
    inside: np.ndarray
    merged: np.ndarray
    near_other: np.ndarray


def plan_origin(render_scene, distractors: list[Blobs]) -> tuple:
    """The triangle in every camera of ``render_scene`` (a :class:`wandcal.renders.render.RenderScene`).

    Parameters
    ----------
    render_scene : RenderScene
    distractors : list of Blobs
        Each camera's static distractors and rings (the session's), in rig order.

    Returns
    -------
    tuple of OriginCameraPlan
    """
    markers = triangle_markers_mm(render_scene.origin)[None]
    out = []
    for cam, blobs in zip(render_scene.cameras, distractors):
        mk = marker_images(cam, render_scene, markers)
        drawn = mk["drawable"]
        inside, merged, near_other = separation(mk["blob_uv"], mk["radius_px"], drawn, blobs, Blobs.empty(),
                                                render_scene.imaging.psf_sigma_px, cam.width, cam.height)
        observed = drawn & inside & ~merged & ~near_other
        out.append(OriginCameraPlan(cam, mk["uv"][0], mk["blob_uv"][0], mk["shape"][0], mk["warp_linear"][0],
                                    mk["warp_quadratic"][0], mk["radius_px"][0], mk["level_dn"][0], drawn[0],
                                    observed[0], inside[0], merged[0], near_other[0]))
    return tuple(out)


def draw_triangle(image: np.ndarray, plan: OriginCameraPlan, imaging) -> None:
    """Add the triangle's drawn markers to a float32 expected-signal image in place."""
    distorted = is_warped(plan.camera.intrinsics)
    for m in np.flatnonzero(plan.drawn):
        warp = (plan.warp_linear[m], plan.warp_quadratic[m]) if distorted else None
        add_blob(image, plan.blob_uv[m, 0], plan.blob_uv[m, 1], plan.radius_px[m], plan.level_dn[m],
                 imaging.psf_sigma_px, imaging.supersample, shape=plan.shape[m], warp=warp)


def origin_record(config: OriginConfig, plans: tuple, marker_diameter_mm: float) -> dict:
    """JSON-ready ground truth of the origin capture (``ground_truth/origin.json``).

    ``markers_mm``: ``{"O": [x, y, z], "X": ..., "Y": ...}`` (world, mm); ``world_from_triangle``:
    ``{"R": 3x3, "t_mm": 3}`` (``X_world = R X_triangle + t``); ``cameras``: per camera
    ``observed`` (``{"O": [u, v], ...}``, the exact projections of the markers that are visible,
    whole and separate; the others absent) and ``not_observed`` (``{"X": "outside" | "merged" |
    "near_other_blob" | "not_drawable"}``).
    """
    pts = triangle_markers_mm(config)
    R, t = triangle_pose(config)
    cams = {}
    for p in plans:
        observed, missing = {}, {}
        for m, name in enumerate(ORIGIN_MARKERS):
            if p.observed[m]:
                observed[name] = [float(p.uv[m, 0]), float(p.uv[m, 1])]
            else:
                missing[name] = ("not_drawable" if not p.drawn[m] else "outside" if not p.inside[m]
                                 else "merged" if p.merged[m] else "near_other_blob")
        cams[p.camera.name] = {"observed": observed, "not_observed": missing}
    return {"format": "wandcal-origin/1", "units": "mm", "leg_x_mm": config.leg_x_mm, "leg_y_mm": config.leg_y_mm,
            "marker_diameter_mm": float(marker_diameter_mm), "n_frames": config.n_frames,
            "markers_mm": {name: pts[m].tolist() for m, name in enumerate(ORIGIN_MARKERS)},
            "world_from_triangle": {"R": R.tolist(), "t_mm": t.tolist()}, "cameras": cams}
