"""``blobs.csv`` (``camera,frame,time_s,u,v[,area,peak]``) to ordered, synchronised wand observations.

This is the first slice of the detect -> order -> sync chain (issues 5 and 6): a camera frame
with exactly three blobs is taken as the wand and ordered A, B, C by
:func:`detectors.wand.order_wand_triplet`; frames with any other number of blobs are skipped and
counted (candidate search among spurious blobs is the detector's job). Cameras are matched by
``time_s`` when every row has one (:func:`pipeline.sync.group_by_time`), else by frame number.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.camera import Wand
from calib.observations import WandObservations
from detectors.wand import order_wand_triplet
from pipeline.observations_csv import column_indices
from pipeline.sync import group_by_time

log = logging.getLogger(__name__)

BLOB_COLUMNS = ("camera", "frame", "time_s", "u", "v")


@dataclass(frozen=True, eq=False)
class BlobFrames:
    """One camera's blobs grouped by frame: ``frames`` (n,), ``time_s`` (n,) NaN if unknown,
    ``blobs`` a tuple of (k_i, 2) pixel arrays."""

    camera: str
    frames: np.ndarray
    time_s: np.ndarray
    blobs: tuple


def read_blobs_csv(path, specs) -> dict:
    """Read ``blobs.csv`` into ``{camera: BlobFrames}`` for every camera of ``specs``.

    Raises
    ------
    ValueError
        One line naming the file, the 1-based line and the value at fault: missing column,
        unknown camera, non-integer frame, non-numeric or non-finite u/v, non-numeric time_s,
        times that differ within one camera frame.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    names = [s.name for s in specs]
    rows = {n: {} for n in names}
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f, skipinitialspace=True)
            header = next(reader, None)
            ic, ifr, it, iu, iv = column_indices(path, header, BLOB_COLUMNS)
            for row in reader:
                if not any(x.strip() for x in row):
                    continue
                where = f"{path}: line {reader.line_num}"
                if len(row) != len(header):
                    raise ValueError(f"{where}: expected {len(header)} fields, got {len(row)}")
                cam = row[ic]
                if cam not in rows:
                    raise ValueError(f"{where}: unknown camera {cam!r} (cameras.json has {', '.join(names)})")
                try:
                    frame = int(row[ifr])
                except ValueError:
                    raise ValueError(f"{where}: frame must be an integer, got {row[ifr]!r}") from None
                try:
                    u, v = float(row[iu]), float(row[iv])
                except ValueError:
                    u = v = float("nan")
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise ValueError(f"{where}: u and v must be finite numbers, got {row[iu]!r}, {row[iv]!r}")
                try:
                    t = float(row[it]) if row[it].strip() else float("nan")
                except ValueError:
                    raise ValueError(f"{where}: time_s must be a number or empty, got {row[it]!r}") from None
                entry = rows[cam].setdefault(frame, [t, []])
                if not (entry[0] == t or (math.isnan(entry[0]) and math.isnan(t))):
                    raise ValueError(f"{where}: camera {cam} frame {frame} has two times, {entry[0]} and {t}")
                entry[1].append((u, v))
    except csv.Error as e:
        raise ValueError(f"{path}: malformed CSV ({e})") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason})") from None
    out = {}
    for n in names:
        frames = np.array(sorted(rows[n]), dtype=np.int64)
        out[n] = BlobFrames(n, frames, np.array([rows[n][k][0] for k in frames], dtype=np.float64),
                            tuple(np.array(rows[n][k][1], dtype=np.float64) for k in frames))
    return out


def observations_from_blobs(blob_frames: dict, wand: Wand, tolerance_frac: float = 0.25) -> tuple:
    """Order three-blob frames as A, B, C and match the cameras in time.

    Parameters
    ----------
    blob_frames : dict camera -> BlobFrames
    wand : Wand
        Its ``b_fraction`` decides which end is A.
    tolerance_frac : float
        Time matching tolerance as a fraction of the shortest median frame period.

    Returns
    -------
    obs : WandObservations
        ``frames`` are sample ids (0..n-1) when matched by time, else the frame numbers.
    stats : dict camera -> {"n_frames", "n_wand_frames", "n_skipped_not_three_blobs"}
    """
    names = list(blob_frames)
    per_cam, stats = {}, {}
    for n, bf in blob_frames.items():
        three = np.array([b.shape[0] == 3 for b in bf.blobs], dtype=bool)
        uv = np.array([order_wand_triplet(b, wand.b_fraction) for b, ok in zip(bf.blobs, three) if ok])
        per_cam[n] = (bf.frames[three], bf.time_s[three], uv.reshape(-1, 3, 2))
        stats[n] = {"n_frames": int(bf.frames.size), "n_wand_frames": int(three.sum()),
                    "n_skipped_not_three_blobs": int((~three).sum())}
    timed = all(np.all(np.isfinite(bf.time_s)) and bf.frames.size for bf in blob_frames.values())
    if timed:
        periods = [np.median(np.diff(np.sort(bf.time_s))) for bf in blob_frames.values() if bf.frames.size > 1]
        tol = tolerance_frac * min(periods) if periods else 1e-3
        groups = group_by_time([per_cam[n][1] for n in names], tol)
        n_samples = groups.shape[1]
        uv = np.full((len(names), n_samples, 3, 2), np.nan)
        for k, n in enumerate(names):
            has = groups[k] >= 0
            uv[k, has] = per_cam[n][2][groups[k, has]]
        log.info("matched %d cameras by time_s (tolerance %.4f s): %d samples", len(names), tol, n_samples)
        return WandObservations(tuple(names), np.arange(n_samples), uv), stats
    all_frames = np.unique(np.concatenate([per_cam[n][0] for n in names]))
    uv = np.full((len(names), all_frames.size, 3, 2), np.nan)
    for k, n in enumerate(names):
        uv[k, np.searchsorted(all_frames, per_cam[n][0])] = per_cam[n][2]
    return WandObservations(tuple(names), all_frames, uv), stats
