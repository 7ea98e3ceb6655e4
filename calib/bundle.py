"""Global bundle adjustment of a wand-calibrated rig: all cameras and wand poses at once.

The paper (Fu, Quan, Cai) refines each camera pair alone and chains the pairs over the view
graph, so errors grow along each path. Here every camera's pose and intrinsics and every wand
sample's pose (5 dof: A->C midpoint and direction, with ``|AB|`` and ``|BC|`` fixed, which also
fixes the scale) are refined together by minimising the reprojection error in pixels of every
observed marker, started from the paper's rig (:func:`wandcal.calib.paper.calibrate_paper`). The
reference camera's pose is held fixed: it is the world gauge. A 2-marker wand is the same
5-dof rigid body with its ends A and C alone (``|AC|`` fixed); its views have no B residuals.

Pipeline of :func:`bundle_adjust`:

1. Wand poses from the initial rig (:mod:`wandcal.calib.bundle_init`: the best of the DLT
   triangulation and each camera's own 1-D-object pose); the joint solves start from them.
2. Intrinsics model (``config.intrinsics``): ``"f"`` (one focal, the rest as in the initial
   rig: the paper's model), ``"f+pp"``, ``"f+pp+k2"`` (radial k1, k2), ``"full"`` (+ p1, p2,
   k3), or ``"auto"``: fit them in that order on 80 % of the samples, each from the previous
   one's solution, re-fit the held-out samples' wand poses with the cameras fixed, and keep a
   more complex model only if its held-out noise sigma is lower than the best simpler one's by
   more than ``auto_margin`` (2 %) (``choose_model``). If the rounds below reject anything,
   the choice is made again without the rejected views (outliers pull richer models more), and
   a changed choice restarts the rounds from all the data. A model with distortion is then
   tried camera by camera as OpenCV's fisheye lens (:mod:`wandcal.calib.bundle_family`). ``"fixed"`` holds every intrinsic
   at the initial rig's and refines the poses alone. Known intrinsics
   (:class:`wandcal.calib.priors.IntrinsicsPrior`) add a Gaussian prior row per freed slot to
   every solve that frees the cameras, ``"auto"``'s training fits included.
3. Rounds (``run_rounds``): solve (robust loss); samples still badly fitted get their
   depth-flipped pose tried (``reseed_flipped``); observations whose worst marker error
   exceeds ``max(k sigma, reject_floor_px)`` are flagged, with ``sigma`` the robust noise
   estimate (``noise_sigma``) and ``k`` at least ``reject_k_sigma``, raised with the number of
   markers so that about ``reject_false_flags`` good markers are flagged per round
   (``reject_threshold``); each sample with a flagged observation is diagnosed
   (``diagnose_samples``: its wand pose refitted, cameras fixed, under each explanation): a
   view whose A and C labels are exchanged is repaired and kept, a view with one marker off
   keeps its other two markers (that marker alone is masked), a view off as a whole is
   dropped alone (a 2-marker view has no marker to spare: one end off is a view off);
   undiagnosed samples lose their flagged views; a sample left with fewer than
   two views goes whole. Re-solve until nothing changes (at most ``max_rounds``), then polish
   to full tolerance. Rejected observations and masked markers are not re-admitted.
   Background points (``points=``, :mod:`wandcal.calib.points`) are free 3-D points in every
   solve that frees the cameras; each round rejects, per point, its worst observation over the
   same threshold (``flag_point_outliers``), and a point left with fewer than two views goes.
4. Standard deviations of every camera's parameters from the Jacobian at the optimum
   (:mod:`wandcal.calib.bundle_uncertainty`).

The solver is :func:`wandcal.calib.bundle_solver.levenberg_marquardt` (sparse LM with the Schur
complement), or :func:`scipy.optimize.least_squares` (``solver="scipy"``).

References
----------
.. [1] Fu, Quan, Cai, "Multi-camera calibration based on a freely moving one-dimensional
   object" (its cost (6) is the pairwise refinement this replaces).
.. [2] Triggs, McLauchlan, Hartley, Fitzgibbon, "Bundle adjustment - a modern synthesis", 2000.
.. [3] Hartley & Zisserman, sec. 18.1 (bundle adjustment) and A6.3 (sparse LM).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from wandcal.calib.bundle_init import initial_wand_poses
from wandcal.calib.bundle_problem import MODELS, BundleState, counted_errors
from wandcal.calib.bundle_auto import choice_posed_every_sample, choose_again, choose_model, posed_afresh
from wandcal.calib.bundle_family import (FAMILY_MODELS, choose_family, clearly_fisheye, fisheye_fit, no_radial_pattern,
                                         radial_gain)
from wandcal.calib.bundle_rounds import Fit, Setup, check_coverage, run_rounds
from wandcal.calib.bundle_solver import LOSSES
from wandcal.calib.bundle_uncertainty import camera_covariance, residual_variance
from wandcal.calib.camera import SLOT_NAMES, Camera, Intrinsics, Pose, Rig, Wand, image_center_px
from wandcal.calib.checks import (check_bool, check_choice, check_instance, check_int, check_number, check_positive,
                                 check_wand_markers, describe)
from wandcal.calib.errors import CalibrationError
from wandcal.calib.lens_models import fisheye_like
from wandcal.calib.observations import WandObservations
from wandcal.calib.points import BackgroundPoints, triangulate_points
from wandcal.calib.priors import IntrinsicsPrior

log = logging.getLogger(__name__)

JACOBIANS = ("analytic", "2-point", "3-point")
SOLVERS = ("schur", "scipy")


@dataclass(frozen=True)
class BundleConfig:
    """Settings of :func:`bundle_adjust` (units in the names; defaults suit 0.1-2 px noise).

    intrinsics : ``"auto"`` or one of ``"f"``, ``"f+pp"``, ``"f+pp+k2"``, ``"full"``, or
        ``"fixed"`` (every intrinsic held at the initial rig's, only the poses refined; ``"auto"``
        never picks it), or ``"fisheye"``: every camera as OpenCV's fisheye model (a pinhole
        camera of the initial rig converted by :func:`wandcal.calib.lens_models.fisheye_like`),
        ``f``, pp and ``k1 .. k4`` free (the model ``"full"`` on fisheye cameras). Cameras of the
        initial rig that are fisheye already (known fisheye intrinsics) are fitted as fisheye
        under every model: a model frees the first slots of each camera's own
        (:data:`wandcal.calib.camera.SLOT_NAMES`).
    loss, loss_scale_px : robust loss of :func:`scipy.optimize.least_squares` and its scale
        (``f_scale``) in pixels, applied to every residual coordinate.
    reject : run rejection rounds. max_rounds : solves at most (>= 1).
    reject_k_sigma, reject_floor_px, reject_false_flags : an observation is flagged when its
        worst marker error exceeds ``max(k sigma, reject_floor_px)``; ``sigma`` is the solve's
        robust noise estimate (``noise_sigma``), ``k = max(reject_k_sigma,
        sqrt(2 ln(n_markers / reject_false_flags)))`` with ``n_markers`` the markers in the
        solve: a Gaussian marker error exceeds ``k sigma`` with probability ``exp(-k^2 / 2)``
        (``4e-6`` at 5 sigma), so about ``reject_false_flags`` good markers are flagged per round
        (``wandcal.calib.bundle_rounds.reject_threshold``; ``k`` = 5 up to 134,000 markers, 5.58 at
        2.9 million).
    pp_prior_sigma_frac : principal-point prior sigma as a fraction of the image width (0 = no
        prior); applies to models that free pp. The prior row is ``(cx - cx0) sigma / sigma_pp``
        with ``sigma`` the current pixel-noise estimate, a Gaussian prior of ``sigma_pp`` px.
    holdout_fraction, auto_margin : ``"auto"``: share of samples held out, and the relative
        held-out improvement a more complex model must bring.
    auto_max_samples : ``"auto"`` chooses on a random subset of at most this many samples (the
        choice needs far fewer samples than the calibration; it bounds the cost on large rigs).
    solver : ``"schur"`` (:func:`wandcal.calib.bundle_solver.levenberg_marquardt`: exact sparse steps by
        the Schur complement) or ``"scipy"`` (:func:`scipy.optimize.least_squares`, ``trf``,
        ``x_scale="jac"``, LSMR steps: slower to converge, kept as a cross-check).
    jacobian : ``"scipy"`` only: ``"analytic"``, or finite differences ``"2-point"``/``"3-point"``
        over the sparsity pattern (``jac_sparsity``).
    ftol, xtol : relative cost decrease and relative step size that end a solve.
    gtol, max_nfev : ``"scipy"`` only: least_squares' gradient tolerance and evaluation limit.
    max_iterations : ``"schur"`` only: accepted steps per solve at most.
    min_samples_per_camera : a camera must keep this many observed samples.
    seed : seeds the held-out split and the ``auto_max_samples`` subset.
    marker_diameter_mm : diameter of the wand's spherical markers (mm, >= 0). The centre of a
        sphere's image lies ``rho^2 / Z^2`` farther from the principal point than the image of
        its centre (rho its radius, Z its depth; :func:`wandcal.calib.bundle_problem._project`), which a
        blob centroid measures: ignored, it shrinks the rig by about that much (-49 ppm for 14 mm
        markers at 1.4-3.8 m on ci-small renders: 0.18-0.20 mm at the farthest camera). That is
        a pinhole camera's; behind a fisheye lens (which maps angles, and the sphere's cone is
        round about its axis) the blob is centred on the image of the sphere's centre, and no
        offset is predicted there (tests/calib/test_fisheye_spheres.py). 0 (default) treats
        the markers as points: right for observations that are projections of the markers'
        centres (e.g. a renderer's ground truth).
    """

    intrinsics: str = "auto"
    loss: str = "soft_l1"
    loss_scale_px: float = 1.0
    reject: bool = True
    max_rounds: int = 5
    reject_k_sigma: float = 5.0
    reject_floor_px: float = 2.0
    reject_false_flags: float = 0.5
    pp_prior_sigma_frac: float = 0.05
    holdout_fraction: float = 0.2
    auto_margin: float = 0.02
    auto_max_samples: int = 4000
    solver: str = "schur"
    jacobian: str = "analytic"
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    max_nfev: int = 200
    max_iterations: int = 100
    min_samples_per_camera: int = 5
    seed: int = 0
    marker_diameter_mm: float = 0.0

    def __post_init__(self):
        set_ = object.__setattr__
        check_choice(self.intrinsics, "intrinsics", ("auto", "fixed", "fisheye", *MODELS))
        check_choice(self.loss, "loss", LOSSES)
        check_choice(self.solver, "solver", SOLVERS)
        check_choice(self.jacobian, "jacobian", JACOBIANS)
        for name in ("loss_scale_px", "reject_k_sigma", "reject_false_flags", "ftol", "xtol", "gtol"):
            set_(self, name, check_positive(getattr(self, name), name))
        set_(self, "reject", check_bool(self.reject, "reject"))
        for name, lo in (("max_rounds", 1), ("max_nfev", 1), ("max_iterations", 1), ("min_samples_per_camera", 2),
                         ("auto_max_samples", 10), ("seed", 0)):
            set_(self, name, check_int(getattr(self, name), name, ge=lo))
        for name in ("reject_floor_px", "pp_prior_sigma_frac", "auto_margin", "marker_diameter_mm"):
            set_(self, name, check_number(getattr(self, name), name, ge=0))
        set_(self, "holdout_fraction", check_number(self.holdout_fraction, "holdout_fraction", gt=0, lt=1))


@dataclass(frozen=True, eq=False)
class BundleResult:
    """Result of :func:`bundle_adjust`.

    rig : the refined rig, in the initial rig's world frame, the reference camera's pose kept.
    model : the intrinsics model used (``"auto"`` resolved).
    rejected : one dict per dropped observation, in order: ``camera``, ``frame``,
        ``residual_px`` (its worst marker error when dropped; NaN for ``"no initial pose"``),
        ``reason`` (``"swapped"``: its A and C labels were exchanged; repaired and kept;
        ``"marker"``: one marker off, named by the extra key ``marker`` (``"A"``, ``"B"``,
        ``"C"``, in the view's order after any repair listed before it; never B, and never on a
        2-marker wand, whose views are whole or dropped): that marker alone is
        left out, the view's other two markers kept; ``"observation"``: this camera's view
        alone dropped; ``"sample"``: the sample kept fewer than two good cameras, so its other
        views went; ``"no initial pose"``: the initial rig could not triangulate it),
        ``threshold_px`` and ``round``.
    uncertainties : ``{camera: {...}}`` standard deviations: ``f_px``, ``cx_px``, ``cy_px``,
        ``k1`` .. ``k3`` (0 where the model holds the parameter fixed), ``rotation_deg``
        (``sqrt(trace)`` of the rotation covariance, the RMS rotation error),
        ``rotation_axes_deg`` (about the camera's x, y, z: ``R_true = exp([e]x) R``),
        ``position_mm`` (``sqrt(trace)`` of the camera-centre covariance) and
        ``position_axes_mm`` (world x, y, z); all 0 for the reference camera's pose.
    costs : robust cost (least_squares' ``cost``: ``0.5 f_scale^2 sum rho``, plus the prior)
        after every accepted iteration of the final rounds, the first being each round's start;
        with ``solver="scipy"`` one per Jacobian evaluation (analytic) or per round (finite
        differences).
    rounds : one dict per round: ``model``, ``initial_cost``, ``cost``, ``n_iterations``,
        ``n_observations``, ``sigma_px``, ``n_rejected``, ``n_flipped`` (samples moved to their
        depth-flipped pose, see ``reseed_flipped``), ``status``.
    model_scores : ``{model: held-out sigma px}`` when ``"auto"`` chose (else empty).
    model_tests : ``"auto"``'s score test at ``f``'s training fit, ``{model: {"chi2", "dof",
        "limit", "camera", "camera_chi2", "camera_dof", "camera_limit"}}``
        (:meth:`wandcal.calib.bundle_score.ScoreTest.summary`): where every statistic is within
        its limit only ``f`` is fitted (empty: not tested, e.g. a single LED). Where the test
        failed before ``f``'s fit had converged (its first few steps), the statistics are those
        of that fit.
    n_samples_used : samples in the final solve. n_observations : camera views in it (a view
        with a masked marker counts).
    wand_points : (n_samples, 3, 3) A, B, C (mm, world) per sample of ``obs``, NaN if unused
        (B NaN throughout for a 2-marker wand).
    sigma_px : pixel-noise estimate of the final solve (``noise_sigma``: the residuals' mean
        square within 4 sigma, corrected for the parameters fitted). reproj_rms_px : RMS marker
        error (px) over the markers in the final solve.
    success : every solve ended by a tolerance, not by its iteration limit. message : a summary.
    intrinsics_prior : the known-intrinsics prior used, ``{camera: {slot: {"value", "sigma",
        "free"}}}`` over the slots with a finite sigma (``free``: the final model freed the
        slot, so the prior acted on it); empty without a prior
        (:meth:`wandcal.calib.priors.IntrinsicsPrior.summary`).
    points_mm : (n_points, 3) the background points' world positions (mm), in the order of the
        ``points`` given (its ``point_ids``), NaN for a point not in the final solve (seen by
        fewer than two cameras, not triangulated, or left with fewer than two views); (0, 3)
        without points. n_points_used : points in the final solve; n_points_unused : the others.
    point_stats : ``{camera: {"n_observations", "reproj_rms_px"}}`` over the background-point
        observations in the final solve (RMS NaN for a camera with none); empty without points.
    rejected_points : one dict per rejected background-point observation, in order:
        ``camera``, ``point`` (its id), ``residual_px`` (its error when rejected), ``reason``
        (``"observation"``: this view off; ``"point"``: the point kept fewer than two views, so
        its other views went; ``"no initial position"``: the initial rig triangulates the point
        nowhere or behind a camera that sees it, round 0), ``threshold_px`` and ``round``
        (:func:`wandcal.calib.points.without_rejected_points` applies them).
    lens_families : ``"auto"``'s lens family per camera (:func:`wandcal.calib.bundle_family.choose_family`:
        ``{camera: {"pinhole_px", "fisheye_px", "mixed_px", "model"}}``, held-out RMS; ``"radial_gain"``
        instead of the fisheye fit's where no camera's residuals hold a radial pattern), empty when
        not tried (the model needs no distortion, a single LED, or ``intrinsics`` not ``"auto"``).
    timings_s : seconds spent on each part: ``wand_poses`` (the starting wand poses), ``model_choice`` (``"auto"``'s fits, 0 otherwise), ``rounds``
        (the solves and rejections), ``uncertainty``.
    """

    rig: Rig
    model: str
    rejected: tuple
    uncertainties: dict
    costs: tuple
    rounds: tuple
    model_scores: dict
    n_samples_used: int
    n_observations: int
    wand_points: np.ndarray
    sigma_px: float
    reproj_rms_px: float
    success: bool
    message: str = field(default="")
    intrinsics_prior: dict = field(default_factory=dict)
    points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    n_points_used: int = 0
    n_points_unused: int = 0
    point_stats: dict = field(default_factory=dict)
    rejected_points: tuple = ()
    timings_s: dict = field(default_factory=dict)
    lens_families: dict = field(default_factory=dict)
    model_tests: dict = field(default_factory=dict)


def _intrinsics_of(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """``(n_cams, 8)`` intrinsic slots (``f, cx, cy`` and each camera model's ``dist``,
    :attr:`wandcal.calib.camera.Intrinsics.slots`; f = mean focal) and ``(n_cams, 2)`` aspect."""
    cams = rig.cameras
    f = np.array([c.intrinsics.f_px for c in cams])
    intr = np.stack([c.intrinsics.slots for c in cams])
    return intr, np.stack([[c.intrinsics.fx, c.intrinsics.fy] for c in cams]) / f[:, None]


def _initial_state(initial: Rig, centers: np.ndarray, directions: np.ndarray,
                   points: np.ndarray | None = None) -> BundleState:
    """State from the initial rig's cameras, starting wand poses (n_samples, 3) each and
    background points (n_points, 3) or None."""
    R = np.stack([c.pose.R for c in initial.cameras])
    C = np.stack([c.pose.center for c in initial.cameras])
    intr, aspect = _intrinsics_of(initial)
    fisheye = np.array([c.intrinsics.is_fisheye for c in initial.cameras])
    return BundleState(R, C, intr, aspect, centers, directions, points, fisheye if fisheye.any() else None)


def _uncertainties(setup: Setup, fit: Fit, s2: float) -> dict:
    """Per-camera standard deviations from the camera covariance (see :class:`BundleResult`)."""
    cov = camera_covariance(fit.problem, fit.x, s2)
    cols = fit.problem.cam_cols
    out = {}
    for k, name in enumerate(setup.names):
        def sd(slot):
            c = cols[k, slot]
            return float(np.sqrt(max(cov[c, c], 0.0))) if c >= 0 else 0.0

        def block(slots):  # a held slot (the reference's pose, a single LED's scale coordinate) has none
            c = cols[k, slots]
            free = c >= 0
            axes = np.zeros(3)
            if not free.any():
                return axes, 0.0
            b = cov[np.ix_(c[free], c[free])]
            axes[free] = np.sqrt(np.clip(np.diag(b), 0.0, None))
            return axes, float(np.sqrt(max(np.trace(b), 0.0)))

        rot_axes, rot = block([0, 1, 2])
        pos_axes, pos = block([3, 4, 5])
        d = dict(f_px=sd(6) * float(np.mean(fit.state.aspect[k])), cx_px=sd(7), cy_px=sd(8))
        model = "fisheye" if fit.state.fisheye_mask[k] else "pinhole"
        for i, pname in enumerate(SLOT_NAMES[model][3:]):
            d[pname] = sd(9 + i)
        d.update(rotation_deg=float(np.degrees(rot)), rotation_axes_deg=tuple(np.degrees(rot_axes).tolist()),
                 position_mm=pos, position_axes_mm=tuple(pos_axes.tolist()))
        out[name] = d
    return out


def _rig_from_state(initial: Rig, state: BundleState, reference: int, n_views=None) -> Rig:
    """The rig of ``state``; CalibrationError naming the cameras whose focal length the solve
    drove to zero or below (a camera too weakly seen for the fit: its views cannot hold it),
    ``n_views`` (per camera) saying how many views it had."""
    f_all = state.intrinsics[:, 0]
    lost = [k for k in range(len(initial.cameras)) if not (np.isfinite(f_all[k]) and f_all[k] > 0)]
    if lost:
        words = ", ".join(f"{initial.cameras[k].name} (focal {f_all[k]:.0f} px"
                          + ("" if n_views is None else f", {int(n_views[k])} wand views") + ")" for k in lost)
        raise CalibrationError(f"the bundle adjustment lost camera(s) {words}: too few or too poorly spread wand "
                               "samples to hold them; record more frames in which they see the wand, or calibrate "
                               "without them")
    cams = []
    fisheye = state.fisheye_mask
    for k, cam in enumerate(initial.cameras):
        intr = Intrinsics.from_slots(state.intrinsics[k], state.aspect[k], "fisheye" if fisheye[k] else "pinhole")
        if k == reference:
            pose = cam.pose
        else:
            pose = Pose(state.R[k], -state.R[k] @ state.C[k])
        cams.append(Camera(cam.name, cam.width, cam.height, intr, pose))
    return Rig(tuple(cams), initial.world_frame)


def scale_hold(rig: Rig, reference: int) -> tuple:
    """``(camera, axis)``: the centre coordinate a single LED's bundle adjustment holds, which
    fixes its scale (nothing else does): of the camera farthest from the reference, the axis of
    its largest offset from it, so that the held coordinate is far from zero."""
    centers = np.stack([c.pose.center for c in rig.cameras])
    offsets = centers - centers[reference]
    far = int(np.argmax(np.linalg.norm(offsets, axis=1)))
    if far == reference or not np.any(offsets[far]):
        raise CalibrationError("bundle adjustment of a single LED: every camera has the reference's centre; "
                               "the start placed no baseline")
    return far, int(np.argmax(np.abs(offsets[far])))


def _resolve_reference(initial: Rig, reference: str | None) -> int:
    names = initial.names
    if reference is not None:
        if reference not in names:
            raise ValueError(f"reference camera {reference!r} is not in the initial rig (cameras: {', '.join(names)})")
        return names.index(reference)
    frame = initial.world_frame
    if isinstance(frame, str) and frame.startswith("camera:") and frame[len("camera:"):] in names:
        return names.index(frame[len("camera:"):])
    return 0


def bundle_adjust(obs: WandObservations, initial: Rig, wand: Wand, config: BundleConfig | None = None,
                  reference: str | None = None, *, intrinsics_prior: IntrinsicsPrior | None = None,
                  points=None) -> BundleResult:
    """Refine every camera and every wand pose together by minimising the reprojection error.

    Parameters
    ----------
    obs : WandObservations
        Ordered A, B, C pixels ``(n_cams, n_samples, 3, 2)``, NaN where unseen (B throughout for
        a 2-marker wand). Only views with every marker of the wand count; cameras of ``obs`` not
        in ``initial`` are ignored.
    initial : Rig
        Starting rig (e.g. :func:`wandcal.calib.paper.calibrate_paper`'s ``.rig``); its world frame is
        the result's. Parameters the model does not free keep its values.
    wand : Wand
        ``|AB|`` and ``|BC|`` (mm), or a 2-marker wand's ``|AC|``, held fixed: they set the
        scale. Its markers must be those of ``obs``.
    config : BundleConfig, optional
    reference : str, optional
        Camera whose pose stays fixed (the world gauge). Default: the camera named by
        ``initial.world_frame`` (``"camera:<name>"``), else the rig's first camera.
    intrinsics_prior : IntrinsicsPrior, optional
        Known intrinsics, one row per camera of ``initial`` in its order: a Gaussian prior on
        every slot the model frees and the prior gives a finite sigma (row ``(x_slot - value)
        sigma_px / sigma``), in every solve that frees the cameras (``"auto"``'s training fits
        included; its held-out score stays the wand's reprojection error). A camera whose prior
        has a principal point gets no image-centre pp prior. ``initial`` should already hold
        the known values (the prior is only the penalty).
    points : BackgroundPoints, optional
        Static background points: each point seen by two or more rig cameras becomes three free
        world coordinates (mm), started by :func:`wandcal.calib.points.triangulate_points` from
        ``initial`` and eliminated like the wand samples; its observations' errors enter every
        solve that frees the cameras under the wand's loss and noise model, and are rejected
        over the wand's threshold (``BundleResult.rejected_points``). ``"auto"`` scores on held-out
        wand samples only. Observations by cameras not in ``initial`` are ignored.

    Returns
    -------
    BundleResult

    Raises
    ------
    ValueError
        Bad argument types, a rig camera missing from ``obs``, an unknown reference, a wand
        whose markers are not those of ``obs``.
    CalibrationError
        A camera sees fewer than ``min_samples_per_camera`` usable samples (at the start or
        after rejection).

    Notes
    -----
    See the module docstring for the pipeline. Time and memory are linear in the number of
    observations (evaluated in chunks of ``wandcal.calib.bundle_problem.CHUNK_OBS``) plus a dense
    reduced camera system (``n_cam_params`` square, at most 14 per camera); the Jacobian is
    never formed densely. Time and peak memory for rings of 2 to 48 cameras are measured by
    ``wandcal bench scale``.
    """
    config = config or BundleConfig()
    check_instance(obs, WandObservations, "obs")
    if not isinstance(initial, Rig) or not initial.cameras:
        raise ValueError(f"initial must be a Rig with cameras, got {describe(initial)}")
    check_wand_markers(check_instance(wand, Wand, "wand"), obs.marker_names)
    check_instance(config, BundleConfig, "config")
    names = tuple(initial.names)
    if intrinsics_prior is not None:
        check_instance(intrinsics_prior, IntrinsicsPrior, "intrinsics_prior")
        if intrinsics_prior.n_cams != len(names) or (intrinsics_prior.camera_names is not None
                                                     and intrinsics_prior.camera_names != names):
            got = intrinsics_prior.camera_names or f"{intrinsics_prior.n_cams} rows"
            raise ValueError(f"intrinsics_prior must have one row per initial rig camera ({', '.join(names)}), "
                             f"got {got}")
    bg = None
    if points is not None:
        check_instance(points, BackgroundPoints, "points")
        others = [n for n in points.camera_names if n not in names]
        if others:
            log.info("bundle: background points of cameras %s (not in the initial rig) are ignored", ", ".join(others))
        bg = points.in_camera_order(names)
    missing = [n for n in names if n not in obs.camera_names]
    if missing:
        raise ValueError(f"initial rig cameras {', '.join(missing)} have no observations "
                         f"(observed cameras: {', '.join(obs.camera_names)})")
    extra = [n for n in obs.camera_names if n not in names]
    if extra:
        log.info("bundle: cameras %s are not in the initial rig and are ignored", ", ".join(extra))
    ref = _resolve_reference(initial, reference)
    if config.intrinsics == "fisheye":
        pinhole = [c.name for c in initial.cameras if not c.intrinsics.is_fisheye]
        if intrinsics_prior is not None and pinhole:
            raise ValueError(f"intrinsics 'fisheye' with known pinhole intrinsics (cameras {', '.join(pinhole)}): "
                             "their profile's distortion terms are not the fisheye model's; give fisheye "
                             "intrinsics, or fit them as pinhole cameras")
        initial = Rig(tuple(fisheye_like(c) for c in initial.cameras), initial.world_frame)
    order = [obs.index(n) for n in names]
    uv = np.asarray(obs.uv[order], dtype=np.float64)
    markers = np.zeros(uv.shape[:3], dtype=bool)
    markers[..., list(wand.marker_index)] = True  # B does not count on a 2-marker wand
    setup = Setup(names, obs.frames, uv, wand, ref,
                  np.array([image_center_px(c.width, c.height) for c in initial.cameras]),
                  np.array([c.width for c in initial.cameras], dtype=np.float64),
                  _intrinsics_of(initial)[0], config, markers, intrinsics_prior,
                  scale_hold=scale_hold(initial, ref) if wand.is_led else None)
    points_start, rejected_points = None, []
    if bg is not None:
        points_start = triangulate_points(initial, bg)
        two_views = bg.views_per_point() >= 2
        posed = np.all(np.isfinite(points_start), axis=1)
        for k, cam in enumerate(initial.cameras):  # a start behind a camera that sees it is no start
            mine = bg.cam == k
            depth = (points_start[bg.point[mine]] - cam.pose.center) @ cam.pose.R[2]
            posed[bg.point[mine][~(depth > 0)]] = False
        for i in np.flatnonzero((two_views & ~posed)[bg.point]):
            rejected_points.append(dict(camera=names[int(bg.cam[i])], point=bg.point_ids[int(bg.point[i])],
                                        residual_px=float("nan"), reason="no initial position",
                                        threshold_px=float("nan"), round=0))
        setup = replace(setup, points=bg, point_keep=(two_views & posed)[bg.point])

    clock = {"t": time.perf_counter()}
    timings = {"wand_poses": 0.0, "model_choice": 0.0, "rounds": 0.0, "uncertainty": 0.0}

    def lap(part: str) -> None:
        now = time.perf_counter()
        timings[part] += now - clock["t"]
        clock["t"] = now

    seen = obs.subset(names).seen()
    two = seen.sum(axis=0) >= 2
    centers, directions = initial_wand_poses(initial, obs, wand, config.loss, config.loss_scale_px)
    posed = np.all(np.isfinite(centers), axis=1)
    state = _initial_state(initial, centers, directions, points_start)
    rejected = []
    for s in np.flatnonzero(two & ~posed):
        for k in np.flatnonzero(seen[:, s]):
            rejected.append(dict(camera=names[k], frame=int(obs.frames[s]), residual_px=float("nan"),
                                 reason="no initial pose", threshold_px=float("nan"), round=0))
    keep = seen & (two & posed)[None, :]
    check_coverage(keep, names, config, "bundle adjustment")

    sigma = config.loss_scale_px
    # no wand-only solve before the cameras are freed: the joint solves start from the candidates
    # (measured on the 24-camera x 5000 ring from the paper's start: with 10, 3 or 0 wand-only
    # steps the joint solves took the same 5 + 3 steps, the rig within 1.3e-8 % focal, 2.4e-7 mm)
    lap("wand_poses")
    scores, families, tests = {}, {}, {}
    if config.intrinsics == "auto":
        probe = {}  # the all-fisheye fit made after f+pp+k2, where the lenses need distortion

        def after_mid(fit, heldout):
            probe["gain"] = radial_gain(fit)
            if no_radial_pattern(probe["gain"]):  # no pattern a fisheye lens could take up: no probe
                return False
            st, sig, rms = heldout()
            probe["fit"] = fisheye_fit(setup, st, keep, sig)
            return clearly_fisheye(setup, MODELS[2], probe["fit"], rms)

        model, scores, chosen, sigma, rms, tests = choose_model(setup, state, keep, sigma, after_mid=after_mid)
        chosen, model, families = choose_family(setup, chosen, keep, sigma, model, rms, fish_fit=probe.get("fit"),
                                                gain=probe.get("gain"))
        # a changed lens family starts the rounds from its own fit, every sample re-posed there; lenses
        # that need distortion from the choice's cameras, every sample posed afresh (posed_afresh); a
        # simpler model from the choice's state where its fits posed every sample (a small session:
        # its first round then starts nearer its minimum; where the fits saw a thinned subset, the
        # other samples' poses belong to the start's cameras, and starting there cost the rounds a
        # step, so those start from the start)
        if chosen.fisheye_mask.any():
            state = chosen
        elif model in FAMILY_MODELS and np.all(chosen.intrinsics[:, 0] > 0):  # (a lost focal: the rounds say so)
            state = posed_afresh(_rig_from_state(initial, chosen, ref), obs, wand, config, chosen, state)
        elif np.all(chosen.intrinsics[:, 0] > 0) and choice_posed_every_sample(config, keep):
            state = chosen  # its training fit and held-out re-fit posed every sample under its cameras
        lap("model_choice")
    else:
        model = "full" if config.intrinsics == "fisheye" else config.intrinsics
    result = run_rounds(setup, state, model, keep, sigma)
    lap("rounds")
    if (config.intrinsics == "auto" and choose_again(len(result.rejected), int(result.keep.sum()))
            and not state.fisheye_mask.any()):
        # outliers pull every model's training fit, and richer intrinsics absorb part of the
        # pull: choose again without them, and if the choice changes, redo the rounds (and
        # the rejections) with the new model from all the data
        model2, scores, state2, sigma2, _, tests = choose_model(replace(setup, uv=result.uv, marker_mask=result.marker_mask,
                                                                 point_keep=result.point_keep),
                                                         result.state, result.keep, result.sigma_px)
        lap("model_choice")
        if model2 != model:
            log.info("auto intrinsics: without the rejected views the choice is %s, not %s: rounds again",
                     model2, model)
            model = model2
            result = run_rounds(setup, state2, model, keep, sigma2)
            lap("rounds")
    fit, state, sigma = result.fit, result.state, result.sigma_px
    rejected.extend(result.rejected)
    rounds, costs, converged = result.rounds, result.costs, result.converged

    p = fit.problem
    r_obs = counted_errors(p, fit.errors)  # (n_markers, 2): the masked markers left out
    r_all = np.concatenate([r_obs, fit.point_errors]) if p.n_point_obs else r_obs
    s2 = residual_variance(config.loss, r_all, config.loss_scale_px, p.n_params)
    unc = _uncertainties(setup, fit, s2)
    lap("uncertainty")
    pts = np.full((obs.n_samples, 3, 3), np.nan)
    pts[p.sample_index] = wand.marker_points(state.centers[p.sample_index], state.directions[p.sample_index])
    rms = float(np.sqrt(np.mean(np.sum(r_obs**2, axis=1)))) if p.n_obs else float("nan")
    msg = (f"model {model}, {len(rounds)} round(s), {p.sample_index.size} samples, {p.n_obs} views, "
           f"{len(rejected)} rejected, sigma {sigma:.3f} px, RMS {rms:.3f} px")
    points_mm, point_stats = np.zeros((0, 3)), {}
    if bg is not None:
        points_mm = np.full((bg.n_points, 3), np.nan)
        points_mm[p.point_index] = state.points[p.point_index]
        d = np.linalg.norm(fit.point_errors, axis=1)
        for k, name in enumerate(names):
            e = d[p.pobs_cam == k]
            point_stats[name] = dict(n_observations=int(e.size),
                                     reproj_rms_px=float(np.sqrt(np.mean(e**2))) if e.size else float("nan"))
        prms = float(np.sqrt(np.mean(d**2))) if d.size else float("nan")
        msg += (f"; {p.point_index.size} of {bg.n_points} background points, {p.n_point_obs} views, "
                f"{len(rejected_points) + len(result.rejected_points)} rejected, RMS {prms:.3f} px")
    if not converged:
        msg += "; a solve stopped at its iteration limit before converging"
    log.info("bundle: %s", msg)
    prior_summary = {}
    if intrinsics_prior is not None:
        prior_summary = replace(intrinsics_prior, camera_names=names).summary(p.cam_cols[:, 6:] >= 0)
    n_views = np.bincount(p.obs_cam, minlength=len(initial.cameras))
    if config.intrinsics == "fisheye" or (families and all(v["model"] == "fisheye" for v in families.values())):
        model = "fisheye"
    return BundleResult(rig=_rig_from_state(initial, state, ref, n_views), model=model, rejected=tuple(rejected),
                        uncertainties=unc, costs=tuple(costs), rounds=tuple(rounds), model_scores=dict(scores),
                        n_samples_used=int(p.sample_index.size), n_observations=p.n_obs, wand_points=pts,
                        sigma_px=float(sigma), reproj_rms_px=rms, success=bool(converged), message=msg,
                        intrinsics_prior=prior_summary, points_mm=points_mm, n_points_used=int(p.point_index.size),
                        n_points_unused=int(bg.n_points - p.point_index.size) if bg is not None else 0,
                        point_stats=point_stats, rejected_points=tuple(rejected_points + list(result.rejected_points)),
                        timings_s=timings, lens_families=families, model_tests=tests)
