"""``wandcal bench detect``: blob detection on rendered frames, wandcal against two baselines.

Renders ``paper6`` (1024 x 768) and ``stress`` (640 x 480, every fault turned up, noisier sensor)
into a temporary folder with :func:`wandcal.render_cmd.run_render`, decodes every frame file once
(``cv2.imread(IMREAD_UNCHANGED)``, timed: the decode-only floor) and runs each detector on the
decoded frame, OpenCV on one thread as in the detect stage's workers:

- ``wandcal``: :func:`wandcal.detectors.blobs.detect_blobs` with its defaults (the compiled kernel), and
  its numpy reference (what runs where the kernel could not be built);
- ``cv2.SimpleBlobDetector``: tuned for bright blobs on a dark background (thresholds 20 to 80 DN
  in steps of 20, a blob kept when seen at two of them; area 3-5000 px; no shape filters);
- ``skimage regionprops``: ``img > threshold`` (the same automatic threshold as wandcal's, so
  that only the labelling and the centre differ), ``measure.label`` (8-connected),
  ``regionprops(...).centroid_weighted`` on ``img - background``; skimage's ``(row, col)``
  becomes ``(u, v) = (col, row)``.

Per method: the median ms per frame of decode, detect and their sum; the centroid RMS (px)
against ``ground_truth/observations.csv`` (each ground-truth marker matched to the nearest blob
within 2 px), also for markers of radius >= 3 px (radii from the re-drawn plan, which
``run_render`` draws from the same seed); the recall (share of ground-truth markers matched).
The ground truth is the projection of each sphere's centre; the renderer's sphere-image bias
(:mod:`wandcal.renders.render`) is part of every method's RMS.

A second table times the whole ``wandcal detect`` stage with 1 and 2 worker processes against
the decode-only floor with as many processes (:func:`worker_table`; the runs interleaved, the
machine's load average noted): the speed-up from 1 to 2 workers and the stage's cost over
decoding.

``wandcal bench detect --memory`` measures the stage's peak memory on long sessions instead
(:mod:`wandcal.bench.detect_memory`).
"""

from __future__ import annotations

import csv
import functools
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from wandcal.detectors import blobs
from wandcal.detectors.blobs import BlobConfig, auto_threshold, detect_blobs, to_grey
from wandcal.bench.tables import machine_description

__all__ = ["METHODS", "decode_floor_s", "run_bench_detect", "simple_blob_detector_blobs", "skimage_blobs"]

MATCH_RADIUS_PX = 2.0
"""A ground-truth marker is found when a blob lies within this distance (px)."""

PRESETS = {False: [("paper6", 120), ("stress", 300)], True: [("paper6", 20), ("stress", 40)]}
"""(preset, frames) per ``quick``."""

SEED = 11

@functools.lru_cache(maxsize=1)
def _simple_detector():
    """The ``cv2.SimpleBlobDetector`` baseline, built on first use."""
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 255
    p.minThreshold, p.maxThreshold, p.thresholdStep = 20.0, 80.0, 20.0
    p.minRepeatability = 2
    p.minDistBetweenBlobs = 2.0
    p.filterByArea, p.minArea, p.maxArea = True, 3.0, 5000.0
    p.filterByCircularity = p.filterByInertia = p.filterByConvexity = False
    return cv2.SimpleBlobDetector_create(p)


def simple_blob_detector_blobs(image: np.ndarray) -> np.ndarray:
    """``(n, 2)`` blob centres (u, v) from ``cv2.SimpleBlobDetector`` tuned for bright blobs."""
    grey = to_grey(image)
    if grey.dtype != np.uint8:
        grey = cv2.convertScaleAbs(grey, alpha=255.0 / max(float(grey.max()), 1e-12))
    keypoints = _simple_detector().detect(grey)
    return np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)


def skimage_blobs(image: np.ndarray, min_area_px: float = 3.0, max_area_px: float = 5000.0) -> np.ndarray:
    """``(n, 2)`` blob centres (u, v): skimage ``label`` + ``regionprops`` weighted centroids."""
    from skimage import measure

    grey = to_grey(image)
    threshold, background = auto_threshold(grey, BlobConfig())
    labels = measure.label(grey > threshold, connectivity=2)
    weights = grey.astype(np.float32) - np.float32(background)
    out = [p.centroid_weighted for p in measure.regionprops(labels, intensity_image=weights)
           if min_area_px <= p.area <= max_area_px]
    rc = np.array(out, dtype=np.float64).reshape(-1, 2)
    return rc[:, ::-1].copy()  # skimage (row, col) -> (u, v)


def _wandcal_blobs(image: np.ndarray) -> np.ndarray:
    return detect_blobs(image)[:, :2]


def _wandcal_reference_blobs(image: np.ndarray) -> np.ndarray:
    return blobs._detect_reference(np.ascontiguousarray(to_grey(image)))[:, :2]


METHODS = {"wandcal detect_blobs": _wandcal_blobs, "wandcal numpy reference": _wandcal_reference_blobs,
           "cv2.SimpleBlobDetector": simple_blob_detector_blobs, "skimage regionprops": skimage_blobs}
"""Method name -> function (image -> (n, 2) u, v). ``wandcal detect_blobs`` runs the compiled
kernel where it is built (:data:`wandcal.detectors.blobs.NATIVE`), ``wandcal numpy reference`` the same
method in numpy (what runs without a C compiler at install)."""


def _ground_truth(folder: Path) -> dict:
    """``{(camera, frame): (k, 2) uv}`` from ``ground_truth/observations.csv``."""
    gt: dict = {}
    with open(folder / "ground_truth" / "observations.csv", newline="") as f:
        for row in csv.DictReader(f):
            gt.setdefault((row["camera"], int(row["frame"])), []).append((float(row["u"]), float(row["v"])))
    return {k: np.array(v) for k, v in gt.items()}


def _radii(preset: str, n_frames: int, seed: int) -> dict:
    """``{(camera, frame): ((k, 2) uv, (k,) radius_px)}`` of the observed markers, from the plan
    that ``run_render`` draws (same preset, frames and seed)."""
    from wandcal.renders.presets import render_scene_by_name
    from wandcal.renders.render import plan_session

    plan = plan_session(render_scene_by_name(preset), n_frames, np.random.default_rng(seed))
    out = {}
    for cp in plan.cameras:
        for f in np.flatnonzero(cp.observed.any(axis=1)):
            m = cp.observed[f]
            out[(cp.camera.name, int(f))] = (cp.uv[f, m], cp.radius_px[f, m])
    return out


def _match(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance (px) from each ground-truth point to the nearest found blob (inf if none)."""
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    return np.min(np.linalg.norm(truth[:, None, :] - found[None, :, :], axis=-1), axis=1)


def _frame_files(folder: Path) -> list:
    """``[(camera, frame, path)]`` of every frame file of the render."""
    cameras = json.loads((folder / "ground_truth" / "cameras.json").read_text())
    files = []
    for cam in cameras:
        for path in sorted((folder / cam).glob("*.png")):
            files.append((cam, int(path.stem), path))
    return files


def _bench_preset(preset: str, n_frames: int, seed: int, tmp: Path) -> tuple[list, dict]:
    from wandcal.stages.detect import one_opencv_thread
    from wandcal.render_cmd import run_render

    folder = tmp / preset
    run_render(preset, folder, seed=seed, n_frames=n_frames, progress=False)
    gt = _ground_truth(folder)
    radii = _radii(preset, n_frames, seed)
    files = _frame_files(folder)
    decode_s = []
    det_s = {name: [] for name in METHODS}
    dist = {name: [] for name in METHODS}
    big, n_blobs = [], []
    shape = None
    with one_opencv_thread():  # as in the detect stage's workers (and its one-job run)
        for cam, frame, path in files:
            t0 = time.perf_counter()
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            decode_s.append(time.perf_counter() - t0)
            shape = image.shape
            truth = gt.get((cam, frame), np.empty((0, 2)))
            r_uv, r_px = radii.get((cam, frame), (np.empty((0, 2)), np.empty(0)))
            r = np.full(len(truth), np.nan)
            for j, p in enumerate(truth):
                d = np.linalg.norm(r_uv - p, axis=1) if len(r_uv) else np.empty(0)
                if len(d) and d.min() < 1e-6:
                    r[j] = r_px[np.argmin(d)]
            big.append(r >= 3.0)
            for name, fn in METHODS.items():
                t0 = time.perf_counter()
                found = fn(image)
                det_s[name].append(time.perf_counter() - t0)
                if fn is _wandcal_blobs:
                    n_blobs.append(len(found))
                dist[name].append(_match(found, truth))
    decode = np.array(decode_s)
    big = np.concatenate(big)
    rows = [[preset, f"{shape[1]}x{shape[0]}", "decode only (floor)", 1e3 * float(np.median(decode)), float("nan"),
             1e3 * float(np.median(decode)), float("nan"), float("nan"), float("nan"), float("nan")]]
    summary = {"n_images": len(files), "n_markers": int(big.size), "n_markers_r3": int(big.sum()),
               "blobs_per_image": float(np.mean(n_blobs)) if n_blobs else 0.0}
    for name in METHODS:
        det = np.array(det_s[name])
        d = np.concatenate(dist[name])
        ok = d < MATCH_RADIUS_PX
        rms = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("nan")
        ok3 = ok & big
        rms3 = float(np.sqrt(np.mean(d[ok3] ** 2))) if ok3.any() else float("nan")
        recall = float(ok.mean()) if d.size else float("nan")
        rows.append([preset, f"{shape[1]}x{shape[0]}", name, 1e3 * float(np.median(decode)),
                     1e3 * float(np.median(det)), 1e3 * float(np.median(decode + det)),
                     100.0 * float(np.median(det / decode)), rms, rms3, recall])
        summary[name] = {"detect_ms": 1e3 * float(np.median(det)), "rms_px": rms, "rms_r3_px": rms3,
                         "recall": recall}
    return rows, summary


def _decode_only(paths) -> int:
    """Decode every file (a worker of the decode-only floor); returns the number decoded."""
    return sum(cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None for p in paths)


def decode_floor_s(files: list, jobs: int) -> float:
    """Seconds to decode all ``files`` in ``jobs`` processes, chunked and started as ``wandcal
    detect`` does (:func:`wandcal.stages.detect.process_pool`)."""
    from wandcal.stages.detect import DetectConfig, process_pool, task_frames

    n = task_frames(len(files), jobs, DetectConfig())
    chunks = [files[i:i + n] for i in range(0, len(files), n)]
    t0 = time.perf_counter()
    if jobs == 1:
        for c in chunks:
            _decode_only(c)
    else:
        with process_pool(jobs) as pool:
            list(pool.map(_decode_only, chunks))
    return time.perf_counter() - t0


def worker_table(folder: Path, repeats: int = 3) -> dict:
    """``wandcal detect`` end to end (decode, blobs, wand, files written) with 1 and 2 worker
    processes against the decode-only floor with as many processes; best of ``repeats``, the
    runs with 1 and 2 workers interleaved so that a change in the machine's load hits both."""
    from wandcal.stages.detect import DetectConfig, run_detect, task_frames
    from wandcal.formats.json_io import read_rig_json

    wand = read_rig_json(folder / "ground_truth" / "rig.json")[1]
    files = [p for _, _, p in _frame_files(folder)]
    decode_floor_s(files[:4], 2)  # untimed: starts the workers' server process once (process_pool)
    load = [os.getloadavg()[0]]
    floors, totals = {1: [], 2: []}, {1: [], 2: []}
    for _ in range(repeats):
        for jobs in (1, 2):
            floors[jobs].append(decode_floor_s(files, jobs))
            with tempfile.TemporaryDirectory(prefix="wandcal-bench-work-") as work:
                totals[jobs].append(run_detect(folder, work, wand=wand, jobs=jobs, progress=False)["elapsed_s"])
    load.append(os.getloadavg()[0])
    best = {jobs: min(t) for jobs, t in totals.items()}
    rows = [[jobs, len(files) / min(floors[jobs]), len(files) / best[jobs], best[jobs] / min(floors[jobs])]
            for jobs in (1, 2)]
    return {"title": f"wandcal detect throughput ({folder.name}: {len(files)} PNG images), best of {repeats}",
            "columns": ["workers", "decode-only images/s", "detect images/s", "detect / decode time"],
            "rows": rows,
            "notes": [(f"speed-up from 1 to 2 workers: {best[1] / best[2]:.2f}x (target >= 1.8x); "
                       f"{task_frames(len(files), 2, DetectConfig())} frames a task with 2 workers"),
                      (f"load average (1 min) {load[0]:.2f} before, {load[1]:.2f} after, on {os.cpu_count()} cores: "
                       "other processes take their share of the cores from the workers"),
                      ("detect = the whole stage: decode, blobs, static distractors, wand identification, "
                       "blobs.csv/observations.csv written; target <= 1.3x the decode-only floor")]}


def run_bench_detect(quick: bool = False, presets=None, seed: int = SEED) -> dict:
    """Detection speed and accuracy on rendered frames, wandcal and two baselines side by side.

    Parameters
    ----------
    quick : bool
        Fewer frames (20 of paper6, 40 of stress instead of 120 and 300).
    presets : sequence of (str, int), optional
        ``(preset, n_frames)`` to render instead of the defaults (:data:`PRESETS`).
    seed : int
        Render seed.

    Returns
    -------
    dict
        The bench report (:mod:`wandcal.bench.tables`): one table, one row per preset and method
        (the first per preset is the decode-only floor), columns ``preset``, ``size``,
        ``method``, ``decode ms``, ``detect ms``, ``total ms`` (medians per frame),
        ``detect/decode %`` (median per frame), ``RMS px``, ``RMS r>=3 px``, ``recall``.
    """
    rows, notes, extra = [], [], []
    with tempfile.TemporaryDirectory(prefix="wandcal-bench-detect-") as tmp:
        for k, (preset, n_frames) in enumerate(PRESETS[bool(quick)] if presets is None else presets):
            r, s = _bench_preset(preset, int(n_frames), seed, Path(tmp))
            rows += r
            notes.append(f"{preset}: {s['n_images']} images, {n_frames} frames, seed {seed}; "
                         f"{s['n_markers']} ground-truth markers, {s['n_markers_r3']} of radius >= 3 px; "
                         f"wandcal finds {s['blobs_per_image']:.1f} blobs an image")
            if k == 0:
                extra.append(worker_table(Path(tmp) / preset, repeats=1 if quick else 3))
    notes += [(f"medians per frame; a marker is found when a blob lies within {MATCH_RADIUS_PX:g} px of it; RMS "
               "over the found ones, against the sphere centre's projection (includes the renderer's sphere-image bias, "
               "wandcal.renders.render)"),
              ("skimage uses wandcal's automatic threshold, so only labelling and centre differ; "
               "cv2.SimpleBlobDetector: thresholds 20-80 DN step 20, repeatability 2, area 3-5000 px"),
              "cv2 threads: 1 while timing, as in the detect stage's workers (wandcal.stages.detect.one_opencv_thread)",
              ("wandcal detect_blobs: the compiled kernel (wandcal.detectors._blobs_native)" if blobs.NATIVE else
               "wandcal detect_blobs: the compiled kernel is NOT built here, so this is the numpy reference too")]
    table = {"title": "Blob detection on rendered frames (decode = cv2.imread IMREAD_UNCHANGED of the PNG)",
             "columns": ["preset", "size", "method", "decode ms", "detect ms", "total ms", "detect/decode %",
                         "RMS px", "RMS r>=3 px", "recall"],
             "rows": rows, "notes": notes}
    return {"title": "wandcal bench detect", "machine": machine_description(), "tables": [table, *extra]}
