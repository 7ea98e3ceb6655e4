"""Procedural IR wand sessions: a scene, a waved wand, frames per camera, and their ground truth.

:func:`plan_session` draws everything random up front from the generator it is given — the wand
trajectory, every fault, and one key for the sensor noise — and computes the ground truth;
:func:`render_frame` then synthesises any camera frame from the plan alone (its noise comes from
``default_rng([noise_key, camera, frame])``), so frames can be rendered in any order, or in
parallel, with identical bytes. No file I/O here: :mod:`pipeline.render_cmd` writes the folder.

Ground truth (DESIGN.md): a marker is *observed* in a camera frame when the frame is not dropped,
the marker is not occluded, it lies in front of the camera and within the lens's valid field,
its whole blob (largest semi-axis + 3 PSF sigma, :func:`sample_renders.frames.blob_extent_px`) is
inside the image, and that extent keeps ``SEPARATION_GUARD_PX`` from the extent of every other
blob drawn in the frame (markers, distractors, spurious blobs). Its ground-truth pixel is the
distorted projection of the sphere's centre (:func:`calib.projection.project_points`).

A marker is drawn as the sphere's image (:mod:`sample_renders.optics`): an ellipse elongated
away from the principal point whose centre lies outside the ground-truth pixel by about
``f tan(a) sec^2(a) (D / 2 d)^2`` px (``a`` the angle off axis, ``d`` the distance, ``D`` the
diameter), mapped through the lens distortion to second order, whose curvature moves the
centroid again (inwards for barrel distortion). Both are real, systematic biases of marker
centroids, each 0.01-0.04 px for 14-20 mm markers at 1-2 m and 30 deg off axis.
``ImagingConfig.exact_sphere_images = False`` centres the ellipse on the ground truth and maps it
linearly instead, so that centroids are unbiased by construction. Motion blur is not rendered.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from calib.camera import Camera
from calib.observations import MARKERS, WandObservations
from calib.projection import in_image, project_points
from sample_renders.faults import Blobs, FaultConfig, dropped_frames, occlusions, random_distractors, spurious_blobs
from sample_renders.fields import check_fields
from sample_renders.optics import sphere_images, valid_field_radius
from sample_renders.frames import ImagingConfig, add_blob, blob_extent_px, expose, vignetting_at, vignetting_map
from sample_renders.scenes import Scene
from sample_renders.trajectory import MotionConfig, WandTrajectory, wave_trajectory

__all__ = ["RenderScene", "CameraPlan", "SessionPlan", "plan_session", "static_layer", "render_frame",
           "iter_frames", "faults_record", "reference_distance_mm", "SEPARATION_GUARD_PX", "MAX_BLOB_RADIUS_PX"]

SEPARATION_GUARD_PX = 1.0
"""Gap (px) required between the extents of two blobs for a marker to count as separate."""
MAX_BLOB_RADIUS_PX = 100.0
"""Markers closer to a camera than this radius allows are drawn at this radius."""


@dataclass(frozen=True, eq=False)
class RenderScene:
    """What to render: a ground-truth scene and how its session is captured.

    Attributes
    ----------
    scene : Scene
        Rig (world frame ``"origin"`` or ``"camera:<name>"``), wand and the box the wand centre
        stays in.
    marker_diameter_mm : float
        Diameter of the marker spheres (mm).
    fps : float
        Frame rate of every camera (Hz).
    n_frames : int
        Default number of frames.
    imaging, faults, motion
        Sensor/optics, realism knobs, wand motion.
    """

    scene: Scene
    marker_diameter_mm: float = 14.0
    fps: float = 60.0
    n_frames: int = 300
    imaging: ImagingConfig = ImagingConfig()
    faults: FaultConfig = FaultConfig()
    motion: MotionConfig = MotionConfig()

    def __post_init__(self):
        if not isinstance(self.scene, Scene):
            raise ValueError(f"scene = {self.scene!r}: must be a Scene")
        check_fields(self, {"marker_diameter_mm": "positive", "fps": "positive", "n_frames": "positive_count"})
        for name, cls in (("imaging", ImagingConfig), ("faults", FaultConfig), ("motion", MotionConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} = {getattr(self, name)!r}: must be a {cls.__name__}")

    @property
    def name(self) -> str:
        return self.scene.name

    @property
    def cameras(self) -> tuple:
        return self.scene.rig.cameras

    def noise_free(self) -> "RenderScene":
        """The same scene with no read or shot noise (frames are then exact up to 8-bit rounding)."""
        return dataclasses.replace(self, imaging=dataclasses.replace(self.imaging, read_noise_dn=0.0,
                                                                      shot_dn_per_electron=0.0))

    def without_faults(self) -> "RenderScene":
        """The same scene with no distractors, rings, spurious blobs, dropped frames or occlusions."""
        return dataclasses.replace(self, faults=FaultConfig(n_distractors=0, camera_rings=False, spurious_rate=0.0,
                                                            dropped_rate=0.0, occlusion_rate=0.0))


@dataclass(frozen=True, eq=False)
class CameraPlan:
    """Everything drawn in one camera, for every frame.

    Attributes
    ----------
    camera : Camera
    uv : (n_frames, 3, 2) float64
        Distorted projections of the centres of A, B, C (px): the ground truth; NaN where not
        drawable (behind the camera or outside the lens's valid field).
    blob_uv : (n_frames, 3, 2) float64
        Reference points of the drawn blobs (px): the lens image of the sphere's perspective
        ellipse centre, outside ``uv`` by the perspective offset (:mod:`sample_renders.optics`);
        ``uv`` itself when ``imaging.exact_sphere_images`` is off.
    shape, warp_linear, warp_quadratic : (n_frames, 3, 2, 2), (.., 2, 2), (.., 2, 2, 2) float64
        The blobs' ellipses and local lens maps (:class:`sample_renders.optics.SphereImages`).
    radius_px : (n_frames, 3) float64
        Largest semi-axis of each blob, 2 % added for the lens's curvature (px).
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
    dropped: np.ndarray
    occluded: np.ndarray
    occlusion_events: list
    distractors: Blobs
    spurious: Blobs


@dataclass(frozen=True, eq=False)
class SessionPlan:
    """A session fully determined: trajectory, per-camera plans, ground truth, noise key."""

    render_scene: RenderScene
    trajectory: WandTrajectory
    cameras: tuple
    noise_key: int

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


def _too_close(uv_a, ext_a, uv_b, ext_b) -> np.ndarray:
    """(n, m) True where blob a_i's extent comes within the guard of blob b_j's."""
    d = np.linalg.norm(uv_a[:, None, :] - uv_b[None, :, :], axis=-1)
    return d < ext_a[:, None] + ext_b[None, :] + SEPARATION_GUARD_PX


def _camera_rings(k: int, cams, config: FaultConfig) -> Blobs:
    """The other cameras' LED rings that lie in camera ``k``'s valid field."""
    cam = cams[k]
    others = [c for j, c in enumerate(cams) if j != k]
    if not config.camera_rings or not others:
        return Blobs.empty()
    centers = np.stack([c.pose.center for c in others])
    uv, depth = project_points(centers, cam.intrinsics, cam.pose)
    xc = cam.pose.apply(centers)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_norm = np.hypot(xc[:, 0], xc[:, 1]) / depth
    f = np.sqrt(cam.intrinsics.fx * cam.intrinsics.fy)
    keep = np.flatnonzero((depth > 0) & (r_norm < valid_field_radius(cam))
                          & in_image(uv, cam.width, cam.height, margin_px=-20.0))
    n = keep.size
    radius = np.maximum(f * config.ring_radius_mm / depth[keep], 1.0)
    return Blobs(uv[keep], radius, 0.5 * radius, np.full(n, config.ring_dn), np.full(n, -1, np.int64),
                 ("camera_ring",) * n, tuple(others[j].name for j in keep))


def reference_distance_mm(cam: Camera, scene: Scene, n_per_axis: int = 9) -> float:
    """Median distance (mm) from the camera to the points of a grid over the scene's box that it
    sees (in front, inside the image); the distance to the box centre if it sees none."""
    axes = [np.linspace(a, b, n_per_axis) for a, b in zip(scene.box_min_mm, scene.box_max_mm)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    uv, depth = project_points(grid, cam.intrinsics, cam.pose)
    xc = cam.pose.apply(grid)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_norm = np.hypot(xc[:, 0], xc[:, 1]) / depth
    seen = (depth > 0) & (r_norm < valid_field_radius(cam)) & in_image(uv, cam.width, cam.height)
    if not seen.any():
        return float(np.linalg.norm(scene.box_center_mm - cam.pose.center))
    return float(np.median(np.linalg.norm(xc[seen], axis=1)))


def _marker_images(cam: Camera, rs: RenderScene, markers_mm: np.ndarray) -> dict:
    """The markers in one camera: ``uv`` (the ground truth), ``blob_uv``, ``shape``, ``radius_px``,
    ``level_dn`` (NaN where not drawable) and the (n, 3) ``drawable`` mask."""
    intr = cam.intrinsics
    im = rs.imaging
    uv, depth = project_points(markers_mm, intr, cam.pose)
    xc = cam.pose.apply(markers_mm.reshape(-1, 3)).reshape(markers_mm.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_norm = np.hypot(xc[..., 0], xc[..., 1]) / depth
    radius_mm = 0.5 * rs.marker_diameter_mm
    img = sphere_images(cam, xc, radius_mm)
    drawable = img.ok & (depth > 2.0 * radius_mm) & (r_norm < valid_field_radius(cam))
    center, semi = img.center_px, img.semi_axes_px
    warp_l, warp_q = img.warp_linear, img.warp_quadratic
    if not im.exact_sphere_images:  # the same ellipse, linearly mapped, centred on the ground truth
        center, warp_q = uv, np.zeros_like(warp_q)
    scale = np.maximum(1.0, semi[..., 0] / MAX_BLOB_RADIUS_PX)  # very close markers: shrink, keep the shape
    shape = img.shape * scale[..., None, None] ** 2
    d_ref = reference_distance_mm(cam, rs.scene)
    distance = np.where(drawable, np.linalg.norm(xc, axis=-1), d_ref)
    level = im.marker_dn * (d_ref / distance) ** im.brightness_falloff
    level = level * vignetting_at(np.where(drawable[..., None], center, 0.0), cam.width, cam.height, intr.cx, intr.cy,
                                  im.vignetting)
    nan = np.where(drawable, 0.0, np.nan)
    return {"uv": uv + nan[..., None], "blob_uv": center + nan[..., None], "shape": shape + nan[..., None, None],
            "warp_linear": warp_l + nan[..., None, None], "warp_quadratic": warp_q + nan[..., None, None, None],
            "radius_px": semi[..., 0] / scale * 1.02 + nan, "level_dn": level + nan, "drawable": drawable}


def _separation(uv: np.ndarray, radius: np.ndarray, drawn: np.ndarray, distractors: Blobs, spurious: Blobs,
                sigma: float, width: int, height: int):
    """(inside, merged, near_other), each (n, 3) bool, for drawn markers (see :class:`CameraPlan`)."""
    n = uv.shape[0]
    ext = np.where(drawn, blob_extent_px(np.nan_to_num(radius), sigma), np.nan)
    uv0 = np.nan_to_num(uv)
    inside = drawn & (uv0[..., 0] - ext >= -0.5) & (uv0[..., 1] - ext >= -0.5)
    inside &= (uv0[..., 0] + ext <= width - 0.5) & (uv0[..., 1] + ext <= height - 0.5)
    merged = np.zeros((n, 3), dtype=bool)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        d = np.linalg.norm(uv0[:, a] - uv0[:, b], axis=-1)
        close = drawn[:, a] & drawn[:, b] & (d < ext[:, a] + ext[:, b] + SEPARATION_GUARD_PX)
        merged[:, a] |= close
        merged[:, b] |= close
    near_other = np.zeros((n, 3), dtype=bool)
    if len(distractors):
        ext_d = blob_extent_px(distractors.radius_px, sigma)
        for m in range(3):
            rows = np.flatnonzero(drawn[:, m])
            near_other[rows, m] = _too_close(uv0[rows, m], ext[rows, m], distractors.uv, ext_d).any(axis=1)
    for i in range(len(spurious)):
        fr = spurious.frame[i]
        d = np.linalg.norm(uv0[fr] - spurious.uv[i], axis=-1)
        near_other[fr] |= drawn[fr] & (d < ext[fr] + blob_extent_px(spurious.radius_px[i], sigma) + SEPARATION_GUARD_PX)
    return inside, merged, near_other


def _plan_camera(k: int, rs: RenderScene, markers_mm: np.ndarray, rng: np.random.Generator) -> CameraPlan:
    cam = rs.cameras[k]
    n, fc = markers_mm.shape[0], rs.faults
    mk = _marker_images(cam, rs, markers_mm)
    distractors = random_distractors(fc, cam.width, cam.height, rng).concat(_camera_rings(k, rs.cameras, fc))
    spurious = spurious_blobs(fc, n, cam.width, cam.height, rng)
    dropped = dropped_frames(fc, n, rng)
    occluded, events = occlusions(fc, n, rng)
    drawn = mk["drawable"] & ~occluded
    inside, merged, near_other = _separation(mk["blob_uv"], mk["radius_px"], drawn, distractors, spurious,
                                             rs.imaging.psf_sigma_px, cam.width, cam.height)
    observed = drawn & inside & ~merged & ~near_other & ~dropped[:, None]
    return CameraPlan(cam, mk["uv"], mk["blob_uv"], mk["shape"], mk["warp_linear"], mk["warp_quadratic"],
                      mk["radius_px"], mk["level_dn"], drawn, observed, inside, merged, near_other, dropped, occluded,
                      events, distractors, spurious)


def plan_session(render_scene: RenderScene, n_frames: int | None, rng: np.random.Generator) -> SessionPlan:
    """Draw the trajectory and every fault, and compute the ground truth.

    Parameters
    ----------
    render_scene : RenderScene
    n_frames : int or None
        Number of frames; ``None`` = ``render_scene.n_frames``.
    rng : numpy.random.Generator
        The only source of randomness: the trajectory first, then each camera's faults in rig
        order, then the noise key.

    Returns
    -------
    SessionPlan

    Raises
    ------
    ValueError
        On a bad argument; the message names it.
    """
    if not isinstance(render_scene, RenderScene):
        raise ValueError(f"render_scene must be a RenderScene, got {type(render_scene).__name__}")
    if n_frames is None:
        n_frames = render_scene.n_frames
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    sc = render_scene.scene
    traj = wave_trajectory(sc.box_min_mm, sc.box_max_mm, sc.wand, int(n_frames), render_scene.fps, rng,
                           render_scene.motion)
    plans = tuple(_plan_camera(k, render_scene, traj.markers_mm, rng) for k in range(len(render_scene.cameras)))
    noise_key = int(rng.integers(0, 2**63 - 1))
    return SessionPlan(render_scene, traj, plans, noise_key)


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
    """The 8-bit frame ``frame`` of camera ``cam_index`` (rendered even if the plan drops it).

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
    (h, w) uint8
    """
    cp = plan.cameras[cam_index]
    if not 0 <= frame < plan.n_frames:
        raise ValueError(f"frame must be in [0, {plan.n_frames}), got {frame}")
    im = plan.render_scene.imaging
    image = (static_layer(plan, cam_index) if static is None else static).copy()
    distorted = bool(np.any(cp.camera.intrinsics.dist))
    for m in np.flatnonzero(cp.drawn[frame]):
        warp = (cp.warp_linear[frame, m], cp.warp_quadratic[frame, m]) if distorted else None
        add_blob(image, cp.blob_uv[frame, m, 0], cp.blob_uv[frame, m, 1], cp.radius_px[frame, m],
                 cp.level_dn[frame, m], im.psf_sigma_px, im.supersample, shape=cp.shape[frame, m], warp=warp)
    _add_blobs(image, cp.spurious.select(cp.spurious.frame == frame), plan, cp.camera)
    rng = None if im.noise_free else np.random.default_rng([plan.noise_key, cam_index, frame])
    return expose(image, im, rng)


def iter_frames(plan: SessionPlan):
    """Yield ``(cam_index, frame, image)`` for every frame that is not dropped, camera by camera."""
    for k, cp in enumerate(plan.cameras):
        static = static_layer(plan, k)
        for frame in np.flatnonzero(~cp.dropped).tolist():
            yield k, frame, render_frame(plan, k, frame, static)


def _ranges(mask: np.ndarray) -> list[list[int]]:
    """Runs of True in a 1-D mask as ``[first, last]`` (inclusive)."""
    idx = np.flatnonzero(mask)
    if not idx.size:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    firsts = np.concatenate([[idx[0]], idx[breaks + 1]])
    lasts = np.concatenate([idx[breaks], [idx[-1]]])
    return [[int(a), int(b)] for a, b in zip(firsts, lasts)]


def faults_record(plan: SessionPlan) -> dict:
    """Every injected fault, JSON-ready (``ground_truth/faults.json``).

    Per camera: ``dropped_frames`` (frames with no image), ``distractors`` (static blobs and
    camera rings: centre, radii, brightness, whose ring), ``spurious`` (one frame each),
    ``occlusions`` (marker, first and last frame), and per marker the frame ranges where it is
    ``outside`` the image (not drawn or its blob not whole), ``merged`` with another marker, or
    ``near_other_blob`` (touching a distractor or spurious blob); ``n_observed`` per marker.
    """
    cams = {}
    for cp in plan.cameras:
        per_marker = {}
        for m, name in enumerate(MARKERS):
            per_marker[name] = {"outside": _ranges(~cp.inside[:, m] & ~cp.occluded[:, m]),
                                "merged": _ranges(cp.merged[:, m]),
                                "near_other_blob": _ranges(cp.near_other[:, m]),
                                "n_observed": int(cp.observed[:, m].sum())}
        cams[cp.camera.name] = {
            "dropped_frames": np.flatnonzero(cp.dropped).tolist(),
            "distractors": cp.distractors.to_records(),
            "spurious": cp.spurious.to_records(),
            "occlusions": [{"marker": MARKERS[m], "first_frame": a, "last_frame": b}
                           for m, a, b in cp.occlusion_events],
            "markers": per_marker,
        }
    return {"format": "wandcal-faults/1", "n_frames": plan.n_frames, "cameras": cams}
