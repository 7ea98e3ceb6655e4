"""The report stage: what a calibration found, for ``report.json`` and for people.

:func:`build_report` and :func:`bundle_report` make the JSON-ready report (DESIGN.md, Files);
:func:`format_calibration_summary` the few lines the command line prints.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wandcal.calib.camera import Wand
from wandcal.calib.coverage import image_coverage
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import PAIR_COSTS
from wandcal.formats.json_io import wand_to_dict

__all__ = ["REPORT_FORMAT", "build_report", "bundle_report", "format_calibration_summary"]

REPORT_FORMAT = "wandcal-report/1"


def finite(x):
    """``float(x)``, or ``None`` for NaN/inf so that the report stays strict JSON."""
    x = float(x)
    return x if math.isfinite(x) else None


def finite_floats(d: dict) -> dict:
    """``d`` with its float values through :func:`finite` (the others as they are)."""
    return {k: (finite(v) if isinstance(v, float) else v) for k, v in d.items()}


def _left_out(obs: WandObservations, result) -> list[dict]:
    """Every camera of the observations missing from the calibrated rig, with the reason."""
    seen = obs.seen().sum(axis=1)
    return [{"camera": name, "n_frames": int(seen[obs.index(name)]), "reason": reason}
            for name, reason in result.graph.left_out]


def bundle_report(result, config) -> dict:
    """The bundle adjustment's part of ``report.json``: model, rejections, uncertainties, costs."""
    return {
        "bundle": {"model": result.model,
                   "model_scores_px": {k: finite(v) for k, v in result.model_scores.items()},  # NaN: none held out
                   **({"lens_family_px": {name: finite_floats(d) for name, d in result.lens_families.items()}}
                      if getattr(result, "lens_families", None) else {}),
                   # the score test at f's training fit (why richer models were, or were not, fitted)
                   **({"model_tests": {m: finite_floats(d) for m, d in result.model_tests.items()}}
                      if getattr(result, "model_tests", None) else {}),
                   "sigma_px": finite(result.sigma_px), "n_samples_used": int(result.n_samples_used),
                   "n_observations": int(result.n_observations), "success": bool(result.success),
                   "message": result.message, "rounds": [dict(r) for r in result.rounds],
                   "costs": [finite(c) for c in result.costs], "config": dataclasses.asdict(config)},
        "uncertainties": {name: {k: (finite(v) if np.isscalar(v) else [finite(x) for x in v])
                                 for k, v in u.items()} for name, u in result.uncertainties.items()},
        "rejected": [finite_floats(r) for r in result.rejected],
    }


def build_report(obs: WandObservations, names, wand: Wand, result, evaluation, method: str,
                 config, inputs: dict, rig=None) -> dict:
    """The ``report.json`` object of a calibration.

    Parameters
    ----------
    obs : WandObservations
        All observations that were read.
    names : sequence of str
        Every camera of ``cameras.json``.
    wand : Wand
    result : wandcal.calib.paper.PaperCalibration
    evaluation : wandcal.calib.evaluate.RigEvaluation
        Of ``result.rig`` on ``obs``.
    method : str
    config : dataclass
        The resolved configuration of the method.
    inputs : dict
        Paths of the files read, as strings.
    rig : wandcal.calib.camera.Rig, optional
        The rig reported (default ``result.rig``; the bundle-adjusted rig for ``bundle``).

    Returns
    -------
    dict
        Strict-JSON-ready (NaN becomes ``None``): the calibration ``object`` (``"wand-3"`` or
        ``"wand-2"``) and its ``wand`` (as ``rig.json`` gives it), ``pair_cost`` (what the pairwise
        start minimised: cost (6), or for a 2-marker wand its terms without B); overall
        ``reproj_rms_px`` and ``reproj_mean_px`` (the markers' mean reprojection distance), ``wand_score_pct`` and
        ``wand_mean_mm`` (of ``|AC|``, the end-to-end
        length, for every wand), ``n_samples``; ``cameras`` (name -> ``n_frames``, ``reproj_rms_px``,
        ``focal_px``, ``principal_point_px``, ``coverage``: where the wand was seen in the image, every
        view read, rejected ones included (:meth:`wandcal.calib.coverage.ImageCoverage.to_dict`));
        ``left_out`` (camera, n_frames, reason); ``graph``
        (``edges`` as ``{"cameras": [a, b], "n_shared": M}``, ``paths``, ``left_out``); ``pairs``
        (focal estimates, ``focal_source``, ``cost``); ``rejected`` (empty here; filled by
        :func:`bundle_report` for ``--method bundle``).
    """
    rig = result.rig if rig is None else rig
    cameras = {}
    for cam, n_frames, rms in zip(rig.cameras, evaluation.n_frames, evaluation.reproj_rms_px):
        intr = cam.intrinsics
        cameras[cam.name] = {"n_frames": int(n_frames), "reproj_rms_px": finite(rms), "focal_px": intr.f_px,
                             "principal_point_px": [intr.cx, intr.cy], "width": cam.width,
                             "height": cam.height,
                             "coverage": image_coverage(obs.uv[obs.index(cam.name)], cam.width, cam.height).to_dict()}
    graph = result.graph
    pairs = [{"cameras": [p.cam_i, p.cam_j], "n_shared": int(p.n_shared),
              "focal_px": {p.cam_i: finite(p.f_i), p.cam_j: finite(p.f_j)},
              "focal_source": p.focal_source, "cost": finite(p.cost)} for p in result.pairs]
    return {
        "format": REPORT_FORMAT,
        "method": method,
        "reference": result.reference,
        "world_frame": rig.world_frame,
        "object": wand.kind,
        "wand": wand_to_dict(wand),
        "pair_cost": PAIR_COSTS[wand.kind],
        "inputs": dict(inputs),
        "n_samples": int(evaluation.n_samples),
        "n_samples_read": obs.n_samples,
        "reproj_rms_px": finite(evaluation.overall_reproj_rms_px),
        "reproj_mean_px": finite(evaluation.overall_reproj_mean_px),
        "wand_score_pct": finite(evaluation.wand_score_pct),
        "wand_mean_mm": finite(evaluation.wand_mean_mm),
        "cameras": cameras,
        "left_out": _left_out(obs, result),
        "graph": {"edges": [{"cameras": [a, b], "n_shared": int(n)} for a, b, n in graph.edges],
                  "paths": {k: list(v) for k, v in graph.paths.items()},
                  "left_out": [name for name, _ in graph.left_out]},
        "pairs": pairs,
        "rejected": [],
        "config": dataclasses.asdict(config),
    }


def _object_words(report: dict) -> str:
    """``"3-marker wand 70+140 mm"`` / ``"2-marker wand 289.6 mm"``: the calibration object."""
    wand = report.get("wand") or {}
    if "length_mm" in wand:
        return f"2-marker wand {wand['length_mm']:g} mm"
    if "ab_mm" in wand:
        return f"3-marker wand {wand['ab_mm']:g}+{wand['bc_mm']:g} mm"
    if report.get("object") == "led":
        return "single LED"
    return str(report.get("object", "?"))


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _ends_words(report: dict) -> list:
    """A 2-marker wand identified from frames or blobs.csv: how its ends were labelled, per camera
    (:mod:`wandcal.stages.ends`)."""
    cams = (report.get("detection") or {}).get("cameras") or report.get("ordering") or {}
    ends = {n: c["ends"] for n, c in cams.items() if isinstance(c, dict) and "ends" in c}
    if not ends:
        return []
    method = next(iter(ends.values()))["method"]
    lines = [f"wand ends labelled by {method}: " + "; ".join(
        f"{n} {e['n_segments']} segments, {e['n_flipped']} flipped, {e['n_ambiguous_views']} ambiguous views dropped"
        for n, e in ends.items())]
    out = [f"{n} segment {u['segment']} (frames {u['first_frame']}-{u['last_frame']}, {u['n_views']} views)"
           for n, e in ends.items() for u in e["unlabelled"]]
    if out:
        shown = ", ".join(out[:MAX_UNLABELLED_LISTED]) + (f" and {len(out) - MAX_UNLABELLED_LISTED} more"
                                                          if len(out) > MAX_UNLABELLED_LISTED else "")
        lines.append(f"left out, their ends not labelled (report.json says why): {shown}")
    return lines


MAX_UNLABELLED_LISTED = 5
"""Segments the summary names among those whose ends could not be labelled (report.json lists all)."""


def format_calibration_summary(report: dict) -> str:
    """A few lines for people: per-camera frames, RMS and focal, overall RMS and wand score."""
    cams = report["cameras"]
    width = max([len("camera")] + [len(n) for n in cams])
    sd = report.get("uncertainties") or {}
    lines = [f"{len(cams)} cameras calibrated (method {report['method']}, {_object_words(report)}, reference "
             f"{report['reference']}, {report['n_samples']} samples)",
             f"{'camera':<{width}}  n_frames  reproj_rms_px  focal_px" + ("  sd_focal_px  sd_rot_deg  sd_pos_mm"
                                                                          if sd else "")]
    for name, c in cams.items():
        row = (f"{name:<{width}}  {c['n_frames']:>8d}  {_fmt(c['reproj_rms_px'], '.3f'):>13}  "
               f"{_fmt(c['focal_px'], '.1f'):>8}")
        if sd:
            u = sd.get(name, {})
            row += (f"  {_fmt(u.get('f_px'), '.2f'):>11}  {_fmt(u.get('rotation_deg'), '.4f'):>10}  "
                    f"{_fmt(u.get('position_mm'), '.2f'):>9}")
        lines.append(row)
    if sd:
        lines.append(f"sd_*: one standard deviation from the bundle adjustment's covariance (pose relative to "
                     f"{report['reference']}, whose pose fixes the frame)")
    if report.get("object") == "led":
        lines.append(f"overall reprojection RMS {_fmt(report['reproj_rms_px'], '.3f')} px (mean "
                     f"{_fmt(report.get('reproj_mean_px'), '.3f')} px); " + _scale_words(report.get("scale") or {}))
    else:
        lines.append(f"overall reprojection RMS {_fmt(report['reproj_rms_px'], '.3f')} px; wand score "
                     f"{_fmt(report['wand_score_pct'], '.3f')} % (100 x std / mean of the reconstructed |AC|, mean "
                     f"{_fmt(report['wand_mean_mm'], '.2f')} mm)")
    lines.extend(_coverage_words(cams, "the LED" if report.get("object") == "led" else "the wand"))
    if "bundle" in report:
        b = report["bundle"]
        tested = b.get("model_tests") and list(b.get("model_scores_px", {})) == [b["model"]]
        lines.append(f"bundle adjustment: model {b['model']}, pixel noise {_fmt(b['sigma_px'], '.3f')} px, "
                     f"{b['n_samples_used']} samples used"
                     + ("; auto: the score test at its fit leaves no richer model able to fit better by the "
                        "least gain the choice accepts, none fitted (report.json bundle.model_tests)" if tested else ""))
    lines.extend(_known_words(report))
    lines.extend(_ends_words(report))
    if report["rejected"]:
        lines.append(f"rejected or repaired: {_rejection_counts(report['rejected'])} (listed in report.json)")
    sync = report.get("sync") or {}
    moved = [f"{n} {c['offset_frames']:+d} frames (confidence {_fmt(c['confidence'], '.2f')})"
             for n, c in sync.get("cameras", {}).items()
             if c.get("applied") and c.get("offset_frames") and c.get("status") != "given"]
    kept = [f"{n} ({c['status']})" for n, c in sync.get("cameras", {}).items() if not c.get("applied")]
    given = [f"{n} {c['offset_frames']:+d}" for n, c in sync.get("cameras", {}).items() if c.get("status") == "given"]
    if given:
        lines.append("start offsets given, not searched: " + ", ".join(given))
    if moved:
        lines.append("start offsets applied: " + ", ".join(moved))
    if kept:
        lines.append("start offsets not applied: " + "; ".join(kept))
    sub = sync.get("subframe") or {}
    clocks = [f"{n} {1e3 * c['clock']['shift_s']:+.2f} ms" + (f", {c['clock']['rate_ppm']:+.0f} ppm"
                                                             if c["clock"].get("rate_ppm") else "")
              for n, c in sub.get("cameras", {}).items() if (c.get("clock") or {}).get("applied")]
    if sub and (sub.get("n_interpolated") or sub.get("n_dropped") or clocks):
        lines.append(f"matched at {sub.get('reference')}'s instants: {sub.get('n_interpolated', 0)} views "
                     f"interpolated ({sub.get('method')}), {sub.get('n_dropped', 0)} left out"
                     + (f"; clock shifts applied: {', '.join(clocks)}" if clocks else ""))
    undone = [f"{c['camera']} ({c['shift_ms']:+.2f} ms: pixel noise {c['sigma_px_without']:.3f} px without it, "
              f"{c['sigma_px_with']:.3f} px with)" for c in sync.get("clock_checks", []) if c["undone"]]
    if undone:
        lines.append("clock shifts undone, the bundle adjustment fitting better without them: " + ", ".join(undone))
    resumed = (report.get("detection") or {}).get("resumed")
    if resumed:
        from wandcal.stages.detect_summary import resumed_words

        lines.append(resumed_words(resumed))
    reused = [k for k, v in report.get("stages", {}).items() if v == "reused"]
    if reused:
        lines.append(f"reused from the work folder: {', '.join(reused)} (--overwrite recomputes)")
    for item in report["left_out"]:
        lines.append(f"left out {item['camera']}: {item['reason']}")
    lines.append(_world_words(report))
    if report.get("timings_s"):
        t = {k: v for k, v in report["timings_s"].items() if isinstance(v, (int, float))}  # the steps, not their parts
        choice = report["timings_s"].get("bundle_parts", {}).get("model_choice", 0.0)
        words = {k: f"{k.replace('_', ' ')} {v:.1f} s" for k, v in t.items()}
        if "bundle" in words and choice > 0:
            words["bundle"] += f" (model choice {choice:.1f} s)"
        lines.append("time: " + ", ".join(words.values()) + f" (total {sum(t.values()):.1f} s)")
    return "\n".join(lines)


def _scale_words(scale: dict) -> str:
    """A single LED's scale, in words: given by two cameras' distance, by the origin triangle, or none."""
    if scale.get("source") == "cameras":
        a, b = scale["cameras"]
        return f"scale from --scale: {a} to {b} = {scale['distance_mm']:g} mm"
    if scale.get("source") == "rig":
        return (f"scale from {scale['from']} ({scale['n_pairs']} camera distances, agreeing within "
                f"{scale['spread_pct']:.2f} %)")
    if scale.get("source") == "origin":
        return "scale from the origin triangle's legs"
    return "scale unknown (a single LED fixes none): lengths in an arbitrary unit; give --scale A,B=MM"


def _coverage_words(cams: dict, what: str = "the wand") -> list[str]:
    """The coverage lines of the calibration summary (:func:`wandcal.stages.coverage_plan.coverage_words`)."""
    from wandcal.stages.coverage_plan import coverage_words

    return coverage_words(cams, "coverage in report.json; images with --rerun", what)


def _known_words(report: dict) -> list[str]:
    """The known intrinsics (``report["intrinsics"]``) and background points (``report["points"]``)
    in a line each, when there are any."""
    lines = []
    intr = report.get("intrinsics")
    if intr:
        cams = intr["cameras"]
        known = [n for n, c in cams.items() if c["known"]]
        unknown = [n for n, c in cams.items() if not c["known"]]
        held = {"fixed": "held", "prior": "a start and a prior", "free": "a start only"}[intr["mode"]]
        if report.get("method") == "paper":  # no bundle adjustment: the pairs' start is the result
            held = "focals refined by the pairs" if intr["mode"] == "free" else "held by the paper's method"
        refined = sorted({", ".join(c["refined"]) or "none" for n, c in cams.items() if c["known"]})
        lines.append(f"known intrinsics ({intr['mode']}: {held}) from {intr['from']} for {', '.join(known)}"
                     + (f"; none for {', '.join(unknown)}" if unknown else "")
                     + f"; refined on the known cameras: {' / '.join(refined)}")
    points = report.get("points")
    if points:
        used = points.get("n_points_used")
        rms = points.get("reproj_rms_px")
        lines.append(f"background points: {points['n_points']} read ({points['n_points_2cams']} seen by 2+ cameras)"
                     + (f", {used} used, reprojection RMS {_fmt(rms, '.3f')} px" if used is not None else
                        ", not used by the bundle adjustment"))
    return lines


def _world_words(report: dict) -> str:
    """The world frame in words: the reference camera's, or the origin triangle's with where it
    was found and how well its markers fit."""
    origin, axis = report.get("origin"), report.get("axis")
    if report.get("world_frame") == "origin" and axis and "rule" in axis:
        rms = [q["reproj_rms_px"] for q in axis["points"].values() if q.get("reproj_rms_px") is not None]
        return (f"world frame: the {axis['n_points']} axis point(s) of {axis['from']}: {axis['rule']} (reprojection "
                f"RMS up to {_fmt(max(rms) if rms else None, '.2f')} px)")
    if report.get("world_frame") != "origin" or not origin:
        return f"world frame: camera {report['reference']} (its centre the origin, its axes the world's)"
    markers = origin.get("markers", {})
    seen = sorted({c for m in markers.values() for c in m.get("cameras", [])})
    rms = [m["reproj_rms_px"] for m in markers.values() if m.get("reproj_rms_px") is not None]
    legs = origin.get("leg_errors_mm", {})
    return (f"world frame: the origin triangle, found in {', '.join(seen)} (markers' RMS up to "
            f"{_fmt(max(rms) if rms else None, '.3f')} px; legs OX {_fmt(legs.get('OX'), '+.2f')} mm, OY "
            f"{_fmt(legs.get('OY'), '+.2f')} mm from the given lengths)")


REJECTION_WORDS = {"swapped": "A/C swaps repaired", "marker": "single markers dropped", "observation": "views dropped",
                   "sample": "samples dropped", "refit": "refitted"}


def _rejection_counts(rejected) -> str:
    """``"single markers dropped 5, A/C swaps repaired 3"``: the rejection list by reason."""
    counts = {}
    for r in rejected:
        counts[r.get("reason", "?")] = counts.get(r.get("reason", "?"), 0) + 1
    return ", ".join(f"{REJECTION_WORDS.get(k, k)} {n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))
