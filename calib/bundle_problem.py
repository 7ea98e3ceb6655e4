"""The bundle adjustment as a least-squares problem: parameters, residuals, Jacobian, sparsity.

Unknowns, packed into one vector ``x`` (cameras first, then wand samples):

- per camera ``k``: a rotation update ``delta`` (3, radians) with ``R = exp([delta]x) R0_k``, the
  camera centre ``C`` (3, mm, world) with ``X_cam = R (X_world - C)``, then the intrinsics freed
  by the model, in the order ``f, cx, cy, k1, k2, p1, p2, k3`` (``fx = a_x f``, ``fy = a_y f``
  with the aspect ``a`` of the initial camera, 1 for square pixels). The reference camera's
  pose is not in ``x`` (it fixes the world gauge); its intrinsics are.
- per used wand sample ``s``: the A->C midpoint ``c`` (3, mm, world) and a direction update
  ``w`` (2) on the unit sphere, ``d = cos|w| d0 + sin|w| (w1 e1 + w2 e2) / |w|`` with ``e1, e2``
  an orthonormal basis of the plane normal to ``d0`` (the exponential map of the sphere at
  ``d0``: smooth everywhere, no pole). ``A = c - L/2 d``, ``B = A + |AB| d``, ``C = c + L/2 d``
  (:attr:`wandcal.calib.camera.Wand.offsets_mm`). A 2-marker wand is the same rigid body with
  two markers, A and C: a view has no B residuals at all.
- per used background point (:class:`wandcal.calib.points.BackgroundPoints`): its world
  position (3, mm), in solves that free the cameras.

Updates are taken about a base state (``delta = 0``, ``w = 0``) that is moved to the solution
after every solve, so the updates stay small. Residuals: for every kept observation (camera,
sample; every marker of the wand), the projected minus the observed pixels, ordered sample by
sample, then camera, marker (A, B, C, or A, C), then u, v (zero, with zero derivatives, for a
marker that the problem's ``marker_mask`` leaves out: the view's other markers still count); then
every kept background-point observation's projected minus observed pixels (u, v), point by point,
then camera; then the prior rows, each ``(x_slot - value) * weight`` on one free intrinsic slot of one camera: first the
image-centre principal-point prior ``(cx - cx0) * weight``, ``(cy - cy0) * weight`` of every camera
whose model frees pp (and that has no known-intrinsics prior on its pp), then the known-intrinsics
prior (:class:`wandcal.calib.priors.IntrinsicsPrior`) on every free slot with a finite sigma,
weight ``sigma_px / sigma``, camera by camera in slot order.

References
----------
.. [1] Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment - a modern synthesis", 2000.
.. [2] Hartley & Zisserman, sec. 6.1 (projection) and A6 (sparse Levenberg-Marquardt).
.. [3] Sola, Deray, Atchuthan, "A micro Lie theory for state estimation in robotics", 2018
   (left Jacobian of SO(3)).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from wandcal.calib.bundle_planar import N_DIR, N_GEOM, WAND_COLS, planar_projection
from wandcal.calib.camera import Wand
from wandcal.calib.priors import PRIOR_SLOTS, IntrinsicsPrior
from wandcal.calib.rotations import exp_and_left_jacobian

MODELS = ("f", "f+pp", "f+pp+k2", "full")  # the nested models "auto" chooses among, simplest first
INTRINSIC_NAMES = PRIOR_SLOTS  # ("f", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
# "fixed": every intrinsic held at the initial rig's (never chosen by "auto")
N_INTRINSICS = {"fixed": 0, "f": 1, "f+pp": 3, "f+pp+k2": 5, "full": 8}
N_CAM_SLOTS = 6 + len(INTRINSIC_NAMES)  # delta (3), centre (3), intrinsics (8)
N_WAND = 5  # centre (3), direction update (2)


@dataclass(frozen=True, eq=False)
class BundleState:
    """Values of every unknown (free or fixed), about which a problem is linearised.

    R : (n_cams, 3, 3) world-to-camera rotations. C : (n_cams, 3) camera centres (mm, world).
    intrinsics : (n_cams, 8) ``f, cx, cy, k1, k2, p1, p2, k3`` (px, px, px, dimensionless).
    aspect : (n_cams, 2) ``fx / f`` and ``fy / f``. centers : (n_samples, 3) A->C midpoints (mm,
    world), NaN for samples without a pose. directions : (n_samples, 3) unit A->C, NaN likewise.
    points : (n_points, 3) background points (mm, world), NaN where unused; None without points.
    fisheye : (n_cams,) bool, the cameras of OpenCV's fisheye model, whose intrinsics are ``f, cx,
    cy, k1, k2, k3, k4`` (the eighth slot unused, held at 0); None: every camera a pinhole.
    """

    R: np.ndarray
    C: np.ndarray
    intrinsics: np.ndarray
    aspect: np.ndarray
    centers: np.ndarray
    directions: np.ndarray
    points: np.ndarray | None = None
    fisheye: np.ndarray | None = None

    @property
    def fisheye_mask(self) -> np.ndarray:
        """(n_cams,) bool: the fisheye cameras (all False without :attr:`fisheye`)."""
        n = self.R.shape[0]
        return np.zeros(n, dtype=bool) if self.fisheye is None else np.asarray(self.fisheye, dtype=bool)


@dataclass(frozen=True, eq=False)
class BundleProblem:
    """Everything fixed during one solve: base state, which unknowns are free, the observations.

    cam_cols : (n_cams, 14) column of each camera slot (delta, C, f..k3) in ``x``, -1 if fixed.
    sample_index : (n_used,) indices (into the state's samples) of the samples in ``x``; their
        columns start at ``wand_col0``, five each. obs_cam, obs_sample : (n_obs,) camera and
        position in ``sample_index`` of each observation, sorted by sample, then camera.
    uv : (n_obs, m, 2) observed pixels of the wand's m markers (A, B, C, or A, C).
        offsets_mm : (m,) their positions along the wand from its A->C midpoint. e1, e2 :
        (n_used, 3) bases of the direction updates.
    prior_cams : (n_prior,) cameras with a principal-point prior; prior_center : (n_prior, 2)
        the image centres; prior_weight : multiplies ``cx - cx0`` (``sigma_px / sigma_pp``).
    prior_row_cam, prior_row_slot, prior_row_value, prior_row_weight : (n_prior_rows,) every
        prior row (the pp prior's first, then the known-intrinsics prior's): its camera, its
        camera slot (6 + index in ``INTRINSIC_NAMES``; always free), the value it pulls
        towards and its weight; the row is ``(x_slot - value) * weight``.
    point_index : (n_used_points,) indices (into the state's points) of the points in ``x``,
        three columns each from ``point_col0``. pobs_cam, pobs_point : (n_point_obs,) camera
        and position in ``point_index`` of each point observation, sorted by point, then camera;
        pobs_index : (n_point_obs,) its row in the :class:`~wandcal.calib.points.BackgroundPoints`;
        puv : (n_point_obs, 2) its observed pixels.
    n_intrinsics : intrinsics the model frees (the first ``n_intrinsics`` of f, cx, ..., k3).
    marker_mask : (n_obs, m) bool, the markers that count (a False marker's two residuals and
        their Jacobian rows are zero), or None when every marker counts.
    marker_radius_mm : radius of the wand's spherical markers; > 0 predicts the centre of each
        sphere's image instead of the image of its centre (:func:`_project`), 0 treats the markers
        as points.
    """

    state: BundleState
    cam_cols: np.ndarray
    n_cam_params: int
    sample_index: np.ndarray
    wand_col0: int
    n_params: int
    obs_cam: np.ndarray
    obs_sample: np.ndarray
    uv: np.ndarray
    offsets_mm: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    prior_cams: np.ndarray
    prior_center: np.ndarray
    prior_weight: float
    prior_row_cam: np.ndarray
    prior_row_slot: np.ndarray
    prior_row_value: np.ndarray
    prior_row_weight: np.ndarray
    point_index: np.ndarray
    pobs_cam: np.ndarray
    pobs_point: np.ndarray
    pobs_index: np.ndarray
    puv: np.ndarray
    n_intrinsics: int = 8
    marker_mask: np.ndarray | None = None
    marker_radius_mm: float = 0.0

    @property
    def n_obs(self) -> int:
        return int(self.obs_cam.shape[0])

    @property
    def markers_per_view(self) -> int:
        """m: the wand's markers, 3 (A, B, C) or 2 (A, C)."""
        return int(self.offsets_mm.shape[0])

    @property
    def n_markers(self) -> int:
        """Markers that count (m per observation less the masked ones)."""
        return self.markers_per_view * self.n_obs if self.marker_mask is None else int(self.marker_mask.sum())

    @property
    def point_col0(self) -> int:
        return self.wand_col0 + N_WAND * int(self.sample_index.size)

    @property
    def n_point_obs(self) -> int:
        return int(self.pobs_cam.shape[0])

    @property
    def n_prior_rows(self) -> int:
        return int(self.prior_row_cam.shape[0])

    @property
    def prior_cols(self) -> np.ndarray:
        """(n_prior_rows,) the column in ``x`` of each prior row's slot."""
        return self.cam_cols[self.prior_row_cam, self.prior_row_slot]

    @property
    def n_residuals(self) -> int:
        return 2 * self.markers_per_view * self.n_obs + 2 * self.n_point_obs + self.n_prior_rows


def _tangent_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``e1, e2`` (n, 3) normal to unit vectors ``d`` (n, 3), ``e1 x e2 = d``."""
    a = np.zeros_like(d)
    a[np.arange(d.shape[0]), np.argmin(np.abs(d), axis=1)] = 1.0
    e1 = a - np.sum(a * d, axis=1, keepdims=True) * d
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(d, e1)


def build_problem(state: BundleState, model: str, reference: int, keep: np.ndarray, uv_all: np.ndarray,
                  wand: Wand, *, fix_cameras: bool = False,
                  image_centers: np.ndarray | None = None, prior_weight: float = 0.0,
                  marker_mask: np.ndarray | None = None, marker_radius_mm: float = 0.0,
                  intrinsics_prior: IntrinsicsPrior | None = None, prior_noise_px: float = 0.0,
                  points=None, point_keep: np.ndarray | None = None,
                  scale_hold: tuple | None = None) -> BundleProblem:
    """Lay out the problem for the observations ``keep`` (n_cams, n_samples) bool.

    ``uv_all`` is the observation array (n_cams, n_samples, 3, 2) in the A, B, C layout; the
    problem keeps the columns of ``wand``'s markers (:attr:`wandcal.calib.camera.Wand.marker_index`:
    a 2-marker wand's views have A and C residuals, no B). Samples with no kept observation are
    left out of ``x``; a kept sample must have a finite pose in ``state``.
    ``marker_mask`` (n_cams, n_samples, 3) bool, optional: the markers of the kept views that
    count (default all); the problem stores it per observation (its wand's columns), or None if
    every kept marker counts. ``marker_radius_mm`` > 0: the markers are spheres of that radius (:func:`_project`).
    With ``fix_cameras`` only the wand samples are free (cameras held at ``state``). A pp
    prior is added for every camera when the model frees pp, ``prior_weight > 0`` and
    ``image_centers`` (n_cams, 2) is given, except the cameras whose ``intrinsics_prior`` has a
    principal point. ``intrinsics_prior`` adds a row ``(x_slot - value) prior_noise_px / sigma``
    for every free intrinsic slot with a finite sigma (``prior_noise_px`` the current pixel-noise
    estimate; no rows when it is 0). ``points`` (a :class:`wandcal.calib.points.BackgroundPoints`
    in the state's camera order) with ``point_keep`` (its observations to use, bool; each point
    with none or at least two, every kept point finite in ``state.points``) adds the points,
    unless ``fix_cameras``. ``scale_hold`` ``(camera, axis)``: that camera's centre coordinate
    (axis 0-2) is held at ``state``'s, fixing the scale where nothing else does (a single LED,
    no wand length): it must not be the reference, whose pose is held anyway.
    """
    n_cams = state.R.shape[0]
    n_intr = N_INTRINSICS[model]
    fisheye = state.fisheye_mask
    cam_cols = np.full((n_cams, N_CAM_SLOTS), -1, dtype=np.int64)
    col = 0
    if not fix_cameras:
        for k in range(n_cams):
            slots = list(range(6, 6 + n_intr)) if k == reference else list(range(6)) + list(range(6, 6 + n_intr))
            if scale_hold is not None and k == scale_hold[0]:
                slots.remove(3 + int(scale_hold[1]))
            if fisheye[k] and N_CAM_SLOTS - 1 in slots:  # a fisheye camera has no eighth intrinsic
                slots.remove(N_CAM_SLOTS - 1)
            cam_cols[k, slots] = np.arange(col, col + len(slots))
            col += len(slots)
    n_cam_params = col
    sample_index = np.flatnonzero(keep.any(axis=0))
    local = np.full(keep.shape[1], -1, dtype=np.int64)
    local[sample_index] = np.arange(sample_index.size)
    s_idx, c_idx = np.nonzero(keep.T)  # sorted by sample, then camera
    index = list(wand.marker_index)
    d0 = state.directions[sample_index]
    if not np.all(np.isfinite(d0)) or not np.all(np.isfinite(state.centers[sample_index])):
        raise ValueError("build_problem: a kept sample has no finite wand pose in the state")
    e1, e2 = _tangent_basis(d0)
    use_prior = prior_weight > 0 and n_intr >= 3 and image_centers is not None and not fix_cameras
    known_pp = intrinsics_prior.has_pp if intrinsics_prior is not None else np.zeros(n_cams, dtype=bool)
    prior_cams = np.flatnonzero(~known_pp) if use_prior else np.zeros(0, dtype=np.int64)
    prior_center = (np.asarray(image_centers, dtype=np.float64)[prior_cams] if use_prior else np.zeros((0, 2)))
    row_cam = [np.repeat(prior_cams, 2)]
    row_slot = [np.tile([7, 8], prior_cams.size)]
    row_value = [prior_center.ravel()]
    row_weight = [np.full(2 * prior_cams.size, float(prior_weight))]
    if intrinsics_prior is not None and prior_noise_px > 0 and not fix_cameras:
        if intrinsics_prior.n_cams != n_cams:
            raise ValueError(f"intrinsics_prior must have a row per camera ({n_cams}), got {intrinsics_prior.n_cams}")
        k, i = np.nonzero((cam_cols[:, 6:] >= 0) & np.isfinite(intrinsics_prior.sigmas))
        row_cam.append(k)
        row_slot.append(6 + i)
        row_value.append(intrinsics_prior.values[k, i])
        row_weight.append(float(prior_noise_px) / intrinsics_prior.sigmas[k, i])
    mask = None
    if marker_mask is not None:
        mask = np.asarray(marker_mask, dtype=bool)[c_idx, s_idx][:, index]
        if mask.all():
            mask = None
    pobs = np.zeros(0, dtype=np.int64)
    point_index = np.zeros(0, dtype=np.int64)
    p_local = pobs
    if points is not None and point_keep is not None and not fix_cameras:
        kept = np.flatnonzero(point_keep)
        pobs = kept[np.lexsort((points.cam[kept], points.point[kept]))]  # by point, then camera
        point_index = np.unique(points.point[pobs])
        if state.points is None or not np.all(np.isfinite(state.points[point_index])):
            raise ValueError("build_problem: a kept background point has no finite position in the state")
        p_local = np.searchsorted(point_index, points.point[pobs])
    n_params = n_cam_params + N_WAND * sample_index.size + 3 * point_index.size
    return BundleProblem(
        state=state, cam_cols=cam_cols, n_cam_params=n_cam_params, sample_index=sample_index,
        wand_col0=n_cam_params, n_params=n_params,
        obs_cam=c_idx, obs_sample=local[s_idx], uv=uv_all[c_idx, s_idx][:, index],
        offsets_mm=wand.offsets_mm, e1=e1, e2=e2,
        prior_cams=prior_cams, prior_center=prior_center, prior_weight=float(prior_weight),
        prior_row_cam=np.concatenate(row_cam).astype(np.int64),
        prior_row_slot=np.concatenate(row_slot).astype(np.int64),
        prior_row_value=np.concatenate(row_value), prior_row_weight=np.concatenate(row_weight),
        point_index=point_index, pobs_cam=points.cam[pobs] if pobs.size else pobs, pobs_point=p_local,
        pobs_index=pobs, puv=points.uv[pobs] if pobs.size else np.zeros((0, 2)), n_intrinsics=n_intr,
        marker_mask=mask, marker_radius_mm=float(marker_radius_mm))


def rebased(problem: BundleProblem, state: BundleState) -> BundleProblem:
    """``problem`` about a new base ``state`` (the same cameras, samples, points and priors; the
    direction updates' bases re-taken at its directions): what :func:`build_problem` gives for
    ``state`` with the same arguments, without laying the observations out again."""
    d0 = state.directions[problem.sample_index]
    if not np.all(np.isfinite(d0)) or not np.all(np.isfinite(state.centers[problem.sample_index])):
        raise ValueError("rebased: a kept sample has no finite wand pose in the state")
    points = state.points
    if problem.point_index.size and (points is None or not np.all(np.isfinite(points[problem.point_index]))):
        raise ValueError("rebased: a kept background point has no finite position in the state")
    e1, e2 = _tangent_basis(d0)
    return replace(problem, state=state, e1=e1, e2=e2)


def pack(problem: BundleProblem) -> np.ndarray:
    """``x`` at the base state (rotation and direction updates zero)."""
    st = problem.state
    x = np.zeros(problem.n_params)
    slots = np.concatenate([np.zeros((st.R.shape[0], 3)), st.C, st.intrinsics], axis=1)
    free = problem.cam_cols >= 0
    x[problem.cam_cols[free]] = slots[free]
    w = x[problem.wand_col0:problem.point_col0].reshape(-1, N_WAND)
    w[:, :3] = st.centers[problem.sample_index]
    if problem.point_index.size:
        x[problem.point_col0:] = st.points[problem.point_index].ravel()
    return x


def _sphere_exp(d0, e1, e2, w) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (n, 3) at updates ``w`` (n, 2) and their derivative (n, 3, 2)."""
    v = w[:, :1] * e1 + w[:, 1:] * e2
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-5
    ts = np.where(small, 1.0, th)
    sinc = np.where(small, 1.0 - th**2 / 6.0, np.sin(ts) / ts)
    dsinc = np.where(small, -1.0 / 3.0 + th**2 / 30.0, (ts * np.cos(ts) - np.sin(ts)) / ts**3)  # sinc'(t) / t
    d = np.cos(th)[:, None] * d0 + sinc[:, None] * v
    E = np.stack([e1, e2], axis=2)  # (n, 3, 2)
    dd = (-sinc[:, None, None] * d0[:, :, None] * w[:, None, :] + sinc[:, None, None] * E
          + dsinc[:, None, None] * v[:, :, None] * w[:, None, :])
    return d, dd


def _unpack(problem: BundleProblem, x: np.ndarray):
    """Per-camera slots (n_cams, 14) and per-used-sample (centre, direction update) from ``x``."""
    st = problem.state
    slots = np.concatenate([np.zeros((st.R.shape[0], 3)), st.C, st.intrinsics], axis=1)
    free = problem.cam_cols >= 0
    slots[free] = x[problem.cam_cols[free]]
    w = x[problem.wand_col0:problem.point_col0].reshape(-1, N_WAND)
    return slots, w[:, :3], w[:, 3:]


def _points_of(problem: BundleProblem, x: np.ndarray) -> np.ndarray:
    """(n_used_points, 3) positions of the used background points at ``x``."""
    return x[problem.point_col0:].reshape(-1, 3)


def state_from_x(problem: BundleProblem, x: np.ndarray) -> BundleState:
    """The state at ``x``: rotation and direction updates applied (the new base state)."""
    st = problem.state
    slots, centers, wd = _unpack(problem, x)
    dR, _ = exp_and_left_jacobian(slots[:, :3])
    R = dR @ st.R
    # re-orthonormalise against rounding drift over many rounds
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    c_all = st.centers.copy()
    d_all = st.directions.copy()
    d, _ = _sphere_exp(st.directions[problem.sample_index], problem.e1, problem.e2, wd)
    c_all[problem.sample_index] = centers
    d_all[problem.sample_index] = d / np.linalg.norm(d, axis=1, keepdims=True)
    p_all = None if st.points is None else st.points.copy()
    if problem.point_index.size:
        p_all[problem.point_index] = _points_of(problem, x)
    return BundleState(R, slots[:, 3:6].copy(), slots[:, 6:].copy(), st.aspect, c_all, d_all, p_all, st.fisheye)


CHUNK_OBS = 20_000  # observations evaluated at once: bounds the temporaries (~100 MB)


def obs_chunks(problem: BundleProblem, size: int = CHUNK_OBS) -> list[tuple[int, int]]:
    """``(lo, hi)`` observation ranges of about ``size``, cut at sample boundaries."""
    n = problem.n_obs
    if n == 0:
        return []
    starts = np.flatnonzero(np.r_[True, problem.obs_sample[1:] != problem.obs_sample[:-1]])
    cuts = [0]
    for target in range(size, n, size):
        c = int(starts[np.searchsorted(starts, target)]) if target <= starts[-1] else n
        if c > cuts[-1]:
            cuts.append(c)
    if cuts[-1] != n:
        cuts.append(n)
    return list(zip(cuts[:-1], cuts[1:]))


@dataclass(frozen=True, eq=False)
class SharedTerms:
    """What every chunk of one evaluation at ``x`` shares: per-camera and per-sample values."""

    slots: np.ndarray  # (n_cams, 14)
    R: np.ndarray  # (n_cams, 3, 3)
    Jl: np.ndarray  # (n_cams, 3, 3)
    centers: np.ndarray  # (n_used, 3)
    d: np.ndarray  # (n_used, 3)
    dd: np.ndarray  # (n_used, 3, 2)
    points: np.ndarray  # (n_used_points, 3)


def shared_terms(problem: BundleProblem, x: np.ndarray) -> SharedTerms:
    """Per-camera and per-sample values at ``x`` (rotations, left Jacobians, wand directions)."""
    st = problem.state
    slots, centers, wd = _unpack(problem, x)
    dR, Jl = exp_and_left_jacobian(slots[:, :3])
    d, dd = _sphere_exp(st.directions[problem.sample_index], problem.e1, problem.e2, wd)
    return SharedTerms(slots, dR @ st.R, Jl, centers, d, dd, _points_of(problem, x))


def wand_planar(problem: BundleProblem, t: SharedTerms, lo: int, hi: int, n_intr: int | None):
    """Planar projection of observations ``lo:hi`` (:func:`wandcal.calib.bundle_planar.planar_projection`).

    Returns ``u, v`` (m, n) and, unless ``n_intr`` is None, ``J`` (8 + n_intr, 2, m, n): columns
    0-2 d/dX_world (d/d wand centre; minus d/d camera centre), 3-5 d/d delta (uninitialised when no
    camera parameter is free), 6-7 d/d the wand's direction update, then the first ``n_intr``
    intrinsic slots (``f, cx, ...``). Rows of masked markers are not zeroed here.
    """
    k, s = problem.obs_cam[lo:hi], problem.obs_sample[lo:hi]
    o = problem.offsets_mm[:, None]
    X = (t.centers.T[:, s], t.d.T[:, s], o)  # the markers c + o d, c and d (3, n)
    u, v, J = planar_projection(problem, t, k, X, problem.marker_radius_mm, n_intr, spare=N_DIR,
                                rotations=problem.n_cam_params > 0)
    if J is None:
        return u, v, None
    dd = t.dd.reshape(-1, 6).T[:, s]  # (6, n): dd[2 c + q] = d d_c / d w_q
    for q in range(2):  # d / d w = (d / d X_world) (d d / d w) o_j
        wq = J[N_GEOM + q]
        np.multiply(J[0], dd[q], out=wq)
        wq += J[1] * dd[2 + q]
        wq += J[2] * dd[4 + q]
        wq *= o
    return u, v, J


def _blocked_camera(J: np.ndarray, cols: slice, n_intr: int, width: int) -> np.ndarray:
    """The blocked camera Jacobian (n, m, 2, width) of planar ``J``: slots 0-2 d/d delta, 3-5
    minus d/dX_world, then the ``n_intr`` intrinsic columns ``cols``, zero beyond."""
    n, m = J.shape[3], J.shape[2]
    Jc = np.zeros((n, m, 2, width))
    Jc[..., 0:3] = J[3:6].transpose(3, 2, 1, 0)
    Jc[..., 3:6] = -J[0:3].transpose(3, 2, 1, 0)
    Jc[..., 6:6 + n_intr] = J[cols].transpose(3, 2, 1, 0)
    return Jc


def _n_intr(problem: BundleProblem, width: int) -> int:
    """Intrinsic slots computed for a camera Jacobian over the first ``width`` slots."""
    return max(0, min(6 + int(problem.n_intrinsics), width) - 6)


def _project(problem: BundleProblem, t: SharedTerms, with_jacobian: bool, lo: int = 0, hi: int | None = None,
             width: int = N_CAM_SLOTS):
    """Predicted pixels (n, m, 2) of observations ``lo:hi`` and, optionally, their derivatives.

    Returns ``uv, (J_cam (n, m, 2, width), J_wand (n, m, 2, 5))``; ``J_cam`` is None when no camera
    parameter is free, else its columns are the first ``width`` camera slots (those the model holds
    zero). The blocked layout of :func:`wand_planar`'s values.

    With ``marker_radius_mm`` = rho > 0 a marker is a sphere, whose image is an ellipse centred
    not on the image of the sphere's centre ``(X, Y) / Z`` but at ``(X, Y) Z / (Z^2 - rho^2)``
    in normalised coordinates (the centre of the conic cut by the sphere's tangent cone; it
    lies farther out by ``rho^2 / Z^2``, ~50 ppm for 10 mm markers at 1.4 m), which is what a
    blob detector's centroid measures. The lens distortion is then applied to that point. A
    fisheye camera's blob is centred on the image of the sphere's centre itself (its lens maps
    angles, and the sphere's cone is round about its axis; tests/calib/test_fisheye_spheres.py).
    """
    hi = problem.n_obs if hi is None else hi
    n_intr = _n_intr(problem, width) if problem.n_cam_params else 0
    u, v, J = wand_planar(problem, t, lo, hi, n_intr if with_jacobian else None)
    uv = np.stack([u.T, v.T], axis=-1)
    if not with_jacobian:
        return uv, None
    Jw = np.ascontiguousarray(J[list(WAND_COLS)].transpose(3, 2, 1, 0))
    i0 = N_GEOM + N_DIR  # wand_planar's intrinsic columns follow its direction columns
    Jc = _blocked_camera(J, slice(i0, i0 + n_intr), n_intr, width) if problem.n_cam_params else None
    return uv, (Jc, Jw)


def _camera_projection(problem: BundleProblem, t: SharedTerms, k: np.ndarray, X: np.ndarray, radius_mm: float,
                       with_jacobian: bool, width: int = N_CAM_SLOTS):
    """Pixels (n, m, 2) of world points ``X`` (n, m, 3) in cameras ``k`` (n,) at ``t``.

    Returns ``uv, None`` without the Jacobian, else ``uv, AR, J_cam``: ``AR`` (n, m, 2, 3) the
    derivative with respect to ``X``, ``J_cam`` (n, m, 2, width) over the first ``width`` camera
    slots (None when no camera parameter is free; the slots the model holds are zero). The
    blocked layout of :func:`wandcal.calib.bundle_planar.planar_projection`'s values.
    """
    n_intr = _n_intr(problem, width) if problem.n_cam_params else 0
    u, v, J = planar_projection(problem, t, k, np.ascontiguousarray(X.transpose(2, 1, 0)), radius_mm,
                                n_intr if with_jacobian else None)
    uv = np.stack([u.T, v.T], axis=-1)
    if not with_jacobian:
        return uv, None
    AR = np.ascontiguousarray(J[0:3].transpose(3, 2, 1, 0))
    if problem.n_cam_params == 0:
        return uv, AR, None
    return uv, AR, _blocked_camera(J, slice(N_GEOM, N_GEOM + n_intr), n_intr, width)


def _prior_residuals(problem: BundleProblem, slots: np.ndarray) -> np.ndarray:
    if problem.n_prior_rows == 0:
        return np.zeros(0)
    return (slots[problem.prior_row_cam, problem.prior_row_slot] - problem.prior_row_value) * problem.prior_row_weight


def _masked_errors(problem: BundleProblem, uv: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """``uv - observed`` (n, m, 2) for observations ``lo:hi``, 0 at the masked markers."""
    err = uv - problem.uv[lo:hi]
    if problem.marker_mask is not None:
        err = np.where(problem.marker_mask[lo:hi, :, None], err, 0.0)
    return err


def reprojection_errors(problem: BundleProblem, x: np.ndarray) -> np.ndarray:
    """Projected minus observed pixels (n_obs, m, 2), evaluated chunk by chunk; 0 where masked."""
    out = np.empty((problem.n_obs, problem.markers_per_view, 2))
    t = shared_terms(problem, x)
    for lo, hi in obs_chunks(problem):
        u, v, _ = wand_planar(problem, t, lo, hi, None)
        np.subtract(u.T, problem.uv[lo:hi, :, 0], out=out[lo:hi, :, 0])
        np.subtract(v.T, problem.uv[lo:hi, :, 1], out=out[lo:hi, :, 1])
        if problem.marker_mask is not None:
            out[lo:hi][~problem.marker_mask[lo:hi]] = 0.0
    return out


def point_jacobian_blocks(problem: BundleProblem, x: np.ndarray, terms: SharedTerms | None = None,
                          with_jacobian: bool = True, width: int = N_CAM_SLOTS):
    """Background-point errors and their Jacobian blocks (all point observations at once).

    Returns ``errors`` (n_point_obs, 2) (projected minus observed, px), ``J_cam`` (n_point_obs,
    2, width) over the first ``width`` camera slots (None when no camera parameter is free) and ``J_point``
    (n_point_obs, 2, 3) over the observation's point; the blocks are None without
    ``with_jacobian``. The points are points (no marker radius).
    """
    n = problem.n_point_obs
    if n == 0:
        return np.zeros((0, 2)), np.zeros((0, 2, width)), np.zeros((0, 2, 3))
    t = shared_terms(problem, x) if terms is None else terms
    X = t.points[problem.pobs_point][:, None, :]
    out = _camera_projection(problem, t, problem.pobs_cam, X, 0.0, with_jacobian, width)
    err = out[0][:, 0] - problem.puv
    if not with_jacobian:
        return err, None, None
    _, AR, Jc = out
    return err, None if Jc is None else Jc[:, 0], AR[:, 0]


def point_errors(problem: BundleProblem, x: np.ndarray) -> np.ndarray:
    """Projected minus observed pixels (n_point_obs, 2) of the background-point observations."""
    return point_jacobian_blocks(problem, x, with_jacobian=False)[0]


def counted_errors(problem: BundleProblem, errors: np.ndarray) -> np.ndarray:
    """The marker errors (n_markers, 2) of ``errors`` (n_obs, m, 2) that count (mask applied)."""
    errors = np.asarray(errors).reshape(problem.n_obs, problem.markers_per_view, 2)
    return errors.reshape(-1, 2) if problem.marker_mask is None else errors[problem.marker_mask]


def residuals(problem: BundleProblem, x: np.ndarray) -> np.ndarray:
    """Residual vector (n_residuals,): wand reprojection errors (px), background-point errors (px),
    then the prior rows."""
    return np.concatenate([reprojection_errors(problem, x).ravel(), point_errors(problem, x).ravel(),
                           prior_residuals(problem, x)])


def _row_columns(problem: BundleProblem) -> np.ndarray:
    """(n_obs, 19) columns of an observation's rows: 14 camera slots (-1 = fixed) + 5 wand."""
    wand = problem.wand_col0 + N_WAND * problem.obs_sample[:, None] + np.arange(N_WAND)
    return np.concatenate([problem.cam_cols[problem.obs_cam], wand], axis=1)


def _assemble(problem: BundleProblem, values: np.ndarray | None, point_values: np.ndarray | None = None
              ) -> sp.csr_matrix:
    """CSR Jacobian (or its pattern of ones when ``values`` is None) from per-row blocks.

    Every one of an observation's 2m rows has the same columns, so the matrix is built row by
    row directly (no COO intermediate): ``values`` is (n_obs, 2m, 19) or None; ``point_values``
    (n_point_obs, 2, 17: 14 camera slots, 3 point coordinates) the background-point rows'.
    """
    cols = _row_columns(problem)  # (n_obs, 19)
    mask = cols >= 0
    n_per_row = mask.sum(axis=1)
    n_obs, n_rows = problem.n_obs, 2 * problem.markers_per_view
    shape = (n_obs, n_rows, cols.shape[1])
    mask6 = np.broadcast_to(mask[:, None, :], shape)
    idx = np.broadcast_to(cols[:, None, :], shape)[mask6]
    data = np.ones(idx.size) if values is None else values[mask6]
    counts = np.repeat(n_per_row, n_rows)
    if problem.n_point_obs:
        pt = problem.point_col0 + 3 * problem.pobs_point[:, None] + np.arange(3)
        pcols = np.concatenate([problem.cam_cols[problem.pobs_cam], pt], axis=1)  # (n_point_obs, 17)
        pmask = np.broadcast_to((pcols >= 0)[:, None, :], (pcols.shape[0], 2, pcols.shape[1]))
        idx = np.concatenate([idx, np.broadcast_to(pcols[:, None, :], pmask.shape)[pmask]])
        data = np.concatenate([data, np.ones(int(pmask.sum())) if values is None else point_values[pmask]])
        counts = np.concatenate([counts, np.repeat((pcols >= 0).sum(axis=1), 2)])
    if problem.n_prior_rows:
        pcols = problem.prior_cols
        idx = np.concatenate([idx, pcols])
        data = np.concatenate([data, problem.prior_row_weight if values is not None else np.ones(pcols.size)])
        counts = np.concatenate([counts, np.ones(pcols.size, dtype=np.int64)])
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return sp.csr_matrix((data, idx.astype(np.int32), indptr.astype(np.int64)),
                         shape=(problem.n_residuals, problem.n_params))


def jacobian_blocks(problem: BundleProblem, x: np.ndarray, lo: int = 0, hi: int | None = None,
                    terms: SharedTerms | None = None, width: int = N_CAM_SLOTS
                    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Reprojection errors and their Jacobian blocks, for observations ``lo:hi``.

    Returns ``errors`` (n, 2m) (projected minus observed, px; A u, A v, B u, ...),
    ``J_cam`` (n, 2m, width) over the first ``width`` camera slots (columns ``cam_cols[obs_cam]``,
    fixed slots included; None when no camera parameter is free) and ``J_wand`` (n, 2m, 5) over the
    observation's sample. ``terms`` (from ``shared_terms(problem, x)``) saves recomputing the
    per-camera and per-sample values when ``x`` is evaluated chunk by chunk. Rows of masked
    markers are zero (errors and derivatives).
    """
    uv, (Jc, Jw) = _project(problem, shared_terms(problem, x) if terms is None else terms, True, lo, hi, width)
    n, n_rows = uv.shape[0], 2 * problem.markers_per_view
    hi = lo + n
    err = _masked_errors(problem, uv, lo, hi).reshape(n, n_rows)
    Jc = None if Jc is None else Jc.reshape(n, n_rows, width)
    Jw = Jw.reshape(n, n_rows, N_WAND)
    if problem.marker_mask is not None:
        m6 = np.repeat(problem.marker_mask[lo:hi], 2, axis=1)[:, :, None]
        Jw = Jw * m6
        Jc = None if Jc is None else Jc * m6
    return err, Jc, Jw


def prior_residuals(problem: BundleProblem, x: np.ndarray) -> np.ndarray:
    """The prior rows (n_prior_rows,): ``(x_slot - value) * weight`` each (module docstring).

    Their derivative is ``weight`` on the slot's column (``problem.prior_cols``).
    """
    slots, _, _ = _unpack(problem, x)
    return _prior_residuals(problem, slots)


def jacobian(problem: BundleProblem, x: np.ndarray) -> sp.csr_matrix:
    """Analytic Jacobian of :func:`residuals` (n_residuals, n_params), CSR."""
    _, Jc, Jw = jacobian_blocks(problem, x)
    if Jc is None:
        Jc = np.zeros((problem.n_obs, 2 * problem.markers_per_view, N_CAM_SLOTS))
    _, Jpc, Jp = point_jacobian_blocks(problem, x)
    if Jpc is None:
        Jpc = np.zeros((problem.n_point_obs, 2, N_CAM_SLOTS))
    return _assemble(problem, np.concatenate([Jc, Jw], axis=2), np.concatenate([Jpc, Jp], axis=2))


def jacobian_sparsity(problem: BundleProblem) -> sp.csr_matrix:
    """Pattern of the Jacobian (ones where an entry may be nonzero), for finite differences."""
    return _assemble(problem, None)
