"""Starting wand poses for the bundle adjustment, from an initial rig.

For every sample, candidate poses (A->C midpoint and unit direction, world frame) are:

- the DLT triangulation of A and C over all cameras that see the sample
  (:func:`wandcal.calib.evaluate.triangulate_samples`);
- one per camera that sees it, from that camera alone: three collinear markers with known
  spacing fix their depths along the rays (the 1-D object pose behind Zhang's 1-D
  calibration). With rays ``a, b, c`` (normalised, ``z = 1``) and depths ``la, lc``,
  ``B = (|BC| A + |AB| C) / |AC|`` lies on ray ``b``:
  ``la |BC| (b x a) + lc |AB| (b x c) = 0`` gives ``la / lc`` by least squares, and
  ``|C - A| = |AC|`` the scale.

The candidate with the lowest robust reprojection cost over the cameras that see the sample
wins. Scoring every candidate over every view costs the square of the views per sample, so the
single-camera candidates are scored only for samples seen by few cameras
(:data:`ALL_CANDIDATES_VIEWS`) and, beyond that, where the triangulation fits badly
(:data:`RESCORE_FACTOR`): many views triangulate well unless one of them is off.

Triangulation alone fails where rays are nearly parallel (two cameras with a short
baseline, as cameras 1 and 2 of the paper's six-camera rig): there the DLT point can be
hundreds of mm off, or behind a camera, and the solve would start in a wrong basin.

A 2-marker wand (ends A and C) has no B to fix the depths along one camera's rays: one camera
leaves a one-parameter family of poses, the depth ``s`` of A along ray ``a`` fixing C's,
``|s a^ - u c^| = |AC|`` (unit rays, angle ``theta`` between them):
``u = s cos(theta) +- sqrt(L^2 - s^2 sin(theta)^2)``, ``0 < s <= L / sin(theta)``. Its candidates:

- the DLT triangulation over all the cameras that see the sample (as above), its length held
  at ``|AC|``;
- where three or more cameras see it, the triangulation over all but one of them, for each (one
  bad view, e.g. with its ends exchanged, then leaves a clean candidate);
- where two see it, one per camera: the member of that camera's family that the other camera
  sees best (a grid over ``s``, both branches, then a finer grid about the best). Two nearly
  parallel rays put the triangulated point hundreds of mm off or behind a camera; the length
  does not let the depth run away.

References
----------
.. [1] Zhang, "Camera calibration with one-dimensional objects", IEEE TPAMI 26(7), 2004, sec. 3.
.. [2] Hartley & Zisserman, sec. 12.2 (linear triangulation).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.bundle_solver import loss_value
from wandcal.calib.camera import Camera, Rig, Wand
from wandcal.calib.evaluate import triangulate_samples
from wandcal.calib.observations import WandObservations
from wandcal.calib.projection import normalize_pixels, project_points


def monocular_wand_poses(xy: np.ndarray, wand: Wand) -> tuple[np.ndarray, np.ndarray]:
    """Wand poses in one camera's frame from normalised image points.

    Parameters
    ----------
    xy : (n, 3, 2) float64
        Undistorted normalised coordinates of A, B, C.
    wand : Wand

    Returns
    -------
    centers : (n, 3) A->C midpoints (mm, camera frame); NaN where the depths are not both
        positive (a degenerate or inconsistent view).
    directions : (n, 3) unit A->C directions, NaN likewise.
    """
    rays = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], axis=2)
    a, b, c = rays[:, 0], rays[:, 1], rays[:, 2]
    u = wand.bc_mm * np.cross(b, a)
    w = wand.ab_mm * np.cross(b, c)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = -np.sum(u * w, axis=1) / np.sum(u * u, axis=1)  # la / lc
        span = c - ratio[:, None] * a
        lc = wand.ac_mm / np.linalg.norm(span, axis=1)
        A = (ratio * lc)[:, None] * a
        C = lc[:, None] * c
    ok = np.isfinite(ratio) & (ratio > 0) & np.isfinite(lc)
    centers = np.where(ok[:, None], 0.5 * (A + C), np.nan)
    directions = np.where(ok[:, None], (C - A) / wand.ac_mm, np.nan)
    return centers, directions


def _triangulated_pose(rig: Rig, obs: WandObservations) -> tuple[np.ndarray, np.ndarray]:
    """A->C midpoints and unit directions (n_samples, 3) of the DLT triangulation (NaN where it fails)."""
    pts = triangulate_samples(rig, obs)
    length = np.linalg.norm(pts[:, 2] - pts[:, 0], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 0.5 * (pts[:, 0] + pts[:, 2]), (pts[:, 2] - pts[:, 0]) / length[:, None]


GRID_COARSE = 48
"""Depths tried along a camera's ray at A (geometric from 1e-3 to 1 times ``L / sin(theta)``, both branches)."""
GRID_FINE = 16
"""Depths tried between the best depth's neighbours, at each of ``GRID_LEVELS`` finer levels."""
GRID_LEVELS = 3


def _ray_family(rays_a: np.ndarray, rays_c: np.ndarray, tau: np.ndarray, sign: float,
                wand: Wand) -> tuple[np.ndarray, np.ndarray]:
    """A and C (n, g, 3) (camera frame, mm) on unit rays ``rays_a``, ``rays_c`` (n, 3), ``|AC| = L``, at
    depths ``s = tau L / sin(theta)`` (n, g) of A, on the branch ``sign`` (+1: C the farther of its
    two solutions, -1 the nearer). NaN where the branch does not exist or puts C behind the camera."""
    L = wand.ac_mm
    cos = np.clip(np.sum(rays_a * rays_c, axis=1), -1.0, 1.0)[:, None]
    sin = np.sqrt(1.0 - cos**2)
    with np.errstate(invalid="ignore", divide="ignore"):
        depth_a = tau * L / sin  # (n, g)
        depth_c = depth_a * cos + sign * np.sqrt(np.maximum(L**2 - (depth_a * sin) ** 2, 0.0))
    ok = np.isfinite(depth_c) & (depth_c > 0) & np.isfinite(depth_a) & (depth_a > 0)
    return (np.where(ok[..., None], depth_a[..., None] * rays_a[:, None], np.nan),
            np.where(ok[..., None], depth_c[..., None] * rays_c[:, None], np.nan))


def two_view_wand_poses(rays_a: np.ndarray, rays_c: np.ndarray, other, uv_other: np.ndarray,
                        wand: Wand) -> tuple[np.ndarray, np.ndarray]:
    """2-marker wand poses (camera frame) on one camera's rays that another camera sees best.

    Parameters
    ----------
    rays_a, rays_c : (n, 3)
        Unit rays of A and C in the first camera's frame.
    other : Camera
        The second camera, its pose relative to the first (``X_other = R X_first + t``).
    uv_other : (n, 2, 2)
        Its pixels of A and C.
    wand : Wand

    Returns
    -------
    centers, directions : (n, 3) A->C midpoints (mm) and unit directions in the first camera's
        frame (module docstring): on each branch the depth of A with the least squared pixel
        error in ``other`` on a grid (:data:`GRID_COARSE`), refined :data:`GRID_LEVELS` times
        between its neighbours; the better branch wins. NaN where no member of the family lies
        in front of both cameras.
    """
    n = rays_a.shape[0]
    rows = np.arange(n)

    def cost_of(A, C):  # (n, g) squared pixel error in ``other``; inf behind it or where undefined
        uv, depth = project_points(np.stack([A, C], axis=2), other.intrinsics, other.pose)
        cost = np.sum((uv - uv_other[:, None]) ** 2, axis=(2, 3))
        return np.where(np.all(depth > 0, axis=2) & np.isfinite(cost), cost, np.inf)

    best = []
    for sign in (1.0, -1.0):
        tau = np.broadcast_to(np.geomspace(1e-3, 1.0, GRID_COARSE), (n, GRID_COARSE))
        for level in range(GRID_LEVELS + 1):
            A, C = _ray_family(rays_a, rays_c, tau, sign, wand)
            cost = cost_of(A, C)
            k = np.argmin(cost, axis=1)
            if level == GRID_LEVELS:
                break
            lo = tau[rows, np.maximum(k - 1, 0)]
            hi = tau[rows, np.minimum(k + 1, tau.shape[1] - 1)]
            tau = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, GRID_FINE)
        best.append((cost[rows, k], A[rows, k], C[rows, k]))
    (cost_p, A_p, C_p), (cost_m, A_m, C_m) = best
    plus = cost_p <= cost_m
    a, c = np.where(plus[:, None], A_p, A_m), np.where(plus[:, None], C_p, C_m)
    ok = np.isfinite(np.minimum(cost_p, cost_m))
    centers = np.where(ok[:, None], 0.5 * (a + c), np.nan)
    directions = np.where(ok[:, None], (c - a) / wand.ac_mm, np.nan)
    return centers, directions


def _unit_rays(xy: np.ndarray) -> np.ndarray:
    rays = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def _triangulated_point(rig: Rig, obs: WandObservations) -> tuple[np.ndarray, np.ndarray]:
    """A single point's samples: marker A triangulated from every rig camera that sees it
    (NaN where fewer than two do, or where it lands behind one of them), direction (1, 0, 0)
    (unused: a point has none)."""
    X = triangulate_samples(rig, obs)[:, 0]
    for k, cam in enumerate(rig.cameras):
        seen = np.isfinite(obs.uv[k, :, 0]).all(axis=1)
        depth = (X - cam.pose.center) @ cam.pose.R[2]
        X[seen & ~(depth > 0)] = np.nan
    d = np.where(np.isfinite(X).all(axis=1, keepdims=True), np.array([1.0, 0.0, 0.0]), np.nan)
    return X, d


ALL_CANDIDATES_VIEWS = 6
"""Samples seen by at most this many cameras score every single-camera candidate (the cost grows
with the square of the views: each candidate is scored over every view)."""
RESCORE_FACTOR = 3.0
"""Samples seen by more cameras score the single-camera candidates only where the triangulated
candidate's largest marker error exceeds this many times the median of that error over those
samples (a view off, e.g. with A and C exchanged, or a wrong basin); elsewhere the triangulation of
that many views is the start. Measured on the 24-camera ring x 5000 samples from the paper's start
(largest errors 8-12 px, median 8 px): a single-camera candidate had won 7 samples, by less than
the triangulation's own spread, and none is rescored."""


def _needs_single_camera_candidates(n_views: np.ndarray, worst_tri: np.ndarray) -> np.ndarray:
    """(n_samples,) bool: the samples whose single-camera candidates are scored (see
    :data:`ALL_CANDIDATES_VIEWS`, :data:`RESCORE_FACTOR`); ``worst_tri`` the triangulated
    candidate's largest marker error (px, not finite where it has none or lies behind a camera)."""
    few = n_views <= ALL_CANDIDATES_VIEWS
    many = ~few & np.isfinite(worst_tri)
    if not many.any():
        return few | ~np.isfinite(worst_tri)
    limit = RESCORE_FACTOR * float(np.median(worst_tri[many]))
    return few | ~(worst_tri <= limit)


def initial_wand_poses(rig: Rig, obs: WandObservations, wand: Wand, loss: str = "soft_l1",
                       f_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The best of the candidate poses (module docstring) of every sample.

    Parameters
    ----------
    rig : Rig
        The initial rig; ``obs`` must hold its cameras (they are taken in the rig's order).
    obs : WandObservations
    wand : Wand
        Its markers are those of ``obs`` (B all NaN for a 2-marker wand).
    loss, f_scale : robust loss (scipy's names) and its scale (px) that score the candidates.

    Returns
    -------
    centers, directions : (n_samples, 3) world frame (mm; unit); NaN for samples that fewer
        than two rig cameras see whole, or that no candidate poses.
    """
    mine = obs.subset(rig.names)
    if wand.is_led:
        return _triangulated_point(rig, mine)
    uv = mine.uv
    index = list(wand.marker_index)
    seen = mine.seen()
    n = obs.n_samples
    n_views = seen.sum(axis=0)
    two = n_views >= 2
    c0, d0 = _triangulated_pose(rig, mine)
    cost0, worst0 = _candidate_costs(rig, uv, seen, two, [c0], [d0], wand, loss, f_scale)
    rescore = two & _needs_single_camera_candidates(n_views, worst0[0])
    cand_c, cand_d = [], []
    for k, cam in enumerate(rig.cameras):
        cc = np.full((n, 3), np.nan)
        dd = np.full((n, 3), np.nan)
        if wand.n_markers == 2:
            m = seen[k] & (n_views >= 3) & rescore  # all the cameras but k
            if m.any():
                others = np.array(uv[:, m])
                others[k] = np.nan
                cc[m], dd[m] = _triangulated_pose(rig, WandObservations(mine.camera_names, mine.frames[m], others,
                                                                        mine.marker_names))
            pair = seen[k] & (n_views == 2) & rescore
            for j, partner in enumerate(rig.cameras):  # k's rays, as the one other camera sees them
                m = pair & seen[j]
                if j == k or not m.any():
                    continue
                rays = _unit_rays(normalize_pixels(uv[k, m][:, index], cam.intrinsics))
                relative = Camera(partner.name, partner.width, partner.height, partner.intrinsics,
                                  cam.pose.inverse().then(partner.pose))
                c_cam, d_cam = two_view_wand_poses(rays[:, 0], rays[:, 1], relative, uv[j, m][:, index], wand)
                cc[m] = (c_cam - cam.pose.t) @ cam.pose.R  # R^T (X - t), row-wise
                dd[m] = d_cam @ cam.pose.R
        else:
            m = seen[k] & rescore
            if m.any():
                c_cam, d_cam = monocular_wand_poses(normalize_pixels(uv[k, m], cam.intrinsics), wand)
                cc[m] = (c_cam - cam.pose.t) @ cam.pose.R  # R^T (X - t), row-wise
                dd[m] = d_cam @ cam.pose.R
        cand_c.append(cc)
        cand_d.append(dd)
    cost_k, _ = _candidate_costs(rig, uv, seen, two, cand_c, cand_d, wand, loss, f_scale)
    cost = np.concatenate([cost0, cost_k])
    cand_c, cand_d = [c0] + cand_c, [d0] + cand_d
    best = np.argmin(cost, axis=0)
    centers = np.stack(cand_c)[best, np.arange(n)]
    directions = np.stack(cand_d)[best, np.arange(n)]
    bad = ~np.isfinite(cost[best, np.arange(n)]) | ~two
    centers[bad] = np.nan
    directions[bad] = np.nan
    return centers, directions


def _candidate_costs(rig: Rig, uv: np.ndarray, seen: np.ndarray, two: np.ndarray, cand_c: list, cand_d: list,
                     wand: Wand, loss: str, f_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(n_candidates, n_samples) robust reprojection cost of every candidate pose over the cameras
    that see its sample (inf where the candidate is undefined, behind a camera, or the sample has
    fewer than two views), and its largest marker error (px; inf where its cost is, NaN where undefined).

    The defined candidates are gathered into one list and scored camera by camera: each camera
    projects, at once, every candidate of every sample it sees (one projection per camera, not
    one per candidate and camera; each candidate's terms are summed in camera order).
    """
    index = list(wand.marker_index)
    n_cand, n = len(cand_c), two.shape[0]
    cc, dd = np.stack(cand_c), np.stack(cand_d)  # (n_cand, n, 3)
    ok = two[None, :] & np.all(np.isfinite(cc), axis=2) & np.all(np.isfinite(dd), axis=2)
    j_of, s_of = np.nonzero(ok)  # candidate and sample of each defined candidate
    X = wand.marker_points(cc[j_of, s_of], dd[j_of, s_of])[:, index]
    total = np.zeros(j_of.size)
    worst = np.zeros(j_of.size)
    for k, cam in enumerate(rig.cameras):
        vis = seen[k, s_of]
        if not vis.any():
            continue
        proj, depth = project_points(X[vis], cam.intrinsics, cam.pose)
        r = (proj - uv[k, s_of[vis]][:, index]).reshape(-1, 2 * len(index))
        rho = loss_value(loss, (r / f_scale) ** 2)
        per = 0.5 * f_scale**2 * rho.sum(axis=1)
        per[np.any(depth <= 0, axis=1)] = np.inf
        total[vis] += per
        worst[vis] = np.maximum(worst[vis], np.sqrt(np.max(r[:, 0::2] ** 2 + r[:, 1::2] ** 2, axis=1)))
    worst[~np.isfinite(total)] = np.inf
    cost = np.full((n_cand, n), np.inf)
    cost[j_of, s_of] = total
    largest = np.full((n_cand, n), np.nan)
    largest[j_of, s_of] = worst
    return cost, largest
