"""Calibration of one camera pair by the paper's method (Fu, Quan, Cai, sec. 3).

8-point F -> Hartley focal lengths (or, when degenerate, a field-of-view search) -> essential
decomposition -> wand-length scale -> Levenberg-Marquardt on cost (6) (:mod:`wandcal.calib.cost6`:
its residuals and analytic Jacobian; :mod:`wandcal.calib.levmar`: the solver).

A 2-marker wand (ends A and C, no B) takes the same steps over its two ends: the 8-point fit
needs 4 samples, the scale comes from ``|AC|``, and of cost (6) the terms that exist without B
remain, ``g3 = |AC| - L`` and the epipolar ``g5``; ``g1``, ``g2`` (``|AB|``, ``|BC|``) and the
collinearity ``g4`` need B. What the length terms lose (they no longer fix where along the
wand B's ray meets it) the bundle adjustment, started from this, does not need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import CameraSpec, Intrinsics, Pose, Wand, image_center_px
from wandcal.calib.checks import check_instance, check_int, check_number
from wandcal.calib.cost6 import _cost6, _pair_pixels, cost6_jacobian
from wandcal.calib.errors import CalibrationError
from wandcal.calib.essential import decompose_essential_points, essential_from_fundamental, scale_from_points
from wandcal.calib.focal import FocalEstimate, focal_given_other, focal_hartley
from wandcal.calib.fundamental import fundamental_8point, fundamental_ransac
from wandcal.calib.levmar import levenberg_marquardt
from wandcal.calib.projection import normalize_pixels
from wandcal.calib.rotations import rotvec_from_matrix


def focal_from_fov(width_px: int, fov_deg: float) -> float:
    """Focal length (px) of a horizontal field of view."""
    return width_px / (2.0 * np.tan(np.radians(fov_deg) / 2.0))


@dataclass(frozen=True, eq=False)
class PairResult:
    """A calibrated pair: ``j_from_i`` pose (mm), focal lengths (px), cost (6) at the optimum
    (:func:`calibrate_pair` with ``n_refine`` 0: on the scored samples, scaled to all of them)."""

    f_i: float
    f_j: float
    j_from_i: Pose
    cost: float
    focal_source: str
    hartley: FocalEstimate
    inlier_samples: np.ndarray


def refine_cost6(f_i: float, f_j: float, j_from_i: Pose, c_i, c_j, wand: Wand,
                 rho1: float = 1500.0, rho2: float = 1.0, max_nfev: int = 2000,
                 tol: float = 1e-14, hold: tuple = (False, False)) -> tuple[float, float, Pose, float]:
    """Levenberg-Marquardt on cost (6) from a start; returns ``(f_i, f_j, pose, cost)``.

    The solver is :func:`wandcal.calib.levmar.levenberg_marquardt` (Marquardt-scaled), each
    evaluation's triangulation reused by the Jacobian at the same point and by the final
    cheirality test. ``tol`` is its ``ftol``, ``xtol`` and ``gtol``: 1e-14 polishes to the
    rounding floor, 1e-8 leaves the cost within ~1e-11 of it (tests/calib/test_levmar.py). ``hold``: ``(hold f_i, hold
    f_j)``, a held focal keeps its start (a camera of known intrinsics). The Jacobian is
    :func:`wandcal.calib.cost6.cost6_jacobian` (finite differences cost 9 evaluations of the
    residuals per linearisation).
    """
    x0 = np.concatenate([[f_i, f_j], rotvec_from_matrix(j_from_i.R), j_from_i.t])
    free = np.array([not hold[0], not hold[1]] + [True] * 6)
    pixels = _pair_pixels(c_i, c_j)

    def full(z):
        x = x0.copy()
        x[free] = z
        return x

    def evaluate(z):
        return _cost6(full(z), c_i, c_j, wand, rho1, rho2, pixels)

    def jacobian(z, dlt):
        J = cost6_jacobian(full(z), c_i, c_j, wand, rho1, rho2, dlt=dlt)
        return J if free.all() else J[:, free]

    res = levenberg_marquardt(evaluate, jacobian, x0[free], ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev)
    x = full(res.x)
    if not np.all(np.isfinite(x)) or x[0] <= 0 or x[1] <= 0:
        raise CalibrationError("cost (6) refinement diverged")
    pose = Pose(res.aux.R, x[5:8])  # R(rvec) as its last evaluation computed it
    return float(x[0]), float(x[1]), _in_front(pose, res.aux.points), res.sum_sq


def _in_front(j_from_i: Pose, points: np.ndarray) -> Pose:
    """``j_from_i``, or its twin ``(R, -t)`` when the triangulated ``points`` (n, 3, camera i's
    frame) lie behind both cameras: cost (6) cannot tell them apart (``X -> -X`` images alike
    and keeps every length), and a refinement can end in the twin (a 2-marker pair refined from
    a field-of-view start did: its third camera came out mirrored through the first)."""
    X = np.asarray(points, dtype=np.float64)
    X = X[np.all(np.isfinite(X), axis=1)]
    if X.shape[0] == 0:
        return j_from_i
    behind_i = np.median(X[:, 2]) < 0
    behind_j = np.median(X @ j_from_i.R[2] + j_from_i.t[2]) < 0
    if behind_i and behind_j:
        return Pose(j_from_i.R, -j_from_i.t)
    return j_from_i


def _centred(uv: np.ndarray, spec: CameraSpec, known: Intrinsics | None) -> np.ndarray:
    """Pixels about the principal point: the image centre's (the paper's assumption), or for a
    camera of known intrinsics its undistorted pixels in an ideal camera of focal ``f_px``."""
    if known is None:
        return uv - image_center_px(spec.width, spec.height)
    check_instance(known, Intrinsics, f"known intrinsics of camera {spec.name}")
    return known.f_px * normalize_pixels(uv, known)


def _start_from_focal(F: np.ndarray, f_i: float, f_j: float, c_i, c_j, wand: Wand) -> Pose:
    E = essential_from_fundamental(F, np.diag([f_i, f_i, 1.0]), np.diag([f_j, f_j, 1.0]))
    y_i, y_j = c_i / f_i, c_j / f_j
    R, t, _, X = decompose_essential_points(E, y_i.reshape(-1, 2), y_j.reshape(-1, 2))
    lam = scale_from_points(X.reshape(y_i.shape[0], -1, 3), wand.ac_mm)
    return Pose(R, lam * t)


DEGENERATE_HARTLEY_AFTER = 2
"""Where a pair is degenerate for Hartley's formula (the optical axes nearly meet: the focal it
gives can be anything) but the focal is plausible, the field-of-view grid's middle this many are
tried before it. Measured on ``wandcal bench scale``'s 6-camera ring (every pair aimed at one
point): Hartley's 345 px for lenses of ~800 took 16 evaluations of cost (6) to the minimum, the
grid's 70 and 80 deg 7 and 5, and those two agree (the resection start's first pair needs two)."""

MAX_WAND_MISFIT = 0.05
"""A pair whose refined wand lengths miss theirs by more than this RMS fraction of ``|AC|`` does
not fit the wand (:func:`wand_misfit`): its focal search is extended (:func:`calibrate_pair`).
A fitted pair is far below (0.4 % on the real 2-ball recording, ~1 % at 1 px noise), the
trivial solution of cost (6) (baseline -> 0, every length -> 0) near 1."""
NARROW_FOV_FACTORS = np.array([1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0])
"""The extended search's narrow fields of view: the range's narrowest divided by these (30 deg:
20 down to 1.9 deg, focal 3,600-39,000 px on a 1280 px wide image)."""


def wand_misfit(cost: float, n_samples: int, wand: Wand, rho1: float) -> float:
    """RMS wand-length error of a cost (6) as a fraction of ``|AC|``, counting all of the cost as
    length terms (``rho1 (|XY| - L_XY)^2``: one per sample for a 2-marker wand, three for the
    paper's; the epipolar terms only make it larger)."""
    n_terms = n_samples * (1 if wand.n_markers == 2 else 3)
    return float(np.sqrt(cost / (rho1 * n_terms)) / wand.ac_mm)


def _best_start(starts, *, F, c_i, c_j, wand, rho1, rho2, score_samples, n_refine, refine_tol, hold,
                n_agree=3, final_tol=None, tried=None):
    """``(f_i, f_j, pose, cost)`` of the lowest cost (6) from the focal ``starts``, or None if none
    refines: each scored by a short refinement (on ``score_samples`` of the samples) if there are
    several, the ``n_refine`` best refined fully (to ``final_tol``, default ``refine_tol``), scoring
    stopped once ``n_agree`` starts agree on the lowest minimum so far. ``n_refine`` 0: no full
    refinement; every start (a single one too) is refined on the ``score_samples`` only and the
    best returned, its cost scaled to all the samples (``cost * n / n_scored``). ``tried``: a list
    that each start taken up is appended to (those after the agreement are not)."""
    s_i, s_j = c_i, c_j
    score = len(starts) > 1 or n_refine == 0  # each start refined on the scored samples
    if score and score_samples is not None and c_i.shape[0] > score_samples:
        sub = np.unique(np.linspace(0, c_i.shape[0] - 1, score_samples).round().astype(int))
        s_i, s_j = c_i[sub], c_j[sub]
    scored = []
    for f_i0, f_j0 in starts:
        if tried is not None:
            tried.append((f_i0, f_j0))
        try:
            pose0 = _start_from_focal(F, f_i0, f_j0, s_i, s_j, wand)
            quick = (refine_cost6(f_i0, f_j0, pose0, s_i, s_j, wand, rho1, rho2, max_nfev=60, tol=refine_tol,
                                  hold=hold) if score else (f_i0, f_j0, pose0, 0.0))
        except CalibrationError:
            continue
        scored.append((quick[3], quick))
        best_cost = min(e[0] for e in scored)
        if sum(e[0] <= best_cost * (1 + 1e-6) for e in scored) >= n_agree:
            break  # n_agree starts agree on the lowest minimum so far: stop (a heuristic; the ends of
            # the field-of-view range are tried last and rarely win)
    scored.sort(key=lambda e: e[0])
    if n_refine == 0:
        if not scored:
            return None
        f_i, f_j, pose, cost = scored[0][1]
        return f_i, f_j, pose, cost * c_i.shape[0] / s_i.shape[0]
    best = None
    for _, (f_i0, f_j0, pose0, _) in scored[:n_refine]:
        try:
            r = refine_cost6(f_i0, f_j0, pose0, c_i, c_j, wand, rho1, rho2, hold=hold,
                             tol=refine_tol if final_tol is None else final_tol)
        except CalibrationError:
            continue
        if best is None or r[3] < best[3]:
            best = r
    return best


def calibrate_pair(uv_i, uv_j, spec_i: CameraSpec, spec_j: CameraSpec, wand: Wand, *,
                   rho1: float = 1500.0, rho2: float = 1.0, robust: bool = True,
                   fov_range_deg: tuple = (30.0, 120.0), n_fov: int = 10, min_axis_gap_px: float | None = None,
                   rng: np.random.Generator | None = None, score_samples: int | None = None,
                   n_refine: int = 2, refine_tol: float = 1e-14, known_i: Intrinsics | None = None,
                   known_j: Intrinsics | None = None, refine_known: bool = False,
                   focal_hint: tuple | None = None, n_agree: int = 3,
                   final_tol: float | None = None) -> PairResult:
    """Calibrate cameras i and j from the wand samples both see.

    Parameters
    ----------
    uv_i, uv_j : (n, 3, 2)
        Pixel coordinates of A, B, C in each camera, the same n samples, at least 8 points:
        n >= 3, or n >= 4 for a 2-marker wand (its B columns are not read).
    spec_i, spec_j : CameraSpec
        Image sizes; the principal point is taken at the image centre (the paper's assumption).
    robust : bool
        RANSAC (Sampson distance 3 px) before the 8-point fit; outlying samples are dropped.
    fov_range_deg, n_fov : the field-of-view grid searched when Hartley's focal is unusable.
        Where no start fits the wand (:func:`wand_misfit` above :data:`MAX_WAND_MISFIT`: the
        refinement fell to the trivial solution, as a long lens's pair does from every start in
        30-120 deg), the search is extended to narrower fields of view
        (:data:`NARROW_FOV_FACTORS`), Hartley's focal wherever finite, and the grid if it was not
        searched; the lowest cost (6) of both searches wins.
    min_axis_gap_px : below this distance between principal point j and the epipolar line of
        principal point i the pair counts as degenerate (default 2 % of image j's diagonal).
    score_samples : when several focal starts are scored (the field-of-view search), score them
        on at most this many of the samples (evenly spaced; ``None``: all). A short refinement of
        cost (6) costs time in proportion to its samples, and the ranking of the starts needs
        far fewer than the final refinement.
    n_refine : how many of the best-scored starts are refined fully on all the samples (the
        lowest cost (6) wins). 0: none; the starts (even a single one) are refined on the
        ``score_samples`` alone and the best is the result, its ``cost`` scaled to all the
        samples (for a start that a bundle adjustment over the same samples refines anyway).
    refine_tol : tolerance of every cost (6) refinement (:func:`refine_cost6` ``tol``).
    n_agree : the scoring of focal starts stops once this many of them reach the lowest cost (6)
        so far (within 1e-6 of it; the middle of the field-of-view range is tried first). Default 3.
    final_tol : tolerance of the full refinements of the best-scored starts (default
        ``refine_tol``; the scoring's stays ``refine_tol``, which its agreement test needs).
    known_i, known_j : Intrinsics, optional
        A camera's known intrinsics (K and distortion): its pixels are undistorted with them
        (:func:`wandcal.calib.projection.normalize_pixels`) into an ideal camera of focal
        ``f_px`` (the mean of fx and fy), principal point 0 and no distortion, which the steps
        below take instead of the raw pixels, and its focal is not searched: the start is its
        known focal. With both cameras known there is no focal search at all (the essential
        matrix of the undistorted points gives the pose); with one, the other camera's focal is
        searched as without known intrinsics (Hartley's formula, which gives each camera's
        focal on its own, or the field-of-view grid for it alone).
    refine_known : bool
        Refine a known camera's focal in cost (6) too (``--intrinsics free``); by default it is
        held. The returned focal is then that of the ideal camera (scale fx and fy by
        ``f / known.f_px``).
    focal_hint : (f_i, f_j), optional
        Focal lengths the cameras already have (from their other pairs), either of them None
        if that camera has none: where the pair would search the field-of-view grid (Hartley's
        focal degenerate or implausible), this one start is refined instead, a missing focal
        taken where ``E`` is most nearly essential given the other
        (:func:`wandcal.calib.focal.focal_given_other`, within the field-of-view range; a hint
        outside that range counts as missing), and the
        grid searched only if it does not fit the wand (:func:`wand_misfit` above
        :data:`MAX_WAND_MISFIT`). A known camera keeps its focal.

    Returns
    -------
    PairResult
        ``focal_source`` is ``"hartley"`` when the linear focal lengths were plausible and the
        pair not degenerate, so they alone started the refinement; ``"fov-search"`` when the pair
        was degenerate (optical axes nearly coplanar, f^2 < 0 or f outside the field-of-view
        range) and the start with the lowest refined cost (6) among those scored was kept (the
        grid's, Hartley's if plausible: on a degenerate pair after the grid's middle two,
        :data:`DEGENERATE_HARTLEY_AFTER`); ``"other-pairs"`` when ``focal_hint`` started it instead of the
        search; ``"known"`` when both cameras' intrinsics were known; ``"known+hartley"``,
        ``"known+fov-search"`` or ``"known+other-pairs"`` when one was, and the other's focal
        came as named.
    """
    uv_i = np.asarray(uv_i, dtype=np.float64)
    uv_j = np.asarray(uv_j, dtype=np.float64)
    if uv_i.shape != uv_j.shape or uv_i.ndim != 3 or uv_i.shape[1:] != (3, 2):
        raise ValueError(f"uv_i and uv_j must both be arrays of shape (n, 3, 2), got shapes {uv_i.shape} and "
                         f"{uv_j.shape}")
    score_samples = check_int(score_samples, "score_samples", ge=3, allow_none=True)
    check_instance(wand, Wand, "wand")
    n_refine = check_int(n_refine, "n_refine", ge=0)
    n_agree = check_int(n_agree, "n_agree", ge=1)
    final_tol = check_number(final_tol, "final_tol", gt=0, lt=1, allow_none=True)
    refine_tol = check_number(refine_tol, "refine_tol", gt=0, lt=1)
    n, m = uv_i.shape[0], wand.n_markers
    need = -(-8 // m)  # samples for 8 points
    if n < need:
        raise CalibrationError(f"cameras {spec_i.name} and {spec_j.name} share {n} wand samples, need at least "
                               f"{need}")
    index = list(wand.marker_index)
    c_i = _centred(uv_i[:, index], spec_i, known_i)
    c_j = _centred(uv_j[:, index], spec_j, known_j)
    known = (known_i is not None, known_j is not None)
    keep = np.ones(n, dtype=bool)
    if robust and n >= 8:
        rr = fundamental_ransac(c_i.reshape(-1, 2), c_j.reshape(-1, 2), rng or np.random.default_rng(0),
                                threshold_px=3.0, groups=np.repeat(np.arange(n), m))
        keep = rr.inliers.reshape(n, m).all(axis=1)
        if keep.sum() < need:
            raise CalibrationError(f"cameras {spec_i.name}, {spec_j.name}: fewer than {need} wand samples agree "
                                   "with one epipolar geometry; check the marker ordering and synchronisation")
        c_i, c_j = c_i[keep], c_j[keep]
    F = fundamental_8point(c_i.reshape(-1, 2), c_j.reshape(-1, 2))
    h = focal_hartley(F)
    fmin = min(focal_from_fov(s.width, fov_range_deg[1]) for s in (spec_i, spec_j))
    fmax = max(focal_from_fov(s.width, fov_range_deg[0]) for s in (spec_i, spec_j))
    gap_min = 0.02 * np.hypot(spec_j.width, spec_j.height) if min_axis_gap_px is None else min_axis_gap_px
    f_known = (known_i.f_px if known[0] else None, known_j.f_px if known[1] else None)
    plausible = all(known[k] or (np.isfinite(f) and fmin <= f <= fmax) for k, f in enumerate((h.f_i, h.f_j)))
    starts = []
    if all(known):
        starts.append(f_known)
    elif plausible:
        starts.append(tuple(f_known[k] if known[k] else f for k, f in enumerate((h.f_i, h.f_j))))
    if not all(known) and (not plausible or h.axis_gap_px < gap_min):
        fovs = np.linspace(fov_range_deg[0], fov_range_deg[1], n_fov)
        fovs = fovs[np.argsort(np.abs(fovs - np.mean(fov_range_deg)))]  # middle of the range first
        grid = [(focal_from_fov(spec_i.width, a), focal_from_fov(spec_j.width, a)) for a in fovs]
        grid = [tuple(f_known[k] if known[k] else f for k, f in enumerate(g)) for g in grid]
        # a degenerate pair's plausible Hartley focal after the grid's middle two (DEGENERATE_HARTLEY_AFTER)
        starts = grid[:DEGENERATE_HARTLEY_AFTER] + starts + grid[DEGENERATE_HARTLEY_AFTER:]
    hold = tuple(k and not refine_known for k in known)
    search = dict(F=F, c_i=c_i, c_j=c_j, wand=wand, rho1=rho1, rho2=rho2, score_samples=score_samples,
                  n_refine=n_refine, refine_tol=refine_tol, hold=hold, n_agree=n_agree, final_tol=final_tol)
    best, hinted = None, False
    if focal_hint is not None and len(starts) > 1:
        # a hint outside the field-of-view range is not used (a long lens's pairs, or one that ran off
        # along its focal: those search as without a hint, the narrow fields of view included)
        hint = [f_known[k] if known[k] else None if f is None or not fmin <= f <= fmax else float(f)
                for k, f in enumerate(focal_hint)]
        if (hint[0] is None) != (hint[1] is None):  # one focal at hand: the other where E is most essential
            side = 0 if hint[0] is not None else 1
            other = (spec_i, spec_j)[1 - side]
            hint[1 - side] = focal_given_other(F, hint[side], "ij"[side], (focal_from_fov(other.width, fov_range_deg[1]),
                                                                           focal_from_fov(other.width, fov_range_deg[0])))[0]
        if hint[0] is not None:
            best = _best_start([tuple(hint)], **search)
            hinted = best is not None and wand_misfit(best[3], c_i.shape[0], wand, rho1) <= MAX_WAND_MISFIT
    tried = []  # the starts the search took up (it stops once enough agree)
    if not hinted:
        best = _best_start(starts, **search, tried=tried)
    if not all(known) and (best is None or wand_misfit(best[3], c_i.shape[0], wand, rho1) > MAX_WAND_MISFIT):
        # No start fits the wand (the refinement fell to the trivial solution, every length ~0, or
        # stopped far from L): the focal may lie beyond the field-of-view range (a long lens).
        # Search again over the range (if not searched yet), narrower fields of view and
        # Hartley's focal wherever it is finite; the lower cost wins.
        wide = [(focal_from_fov(spec_i.width, a), focal_from_fov(spec_j.width, a))
                for a in np.linspace(fov_range_deg[0], fov_range_deg[1], n_fov)] if len(starts) <= 1 else []
        narrow = [(focal_from_fov(spec_i.width, a), focal_from_fov(spec_j.width, a))
                  for a in fov_range_deg[0] / NARROW_FOV_FACTORS]
        finite = ([(h.f_i, h.f_j)] if np.isfinite(h.f_i) and np.isfinite(h.f_j) else [])
        extra = [tuple(f_known[k] if known[k] else f for k, f in enumerate(g)) for g in finite + narrow + wide]
        # every start not taken up yet: a degenerate pair's Hartley focal too, after the grid's
        # middle two that agreed (DEGENERATE_HARTLEY_AFTER); the grid's others are not in extra
        again = _best_start([s for s in extra if s not in tried], **search)
        if again is not None and (best is None or again[3] < best[3]):
            best, starts = again, starts + extra
    if best is not None:
        source = "other-pairs" if hinted else "hartley" if len(starts) == 1 else "fov-search"
        if any(known):
            source = "known" if all(known) else f"known+{source}"
        best = PairResult(*best, source, h, np.flatnonzero(keep))
    if best is None:
        raise CalibrationError(f"cameras {spec_i.name}, {spec_j.name}: no focal length start led to a valid "
                               "pair calibration; the shared wand samples may be too few or too noisy")
    return best
