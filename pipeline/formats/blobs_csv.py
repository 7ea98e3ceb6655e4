"""``blobs.csv`` (``camera,frame,time_s,u,v[,area,peak]``): bright spots per camera frame.

A reader only: the wand is identified among the blobs by :mod:`wandcal.detectors.ordering`
(the identify stage, :mod:`wandcal.stages.identify`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from wandcal.detectors.ordering import BlobFrames
from wandcal.formats.observations_csv import column_indices
from wandcal.formats.files import csv_reader, frame_number

__all__ = ["BLOB_COLUMNS", "read_blobs_csv"]

BLOB_COLUMNS = ("camera", "frame", "time_s", "u", "v")


def read_blobs_csv(path, specs, with_area: bool = False) -> dict:
    """Read ``blobs.csv`` into ``{camera: BlobFrames}`` for every camera of ``specs``.

    Each frame's blobs are ``(k, 2)`` (u, v); with ``with_area``, ``(k, 3)`` (u, v, area) when the
    file has an ``area`` column (NaN where a row leaves it empty), as a 2-marker wand's ends
    labelled by size need (:mod:`wandcal.stages.ends`).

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
    with csv_reader(path) as reader:
        header = next(reader, None)
        ic, ifr, it, iu, iv = column_indices(path, header, BLOB_COLUMNS)
        ia = header.index("area") if with_area and header is not None and "area" in header else None
        for row in reader:
            if not any(x.strip() for x in row):
                continue
            where = f"{path}: line {reader.line_num}"
            if len(row) != len(header):
                raise ValueError(f"{where}: expected {len(header)} fields, got {len(row)}")
            cam = row[ic]
            if cam not in rows:
                raise ValueError(f"{where}: unknown camera {cam!r} (cameras.json has {', '.join(names)})")
            frame = frame_number(where, row[ifr])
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
            if ia is None:
                entry[1].append((u, v))
                continue
            try:
                area = float(row[ia]) if row[ia].strip() else float("nan")
            except ValueError:
                raise ValueError(f"{where}: area must be a number or empty, got {row[ia]!r}") from None
            entry[1].append((u, v, area))
    out = {}
    for n in names:
        frames = np.array(sorted(rows[n]), dtype=np.int64)
        width = 2 if ia is None else 3
        out[n] = BlobFrames(n, frames, np.array([rows[n][k][0] for k in frames], dtype=np.float64),
                            tuple(np.array(rows[n][k][1], dtype=np.float64).reshape(-1, width) for k in frames))
    return out
