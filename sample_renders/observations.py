"""Noisy 2-D wand observations with ground truth, drawn from a :class:`~wandcal.renders.scenes.Scene`.

Sampling (METHOD.md, "What the paper reports"): the wand's A->C midpoint is uniform in the scene's
box, its direction uniform on the sphere. A camera observes a sample iff every marker of the wand
is in front of it (depth > 0) and inside its image; samples seen by fewer than two cameras are
dropped and drawing continues until ``n_poses`` samples are kept. Noise is i.i.d. Gaussian on u
and v.

A scene with a 2-marker wand (:meth:`wandcal.calib.camera.Wand.two_marker`) gives its ends A and
C, B NaN throughout. B lies between A and C, so it is in front of a camera and inside its image
(and inside the lens's fold radius) whenever both ends are: the same scene with the 3-marker wand
of the same ``|AC|`` and the same generator gives the same samples and the same noise on A and C.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_array, check_instance, check_int, check_number
from wandcal.calib.observations import WandObservations
from wandcal.calib.projection import in_image, project
from wandcal.renders.optics import fold_radius
from wandcal.renders.scenes import Scene

MAX_DRAWS_PER_POSE = 200  # give up when fewer than 1 draw in 200 is seen by two cameras


@dataclass(frozen=True, eq=False)
class SyntheticSession:
    """A simulated wand session and its ground truth.

    Attributes
    ----------
    obs : WandObservations
        Observations with noise; NaN where a camera does not see the whole wand (and at B for a
        2-marker wand).
    obs_exact : WandObservations
        The same observations without noise (same NaN pattern).
    markers_mm : (n_samples, 3, 3) float64
        World A, B, C of every kept sample (mm, the scene's world frame; B NaN for a 2-marker wand).
    scene : Scene
        The scene the session was drawn from (ground-truth rig and wand).
    sigma_px : float
        Standard deviation of the noise added to each of u and v (pixels).
    """

    obs: WandObservations
    obs_exact: WandObservations
    markers_mm: np.ndarray
    scene: Scene
    sigma_px: float

    def __post_init__(self):
        markers = np.array(check_array(self.markers_mm, (self.obs.n_samples, 3, 3), "markers_mm", finite=False))
        markers.setflags(write=False)
        object.__setattr__(self, "markers_mm", markers)


def _fold_radius(intr) -> float:
    """Normalised radius where the radial distortion ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops
    increasing (``inf`` if it never does below r = 10); beyond it points would fold back into the image.
    A fisheye lens: :func:`wandcal.renders.optics.fold_radius` (where ``theta_d`` stops increasing,
    at most 88 deg off axis).
    """
    if intr.is_fisheye:
        return fold_radius(intr)
    k1, k2, _, _, k3 = intr.dist
    r = np.linspace(0.0, 10.0, 10001)
    r2 = r * r
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    bad = np.flatnonzero(slope <= 0.0)
    return float(r[bad[0]]) if bad.size else np.inf


def _observe(scene: Scene, markers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact pixels (n_cams, n, 3, 2) and the (n_cams, n) mask of cameras that see the whole wand
    (every marker of ``scene.wand``)."""
    index = list(scene.wand.marker_index)
    cams = scene.rig.cameras
    uv = np.empty((len(cams), markers.shape[0], 3, 2))
    seen = np.empty((len(cams), markers.shape[0]), dtype=bool)
    for k, cam in enumerate(cams):
        uv[k], depth = project(markers, cam)
        ok = (depth > 0) & in_image(uv[k], cam.width, cam.height)
        r_fold = _fold_radius(cam.intrinsics)
        if np.isfinite(r_fold):
            Xc = cam.pose.apply(markers.reshape(-1, 3)).reshape(markers.shape)
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.hypot(Xc[..., 0], Xc[..., 1]) / Xc[..., 2]
            ok &= r < r_fold
        seen[k] = np.all(ok[:, index], axis=1)
    return uv, seen


def generate_observations(scene: Scene, n_poses: int, sigma_px: float, rng: np.random.Generator) -> SyntheticSession:
    """Wave the scene's wand ``n_poses`` times and observe it with every camera.

    Parameters
    ----------
    scene : Scene
        Ground-truth rig, wand and sampling box.
    n_poses : int
        Number of kept samples (each seen whole by at least two cameras); frames are ``0..n-1``.
    sigma_px : float
        Standard deviation (pixels, >= 0) of the i.i.d. Gaussian noise on u and on v of every
        observed marker. Noisy points may lie up to a few sigma outside the image.
    rng : numpy.random.Generator
        The only source of randomness; the same generator state gives the same session.

    Returns
    -------
    SyntheticSession
        ``obs`` (noisy) and ``obs_exact`` in the layout ``(n_cams, n_poses, 3, 2)`` with NaN for
        cameras that do not see every marker of the wand (and at B for a 2-marker wand), and the
        world markers ``(n_poses, 3, 3)``.

    Raises
    ------
    ValueError
        On a bad argument, or when fewer than one draw in ``MAX_DRAWS_PER_POSE`` is seen by two
        cameras (the scene's box is hopeless); the message names the scene.
    """
    check_instance(scene, Scene, "scene")
    n_poses = check_int(n_poses, "n_poses", ge=1)
    sigma = check_number(sigma_px, "sigma_px", ge=0)
    check_instance(rng, np.random.Generator, "rng", "a numpy.random.Generator")

    max_draws = MAX_DRAWS_PER_POSE * int(n_poses)
    n_drawn, n_kept = 0, 0
    kept_markers, kept_uv, kept_seen = [], [], []
    while n_kept < n_poses:
        if n_drawn >= max_draws:
            raise ValueError(
                f"scene {scene.name}: only {n_kept} of {n_drawn} wand poses drawn in the box "
                f"{scene.box_min_mm.tolist()}..{scene.box_max_mm.tolist()} mm were seen by two cameras "
                f"({n_poses} wanted): the box does not lie in the cameras' common view"
            )
        batch = min(max(2 * (n_poses - n_kept), 256), max_draws - n_drawn)
        centers = rng.uniform(scene.box_min_mm, scene.box_max_mm, size=(batch, 3))
        directions = rng.normal(size=(batch, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        markers = scene.wand.marker_points(centers, directions)
        uv, seen = _observe(scene, markers)
        keep = np.flatnonzero(seen.sum(axis=0) >= 2)[: n_poses - n_kept]
        kept_markers.append(markers[keep])
        kept_uv.append(uv[:, keep])
        kept_seen.append(seen[:, keep])
        n_drawn += batch
        n_kept += keep.size

    markers = np.concatenate(kept_markers)
    seen = np.concatenate(kept_seen, axis=1)
    uv_exact = np.where(seen[:, :, None, None], np.concatenate(kept_uv, axis=1), np.nan)
    uv_noisy = uv_exact + rng.normal(0.0, sigma, size=uv_exact.shape) if sigma > 0 else uv_exact
    names = tuple(scene.camera_names)
    frames = np.arange(n_poses)
    return SyntheticSession(
        obs=WandObservations(names, frames, uv_noisy),
        obs_exact=WandObservations(names, frames, uv_exact),
        markers_mm=markers,
        scene=scene,
        sigma_px=sigma,
    )
