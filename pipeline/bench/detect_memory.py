"""``wandcal bench detect --memory``: the detect stage's peak resident memory on long sessions of one camera.

One camera of small synthetic frames (160 x 120, 8-bit grey PNG, written fast with OpenCV): a
3-marker wand (|AB| / |AC| = :data:`B_FRACTION`, 30-60 px long) drifting and turning over a flat dark
background (10 DN), and one static distractor (a lamp that never moves). The frames are
written once, for the longest session; a shorter session's folder holds hard links to its first
frames (the same files: no second write), and a session of several cameras one such folder per
camera. Each session runs ``run_detect(..., jobs=1)`` (one
process: every blob, the identification and the files written stay in it) in a child process
of its own, so its peak resident memory (``ru_maxrss``) is its own; the child also reports its
resident memory just before ``run_detect`` (imports and interpreter: what does not grow with
the frames) and the frame count's share of the rest, in bytes per frame.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wandcal.bench.tables import machine_description

__all__ = ["B_FRACTION", "FRAME_SIZE", "LAMP_UV", "SIZES", "SPOT_SIGMA_PX", "memory_table", "run_detect_memory",
           "wand_points", "write_frames"]

SIZES = {False: ((1, 10_000), (1, 30_000), (1, 100_000), (4, 10_000)), True: ((1, 2_000), (1, 6_000), (2, 2_000))}
"""(cameras, frames per camera) of each session, per ``quick``: the last one's cameras show the
same frames (hard links), so it shows what each camera beyond the first adds."""

FRAME_SIZE = (160, 120)
"""(width, height) of the synthetic frames."""

B_FRACTION = 0.4
"""|AB| / |AC| of the synthetic wand (|AB| 40 mm, |BC| 60 mm)."""

_CHILD = r"""
import json, resource, sys
from wandcal.calib.camera import Wand
from wandcal.stages.detect import run_detect
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20
frames, work, ab, bc = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
wand = Wand(ab, bc)
base = rss_mb()
report = run_detect(frames, work, wand=wand, jobs=1, progress=False, resume=False)
cams = report["cameras"].values()
print(json.dumps({"base_mb": base, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "elapsed_s": report["elapsed_s"], "n_frames": sum(c["n_frames"] for c in cams),
                  "n_blobs": report["n_blobs"], "n_wand_frames": sum(c["n_wand_frames"] for c in cams)}))
"""


SPOT_SIGMA_PX = 1.2
"""The markers' Gaussian point-spread (px); their peak is 220 DN."""

LAMP_UV = (20.0, 20.0)
"""Where the static lamp is (px)."""


def wand_points(k: int) -> np.ndarray:
    """(4, 2) pixel centres (u, v) in frame ``k``: markers A, B, C, then the lamp. The wand drifts
    and turns smoothly; odd frames move it a further 0.3 px in u, so that no frame repeats the one
    before it (the detect stage drops such a frame as a repeated image)."""
    w, h = FRAME_SIZE
    t = 0.01 * k
    centre = np.array([w / 2 + 35 * np.sin(0.7 * t) + 0.3 * (k & 1), h / 2 + 25 * np.sin(1.1 * t + 1.0)])
    length, angle = 45 + 15 * np.sin(0.3 * t), 0.5 * t
    d = np.array([np.cos(angle), np.sin(angle)])
    a = centre - 0.5 * length * d
    return np.array([a, a + B_FRACTION * length * d, a + length * d, LAMP_UV])


def _wand_frame(k: int) -> np.ndarray:
    """Frame ``k``: a flat 10 DN background (small and fast to write) and a Gaussian spot at each
    of :func:`wand_points` (sub-pixel centres; every spot's 9 x 9 patch lies inside the frame: u
    within 15-146 px, v within 5-115 px)."""
    w, h = FRAME_SIZE
    img = np.full((h, w), 10.0)
    for u, v in wand_points(k).tolist():
        u0, v0 = int(round(u)), int(round(v))
        yy, xx = np.mgrid[v0 - 4:v0 + 5, u0 - 4:u0 + 5]
        spot = 210.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * SPOT_SIGMA_PX**2))
        patch = img[v0 - 4:v0 + 5, u0 - 4:u0 + 5]
        patch += spot
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def write_frames(folder: Path, n_frames: int) -> None:
    """``folder/cam0/000000.png ...``: ``n_frames`` synthetic frames (:func:`_wand_frame`)."""
    import cv2

    cam = Path(folder) / "cam0"
    cam.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    for k in range(n_frames):
        if not cv2.imwrite(str(cam / f"{k:06d}.png"), _wand_frame(k), params):
            raise OSError(f"{cam}: cannot write frame {k}")


def _link_session(pool: Path, folder: Path, n_cams: int, n_frames: int) -> None:
    """``folder/cam0/ ...`` (``n_cams`` cameras), each with hard links to the first ``n_frames``
    frames of ``pool/cam0/``."""
    for c in range(n_cams):
        cam = folder / f"cam{c}"
        cam.mkdir(parents=True)
        for k in range(n_frames):
            os.link(pool / "cam0" / f"{k:06d}.png", cam / f"{k:06d}.png")


def _run_child(frames: Path, work: Path) -> dict:
    res = subprocess.run([sys.executable, "-c", _CHILD, str(frames), str(work), "40", "60"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        lines = res.stderr.strip().splitlines() or ["(no error output)"]
        raise RuntimeError(f"bench detect --memory on {frames}: {lines[-1]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def memory_table(sessions) -> dict:
    """The table of :func:`run_detect_memory` for ``sessions``, ``(cameras, frames per camera)`` each."""
    sessions = [(int(c), int(n)) for c, n in sessions]
    longest = max(n for _, n in sessions)
    rows = []
    with tempfile.TemporaryDirectory(prefix="wandcal-bench-memory-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        write_frames(tmp / "pool", longest)
        write_s = time.perf_counter() - t0
        for k, (n_cams, n) in enumerate(sessions):
            frames = tmp / "pool" if (n_cams, n) == (1, longest) else tmp / f"s{k}"
            if frames != tmp / "pool":
                _link_session(tmp / "pool", frames, n_cams, n)
            r = _run_child(frames, tmp / f"work{k}")
            rows.append([n_cams, n, r["n_wand_frames"], r["n_blobs"], r["elapsed_s"], r["base_mb"], r["peak_mb"],
                         r["peak_mb"] - r["base_mb"], 2**20 * (r["peak_mb"] - r["base_mb"]) / (n_cams * n)])
    one = sorted((r for r in rows if r[0] == 1), key=lambda r: r[1])
    slope = float("nan")
    if len(one) >= 2 and one[-1][1] > one[0][1]:
        slope = 2**20 * (one[-1][6] - one[0][6]) / (one[-1][1] - one[0][1])
    w, h = FRAME_SIZE
    return {"title": f"wandcal detect, one camera of {w}x{h} PNG frames, jobs 1: peak resident memory",
            "columns": ["cameras", "frames", "wand frames", "blobs", "detect s", "base MB", "peak MB",
                        "peak - base MB", "bytes/frame"],
            "rows": rows,
            "notes": [f"frames written once ({longest} in {write_s:.0f} s), the other sessions hard-linked to them; "
                      "frames = per camera, wand frames and blobs = all cameras'",
                      "base = the child's resident memory just before run_detect (interpreter, imports); peak = its "
                      "ru_maxrss after (the whole stage in one process: decode, blobs, identification, files)",
                      f"growth between the shortest and the longest one-camera session: {slope:.0f} bytes per frame",
                      f"frame: 3 wand markers (|AB|/|AC| = {B_FRACTION}) and a static lamp, background 10 DN"]}


def run_detect_memory(quick: bool = False, sizes=None) -> dict:
    """``wandcal bench detect --memory``: peak resident memory of the detect stage on sessions of
    10,000, 30,000 and 100,000 frames of one camera and of 4 cameras x 10,000 frames (``quick``:
    2,000 and 6,000 frames, 2 cameras x 2,000; ``sizes``: these ``(cameras, frames)``)."""
    table = memory_table(SIZES[bool(quick)] if sizes is None else sizes)
    return {"title": "wandcal bench detect --memory", "machine": machine_description(), "tables": [table]}
