"""The bundle adjustment's start by resection: one camera pair by the paper's method, every other
camera placed on the wand markers it triangulates.

For ``--method bundle`` the start only has to reach the bundle adjustment's basin. The paper's
start (:func:`wandcal.calib.paper.calibrate_paper`) refines cost (6) on about two pairs per camera
and chains them over the view graph; this one refines a single pair:

1. the pair of cameras sharing most wand samples (ties: natural order), by the paper's method
   (:func:`wandcal.calib.pairwise.calibrate_pair`, on at most ``max_pair_samples`` of them, as
   the paper's start for the bundle adjustment does, its field-of-view starts scored on
   :data:`FIRST_SCORE_SAMPLES`): two focals and a pose in mm, the wand's lengths setting the scale.
   Where the pair is every camera there is to calibrate, the best scored start is the start: the
   refinement of cost (6) on all the samples would only do what the bundle adjustment over the
   same samples does next (it serves the resections' markers, which a 2-camera rig has none of),
   and the bundle adjustment reaches the same rig from either start;
2. every wand marker both cameras see, triangulated;
3. every other camera, most triangulated markers first, resected from at most
   :data:`RESECTION_SAMPLES` samples' worth of them (:mod:`wandcal.calib.resection`): a DLT
   resection's focal (fitted on every marker, then refitted on those within the threshold: the
   markers come from a pair that fits the wand, so few are outliers, and the pose's
   perspective-n-point RANSAC stands behind it), then perspective-n-point and Levenberg-Marquardt with the focal
   (a known camera keeps its own unless refined); the markers that then have two placed views
   are triangulated (each marker once: its first views place it).

A camera costs one resection where the paper's start spent about two cost (6) refinements on it
(``wandcal bench scale`` times both). Cameras outside the view graph's component
(:func:`wandcal.calib.viewgraph.choose_component`) are left out with the paper's start's reasons.
Where a step fails -- the pair's calibration, a camera that sees too few triangulated markers
(cameras that share samples only along a chain) or whose markers fit no pose (fewer than
:data:`MIN_INLIER_FRACTION` of them within :data:`PLACE_THRESHOLD_PX`) -- :func:`calibrate_resection`
returns None and the caller takes the paper's start.
"""

from __future__ import annotations

import logging

import networkx as nx
import numpy as np

from wandcal.calib.camera import Camera, Pose, Rig, Wand
from wandcal.calib.errors import CalibrationError
from wandcal.calib.observations import WandObservations, natural_key
from wandcal.calib.pairwise import MAX_WAND_MISFIT, _centred, calibrate_pair, focal_from_fov, wand_misfit
from wandcal.calib.paper import (START_REFINE_TOL, PairCalibration, PaperCalibration,
                                 PaperConfig, ViewGraphSummary, left_out_reasons, _start_intrinsics,
                                 checked_start_inputs)
from wandcal.calib.resection import dlt_focal, resect_camera, triangulate_placed
from wandcal.calib.viewgraph import choose_component, graph_edges

__all__ = ["MIN_INLIER_FRACTION", "PLACE_THRESHOLD_PX", "calibrate_resection"]

log = logging.getLogger(__name__)

PLACE_THRESHOLD_PX = 10.0
"""Reprojection error (px) within which a marker counts for a resected camera and a triangulated
marker keeps a view: loose, as the start's focals are a few % off (the single LED's start uses
the same bound, :class:`wandcal.calib.point_start.PointStartConfig` ``place_threshold_px``)."""
MIN_INLIER_FRACTION = 0.8
"""A resected camera must fit at least this fraction of its markers within
:data:`PLACE_THRESHOLD_PX` (a placed camera at 0.5 px noise fits all of them); fewer, and the
start falls back to the paper's pairs."""
FIRST_SCORE_SAMPLES = 60
"""The first pair's focal starts (its field-of-view search) are scored on this many of its samples
(at least ``config.min_shared``; the paper's start scores on a third of them)."""
FIRST_AGREE = 2
"""The first pair's scoring of focal starts stops once this many agree on the lowest cost (6)
(the paper's pairs: 3)."""
RESECTION_SAMPLES = 300
"""Each camera is resected on at most this many samples' worth of triangulated markers
(``config.max_pair_samples`` if lower; the first pair keeps ``max_pair_samples``). Measured on
bench scale's rings (sigma 0.5 px) against 600: the start's worst camera as close to the truth
(12 x 2000: 1.7 % / 0.27 deg / 25 mm against 1.4 % / 0.26 deg / 19 mm; 24 x 5000: 2.1 % / 0.55
deg / 35 mm against 2.4 % / 0.52 deg / 34 mm) and the bundle adjustment from it as many steps;
the first pair on 300 samples instead put the 24-camera start's worst camera at 1.1 deg / 63 mm
and cost the bundle adjustment a step."""
FIRST_FINAL_TOL = 1e-5
"""Tolerance of the first pair's full refinement (its scoring keeps ``START_REFINE_TOL``, 1e-8,
which the agreement of starts needs): the start's rig the same to 0.01 mm on bench scale's rings
(2 x 400 to 24 x 5000), one Jacobian fewer."""
N_FOV = 6
"""Focals of the resection's field-of-view grid, tried where the DLT focal fails or misfits."""


def calibrate_resection(obs: WandObservations, specs, wand: Wand, reference: str | None = None,
                        config: PaperConfig | None = None, known: dict | None = None,
                        refine_known: bool = False) -> PaperCalibration | None:
    """The start of the module docstring, or None where it cannot place every camera.

    Parameters are those of :func:`wandcal.calib.paper.calibrate_paper`; ``config.max_pair_samples``
    (default 600 here when unset) bounds the first pair's samples, and each resection's with
    :data:`RESECTION_SAMPLES`.

    Returns
    -------
    PaperCalibration or None
        ``pairs``: the first pair (its cost (6) and focal source), then each resected camera
        beside the placed camera it shares most samples with (``focal_source`` ``"resection"``,
        or ``"known"`` for a held known focal; cost NaN); ``graph.paths``: the chain of cameras
        each was placed from, to the reference; ``graph.left_out``: the cameras outside the
        view graph's component, and why (as :func:`wandcal.calib.paper.calibrate_paper`).
    """
    config, known, spec_of, G = checked_start_inputs(obs, specs, wand, reference, config, known, refine_known)
    if G.number_of_edges() == 0:
        return None  # the paper's start says why
    comp = choose_component(G, reference)
    if len(comp) < 2:
        return None
    index = {n: k for k, n in enumerate(obs.camera_names)}
    names = [n for n in obs.camera_names if n in comp]  # the cameras the view graph can calibrate
    cap = config.max_pair_samples or 600
    cap_resect = min(cap, RESECTION_SAMPLES)
    rng = np.random.default_rng(config.seed)
    seen = obs.seen()
    a, b, n_shared = min(((*sorted(e, key=natural_key), d["n_shared"])
                          for *e, d in G.subgraph(comp).edges(data=True)),
                         key=lambda e: (-e[2], natural_key(e[0]), natural_key(e[1])))
    ia, ib = index[a], index[b]
    idx = np.flatnonzero(seen[ia] & seen[ib])
    if idx.size > cap:
        idx = np.sort(rng.choice(idx, cap, replace=False))
    try:
        r = calibrate_pair(obs.uv[ia, idx], obs.uv[ib, idx], spec_of[a], spec_of[b], wand, rho1=config.rho1,
                           rho2=config.rho2, robust=config.robust, fov_range_deg=tuple(config.fov_range_deg), rng=rng,
                           score_samples=max(config.min_shared, FIRST_SCORE_SAMPLES),
                           n_refine=0 if len(names) == 2 else 1, n_agree=FIRST_AGREE,
                           final_tol=FIRST_FINAL_TOL,
                           refine_tol=START_REFINE_TOL, known_i=known.get(a), known_j=known.get(b),
                           refine_known=refine_known)
    except CalibrationError as e:
        log.info("resection start: first pair %s-%s failed (%s): the paper's pairs instead", a, b, e)
        return None
    if wand_misfit(r.cost, len(r.inlier_samples), wand, config.rho1) > MAX_WAND_MISFIT:
        log.info("resection start: first pair %s-%s does not fit the wand: the paper's pairs instead", a, b)
        return None
    m = wand.n_markers
    markers = list(wand.marker_index)
    c = np.stack([_centred(obs.uv[index[n]][:, markers], spec_of[n], known.get(n)) for n in obs.camera_names])
    c = c.reshape(obs.n_cams, -1, 2)  # (camera, sample * marker, 2), about the principal point
    usable = np.repeat(seen, m, axis=1) & np.isfinite(c).all(axis=2)
    usable[[index[n] for n in obs.camera_names if n not in comp]] = False
    poses = {a: Pose(np.eye(3), np.zeros(3)), b: r.j_from_i}
    focal = {a: r.f_i, b: r.f_j}
    records = [PairCalibration(a, b, n_shared, len(r.inlier_samples), r.f_i, r.f_j, r.j_from_i, r.focal_source,
                               r.cost, r.hartley.axis_gap_px)]
    X = np.full((c.shape[1], 3), np.nan)
    n_views = usable[ia].astype(np.int64) + usable[ib]  # each marker's views by placed cameras
    _triangulate_new(X, poses, focal, c, index, usable, n_views)
    usable_f = usable.astype(np.float32)

    def shared(p, q):
        return int(G.edges[p, q]["n_shared"]) if G.has_edge(p, q) else 0

    parents = {}
    lo, hi = config.fov_range_deg
    pending = [n for n in names if n not in poses]
    while pending:
        have = np.isfinite(X).all(axis=1)
        counts = dict(zip(pending, usable_f[[index[p] for p in pending]] @ have.astype(np.float32)))
        n = max(pending, key=lambda p: counts[p])  # ties: the first in natural order
        pts = np.flatnonzero(have & usable[index[n]])
        if pts.size < config.min_shared * m:
            log.info("resection start: camera %s sees %d triangulated markers: the paper's pairs instead", n, pts.size)
            return None
        if pts.size > cap_resect * m:
            pts = np.sort(rng.choice(pts, cap_resect * m, replace=False))
        hold = n in known and not refine_known
        if hold:  # its known focal, held (resect_camera returns it as given)
            tries = [[known[n].f_px]]
        else:
            w = spec_of[n].width
            grid = list(np.geomspace(focal_from_fov(w, hi), focal_from_fov(w, lo), N_FOV))
            f_dlt = dlt_focal(X[pts], c[index[n], pts], rng, PLACE_THRESHOLD_PX, n_sets=0)
            tries = [[f_dlt], grid] if np.isfinite(f_dlt) else [grid]
        got = None
        for focals in tries:
            got = resect_camera(X[pts], c[index[n], pts], focals, PLACE_THRESHOLD_PX, not hold)
            if got is not None and got[2] >= MIN_INLIER_FRACTION * pts.size:
                break
            got = None
        if got is None:
            log.info("resection start: camera %s fits no pose on %d markers: the paper's pairs instead", n, pts.size)
            return None
        pose, f, n_in, _ = got
        poses[n], focal[n] = pose, f
        parent = max((p for p in poses if p != n), key=lambda p: (shared(p, n), -names.index(p)))
        parents[n] = parent
        records.append(PairCalibration(parent, n, shared(parent, n), n_in, focal[parent], focal[n],
                                       poses[parent].inverse().then(pose),
                                       "known" if hold else "resection", float("nan"), float("nan")))
        log.debug("resection start: %s placed from %d of %d markers, f %.1f px", n, n_in, pts.size, focal[n])
        pending.remove(n)
        n_views += usable[index[n]]
        _triangulate_new(X, poses, focal, c, index, usable, n_views)
    ref = reference if reference is not None else min(names, key=natural_key)
    ref_pose = poses[ref]
    order = sorted(names, key=natural_key)
    cams = tuple(Camera(n, spec_of[n].width, spec_of[n].height,
                        _start_intrinsics(focal[n], spec_of[n], known.get(n), refine_known),
                        ref_pose.inverse().then(poses[n]))
                 for n in order)
    tree = nx.Graph([(a, b)] + list(parents.items()))
    paths = {n: tuple(nx.shortest_path(tree, n, ref)) for n in order}
    log.info("resection start: %s-%s by the paper's method (%s), %d cameras resected", a, b, r.focal_source,
             len(parents))
    left_out = left_out_reasons(obs, G, comp, ref, config.min_shared)
    for n, why in left_out:
        log.warning("camera %s left out: %s", n, why)
    return PaperCalibration(Rig(cams, f"camera:{ref}"), ref, tuple(records),
                            ViewGraphSummary(graph_edges(G), paths, tuple(left_out)))


def _triangulate_new(X: np.ndarray, poses: dict, focal: dict, c: np.ndarray, index: dict,
                     usable: np.ndarray, n_views: np.ndarray) -> None:
    """Triangulate, in place in ``X``, the markers not yet placed that two or more placed cameras
    see (from all of those cameras' views; views off by more than :data:`PLACE_THRESHOLD_PX` set
    aside, :func:`wandcal.calib.resection.triangulate_placed`); ``n_views``: each marker's views
    by the placed cameras."""
    cols = np.flatnonzero((n_views >= 2) & ~np.isfinite(X[:, 0]))
    if cols.size:
        X[cols] = triangulate_placed(poses, focal, c[:, cols], index, usable[:, cols], PLACE_THRESHOLD_PX)[0]
