"""The start of a calibration without a wand: one point (a single LED) seen by several cameras.

A single LED gives, per synchronised sample, one 3-D point that several cameras see, and no
length: the rig is known up to a similarity (rotation, translation and scale). The start is an
incremental reconstruction, the way MultiCamSelfCal's users' rigs are usually started today by
structure-from-motion tools, in four steps:

1. every pair of cameras sharing ``min_shared`` samples: a robust fundamental matrix
   (:func:`wandcal.calib.fundamental.fundamental_ransac`, Sampson threshold) about the image
   centres (or the known principal points), and Hartley's focal lengths from it
   (:func:`wandcal.calib.focal.focal_hartley`) where the pair is far from the degenerate
   configuration (optical axes coplanar: ``axis_gap_px``) and the field of view plausible;
2. the first pair: the best-connected pair whose two focals are known or credible: its
   essential matrix, decomposed with cheirality (:func:`wandcal.calib.essential.decompose_essential`),
   and its shared points triangulated. Where no pair has both (every pair degenerate, as in a
   rig aimed at one point), the best-connected pair is started at each field of view of a grid,
   steps 2-3 run on a subset of the samples for each, and the grid point whose reconstruction
   places most cameras, then most views, is kept;
3. every other camera, most triangulated points first, resected from the 2-D/3-D
   correspondences: a perspective-n-point RANSAC (OpenCV) at each focal of a field-of-view grid
   (or its known focal), the best refined with its focal by Levenberg-Marquardt; the points are
   triangulated again from every camera placed so far, views far off their point set aside;
4. the rig in the reference camera's frame, scaled so that the camera centres' RMS distance
   from their centroid is :data:`NOMINAL_SPREAD` (the units are arbitrary until a scale is
   given).

The bundle adjustment (:func:`wandcal.calib.bundle.bundle_adjust`, a single LED's samples as
free points with one camera coordinate held for the scale) refines it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import networkx as nx
import numpy as np

from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig, image_center_px
from wandcal.calib.checks import check_instance, check_int, check_interval, check_number
from wandcal.calib.errors import CalibrationError
from wandcal.calib.essential import decompose_essential, essential_from_fundamental
from wandcal.calib.focal import focal_hartley
from wandcal.calib.fundamental import fundamental_ransac
from wandcal.calib.observations import ONE_MARKER, WandObservations, natural_key
from wandcal.calib.pairwise import focal_from_fov
from wandcal.calib.paper import PaperCalibration, PairCalibration, ViewGraphSummary, specs_by_name
from wandcal.calib.projection import normalize_pixels
from wandcal.calib.resection import dlt_focal, resect_camera, triangulate_placed
from wandcal.calib.viewgraph import build_view_graph

__all__ = ["NOMINAL_SPREAD", "PointStartConfig", "calibrate_points"]

log = logging.getLogger(__name__)

NOMINAL_SPREAD = 1000.0
"""RMS distance of the camera centres from their centroid in a rig known up to scale (its
length unit is arbitrary: rig.json still says mm, the report says the scale is unknown)."""


@dataclass(frozen=True)
class PointStartConfig:
    """Settings of :func:`calibrate_points`.

    min_shared : a pair (and a resected camera) needs this many shared samples.
    threshold_px : Sampson distance of the pairs' RANSAC (px).
    place_threshold_px : the reprojection error over which a view is set aside while placing the
        cameras (the resections' RANSAC, the triangulations): looser than the pairs', as the
        focals of a start are a few % off (a 3 px bound left 100 of 400 points and one camera out
        of a 12-camera rig whose first pair's focals came from the field-of-view grid).
    fov_range_deg : plausible horizontal fields of view; the resection's focal grid spans it.
    n_fov : focals of the resection's coarse grid, beside the focal of a DLT resection and the
        pairs' (a PnP RANSAC each).
    min_axis_gap : a pair's Hartley focals count only where the principal points lie at least
        this fraction of the image width off each other's epipolar lines (near 0 the formula is
        0/0: optical axes coplanar, as in rigs aimed at one point).
    max_pair_samples : samples per pair's fundamental matrix at most (a seeded subset).
    n_hypotheses, hypothesis_samples : a first pair without credible focals is started at this
        many fields of view (geometric over ``fov_range_deg``), each reconstruction made from a
        seeded subset of this many samples; the one placing most cameras, then most views, wins.
    seed : seeds RANSAC (numpy and OpenCV's).
    """

    min_shared: int = 12
    threshold_px: float = 3.0
    place_threshold_px: float = 10.0
    fov_range_deg: tuple = (15.0, 150.0)
    n_fov: int = 6
    min_axis_gap: float = 0.05
    max_pair_samples: int = 2000
    n_hypotheses: int = 8
    hypothesis_samples: int = 400
    seed: int = 0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "min_shared", check_int(self.min_shared, "min_shared", ge=8))
        set_(self, "threshold_px", check_number(self.threshold_px, "threshold_px", gt=0))
        set_(self, "place_threshold_px", check_number(self.place_threshold_px, "place_threshold_px", gt=0))
        set_(self, "fov_range_deg", check_interval(self.fov_range_deg, "fov_range_deg", gt=0, lt=180, strict=True))
        set_(self, "n_fov", check_int(self.n_fov, "n_fov", ge=2))
        set_(self, "min_axis_gap", check_number(self.min_axis_gap, "min_axis_gap", ge=0))
        set_(self, "max_pair_samples", check_int(self.max_pair_samples, "max_pair_samples", ge=8))
        set_(self, "n_hypotheses", check_int(self.n_hypotheses, "n_hypotheses", ge=1))
        set_(self, "hypothesis_samples", check_int(self.hypothesis_samples, "hypothesis_samples", ge=8))
        set_(self, "seed", check_int(self.seed, "seed", ge=0))


@dataclass(frozen=True, eq=False)
class _Pair:
    a: str
    b: str
    idx: np.ndarray  # the samples used (shared, maybe a subset)
    F: np.ndarray  # x_b^T F x_a = 0 in centred pixels
    inliers: np.ndarray  # over idx
    f_a: float  # Hartley's focal, NaN where not credible
    f_b: float
    axis_gap_px: float


def _centred(uv: np.ndarray, width: int, height: int, known: Intrinsics | None) -> np.ndarray:
    """Pixels about the image centre, or a known camera's undistorted pixels about its principal
    point in an ideal camera of its focal."""
    if known is None:
        return uv - image_center_px(width, height)
    return known.f_px * normalize_pixels(uv, known)


def _credible(f: float, width: int, lo: float, hi: float) -> bool:
    return bool(np.isfinite(f) and focal_from_fov(width, hi) <= f <= focal_from_fov(width, lo))


def _pairs(obs, c, specs, config, rng) -> list:
    G = build_view_graph(obs, config.min_shared)
    seen = obs.seen()
    lo, hi = config.fov_range_deg
    out = []
    for a, b in sorted((tuple(sorted(e, key=natural_key)) for e in G.edges),
                       key=lambda e: (natural_key(e[0]), natural_key(e[1]))):
        ia, ib = obs.index(a), obs.index(b)
        idx = np.flatnonzero(seen[ia] & seen[ib])
        if idx.size > config.max_pair_samples:
            idx = np.sort(rng.choice(idx, config.max_pair_samples, replace=False))
        try:
            fit = fundamental_ransac(c[ia, idx], c[ib, idx], rng, config.threshold_px)
        except CalibrationError as e:
            log.info("point start: pair %s-%s has no fundamental matrix: %s", a, b, e)
            continue
        if fit.inliers.sum() < config.min_shared:
            continue
        h = focal_hartley(fit.F)
        wa, wb = specs[a].width, specs[b].width
        gap_ok = h.axis_gap_px >= config.min_axis_gap * min(wa, wb)
        f_a = h.f_i if gap_ok and _credible(h.f_i, wa, lo, hi) else float("nan")
        f_b = h.f_j if gap_ok and _credible(h.f_j, wb, lo, hi) else float("nan")
        out.append(_Pair(a, b, idx, fit.F, fit.inliers, f_a, f_b, float(h.axis_gap_px)))
    return out


def _pair_focals(pairs, names, known) -> tuple[dict, dict]:
    """Per camera the start focal and where it came from (known, the median of its pairs'
    credible Hartley focals, or None: left to the resection)."""
    votes = {n: [] for n in names}
    for p in pairs:
        for n, f in ((p.a, p.f_a), (p.b, p.f_b)):
            if np.isfinite(f):
                votes[n].append(f)
    focal, source = {}, {}
    for n in names:
        if n in known:
            focal[n], source[n] = known[n].f_px, "known"
        elif votes[n]:
            focal[n], source[n] = float(np.median(votes[n])), "hartley"
    return focal, source


@dataclass(frozen=True, eq=False)
class _Reconstruction:
    poses: dict
    focal: dict
    source: dict
    parents: dict
    pairs: list
    X: np.ndarray
    views: np.ndarray
    left_out: list

    @property
    def score(self) -> tuple:
        """More cameras placed, then more views within the threshold: the better start."""
        return len(self.poses), int(self.views.sum())


def _reconstruct(first: _Pair, focal: dict, source: dict, c, usable, index: dict, names, spec_of, known: dict,
                 config: PointStartConfig, rng: np.random.Generator) -> _Reconstruction:
    """Steps 2 and 3 of the module docstring from the first pair at ``focal``'s focals."""
    focal, source = dict(focal), dict(source)
    K_a, K_b = (np.diag([focal[n], focal[n], 1.0]) for n in (first.a, first.b))
    E = essential_from_fundamental(first.F, K_a, K_b)
    inl = first.idx[first.inliers]
    b_from_a, _ = decompose_essential(E, c[index[first.a], inl] / focal[first.a], c[index[first.b], inl] / focal[first.b])
    poses = {first.a: Pose(np.eye(3), np.zeros(3)), first.b: b_from_a}
    parents = {first.b: first.a}
    pair_records = [PairCalibration(first.a, first.b, int(first.idx.size), int(first.inliers.sum()), focal[first.a],
                                    focal[first.b], b_from_a, f"{source[first.a]}/{source[first.b]}", float("nan"),
                                    first.axis_gap_px)]
    X, views = triangulate_placed(poses, focal, c, index, usable, config.place_threshold_px)
    lo, hi = config.fov_range_deg
    left_out = []
    pending = [n for n in names if n not in poses]
    while pending:
        have = np.isfinite(X).all(axis=1)
        counts = {n: int(np.sum(have & usable[index[n]])) for n in pending}
        n = max(pending, key=lambda m: counts[m])  # ties: the first in natural order
        if counts[n] < config.min_shared:
            break
        pts = np.flatnonzero(have & usable[index[n]])
        if n in known:
            grid, refine = [known[n].f_px], False
        else:  # the DLT's focal, the pairs', and a coarse grid for when both mislead
            w = spec_of[n].width
            grid = list(np.geomspace(focal_from_fov(w, hi), focal_from_fov(w, lo), config.n_fov))
            f_dlt = dlt_focal(X[pts], c[index[n], pts], rng, config.place_threshold_px)
            grid += [f for f in (f_dlt, focal.get(n, float("nan"))) if _credible(f, w, lo, hi)]
            refine = True
        got = resect_camera(X[pts], c[index[n], pts], grid, config.place_threshold_px, refine)
        if got is None or got[2] < config.min_shared:
            left_out.append((n, f"its {counts[n]} LED samples seen by placed cameras fit no camera pose "
                                f"(perspective-n-point at {config.place_threshold_px:g} px)"))
            pending.remove(n)
            continue
        pose, f, n_in, inliers = got
        if n not in known:
            focal[n] = f
            source[n] = "resection"
        poses[n] = pose
        shared = {m: int(np.sum(views[index[m], pts[inliers]])) for m in poses if m != n}
        parents[n] = max(shared, key=lambda m: (shared[m], m))
        pair_records.append(PairCalibration(parents[n], n, int(pts.size), n_in, focal[parents[n]], f,
                                            Pose(pose.R @ poses[parents[n]].R.T,
                                                 pose.t - pose.R @ poses[parents[n]].R.T @ poses[parents[n]].t),
                                            f"resection/{source[n]}", float("nan"), float("nan")))
        log.debug("point start: %s placed from %d of %d points, f %.1f px (%s)", n, n_in, pts.size, f, source[n])
        pending.remove(n)
        X, views = triangulate_placed(poses, focal, c, index, usable, config.place_threshold_px)
    for n in pending:
        have = np.isfinite(X).all(axis=1)
        left_out.append((n, f"sees {int(np.sum(have & usable[index[n]]))} LED samples that placed cameras also see "
                            f"(fewer than {config.min_shared}): wave the LED where it overlaps the other cameras"))
    return _Reconstruction(poses, focal, source, parents, pair_records, X, views, left_out)


def calibrate_points(obs: WandObservations, specs, reference: str | None = None,
                     config: PointStartConfig | None = None, known: dict | None = None) -> PaperCalibration:
    """Start a rig from a single point's observations (module docstring), up to scale.

    Parameters
    ----------
    obs : WandObservations
        Marker A only (:data:`wandcal.calib.observations.ONE_MARKER`), per camera and sample.
    specs : sequence of CameraSpec
        Image sizes of the cameras of ``obs``.
    reference : str, optional
        The world camera; by default the first camera (natural order) of the first pair.
    config : PointStartConfig, optional
    known : dict camera -> Intrinsics, optional
        Known intrinsics: their pixels are undistorted and their focals held.

    Returns
    -------
    PaperCalibration
        ``rig`` in the reference camera's frame, arbitrary units (:data:`NOMINAL_SPREAD`);
        ``pairs`` the pairs that took part (the first pair, and each resected camera with the
        placed camera it shares most points with), their focal sources ``"known"``,
        ``"hartley"``, ``"resection"`` or ``"fov-search"``; ``graph`` the view graph, each
        camera's path the chain of cameras it was placed from, and the cameras left out.

    Raises
    ------
    ValueError
        Observations that are not a single point's, a camera without a spec, an unknown reference.
    CalibrationError
        No pair of cameras shares ``min_shared`` samples with a fundamental matrix.
    """
    config = config or PointStartConfig()
    check_instance(obs, WandObservations, "obs")
    if tuple(obs.marker_names) != ONE_MARKER:
        raise ValueError(f"calibrate_points needs a single point's observations (marker A only), got markers "
                         f"{', '.join(obs.marker_names)}")
    known = {} if known is None else dict(known)
    spec_of = specs_by_name(obs, specs, reference)
    names = list(obs.camera_names)
    index = {n: k for k, n in enumerate(names)}
    uv = obs.uv[:, :, 0, :]
    c = np.stack([_centred(uv[k], spec_of[n].width, spec_of[n].height, known.get(n)) for k, n in enumerate(names)])
    usable = np.isfinite(c).all(axis=2)
    rng = np.random.default_rng(config.seed)
    import cv2

    cv2.setRNGSeed(config.seed)
    pairs = _pairs(obs, c, spec_of, config, rng)
    if not pairs:
        raise CalibrationError(f"no pair of cameras shares {config.min_shared} or more LED samples on one epipolar "
                               "geometry: wave the LED where the cameras' views overlap")
    focal, source = _pair_focals(pairs, names, known)

    def pair_rank(p):
        both = p.a in focal and p.b in focal
        return (both, int(p.inliers.sum()), p.axis_gap_px)

    first = max(pairs, key=pair_rank)
    unknown = [n for n in (first.a, first.b) if n not in focal]
    reachable = len(nx.node_connected_component(nx.Graph([(p.a, p.b) for p in pairs]), first.a))
    rec = None
    if not unknown:
        rec = _reconstruct(first, focal, source, c, usable, index, names, spec_of, known, config, rng)
        if len(rec.poses) < reachable:  # Hartley's focals were credible but wrong (a pair near the
            # degenerate configuration, noise): the grid decides, the Hartley start one of its hypotheses
            log.info("point start: from %s-%s at Hartley's focals %d of %d cameras placed: field-of-view search",
                     first.a, first.b, len(rec.poses), reachable)
            unknown = [n for n in (first.a, first.b) if n not in known]
    if unknown:  # the first pair gives no credible focal (e.g. optical axes meeting): try a field-of-view
        # grid on a subset of the samples, the hypothesis that places most cameras and views wins
        sub = usable.copy()
        n_s = usable.shape[1]
        if n_s > config.hypothesis_samples:
            keep = np.zeros(n_s, dtype=bool)
            keep[rng.choice(n_s, config.hypothesis_samples, replace=False)] = True
            sub &= keep[None, :]
        trials = []
        for fov in np.geomspace(*config.fov_range_deg, config.n_hypotheses):
            trial = dict(focal)
            for n in unknown:
                trial[n] = focal_from_fov(spec_of[n].width, float(fov))
            trials.append((trial, {**source, **{n: "fov-search" for n in unknown}}))
        if rec is not None:
            trials.append((focal, source))
        best = None
        for trial, trial_source in trials:
            got = _reconstruct(first, trial, trial_source, c, sub, index, names, spec_of, known, config, rng)
            log.debug("point start: first pair %s-%s at f %s: %d cameras, %d views", first.a, first.b,
                      ", ".join(f"{trial[n]:.0f}" for n in (first.a, first.b)), *got.score)
            if best is None or got.score > best[0].score:
                best = (got, trial, trial_source)
        if rec is None or best[1] is not focal:
            focal, source = best[1], best[2]
            rec = _reconstruct(first, focal, source, c, usable, index, names, spec_of, known, config, rng)
    poses, focal, source, parents, pair_records, left_out = (
        rec.poses, rec.focal, rec.source, rec.parents, rec.pairs, rec.left_out)
    for n, f in focal.items():
        log.info("point start: %s f %.1f px (%s)", n, f, source[n])
    placed = sorted(poses, key=natural_key)
    ref = reference if reference is not None else min((first.a, first.b), key=natural_key)
    if ref not in poses:
        raise CalibrationError(f"reference camera {ref} could not be placed: "
                               f"{dict(left_out).get(ref, 'too few shared LED samples')}")
    ref_pose = poses[ref]
    world = {n: Pose(p.R @ ref_pose.R.T, p.t - p.R @ ref_pose.R.T @ ref_pose.t) for n, p in poses.items()}
    centers = np.stack([world[n].center for n in placed])
    spread = float(np.sqrt(np.mean(np.sum((centers - centers.mean(axis=0)) ** 2, axis=1))))
    if not spread > 0:
        raise CalibrationError("the placed cameras share one centre: the LED samples do not fix a rig")
    s = NOMINAL_SPREAD / spread
    cams = []
    for n in placed:
        sp = spec_of[n]
        if n in known:
            intr = known[n]
        else:
            intr = Intrinsics(focal[n], focal[n], *image_center_px(sp.width, sp.height))
        cams.append(Camera(n, sp.width, sp.height, intr, Pose(world[n].R, s * world[n].t)))
    tree = nx.Graph([(n, m) for n, m in parents.items()])
    tree.add_nodes_from(placed)
    paths = {n: tuple(nx.shortest_path(tree, n, ref)) for n in placed}
    seen = obs.seen().astype(np.int64)
    M = seen @ seen.T
    edges = tuple((a, b, int(M[index[a], index[b]])) for a, b in
                  sorted({tuple(sorted((p.a, p.b), key=natural_key)) for p in pairs},
                         key=lambda e: (natural_key(e[0]), natural_key(e[1]))))
    for n, why in left_out:
        log.warning("camera %s left out: %s", n, why)
    return PaperCalibration(Rig(tuple(cams), f"camera:{ref}"), ref, tuple(pair_records),
                            ViewGraphSummary(edges, paths, tuple(left_out)))
