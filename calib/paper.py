"""The method of Fu, Quan and Cai: pairwise calibration chained over the view graph.

Each edge of the view graph is calibrated alone (:func:`wandcal.calib.pairwise.calibrate_pair`); every
camera's pose is chained to the reference along its Dijkstra path (weights 1/M_ij) and its focal
length averaged over its well-supported pairs (sec. 3.2). No global refinement: that is
``--method bundle``.

The paper's wand has three markers. A 2-marker wand (ends A and C) runs the same steps, each
pair refined on the terms of cost (6) that exist without B (:mod:`wandcal.calib.pairwise`);
:data:`PAIR_COSTS` names what each wand's pairs minimise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from wandcal.calib.camera import Camera, Intrinsics, Rig, Wand
from wandcal.calib.checks import (check_bool, check_instance, check_int, check_interval, check_number, check_positive,
                                 check_wand_markers)
from wandcal.calib.errors import CalibrationError
from wandcal.calib.lens_models import central_views
from wandcal.calib.observations import WandObservations, natural_key
from wandcal.calib.pairwise import calibrate_pair
from wandcal.calib.viewgraph import (average_focals, build_view_graph, chain_poses, choose_component, graph_edges,
                             shared_counts, shortest_paths, well_supported_edges)

log = logging.getLogger(__name__)

PAIR_COSTS = {
    "wand-3": "cost (6): g1-g3 (|AB|, |BC|, |AC| - L1, L2, L), g4 (collinearity), g5 (epipolar)",
    "wand-2": "cost (6) without B: g3 (|AC| - L) and g5 (epipolar); g1, g2, g4 need marker B",
    "led": "no cost (6) (no wand): pairs' fundamental matrices, then each camera resected from the triangulated "
           "points (wandcal.calib.point_start)",
}
"""What the pairwise refinement minimises, by :attr:`wandcal.calib.camera.Wand.kind`."""
START_SCORE_FRACTION = 3
"""With ``max_pair_samples`` set, a pair's focal starts are scored on 1 / this of its samples."""
START_REFINE_TOL = 1e-8
"""With ``max_pair_samples`` set, the tolerance of every cost (6) refinement."""
START_PAIRS_PER_CAMERA = 2
"""With ``max_pair_samples`` set, each camera nominates at most this many pairs (not
``max_pairs_per_camera``) besides those on the Dijkstra paths: a start needs every camera placed
and its focal roughly, not the paper's average over four pairs (bench-scale rings, 12 x 2000:
21 pairs instead of 38, the bundle-adjusted rig the same to 4 digits)."""


@dataclass(frozen=True)
class PaperConfig:
    """Settings of the paper's method.

    rho1, rho2 : weights of cost (6) (the paper: 1500 and 1).
    min_shared : a pair needs at least this many shared wand samples (8 points need 3 samples,
        but so few give a poor F; 8 samples = 24 points is the floor we accept).
    robust : RANSAC (Sampson 3 px, whole samples) in front of the 8-point algorithm.
    fov_range_deg : horizontal fields of view searched when Hartley's focal is degenerate.
    support_fraction : a pair counts for a camera's focal if M_ij >= this * its best M.
    max_pairs_per_camera : each camera nominates at most this many well-supported pairs (its
        best) besides the pairs on the Dijkstra paths; bounds the work on large rigs.
    max_pair_samples : if set, the pairs only make a start (for the bundle adjustment, which
        needs far fewer samples; a pair's cost grows with its samples): each pair is calibrated
        from at most this many of its shared samples (a seeded random subset), a degenerate
        pair's field-of-view starts are scored on a third of those (``START_SCORE_FRACTION``),
        only the best-scored start is refined fully, cost (6) is refined to a relative
        tolerance of ``START_REFINE_TOL`` (1e-8) rather than 1e-14, each camera nominates
        at most ``START_PAIRS_PER_CAMERA`` pairs, and a degenerate pair with a camera that has
        a focal from earlier pairs starts from it instead of the field-of-view search
        (:func:`_focal_hint`). ``None`` (the paper) uses every sample for everything, refines
        the best two starts, to 1e-14. On a 24-camera aimed
        ring (5,000 samples, every pair degenerate) 600 gives the same start rig to 4
        digits and the same bundle-adjusted rig at a quarter of the time (``--method bundle``
        starts this way; ``wandcal bench scale`` times it).
    seed : seeds RANSAC.
    """

    rho1: float = 1500.0
    rho2: float = 1.0
    min_shared: int = 8
    robust: bool = True
    fov_range_deg: tuple = (30.0, 120.0)
    support_fraction: float = 0.5
    max_pairs_per_camera: int = 4
    max_pair_samples: int | None = None
    seed: int = 0

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "rho1", check_positive(self.rho1, "rho1"))
        set_(self, "rho2", check_positive(self.rho2, "rho2"))
        set_(self, "min_shared", check_int(self.min_shared, "min_shared", ge=3))
        set_(self, "robust", check_bool(self.robust, "robust"))
        set_(self, "fov_range_deg", check_interval(self.fov_range_deg, "fov_range_deg", gt=0, lt=180, strict=True))
        set_(self, "support_fraction", check_number(self.support_fraction, "support_fraction", gt=0, le=1))
        set_(self, "max_pairs_per_camera", check_int(self.max_pairs_per_camera, "max_pairs_per_camera", ge=1))
        set_(self, "max_pair_samples", check_int(self.max_pair_samples, "max_pair_samples", ge=8, allow_none=True))
        set_(self, "seed", check_int(self.seed, "seed", ge=0))


@dataclass(frozen=True, eq=False)
class PairCalibration:
    """One calibrated edge: ``X_j = R X_i + t`` (``j_from_i``, mm), focal lengths in px.

    focal_source : ``"hartley"`` (the linear focal lengths alone were the start) or
        ``"fov-search"`` (degenerate pair: the best of a field-of-view grid and Hartley's
        estimate, scored by the refined cost (6)).
    cost : cost (6) at the optimum. n_shared : samples both cameras see. n_inliers : samples
        kept by RANSAC among those used (all, or max_pair_samples of them).
    axis_gap_px : distance of the principal points from each other's epipolar lines
        (0 = optical axes coplanar = Hartley's formula degenerate).
    """

    cam_i: str
    cam_j: str
    n_shared: int
    n_inliers: int
    f_i: float
    f_j: float
    j_from_i: object
    focal_source: str
    cost: float
    axis_gap_px: float


@dataclass(frozen=True, eq=False)
class ViewGraphSummary:
    """The view graph as calibrated.

    edges : tuple of ``(a, b, n_shared)`` for every pair with ``n_shared >= min_shared``,
        undirected, names in natural order.
    paths : ``{camera: (camera, ..., reference)}`` for every calibrated camera.
    left_out : tuple of ``(camera, reason)`` for cameras not calibrated.
    """

    edges: tuple
    paths: dict
    left_out: tuple


@dataclass(frozen=True, eq=False)
class PaperCalibration:
    """Result of :func:`calibrate_paper`: the rig (world = reference camera) and how it was made."""

    rig: Rig
    reference: str
    pairs: tuple
    graph: ViewGraphSummary


def left_out_reasons(obs: WandObservations, G, comp: set, reference: str, min_shared: int,
                      failed: dict | None = None) -> list:
    """``(camera, reason)`` for every camera outside the calibrated component, natural order.

    ``failed`` maps camera pairs whose calibration failed (and that ``G`` no longer has) to why."""
    import networkx as nx

    M = shared_counts(obs)
    failed = failed or {}
    out = []
    for n in sorted(set(obs.camera_names) - comp, key=natural_key):
        k = obs.index(n)
        best = max((int(M[k, j]) for j in range(obs.n_cams) if j != k), default=0)
        mine = [f"{a}-{b}: {why}" for (a, b), why in failed.items() if n in (a, b)]
        if mine:
            why = ("its pairs with the calibrated cameras could not be calibrated (" + "; ".join(mine) +
                   "): record more wand samples it shares with them")
        elif M[k, k] == 0:
            why = ("sees all three markers A, B, C in no frame" if obs.n_markers == 3 else
                   "sees both ends A and C of the wand in no frame")
        elif best < min_shared:
            why = (f"shares at most {best} wand samples with any other camera (need {min_shared}): "
                   "wave the wand where it overlaps the others")
        else:
            group = ", ".join(sorted(nx.node_connected_component(G, n), key=natural_key))
            why = (f"its group ({group}) shares fewer than {min_shared} wand samples with the group of "
                   f"{reference}: wave the wand where the two groups overlap")
        out.append((n, why))
    return out


FOCAL_AGREEMENT = 2.0
"""A pair whose focal for a camera differs from the median of that camera's pairs (three or more)
by more than this factor is dropped from the view graph (:func:`_focal_outliers`)."""


def _focal_outliers(pair_focals: dict, failed: dict) -> list:
    """``(a, b, reason)`` for the calibrated pairs (not in ``failed``) whose focal for one of their
    cameras is off the median of that camera's pairs by more than :data:`FOCAL_AGREEMENT`.

    Where the views are narrow (a long lens: nearly affine cameras) cost (6) holds the focal
    only loosely and a pair can run off along it (seen: 2.6 million px against 22,000-26,000
    from the camera's other pairs on the real 2-ball recording); its pose is then wrong too, so
    the pair leaves the graph rather than only the average. A camera with fewer than three pairs
    has no median to judge by."""
    live = {e: f for e, f in pair_focals.items() if e not in failed}
    mine = _focals_by_camera(live)
    out = []
    for (a, b), (fa, fb) in sorted(live.items(), key=lambda e: (natural_key(e[0][0]), natural_key(e[0][1]))):
        for n, f in ((a, fa), (b, fb)):
            if len(mine[n]) < 3:
                continue
            med = float(np.median(mine[n]))
            if not 1.0 / FOCAL_AGREEMENT <= f / med <= FOCAL_AGREEMENT:
                out.append((a, b, f"its focal for {n}, {f:.0f} px, is more than {FOCAL_AGREEMENT:g} times off the "
                                  f"median {med:.0f} px of {n}'s {len(mine[n])} pairs"))
                break
    return out


def _focals_by_camera(pair_focals: dict) -> dict:
    """``{camera: [its focal in each pair]}`` of ``pair_focals`` ((a, b) -> (f_a, f_b))."""
    mine = {}
    for (a, b), (fa, fb) in pair_focals.items():
        mine.setdefault(a, []).append(fa)
        mine.setdefault(b, []).append(fb)
    return mine


def _focal_hint(pair_focals: dict, failed: dict, a: str, b: str) -> tuple | None:
    """``(f_a, f_b)``: the median focal of each camera over its pairs calibrated so far (not in
    ``failed``), None for a camera without one, or None if neither has one. A start's degenerate
    pair begins from these instead of the field-of-view search
    (:func:`wandcal.calib.pairwise.calibrate_pair` ``focal_hint``)."""
    mine = _focals_by_camera({e: f for e, f in pair_focals.items() if e not in failed})
    if a not in mine and b not in mine:
        return None
    return tuple(float(np.median(mine[n])) if n in mine else None for n in (a, b))


def _start_intrinsics(f_px: float, spec, known: Intrinsics | None, refine_known: bool) -> Intrinsics:
    """A camera of the start rig: the paper's (focal ``f_px``, principal point at the image
    centre, no distortion), or the known intrinsics, their focals scaled to ``f_px`` when refined."""
    if known is None:
        return Intrinsics.from_focal(f_px, spec.width, spec.height)
    if not refine_known:
        return known
    s = f_px / known.f_px
    return Intrinsics(known.fx * s, known.fy * s, known.cx, known.cy, known.dist, known.model)


def specs_by_name(obs: WandObservations, specs, reference: str | None) -> dict:
    """``{camera: CameraSpec}`` for the cameras of ``obs``; ValueError for a camera without a
    spec (cameras.json) or a ``reference`` that is not a camera of ``obs``."""
    spec_of = {s.name: s for s in specs}
    missing = [n for n in obs.camera_names if n not in spec_of]
    if missing:
        raise ValueError(f"no image size (cameras.json) for cameras {', '.join(missing)}")
    if reference is not None and reference not in obs.camera_names:
        raise ValueError(f"reference camera {reference!r} is not among the cameras {', '.join(obs.camera_names)}")
    return spec_of


def checked_start_inputs(obs: WandObservations, specs, wand: Wand, reference: str | None, config: PaperConfig | None,
                         known: dict | None, refine_known: bool) -> tuple:
    """A wand start's arguments checked (those of :func:`calibrate_paper`): ``(config, known,
    spec_of, G)``, the defaults filled in, ``{camera: CameraSpec}`` and the view graph
    (:func:`wandcal.calib.viewgraph.build_view_graph` at ``config.min_shared``)."""
    config = config or PaperConfig()
    known = {} if known is None else dict(known)
    for name, intr in known.items():
        check_instance(intr, Intrinsics, f"known intrinsics of camera {name}")
    check_bool(refine_known, "refine_known")
    check_instance(obs, WandObservations, "obs")
    check_wand_markers(check_instance(wand, Wand, "wand"), obs.marker_names)
    spec_of = specs_by_name(obs, specs, reference)
    return config, known, spec_of, build_view_graph(obs, config.min_shared)


def calibrate_paper(obs: WandObservations, specs, wand: Wand, reference: str | None = None,
                    config: PaperConfig | None = None, known: dict | None = None,
                    refine_known: bool = False) -> PaperCalibration:
    """Calibrate a rig from ordered wand observations by the paper's method.

    Parameters
    ----------
    obs : WandObservations
        Ordered A, B, C pixels per camera and sample (B all NaN for a 2-marker wand).
    specs : sequence of CameraSpec
        Image sizes, one per camera of ``obs`` (extra specs are ignored).
    wand : Wand
        Its markers must be those of ``obs`` (``obs.marker_names``).
    reference : str, optional
        Camera that defines the world (``X_world = X_reference``). Default: the first camera in
        natural order of the calibrated component.
    config : PaperConfig, optional
    known : dict camera -> Intrinsics, optional
        Known intrinsics (K and distortion) of some or all cameras: their pairs start from the
        undistorted pixels and the known focals (:func:`wandcal.calib.pairwise.calibrate_pair`
        ``known_i``, ``known_j``), and the rig's camera carries the known K and distortion.
        Names that are not cameras of ``obs`` are ignored.
    refine_known : bool
        The known focals are refined in each pair's cost (6) too, and the rig's known cameras
        get the averaged focal (fx and fy scaled alike; principal point and distortion as
        known). By default they are held.

    Returns
    -------
    PaperCalibration

    Raises
    ------
    ValueError
        A camera of ``obs`` without a spec, an unknown reference, or a wand whose markers are not
        those of ``obs`` (a 2-marker wand on A, B, C observations or the reverse).
    CalibrationError
        No pair of cameras shares ``min_shared`` samples, or the reference's cameras are all
        too weakly connected.
    """
    config, known, spec_of, G = checked_start_inputs(obs, specs, wand, reference, config, known, refine_known)
    if G.number_of_edges() == 0:
        raise CalibrationError(f"no pair of cameras shares {config.min_shared} or more wand samples: "
                               "wave the wand where the cameras' views overlap")
    rng = np.random.default_rng(config.seed)
    seen = obs.seen()
    start_only = config.max_pair_samples is not None
    score_samples = max(config.min_shared, config.max_pair_samples // START_SCORE_FRACTION) if start_only else None
    pairs, edge_poses, pair_focals, failed = [], {}, {}, {}
    given_reference = reference
    while True:  # a pair that cannot be calibrated leaves the graph; its cameras go another way or are left out
        H = G.copy()
        H.remove_edges_from(failed)
        comp = choose_component(H, given_reference)
        if len(comp) < 2:
            why = "; ".join(failed.values())
            raise CalibrationError(f"reference camera {given_reference} shares fewer than {config.min_shared} wand "
                                   "samples with every other camera: choose another --reference or record more "
                                   "overlap" if not failed else f"no camera pair could be calibrated: {why}")
        reference = min(comp, key=natural_key) if given_reference is None else given_reference
        nodes = sorted(comp, key=natural_key)
        paths = shortest_paths(H, reference, nodes)
        needed = {tuple(sorted(p[k:k + 2], key=natural_key)) for p in paths.values() for k in range(len(p) - 1)}
        needed |= well_supported_edges(H, nodes, config.support_fraction, min(
            config.max_pairs_per_camera, START_PAIRS_PER_CAMERA) if start_only else config.max_pairs_per_camera)
        todo = sorted((e for e in needed if e not in edge_poses),
                      key=lambda e: (natural_key(e[0]), natural_key(e[1])))
        new_failure = False
        for a, b in todo:
            ia, ib = obs.index(a), obs.index(b)
            idx = np.flatnonzero(seen[ia] & seen[ib])
            n_shared = int(idx.size)
            if config.max_pair_samples is not None and n_shared > config.max_pair_samples:
                idx = np.sort(rng.choice(idx, config.max_pair_samples, replace=False))
            try:
                r = calibrate_pair(obs.uv[ia, idx], obs.uv[ib, idx], spec_of[a], spec_of[b], wand,
                                   rho1=config.rho1, rho2=config.rho2, robust=config.robust,
                                   fov_range_deg=tuple(config.fov_range_deg), rng=rng, score_samples=score_samples,
                                   n_refine=1 if start_only else 2,
                                   refine_tol=START_REFINE_TOL if start_only else 1e-14,
                                   known_i=known.get(a), known_j=known.get(b), refine_known=refine_known,
                                   focal_hint=_focal_hint(pair_focals, failed, a, b) if start_only else None)
            except CalibrationError as e:
                failed[(a, b)] = str(e)
                new_failure = True
                log.warning("pair %s-%s (%d shared samples) dropped from the view graph: %s", a, b, n_shared, e)
                continue
            log.info("pair %s-%s: %d of %d samples, f %.1f / %.1f px (%s), cost %.3g", a, b, idx.size, n_shared,
                     r.f_i, r.f_j, r.focal_source, r.cost)
            pairs.append(PairCalibration(a, b, n_shared, len(r.inlier_samples), r.f_i, r.f_j, r.j_from_i,
                                         r.focal_source, r.cost, r.hartley.axis_gap_px))
            edge_poses[(a, b)] = r.j_from_i
            pair_focals[(a, b)] = (r.f_i, r.f_j)
        for a, b, why in _focal_outliers(pair_focals, failed):
            failed[(a, b)] = why
            new_failure = True
            log.warning("pair %s-%s dropped from the view graph: %s", a, b, why)
        if not new_failure:
            break
    left_out = left_out_reasons(obs, H, comp, reference, config.min_shared, failed)
    for n, why in left_out:
        log.warning("camera %s left out: %s", n, why)
    pairs = [p for p in pairs if (p.cam_i, p.cam_j) in needed]
    edge_poses = {e: v for e, v in edge_poses.items() if e in needed}
    pair_focals = {e: v for e, v in pair_focals.items() if e in needed}
    G = H
    poses = chain_poses(paths, edge_poses)
    focals = average_focals(pair_focals, G, nodes, config.support_fraction)
    cams = tuple(Camera(n, spec_of[n].width, spec_of[n].height, _start_intrinsics(
        focals[n], spec_of[n], known.get(n), refine_known), poses[n]) for n in nodes)
    summary = ViewGraphSummary(graph_edges(G), {n: tuple(p) for n, p in paths.items()}, tuple(left_out))
    return PaperCalibration(Rig(cams, f"camera:{reference}"), reference, tuple(pairs), summary)


def calibrate_paper_central_first(obs: WandObservations, specs, wand: Wand, reference: str | None = None,
                                  config: PaperConfig | None = None, known: dict | None = None,
                                  refine_known: bool = False) -> PaperCalibration:
    """:func:`calibrate_paper` on the central views (:func:`wandcal.calib.lens_models.central_views`)
    where it places every camera the view graph of all the views can (the cameras left out, and
    why, are then those of all the views), else on every view.

    A pinhole start of a wide lens: no pinhole fits its outer views, and the pairs on them search
    the field of view pair after pair, where the central views are nearly a pinhole's."""
    config, known, _, G = checked_start_inputs(obs, specs, wand, reference, config, known, refine_known)
    extra = dict(known=known, refine_known=refine_known)
    if G.number_of_edges():
        comp = choose_component(G, reference)
        try:
            got = calibrate_paper(central_views(obs, specs), specs, wand, reference, config, **extra)
        except CalibrationError as e:
            log.info("start on the central views failed (%s): the paper's pairs on every view", e)
        else:
            if set(got.rig.names) == comp:
                left = left_out_reasons(obs, G, comp, got.reference, config.min_shared)
                return replace(got, graph=replace(got.graph, left_out=tuple(left)))
            log.info("start on the central views placed %d of %d cameras: the paper's pairs on every view",
                     len(got.rig.names), len(comp))
    return calibrate_paper(obs, specs, wand, reference, config, **extra)
