"""Ground-truth records of a planned session beyond its observations: every injected fault
(``ground_truth/faults.json``), the fused markers (``fused.csv``) and duplicated frames
(``duplicates.csv``) of :mod:`wandcal.renders.footage`."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from wandcal.calib.observations import MARKERS

if TYPE_CHECKING:  # render imports this module
    from wandcal.renders.render import SessionPlan

__all__ = ["TIME_MODEL", "faults_record", "fused_rows", "duplicate_rows"]

TIME_MODEL = ("time_s = start_offset_frames / fps + local_s * (1 + clock_rate_ppm * 1e-6); "
              "local_s = frame / fps + jitter_s (the camera's timestamps.csv); time_s is mid-exposure")
"""How a camera's frame time on the session clock follows from its clock (``faults.json``)."""


def _ranges(mask: np.ndarray) -> list[list[int]]:
    """Runs of True in a 1-D mask as ``[first, last]`` (inclusive)."""
    idx = np.flatnonzero(mask)
    if not idx.size:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    firsts = np.concatenate([[idx[0]], idx[breaks + 1]])
    lasts = np.concatenate([idx[breaks], [idx[-1]]])
    return [[int(a), int(b)] for a, b in zip(firsts, lasts)]


def faults_record(plan: SessionPlan) -> dict:
    """Every injected fault, JSON-ready (``ground_truth/faults.json``).

    Per camera: ``dropped_frames`` (frames with no image), ``distractors`` (static blobs and
    camera rings: centre, radii, brightness, whose ring), ``spurious`` (one frame each),
    ``occlusions`` (marker, first and last frame), and per marker the frame ranges where it is
    ``outside`` the image (not drawn or its blob not whole), ``merged`` with another marker, or
    ``near_other_blob`` (touching a distractor or spurious blob); ``n_observed`` per marker; and
    ``clock``: ``start_offset_frames``, ``start_time_s`` (= offset / fps), ``clock_rate_ppm``,
    ``jitter_rms_ms`` and ``jitter_max_abs_ms`` (measured over its frames; every frame's time stamp
    is in its ``timestamps.csv``, every frame's true time in ``ground_truth/camera_frames.csv``).
    At the top: ``synchronised``, ``sync`` (the configuration), ``time_model`` (the formula of
    :mod:`wandcal.renders.timing`) and ``exposure_ms`` (0: no motion blur).
    """
    cams = {}
    wand_index = plan.render_scene.scene.wand.marker_index
    for cp in plan.cameras:
        per_marker = {}
        for m in wand_index:
            name = MARKERS[m]
            per_marker[name] = {"outside": _ranges(~cp.inside[:, m] & ~cp.occluded[:, m]),
                                "merged": _ranges(cp.merged[:, m]),
                                "near_other_blob": _ranges(cp.near_other[:, m]),
                                "n_observed": int(cp.observed[:, m].sum())}
        cams[cp.camera.name] = {
            "dropped_frames": np.flatnonzero(cp.dropped).tolist(),
            "distractors": cp.distractors.to_records(),
            "spurious": cp.spurious.to_records(),
            "occlusions": [{"marker": MARKERS[m], "first_frame": a, "last_frame": b}
                           for m, a, b in cp.occlusion_events if m in wand_index],
            "markers": per_marker,
            "clock": {"start_offset_frames": int(cp.clock.offset_frames),
                      "start_time_s": cp.clock.offset_frames / plan.render_scene.fps,
                      "clock_rate_ppm": float(cp.clock.rate_ppm),
                      "jitter_rms_ms": float(np.sqrt(np.mean(cp.clock.jitter_s**2)) * 1e3),
                      "jitter_max_abs_ms": float(np.max(np.abs(cp.clock.jitter_s)) * 1e3)},
        }
        if not plan.render_scene.footage.is_default:
            cams[cp.camera.name]["fused_frames"] = _ranges(cp.fused.any(axis=1) & ~cp.dropped)
            cams[cp.camera.name]["duplicated_frames"] = [[j, int(cp.duplicate_of[j])]
                                                         for j in np.flatnonzero(cp.duplicate_of >= 0).tolist()]
    rs = plan.render_scene
    record = {"format": "wandcal-faults/1", "n_frames": plan.n_frames, "synchronised": plan.synchronised,
              "sync": dataclasses.asdict(rs.sync), "time_model": TIME_MODEL, "exposure_ms": rs.imaging.exposure_ms,
              "cameras": cams}
    if not rs.footage.is_default:
        record["footage"] = dataclasses.asdict(rs.footage)
        motion = plan.trajectory.motion
        if motion is not None and motion.pointing is not None:
            p = motion.pointing
            record["pointing"] = [{"time_s": float(t), "camera": c, "duration_s": 2.0 * p.half_s}
                                  for t, c in zip(p.times_s.tolist(), p.cameras)]
    return record


def fused_rows(plan: SessionPlan) -> list:
    """``camera,frame,markers,gap_px`` rows (``ground_truth/fused.csv``): every written camera frame
    (not dropped) in which two or more markers of the wand are one blob; ``markers`` the fused ones
    (``AB``, ``BC``, ``ABC``, ...), ``gap_px`` the smallest distance between two of their blobs'
    centres (px)."""
    rows = []
    for cp in plan.cameras:
        for j in np.flatnonzero(cp.fused.any(axis=1) & ~cp.dropped).tolist():
            idx = np.flatnonzero(cp.fused[j])
            uv = cp.blob_uv[j, idx]
            gap = min(float(np.linalg.norm(uv[a] - uv[b])) for a in range(idx.size) for b in range(a + 1, idx.size))
            rows.append([cp.camera.name, j, "".join(MARKERS[m] for m in idx), round(gap, 4)])
    return rows


def duplicate_rows(plan: SessionPlan) -> list:
    """``camera,frame,source_frame`` rows (``ground_truth/duplicates.csv``): each duplicated frame
    and the frame whose bytes it repeats."""
    return [[cp.camera.name, j, int(cp.duplicate_of[j])] for cp in plan.cameras
            for j in np.flatnonzero(cp.duplicate_of >= 0).tolist()]

