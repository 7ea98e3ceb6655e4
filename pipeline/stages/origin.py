"""The origin stage: an origin capture folder and a calibrated rig in; the rig in the triangle's frame out.

``run_origin`` reads every frame of every camera of the origin capture (a frames folder,
DESIGN.md: ``DIR/<camera>/<frame>.png`` or ``DIR/<camera>.avi``; the renderer writes one as
``SESSION/origin``), detects the blobs (:func:`wandcal.stages.detect.detect_camera`, the detect
stage's own code), keeps each camera's static blobs (:func:`wandcal.detectors.origin.origin_candidates`),
locates the triangle among them in 3-D (:func:`wandcal.calib.world.locate_origin_triangle`) and returns the
rig re-expressed in its frame (:func:`wandcal.calib.world.align_rig_to_origin`) with a JSON-ready report.
It writes nothing: the caller saves the rig and puts the report into ``report.json``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.calib.camera import Rig
from wandcal.calib.checks import check_positive
from wandcal.calib.scale import scaled_rig
from wandcal.calib.world import (ORIGIN_MARKERS, OriginFit, align_rig_to_origin, locate_origin_triangle,
                                 origin_triangle_scale)
from wandcal.detectors.blobs import BlobConfig
from wandcal.detectors.origin import origin_candidates
from wandcal.stages.detect import detect_camera
from wandcal.stages.ingest import discover_session
from wandcal.progress import Progress

__all__ = ["OriginResult", "run_origin", "origin_report"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class OriginResult:
    """The world-frame step's result (:func:`run_origin`).

    ``rig``: the same cameras with ``world_frame = "origin"``: ``O`` at (0, 0, 0), ``X`` at
    (``|OX|``, 0, 0), ``Y`` in the XY plane (Z = X x Y; :mod:`wandcal.calib.world`).
    ``report``: :func:`origin_report` of the fit, plus ``origin_dir``, per camera ``n_frames``,
    ``n_unreadable`` (and up to 10 ``unreadable`` names), ``n_candidates``; ``problems`` (cameras
    of the folder that could not be read, with why), ``not_in_rig`` (folder cameras the rig does
    not have, ignored), ``not_in_capture`` (rig cameras without frames there); no time taken
    (the calibration's ``timings_s`` ``world_frame`` says how long it took).
    ``fit``: the located triangle (:class:`wandcal.calib.world.OriginFit`).
    """

    rig: Rig
    report: dict
    fit: OriginFit


def _camera_blobs(cam, blob_config: BlobConfig) -> tuple[list, list]:
    """Blob arrays of the readable frames of one camera, and the unreadable ones as strings."""
    chunk = detect_camera(cam, blob_config)
    return list(chunk.blobs), [f"{file} ({why})" for _, file, why in chunk.bad]


def origin_report(fit: OriginFit) -> dict:
    """JSON-ready summary of an :class:`wandcal.calib.world.OriginFit`.

    ``markers``: per ``O``/``X``/``Y`` the position (mm, in the frame of the rig it was located
    in), the cameras that saw it with their reprojection errors (px) and its RMS;
    ``leg_lengths_mm`` / ``leg_errors_mm`` (measured and measured minus nominal, ``OX``, ``OY``,
    ``XY``); ``corner_angle_deg``; ``world_from_origin`` (``R``, ``t_mm``: ``X_world = R X_origin
    + t`` in the located-in frame ``from_world_frame``); ``n_static_points``,
    ``n_matching_triples``, ``n_cameras_above``, ``z_towards_cameras``.
    """
    markers = {}
    for m, name in enumerate(ORIGIN_MARKERS):
        seen = np.isfinite(fit.reproj_px[m])
        markers[name] = {
            "position_mm": fit.points_mm[m].tolist(),
            "cameras": [n for n, s in zip(fit.camera_names, seen) if s],
            "reproj_px": {n: float(e) for n, e, s in zip(fit.camera_names, fit.reproj_px[m], seen) if s},
            "reproj_rms_px": float(fit.reproj_rms_px[m]),
        }
    pose = fit.world_from_origin
    sides = ("OX", "OY", "XY")
    return {
        "from_world_frame": fit.world_frame,
        "leg_x_mm": fit.leg_x_mm,
        "leg_y_mm": fit.leg_y_mm,
        "markers": markers,
        "leg_lengths_mm": dict(zip(sides, map(float, fit.leg_lengths_mm))),
        "leg_errors_mm": dict(zip(sides, map(float, fit.leg_errors_mm))),
        "corner_angle_deg": fit.corner_angle_deg,
        "world_from_origin": {"R": pose.R.tolist(), "t_mm": pose.t.tolist()},
        "n_static_points": len(fit.static_points.points_mm),
        "n_matching_triples": int(fit.n_matching_triples),
        "n_cameras_above": int(fit.n_cameras_above),
        "z_towards_cameras": bool(fit.z_towards_cameras),
    }


def run_origin(origin_dir, rig: Rig, leg_x_mm: float, leg_y_mm: float, *, blob_config: BlobConfig | None = None,
               progress=False, cameras_below: bool = False, scale_free: bool = False) -> OriginResult:
    """Express a calibrated rig in the frame of the origin triangle filmed in ``origin_dir``.

    Parameters
    ----------
    origin_dir : str or Path
        Frames folder of the origin capture (one sub-folder of images or one video per camera,
        named like the rig's cameras; a few frames each).
    rig : Rig
        The calibrated rig (any world frame; mm).
    leg_x_mm, leg_y_mm : float
        The triangle's legs ``|OX|``, ``|OY|`` (mm, marker centre to centre; ``--origin-legs``).
    blob_config : BlobConfig, optional
        Blob detector settings (default: the detector's).
    progress : bool or callable
        As :class:`wandcal.progress.Progress` (default silent: a capture is a few frames).
    cameras_below : bool
        Accept a frame with every camera on the triangle's -Z side (``--origin-below``; see
        :func:`wandcal.calib.world.locate_origin_triangle`).
    scale_free : bool
        The rig is known up to scale (a single LED): the triangle's legs set it first
        (:func:`wandcal.calib.world.origin_triangle_scale`; the factor is the report's
        ``scale_factor``), then the triangle is located in the scaled rig.

    Returns
    -------
    OriginResult

    Raises
    ------
    ValueError
        ``origin_dir`` missing or without cameras, or none of its cameras in the rig, or bad legs.
    CalibrationError
        The triangle was not found, or every camera is below it (legs swapped?) without
        ``cameras_below`` (:func:`wandcal.calib.world.locate_origin_triangle`).
    """
    if not isinstance(rig, Rig):
        raise ValueError(f"rig must be a wandcal.calib.camera.Rig, got {type(rig).__name__}")
    leg_x_mm = check_positive(leg_x_mm, "leg_x_mm (--origin-legs)")
    leg_y_mm = check_positive(leg_y_mm, "leg_y_mm (--origin-legs)")
    origin_dir = Path(origin_dir)
    session = discover_session(origin_dir)
    cams = [c for c in session.cameras if c.name in rig.names]
    not_in_rig = [c.name for c in session.cameras if c.name not in rig.names]
    if not_in_rig:
        log.warning("origin capture %s: camera(s) %s are not in the rig; ignored", origin_dir, ", ".join(not_in_rig))
    if not cams:
        raise ValueError(f"{origin_dir}: none of its cameras ({', '.join(c.name for c in session.cameras)}) "
                         f"is in the rig ({', '.join(rig.names)})")
    config = blob_config or BlobConfig()
    bar = Progress(sum(max(len(c.frames), 1) for c in cams), progress, "origin", unit="frames")
    candidates, per_cam = {}, {}
    problems = dict(session.problems)
    for cam in cams:
        try:
            blobs, bad = _camera_blobs(cam, config)
        except ValueError as e:  # a video that stops decoding: the other cameras still run
            problems[cam.name] = " ".join(str(e).split())
            log.warning("origin capture: %s", problems[cam.name])
            continue
        finally:
            bar.step(max(len(cam.frames), 1))
        candidates[cam.name] = origin_candidates(blobs)
        per_cam[cam.name] = {"n_frames": len(blobs), "n_unreadable": len(bad), "unreadable": bad[:10],
                             "n_candidates": len(candidates[cam.name])}
        if bad:
            log.warning("origin capture, camera %s: %d unreadable frame(s) skipped", cam.name, len(bad))
    factor = None
    if scale_free:
        factor = origin_triangle_scale(rig, candidates, leg_x_mm, leg_y_mm)
        rig = scaled_rig(rig, factor)
        log.info("origin triangle: its legs set the scale (factor %.6g)", factor)
    fit = locate_origin_triangle(rig, candidates, leg_x_mm, leg_y_mm, cameras_below=cameras_below)
    report = {"origin_dir": str(origin_dir), **origin_report(fit), "cameras": per_cam,
              "problems": problems, "not_in_rig": not_in_rig,
              "not_in_capture": [n for n in rig.names if n not in per_cam]}
    if factor is not None:
        report["scale_factor"] = factor
    return OriginResult(align_rig_to_origin(rig, fit), report, fit)
