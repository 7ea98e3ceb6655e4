"""The ``wide`` render preset: eight fisheye cameras close around a room-sized volume.

A rig of the kind OpenCV's fisheye (Kannala-Brandt) model is for: lenses past the ~120 deg a
polynomial in r can follow (IR mocap cameras, the Raspberry Pi NoIR wide lenses of the MoCapRasp
rig, GoPro-class cameras), with the footage's faults of a real capture. See :func:`wide`.
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.camera import Camera, Intrinsics, Rig, Wand
from wandcal.calib.projection import distort_normalized
from wandcal.renders.faults import FaultConfig
from wandcal.renders.footage import FootageConfig
from wandcal.renders.frames import ImagingConfig
from wandcal.renders.render import RenderScene
from wandcal.renders.scenes import PAPER_WAND_MM, Scene, look_at_pose
from wandcal.renders.trajectory import MotionConfig

__all__ = ["wide", "WIDE_SEED", "WIDE_HFOV_DEG"]

WIDE_SEED = 4116
"""The ``wide`` rig's own seed (the render seed changes only the motion, the faults and the noise)."""
WIDE_HFOV_DEG = (140.0, 170.0)
"""Range of the cameras' horizontal fields (deg), spread evenly over the eight in a shuffled order."""
WIDE_SIZE_PX = (1280, 800)
WIDE_RING_MM = 2300.0
"""Distance of the cameras from the room's vertical axis (mm): 0.5 m outside the volume's sides."""
WIDE_YAW_DEG = 40.0
"""Each camera looks this far to the left or right (alternately) of the room's axis."""
WIDE_BOX_MM = ((-1800.0, -1800.0, 200.0), (1800.0, 1800.0, 2200.0))
WIDE_MOTION = MotionConfig(drift_speed_mm_s=1200.0, wave_mm=200.0, spread=1.0)
"""Waved as the LED presets' light (wide swings, near the walls, walking pace): in ten seconds
the wand reaches the parts of the volume that lie far off each camera's axis."""


def _fisheye_focal_px(hfov_deg: float, dist: np.ndarray, half_width_px: float) -> float:
    """The focal length (px) that puts a ray ``hfov / 2`` off axis at the image's side edge:
    ``f theta_d(hfov / 2) = half_width_px``."""
    theta_d = distort_normalized(np.array([np.tan(np.radians(0.5 * hfov_deg)), 0.0]), dist, "fisheye")[0]
    return float(half_width_px / theta_d)


def wide() -> RenderScene:
    """8 fisheye cameras, 1280 x 800, 140-170 deg horizontal fields, around a 3.6 x 3.6 x 2 m volume.

    Lenses (OpenCV fisheye, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4
    theta^8)``): ``k1`` uniform in [0.02, 0.08], ``k2`` in [-0.01, 0.01], ``k3`` in [-0.002, 0.002],
    ``k4`` in [-0.0005, 0.0005] (the sizes OpenCV's fisheye calibration reports for such lenses:
    a few per cent of a change of ``theta_d`` at 80 deg, not an equidistant lens exactly);
    horizontal fields evenly spread over 140-170 deg, and each focal length follows from its field
    and lens (``f theta_d(hfov / 2) = 640 px``): 385-511 px; principal
    points up to (8, 6) px off centre. The image corners (and, for the widest lenses, the sides'
    middles) lie at or past 90 deg off axis: as on a real fisheye, part of the frame sees nothing
    the model can map, and the renderer draws up to 88 deg (:data:`wandcal.renders.optics.FISHEYE_FIELD_DEG`).

    Cameras on a ring 2.3 m from the room's axis (0.5 m outside the volume's sides), 1.9-2.5 m up,
    each turned 40 deg to the left or right of the axis (alternately) and down to 0.9 m: the volume
    fills one side of each image out to its edge, and a wand near a camera is seen large and far
    off axis. The wand (70 + 140 mm, 24 mm markers: median blob radius 2.0-3.3 px per camera) is waved as :data:`WIDE_MOTION` in x, y in [-1.8, 1.8] m, z in [0.2, 2.2] m.
    Measured (seed 0, 600 frames, ground-truth observations, angle off axis of each observed
    marker): median 29-54 deg, 90th percentile 55-79 deg, largest 61-86 deg per camera; convex
    hull 13-42 % of each image; 543 of 600 frames seen whole by two cameras or more.

    Footage: 60 Hz, 600 frames (10 s), 4 ms exposure (motion blur), 2 % dropped frames, 3 static
    distractors per camera and the other cameras' rings, and the wand pointed at a camera 0.3
    times a second for 0.5 s (:mod:`wandcal.renders.footage`: 3 pointings in 10 s). Fused markers
    come from the pointings and from the wand's small, oblique images far off axis: seed 0 has
    24-88 camera frames with fused markers per camera (``fused.csv``).
    """
    rng = np.random.default_rng(WIDE_SEED)
    n = 8
    w, h = WIDE_SIZE_PX
    hfov = rng.permutation(np.linspace(*WIDE_HFOV_DEG, n))
    k = np.column_stack([rng.uniform(0.02, 0.08, n), rng.uniform(-0.01, 0.01, n), rng.uniform(-2e-3, 2e-3, n),
                         rng.uniform(-5e-4, 5e-4, n)])
    azimuth = 2.0 * np.pi * (np.arange(n) + rng.uniform(-0.15, 0.15, n)) / n
    heights = rng.uniform(1900.0, 2500.0, n)
    cams = []
    for i in range(n):
        f = _fisheye_focal_px(hfov[i], k[i], 0.5 * w)
        pp = rng.uniform(-1.0, 1.0, 2) * [8.0, 6.0]
        intr = Intrinsics(f, f, (w - 1) / 2.0 + pp[0], (h - 1) / 2.0 + pp[1], k[i], "fisheye")
        center = np.array([WIDE_RING_MM * np.cos(azimuth[i]), WIDE_RING_MM * np.sin(azimuth[i]), heights[i]])
        yaw = np.radians(WIDE_YAW_DEG) * (1.0 if i % 2 else -1.0)
        inward = -center[:2] / np.linalg.norm(center[:2])
        turned = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]) @ inward
        target = np.append(center[:2] + WIDE_RING_MM * turned, 900.0)
        cams.append(Camera(f"cam{i}", w, h, intr, look_at_pose(center, target)))
    scene = Scene("wide", Rig(tuple(cams), "origin"), Wand(*PAPER_WAND_MM), *WIDE_BOX_MM)
    return RenderScene(scene, marker_diameter_mm=24.0, fps=60.0, n_frames=600,
                       imaging=ImagingConfig(exposure_ms=4.0),
                       faults=FaultConfig(n_distractors=3, dropped_rate=0.02),
                       motion=WIDE_MOTION, footage=FootageConfig(fused_rate_hz=0.3, fused_s=0.5))
