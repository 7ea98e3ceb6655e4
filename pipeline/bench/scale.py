"""``wandcal bench scale``: calibration from observations for growing rigs, time and peak memory.

Each size runs in its own process (so that its peak resident memory is its own): a ring of
cameras aimed at one point (1.5 m, every pair degenerate for Hartley), sigma 0.5 px, written as a
work folder and calibrated by :func:`wandcal.stages.calibrate.run_calibrate` (``--method bundle``:
reading the CSV, the start (calib.resection_start), the bundle adjustment, the report). Each stage's time comes
from ``report.json``'s ``timings_s``, the model choice (inside the bundle adjustment: the models'
fits and the lens family) from its ``bundle_parts``. The oracle is one bundle
adjustment (:func:`wandcal.calib.bundle.bundle_adjust`, the model the calibration chose, no
choice) started from the true rig on the same observations: the time a perfect start would leave.
The growth exponent is the least-squares slope of log(time) against log(number of camera views).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time

import numpy as np

from wandcal.bench.tables import machine_description
from wandcal.calib.checks import check_int

SIZES = [(2, 400), (6, 400), (12, 2000), (24, 5000), (48, 20000)]

_CHILD = r"""
import json, resource, sys, time
from pathlib import Path
import numpy as np
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.formats.atomic import write_json_atomic
from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.formats.json_io import read_rig_json, write_observations_csv
from wandcal.bench.peers import ring_session

n_cams, n_samples, folder, oracle = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3]), sys.argv[4] == "1"
scene, sess = ring_session(n_cams, n_samples)
work = folder / "work"
work.mkdir(parents=True)
write_json_atomic(work / "cameras.json", {c.name: {"width": c.width, "height": c.height} for c in scene.rig.cameras})
write_observations_csv(work / "observations.csv", sess.obs)
t0, c0 = time.perf_counter(), time.process_time()
report = run_calibrate(work, folder / "out", CalibrateConfig(scene.wand)).report
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
steps = report["timings_s"]
rig, _ = read_rig_json(folder / "out" / "rig.json")
truth = rig_in_camera_frame(scene.rig, report["reference"])
errs = compare_rigs(rig, truth)
out = {"time_s": dt, "cpu_s": cpu, "peak_rss_mb": peak, "n_views": int(sess.obs.seen().sum()), "model": report["bundle"]["model"],
       "reference": report["reference"],
       "n_rejected": len(report["rejected"]), "worst_focal_pct": max(e.focal_pct for e in errs),
       "worst_position_mm": max(e.position_mm for e in errs), "worst_rotation_deg": max(e.rotation_deg for e in errs),
       "read_s": steps["input"] + steps["synchronize"], "start_s": steps["start"],
       "model_s": steps["bundle_parts"].get("model_choice", 0.0),
       "bundle_s": steps["bundle"] - steps["bundle_parts"].get("model_choice", 0.0),
       "report_s": dt - steps["input"] - steps["synchronize"] - steps["start"] - steps["bundle"]}
if oracle:
    t, c = time.perf_counter(), time.process_time()
    fit = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics=out["model"]),
                        reference=report["reference"])
    out["oracle_s"], out["oracle_cpu_s"] = time.perf_counter() - t, time.process_time() - c
    out["oracle_worst_mm"] = max(e.position_mm for e in compare_rigs(fit.rig, truth))
print(json.dumps(out))
"""


def _run_one(n_cams: int, n_samples: int, oracle: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="wandcal-scale-") as tmp:
        res = subprocess.run([sys.executable, "-c", _CHILD, str(n_cams), str(n_samples), tmp, str(int(oracle))],
                             capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"bench scale {n_cams} x {n_samples} failed: {res.stderr.strip().splitlines()[-1]}")
        return json.loads(res.stdout.strip().splitlines()[-1])


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """``"24x5000,48x20000"`` -> ``[(24, 5000), (48, 20000)]`` (cameras >= 2, samples >= 20)."""
    sizes = []
    for part in str(text).split(","):
        cams, _, samples = part.strip().lower().partition("x")
        if not (cams.isdigit() and samples.isdigit()) or int(cams) < 2 or int(samples) < 20:
            raise ValueError(f"--sizes must be CAMERASxSAMPLES[,...] with at least 2 cameras and 20 samples, e.g. "
                             f"24x5000, got {text!r} ({type(text).__name__})")
        sizes.append((int(cams), int(samples)))
    return sizes


PEER_TIMEOUT_S = 3600.0
"""aniposelib's longest run per size (s): 24 x 5000 took 2070 s here (load 12), 48 x 20,000 would
take hours."""


TIMED = ("read_s", "start_s", "bundle_s", "model_s", "report_s", "time_s", "oracle_s", "cpu_s", "oracle_cpu_s",
         "peak_rss_mb")
"""The figures of a run that :func:`median_run` takes the median of."""


def median_run(runs: list) -> dict:
    """One run's figures from several runs of the same size: the median of each of :data:`TIMED`
    (and ``ratio``, ``cpu_ratio``: the medians of the runs' own ratios, each run's calibration
    against its own oracle); the rest (views, model, accuracy) from the first run, as every run
    calibrates the same observations: runs that disagree there raise a RuntimeError (the
    calibration is deterministic)."""
    same = ("n_views", "model", "n_rejected", "worst_focal_pct", "worst_position_mm", "worst_rotation_deg")
    differ = [k for k in same if any(r.get(k) != runs[0].get(k) for r in runs)]
    if differ:
        raise RuntimeError(f"bench scale: runs of the same size disagree on {', '.join(differ)}: "
                           f"{[tuple(r.get(k) for k in differ) for r in runs]}")
    out = dict(runs[0])
    for key in TIMED:
        if all(key in r for r in runs):
            out[key] = float(np.median([r[key] for r in runs]))
    for key, num, den in (("ratio", "time_s", "oracle_s"), ("cpu_ratio", "cpu_s", "oracle_cpu_s")):
        out[key] = float(np.median([r[num] / r.get(den, float("nan")) for r in runs]))
    return out


def run_bench_scale(quick: bool = False, sizes=None, oracle: bool = True, peers: bool = False,
                    peer_timeout_s: float | None = PEER_TIMEOUT_S, repeat: int = 1) -> dict:
    """Calibrate rings of 2 .. 48 cameras (``quick``: up to 12; ``sizes``: these
    ``(cameras, samples)``, or their text for :func:`parse_sizes`, instead) and fit the growth
    exponent; ``oracle``: time the oracle bundle adjustment of each size too; ``peers``:
    aniposelib's bundle adjustment on the same observations beside ours
    (:func:`wandcal.bench.peers.peer_row`, a second table); ``repeat``: each size run this many
    times (each in its own child process), its figures the medians (:func:`median_run`): wall
    times on a shared machine swing by up to 2x from run to run."""
    repeat = check_int(repeat, "repeat", ge=1)
    if peers:
        from wandcal.bench.peers import peer_row, require_aniposelib, ring_session

        require_aniposelib()
    peer_rows = []
    if isinstance(sizes, str):
        sizes = parse_sizes(sizes)
    sizes = sizes if sizes is not None else SIZES[:3] if quick else SIZES
    rows, logs = [], []
    for n_cams, n_samples in sizes:
        t0 = time.perf_counter()
        r = median_run([_run_one(n_cams, n_samples, oracle) for _ in range(repeat)])
        oracle_s = r.get("oracle_s", float("nan"))
        rows.append([n_cams, n_samples, r["n_views"], r["read_s"], r["start_s"], r["bundle_s"], r["model_s"],
                     r["report_s"], r["time_s"], oracle_s, r["ratio"], r["cpu_ratio"],
                     r["peak_rss_mb"], r["model"],
                     r["n_rejected"], r["worst_focal_pct"], r["worst_rotation_deg"], r["worst_position_mm"],
                     time.perf_counter() - t0])
        logs.append((np.log(r["n_views"]), np.log(r["time_s"])))
        if peers:
            scene, sess = ring_session(n_cams, n_samples)
            p = peer_row(scene.rig, sess.obs, scene.wand, seed=0, reference=r["reference"], timeout_s=peer_timeout_s)
            peer_rows.append([n_cams, n_samples, p["n_points"], p["n_views"], r["time_s"], p["time_s"], r["peak_rss_mb"],
                              p["peak_rss_mb"], r["worst_focal_pct"], p["worst_focal_pct"], r["worst_rotation_deg"],
                              p["worst_rotation_deg"], r["worst_position_mm"], p["worst_position_mm"]])
    x, y = np.array(logs).T
    slope = float(np.polyfit(x, y, 1)[0]) if len(logs) >= 2 else float("nan")
    table = {
        "title": "calibration from observations (--method bundle) on rings aimed at one point, sigma 0.5 px",
        "columns": ["cameras", "samples", "views", "read_s", "start_s", "bundle_s", "model_s", "report_s", "time_s",
                    "oracle_s", "ratio", "cpu_ratio", "peak_MB", "model", "rejected", "worst_f_%", "worst_deg", "worst_mm",
                    "wall_s"],
        "rows": rows,
        "notes": [f"growth exponent (time ~ views^k): k = {slope:.2f}" if len(logs) >= 2 else
                  "growth exponent: needs two sizes or more",
                  "time_s = run_calibrate alone = read_s (CSV read and synchronize) + start_s (the start: one pair by "
                  "the paper's method, the other cameras resected) + "
                  "bundle_s (the bundle adjustment but its model choice) + model_s (the intrinsics model choice) + "
                  "report_s (the report, writing); wall_s adds scene generation, the oracle and the child process",
                  "oracle_s = one bundle adjustment of the chosen model started from the true rig on the same "
                  "observations; ratio = time_s / oracle_s (the figure to drive down, issue 17: <= 3); "
                  "cpu_ratio = the same in process CPU time (steadier than wall time on a shared machine)",
                  "peak_MB = the child's peak resident memory (the calibration's; the oracle runs after it)",
                  (f"each size run {repeat} times, each in its own process: every time and peak_MB is the median "
                   "of the runs', ratio and cpu_ratio the median of the runs' own ratios; wall_s the runs' total"
                   if repeat > 1 else "one run a size (--repeat N: the medians of N)"),
                  "rejected = entries of report.json 'rejected' (clean data: every one is a good view or marker "
                  "rejected by chance; the threshold aims at 0.5 good markers flagged per round)"],
    }
    tables = [table]
    if peers:
        tables.append({
            "title": "aniposelib (CameraGroup.bundle_adjust_iter) beside wandcal on the same observations",
            "columns": ["cameras", "samples", "points", "views", "ours_s", "peer_s", "ours_MB", "peer_MB", "ours_f_%",
                        "peer_f_%", "ours_deg", "peer_deg", "ours_mm", "peer_mm"],
            "rows": peer_rows,
            "notes": ["ours: from scratch, no truth (the table above); aniposelib: started from the truth perturbed "
                      "(focal 1 %, 0.5 deg, 10 mm, seed 0), the true principal point, its model f + k1, every marker "
                      "its own point (no wand constraint), the scale set afterwards from the wand's length",
                      "peer_MB: its child's peak resident memory"]})
    return {"title": "wandcal bench scale", "machine": machine_description(), "tables": tables}
