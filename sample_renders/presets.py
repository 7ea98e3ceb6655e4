"""Render presets and the scene TOML format.

Presets (:func:`render_scene_by_name`):

- ``ci-small`` — 4 cameras, 640 x 480, f = 540-600 px, no distortion, around a 1 m volume,
  300 frames at 30 Hz, 20 mm markers: seconds to render, for CI;
- ``paper6`` — the six-camera rig of Fu, Quan, Cai Table 1 (:func:`wandcal.renders.scenes.six_paper`),
  1024 x 768, f = 800 px, in the paper's reference (triangle) frame, called ``"origin"`` here;
- ``studio12`` — 12 cameras in a ring around a 4 x 4 m floor, 1280 x 1024, focal lengths
  700-1600 px, principal points up to 30 px off centre, barrel distortion (stronger for the wider
  lenses), 14 mm markers;
- ``stress`` — the ``ci-small`` rig with every fault turned up, a noisier sensor, unsynchronised
  cameras (start offsets up to +-50 frames, clock errors up to 200 ppm, 1 ms jitter) and motion
  blur (8 ms exposure);
- ``ci-small-2m``, ``studio12-2m`` — ``ci-small`` and ``studio12`` (the same cameras, volume,
  distractors, faults and origin) with a 200 mm 2-marker wand (its ends A and C, both of the
  preset's marker size) and unsynchronised cameras (start offsets up to +-20 frames, clock errors
  up to 50 ppm, 0.3 ms jitter);
- ``ci-small-led``, ``studio12-led`` — ``ci-small`` and ``studio12`` (the same cameras, distractors,
  faults and origin) with a single 10 mm LED (marker A only, :meth:`Wand.led`) at the waved
  trajectory's centre, unsynchronised as the 2-marker presets. One point has to fill the volume on
  its own, so it is waved wider and faster (:data:`LED_MOTION`) and, in ``ci-small-led``, in a
  1.6 times larger cube (:data:`CI_SMALL_LED_BOX_SCALE`). Measured over seeds 0-3 (convex hull of
  each camera's ground-truth observations, share of the image): ``ci-small-led`` (300 frames)
  50-58 % per camera, 36 % at the least, where the wand presets' motion and cube gave 16-19 %;
  ``studio12-led`` (600 frames) 12-52 %, 7 % at the least, where it gave 9-32 % (its floor is
  larger than ten seconds of walking covers).
- ``wide`` — 8 fisheye cameras (OpenCV's fisheye model), 1280 x 800, 140-170 deg horizontal
  fields, close around a 3.6 x 3.6 x 2 m volume and turned so that the wand reaches far into each
  image's periphery; 4 ms exposure, 2 % dropped frames, distractors and fused markers (the wand
  pointed at a camera now and then) (:func:`wandcal.renders.preset_wide.wide`).

The origin triangle (:mod:`wandcal.renders.origin`, legs 400 and 300 mm) lies where every camera
of the preset sees it, on the floor of the capture: ``studio12`` and ``wide`` at the world origin
(the floor is z = 0, so the triangle is the world frame); ``ci-small`` and ``stress`` on the floor of the
wand's box (corner at (100, -250, 517) mm, x leg along world +Y), whose real floor (z = 0) is out
of view of two cameras; ``paper6`` on the floor of its box (corner at (-1450, 750, -300) mm, x
leg along world -X), seen whole by cam1-cam4 (the paper's reference frame is not in view).

A preset's rig is fixed (its own constant seed); the render seed only changes the wand's motion,
the faults and the noise.

Scene TOML (:func:`render_scene_from_toml`): either a preset with overrides, or a rig of one's own::

    preset = "ci-small"            # start from a preset; then "cameras" may not be given
    name = "my-rig"                # default: the preset's name, else the file name
    world_frame = "origin"         # or "camera:<name>"; default "origin"
    n_frames = 300
    fps = 60.0
    marker_diameter_mm = 14.0

    [wand]                         # default 70 + 140 mm
    ab_mm = 70.0                   # a 3-marker wand: |AB| and |BC| (mm) ...
    bc_mm = 140.0
    # length_mm = 200.0            # ... or a 2-marker wand: |AC| (mm), markers A and C only
    # end_diameters_mm = [14.0, 24.0]   # 2-marker only: balls of different sizes at A and C
                                        # (default: both marker_diameter_mm)
    # kind = "led"                 # ... or a single LED (marker A only), instead of the keys above
    # diameter_mm = 10.0           # LED only: its glowing ball (default 10 mm, LED_DIAMETER_MM;
                                   # marker_diameter_mm stays the origin triangle's)

    [volume]                       # the box the wand centre stays in, world frame (mm)
    min_mm = [-1000.0, -1000.0, 300.0]
    max_mm = [1000.0, 1000.0, 1800.0]

    [[cameras]]
    name = "cam0"
    width = 1024
    height = 768
    focal_px = 900.0               # or fx_px and fy_px
    cx_px = 520.0                  # default (width - 1) / 2; cy_px likewise
    dist = [-0.1, 0.01, 0.0, 0.0, 0.0]    # OpenCV (k1, k2, p1, p2, k3); default none
    # model = "fisheye"            # OpenCV's fisheye lens: then dist = [k1, k2, k3, k4]
                                   # (default "pinhole", the (k1, k2, p1, p2, k3) above)
    position_mm = [3000.0, 0.0, 2000.0]   # camera centre, world frame
    look_at_mm = [0.0, 0.0, 1000.0]       # a point on the optical axis (image upright for up)
    up = [0.0, 0.0, 1.0]                  # default +Z
    # instead of position/look_at: R = [[...], [...], [...]] and t_mm = [...], X_cam = R X + t

    [imaging]                      # fields of wandcal.renders.frames.ImagingConfig
    [faults]                       # fields of wandcal.renders.faults.FaultConfig
    [motion]                       # fields of wandcal.renders.trajectory.MotionConfig
    [sync]                         # fields of wandcal.renders.timing.SyncConfig
    [origin]                       # fields of wandcal.renders.origin.OriginConfig, e.g.
    leg_x_mm = 400.0
    leg_y_mm = 300.0
    position_mm = [0.0, 0.0, 0.0]  # the corner, world frame (mm); the triangle lies in z = position_mm[2]
    yaw_deg = 0.0                  # x leg direction, from world X about world Z
    n_frames = 10                  # frames of the origin capture (0: none)
    [background]                   # fields of wandcal.renders.background.BackgroundConfig: static
    n_points = 200                 # points around the volume, in the ground truth only (points.csv,
                                   # points_xyz.csv), not drawn; default 0
    [footage]                      # fields of wandcal.renders.footage.FootageConfig, e.g.
    fused_rate_hz = 0.3            # the wand pointed at a camera (fused markers) 0.3 times a second
    interval_jitter = 0.2          # irregular frame intervals, (1 +- 0.2) / fps
    duplicate_rate = 0.01          # frames that repeat the frame before
    bit_depth = 16                 # 16-bit PNG frames

Camera names are folder names (letters, digits, ``_``, ``.``, ``-``), not ``ground_truth`` nor
``origin`` (the session folder's other two sub-folders).

Every key is checked: an unknown key or a bad value raises :class:`ValueError` naming the
source, the key and the value (``scene.toml: cameras[1].focal_px must be a positive number, got -5 (int)``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib

import numpy as np

from wandcal.calib.camera import CAMERA_MODELS, Camera, Intrinsics, Pose, Rig, Wand, image_center_px
from wandcal.calib.checks import check_array, check_int, check_number, check_positive, check_string, describe
from wandcal.calib.rotations import check_matrix
from wandcal.renders.background import BackgroundConfig
from wandcal.renders.faults import FaultConfig
from wandcal.renders.fields import config_from_table
from wandcal.renders.footage import FootageConfig
from wandcal.renders.frames import ImagingConfig
from wandcal.renders.origin import OriginConfig
from wandcal.renders.preset_wide import wide
from wandcal.renders.render import RenderScene
from wandcal.renders.scenes import PAPER_WAND_MM, Scene, fitting_cube_half_mm, look_at_pose, six_paper
from wandcal.renders.timing import SyncConfig
from wandcal.renders.trajectory import MotionConfig

__all__ = ["PRESETS", "render_scene_by_name", "render_scene_from_toml", "render_scene_from_dict",
           "ci_small", "paper6", "studio12", "stress", "ci_small_2m", "studio12_2m", "ci_small_led", "studio12_led",
           "wide", "TWO_MARKER_WAND_MM", "LED_DIAMETER_MM"]

CI_SMALL_SEED = 4101
STUDIO12_SEED = 4112


def _ring_cameras(rng, n_cams: int, size_px: tuple, focal_px, radius_mm: float, heights_mm: tuple,
                  aim_mm, aim_jitter_mm, pp_jitter_px=(0.0, 0.0), dist=None, azimuth_jitter: float = 0.2):
    """Cameras on a ring around the world Z axis, each aimed at ``aim_mm`` plus a random offset.

    The aims differ, so no two optical axes meet exactly (the aimed ring of
    :func:`wandcal.renders.scenes.ring_aimed` is degenerate for Hartley's focal formula).
    """
    w, h = size_px
    azimuth = 2.0 * np.pi * (np.arange(n_cams) + rng.uniform(-azimuth_jitter, azimuth_jitter, n_cams)) / n_cams
    heights = rng.uniform(*heights_mm, n_cams)
    cams = []
    for k in range(n_cams):
        center = np.array([radius_mm * np.cos(azimuth[k]), radius_mm * np.sin(azimuth[k]), heights[k]])
        target = np.asarray(aim_mm, dtype=np.float64) + rng.uniform(-1.0, 1.0, 3) * aim_jitter_mm
        pp = rng.uniform(-1.0, 1.0, 2) * pp_jitter_px
        d = np.zeros(5) if dist is None else dist[k]
        intr = Intrinsics(focal_px[k], focal_px[k], (w - 1) / 2.0 + pp[0], (h - 1) / 2.0 + pp[1], d)
        cams.append(Camera(f"cam{k}", w, h, intr, look_at_pose(center, target)))
    return tuple(cams)


def ci_small() -> RenderScene:
    """4 cameras, 640 x 480, f = 540-600 px, no distortion; 300 frames at 30 Hz, 20 mm markers.

    Cameras 1.9 m from the Z axis, 1.6-2.0 m up, aimed near (0, 0, 1000) mm (+-150 mm). The wand
    centre stays in the largest cube about the aim point that every camera sees whole, so markers
    leave some images near the cube's corners.
    """
    rng = np.random.default_rng(CI_SMALL_SEED)
    aim = np.array([0.0, 0.0, 1000.0])
    cams = _ring_cameras(rng, 4, (640, 480), [540.0, 560.0, 580.0, 600.0], 1900.0, (1600.0, 2000.0), aim, 150.0)
    half = math.floor(fitting_cube_half_mm(cams, aim))
    scene = Scene("ci-small", Rig(cams, "origin"), Wand(*PAPER_WAND_MM), aim - half, aim + half)
    origin = OriginConfig(position_mm=(100.0, -250.0, float(aim[2] - half)), yaw_deg=90.0)
    return RenderScene(scene, marker_diameter_mm=20.0, fps=30.0, n_frames=300, origin=origin)


def paper6() -> RenderScene:
    """The six-camera rig of the paper's Table 1 (f = 800 px, 1024 x 768), 400 frames, 15 mm markers.

    The paper's reference frame (its right-angle triangle) is the world frame, named ``"origin"``.
    """
    sc = six_paper()
    scene = Scene("paper6", Rig(sc.rig.cameras, "origin"), sc.wand, sc.box_min_mm, sc.box_max_mm)
    origin = OriginConfig(position_mm=(-1450.0, 750.0, float(sc.box_min_mm[2])), yaw_deg=180.0)
    return RenderScene(scene, marker_diameter_mm=15.0, fps=60.0, n_frames=400, origin=origin)


def studio12() -> RenderScene:
    """12 cameras in a ring around a 4 x 4 m floor, 1280 x 1024, f = 700-1600 px, distortion.

    Cameras 3.5 m from the floor's centre, 2.2-2.8 m up, aimed at (0, 0, 900) mm +- (500, 500,
    300) mm; focal lengths evenly spread over 700-1600 px in a shuffled order; principal points up
    to (30, 25) px off centre; ``k1`` from -0.23 (700 px) to -0.08 (1600 px), ``k2 = 0.2 |k1|``,
    ``|p1|, |p2| <= 5e-4``. The wand centre stays over the floor (x, y in [-1800, 1800] mm) at
    300-1900 mm; 14 mm markers, 600 frames at 60 Hz (10 s; about 2.5 GB of PNGs).
    """
    rng = np.random.default_rng(STUDIO12_SEED)
    n = 12
    focal = rng.permutation(np.linspace(700.0, 1600.0, n))
    k1 = -0.08 - 0.15 * (1600.0 - focal) / 900.0
    p = rng.uniform(-5e-4, 5e-4, (n, 2))
    dist = np.column_stack([k1, 0.2 * np.abs(k1), p, np.zeros(n)])
    cams = _ring_cameras(rng, n, (1280, 1024), focal, 3500.0, (2200.0, 2800.0), [0.0, 0.0, 900.0],
                         np.array([500.0, 500.0, 300.0]), pp_jitter_px=np.array([30.0, 25.0]), dist=dist,
                         azimuth_jitter=0.15)
    scene = Scene("studio12", Rig(cams, "origin"), Wand(*PAPER_WAND_MM), [-1800.0, -1800.0, 300.0],
                  [1800.0, 1800.0, 1900.0])
    return RenderScene(scene, marker_diameter_mm=14.0, fps=60.0, n_frames=600)


def stress() -> RenderScene:
    """The ``ci-small`` rig with the faults turned up, a noisier sensor, faster waving, unsynchronised
    cameras (offsets up to +-50 frames, clock errors up to 200 ppm, 1 ms jitter) and an 8 ms exposure."""
    base = ci_small()
    scene = dataclasses.replace(base.scene, name="stress")
    faults = FaultConfig(n_distractors=6, spurious_rate=0.3, dropped_rate=0.05, occlusion_rate=0.03,
                         occlusion_mean_frames=6.0)
    imaging = ImagingConfig(marker_dn=150.0, psf_sigma_px=1.0, read_noise_dn=3.0, shot_dn_per_electron=0.2,
                            gain=1.5, background_dn=10.0, vignetting=0.4, exposure_ms=8.0)
    motion = MotionConfig(angular_rms_rad_s=4.0, wave_mm=200.0)
    sync = SyncConfig(max_offset_frames=50, clock_ppm=200.0, jitter_ms=1.0)
    return RenderScene(scene, marker_diameter_mm=base.marker_diameter_mm, fps=base.fps, n_frames=base.n_frames,
                       imaging=imaging, faults=faults, motion=motion, sync=sync, origin=base.origin)


TWO_MARKER_WAND_MM = 200.0
"""Length of the 2-marker presets' wand (mm): close to the 3-marker wand's |AC| (210 mm), not equal,
so that nothing can pass by taking one for the other."""
TWO_MARKER_SYNC = SyncConfig(max_offset_frames=20, clock_ppm=50.0, jitter_ms=0.3)
"""The 2-marker presets' camera clocks: unsynchronised, milder than ``stress``."""


def _two_marker(base: RenderScene, name: str) -> RenderScene:
    """``base`` with a 2-marker wand of :data:`TWO_MARKER_WAND_MM` (both ends ``base``'s marker
    size) and unsynchronised cameras (:data:`TWO_MARKER_SYNC`); cameras, volume, faults (distractors,
    camera rings, spurious blobs, drops, occlusions), imaging, motion and origin as ``base``."""
    scene = dataclasses.replace(base.scene, name=name, wand=Wand.two_marker(TWO_MARKER_WAND_MM))
    return dataclasses.replace(base, scene=scene, sync=TWO_MARKER_SYNC)


def ci_small_2m() -> RenderScene:
    """``ci-small`` with a 200 mm 2-marker wand (20 mm balls) and unsynchronised cameras (offsets up
    to +-20 frames, clock errors up to 50 ppm, 0.3 ms jitter)."""
    return _two_marker(ci_small(), "ci-small-2m")


def studio12_2m() -> RenderScene:
    """``studio12`` with a 200 mm 2-marker wand (14 mm balls) and unsynchronised cameras (offsets up
    to +-20 frames, clock errors up to 50 ppm, 0.3 ms jitter)."""
    return _two_marker(studio12(), "studio12-2m")


LED_DIAMETER_MM = 10.0
"""Diameter of the LED presets' glowing ball (mm): a 5 mm LED behind a small diffuser, as waved for
point calibrations; 2-5 px wide in the presets' images (ci-small: 560 px at ~2 m; studio12: 700-1600
px at 2-5 m: measured 1.9-5.4 and 1.3-6.3 px, 1st-99th percentiles, median 3.1-3.2 px, before the
PSF), a few pixels as in MultiCamSelfCal's LED recordings, and smaller than the wands' 14-20 mm
balls."""
LED_MOTION = MotionConfig(drift_speed_mm_s=1200.0, wave_mm=200.0, spread=1.0)
"""How the LED presets' LED is waved: wider swings (200 mm RMS), pushed nearer the box's walls
(spread 1.0) and carried across it faster (1.2 m/s RMS per axis at most: walking) than a wand
(:class:`MotionConfig`'s defaults), since one point has to fill the volume on its own."""
CI_SMALL_LED_BOX_SCALE = 1.6
"""``ci-small-led``'s box: ``ci-small``'s cube (half 483 mm) grown 1.6 times about its centre (half
772 mm). That cube keeps a 210 mm wand whole in every image and projects onto only 34-39 % of each;
the 1.6 times cube onto 89-100 %, with 98 % of it seen by three cameras or more (86 % by all four)."""


def _single_led(base: RenderScene, name: str, box_scale: float = 1.0) -> RenderScene:
    """``base`` with a single LED (:meth:`Wand.led`, a sphere of :data:`LED_DIAMETER_MM` at the wand
    trajectory's centre) waved as :data:`LED_MOTION` in ``base``'s box grown ``box_scale`` times about
    its centre, and the 2-marker presets' unsynchronised cameras (:data:`TWO_MARKER_SYNC`); cameras,
    faults (distractors, camera rings, spurious blobs, drops, occlusions), imaging and origin as
    ``base``."""
    sc = base.scene
    center, half = sc.box_center_mm, np.floor(0.5 * box_scale * (sc.box_max_mm - sc.box_min_mm))
    scene = dataclasses.replace(sc, name=name, wand=Wand.led(), box_min_mm=center - half, box_max_mm=center + half)
    return dataclasses.replace(base, scene=scene, sync=TWO_MARKER_SYNC, motion=LED_MOTION,
                               led_diameter_mm=LED_DIAMETER_MM)


def ci_small_led() -> RenderScene:
    """``ci-small``'s cameras, faults and origin with a single 10 mm LED in a 1.6 times larger cube
    (:data:`CI_SMALL_LED_BOX_SCALE`) and unsynchronised cameras (as ``ci-small-2m``)."""
    return _single_led(ci_small(), "ci-small-led", CI_SMALL_LED_BOX_SCALE)


def studio12_led() -> RenderScene:
    """``studio12`` (cameras, floor volume, faults) with a single 10 mm LED and unsynchronised cameras
    (as ``studio12-2m``)."""
    return _single_led(studio12(), "studio12-led")


PRESETS = {"ci-small": ci_small, "paper6": paper6, "studio12": studio12, "stress": stress,
           "ci-small-2m": ci_small_2m, "studio12-2m": studio12_2m, "ci-small-led": ci_small_led,
           "studio12-led": studio12_led, "wide": wide}


def render_scene_by_name(name: str) -> RenderScene:
    """The preset ``name`` (one of :data:`PRESETS`).

    Raises
    ------
    ValueError
        If ``name`` is not a preset; the message lists them.
    """
    if not isinstance(name, str) or name not in PRESETS:
        raise ValueError(f"unknown render preset {name!r} (presets: {', '.join(PRESETS)}; or give a scene .toml)")
    return PRESETS[name]()


# ------------------------------------------------------------------------------------------ TOML

_TOP_KEYS = ("preset", "name", "world_frame", "n_frames", "fps", "marker_diameter_mm", "wand", "volume",
             "cameras", "imaging", "faults", "motion", "sync", "origin", "background", "footage")
_WAND_KEYS = ("ab_mm", "bc_mm", "length_mm", "end_diameters_mm", "kind", "diameter_mm")
_CAMERA_KEYS = ("name", "width", "height", "focal_px", "fx_px", "fy_px", "cx_px", "cy_px", "dist", "model",
                "position_mm", "look_at_mm", "up", "R", "t_mm")


RESERVED_FOLDER_NAMES = ("ground_truth", "origin")
"""Sub-folders of a session folder that are not cameras."""
_FOLDER_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


class _Where:
    """Names every problem with the source and the key, in the style of :mod:`wandcal.calib.checks`:
    ``"<source>: <key> must be <what>, got <value> (<type>)"``."""

    def __init__(self, source: str):
        self.source = source

    def name(self, key: str) -> str:
        return f"{self.source}: {key}"

    def error(self, key: str, value, what: str) -> ValueError:
        return ValueError(f"{self.source}: {key} must be {what}, got {describe(value)}")

    def table(self, d: dict, key: str, allowed: tuple, required: tuple = ()) -> dict:
        value = d.get(key, {}) if key else d
        if not isinstance(value, dict):
            raise self.error(key, value, "a table")
        prefix = f"{key}." if key else ""
        for k in value:
            if k not in allowed:
                raise ValueError(f"{self.source}: {prefix}{k}: unknown key (allowed: {', '.join(allowed)})")
        for k in required:
            if k not in value:
                raise ValueError(f"{self.source}: missing key {prefix}{k}")
        return value

    def number(self, value, key: str, positive: bool = False) -> float:
        return check_positive(value, self.name(key)) if positive else check_number(value, self.name(key))

    def integer(self, value, key: str) -> int:
        return check_int(value, self.name(key), ge=1)

    def string(self, value, key: str) -> str:
        return check_string(value, self.name(key))

    def array(self, value, shape: tuple, key: str) -> np.ndarray:
        if not isinstance(value, list):
            raise self.error(key, value, f"an array of numbers of shape ({', '.join(map(str, shape))})")
        return check_array(value, shape, self.name(key))


def _camera_from_table(entry, i: int, w: _Where) -> Camera:
    key = f"cameras[{i}]"
    if not isinstance(entry, dict):
        raise w.error(key, entry, "a table")
    w.table({key: entry}, key, _CAMERA_KEYS, required=("name", "width", "height"))
    name = w.string(entry["name"], f"{key}.name")
    if not _FOLDER_NAME.match(name) or name in RESERVED_FOLDER_NAMES:
        raise w.error(f"{key}.name", name, "a folder name: letters, digits, '_', '.', '-', "
                      "not 'ground_truth' or 'origin'")
    width, height = (w.integer(entry[k], f"{key}.{k}") for k in ("width", "height"))
    if "focal_px" in entry:
        for k in ("fx_px", "fy_px"):
            if k in entry:
                raise ValueError(f"{w.source}: {key} must give either focal_px or fx_px and fy_px, not both")
        fx = fy = w.number(entry["focal_px"], f"{key}.focal_px", positive=True)
    elif "fx_px" in entry and "fy_px" in entry:
        fx = w.number(entry["fx_px"], f"{key}.fx_px", positive=True)
        fy = w.number(entry["fy_px"], f"{key}.fy_px", positive=True)
    else:
        raise ValueError(f"{w.source}: missing key {key}.focal_px (or {key}.fx_px and {key}.fy_px)")
    cx0, cy0 = image_center_px(width, height)
    cx = w.number(entry.get("cx_px", cx0), f"{key}.cx_px")
    cy = w.number(entry.get("cy_px", cy0), f"{key}.cy_px")
    model = entry.get("model", "pinhole")
    if not isinstance(model, str) or model not in CAMERA_MODELS:
        raise w.error(f"{key}.model", model, f"one of {', '.join(map(repr, CAMERA_MODELS))}")
    n_dist = CAMERA_MODELS[model]
    dist = w.array(entry["dist"], (n_dist,), f"{key}.dist") if "dist" in entry else np.zeros(n_dist)
    intr = Intrinsics(fx, fy, cx, cy, dist, model)
    by_look = "position_mm" in entry or "look_at_mm" in entry
    by_rt = "R" in entry or "t_mm" in entry
    if by_look and by_rt:
        raise ValueError(f"{w.source}: {key} must give either position_mm/look_at_mm or R/t_mm, not both")
    if by_rt:
        if "R" not in entry or "t_mm" not in entry:
            raise ValueError(f"{w.source}: missing key {key}.{'t_mm' if 'R' in entry else 'R'}")
        R = check_matrix(w.array(entry["R"], (3, 3), f"{key}.R"), w.name(f"{key}.R"))
        pose = Pose(R, w.array(entry["t_mm"], (3,), f"{key}.t_mm"))
    else:
        for k in ("position_mm", "look_at_mm"):
            if k not in entry:
                raise ValueError(f"{w.source}: missing key {key}.{k} (or give {key}.R and {key}.t_mm)")
        c = w.array(entry["position_mm"], (3,), f"{key}.position_mm")
        target = w.array(entry["look_at_mm"], (3,), f"{key}.look_at_mm")
        up = w.array(entry["up"], (3,), f"{key}.up") if "up" in entry else np.array([0.0, 0.0, 1.0])
        if np.array_equal(c, target):
            raise w.error(f"{key}.look_at_mm", entry["look_at_mm"], f"different from {key}.position_mm")
        with np.errstate(over="ignore", invalid="ignore"):  # coordinates near 1e308: refused below, silently
            view = (target - c) / np.linalg.norm(target - c)
            if np.linalg.norm(np.cross(view, up)) < 1e-9:  # as look_at_pose
                raise w.error(f"{key}.up", up.tolist(), f"a direction not parallel to {key}.look_at_mm - "
                              f"{key}.position_mm")
            try:
                pose = look_at_pose(c, target, up)
            except ValueError as e:  # e.g. a difference of coordinates that overflows
                raise ValueError(f"{w.source}: {key}: position_mm, look_at_mm and up give no camera pose ({e})") \
                    from None
    return Camera(name, width, height, intr, pose)


def _led_from_table(wt: dict, w: _Where) -> tuple:
    """``[wand]`` with ``kind = "led"`` and optional ``diameter_mm``: ``(Wand.led(), None, diameter)``."""
    if wt["kind"] != "led":
        raise w.error("wand.kind", wt["kind"], '"led" (a single LED; a wand is given by ab_mm and bc_mm or length_mm)')
    other = [k for k in ("ab_mm", "bc_mm", "length_mm", "end_diameters_mm") if k in wt]
    if other:
        raise ValueError(f"{w.source}: wand must give either kind = \"led\" (a single LED) or the wand's "
                         f"{', '.join(other)}, not both")
    diameter = w.number(wt["diameter_mm"], "wand.diameter_mm", True) if "diameter_mm" in wt else LED_DIAMETER_MM
    return Wand.led(), None, diameter


def _wand_from_table(top: dict, w: _Where) -> tuple:
    """``[wand]``: ``ab_mm`` and ``bc_mm`` (3-marker), ``length_mm`` with optional
    ``end_diameters_mm = [dA, dC]`` (2-marker) or ``kind = "led"`` with optional ``diameter_mm``
    (a single LED); returns ``(Wand, end diameters or None, LED diameter or None)``."""
    wt = w.table(top, "wand", _WAND_KEYS)
    if "kind" in wt:
        return _led_from_table(wt, w)
    if "diameter_mm" in wt:
        raise ValueError(f'{w.source}: wand.diameter_mm is for a single LED (wand.kind = "led"); a wand\'s balls '
                         f"are marker_diameter_mm (or wand.end_diameters_mm)")
    three = [k for k in ("ab_mm", "bc_mm") if k in wt]
    if three and "length_mm" in wt:
        raise ValueError(f"{w.source}: wand must give either ab_mm and bc_mm (a 3-marker wand) or length_mm "
                         f"(a 2-marker wand), not both")
    if "length_mm" in wt:
        wand = Wand.two_marker(w.number(wt["length_mm"], "wand.length_mm", True))
        if "end_diameters_mm" not in wt:
            return wand, None, None
        d = wt["end_diameters_mm"]
        if not (isinstance(d, list) and len(d) == 2):
            raise w.error("wand.end_diameters_mm", d, "two positive numbers [A, C] (mm)")
        return wand, tuple(w.number(x, f"wand.end_diameters_mm[{i}]", True) for i, x in enumerate(d)), None
    if not three:
        raise ValueError(f"{w.source}: missing key wand.length_mm (a 2-marker wand) or wand.ab_mm and wand.bc_mm "
                         f'(a 3-marker wand) or wand.kind = "led" (a single LED)')
    if "end_diameters_mm" in wt:
        raise ValueError(f"{w.source}: wand.end_diameters_mm is for a 2-marker wand (wand.length_mm), not with "
                         f"wand.ab_mm and wand.bc_mm")
    for k in ("ab_mm", "bc_mm"):
        if k not in wt:
            raise ValueError(f"{w.source}: missing key wand.{k}")
    return Wand(w.number(wt["ab_mm"], "wand.ab_mm", True), w.number(wt["bc_mm"], "wand.bc_mm", True)), None, None


def render_scene_from_dict(d: dict, source: str = "scene") -> RenderScene:
    """Build a :class:`RenderScene` from a parsed scene TOML (see the module docstring).

    Parameters
    ----------
    d : dict
        The parsed document.
    source : str
        Name used in messages (the file path).

    Raises
    ------
    ValueError
        ``"<source>: <key> must be <what>, got <value> (<type>)"`` for a bad value,
        ``"<source>: <key>: unknown key (allowed: ...)"`` or ``"<source>: missing key <key>"``.
    """
    w = _Where(source)
    top = w.table(d, "", _TOP_KEYS)
    if "preset" in top:
        preset = top["preset"]
        if preset not in PRESETS:
            raise w.error("preset", preset, f"one of {', '.join(PRESETS)}")
        if "cameras" in top:
            raise ValueError(f"{source}: cameras cannot be combined with preset (give one or the other)")
        base = PRESETS[preset]()
        cameras, world_frame = base.scene.rig.cameras, base.scene.rig.world_frame
        wand, box = base.scene.wand, (base.scene.box_min_mm, base.scene.box_max_mm)
        name, end_diameters, led_diameter = base.name, base.end_diameters_mm, base.led_diameter_mm
    else:
        base = None
        if "cameras" not in top:
            raise ValueError(f"{source}: missing key cameras (or give a preset: {', '.join(PRESETS)})")
        entries = top["cameras"]
        if not isinstance(entries, list) or not entries:
            raise w.error("cameras", entries, "a non-empty array of tables ([[cameras]])")
        cameras = tuple(_camera_from_table(e, i, w) for i, e in enumerate(entries))
        names = [c.name for c in cameras]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise w.error(f"cameras[{i}].name", n, f"unique (cameras[{names.index(n)}] has it too)")
        world_frame, wand, box, name = "origin", Wand(*PAPER_WAND_MM), None, None
        end_diameters = led_diameter = None
    if "name" in top:
        name = w.string(top["name"], "name")
    if name is None:
        name = source.rsplit("/", 1)[-1].removesuffix(".toml") or "scene"
    if "world_frame" in top:
        world_frame = top["world_frame"]
        names = [c.name for c in cameras]
        if world_frame != "origin" and not (isinstance(world_frame, str) and world_frame.startswith("camera:")
                                            and world_frame[len("camera:"):] in names):
            raise w.error("world_frame", world_frame, f'"origin" or "camera:<name>" with a camera of '
                          f"the rig ({', '.join(names)})")
    if "wand" in top:
        wand, end_diameters, led_diameter = _wand_from_table(top, w)
    if "volume" in top or box is None:
        vt = w.table(top, "volume", ("min_mm", "max_mm"), required=("min_mm", "max_mm"))
        lo, hi = w.array(vt["min_mm"], (3,), "volume.min_mm"), w.array(vt["max_mm"], (3,), "volume.max_mm")
        if np.any(hi <= lo):
            raise w.error("volume.max_mm", vt["max_mm"], f"above volume.min_mm = {vt['min_mm']!r} on every axis")
        box = (lo, hi)
    scene = Scene(name, Rig(cameras, world_frame), wand, *box)
    kwargs = {"end_diameters_mm": end_diameters, "led_diameter_mm": led_diameter}
    for key in ("n_frames", "fps", "marker_diameter_mm"):
        if key in top:
            v = top[key]
            kwargs[key] = w.integer(v, key) if key == "n_frames" else w.number(v, key, positive=True)
    for key, cls in (("imaging", ImagingConfig), ("faults", FaultConfig), ("motion", MotionConfig),
                     ("sync", SyncConfig), ("origin", OriginConfig), ("background", BackgroundConfig),
                     ("footage", FootageConfig)):
        prev = getattr(base, key) if base is not None else None
        kwargs[key] = config_from_table(cls, top[key], f"{source}: {key}", base=prev) if key in top else \
            (prev if prev is not None else cls())
    if base is not None:
        kwargs = {"marker_diameter_mm": base.marker_diameter_mm, "fps": base.fps, "n_frames": base.n_frames,
                  **kwargs}
    return RenderScene(scene, **kwargs)


def render_scene_from_toml(text: str, source: str = "scene.toml") -> RenderScene:
    """Parse a scene TOML document (see the module docstring).

    Raises
    ------
    ValueError
        Invalid TOML (with line and column), or a bad key or value, naming ``source`` and the key.
    """
    try:
        d = tomllib.loads(text)
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ValueError(f"{source}: invalid TOML: {' '.join(str(e).split())}") from None
    return render_scene_from_dict(d, source)

