"""``observations.csv``: ``camera,frame,marker,u,v[,time_s]``, one row per marker (DESIGN.md, Files).

The reader validates every row and raises :class:`ValueError` whose one-line message names the
file, the 1-based line number and the value at fault. A well-formed file is read from its bytes a
column at a time with NumPy (:mod:`wandcal.formats.csv_text`); any other is read again row by row
by the ``csv`` module, which finds the line at fault. The checks across rows are vectorised with
NumPy. ``samples.csv`` (the synchronizer's output) is written here too.
"""

from __future__ import annotations

import codecs
import csv
import io
import logging
import math
from pathlib import Path

import numpy as np

from wandcal.calib.observations import MARKERS, CameraTrack, WandObservations
from wandcal.formats.atomic import atomic_open, atomic_path
from wandcal.formats.csv_text import (bytes_text, field_chars, fixed_text, int_text, join_rows, parse_floats,
                                      parse_ints)
from wandcal.formats.files import MAX_FRAME, check_input_file, csv_reader, frame_number

__all__ = ["OBSERVATION_COLUMNS", "BOUNDS_MARGIN_PX", "SAMPLE_COLUMNS", "read_observations_csv",
           "write_observations_csv", "write_samples_csv"]

log = logging.getLogger(__name__)

OBSERVATION_COLUMNS = ("camera", "frame", "marker", "u", "v")
BOUNDS_MARGIN_PX = 0.5
"""How far (px) an observation may lie outside the image's outer pixel edges before it is rejected."""


def column_indices(path: Path, header, columns=OBSERVATION_COLUMNS) -> list[int]:
    """Indices of ``columns`` in a CSV header, or a ValueError naming the file and what is wrong."""
    if header is None:
        raise ValueError(f"{path}: empty file, expected the header {','.join(columns)}")
    header = [h.strip() for h in header]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ValueError(f"{path}: line 1: duplicate column(s) {', '.join(dup)}")
    missing = [c for c in columns if c not in header]
    if missing:
        raise ValueError(f"{path}: line 1: missing column(s) {', '.join(missing)} "
                         f"(header is {','.join(header)!r}; need {','.join(columns)})")
    return [header.index(c) for c in columns]


def _row_error(path, line, row, n_fields, cols, cam_index) -> ValueError:
    """The first thing wrong with a row that failed the fast path, as a one-line ValueError."""
    where = f"{path}: line {line}"
    if len(row) != n_fields:
        return ValueError(f"{where}: expected {n_fields} fields, got {len(row)}")
    ic, iframe, im, iu, iv = cols
    if row[ic] not in cam_index:
        known = ", ".join(list(cam_index)[:12]) + (", ..." if len(cam_index) > 12 else "")
        return ValueError(f"{where}: unknown camera {row[ic]!r} (cameras.json has {known})")
    try:
        int(row[iframe])
    except ValueError:
        return ValueError(f"{where}: frame must be an integer, got {row[iframe]!r}")
    if row[im] not in MARKERS:
        return ValueError(f"{where}: marker must be one of {', '.join(MARKERS)}, got {row[im]!r}")
    for key, i in (("u", iu), ("v", iv)):
        try:
            ok = math.isfinite(float(row[i]))
        except ValueError:
            ok = False
        if not ok:
            return ValueError(f"{where}: {key} must be a finite number, got {row[i]!r}")
    return ValueError(f"{where}: cannot parse row {row!r}")


def read_observations_csv(path, specs) -> dict:
    """Read ``observations.csv`` (``camera,frame,marker,u,v[,time_s]``): each camera's wand frames.

    A reader only: matching the cameras in time is :func:`wandcal.sync.match.synchronize`'s work.

    Parameters
    ----------
    path : str or Path
        CSV with a header row; columns may come in any order and extra columns are ignored.
        Blank lines are skipped.
    specs : sequence of CameraSpec
        The cameras of ``cameras.json``; the result has one track per spec, in this order, even
        if a camera has no rows.

    Returns
    -------
    dict camera -> wandcal.calib.observations.CameraTrack
        Per camera its frames in increasing order (int64), ``time_s`` (None when the file has no
        ``time_s`` column) and ``uv`` (n, 3, 2), NaN for a marker without a row (a camera frame
        missing one of A/B/C keeps the other two).

    Raises
    ------
    ValueError
        Naming the file and the 1-based line number with the value at fault: missing or duplicate
        columns, wrong field count, unknown camera, non-integer frame, marker not A/B/C, u or v
        not a finite number, u or v outside the camera's image by more than
        :data:`BOUNDS_MARGIN_PX`, a duplicate ``(camera, frame, marker)`` row, a ``time_s``
        filled on some rows only, or two times for one camera frame.
    """
    path = Path(path)
    specs = list(specs)
    if not specs:
        raise ValueError(f"{path}: no cameras given to read observations for")
    cam_index = {s.name: i for i, s in enumerate(specs)}
    marker_index = {m: i for i, m in enumerate(MARKERS)}
    check_input_file(path, "a CSV file")
    rows = _parse_columns(path, cam_index, marker_index)
    if rows is None:  # anything unusual: the row-by-row reader, which names the line at fault
        rows = _parse_rows(path, cam_index, marker_index)
    cam, mk, frames, u, v, times, lines = rows
    try:
        frames = np.asarray(frames, np.int64)
    except OverflowError:  # a frame number of 20 digits or more
        i = next(k for k, f in enumerate(frames) if abs(f) > MAX_FRAME)
        frame_number(f"{path}: line {lines[i]}", str(frames[i]))  # raises, naming the line
    sample_frames, s_idx = _unique_inverse(frames)
    _check_in_image(path, specs, cam, u, v, lines)
    _check_unique(path, specs, cam, s_idx, mk, sample_frames, lines)
    uv = np.full((len(specs), sample_frames.size, 3, 2), np.nan)
    uv[cam, s_idx, mk, 0] = u
    uv[cam, s_idx, mk, 1] = v
    log.debug("%s: %d rows, %d frames, %d cameras", path, cam.size, sample_frames.size, len(specs))
    if len(times) == 0 or np.all(np.isnan(times)):
        t = None
    else:
        t = np.asarray(times, np.float64)
        if np.any(np.isnan(t)):
            i = int(np.argmax(np.isnan(t)))
            raise ValueError(f"{path}: line {lines[i]}: empty time_s (give every row a time, or none)")
    return _camera_tracks(path, specs, cam, s_idx, sample_frames, uv, t, lines)


def _parse_rows(path, cam_index, marker_index) -> tuple:
    """``(cam, marker, frames, u, v, times, lines)`` of every row, read row by row: the first row
    at fault raises :func:`_row_error`'s message (blank lines skipped); ``times`` a list (NaN for
    an empty ``time_s``, empty without the column), ``frames`` a list of ints."""
    cams, frames, marks, us, vs, lines, times = [], [], [], [], [], [], []
    isfinite = math.isfinite
    with csv_reader(path) as reader:
        header = next(reader, None)
        cols = column_indices(path, header)
        ic, iframe, im, iu, iv = cols
        n_fields = len(header)
        names = [h.strip() for h in header]
        it = names.index("time_s") if "time_s" in names else None
        for row in reader:
            try:
                c, m, fr = cam_index[row[ic]], marker_index[row[im]], int(row[iframe])
                u, v = float(row[iu]), float(row[iv])
                if len(row) != n_fields or not (isfinite(u) and isfinite(v)):
                    raise ValueError
            except (KeyError, ValueError, IndexError):
                if not any(x.strip() for x in row):
                    continue
                raise _row_error(path, reader.line_num, row, n_fields, cols, cam_index) from None
            if it is not None:
                times.append(_time_field(path, reader.line_num, row[it]))
            cams.append(c)
            marks.append(m)
            frames.append(fr)
            us.append(u)
            vs.append(v)
            lines.append(reader.line_num)
    if not cams:
        raise ValueError(f"{path}: no observation rows after the header")
    return (np.asarray(cams, np.intp), np.asarray(marks, np.intp), frames, np.asarray(us, np.float64),
            np.asarray(vs, np.float64), times, lines)


PARSE_CHUNK_LINES = 200_000
"""Lines converted at a time by :func:`_parse_columns` (its memory grows with them)."""


def _parse_columns(path, cam_index, marker_index) -> tuple | None:
    """What :func:`_parse_rows` returns, converted a column at a time (the same ``int`` and
    ``float`` of each field), for a plain file: no quote, NUL or space after a comma, so that its
    lines (ended by ``\\n``, ``\\r\\n`` or ``\\r``, as the ``csv`` module ends them) split at
    commas are its rows; every line with the header's number of fields, every field valid and a
    time on every row or the column absent. None for anything else (a blank line, a bad field, an
    empty ``time_s``, quoting, text that is not UTF-8), which :func:`_parse_rows` reads (and
    reports) instead. A bad header raises here as it does there.

    Every column is read from the file's bytes with NumPy (:mod:`wandcal.formats.csv_text`: the
    same ints and doubles); a field that is not plain digits (a frame) or a plain decimal (a
    float), or whose double NumPy cannot be sure of, goes to ``int`` or ``float`` of its text.
    It is faster than a ``str``, a dict look-up and ``int`` or ``float`` per field, and gives the
    same tracks (``wandcal bench scale``'s read_s times it)."""
    data = Path(path).read_bytes()
    data = data[len(codecs.BOM_UTF8):] if data.startswith(codecs.BOM_UTF8) else data
    if not data.isascii():
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            return None
    if b"\r" in data:  # the line ends that reading as text would have made "\n"
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    spaced = b" " in data  # (one byte is found faster than the two of ", ")
    if not data or b'"' in data or b"\0" in data or (spaced and b", " in data):
        return None
    head_end = data.find(b"\n")  # the header; the rows are a view of the bytes after it, not a copy
    header = next(csv.reader([(data if head_end < 0 else data[:head_end]).decode()], skipinitialspace=True), None)
    ic, iframe, im, iu, iv = column_indices(path, header)
    first = len(data) if head_end < 0 else head_end + 1
    last = len(data) - 1 if len(data) > first and data.endswith(b"\n") else len(data)
    n_fields = len(header)
    raw = np.frombuffer(data, np.uint8)[first:last]
    ends = np.flatnonzero(raw == ord("\n"))
    n = ends.size + 1
    if not raw.size or (spaced and (raw[0] == ord(" ") or np.any(raw[np.minimum(ends + 1, raw.size - 1)] == ord(" ")))):
        return None  # no row, or a row whose first field starts with a space (csv would strip it)
    commas = np.flatnonzero(raw == ord(","))
    line_start, line_end = np.r_[0, ends + 1], np.r_[ends, raw.size]
    if commas.size != n * (n_fields - 1):
        return None
    commas = commas.reshape(n, n_fields - 1)  # each line's commas, if every line has n_fields - 1:
    if np.any(commas[:, 0] < line_start) or np.any(commas[:, -1] > line_end):  # (sorted: each group in its line)
        return None
    names = [h.strip() for h in header]
    it = names.index("time_s") if "time_s" in names else None
    cameras = _name_table(cam_index)
    markers = np.full(256, -1, np.intp)
    for m, k in marker_index.items():
        if len(m) == 1 and ord(m) < 128:
            markers[ord(m)] = k
    parts = []
    for a in range(0, n, PARSE_CHUNK_LINES):
        b = min(a + PARSE_CHUNK_LINES, n)
        lo, hi = int(line_start[a]), int(line_end[b - 1])
        chunk = raw[lo:hi]  # (csv_text's field windows pad their own ends)
        bounds = np.concatenate([line_start[a:b, None], commas[a:b], line_end[a:b, None]], axis=1) - lo
        field = {f: (bounds[:, f] + (f > 0), bounds[:, f + 1]) for f in range(n_fields)}
        cam = _camera_column(chunk, *field[ic], cameras)
        mk = markers[chunk[field[im][0]]]
        if cam is None or np.any(mk < 0) or np.any(field[im][1] - field[im][0] != 1):
            return None
        dots = np.flatnonzero(chunk == ord("."))
        try:
            floats = [_column(parse_floats(chunk, *field[f], dots), chunk, *field[f], float, np.float64)
                      for f in ((iu, iv) if it is None else (iu, iv, it))]
            frames = _column(parse_ints(chunk, *field[iframe]), chunk, *field[iframe], int, np.int64)
            parts.append((cam, mk, frames, *floats[:2], floats[2] if it is not None else None))
        except (ValueError, OverflowError):  # OverflowError: a frame past int64, named row by row
            return None
    cam, mk, frames, u, v = (np.concatenate([p[i] for p in parts]) for i in range(5))
    times = np.concatenate([p[5] for p in parts]) if it is not None else []
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v)) and np.all(np.isfinite(times))):
        return None
    return cam, mk, frames, u, v, times, np.arange(2, n + 2)


def _unique_inverse(frames: np.ndarray) -> tuple:
    """``np.unique(frames, return_inverse=True)`` of int64 ``frames``; by marking the numbers
    present when they span a range not much wider than their count (a session's frames), which
    needs no sort."""
    if frames.size:
        lo, hi = int(frames.min()), int(frames.max())
        if hi - lo < 4 * frames.size + 1024:
            present = np.zeros(hi - lo + 1, bool)
            present[frames - lo] = True
            rank = np.cumsum(present) - 1  # each number's place among those present
            return (np.flatnonzero(present) + lo).astype(frames.dtype), rank[frames - lo]
    return np.unique(frames, return_inverse=True)


def _name_table(cam_index) -> tuple:
    """``(sorted names as bytes, their camera indices, keys)`` of the names a field can equal
    (one with a NUL cannot: the file has none, and NumPy's bytes drop trailing NULs). ``keys``:
    when every name has 8 bytes or fewer, ``(sorted uint64 of the names' bytes zero-padded to
    8, their camera indices)``, which :func:`_camera_column` compares faster than bytes; else
    None."""
    items = sorted((name.encode(), k) for name, k in cam_index.items() if "\0" not in name)
    width = max([len(b) for b, _ in items] + [1])
    names, index = np.array([b for b, _ in items], f"S{width}"), np.array([k for _, k in items], np.intp)
    keys = None
    if width <= 8:
        words = np.array([b for b, _ in items], "S8").view("<u8")
        order = np.argsort(words)
        keys = words[order], index[order]
    return names, index, keys


def _camera_column(chunk, start, end, cameras) -> np.ndarray | None:
    """Camera indices of the fields ``chunk[start:end]``, or None if one names no camera."""
    names, index, keys = cameras
    width = names.dtype.itemsize
    length = end - start
    if names.size == 0 or np.any(length > width):
        return None
    if keys is not None:  # a field's bytes zero-padded to 8 as one uint64
        words, index = keys
        text = field_chars(chunk, start, length, 8).view("<u8").ravel()
        k = np.minimum(np.searchsorted(words, text), words.size - 1)
        return index[k] if np.all(words[k] == text) else None
    text = field_chars(chunk, start, length, width).view(f"S{width}").ravel()
    k = np.minimum(np.searchsorted(names, text), names.size - 1)
    return index[k] if np.all(names[k] == text) else None


def _column(parsed, chunk: np.ndarray, start, end, convert, dtype) -> np.ndarray:
    """The values of ``parsed`` (``(values, ok)`` of :func:`wandcal.formats.csv_text.parse_ints` or
    :func:`~wandcal.formats.csv_text.parse_floats` of the fields ``chunk[start:end]``), each field
    not ``ok`` read by ``convert`` (``int`` or ``float``) of its text, which raises ValueError (or,
    an int past int64, OverflowError) as the row reader would."""
    value, ok = parsed
    if not ok.all():
        bad = np.flatnonzero(~ok)
        view = memoryview(chunk)  # a field's bytes without a NumPy slice each
        value[bad] = np.fromiter((convert(bytes(view[s:e]).decode()) for s, e in zip(start[bad].tolist(),
                                                                                   end[bad].tolist())), dtype, bad.size)
    return value


def _camera_tracks(path, specs, cam, s_idx, sample_frames, uv, t, lines) -> dict:
    """Each camera's frames (its rows' frame numbers), with their times when ``t`` is given."""
    tracks = {}
    if t is None:  # a camera's frames: those it has a row of (every row's u and v are finite)
        has_row = np.zeros(uv.shape[:2], bool)
        has_row[cam, s_idx] = True
    for c, spec in enumerate(specs):
        if t is None:
            has = has_row[c]
            tracks[spec.name] = CameraTrack(sample_frames[has], None, uv[c, has])
            continue
        rows = cam == c
        if not rows.any():
            tracks[spec.name] = CameraTrack(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3, 2)))
            continue
        frame_idx, first = np.unique(s_idx[rows], return_index=True)
        frame_t = t[rows][first]
        same = np.isclose(t[rows], frame_t[np.searchsorted(frame_idx, s_idx[rows])], rtol=0.0, atol=1e-9)
        if not same.all():
            i = np.flatnonzero(rows)[int(np.argmin(same))]
            raise ValueError(f"{path}: line {lines[i]}: camera {spec.name!r} frame {sample_frames[s_idx[i]]} has "
                             "two different time_s values")
        tracks[spec.name] = CameraTrack(sample_frames[frame_idx], frame_t, uv[c, frame_idx])
    return tracks


def _time_field(path, line: int, text: str) -> float:
    """A ``time_s`` field: a finite number, or empty (NaN)."""
    if not text.strip():
        return math.nan
    try:
        t = float(text)
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise ValueError(f"{path}: line {line}: time_s must be a finite number or empty, got {text!r}")
    return t


def _check_in_image(path, specs, cam, u, v, lines) -> None:
    w = np.array([s.width for s in specs], np.float64)[cam]
    h = np.array([s.height for s in specs], np.float64)[cam]
    lo = -0.5 - BOUNDS_MARGIN_PX
    bad = (u < lo) | (v < lo) | (u > w - 0.5 + BOUNDS_MARGIN_PX) | (v > h - 0.5 + BOUNDS_MARGIN_PX)
    if bad.any():
        i = int(np.argmax(bad))
        s = specs[cam[i]]
        raise ValueError(f"{path}: line {lines[i]}: (u, v) = ({u[i]:g}, {v[i]:g}) lies outside the "
                         f"{s.width}x{s.height} image of camera {s.name!r} (check its width/height in cameras.json)")


def _check_unique(path, specs, cam, s_idx, mk, sample_frames, lines) -> None:
    key = (cam * sample_frames.size + s_idx) * 3 + mk
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if dup.size:
        later, earlier = order[dup + 1], order[dup]
        j = int(np.argmin(later))
        i, i0 = later[j], earlier[j]
        raise ValueError(f"{path}: line {lines[i]}: duplicate row for camera {specs[cam[i]].name!r}, frame "
                         f"{sample_frames[s_idx[i]]}, marker {MARKERS[mk[i]]} (also at line {lines[i0]})")


def write_observations_csv(path, obs: WandObservations, time_s=None) -> None:
    """Write ``obs`` as ``observations.csv`` (``camera,frame,marker,u,v[,time_s]``), atomically.

    One row per finite marker, grouped by camera (in ``obs`` order), then frame, then marker.
    Floats are written with ``repr`` so that :func:`read_observations_csv` reads them back exactly.

    Parameters
    ----------
    path : str or Path
    obs : WandObservations
        ``frames`` are each camera's frame numbers.
    time_s : (n_cams, n_samples) array_like, optional
        Each camera frame's timestamp (s); when given, a ``time_s`` column is written and rows
        are simultaneous by time, not by frame number.

    Raises
    ------
    ValueError
        If ``obs.frames`` are not integers, or ``time_s`` has the wrong shape or is not finite
        where a marker is written.
    """
    frames = np.asarray(obs.frames)
    if frames.size and not np.all(np.isfinite(frames) & (frames == np.round(frames))):
        raise ValueError("obs.frames must be integer frame numbers to write observations.csv")
    frames = frames.astype(np.int64)
    finite = np.all(np.isfinite(obs.uv), axis=-1)
    if time_s is not None:
        time_s = np.asarray(time_s, np.float64)
        if time_s.shape != obs.uv.shape[:2]:
            raise ValueError(f"time_s must have shape (n_cams, n_samples) = {obs.uv.shape[:2]}, got {time_s.shape}")
        if not np.all(np.isfinite(time_s)[finite.any(axis=2)]):
            raise ValueError("time_s must be finite for every camera frame with a marker")
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(OBSERVATION_COLUMNS + (("time_s",) if time_s is not None else ()))
        for c, name in enumerate(obs.camera_names):
            s_idx, m_idx = np.nonzero(finite[c])
            uv = obs.uv[c, s_idx, m_idx]
            columns = [[name] * s_idx.size, frames[s_idx].tolist(), [MARKERS[m] for m in m_idx],
                       uv[:, 0].tolist(), uv[:, 1].tolist()]
            if time_s is not None:
                columns.append(time_s[c, s_idx].tolist())
            writer.writerows(zip(*columns))


SAMPLE_COLUMNS = ("sample", "camera", "marker", "u", "v")
"""Header of ``samples.csv``: the synchronizer's output, one row per (sample, camera, marker)."""


SAMPLE_DECIMALS = 6
"""Decimals of ``samples.csv``'s pixels (``'%.6f'``): 1e-6 px, far below any detector's noise
(0.05-0.3 px). The calibration takes the samples from memory, not from this file."""
WRITE_CHUNK_ROWS = 200_000
"""Rows of ``samples.csv`` formatted at a time (:mod:`wandcal.formats.csv_text`: ~60 bytes a row)."""


def write_samples_csv(path, obs: WandObservations) -> None:
    """Write the matched samples as ``samples.csv`` (``sample,camera,marker,u,v``), atomically.

    ``sample`` is ``obs.frames`` (the frame number under hardware sync, the sample's index in
    time order when cameras were matched by time); rows are grouped by sample, then camera (in
    ``obs`` order), then marker; missing markers have no row. ``u`` and ``v`` are written with
    :data:`SAMPLE_DECIMALS` decimals (``'%.6f'``); the rows are the ``csv`` module's (a camera
    name with a comma, a quote or a line break quoted), formatted a column at a time rather than
    by ``repr`` and the csv module's writer (``wandcal bench scale``'s read_s times it).
    """
    finite = np.isfinite(obs.uv[..., 0]) & np.isfinite(obs.uv[..., 1])  # (n_cams, n_samples, 3)
    s_idx, c_idx, m_idx = np.nonzero(finite.transpose(1, 0, 2))
    uv = obs.uv[c_idx, s_idx, m_idx]
    samples = np.asarray(obs.frames)[s_idx]
    quoted = io.StringIO()
    writer = csv.writer(quoted, lineterminator="")
    pairs = []
    for name in obs.camera_names:
        for m in MARKERS:
            quoted.seek(0)
            quoted.truncate()
            writer.writerow([name, m])
            pairs.append(quoted.getvalue().encode())
    table = bytes_text(pairs)
    integral = np.issubdtype(samples.dtype, np.integer)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write((",".join(SAMPLE_COLUMNS) + "\n").encode())
        for a in range(0, s_idx.size, WRITE_CHUNK_ROWS):
            b = min(a + WRITE_CHUNK_ROWS, s_idx.size)
            k = c_idx[a:b] * len(MARKERS) + m_idx[a:b]
            sample = int_text(samples[a:b]) if integral else bytes_text(str(x).encode() for x in samples[a:b].tolist())
            f.write(join_rows([sample, (table[0][k], table[1][k]), fixed_text(uv[a:b, 0], SAMPLE_DECIMALS),
                               fixed_text(uv[a:b, 1], SAMPLE_DECIMALS)]))
