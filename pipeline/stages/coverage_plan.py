"""The coverage plan: where each camera has seen the wand so far, and where to wave next.

Per camera, the share of its image the wand's markers covered and the regions they never reached
(:func:`wandcal.calib.coverage.image_coverage`); per camera pair, the frames in which both saw the
wand: before a calibration there is no 3-D volume to measure, and frames seen together are what
the pairwise start needs (:data:`MIN_SHARED` of them at least), so a pair with few is where
to wave next ("cam2 and cam5 share 3 frames: wave where both see it"). Used by the detect stage's
report and summary (:mod:`wandcal.stages.detect`), the calibration summary
(:mod:`wandcal.stages.report`) and ``wandcal detect --watch`` (:mod:`wandcal.stages.watch`).
"""

from __future__ import annotations

import numpy as np

from wandcal.calib.coverage import image_coverage

__all__ = ["MAX_PAIRS_SHOWN", "camera_coverage", "shared_frames", "coverage_words", "pair_words", "MIN_SHARED",
           "where_to_wave"]

MAX_PAIRS_SHOWN = 3
"""Camera pairs the terminal names (the weakest); the report lists every pair."""


MIN_SHARED = 8
"""Wand frames a camera pair needs for the pairwise start: ``wandcal.calib.paper.PaperConfig().min_shared``
(a test holds them equal; not imported here, which would cost the live watch half a second)."""


def camera_coverage(tracks: dict, sizes: dict) -> dict:
    """``{camera: ImageCoverage.to_dict()}`` of each camera's wand markers.

    ``tracks``: camera -> ``(frames, time_s, uv)`` with ``uv`` (n, m, 2) (NaN where a marker is
    missing), the markers written to ``observations.csv``; ``sizes``: camera -> (width, height).
    """
    return {n: image_coverage(np.asarray(t[2], np.float64).reshape(-1, 2), *sizes[n]).to_dict()
            for n, t in tracks.items()}


def shared_frames(tracks: dict) -> list:
    """Per camera pair (in camera order), the frames in which both saw the wand:
    ``[{"cameras": [a, b], "n_shared_frames": k}, ...]``. Frames are matched by number (before any
    start offset is found: unsynchronised cameras' counts are those of the numbers they share)."""
    names = list(tracks)
    seen = {n: np.unique(np.asarray(tracks[n][0], np.int64)[_any_marker(tracks[n][2])]) for n in names}
    return [{"cameras": [a, b], "n_shared_frames": int(np.intersect1d(seen[a], seen[b], assume_unique=True).size)}
            for i, a in enumerate(names) for b in names[i + 1:]]


def _any_marker(uv) -> np.ndarray:
    uv = np.asarray(uv, np.float64)
    if uv.size == 0:
        return np.zeros(uv.shape[0], bool)
    return np.any(np.all(np.isfinite(uv), axis=-1), axis=-1)


def coverage_words(cams: dict, where: str, what: str = "the wand") -> list[str]:
    """``image covered by the wand: cam0 71 %, cam1 64 %`` (``what``: the LED's) and, where regions were not reached,
    ``wave more in: cam1 (bottom left, left) (<where>)``; ``cams``: camera -> a dict holding
    ``coverage`` (:meth:`ImageCoverage.to_dict`), cameras without one left out."""
    covered = {n: c["coverage"] for n, c in cams.items() if c.get("coverage")}
    if not covered:
        return []
    lines = [f"image covered by {what}: " + ", ".join(f"{n} {c['covered_pct']:.0f} %" for n, c in covered.items())]
    wave = [f"{n} ({where_to_wave(c)})" for n, c in covered.items() if c["missing"]]
    if wave:
        lines.append("wave more in: " + "; ".join(wave) + f" ({where})")
    return lines


def where_to_wave(coverage: dict) -> str:
    """The regions not reached, or for a camera that missed most of them the few it reached
    (``everywhere but the centre, bottom``): a short line per camera on a 12-camera rig."""
    missing = coverage["missing"]
    if len(missing) <= 4:
        return ", ".join(missing)
    reached = [r for r in coverage["regions"] if r not in missing]
    return "everywhere but the " + ", ".join(reached) if reached else "everywhere"


def pair_words(pairs: list, where: str = "every pair in detect_report.json") -> list[str]:
    """The weakest camera pairs (:data:`MAX_PAIRS_SHOWN`, fewest shared wand frames first) in a line,
    and the advice for those under :data:`MIN_SHARED`."""
    if not pairs:
        return []
    weakest = sorted(pairs, key=lambda p: p["n_shared_frames"])[:MAX_PAIRS_SHOWN]
    lines = ["wand frames shared, fewest: " + ", ".join(f"{a}-{b} {p['n_shared_frames']}" for p in weakest
                                                         for a, b in [p["cameras"]]) + f" ({where})"]
    need = MIN_SHARED
    few = [p for p in weakest if p["n_shared_frames"] < need]
    if few:
        lines.append("; ".join(f"{p['cameras'][0]} and {p['cameras'][1]} share {p['n_shared_frames']} frame"
                               f"{'' if p['n_shared_frames'] == 1 else 's'}" for p in few)
                     + f": wave where both see it (a pair needs {need} to be linked directly)")
    return lines
