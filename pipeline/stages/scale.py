"""The scale step of a single LED's calibration: ``--scale`` applied to the fitted rig.

A rig calibrated from one point is known up to scale (:mod:`wandcal.calib.scale`); this step
multiplies it by the factor ``--scale`` gives (two cameras' distance, or a wand calibration of the
same cameras) and says in ``report.json`` ``scale`` where the scale came from. The origin
triangle's scale is set by :func:`wandcal.stages.origin.run_origin` (``scale_free``); both then
rescale the report's position sigmas with :func:`rescale_report`.
"""

from __future__ import annotations

import logging

__all__ = ["rescale_report", "run_scale"]

log = logging.getLogger(__name__)


def rescale_report(report: dict, factor: float, scale: dict) -> None:
    """``report["scale"] = scale``, and the bundle adjustment's position sigmas (in the fit's
    units) multiplied by ``factor`` (a single LED's rig scaled after its fit)."""
    report["scale"] = scale
    for u in (report.get("uncertainties") or {}).values():
        for k in ("position_mm", "position_axes_mm"):
            if u.get(k) is not None:
                u[k] = ([None if x is None else x * factor for x in u[k]] if isinstance(u[k], (list, tuple))
                        else u[k] * factor)


def run_scale(rig, scale, metric=None) -> tuple:
    """A single LED's rig, scaled by ``scale`` (``--scale``: ``(camera_a, camera_b, distance_mm)``
    or the path of ``metric``, a wand calibration's rig already read) if given, and
    ``report.json``'s ``scale``: where the scale came from (``"cameras"``: a known distance
    between two centres, ``"rig"``: ``metric``'s camera distances, or ``"none"``: up to scale,
    in the start's arbitrary unit) and the factor applied."""
    from wandcal.calib.point_start import NOMINAL_SPREAD
    from wandcal.calib.scale import camera_distance_scale, scaled_rig

    if scale is None:
        return rig, {"source": "none", "factor": 1.0,
                     "note": f"a single LED fixes no scale: lengths are in an arbitrary unit (the camera centres' RMS "
                             f"distance from their centroid was {NOMINAL_SPREAD:g} at the start); give --scale A,B=MM "
                             "(a known distance between two cameras' centres)"}
    if metric is not None:
        from wandcal.calib.scale import rig_distance_scale

        factor, n_pairs, spread = rig_distance_scale(rig, metric)
        if spread > 0.01:
            log.warning("--scale %s: its camera distances and this rig's disagree by %.1f %% (median deviation of "
                        "%d ratios): is it the same rig, not moved since?", scale, 100 * spread, n_pairs)
        log.info("scale: from %s (factor %.6g, %d camera pairs, spread %.3g %%)", scale, factor, n_pairs,
                 100 * spread)
        return scaled_rig(rig, factor), {"source": "rig", "from": str(scale), "factor": factor,
                                         "n_pairs": n_pairs, "spread_pct": 100 * spread}
    a, b, d = scale
    factor = camera_distance_scale(rig, a, b, d)
    log.info("scale: %s-%s = %g mm (factor %.6g)", a, b, d, factor)
    return scaled_rig(rig, factor), {"source": "cameras", "cameras": [a, b], "distance_mm": d, "factor": factor}
