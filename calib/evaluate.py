"""Quality of a calibrated rig on wand observations: reprojection error and wand score.

The wand score is what easyWand and Argus report: ``100 * std / mean`` of the reconstructed
``|AC|`` over all used samples, untrimmed: the end-to-end length, for a 3-marker wand and a
2-marker one alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Rig
from wandcal.calib.observations import MARKERS, WandObservations
from wandcal.calib.projection import normalize_pixels, project
from wandcal.calib.rotations import euler_paper_from_matrix, rotation_angle_deg
from wandcal.calib.triangulation import triangulate_dlt


def _camera_order(rig: Rig, obs: WandObservations) -> list[int]:
    return [obs.index(c.name) for c in rig.cameras]


def triangulate_samples(rig: Rig, obs: WandObservations) -> np.ndarray:
    """Triangulate every marker of every sample from all rig cameras that see it.

    Returns
    -------
    (n_samples, 3, 3) float64
        World points (mm) of A, B, C; NaN where fewer than two rig cameras see the sample whole
        (every marker of the wand), and B NaN throughout for a 2-marker wand.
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
    """Per-camera and overall reprojection RMS (px), the wand score and the sample count; the
    overall mean of the markers' reprojection distances (px, the figure MultiCamSelfCal quotes)."""

    camera_names: tuple
    n_frames: tuple
    reproj_rms_px: tuple
    overall_reproj_rms_px: float
    wand_score_pct: float
    wand_mean_mm: float
    n_samples: int
    overall_reproj_mean_px: float = float("nan")


def wand_score_pct(points: np.ndarray) -> tuple[float, float]:
    """``(100 * std / mean, mean)`` of ``|AC|`` over the finite samples of (n, 3, 3) points."""
    ac = np.linalg.norm(points[:, 2] - points[:, 0], axis=1)
    ac = ac[np.isfinite(ac)]
    if ac.size == 0:
        return float("nan"), float("nan")
    return float(100.0 * ac.std() / ac.mean()), float(ac.mean())


def evaluate_rig(rig: Rig, obs: WandObservations) -> RigEvaluation:
    """Triangulate every sample, reproject it, and summarise the errors.

    Only samples seen whole (every marker of the wand) by at least two rig cameras count.
    """
    pts = triangulate_samples(rig, obs)
    index = [MARKERS.index(m) for m in obs.marker_names]
    used = np.all(np.isfinite(pts[:, index]), axis=(1, 2))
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
        uv, _ = project(pts[m][:, index], cam)
        sq = np.sum((uv - obs.uv[k][m][:, index]) ** 2, axis=-1).ravel()
        sq_all.append(sq)
        rms.append(float(np.sqrt(sq.mean())))
    overall = float(np.sqrt(np.concatenate(sq_all).mean())) if sq_all else float("nan")
    mean_px = float(np.sqrt(np.concatenate(sq_all)).mean()) if sq_all else float("nan")
    score, mean = wand_score_pct(pts[used])
    return RigEvaluation(tuple(rig.names), tuple(n_frames), tuple(rms), overall, score, mean, int(used.sum()),
                         mean_px)


@dataclass(frozen=True)
class CameraError:
    """Errors of one estimated camera against the truth, both in the same world frame.

    focal_pct : 100 |f_est / f_true - 1| (mean focal). rotation_deg : angle of R_est^T R_true.
    position_mm : distance between the camera centres. distance_mm : |t_est| - |t_true|, the
    error of the camera's distance from the world origin (the paper's Table 4).
    euler_deg : (psi, theta, phi) of the true minus the estimated world-to-camera rotation
    (the paper's Table 3 convention, ``R = Rz(phi) Ry(theta) Rx(psi)``).
    """

    name: str
    focal_pct: float
    rotation_deg: float
    position_mm: float
    distance_mm: float
    euler_deg: tuple


def compare_rigs(estimate: Rig, truth: Rig) -> list[CameraError]:
    """Per-camera errors of ``estimate`` against ``truth`` (same world frame, matched by name)."""
    out = []
    for cam in estimate.cameras:
        tc = truth[cam.name]
        e_true = np.degrees(euler_paper_from_matrix(tc.pose.R))
        e_est = np.degrees(euler_paper_from_matrix(cam.pose.R))
        d_euler = (e_true - e_est + 180.0) % 360.0 - 180.0
        out.append(CameraError(
            cam.name,
            float(100.0 * abs(cam.intrinsics.f_px / tc.intrinsics.f_px - 1.0)),
            rotation_angle_deg(cam.pose.R, tc.pose.R),
            float(np.linalg.norm(cam.pose.center - tc.pose.center)),
            float(np.linalg.norm(cam.pose.t) - np.linalg.norm(tc.pose.t)),
            tuple(float(x) for x in d_euler),
        ))
    return out


def rig_in_camera_frame(rig: Rig, name: str) -> Rig:
    """The rig re-expressed with camera ``name`` as the world (``world_frame = "camera:<name>"``)."""
    return rig.transformed(rig[name].pose.inverse(), f"camera:{name}")
