"""World frame from the origin triangle: locate its markers in 3-D and express the rig in it.

The origin triangle is three markers lying still: the right-angle corner ``O``, ``X`` at the end
of the x leg (``leg_x_mm`` from ``O``) and ``Y`` at the end of the y leg (``leg_y_mm``). Filmed by
a calibrated rig (scale in mm from the wand), each camera sees them as static blobs, among the
other static blobs of the scene (reflections, the other cameras' IR rings:
:func:`wandcal.detectors.origin.origin_candidates` keeps them all). Here

1. :func:`triangulate_static_points` matches the candidates of all cameras: every pair of
   candidates in two cameras is triangulated, kept when it reprojects within ``max_reproj_px``
   in both, extended to every other camera that has a candidate within ``max_reproj_px`` of its
   projection, and re-triangulated; a view that disagrees with the others (a marker merged with
   a neighbouring blob in that camera) is dropped; duplicates merge. Distractors and rings are
   static too, so
   several 3-D points are expected, and a few 2-view "ghosts" (rays that meet by chance);
2. :func:`locate_origin_triangle` picks, among them, the three points (using no candidate twice)
   whose distances match ``|OX| = leg_x``, ``|OY| = leg_y`` and ``|XY| = hypot(leg_x, leg_y)``
   within a relative tolerance, and labels them;
3. :func:`world_from_origin` builds the frame and :func:`align_rig_to_origin` re-expresses the
   rig in it (``world_frame = "origin"``).

The origin frame (right-handed, mm): origin at ``O``; X along ``O -> X``; Y along ``O -> Y``
made orthogonal to X (Gram-Schmidt; the measured corner is ~90 deg); ``Z = X x Y``. So Z points
to the side from which ``Y`` is 90 deg counter-clockwise from ``X``: lay the triangle so that,
seen from the cameras, going from the x leg to the y leg turns counter-clockwise, and Z points
up, towards the cameras. The fit records how many cameras are on the +Z side and logs a warning
when most are below the plane (the triangle was laid mirrored, or the legs were swapped).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Pose, Rig
from wandcal.calib.checks import check_array, check_bool, check_instance, check_number, check_positive, describe
from wandcal.calib.errors import CalibrationError
from wandcal.calib.projection import normalize_pixels, project
from wandcal.calib.triangulation import triangulate_dlt

__all__ = ["ORIGIN_MARKERS", "OriginFit", "StaticPoints", "triangulate_static_points", "locate_origin_triangle",
           "world_from_origin", "cameras_above_plane", "align_rig_to_origin"]

log = logging.getLogger(__name__)

ORIGIN_MARKERS = ("O", "X", "Y")
"""The triangle's markers: the right-angle corner, the end of the x leg, the end of the y leg."""

DEFAULT_LEG_TOLERANCE = 0.03
"""Relative tolerance on each side of the triangle (3 %); see :func:`locate_origin_triangle`."""

DEFAULT_MAX_REPROJ_PX = 2.0
"""Reprojection error (px) under which a candidate counts as an observation of a 3-D point."""

_EXTEND_ROUNDS = 3

OUTLIER_SIGMAS = 4.0
OUTLIER_MIN_PX = 0.5
"""A view of a point seen by >= 3 cameras is dropped when its residual against the point
triangulated from its other views exceeds ``max(OUTLIER_SIGMAS sigma, OUTLIER_MIN_PX)`` px:
``sigma`` is the scene's noise, from the median of those residuals over all views of all such
points (a 2-D Rayleigh's median is 1.1774 sigma), so a good view passes with probability
``1 - exp(-8)``; a marker merged with a nearby blob in one camera is off there by ~1 px. The
floor keeps an almost noise-free scene from rejecting views for hundredths of a pixel."""

_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))


@dataclass(frozen=True, eq=False)
class StaticPoints:
    """Static 3-D points matched across cameras.

    Attributes
    ----------
    points_mm : (k, 3) float64
        Positions in the rig's world frame (mm).
    index : (k, n_cams) int64
        Per point and camera (rig order), the row of that camera's candidate array that
        observes it, ``-1`` where the camera does not.
    reproj_px : (k, n_cams) float64
        Reprojection error (px) of each observation; NaN where none.
    camera_names : tuple of str
        The rig's cameras, in order.
    """

    points_mm: np.ndarray
    index: np.ndarray
    reproj_px: np.ndarray
    camera_names: tuple

    @property
    def n_views(self) -> np.ndarray:
        """(k,) number of cameras observing each point."""
        return (self.index >= 0).sum(axis=1)


@dataclass(frozen=True, eq=False)
class OriginFit:
    """The origin triangle located in a rig's world frame.

    Attributes
    ----------
    points_mm : (3, 3) float64
        ``O``, ``X``, ``Y`` (rows, :data:`ORIGIN_MARKERS` order) in the rig's world frame (mm).
    world_frame : str
        The rig's world frame in which ``points_mm`` are given (``"camera:<name>"`` or ``"origin"``).
    camera_names : tuple of str
        The rig's cameras, in order (the second axis of ``uv_px`` and ``reproj_px``).
    uv_px : (3, n_cams, 2) float64
        The candidate each camera matched to each marker (px); NaN where the camera does not see it.
    reproj_px : (3, n_cams) float64
        Reprojection error of each marker in each camera that sees it (px); NaN elsewhere.
    leg_x_mm, leg_y_mm : float
        The nominal legs (mm).
    leg_lengths_mm : (3,) float64
        Measured ``|OX|``, ``|OY|``, ``|XY|`` (mm).
    static_points : StaticPoints
        Every static 3-D point found (the triangle's and the distractors').
    n_matching_triples : int
        Distinct point triples whose sides matched within the tolerance (1 when unambiguous).
    n_cameras_above : int
        Cameras whose centre is on the +Z side of the triangle's plane (see the module docstring).
    """

    points_mm: np.ndarray
    world_frame: str
    camera_names: tuple
    uv_px: np.ndarray
    reproj_px: np.ndarray
    leg_x_mm: float
    leg_y_mm: float
    leg_lengths_mm: np.ndarray
    static_points: StaticPoints
    n_matching_triples: int
    n_cameras_above: int

    @property
    def nominal_lengths_mm(self) -> np.ndarray:
        """(3,) nominal ``|OX|``, ``|OY|``, ``|XY|`` (mm)."""
        return np.array([self.leg_x_mm, self.leg_y_mm, math.hypot(self.leg_x_mm, self.leg_y_mm)])

    @property
    def leg_errors_mm(self) -> np.ndarray:
        """(3,) measured minus nominal ``|OX|``, ``|OY|``, ``|XY|`` (mm)."""
        return self.leg_lengths_mm - self.nominal_lengths_mm

    @property
    def corner_angle_deg(self) -> float:
        """The measured angle at ``O`` (deg; 90 for a perfect triangle)."""
        a, b = self.points_mm[1] - self.points_mm[0], self.points_mm[2] - self.points_mm[0]
        c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))

    @property
    def seen_by(self) -> dict:
        """``{marker: tuple of camera names}`` for ``O``, ``X``, ``Y``."""
        return {m: tuple(n for n, e in zip(self.camera_names, self.reproj_px[k]) if np.isfinite(e))
                for k, m in enumerate(ORIGIN_MARKERS)}

    @property
    def reproj_rms_px(self) -> np.ndarray:
        """(3,) RMS reprojection error of each marker over the cameras that see it (px)."""
        return np.sqrt(np.nanmean(self.reproj_px**2, axis=1))

    @property
    def z_towards_cameras(self) -> bool:
        """Whether most cameras are on the +Z side of the triangle (see the module docstring)."""
        return 2 * self.n_cameras_above > len(self.camera_names)

    @property
    def world_from_origin(self) -> Pose:
        """``X_world = R X_origin + t`` (mm): :func:`world_from_origin` of ``points_mm``."""
        return Pose(*world_from_origin(*self.points_mm))


def world_from_origin(o_mm, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
    """The origin frame of a right-angle triangle, as the transform into the points' frame.

    Parameters
    ----------
    o_mm, x_mm, y_mm : (3,) array_like
        The corner ``O`` and the ends ``X``, ``Y`` of the x and y legs (mm, any frame "world").

    Returns
    -------
    R : (3, 3) float64
        Rotation whose columns are the origin frame's axes in world coordinates: X along
        ``O -> X``; Y along ``O -> Y`` minus its component along X; ``Z = X x Y`` (right-handed).
    t : (3,) float64
        ``O`` (mm). Together ``X_world = R X_origin + t`` (``world_from_origin``).

    Raises
    ------
    ValueError
        A point that is not a finite 3-vector, or ``O``, ``X``, ``Y`` (nearly) collinear.
    """
    o = check_array(o_mm, (3,), "o_mm")
    x = check_array(x_mm, (3,), "x_mm")
    y = check_array(y_mm, (3,), "y_mm")
    vx, vy = x - o, y - o
    nx, ny = np.linalg.norm(vx), np.linalg.norm(vy)
    if nx == 0 or ny == 0:
        raise ValueError(f"x_mm and y_mm must differ from o_mm, got O={o.tolist()} X={x.tolist()} Y={y.tolist()}")
    ex = vx / nx
    vy = vy - np.dot(vy, ex) * ex
    if np.linalg.norm(vy) < 1e-6 * ny:
        raise ValueError(f"O, X, Y must not be collinear, got O={o.tolist()} X={x.tolist()} Y={y.tolist()}")
    ey = vy / np.linalg.norm(vy)
    return np.column_stack([ex, ey, np.cross(ex, ey)]), o.copy()


def cameras_above_plane(rig: Rig, R, t) -> int:
    """Number of cameras whose centre has ``z > 0`` in the frame ``X_world = R X_new + t``."""
    R = check_array(R, (3, 3), "R")
    t = check_array(t, (3,), "t")
    centers = np.array([c.pose.center for c in rig.cameras]).reshape(-1, 3)
    return int(np.count_nonzero((centers - t) @ R[:, 2] > 0))


def _check_candidates(rig: Rig, candidates) -> list:
    """Per rig camera, its (m, 2) candidates (``(0, 2)`` for a camera without any)."""
    if not isinstance(candidates, Mapping):
        raise ValueError(f"candidates must be a dict camera name -> (m, 2) pixels, got {describe(candidates)}")
    unknown = [str(k) for k in candidates if k not in rig.names]
    if unknown:
        raise ValueError(f"candidates name camera(s) {', '.join(unknown)} not in the rig "
                         f"(cameras: {', '.join(rig.names)})")
    out = []
    for name in rig.names:
        uv = np.asarray(candidates.get(name, np.empty((0, 2))), dtype=np.float64)
        if uv.size == 0:
            uv = np.empty((0, 2))
        out.append(check_array(uv, (-1, 2), f"candidates[{name!r}]"))
    return out


def _triangulate(rig: Rig, xy: list, obs: np.ndarray) -> np.ndarray:
    """Points (n, 3) from observation indices ``obs`` (n, n_cams), -1 = not seen."""
    P = np.stack([c.pose.P for c in rig.cameras])
    pts = np.full((len(rig.cameras), len(obs), 2), np.nan)
    for c in range(len(rig.cameras)):
        seen = obs[:, c] >= 0
        pts[c, seen] = xy[c][obs[seen, c]]
    return triangulate_dlt(P, pts)


def _reproj(rig: Rig, uv: list, obs: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Reprojection errors (n, n_cams) in px of ``X`` (n, 3) at ``obs``; NaN where not seen,
    inf where seen but behind the camera or not triangulated."""
    err = np.full(obs.shape, np.nan)
    for c, cam in enumerate(rig.cameras):
        seen = obs[:, c] >= 0
        if not seen.any():
            continue
        with np.errstate(invalid="ignore"):
            p, depth = project(X[seen], cam)
            e = np.linalg.norm(p - uv[c][obs[seen, c]], axis=1)
        err[seen, c] = np.where((depth > 0) & np.isfinite(e), e, np.inf)
    return err


def _extend(rig: Rig, uv: list, X: np.ndarray, tol: float) -> np.ndarray:
    """For points ``X`` (n, 3): per camera, the nearest candidate within ``tol`` px of the
    projection (n, n_cams), -1 where none or behind the camera."""
    obs = np.full((len(X), len(rig.cameras)), -1, dtype=np.int64)
    finite = np.all(np.isfinite(X), axis=1)
    for c, cam in enumerate(rig.cameras):
        if len(uv[c]) == 0 or not finite.any():
            continue
        p, depth = project(X[finite], cam)
        d = np.linalg.norm(p[:, None, :] - uv[c][None, :, :], axis=2)
        best = np.argmin(d, axis=1)
        ok = (d[np.arange(len(best)), best] < tol) & (depth > 0)
        col = np.full(len(X), -1, dtype=np.int64)
        col[np.flatnonzero(finite)[ok]] = best[ok]
        obs[:, c] = col
    return obs


def _leave_one_out(rig: Rig, xy: list, uv: list, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A point's views (v,) and each one's residual (v,) px against the point triangulated from
    its other views."""
    views = np.flatnonzero(row >= 0)
    loo = np.repeat(row[None], len(views), axis=0)
    loo[np.arange(len(views)), views] = -1  # row r leaves out views[r]
    err = _reproj(rig, uv, np.repeat(row[None], len(views), axis=0), _triangulate(rig, xy, loo))
    return views, err[np.arange(len(views)), views]


def _drop_outlier_views(rig: Rig, xy: list, uv: list, obs: np.ndarray) -> np.ndarray:
    """``obs`` (n, n_cams) less, per point, the views that disagree with the others (see
    :data:`OUTLIER_SIGMAS`), one at a time, worst first, while >= 3 views remain."""
    obs = obs.copy()
    multi = [k for k in range(len(obs)) if np.count_nonzero(obs[k] >= 0) >= 3]
    if not multi:
        return obs
    residuals = np.concatenate([_leave_one_out(rig, xy, uv, obs[k])[1] for k in multi])
    sigma = np.median(residuals[np.isfinite(residuals)]) / _RAYLEIGH_MEDIAN if np.isfinite(residuals).any() else 0.0
    limit = max(OUTLIER_SIGMAS * sigma, OUTLIER_MIN_PX)
    for k in multi:
        while np.count_nonzero(obs[k] >= 0) >= 3:
            views, left_out = _leave_one_out(rig, xy, uv, obs[k])
            r = int(np.argmax(np.where(np.isfinite(left_out), left_out, np.inf)))
            if not left_out[r] > limit:
                break
            obs[k, views[r]] = -1
    return obs


def triangulate_static_points(rig: Rig, candidates, *, max_reproj_px: float = DEFAULT_MAX_REPROJ_PX) -> StaticPoints:
    """Match static candidates across cameras and triangulate them.

    Parameters
    ----------
    rig : Rig
        Calibrated cameras (poses world -> camera, mm).
    candidates : dict str -> (m_c, 2) array_like
        Per camera, static blob centres (px, OpenCV convention, distorted as observed); a rig
        camera that is missing or has an empty array sees none.
    max_reproj_px : float
        Largest reprojection error (px, > 0) of an observation, default 2 px: well above a
        calibrated rig's error (~0.1-0.5 px) plus the noise of a still blob (~0.02 px), and
        small enough that rays meeting by chance are rare.

    Returns
    -------
    StaticPoints
        Every point seen by >= 2 cameras within ``max_reproj_px`` in each; sorted by number of
        views (most first), then RMS reprojection error.

    Raises
    ------
    ValueError
        ``rig`` not a Rig, ``candidates`` not a mapping of rig cameras to finite (m, 2) arrays,
        or a bad ``max_reproj_px``.

    Notes
    -----
    Each pair of cameras and each pair of their candidates seeds a point (two-view DLT in
    undistorted normalised coordinates, Hartley & Zisserman sec. 12.2) kept when it lies in front
    of both cameras within ``max_reproj_px``; it is extended to the candidate nearest its
    projection in every camera (within ``max_reproj_px``) and re-triangulated from all of them,
    up to three rounds. A view that disagrees with the point's other views (a marker merged with
    another blob in that camera) is then dropped (:data:`OUTLIER_SIGMAS`). Points with the same
    observations merge; a point whose observations are a strict subset of another's is dropped.
    Two points may still share a candidate (a chance 2-view ghost through a real point's blob):
    the triangle search uses each candidate once.
    """
    rig = check_instance(rig, Rig, "rig", "a wandcal.calib.camera.Rig")
    tol = check_positive(max_reproj_px, "max_reproj_px")
    uv = _check_candidates(rig, candidates)
    n_cams = len(rig.cameras)
    xy = [normalize_pixels(u, c.intrinsics) for u, c in zip(uv, rig.cameras)]
    seeds = []
    for i, j in itertools.combinations(range(n_cams), 2):
        if len(uv[i]) == 0 or len(uv[j]) == 0:
            continue
        a, b = np.meshgrid(np.arange(len(uv[i])), np.arange(len(uv[j])), indexing="ij")
        obs = np.full((a.size, n_cams), -1, dtype=np.int64)
        obs[:, i], obs[:, j] = a.ravel(), b.ravel()
        X = _triangulate(rig, xy, obs)
        err = _reproj(rig, uv, obs, X)
        ok = np.all(np.isfinite(X), axis=1) & (np.nanmax(err, axis=1) < tol)
        seeds.append(X[ok])
    empty = StaticPoints(np.empty((0, 3)), np.empty((0, n_cams), np.int64), np.empty((0, n_cams)), tuple(rig.names))
    if not seeds or not sum(len(s) for s in seeds):
        return empty
    X = np.concatenate(seeds)
    for _ in range(_EXTEND_ROUNDS):
        obs = _extend(rig, uv, X, tol)
        obs = obs[(obs >= 0).sum(axis=1) >= 2]
        X = _triangulate(rig, xy, obs)
    if len(obs) == 0:
        return empty
    obs = np.unique(_drop_outlier_views(rig, xy, uv, np.unique(obs, axis=0)), axis=0)
    X = _triangulate(rig, xy, obs)
    err = _reproj(rig, uv, obs, X)
    good = np.all(np.isfinite(X), axis=1) & np.all(np.isnan(err) | (err < tol), axis=1)
    obs, X, err = obs[good], X[good], err[good]
    seen = obs >= 0
    # a strict subset of another point's observations (same candidates, fewer cameras)
    subset = np.array([any(k != q and seen[q][seen[k]].all() and seen[q].sum() > seen[k].sum()
                           and np.array_equal(obs[q][seen[k]], obs[k][seen[k]]) for q in range(len(obs)))
                       for k in range(len(obs))], dtype=bool)
    keep = ~subset
    obs, X, err = obs[keep], X[keep], err[keep]
    if len(obs) == 0:
        return empty
    rms = np.sqrt(np.nanmean(err**2, axis=1))
    order = np.lexsort((rms, -(obs >= 0).sum(axis=1)))
    return StaticPoints(X[order], obs[order], err[order], tuple(rig.names))


def _corner_errors(D: np.ndarray, o: int, nominal: np.ndarray) -> np.ndarray:
    """Relative side errors (k, k, 3) of ``|OX|``, ``|OY|``, ``|XY|`` for corner ``o`` and every
    ``(x, y)``, from the distances ``D`` (k, k); inf where two of ``o, x, y`` coincide."""
    lx, ly, h = nominal
    e = np.stack(np.broadcast_arrays((D[o][:, None] - lx) / lx, (D[o][None, :] - ly) / ly, (D - h) / h), axis=-1)
    ids = np.arange(len(D))
    e[(ids[:, None] == o) | (ids[None, :] == o) | (ids[:, None] == ids[None, :])] = np.inf
    return e


def _disjoint(index: np.ndarray, trio) -> bool:
    """No candidate of a camera used by two of the points ``trio``."""
    rows = index[list(trio)]
    for c in range(rows.shape[1]):
        used = rows[:, c][rows[:, c] >= 0]
        if len(np.unique(used)) < len(used):
            return False
    return True


def _no_triangle_message(static: StaticPoints, uv: list, nominal: np.ndarray, tol: float, tol_px: float) -> str:
    counts = ", ".join(f"{n} {len(u)}" for n, u in zip(static.camera_names, uv))
    k = len(static.points_mm)
    legs = (f"legs {nominal[0]:g} x {nominal[1]:g} mm (hypotenuse {nominal[2]:.1f} mm, tolerance "
            f"{100 * tol:g} %)")
    fix = ("check the --origin-legs lengths (marker centre to centre, mm) and the --wand lengths (they set "
           "the rig's scale), and that every triangle marker is in view of at least two cameras")
    if k < 3:
        return (f"origin triangle not found: only {k} static point(s) are seen by two or more cameras "
                f"(static candidates per camera: {counts}); each of the triangle's three markers must be "
                f"seen by at least two cameras, within {tol_px:g} px of the rig's "
                f"projection: move the triangle or the cameras so that each marker is in two views, "
                f"and check that the rig is calibrated")
    D = np.linalg.norm(static.points_mm[:, None] - static.points_mm[None], axis=2)
    worst = [np.abs(_corner_errors(D, o, nominal)).max(axis=-1) for o in range(k)]
    o = int(np.argmin([w.min() for w in worst]))
    x, y = np.unravel_index(np.argmin(worst[o]), worst[o].shape)
    found = []
    for name, n in zip(("|OX|", "|OY|", "|XY|"), nominal):
        err = np.where(np.triu(np.ones_like(D, bool), 1), np.abs(D - n), np.inf)
        if err.min() < tol * n:
            found.append(f"{name} ({D[np.unravel_index(np.argmin(err), err.shape)]:.1f} mm)")
    partial = (f"; some point pairs are as far apart as {', '.join(found)}, so the triangle may be there "
               f"with a marker seen by fewer than two cameras" if found else "")
    return (f"origin triangle not found: no three of the {k} static 3-D points (static candidates per camera: "
            f"{counts}) form a right triangle with {legs}; the closest has sides |OX| {D[o, x]:.1f}, "
            f"|OY| {D[o, y]:.1f}, |XY| {D[x, y]:.1f} mm (worst {100 * worst[o][x, y]:.0f} % off){partial}: {fix}")


def _static_triangle_setup(rig, candidates, leg_x_mm, leg_y_mm, leg_tolerance, max_reproj_px) -> tuple:
    """The shared first steps of :func:`locate_origin_triangle` and :func:`origin_triangle_scale`:
    arguments checked, static points triangulated, and ``(rig, lx, ly, tol, static, uv, nominal
    sides, their distance matrix)``; CalibrationError with fewer than three static points."""
    rig = check_instance(rig, Rig, "rig", "a wandcal.calib.camera.Rig")
    lx = check_positive(leg_x_mm, "leg_x_mm")
    ly = check_positive(leg_y_mm, "leg_y_mm")
    tol = check_number(leg_tolerance, "leg_tolerance", gt=0, lt=0.5, what="a fraction in (0, 0.5)")
    static = triangulate_static_points(rig, candidates, max_reproj_px=max_reproj_px)
    uv = _check_candidates(rig, candidates)
    nominal = np.array([lx, ly, math.hypot(lx, ly)])
    if len(static.points_mm) < 3:
        raise CalibrationError(_no_triangle_message(static, uv, nominal, tol, max_reproj_px))
    pts = static.points_mm
    return rig, lx, ly, tol, static, uv, nominal, np.linalg.norm(pts[:, None] - pts[None], axis=2)


def locate_origin_triangle(rig: Rig, candidates, leg_x_mm: float, leg_y_mm: float, *,
                           leg_tolerance: float = DEFAULT_LEG_TOLERANCE,
                           max_reproj_px: float = DEFAULT_MAX_REPROJ_PX, cameras_below: bool = False) -> OriginFit:
    """Find the origin triangle's markers among the static blobs of all cameras.

    Parameters
    ----------
    rig : Rig
        Calibrated cameras (world -> camera poses, mm; the scale from the wand).
    candidates : dict str -> (m_c, 2) array_like
        Per camera, the static blobs of the origin capture (px, as observed, e.g.
        :func:`wandcal.detectors.origin.origin_candidates`); cameras may be missing.
    leg_x_mm, leg_y_mm : float
        Leg lengths (mm, > 0), marker centre to centre: ``|OX|`` and ``|OY|``.
    leg_tolerance : float
        Relative tolerance in (0, 0.5) on ``|OX|``, ``|OY|`` and ``|XY| = hypot(leg_x, leg_y)``;
        default 3 %. The rig's scale comes from the wand (its lengths known to ~0.1 mm, the
        calibrated scale to ~0.1-0.5 %), the legs are tape-measured between marker centres
        (a few mm on 300-400 mm, ~1 %), and a triangulated marker is off by a fraction of a mm;
        3 % leaves room for all of them at once, while a chance triple of distractors matching
        three lengths that closely is rare.
    max_reproj_px : float
        See :func:`triangulate_static_points` (default 2 px).
    cameras_below : bool
        Accept a frame in which every camera is on the triangle's -Z side (a rig looking up at a
        triangle laid on a glass floor). Without it (default) that is refused: it is what swapped
        legs or a mirrored triangle give, and a frame with Z pointing away from every camera is
        almost never the one meant.

    Returns
    -------
    OriginFit
        ``O``, ``X``, ``Y`` in the rig's world frame, with their observations and errors.

    Raises
    ------
    ValueError
        Bad ``rig``, ``candidates``, leg lengths or tolerances (the message names the argument).
    CalibrationError
        Fewer than three static points seen by two or more cameras, or no three that form the
        triangle: the message lists the candidates per camera and the closest triple found. Or
        every camera is on the -Z side and not ``cameras_below``: the message says which legs
        to try.

    Notes
    -----
    Every ordered triple ``(O, X, Y)`` of distinct static points whose observations share no
    candidate is scored by its relative side errors; those within ``leg_tolerance`` on all three
    sides match, and the lowest RMS relative error wins. When the legs are (nearly) equal, the
    labelling with ``X`` and ``Y`` swapped matches too; then the one whose ``Z = X x Y`` points
    towards most cameras is taken. A warning is logged when more than one distinct point triple
    matches, or when most cameras are below the plane (``Z`` away from them).
    """
    cameras_below = check_bool(cameras_below, "cameras_below")
    rig, lx, ly, tol, static, uv, nominal, D = _static_triangle_setup(rig, candidates, leg_x_mm, leg_y_mm,
                                                                      leg_tolerance, max_reproj_px)
    k, pts = len(static.points_mm), static.points_mm
    score = {}
    for o in range(k):
        e = _corner_errors(D, o, nominal)
        for x, y in np.argwhere(np.all(np.abs(e) < tol, axis=-1)):
            if _disjoint(static.index, (o, x, y)):
                score[(o, int(x), int(y))] = float(np.sqrt(np.mean(e[x, y] ** 2)))
    if not score:
        raise CalibrationError(_no_triangle_message(static, uv, nominal, tol, max_reproj_px))
    matches = list(score)
    best = min(matches, key=lambda t: score[t])
    n_sets = len({frozenset(t) for t in matches})
    if n_sets > 1:
        log.warning("origin triangle: %d distinct triples of static points match legs %g x %g mm within %g %%; "
                    "taking the best (RMS side error %.2f %%)", n_sets, lx, ly, 100 * tol, 100 * score[best])
    swapped = (best[0], best[2], best[1])
    if swapped in score:  # legs (nearly) equal: pick the labelling with Z towards the cameras
        above = {t: cameras_above_plane(rig, *world_from_origin(*pts[list(t)])) for t in (best, swapped)}
        if above[swapped] > above[best]:
            best = swapped
    trio = list(best)
    R, t = world_from_origin(*pts[trio])
    n_above = cameras_above_plane(rig, R, t)
    if n_above == 0 and not cameras_below:
        raise CalibrationError(
            f"origin triangle: none of the {len(rig.cameras)} cameras is on its +Z side (Z = X x Y points away "
            f"from all of them): the legs are probably swapped (is O to X {ly:g} mm? then give the legs as "
            f"{ly:g},{lx:g}), or the triangle was laid mirrored (seen from the cameras, the y leg must be 90 deg "
            f"counter-clockwise from the x leg)")
    if 2 * n_above <= len(rig.cameras):
        log.warning("origin triangle: only %d of %d cameras are on its +Z side (Z = X x Y points away from "
                    "them); lay the triangle so that, seen from the cameras, the y leg is 90 deg "
                    "counter-clockwise from the x leg, or check that the legs are not swapped",
                    n_above, len(rig.cameras))
    index = static.index[trio]
    uv_px = np.full((3, len(rig.cameras), 2), np.nan)
    for m in range(3):
        for c in np.flatnonzero(index[m] >= 0):
            uv_px[m, c] = uv[c][index[m, c]]
    lengths = np.array([D[best[0], best[1]], D[best[0], best[2]], D[best[1], best[2]]])
    return OriginFit(pts[trio].copy(), rig.world_frame, tuple(rig.names), uv_px, static.reproj_px[trio].copy(),
                     lx, ly, lengths, static, n_sets, n_above)


def origin_triangle_scale(rig: Rig, candidates, leg_x_mm: float, leg_y_mm: float, *,
                          leg_tolerance: float = DEFAULT_LEG_TOLERANCE,
                          max_reproj_px: float = DEFAULT_MAX_REPROJ_PX) -> float:
    """The factor that makes the origin triangle's legs ``leg_x_mm``, ``leg_y_mm`` in a rig known
    only up to scale (a single LED's): the static points are triangulated as by
    :func:`locate_origin_triangle`, and every ordered triple ``(O, X, Y)`` is scaled by its least-
    squares factor onto ``(|OX|, |OY|, |XY|)``; the triple whose scaled sides are all within
    ``leg_tolerance`` with the lowest RMS relative error gives the factor. The shape alone must
    match (two ratios), so ``locate_origin_triangle`` on the scaled rig then finds the same
    triple (its three lengths within the tolerance).

    Raises
    ------
    ValueError
        Bad arguments (as :func:`locate_origin_triangle`'s).
    CalibrationError
        Fewer than three static points, or no triple of the triangle's shape.
    """
    rig, lx, ly, tol, static, uv, nominal, D = _static_triangle_setup(rig, candidates, leg_x_mm, leg_y_mm,
                                                                      leg_tolerance, max_reproj_px)
    k = len(static.points_mm)
    best = None
    for o in range(k):
        sides = np.stack(np.broadcast_arrays(D[o][:, None], D[o][None, :], D), axis=-1)  # (k, k, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.sum(sides * nominal, axis=-1) / np.sum(sides**2, axis=-1)
            e = (s[..., None] * sides - nominal) / nominal
        ids = np.arange(k)
        e[(ids[:, None] == o) | (ids[None, :] == o) | (ids[:, None] == ids[None, :])] = np.inf
        for x, y in np.argwhere(np.all(np.abs(e) < tol, axis=-1)):
            if _disjoint(static.index, (o, x, y)):
                rms = float(np.sqrt(np.mean(e[x, y] ** 2)))
                if best is None or rms < best[0]:
                    best = (rms, float(s[x, y]))
    if best is None:
        raise CalibrationError("origin triangle not found: no three of the "
                               f"{k} static 3-D points have the shape of a right triangle with legs {lx:g} x {ly:g} "
                               f"(tolerance {100 * tol:g} %), at any scale: check --origin-legs and that every "
                               "triangle marker is in view of at least two cameras")
    return best[1]


def align_rig_to_origin(rig: Rig, fit: OriginFit) -> Rig:
    """The rig expressed in the origin triangle's frame (``world_frame = "origin"``).

    Parameters
    ----------
    rig : Rig
        The rig the triangle was located in (same world frame and cameras as ``fit``).
    fit : OriginFit
        From :func:`locate_origin_triangle`.

    Returns
    -------
    Rig
        Poses ``X_cam = R' X_origin + t'`` (mm) with ``O`` at the origin, ``X`` on +X and ``Y`` in
        the XY plane (+Y side); intrinsics unchanged.

    Raises
    ------
    ValueError
        ``rig`` or ``fit`` of the wrong type, or ``fit`` located in another rig (world frame or
        camera names differ).
    """
    rig = check_instance(rig, Rig, "rig", "a wandcal.calib.camera.Rig")
    check_instance(fit, OriginFit, "fit")
    if fit.world_frame != rig.world_frame or tuple(fit.camera_names) != tuple(rig.names):
        raise ValueError(f"fit was located in a rig with world frame {fit.world_frame!r} and cameras "
                         f"{', '.join(fit.camera_names)}, got rig with {rig.world_frame!r} and "
                         f"{', '.join(rig.names)}")
    return rig.transformed(fit.world_from_origin, "origin")
