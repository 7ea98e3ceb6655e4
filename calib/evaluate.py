"""Quality of a calibrated rig on wand observations: reprojection error and wand score.

The wand score is what easyWand and Argus report: ``100 * std / mean`` of the reconstructed
``|AC|`` over all used samples, untrimmed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import Rig
from calib.observations import WandObservations
from calib.projection import normalize_pixels, project
from calib.triangulation import triangulate_dlt


def _camera_order(rig: Rig, obs: WandObservations) -> list[int]:
    return [obs.index(c.name) for c in rig.cameras]


def triangulate_samples(rig: Rig, obs: WandObservations) -> np.ndarray:
    """Triangulate every marker of every sample from all rig cameras that see it.

    Returns
    -------
    (n_samples, 3, 3) float64
        World points (mm) of A, B, C; NaN where fewer than two rig cameras see the sample.
    """
    order = _camera_order(rig, obs)
    seen = obs.seen()[order]  # only fully seen wands
    xy = np.stack([normalize_pixels(obs.uv[k], cam.intrinsics) for k, cam in zip(order, rig.cameras)])
    xy = np.where(seen[:, :, None, None], xy, np.nan)
    P = np.stack([cam.pose.P for cam in rig.cameras])
    n = obs.n_samples
    pts = triangulate_dlt(P, xy.reshape(len(order), n * 3, 2))
    return pts.reshape(n, 3, 3)


@dataclass(frozen=True)
class RigEvaluation:
    """Per-camera and overall reprojection RMS (px), the wand score and the sample count."""

    camera_names: tuple
    n_frames: tuple
    reproj_rms_px: tuple
    overall_reproj_rms_px: float
    wand_score_pct: float
    wand_mean_mm: float
    n_samples: int


def wand_score_pct(points: np.ndarray) -> tuple[float, float]:
    """``(100 * std / mean, mean)`` of ``|AC|`` over the finite samples of (n, 3, 3) points."""
    ac = np.linalg.norm(points[:, 2] - points[:, 0], axis=1)
    ac = ac[np.isfinite(ac)]
    if ac.size == 0:
        return float("nan"), float("nan")
    return float(100.0 * ac.std() / ac.mean()), float(ac.mean())


def evaluate_rig(rig: Rig, obs: WandObservations) -> RigEvaluation:
    """Triangulate every sample, reproject it, and summarise the errors.

    Only samples seen (all three markers) by at least two rig cameras count.
    """
    pts = triangulate_samples(rig, obs)
    used = np.all(np.isfinite(pts), axis=(1, 2))
    order = _camera_order(rig, obs)
    seen = obs.seen()
    n_frames, rms = [], []
    sq_all = []
    for k, cam in zip(order, rig.cameras):
        m = seen[k] & used
        n_frames.append(int(m.sum()))
        if not m.any():
            rms.append(float("nan"))
            continue
        uv, _ = project(pts[m], cam)
        sq = np.sum((uv - obs.uv[k][m]) ** 2, axis=-1).ravel()
        sq_all.append(sq)
        rms.append(float(np.sqrt(sq.mean())))
    overall = float(np.sqrt(np.concatenate(sq_all).mean())) if sq_all else float("nan")
    score, mean = wand_score_pct(pts[used])
    return RigEvaluation(tuple(rig.names), tuple(n_frames), tuple(rms), overall, score, mean, int(used.sum()))
