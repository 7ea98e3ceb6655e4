"""The scale of a rig that nothing metric fixed (a single LED): given, or left unknown.

A rig calibrated from one point is known up to a similarity; its rotation and translation are
fixed by the reference camera, its scale by nothing. :func:`scaled_rig` multiplies every length
(camera centres, and so every ``t``) by one factor, which leaves every reprojection unchanged;
:func:`camera_distance_scale` is the factor that makes the distance between two cameras' centres
a known length (``--scale A,B=MM``).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.camera import Camera, Pose, Rig
from wandcal.calib.checks import check_instance, check_positive
from wandcal.calib.errors import CalibrationError

__all__ = ["camera_distance_scale", "rig_distance_scale", "scale_to", "scaled_rig"]


def scaled_rig(rig: Rig, factor: float) -> Rig:
    """``rig`` with every length multiplied by ``factor`` (> 0): ``t -> factor t``, the world
    frame and every intrinsic unchanged."""
    check_instance(rig, Rig, "rig")
    s = check_positive(factor, "scale factor")
    cams = tuple(Camera(c.name, c.width, c.height, c.intrinsics, Pose(c.pose.R, s * c.pose.t)) for c in rig.cameras)
    return Rig(cams, rig.world_frame)


def camera_distance_scale(rig: Rig, cam_a: str, cam_b: str, distance_mm: float) -> float:
    """The factor that makes the distance between the centres of ``cam_a`` and ``cam_b`` equal
    ``distance_mm``.

    Raises
    ------
    ValueError
        A camera that is not in the rig, the same camera twice, a non-positive distance.
    CalibrationError
        The two centres coincide in ``rig`` (no baseline to scale).
    """
    check_instance(rig, Rig, "rig")
    d = check_positive(distance_mm, "the distance between the cameras (mm)")
    names = list(rig.names)
    for n in (cam_a, cam_b):
        if n not in names:
            raise ValueError(f"--scale names camera {n!r}, which is not in the calibrated rig "
                             f"({', '.join(names)})")
    if cam_a == cam_b:
        raise ValueError(f"--scale needs two different cameras, got {cam_a} twice")
    ca, cb = (rig.cameras[names.index(n)].pose.center for n in (cam_a, cam_b))
    now = float(np.linalg.norm(ca - cb))
    if not now > 0:
        raise CalibrationError(f"cameras {cam_a} and {cam_b} have the same centre in the calibrated rig: their "
                               "distance cannot set the scale")
    return d / now


def scale_to(estimate: Rig, truth: Rig) -> float:
    """The factor that brings ``estimate``'s camera centres nearest (least squares) to
    ``truth``'s, both in the same world frame (e.g. their reference camera's), matched by name:
    ``sum(c_e . c_t) / sum(|c_e|^2)`` over the cameras of ``estimate``. For comparing a rig
    known up to scale with a ground truth (a single LED without ``--scale``).

    Raises
    ------
    ValueError
        A camera of ``estimate`` that ``truth`` lacks, or every centre of ``estimate`` at the origin.
    """
    check_instance(estimate, Rig, "estimate")
    check_instance(truth, Rig, "truth")
    missing = [c.name for c in estimate.cameras if c.name not in truth.names]
    if missing:
        raise ValueError(f"truth has no camera {', '.join(missing)}")
    ce = np.stack([c.pose.center for c in estimate.cameras])
    ct = np.stack([truth[c.name].pose.center for c in estimate.cameras])
    den = float(np.sum(ce**2))
    if not den > 0:
        raise ValueError("every camera centre of estimate is at the world origin: no scale to fit")
    return float(np.sum(ce * ct)) / den


def rig_distance_scale(rig: Rig, metric: Rig) -> tuple[float, int, float]:
    """``(factor, n_pairs, spread)``: the factor that brings ``rig``'s camera-centre distances to
    those of ``metric`` (a rig of the same cameras calibrated with a wand, any world frame): the
    median over every pair of cameras both rigs have of the ratio of their distances;
    ``spread`` is the ratios' relative median absolute deviation (how well the two rigs agree).

    Raises
    ------
    ValueError
        Fewer than two cameras in common.
    CalibrationError
        Every pair of common cameras has one centre in ``rig`` or in ``metric``.
    """
    check_instance(rig, Rig, "rig")
    check_instance(metric, Rig, "metric")
    common = [n for n in rig.names if n in metric.names]
    if len(common) < 2:
        raise ValueError(f"--scale: the metric rig shares {len(common)} camera(s) with this one "
                         f"({', '.join(common) or 'none'}; its cameras: {', '.join(metric.names)}): two are needed")
    ratios = []
    for i, a in enumerate(common):
        for b in common[i + 1:]:
            d_rig = float(np.linalg.norm(rig[a].pose.center - rig[b].pose.center))
            d_metric = float(np.linalg.norm(metric[a].pose.center - metric[b].pose.center))
            if d_rig > 0 and d_metric > 0:
                ratios.append(d_metric / d_rig)
    if not ratios:
        raise CalibrationError("--scale: no pair of common cameras has two distinct centres in both rigs")
    r = np.array(ratios)
    factor = float(np.median(r))
    return factor, len(ratios), float(np.median(np.abs(r - factor)) / factor)
