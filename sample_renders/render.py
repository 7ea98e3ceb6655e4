"""Procedural IR wand sessions: a scene, a waved wand, frames per camera, and their ground truth.

:func:`plan_session` draws everything random up front from the generator it is given — the wand
trajectory, every fault, and one key for the sensor noise — and computes the ground truth;
:func:`render_frame` then synthesises any camera frame from the plan alone (its noise comes from
``default_rng([noise_key, camera, frame])``), so frames can be rendered in any order, or in
parallel, with identical bytes. No file I/O here: :mod:`wandcal.render_cmd` writes the folder.

Ground truth (DESIGN.md): a marker is *observed* in a camera frame when the frame is not dropped,
the marker is not occluded, it lies in front of the camera and within the lens's valid field,
its whole blob (largest semi-axis + 3 PSF sigma, :func:`wandcal.renders.frames.blob_extent_px`) is
inside the image, and that extent keeps ``SEPARATION_GUARD_PX`` from the extent of every other
blob drawn in the frame (markers, distractors, spurious blobs). Its ground-truth pixel is the
distorted projection of the sphere's centre (:func:`wandcal.calib.projection.project_points`).

A 2-marker wand (:meth:`wandcal.calib.camera.Wand.two_marker`) has its ends A and C only, each
drawn at its own diameter (``RenderScene.end_diameters_mm``, default both ``marker_diameter_mm``);
B keeps its slot in every (n_frames, 3, ...) array of the plan, NaN or False, never drawn nor
observed. A single LED (:meth:`wandcal.calib.camera.Wand.led`) is marker A alone, at the
trajectory's centre, drawn as a glowing sphere of ``RenderScene.led_diameter_mm``; B and C are
empty slots likewise. Background points (:mod:`wandcal.renders.background`) are in the ground truth only.

A marker is drawn as the sphere's image (:mod:`wandcal.renders.optics`): an ellipse elongated
away from the principal point whose centre lies outside the ground-truth pixel by about
``f tan(a) sec^2(a) (D / 2 d)^2`` px (``a`` the angle off axis, ``d`` the distance, ``D`` the
diameter), mapped through the lens distortion to second order, whose curvature moves the
centroid again (inwards for barrel distortion). Both are real, systematic biases of marker
centroids, each 0.01-0.04 px for 14-20 mm markers at 1-2 m and 30 deg off axis.
``ImagingConfig.exact_sphere_images = False`` centres the ellipse on the ground truth and maps it
linearly instead, so that centroids are unbiased by construction.

Time (:mod:`wandcal.renders.timing`): camera ``k``'s frame ``j`` is exposed at its own
``time_s`` on the session clock (``j / fps`` for synchronised cameras; start offsets, clock-rate
errors and jitter otherwise), and the wand there is the continuous trajectory evaluated at that
time (:meth:`wandcal.renders.trajectory.WandTrajectory.markers_at`). The ground truth of a frame is
the projection at that time: with motion blur, the middle of the exposure.

Motion blur (``ImagingConfig.exposure_ms > 0``): a marker is the sum of ``S`` sub-exposures at
the middles of ``S`` equal slices of the exposure, each of ``1 / S`` of its light, ``S`` chosen per
camera frame so that no marker moves more than ``blur_step_px`` between two (at most
``MAX_SUB_EXPOSURES``). For motion that is linear in the image the centroid of the streak is the
mid-exposure projection (the sub-times are symmetric about it); a marker is drawn only when it is
drawable at every sub-exposure, and the extent used by the visibility rule covers the whole streak.

The origin capture (:mod:`wandcal.renders.origin`) is planned with the session: the triangle in
every camera, over the session's static distractors; :func:`render_origin_frame` draws it with
noise from ``default_rng([noise_key, camera, frame, ORIGIN_NOISE_STREAM])``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Camera
from wandcal.calib.checks import check_array, check_instance, check_int, check_positive, describe
from wandcal.calib.observations import WandObservations
from wandcal.calib.projection import project_points
from wandcal.renders.background import BackgroundConfig, BackgroundTruth, plan_background
from wandcal.renders.faults import Blobs, FaultConfig, dropped_frames, occlusions, random_distractors, spurious_blobs
from wandcal.renders.fields import convert_fields
from wandcal.renders.footage import (FootageConfig, duplicated_frames, fused_markers, irregular_clocks, plan_pointing,
                                     repeat_sources)
from wandcal.renders.frames import ImagingConfig, add_blob, add_streak, expose, vignetting_at, vignetting_map
from wandcal.renders.marker_images import (MAX_BLOB_RADIUS_PX, SEPARATION_GUARD_PX, camera_rings, marker_images,
                                          reference_distance_mm, separation)
from wandcal.renders.optics import is_warped
from wandcal.renders.origin import OriginConfig, draw_triangle, plan_origin
from wandcal.renders.scenes import Scene
from wandcal.renders.timing import CameraClock, SyncConfig, draw_clocks
from wandcal.renders.trajectory import MotionConfig, WandTrajectory, wave_trajectory, with_pointing
from wandcal.renders.truth import faults_record

__all__ = ["RenderScene", "CameraPlan", "BlurSamples", "SessionPlan", "plan_session", "static_layer", "render_frame",
           "render_origin_frame", "iter_frames", "iter_origin_frames", "faults_record", "reference_distance_mm",
           "SEPARATION_GUARD_PX", "MAX_BLOB_RADIUS_PX", "MAX_SUB_EXPOSURES", "ORIGIN_NOISE_STREAM"]

MAX_SUB_EXPOSURES = 64
"""Most sub-exposures of one motion-blurred camera frame."""
ORIGIN_NOISE_STREAM = 1
"""Last entry of the origin capture's noise seeds, which keeps them apart from the session's."""



@dataclass(frozen=True, eq=False)
class RenderScene:
    """What to render: a ground-truth scene and how its session is captured.

    Attributes
    ----------
    scene : Scene
        Rig (world frame ``"origin"`` or ``"camera:<name>"``), wand and the box the wand centre
        stays in.
    marker_diameter_mm : float
        Diameter of the marker spheres (mm): the wand's and the origin triangle's.
    fps : float
        Frame rate of every camera (Hz).
    n_frames : int
        Default number of frames.
    imaging, faults, motion
        Sensor/optics, realism knobs, wand motion.
    sync : SyncConfig
        Camera clocks (default: synchronised).
    origin : OriginConfig
        The origin triangle and its capture.
    end_diameters_mm : (2,) tuple of float or None
        A 2-marker wand only: the diameters of its ends A and C (mm), two balls of different
        sizes; None (default): both ``marker_diameter_mm``.
    background : BackgroundConfig
        Static background points (ground truth only, not drawn; default none).
    led_diameter_mm : float or None
        A single LED only (:meth:`wandcal.calib.camera.Wand.led`): the diameter of its glowing
        ball (mm), drawn as a marker sphere; None (default): ``marker_diameter_mm``. The origin
        triangle keeps ``marker_diameter_mm``.
    footage : FootageConfig
        Fused markers, irregular frame timing, duplicated and 16-bit frames
        (:mod:`wandcal.renders.footage`; default none).
    """

    scene: Scene
    marker_diameter_mm: float = 14.0
    fps: float = 60.0
    n_frames: int = 300
    imaging: ImagingConfig = ImagingConfig()
    faults: FaultConfig = FaultConfig()
    motion: MotionConfig = MotionConfig()
    sync: SyncConfig = SyncConfig()
    origin: OriginConfig = OriginConfig()
    end_diameters_mm: tuple | None = None
    background: BackgroundConfig = BackgroundConfig()
    led_diameter_mm: float | None = None
    footage: FootageConfig = FootageConfig()

    def __post_init__(self):
        check_instance(self.scene, Scene, "scene")
        convert_fields(self, {"marker_diameter_mm": "positive", "fps": "positive", "n_frames": "positive_count"})
        for name, cls in (("imaging", ImagingConfig), ("faults", FaultConfig), ("motion", MotionConfig),
                          ("sync", SyncConfig), ("origin", OriginConfig), ("background", BackgroundConfig),
                          ("footage", FootageConfig)):
            check_instance(getattr(self, name), cls, name)
        if self.end_diameters_mm is not None:
            if self.scene.wand.n_markers != 2:
                raise ValueError(f"end_diameters_mm is for a 2-marker wand, got {describe(self.end_diameters_mm)} "
                                 f"with {self.scene.wand!r}")
            d = check_array(self.end_diameters_mm, (2,), "end_diameters_mm")
            if np.any(d <= 0):
                raise ValueError(f"end_diameters_mm must be two positive numbers, got {d.tolist()}")
            object.__setattr__(self, "end_diameters_mm", tuple(float(x) for x in d))
        if self.led_diameter_mm is not None:
            if not self.scene.wand.is_led:
                raise ValueError(f"led_diameter_mm is for a single LED, got {describe(self.led_diameter_mm)} "
                                 f"with {self.scene.wand!r}")
            object.__setattr__(self, "led_diameter_mm", check_positive(self.led_diameter_mm, "led_diameter_mm"))

    @property
    def name(self) -> str:
        return self.scene.name

    @property
    def cameras(self) -> tuple:
        return self.scene.rig.cameras

    @property
    def wand_diameters_mm(self) -> np.ndarray:
        """(n_markers,) diameters (mm) of the wand's markers, in :attr:`Wand.marker_names` order."""
        if self.end_diameters_mm is not None:
            return np.array(self.end_diameters_mm)
        if self.led_diameter_mm is not None:
            return np.array([self.led_diameter_mm])
        return np.full(self.scene.wand.n_markers, self.marker_diameter_mm)

    def noise_free(self) -> "RenderScene":
        """The same scene with no read or shot noise (frames are then exact up to 8-bit rounding)."""
        return dataclasses.replace(self, imaging=dataclasses.replace(self.imaging, read_noise_dn=0.0,
                                                                      shot_dn_per_electron=0.0))

    def without_faults(self) -> "RenderScene":
        """The same scene with no distractors, rings, spurious blobs, dropped frames or occlusions, and
        synchronised cameras."""
        return dataclasses.replace(self, faults=FaultConfig(n_distractors=0, camera_rings=False, spurious_rate=0.0,
                                                            dropped_rate=0.0, occlusion_rate=0.0), sync=SyncConfig())


@dataclass(frozen=True, eq=False)
class CameraPlan:
    """Everything drawn in one camera, for every frame.

    Attributes
    ----------
    camera : Camera
    uv : (n_frames, 3, 2) float64
        Distorted projections of the centres of A, B, C (px): the ground truth; NaN where not
        drawable (behind the camera or outside the lens's valid field), and at B throughout for a
        2-marker wand, at B and C for a single LED (its fields below are NaN or False there too).
    blob_uv : (n_frames, 3, 2) float64
        Reference points of the drawn blobs (px): the lens image of the sphere's perspective
        ellipse centre, outside ``uv`` by the perspective offset (:mod:`wandcal.renders.optics`);
        ``uv`` itself when ``imaging.exact_sphere_images`` is off.
    shape, warp_linear, warp_quadratic : (n_frames, 3, 2, 2), (.., 2, 2), (.., 2, 2, 2) float64
        The blobs' ellipses and local lens maps (:class:`wandcal.renders.optics.SphereImages`).
    radius_px : (n_frames, 3) float64
        Largest semi-axis of each blob at mid-exposure, 2 % added for the lens's curvature (px).
    extent_px : (n_frames, 3) float64
        Radius about ``blob_uv`` (px) that holds the whole drawn shape before the PSF: ``radius_px``,
        or with motion blur the reach of the streak.
    level_dn : (n_frames, 3) float64
        Blob brightness (DN, vignetting included); NaN where not drawable.
    drawn : (n_frames, 3) bool
        Drawable and not occluded.
    observed : (n_frames, 3) bool
        The ground truth's visibility (see the module docstring).
    inside : (n_frames, 3) bool
        The marker's whole blob lies inside the image.
    merged : (n_frames, 3) bool
        Drawn and too close to another drawn marker of the wand.
    near_other : (n_frames, 3) bool
        Drawn and too close to a distractor or spurious blob.
    dropped : (n_frames,) bool
    occluded : (n_frames, 3) bool
    occlusion_events : list of (marker_index, first_frame, last_frame)
    distractors : Blobs
        Static blobs (in every frame), brightness before vignetting.
    spurious : Blobs
        Single-frame blobs.
    clock : CameraClock
        The frames' times (:mod:`wandcal.renders.timing`).
    blur : BlurSamples or None
        The sub-exposures when the scene has motion blur.
    fused : (n_frames, 3) bool
        Drawn markers whose shapes touch another drawn marker's: one blob (a subset of ``merged``;
        :func:`wandcal.renders.footage.fused_markers`).
    duplicate_of : (n_frames,) int64
        The frame each frame repeats byte for byte, -1 for none (:mod:`wandcal.renders.footage`).
    """

    camera: Camera
    uv: np.ndarray
    blob_uv: np.ndarray
    shape: np.ndarray
    warp_linear: np.ndarray
    warp_quadratic: np.ndarray
    radius_px: np.ndarray
    extent_px: np.ndarray
    level_dn: np.ndarray
    drawn: np.ndarray
    observed: np.ndarray
    inside: np.ndarray
    merged: np.ndarray
    near_other: np.ndarray
    dropped: np.ndarray
    occluded: np.ndarray
    occlusion_events: list
    distractors: Blobs
    spurious: Blobs
    clock: CameraClock
    blur: "BlurSamples | None" = None
    fused: np.ndarray | None = None
    duplicate_of: np.ndarray | None = None

    @property
    def time_s(self) -> np.ndarray:
        """(n_frames,) mid-exposure times on the session clock (s)."""
        return self.clock.time_s


@dataclass(frozen=True, eq=False)
class BlurSamples:
    """The sub-exposures of every frame of one camera, frame after frame.

    Frame ``f``'s sub-exposures are rows ``start[f]:start[f + 1]``; their fields are those of
    :class:`CameraPlan` (marker on the second axis), ``level_dn`` already divided by their number.

    Attributes
    ----------
    start : (n_frames + 1,) int64
    time_s : (N,) float64
        Sub-exposure times (s, session clock).
    blob_uv, shape, warp_linear, warp_quadratic, radius_px, level_dn
        (N, 3, ...) as in :class:`CameraPlan`.
    """

    start: np.ndarray
    time_s: np.ndarray
    blob_uv: np.ndarray
    shape: np.ndarray
    warp_linear: np.ndarray
    warp_quadratic: np.ndarray
    radius_px: np.ndarray
    level_dn: np.ndarray


@dataclass(frozen=True, eq=False)
class SessionPlan:
    """A session fully determined: trajectory, per-camera plans, ground truth, noise key, the
    origin capture (:class:`wandcal.renders.origin.OriginCameraPlan` per camera) and the background
    points (:class:`wandcal.renders.background.BackgroundTruth`; None when the scene has none)."""

    render_scene: RenderScene
    trajectory: WandTrajectory
    cameras: tuple
    noise_key: int
    origin: tuple = ()
    background: BackgroundTruth | None = None

    @property
    def synchronised(self) -> bool:
        """True when every camera's frame ``j`` is at ``j / fps`` on the session clock (irregular
        frame timing and duplicated frames, :mod:`wandcal.renders.footage`, break that too)."""
        fo = self.render_scene.footage
        return self.render_scene.sync.synchronised and fo.interval_jitter == 0 and fo.duplicate_rate == 0

    @property
    def n_frames(self) -> int:
        return self.trajectory.n_frames

    @property
    def camera_names(self) -> tuple:
        return tuple(p.camera.name for p in self.cameras)

    def observations(self) -> WandObservations:
        """Ground-truth observations ``(n_cams, n_frames, 3, 2)``, NaN where not observed."""
        uv = np.stack([np.where(p.observed[..., None], p.uv, np.nan) for p in self.cameras])
        return WandObservations(self.camera_names, np.arange(self.n_frames), uv)

    def frame_times(self) -> np.ndarray:
        """(n_cams, n_frames) mid-exposure time of every camera frame on the session clock (s)."""
        return np.stack([p.clock.time_s for p in self.cameras])


def _draw_faults(k: int, rs: RenderScene, n: int, rng: np.random.Generator) -> dict:
    """Camera ``k``'s distractors, spurious blobs, dropped frames and occlusions (in this order from ``rng``)."""
    cam, fc = rs.cameras[k], rs.faults
    distractors = random_distractors(fc, cam.width, cam.height, rng).concat(camera_rings(k, rs.cameras, fc))
    spurious = spurious_blobs(fc, n, cam.width, cam.height, rng)
    dropped = dropped_frames(fc, n, rng)
    occluded, events = occlusions(fc, n, rng)
    return {"distractors": distractors, "spurious": spurious, "dropped": dropped, "occluded": occluded,
            "events": events}


def _markers_at(traj: WandTrajectory, times_s: np.ndarray) -> np.ndarray:
    """The wand at ``times_s``: the trajectory's own samples when the times are its frame times."""
    if times_s.shape == traj.times_s.shape and np.array_equal(times_s, traj.times_s):
        return traj.markers_mm
    return traj.markers_at(times_s)


def _wand_images(cam: Camera, rs: RenderScene, markers_mm: np.ndarray) -> dict:
    """:func:`marker_images` of the wand's (n, 3, 3) A, B, C, each marker at its own diameter; on a
    2-marker wand B is left out (NaN, never drawable), on a single LED B and C."""
    wand = rs.scene.wand
    if wand.n_markers == 3:
        return marker_images(cam, rs, markers_mm)
    index = list(wand.marker_index)
    images = marker_images(cam, rs, markers_mm[:, index], rs.wand_diameters_mm)
    out = {}
    for key, value in images.items():
        full = np.full(value.shape[:1] + (3,) + value.shape[2:], False if value.dtype == bool else np.nan, value.dtype)
        full[:, index] = value
        out[key] = full
    return out


def _blur_samples(cam: Camera, rs: RenderScene, traj: WandTrajectory, times: np.ndarray, mid: dict):
    """Sub-exposures of every frame, and the (n, 3) drawable mask and extent of the streaks."""
    im = rs.imaging
    half = 0.5e-3 * im.exposure_ms
    n = times.shape[0]
    length = np.zeros((n, 3))
    for sign in (-1.0, 1.0):
        uv, _ = project_points(traj.markers_at(times + sign * half), cam.intrinsics, cam.pose)
        length += np.linalg.norm(uv - mid["uv"], axis=-1)
    length = np.nan_to_num(length, nan=0.0, posinf=0.0).max(axis=1)
    count = np.clip(np.ceil(length / im.blur_step_px), 1, MAX_SUB_EXPOSURES).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)])
    frame_of = np.repeat(np.arange(n), count)
    slot = np.arange(start[-1]) - start[frame_of]
    t_sub = times[frame_of] + ((slot + 0.5) / count[frame_of] - 0.5) * (2.0 * half)
    sub = _wand_images(cam, rs, traj.markers_at(t_sub))
    drawable = mid["drawable"] & np.logical_and.reduceat(sub["drawable"], start[:-1], axis=0)
    reach = np.linalg.norm(sub["blob_uv"] - mid["blob_uv"][frame_of], axis=-1) + sub["radius_px"]
    extent = np.maximum.reduceat(np.nan_to_num(reach, nan=0.0), start[:-1], axis=0)
    extent = np.where(drawable, np.maximum(extent, np.nan_to_num(mid["radius_px"])), np.nan)
    samples = BlurSamples(start, t_sub, sub["blob_uv"], sub["shape"], sub["warp_linear"], sub["warp_quadratic"],
                          sub["radius_px"], sub["level_dn"] / count[frame_of][:, None])
    return samples, drawable, extent


def _plan_camera(k: int, rs: RenderScene, traj: WandTrajectory, clock: CameraClock, faults: dict,
                 duplicate_of: np.ndarray) -> CameraPlan:
    cam = rs.cameras[k]
    mk = _wand_images(cam, rs, _markers_at(traj, clock.time_s))
    blur = None
    drawable, extent = mk["drawable"], mk["radius_px"]
    if rs.imaging.exposure_ms > 0:
        blur, drawable, extent = _blur_samples(cam, rs, traj, clock.time_s, mk)
    drawn = drawable & ~faults["occluded"]
    inside, merged, near_other = separation(mk["blob_uv"], extent, drawn, faults["distractors"], faults["spurious"],
                                            rs.imaging.psf_sigma_px, cam.width, cam.height)
    observed = drawn & inside & ~merged & ~near_other & ~faults["dropped"][:, None]
    fused = fused_markers(mk["blob_uv"], extent, drawn)
    return CameraPlan(cam, mk["uv"], mk["blob_uv"], mk["shape"], mk["warp_linear"], mk["warp_quadratic"],
                      mk["radius_px"], extent, mk["level_dn"], drawn, observed, inside, merged, near_other,
                      faults["dropped"], faults["occluded"], faults["events"], faults["distractors"],
                      faults["spurious"], clock, blur, fused, duplicate_of)


def plan_session(render_scene: RenderScene, n_frames: int | None, rng: np.random.Generator) -> SessionPlan:
    """Draw the trajectory, every fault and the camera clocks, and compute the ground truth.

    Parameters
    ----------
    render_scene : RenderScene
    n_frames : int or None
        Number of frames per camera; ``None`` = ``render_scene.n_frames``.
    rng : numpy.random.Generator
        The only source of randomness: the trajectory first, then each camera's faults in rig
        order, then the noise key, then the camera clocks (so synchronising the cameras changes
        nothing else), then the footage's draws if it has any (:func:`_footage`), then the
        background points if there are any.

    Returns
    -------
    SessionPlan

    Raises
    ------
    ValueError
        On a bad argument; the message names it.
    """
    check_instance(render_scene, RenderScene, "render_scene")
    n = check_int(render_scene.n_frames if n_frames is None else n_frames, "n_frames", ge=1)
    check_instance(rng, np.random.Generator, "rng", "a numpy.random.Generator")
    rs = render_scene
    sc = rs.scene
    traj = wave_trajectory(sc.box_min_mm, sc.box_max_mm, sc.wand, n, rs.fps, rng, rs.motion)
    faults = [_draw_faults(k, rs, n, rng) for k in range(len(rs.cameras))]
    noise_key = int(rng.integers(0, 2**63 - 1))
    clocks = draw_clocks(rs.sync, len(rs.cameras), n, rs.fps, rng)
    sources = [np.full(n, -1, np.int64)] * len(rs.cameras)
    if not rs.footage.is_default:  # after every other draw but the background's: other scenes are unchanged
        traj, clocks, faults, sources = _footage(rs, traj, clocks, faults, n, rng)
    plans = tuple(_plan_camera(k, rs, traj, clocks[k], faults[k], sources[k]) for k in range(len(rs.cameras)))
    origin = plan_origin(rs, [f["distractors"] for f in faults]) if rs.origin.n_frames else ()
    background = plan_background(rs.background, sc, rng) if rs.background.n_points else None
    return SessionPlan(rs, traj, plans, noise_key, origin, background)


def _footage(rs: RenderScene, traj: WandTrajectory, clocks: tuple, faults: list, n: int, rng: np.random.Generator):
    """Irregular clocks, the pointing events (not for a single LED) and the duplicated frames
    (:mod:`wandcal.renders.footage`), in this order from ``rng``."""
    fo = rs.footage
    clocks = irregular_clocks(clocks, fo, rs.fps, rng)
    if rs.scene.wand.n_markers > 1:
        pointing = plan_pointing(fo, rs.cameras, traj.motion.center_at, n / rs.fps, rng)
        traj = traj if pointing is None else with_pointing(traj, pointing)
    sources = [duplicated_frames(fo, f["dropped"], rng) for f in faults]
    repeated = [repeat_sources(s, c, f) for s, c, f in zip(sources, clocks, faults)]
    return traj, tuple(c for c, _ in repeated), [f for _, f in repeated], sources


def static_layer(plan: SessionPlan, cam_index: int) -> np.ndarray:
    """(h, w) float32 expected signal of what is in every frame: background and static distractors."""
    cp = plan.cameras[cam_index]
    cam, im = cp.camera, plan.render_scene.imaging
    intr = cam.intrinsics
    layer = vignetting_map(cam.width, cam.height, intr.cx, intr.cy, im.vignetting) * np.float32(im.background_dn)
    _add_blobs(layer, cp.distractors, plan, cam)
    return layer


def _add_blobs(image: np.ndarray, blobs: Blobs, plan: SessionPlan, cam: Camera) -> None:
    im = plan.render_scene.imaging
    if not len(blobs):
        return
    vig = vignetting_at(blobs.uv, cam.width, cam.height, cam.intrinsics.cx, cam.intrinsics.cy, im.vignetting)
    for i in range(len(blobs)):
        add_blob(image, blobs.uv[i, 0], blobs.uv[i, 1], blobs.radius_px[i], blobs.level_dn[i] * vig[i],
                 im.psf_sigma_px, im.supersample, blobs.inner_radius_px[i])


def render_frame(plan: SessionPlan, cam_index: int, frame: int, static: np.ndarray | None = None) -> np.ndarray:
    """The 8-bit (``footage.bit_depth`` 16: 16-bit) frame ``frame`` of camera ``cam_index`` (rendered
    even if the plan drops it; a duplicated frame is its source frame).

    Parameters
    ----------
    plan : SessionPlan
    cam_index : int
        Index in the rig.
    frame : int
        Frame index, ``0 <= frame < plan.n_frames``.
    static : (h, w) float32, optional
        :func:`static_layer` of the camera, to reuse between frames (not modified).

    Returns
    -------
    (h, w) uint8 or uint16
    """
    cp = plan.cameras[cam_index]
    check_int(frame, "frame", ge=0, le=plan.n_frames - 1)
    if cp.duplicate_of is not None and cp.duplicate_of[frame] >= 0:
        frame = int(cp.duplicate_of[frame])  # the same bytes as its source
    im = plan.render_scene.imaging
    image = (static_layer(plan, cam_index) if static is None else static).copy()
    distorted = is_warped(cp.camera.intrinsics)
    b = cp.blur
    for m in np.flatnonzero(cp.drawn[frame]):
        if b is not None:
            sl = slice(b.start[frame], b.start[frame + 1])
            warps = (b.warp_linear[sl, m], b.warp_quadratic[sl, m]) if distorted else None
            add_streak(image, b.blob_uv[sl, m], b.radius_px[sl, m], b.level_dn[sl, m], im.psf_sigma_px,
                       im.supersample, 0.0, b.shape[sl, m], warps)
            continue
        warp = (cp.warp_linear[frame, m], cp.warp_quadratic[frame, m]) if distorted else None
        add_blob(image, cp.blob_uv[frame, m, 0], cp.blob_uv[frame, m, 1], cp.radius_px[frame, m],
                 cp.level_dn[frame, m], im.psf_sigma_px, im.supersample, shape=cp.shape[frame, m], warp=warp)
    _add_blobs(image, cp.spurious.select(cp.spurious.frame == frame), plan, cp.camera)
    rng = None if im.noise_free else np.random.default_rng([plan.noise_key, cam_index, frame])
    return expose(image, im, rng, plan.render_scene.footage.bit_depth)


def iter_frames(plan: SessionPlan):
    """Yield ``(cam_index, frame, image)`` for every frame that is not dropped, camera by camera."""
    for k, cp in enumerate(plan.cameras):
        static = static_layer(plan, k)
        for frame in np.flatnonzero(~cp.dropped).tolist():
            yield k, frame, render_frame(plan, k, frame, static)


def render_origin_frame(plan: SessionPlan, cam_index: int, frame: int, static: np.ndarray | None = None) -> np.ndarray:
    """The 8-bit frame ``frame`` of camera ``cam_index`` of the origin capture.

    The triangle over the session's static layer (:func:`static_layer`, reused when given), with
    noise from ``default_rng([noise_key, cam_index, frame, ORIGIN_NOISE_STREAM])``.

    Returns
    -------
    (h, w) uint8
    """
    n = plan.render_scene.origin.n_frames
    if not plan.origin:
        raise ValueError("origin frame: the plan has no origin capture (origin.n_frames = 0)")
    check_int(frame, "origin frame", ge=0, le=n - 1)
    im = plan.render_scene.imaging
    image = (static_layer(plan, cam_index) if static is None else static).copy()
    draw_triangle(image, plan.origin[cam_index], im)
    rng = None if im.noise_free else np.random.default_rng([plan.noise_key, cam_index, frame, ORIGIN_NOISE_STREAM])
    return expose(image, im, rng, plan.render_scene.footage.bit_depth)


def iter_origin_frames(plan: SessionPlan):
    """Yield ``(cam_index, frame, image)`` for every frame of the origin capture, camera by camera."""
    if not plan.origin:
        return
    for k in range(len(plan.cameras)):
        static = static_layer(plan, k)
        for frame in range(plan.render_scene.origin.n_frames):
            yield k, frame, render_origin_frame(plan, k, frame, static)
