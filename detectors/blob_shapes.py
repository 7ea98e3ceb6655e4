"""Blobs whose shape says they are not one marker at one place: fused markers and long streaks.

A wand pointing at a camera puts two of its markers on nearly the same pixels: they *fuse* into
one blob whose centroid lies between them, a place no marker is. A marker moving fast during the
exposure smears into a *streak*; its centroid is the marker's mean position over the exposure,
which strays from the mid-exposure position as the path curves (by ``s^2 / (24 R)`` px for a
streak of length ``s`` on a path of radius ``R``: 0.03 px at s = 6, 0.3 px at s = 20 for R = 60
px, measured below). Neither is a measurement to trust, and a frame showing one must not be
measured as if the wand were whole.

:func:`elongated_blobs` finds them in one frame. The blob detector
(:func:`wandcal.detectors.blobs.detect_blobs`) already drops every component with circularity
below :attr:`~wandcal.detectors.blobs.BlobConfig.min_circularity` (0.5 by default: a streak longer
than six times the marker's own standard deviation across it, about 1.5 marker diameters; two
equal markers more than 3.5 of those sigmas apart); those are found again here, the detector run
with no circularity filter, and each is *streak* or *fused*. Blobs the detector keeps but whose
circularity is under :data:`CHECK_CIRCULARITY` are checked for the fused signature too (a pair
overlapping by more than half is round enough to pass the filter).

Fused or streak: the profile along the blob's major axis is the marker's own profile convolved
with a box of length ``s`` (a streak) or with two points ``d`` apart (two fused markers).
Cumulants add under convolution, so with the marker's own variance and fourth cumulant taken
from the minor axis (the marker is round), the excess along the major axis, ``V = var_major -
var_minor`` and ``k4 = k4_major - k4_minor``, has ``rho = -k4 / V^2`` = 1.2 for a box and 2 for
two equal points (``6 - 1 / (w (1 - w))`` for weights ``w, 1 - w``: 1.24 at 0.3/0.7).
:data:`FUSED_RHO` = 1.6 lies between. Measured on rendered blobs (the renderer's disks of
radius 3 px, PSF 0.8 px, 2 DN noise; ``tests/detectors/test_blob_shapes.py``): streaks of 6 to
20 px rho 1.22-1.30, saturated ones (clipped at 255) 1.29-1.50 once dropped (10 px and more);
fused equal pairs 4 to 7 px apart 1.97-2.45, pairs at 1 : 0.6 brightness 1.72-2.80. On ci-small
(seed 5) 163 of the 164 frames it skips as fused or streak show two markers within 10 px in the
ground truth (the other had no wand found anyway), and no single marker is flagged (all have circularity >= 0.95). A saturated blob's
profile is clipped, which is not a convolution: rendered saturated streaks of 6-8 px (kept by the
detector) reach rho 1.7-2.1 and would be called fused; measured on the stress preset (8 ms blur,
120 frames, seed 3) and the wide preset (4 ms blur, fisheye, 150 frames, seed 1), no wand frame is
lost to that (observations.csv identical with and without this module). What no blob shape can
tell: markers fused almost exactly (under ~1.5 px apart, a round blob); those frames lack a
marker and are skipped for that ("fewer than three candidates").

:func:`untrusted_frames` then decides, per camera, which frames the elongated blobs spoil: set
aside the ones that stay put (a static elongated reflection, learned as the static distractors
are), a frame is spoiled when one lies on or next to the identified wand (so it is, or hides, one
of its markers) or when no wand was identified there at all (then it says why).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from wandcal.calib.checks import check_instance
from wandcal.detectors.blobs import BlobConfig, _threshold_level, detect_blobs, to_grey
from wandcal.detectors.distractors import is_static, learn_static_blobs

__all__ = ["AXIS_TOLERANCE_RAD", "CHECK_CIRCULARITY", "ELONGATED_COLUMNS", "FUSED", "FUSED_RHO", "KINDS",
           "MIN_EXCESS", "STREAK", "elongated_blobs", "no_elongated", "shape_moments", "untrusted_frames"]

ELONGATED_COLUMNS = ("u", "v", "kind", "sigma_major_px", "angle_rad", "length_px")
"""Columns of :func:`elongated_blobs`'s array: centre (px), :data:`FUSED` or :data:`STREAK`, the
standard deviation of the blob's light along its major axis (px), that axis's direction (radians
from the u axis towards v, in [-pi/2, pi/2]) and the blob's smear ``sqrt(12 V)`` (px: the length
of the streak that would spread a round marker so; 1.73 times the distance of two fused points)."""
FUSED = 1.0
STREAK = 2.0
KINDS = {FUSED: "fused", STREAK: "streak"}
"""The skip reason of each kind (detect_report.json ``skipped``)."""
CHECK_CIRCULARITY = 0.7
"""Kept blobs less round than this are checked for the fused signature: two equal markers 3 px
apart (radius 3 px) have 0.75, 4 px apart 0.66; single sharp markers on ci-small have >= 0.95."""
MIN_EXCESS = 1.2
"""...and only when their excess variance along the major axis is at least this many times the
minor axis's variance (``V / var_minor``; below it rho is dominated by the marker's own shape:
measured 1.6-3.4 on single blurred markers of the stress preset with 0.4-0.9)."""
FUSED_RHO = 1.6
"""``rho`` (module docstring) from which an elongated blob is two fused markers rather than a streak."""
AXIS_TOLERANCE_RAD = math.radians(10.0)
"""A streak-shaped blob whose major axis points (within this angle) at a round blob of its frame
is two fused markers of a wand, that blob the wand's next marker (:func:`untrusted_frames`): two
unequal markers fused (the nearer one larger and brighter, as when the wand points at a camera)
look like a streak to ``rho`` (1.24 at 0.3/0.7), and a streak points along the wand only when
the wand slides along itself, when its other markers streak alike."""
STILL_FRACTION = 0.15
"""A streak-shaped blob that lies within this share of its own smear (``length_px``) of a blob of
the frame before or after it is not a motion streak (the exposure is at most the frame interval,
so a marker moves at least its streak's length from frame to frame): it is markers fused, e.g.
all three of a wand pointed at the camera (whose ``rho``, 1.5 for points spaced 1 : 2, a streak's
shape cannot be told from). The nearest blob may be another marker, so the share is small:
measured on ci-small with a 25 ms exposure (90 frames, seed 2), streaks lie 0.16-0.8 of their
smear from the nearest blob of a neighbouring frame, fused markers 0.01-0.7 (on the pointed wand
of the footage render, 60 frames, seed 1: 0.01-0.7)."""
NEAR_WAND_PX = 3.0
"""An elongated blob spoils a frame whose wand passes within this many pixels plus twice the
blob's major sigma of its centre."""


def shape_moments(grey: np.ndarray, u: float, v: float, area: float, level: float, background: float,
                  grow_px: int = 1) -> tuple | None:
    """``(circularity, excess, rho, sigma_major_px, angle_rad, length_px)`` of the component above ``level``
    at ``(u, v)`` (module docstring), or None when no pixel above the level is near there.

    The moments are intensity-weighted (``grey - background``) over the component grown by
    ``grow_px`` (less other components), as the blob detector's centre; ``excess`` is ``V /
    var_minor``.
    """
    h, w = grey.shape
    half = 2 * int(math.ceil(math.sqrt(max(area, 1.0)))) + grow_px + 3
    iu, iv = int(round(u)), int(round(v))
    x0, y0, x1, y1 = max(iu - half, 0), max(iv - half, 0), min(iu + half + 1, w), min(iv + half + 1, h)
    patch = grey[y0:y1, x0:x1]
    n, labels = cv2.connectedComponents((patch > level).astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    j = labels[iv - y0, iu - x0]
    if j == 0:  # the centre outside the component (a curved streak): the nearest pixel's
        ys, xs = np.nonzero(labels)
        k = int(np.argmin((xs + x0 - u) ** 2 + (ys + y0 - v) ** 2))
        j = labels[ys[k], xs[k]]
    own = (labels == j).view(np.uint8)
    if grow_px:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
        region = cv2.dilate(own, kernel).view(bool) & ((labels == 0) | (labels == j))
    else:
        region = own.view(bool)
    ry, rx = np.nonzero(region)
    wgt = patch[ry, rx].astype(np.float64) - background
    total = float(wgt.sum())
    if not total > 0:
        return None
    wgt /= total
    dx, dy = rx - float(wgt @ rx), ry - float(wgt @ ry)
    wx, wy = wgt * dx, wgt * dy
    cxx, cxy, cyy = float(wx @ dx), float(wx @ dy), float(wy @ dy)
    angle = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)  # the major axis (closed form of the 2 x 2 eigenvectors)
    c, s = math.cos(angle), math.sin(angle)
    p, q = dx * c + dy * s, dy * c - dx * s
    p2, q2 = p * p, q * q
    v_major, v_minor = float(wgt @ p2), float(wgt @ q2)
    k4_major = float(wgt @ (p2 * p2)) - 3.0 * v_major ** 2
    k4_minor = float(wgt @ (q2 * q2)) - 3.0 * v_minor ** 2
    excess = v_major - v_minor
    rho = -(k4_major - k4_minor) / excess ** 2 if excess > 0 else math.nan
    circularity = math.sqrt(max(v_minor + 1.0 / 12.0, 0.0) / (v_major + 1.0 / 12.0)) if v_major > -1.0 / 12.0 else 0.0
    return (circularity, excess / v_minor if v_minor > 0 else math.inf, rho, math.sqrt(max(v_major, 0.0)), angle,
            math.sqrt(12.0 * max(excess, 0.0)))


_NO_ELONGATED = np.zeros((0, len(ELONGATED_COLUMNS)))
_NO_ELONGATED.flags.writeable = False


def no_elongated() -> np.ndarray:
    """The (0, 6) array of a frame without an elongated blob: one read-only array, shared by every
    such frame (a new one per frame costs ~150 bytes a frame, kept for the whole detection)."""
    return _NO_ELONGATED


def _rows_not_in(rows: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """The rows of ``rows`` whose (u, v) are not those of a row of ``kept`` (the detector computes a
    blob's centre alike whatever its filters keep)."""
    if rows.shape[0] == 0 or kept.shape[0] == 0:
        return rows
    have = {(float(a), float(b)) for a, b in kept[:, :2].tolist()}
    return rows[[(float(a), float(b)) not in have for a, b in rows[:, :2].tolist()]]


def elongated_blobs(image, blobs: np.ndarray | None = None, config: BlobConfig | None = None) -> np.ndarray:
    """The fused markers and long streaks of one frame (module docstring).

    Parameters
    ----------
    image : (h, w) or (h, w, 3) array_like
        The frame, as :func:`wandcal.detectors.blobs.detect_blobs` takes it.
    blobs : (n, 4) ndarray, optional
        ``detect_blobs(image, config)`` when already computed.
    config : BlobConfig, optional

    Returns
    -------
    (m, 4) float64
        Columns :data:`ELONGATED_COLUMNS`; :func:`no_elongated` when there are none.
    """
    config = BlobConfig() if config is None else check_instance(config, BlobConfig, "config")
    grey = np.ascontiguousarray(to_grey(image))
    if blobs is None:
        blobs = detect_blobs(grey, config)
    dropped = np.zeros((0, 4))  # blob rows
    if config.min_circularity > 0:
        dropped = _rows_not_in(detect_blobs(grey, dataclasses.replace(config, min_circularity=0.0)), blobs)
    borderline = np.zeros((0, 4))
    if config.min_circularity < CHECK_CIRCULARITY and blobs.shape[0]:
        borderline = _rows_not_in(blobs, detect_blobs(grey, dataclasses.replace(config,
                                                                                 min_circularity=CHECK_CIRCULARITY)))
    if not (dropped.shape[0] or borderline.shape[0]):
        return no_elongated()
    level, background = _threshold_level(grey, config)
    out = []
    for rows, is_dropped in ((dropped, True), (borderline, False)):
        for u, v, area, _ in rows.tolist():
            m = shape_moments(grey, u, v, area, level, background, config.grow_px)
            if m is None:
                continue
            _, excess, rho, sigma_major, angle, length = m
            fused = math.isfinite(rho) and rho >= FUSED_RHO
            if is_dropped:
                out.append((u, v, FUSED if fused else STREAK, sigma_major, angle, length))
            elif fused and excess >= MIN_EXCESS:
                out.append((u, v, FUSED, sigma_major, angle, length))
    out.sort(key=lambda r: (r[1], r[0]))
    return np.array(out, np.float64).reshape(-1, len(ELONGATED_COLUMNS))


def _distance_to_wand(points: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(k,) distance (px) of ``points`` (k, 2) to the polyline through a wand's markers ``uv`` (3, 2),
    NaN rows left out (a single point's distance when one marker is left)."""
    pts = uv[np.all(np.isfinite(uv), axis=1)]
    if pts.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    d = np.min(np.linalg.norm(points[:, None, :] - pts[None, :, :], axis=2), axis=1)
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return d


def _points_at_round_blob(e: np.ndarray, blobs: np.ndarray, elongated: np.ndarray) -> np.ndarray:
    """(k,) bool: which elongated blobs ``e`` point, along their major axis, at one of the frame's
    ``blobs`` (n, >= 2) that is round (not itself one of ``elongated``) and not themselves."""
    if blobs is None or len(blobs) == 0:
        return np.zeros(e.shape[0], bool)
    uv = np.asarray(blobs, np.float64)[:, :2]
    if elongated.shape[0]:
        uv = uv[np.min(np.linalg.norm(uv[:, None] - elongated[None, :, :2], axis=2), axis=1) > 1.0]
    out = np.zeros(e.shape[0], bool)
    for k, (u, v, _, sigma, angle, _) in enumerate(e.tolist()):
        d = uv - (u, v)
        r = np.linalg.norm(d, axis=1)
        off = np.abs(np.sin(np.arctan2(d[:, 1], d[:, 0]) - angle))  # sine of the angle to the axis, either way
        out[k] = bool(np.any((r > 2.0 * sigma) & (off < math.sin(AXIS_TOLERANCE_RAD))))
    return out


def _moves_less_than_its_smear(t: int, e: np.ndarray, frames: np.ndarray, blobs, elongated) -> np.ndarray:
    """(k,) bool: which elongated blobs ``e`` of frame index ``t`` lie within :data:`STILL_FRACTION`
    of their smear of a blob (round or not) of the frame just before or after (consecutive frame
    numbers); False where neither is there."""
    out = np.zeros(e.shape[0], bool)
    for s in (t - 1, t + 1):
        if not (0 <= s < frames.size and abs(int(frames[s]) - int(frames[t])) == 1):
            continue
        uv = np.concatenate([np.asarray(blobs[s], np.float64).reshape(-1, np.shape(blobs[s])[-1])[:, :2],
                             elongated[s][:, :2]])
        if uv.shape[0]:
            d = np.min(np.linalg.norm(e[:, None, :2] - uv[None], axis=2), axis=1)
            out |= d < STILL_FRACTION * e[:, 5]
    return out


def untrusted_frames(track, elongated, blobs=None, *, static_radius_px: float = 1.0, static_min_fraction: float = 0.3,
                     static_min_frames: int = 20, keep_reasons=("b_fraction not estimable",)):
    """One camera's wand track without the frames its elongated blobs spoil (module docstring).

    Parameters
    ----------
    track : WandTrack, EndsTrack or LedTrack
        The camera's identification (``frames``, ``uv``, ``indices``, ``confidence``, ``reasons``,
        and ``segment`` for the tracks that have one).
    elongated : sequence of (m_i, 5) arrays
        :func:`elongated_blobs` of each of the track's frames.
    blobs : sequence of (n_i, >= 2) arrays, optional
        The frames' blobs: a streak-shaped blob pointing at a round one (:data:`AXIS_TOLERANCE_RAD`),
        or moving less than its smear from frame to frame (:data:`STILL_FRACTION`), is named fused.
    static_radius_px, static_min_fraction, static_min_frames
        As :class:`wandcal.detectors.wand.WandConfig`'s: elongated blobs that stay put (a static
        reflection) are set aside.
    keep_reasons : tuple of str
        Skip reasons that are kept even when the frame shows an elongated blob.

    Returns
    -------
    track : the same type as ``track``
        With the spoiled wand frames removed (uv NaN, indices -1) and the reason of every frame
        showing an elongated blob "fused" or "streak" (fused when it shows both).
    dropped : (n,) bool
        The frames whose wand was removed.
    """
    n = track.frames.size
    if len(elongated) != n or (blobs is not None and len(blobs) != n):
        raise ValueError(f"elongated (and blobs) must hold one array per frame ({n}), got {len(elongated)}"
                         + ("" if blobs is None else f" (and {len(blobs)})"))
    dropped = np.zeros(n, bool)
    if not any(e.shape[0] for e in elongated):
        return track, dropped
    static = np.zeros((0, 3))
    if n >= static_min_frames:
        static = learn_static_blobs([e[:, :2] for e in elongated], radius_px=static_radius_px,
                                    min_fraction=static_min_fraction)
    reasons = list(track.reasons)
    found = track.found
    changed = False
    for t, e in enumerate(elongated):
        if e.shape[0] == 0:
            continue
        if static.shape[0]:
            e = e[~is_static(e[:, :2], static)]
            if e.shape[0] == 0:
                continue
        if blobs is not None and np.any(e[:, 2] == STREAK):
            e = e.copy()
            fused = _points_at_round_blob(e, blobs[t], elongated[t]) | _moves_less_than_its_smear(
                t, e, track.frames, blobs, elongated)
            e[(e[:, 2] == STREAK) & fused, 2] = FUSED
        kind = KINDS[FUSED] if np.any(e[:, 2] == FUSED) else KINDS[STREAK]
        if found[t]:
            near = _distance_to_wand(e[:, :2], track.uv[t]) <= NEAR_WAND_PX + 2.0 * e[:, 3]
            if not near.any():
                continue
            kind = KINDS[FUSED] if np.any(e[near, 2] == FUSED) else KINDS[STREAK]
            dropped[t] = True
        elif reasons[t] in keep_reasons:
            continue
        if reasons[t] != kind:
            reasons[t], changed = kind, True
    if not (changed or dropped.any()):
        return track, dropped
    uv, idx, conf = track.uv.copy(), track.indices.copy(), track.confidence.copy()
    uv[dropped], idx[dropped], conf[dropped] = np.nan, -1, 0.0
    fields = {"uv": uv, "indices": idx, "confidence": conf, "reasons": tuple(reasons)}
    if hasattr(track, "segment"):
        seg = track.segment.copy()
        seg[dropped] = -1
        fields["segment"] = seg
    return dataclasses.replace(track, **fields), dropped
