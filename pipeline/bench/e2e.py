"""``wandcal bench e2e``: rendered sessions end to end, from frames to rig, against two yardsticks.

For each preset (``ci-small``, ``paper6``, ``studio12``, the 2-marker ``ci-small-2m``,
``studio12-2m``, the single-LED ``ci-small-led``, ``studio12-led`` and the fisheye ``wide``;
``--quick``: ``ci-small`` and ``ci-small-2m``) a session is rendered into a temporary folder
(:func:`wandcal.render_cmd.run_render`, a fixed seed, :data:`SEED` unless given; as video where
:data:`VIDEO` says so: ``wide`` as lossy mp4) and calibrated three ways with the default method,
the preset's wand (``--wand 70,140``, ``--wand 200`` for a 2-marker wand, ``--object led`` for a
single LED) and the preset's intrinsics model (:data:`INTRINSICS`: ``fisheye`` for ``wide``,
else ``auto``; every run of a preset uses the same):

- ``frames``: the whole pipeline, ``run_calibrate(FRAMES_DIR, jobs=2)`` (decode, blobs, wand,
  sync, paper start, bundle adjustment), with the preset's marker diameter
  (``--marker-diameter``: the renderer draws spheres, whose images are centred up to
  ``(radius / depth)^2`` off the projections of their centres; a single LED as ``--object led``
  alone gives it, without one: its 10 mm sphere at 1.5 m and more is off by under 1e-5 of the
  distance from the image centre);
- ``truth + detector noise``: the session's ground-truth observations (exact projections of
  the markers' centres, so calibrated with the markers as points) with
  Gaussian noise of the detector's own measured centroid error on that session (the RMS over
  every marker it found within :data:`IDENTIFICATION_PX` of the truth) — what the frames would give with a perfect
  identification and the same centroid noise; the median of :data:`NOISE_SEEDS` noise draws
  (one draw's error is itself a random number; each draw's worst camera is in the notes, where a
  draw in another minimum shows);
- ``truth, exact``: the ground-truth observations as they are (the geometry's floor, near 0);
  a run the pipeline finds too weak (:class:`wandcal.calib.errors.CalibrationError`) is named in
  the notes, and its row is the median of the runs that calibrated (empty when none did);
- unsynchronised presets only, ``truth + noise, camera clocks``: as ``truth + detector noise``
  but matched in time by each camera's own time stamps (``timestamps.csv``, what the frames
  carry: start offsets and clock errors unknown, estimated from the wand as for the frames),
  not by the frames' true times; it separates what the synchronisation costs from what the
  identification and the centroids cost. A camera's ``timestamps.csv`` holds
  ``(time_s - start_time_s) / (1 + clock_rate_ppm * 1e-6)`` of its frames' true times (its
  ``ground_truth/faults.json`` clock), jitter included: its clock read from its own first frame,
  so its whole-frame start offset is found from the wand, as for the frames. For a single LED this
  row is issue 20's yardstick (the frames run within 1.5x of it).

A 2-marker wand's ends look alike, so the frames run may name them the other way round from the
truth: the detector's error is measured under the labelling that agrees with the truth on most
views (camera frames with both ends), and the share of views that agree with it is the end
labelling's consistency (a note per preset). Where the frames run is refused (a pipeline that
cannot identify a 2-marker wand from frames), its row says ``frames: not supported`` with the
refusal in the notes, and the noise of ``truth + detector noise`` is the blob detector's centroid
error against the truth instead (each true marker matched to the nearest blob within
:data:`wandcal.bench.detect.MATCH_RADIUS_PX`).

Errors are per camera against ``ground_truth/rig.json`` in the reference camera's frame (worst
camera over the cameras every run calibrated: focal %, rotation deg, camera centre mm; a camera
only the frames run keeps is noted with its own errors); a single LED's rig, known up to scale, at
the scale that brings its camera centres nearest the truth's (:func:`wandcal.calib.scale.scale_to`),
and each run's intrinsics model is in the notes. The detect stage's throughput is printed next to
the decode-only floor of the same PNG files with as many processes
(:func:`wandcal.bench.detect.decode_floor_s`), both after the workers' server process has been
started once (:func:`wandcal.stages.detect.process_pool`; a fresh ``wandcal`` process pays that start
once, outside these timings).
"""

from __future__ import annotations

import csv
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.bench.tables import machine_description

__all__ = ["run_bench_e2e", "detector_rms_px", "detector_errors_px", "end_labelling", "fused_detections"]

SEED = 11
JOBS = 2
PRESETS = {"ci-small": 240, "paper6": 400, "studio12": 300, "ci-small-2m": 240, "studio12-2m": 300,
           "ci-small-led": 300, "studio12-led": 600, "wide": 600}
QUICK_PRESETS = {"ci-small": 240, "ci-small-2m": 240}
VIDEO = {"wide": "mp4"}
"""Presets rendered as video (``run_render``'s ``video``) rather than PNGs: the frames run decodes
them (the decode-only floor is not measured for video: its columns are empty)."""
INTRINSICS = {"wide": "fisheye"}
"""Intrinsics model (``BundleConfig.intrinsics``, ``--intrinsics``) of every run of a preset; a
preset not listed uses ``auto``. ``wide`` is fitted with its true family, ``"fisheye"`` (the
acceptance target compares frames and truth under the true model); ``run_bench_e2e(intrinsics=
{"wide": "auto"})`` measures the model choice instead."""
NOISE_SEEDS = 5
"""Noise draws of the ``truth + detector noise`` run; its row holds their medians."""
IDENTIFICATION_PX = 1.0
"""A detected marker this far or farther from its true projection is a marker mistaken (another
marker's blob, A and C exchanged), not centroid noise: the ``truth + detector noise`` yardstick
(a perfect identification with the detector's centroid noise) takes its noise from the markers
within it. Measured: wide seed 11, 14 of 6311 markers 25-33 px off (A and C exchanged in one run
of frames) made the RMS 1.48 px for a median of 0.034 px."""


def _rows(path: Path) -> dict:
    with open(path, newline="") as f:
        return {(r["camera"], int(r["frame"]), r["marker"]): (float(r["u"]), float(r["v"])) for r in csv.DictReader(f)}


_SWAP_ENDS = {"A": "C", "C": "A", "B": "B"}


def end_labelling(detected_csv, truth_csv) -> tuple[bool, int, int]:
    """``(swapped, n_views, n_consistent)``: whether the detected ends A and C are the truth's C and
    A on most views (camera frames where both list both ends), how many views there are, and how
    many agree with that majority labelling (a view agrees with "as is" when its ends are nearer
    the truth's same-named ends than the swapped ones, distances summed)."""
    det, truth = _rows(Path(detected_csv)), _rows(Path(truth_csv))
    votes = []
    for (cam, frame, marker), a_det in det.items():
        if marker != "A" or (cam, frame, "C") not in det or (cam, frame, "A") not in truth \
                or (cam, frame, "C") not in truth:
            continue
        a, c = np.array(a_det), np.array(det[cam, frame, "C"])
        ta, tc = np.array(truth[cam, frame, "A"]), np.array(truth[cam, frame, "C"])
        votes.append(np.linalg.norm(a - tc) + np.linalg.norm(c - ta) < np.linalg.norm(a - ta) + np.linalg.norm(c - tc))
    n_swapped = int(np.sum(votes))
    swapped = n_swapped > len(votes) - n_swapped
    return swapped, len(votes), n_swapped if swapped else len(votes) - n_swapped


def detector_errors_px(detected_csv, truth_csv, swap_ends: bool = False) -> np.ndarray:
    """(n,) distances (px) of detected markers from the true projections of the same camera, frame
    and marker (markers the truth does not list, e.g. partly occluded ones, are skipped);
    ``swap_ends``: the detected A is compared with the true C and the reverse (:func:`end_labelling`)."""
    det, truth = _rows(Path(detected_csv)), _rows(Path(truth_csv))
    if swap_ends:
        det = {(c, f, _SWAP_ENDS[m]): uv for (c, f, m), uv in det.items()}
    common = [k for k in det if k in truth]
    if not common:
        return np.zeros(0)
    return np.linalg.norm(np.array([det[k] for k in common]) - np.array([truth[k] for k in common]), axis=1)


def detector_rms_px(detected_csv, truth_csv, swap_ends: bool = False) -> tuple[float, int]:
    """``(RMS px, n)``: root-mean-square of :func:`detector_errors_px`."""
    d = detector_errors_px(detected_csv, truth_csv, swap_ends)
    return (float(np.sqrt(np.mean(d * d))) if d.size else float("nan")), int(d.size)


def fused_detections(detected_csv, fused_csv) -> tuple[int, int, int]:
    """``(n_fused, n_measured, n_rows)``: camera frames the renderer lists as having fused markers
    (``ground_truth/fused.csv``), how many of them the detection still measured markers in, and
    how many marker rows those are (the target is 0: a fused blob is skipped, never one marker)."""
    with open(fused_csv, newline="") as f:
        fused = {(r["camera"], int(r["frame"])) for r in csv.DictReader(f)}
    rows = [key[:2] for key in _rows(Path(detected_csv)) if key[:2] in fused]
    return len(fused), len(set(rows)), len(rows)


def _camera_errors(out: Path, truth) -> dict:
    """``{camera: (focal %, rotation deg, position mm)}`` of ``out/rig.json`` against the truth; a rig
    without a scale (a single LED, ``report.json`` scale source ``none``) at the scale nearest the
    truth's camera centres (:func:`wandcal.calib.scale.scale_to`)."""
    from wandcal.calib.scale import scale_to, scaled_rig
    from wandcal.formats.json_io import read_rig_json

    est, _ = read_rig_json(out / "rig.json")
    report = json.loads((out / "report.json").read_text())
    truth = rig_in_camera_frame(truth, report["reference"])
    if (report.get("scale") or {}).get("source") == "none":
        est = scaled_rig(est, scale_to(est, truth))
    return {e.name: (e.focal_pct, e.rotation_deg, e.position_mm) for e in compare_rigs(est, truth)}


def _score(report: dict) -> float:
    """The wand score (%), NaN for a single LED (no wand to score)."""
    v = report["wand_score_pct"]
    return float("nan") if v is None else float(v)


def _worst(errors: dict, cameras) -> list:
    """Worst focal %, rotation deg and position mm over ``cameras`` (NaN when the runs calibrated no
    camera in common)."""
    if not cameras:
        return [float("nan")] * 3
    return [max(errors[c][k] for c in cameras) for k in range(3)]


def _camera_clocks(session: Path, tracks: dict) -> dict:
    """``tracks`` with each camera's own time stamps (``<camera>/timestamps.csv``, or
    ``<camera>.timestamps.csv`` beside a video: what its frames carry) in place of the frames' true
    times on the session clock."""
    out = {}
    for cam, (frames, _, uv) in tracks.items():
        path = session / cam / "timestamps.csv"
        path = path if path.is_file() else session / f"{cam}.timestamps.csv"
        with open(path, newline="") as f:
            local = {int(r["frame"]): float(r["time_s"]) for r in csv.DictReader(f)}
        out[cam] = (frames, np.array([local[int(j)] for j in frames]), uv)
    return out


def _noisy_truth(session: Path, work: Path, sigma_px: float, seed: int, camera_clocks: bool = False) -> Path:
    """``work`` with the session's ground-truth observations, matched in time by their true times
    (or, ``camera_clocks``, by the cameras' own time stamps, offsets estimated as for the frames),
    plus N(0, sigma) per coordinate."""
    from wandcal.calib.observations import WandObservations
    from wandcal.formats.json_io import read_cameras_json, read_observations_csv
    from wandcal.sync.match import synchronize
    from wandcal.formats.observations_csv import write_observations_csv

    work.mkdir(parents=True)
    gt = session / "ground_truth"
    (work / "cameras.json").write_text((gt / "cameras.json").read_text())
    specs = read_cameras_json(work / "cameras.json")
    tracks = read_observations_csv(gt / "observations.csv", specs)
    obs = synchronize(_camera_clocks(session, tracks) if camera_clocks else tracks).obs
    rng = np.random.default_rng(seed)
    uv = obs.uv + (rng.normal(0.0, sigma_px, obs.uv.shape) if sigma_px > 0 else 0.0)
    write_observations_csv(work / "observations.csv", WandObservations(obs.camera_names, obs.frames, uv))
    return work


def _blob_rms_px(session: Path) -> tuple[float, int]:
    """``(RMS px, n)`` of the blob detector's centres against the ground truth: each true marker
    matched to the nearest blob of its frame within ``MATCH_RADIUS_PX`` (no identification)."""
    import cv2

    from wandcal.bench.detect import MATCH_RADIUS_PX, _frame_files, _ground_truth, _match
    from wandcal.detectors.blobs import detect_blobs

    gt = _ground_truth(session)
    d = []
    for cam, frame, path in _frame_files(session):
        if (cam, frame) in gt:
            d.append(_match(detect_blobs(cv2.imread(str(path), cv2.IMREAD_UNCHANGED))[:, :2], gt[cam, frame]))
    d = np.concatenate(d) if d else np.empty(0)
    d = d[d < MATCH_RADIUS_PX]
    return (float(np.sqrt(np.mean(d * d))) if d.size else float("nan")), int(d.size)


def _frames_run(session: Path, out: Path, wand, diameter_mm: float, intrinsics: str = "auto") -> dict:
    """The whole pipeline on the frames: ``report``, ``seconds``, the detector's RMS and end labelling;
    or ``refused`` (the message) where a 2-marker wand cannot be identified from frames."""
    from wandcal.calib.bundle import BundleConfig
    from wandcal.stages.calibrate import CalibrateConfig, run_calibrate

    t0 = time.perf_counter()
    try:
        bundle = BundleConfig(marker_diameter_mm=diameter_mm, intrinsics=intrinsics)
        report = run_calibrate(session, out, CalibrateConfig(wand, jobs=JOBS, bundle=bundle)).report
    except ValueError as e:
        if wand.n_markers != 2:
            raise
        return {"refused": str(e).splitlines()[0]}
    seconds = time.perf_counter() - t0
    detected, truth = out / "work" / "observations.csv", session / "ground_truth" / "observations.csv"
    swapped, n_views, n_consistent = end_labelling(detected, truth) if wand.n_markers == 2 else (False, 0, 0)
    rms, n_markers = detector_rms_px(detected, truth, swap_ends=swapped)
    errors = detector_errors_px(detected, truth, swap_ends=swapped)
    fused_csv = session / "ground_truth" / "fused.csv"
    fused = fused_detections(detected, fused_csv) if fused_csv.is_file() else None
    return {"report": report, "seconds": seconds, "rms": rms, "n_markers": n_markers, "swapped": swapped,
            "n_views": n_views, "n_consistent": n_consistent, "fused": fused, "errors": errors}


def _bench_preset(preset: str, n_frames: int, tmp: Path, seed: int = SEED, intrinsics: str = "auto",
                  video=False) -> list:
    from wandcal.bench.detect import decode_floor_s
    from wandcal.calib.bundle import BundleConfig
    from wandcal.calib.errors import CalibrationError
    from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
    from wandcal.formats.json_io import read_rig_json
    from wandcal.render_cmd import run_render
    from wandcal.renders.presets import render_scene_by_name

    session = tmp / preset
    t0 = time.perf_counter()
    rendered = run_render(preset, session, seed=seed, n_frames=n_frames, progress=False, video=video)
    render_s = time.perf_counter() - t0
    truth, wand = read_rig_json(session / "ground_truth" / "rig.json")

    files = sorted(p for p in session.glob("*/*.png") if p.parent.name not in ("ground_truth", "origin"))
    if files:
        decode_floor_s(files[:4], JOBS)  # untimed: the workers' server process, started once per process, serves both
    diameter = 0.0 if wand.is_led else render_scene_by_name(preset).marker_diameter_mm
    fr = _frames_run(session, tmp / f"{preset}-frames", wand, diameter, intrinsics)
    refused = "refused" in fr
    if refused:
        rms, n_markers = _blob_rms_px(session)
        frame_errors = {}
    else:
        rms, n_markers = fr["rms"], fr["n_markers"]
        frame_errors = _camera_errors(tmp / f"{preset}-frames", truth)
    centroid_rms = rms
    if not refused and fr["errors"].size and np.any(fr["errors"] > IDENTIFICATION_PX):
        e = fr["errors"][fr["errors"] <= IDENTIFICATION_PX]  # beyond: a marker mistaken, not a centroid's noise
        centroid_rms = float(np.sqrt(np.mean(e * e))) if e.size else rms
    sigma = centroid_rms / np.sqrt(2.0)  # per coordinate
    runs = []
    variants = [("truth + detector noise", sigma, range(NOISE_SEEDS), False), ("truth, exact", 0.0, [0], False)]
    if not json.loads((session / "ground_truth" / "faults.json").read_text())["synchronised"]:
        variants.append(("truth + noise, camera clocks", sigma, range(NOISE_SEEDS), True))
    failures, models = [], {}
    for label, s, draws, clocks in variants:
        errs, seconds, scores, n_samples = [], [], [], float("nan")
        for draw in draws:
            name = f"{preset}-{s}-{draw}-{'clocks' if clocks else 'true'}"
            work = _noisy_truth(session, tmp / f"{name}-work", s, seed + draw, camera_clocks=clocks)
            t0 = time.perf_counter()
            try:
                rep = run_calibrate(work, tmp / f"{name}-out",
                                    CalibrateConfig(wand, bundle=BundleConfig(intrinsics=intrinsics))).report
            except CalibrationError as e:  # valid but too weak: said in the notes, the row over the others
                failures.append(f"{label} failed (noise seed {draw} of {len(draws)}): {str(e).splitlines()[0]}")
                continue
            seconds.append(time.perf_counter() - t0)
            errs.append(_camera_errors(tmp / f"{name}-out", truth))
            scores.append(_score(rep))
            n_samples = rep["n_samples"]
            models.setdefault(label, []).append(rep["bundle"]["model"])
        runs.append((label, errs, seconds, scores, n_samples))
    # Worst camera over the cameras every run calibrated: a camera one run keeps and another
    # leaves out (a handful of samples, its uncertainty as large as its error) is listed apart.
    runs_cams = [set(e) for _, errs, *_ in runs for e in errs]
    first = (runs_cams[0] if runs_cams else set()) if refused else set(frame_errors)
    common = sorted(first.intersection(*runs_cams))
    nan3 = [float("nan")] * 3
    if refused:
        rows = [[preset, "frames: not supported", "", n_frames, float("nan"), float("nan"), *nan3, float("nan"),
                 *nan3]]
    else:
        report, det = fr["report"], fr["report"]["timings_s"]["detection"]
        floor_fps = len(files) / decode_floor_s(files, JOBS) if files else float("nan")
        rows = [[preset, "frames", len(common), n_frames, report["n_samples"], fr["seconds"],
                 *_worst(frame_errors, common), _score(report), det["frames_per_s"], floor_fps,
                 floor_fps / det["frames_per_s"]]]
    for label, errs, seconds, scores, n_samples in runs:
        if not errs:
            rows.append([preset, label, len(common), n_frames, n_samples, float("nan"), *nan3, float("nan"), *nan3])
            continue
        rows.append([preset, label, len(common), n_frames, n_samples, float(np.median(seconds)),
                     *np.median(np.array([_worst(e, common) for e in errs]), axis=0).tolist(),
                     float(np.median(scores)), *nan3])
    extra = {c: v for c, v in frame_errors.items() if c not in common}
    ratio = [preset, "frames / (truth + noise)", "", "", "", float("nan"),
             *[a / b if b > 0 else float("nan") for a, b in zip(rows[0][6:9], rows[1][6:9])], float("nan"), *nan3]
    rows.append(ratio)
    if len(runs) == 3:
        rows.append([preset, "frames / (truth + noise, camera clocks)", "", "", "", float("nan"),
                     *[a / b if b > 0 else float("nan") for a, b in zip(rows[0][6:9], rows[3][6:9])], float("nan"),
                     *nan3])
    if refused:
        note = (f"render {render_s:.0f} s; frames refused: {fr['refused']}; noise from the blob centroids' RMS "
                f"{rms:.3f} px ({sigma:.3f} px per coordinate) over {n_markers} markers")
    else:
        note = (f"render {render_s:.0f} s; frames model {fr['report']['bundle']['model']}; detector error RMS "
                f"{rms:.3f} px over {n_markers} markers (noise {sigma:.3f} px per coordinate, from the "
                f"{centroid_rms:.3f} px RMS of those within {IDENTIFICATION_PX:g} px)")
        if fr["errors"].size:
            e = fr["errors"]
            note += (f" (median {np.median(e):.3f} px, 99th percentile {np.percentile(e, 99):.3f} px, "
                     f"{int(np.sum(e > 1.0))} over 1 px)")
        if video:
            note += f"; frames from {video} video (fourcc {rendered['video_codec']}), decode-only floor not measured"
        if fr["fused"] is not None:
            n_fused, n_measured, n_rows = fr["fused"]
            note += (f"; fused markers in {n_fused} camera frames (ground_truth/fused.csv): markers measured in "
                     f"{n_measured} of them ({n_rows} rows; target 0)")
        if intrinsics != "auto":
            note += f"; every run with --intrinsics {intrinsics}"
        if wand.n_markers == 2:
            share = fr["n_consistent"] / fr["n_views"] if fr["n_views"] else float("nan")
            note += (f"; end labelling consistent on {fr['n_consistent']}/{fr['n_views']} views ({100 * share:.2f} %)"
                     f"{', A and C named the other way round from the truth' if fr['swapped'] else ''}")
        note += "".join(f"; {c} calibrated from the frames only: {v[0]:.3f} %, {v[1]:.3f} deg, {v[2]:.1f} mm"
                        for c, v in extra.items())
    note += "".join(f"; {label} model {'/'.join(sorted(set(m)))}" for label, m in models.items())
    note += "".join(f"; {label}, worst camera of each draw: " + ", ".join(
        "{:.3f} % / {:.3f} deg / {:.2f} mm".format(*_worst(e, common)) for e in errs)
        for label, errs, *_ in runs if len(errs) > 1)  # a median hides draws that land in another minimum
    rows[0].append("; ".join([note, *failures]))
    return rows


def run_bench_e2e(quick: bool = False, presets=None, seed: int | None = None, intrinsics: dict | None = None) -> dict:
    """Render, detect and calibrate each preset; returns the bench report (module docstring).

    Parameters
    ----------
    quick : bool
        ``ci-small`` and ``ci-small-2m`` only.
    presets : dict, optional
        ``{preset: n_frames}`` instead of the defaults.
    seed : int, optional
        The renders' seed (default :data:`SEED`); noise draw ``k`` is seeded ``seed + k``.
    intrinsics : dict, optional
        ``{preset: model}`` replacing :data:`INTRINSICS` for those presets (e.g. ``{"wide": "auto"}``).
    """
    from wandcal.renders.presets import TWO_MARKER_WAND_MM

    presets = dict(presets or (QUICK_PRESETS if quick else PRESETS))
    seed = SEED if seed is None else int(seed)
    rows, notes = [], []
    with tempfile.TemporaryDirectory(prefix="wandcal-bench-e2e-") as tmp:
        for preset, n in presets.items():
            model = {**INTRINSICS, **(intrinsics or {})}.get(preset, "auto")
            got = _bench_preset(preset, int(n), Path(tmp), seed, model, VIDEO.get(preset, False))
            notes.append(f"{preset}: {got[0].pop()}")
            rows += got
    table = {"title": "(a) frames to rig, against the ground truth (worst camera, reference camera's frame)",
             "columns": ["preset", "source", "common cams", "frames", "samples", "seconds", "focal %", "rot deg", "pos mm",
                         "wand %", "detect fps", "decode-only fps", "detect/decode"],
             "rows": rows,
             "notes": notes + [
                 f"seed {seed}; frames run with {JOBS} detection workers; 'detect fps' is the whole detect stage "
                 "(decode, blobs, wand, files) in images/s, 'decode-only fps' the same PNGs decoded with as many "
                 "processes; target detect/decode <= 1.3",
                 "truth + detector noise: ground-truth observations with Gaussian noise of the detector's measured "
                 "centroid RMS; target: the frames run within 1.5x of it",
                 f"2-marker presets (-2m): a {TWO_MARKER_WAND_MM:g} mm wand, unsynchronised cameras; end labelling: "
                 "the share of views (camera frames with both ends) named as the majority of views are",
                 "single-LED presets (-led): --object led, unsynchronised cameras, the rig up to scale (each run at "
                 "the scale nearest the truth's camera centres); target: the frames run within 1.5x of "
                 "'truth + noise, camera clocks'",
                 "wide: 8 fisheye cameras (140-170 deg), frames from lossy mp4 video with 4 ms blur, 2 % drops, "
                 "distractors and fused markers; target: the frames run within 1.5x of 'truth + detector noise' "
                 "with the true model (--intrinsics fisheye)"]}
    return {"title": "wandcal bench e2e", "machine": machine_description(), "tables": [table]}
