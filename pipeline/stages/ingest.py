"""Ingest: find the cameras of a frames folder and read their frames (DESIGN.md, Files).

A frames folder holds one sub-folder per camera, ``DIR/<camera>/<frame>.<png|jpg|jpeg|tif|tiff|bmp>``
(the frame number is the last run of digits in the file name, sorted numerically), or one video
per camera, ``DIR/<camera>.<mp4|avi|mkv|mov>`` (frames numbered 0, 1, ... in decode order).
Optional timestamps: ``DIR/<camera>/timestamps.csv`` for a folder, ``DIR/<camera>.timestamps.csv``
for a video, both with the columns ``frame,time_s``; for a video, the rows in increasing frame
order describe its decoded frames in turn, so frame numbers survive dropped frames.

Problems are kept apart by how far they reach:

* the folder itself is missing or holds no camera -> :class:`ValueError` (the caller exits 2);
* input that cannot be what the user meant, a video OpenCV cannot decode (not a video, truncated,
  damaged, or a codec this OpenCV build lacks: the message says which it can tell, with the
  codec's name where the file gives it) and time stamps that go backwards (in a timestamps file
  or a video's container) -> :class:`InputError` (a ValueError: the caller exits 2), naming the
  file (and the frame);
* one camera is unusable (empty folder, two files with one frame number, a malformed
  timestamps.csv or one with two frames at one time) -> the camera is listed in
  :attr:`Session.problems` with the reason, and the other cameras still run;
* one frame is unreadable (zero bytes, not an image, a corrupt file) -> it is skipped and counted
  by the reader (:func:`read_frame` returns ``None`` and says why).

A video's frames carry the container's time stamps (``CAP_PROP_POS_MSEC``, a variable frame
rate's included), used as the frame times where no timestamps file is given
(:func:`iter_video_frames`).

Folders named :data:`NOT_CAMERAS` (the renderer's ``ground_truth`` and ``origin`` capture) and
hidden entries are never cameras. Nothing here decodes more than the frame it is asked for: the
detection workers each read their own frames.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from wandcal.calib.observations import natural_key
from wandcal.formats.files import csv_reader, frame_number

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "NOT_CAMERAS", "CameraSource", "InputError", "Session", "frame_of_file",
           "is_camera_entry",
           "discover_session", "read_frame", "iter_video_frames", "read_timestamps_csv"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
NOT_CAMERAS = ("ground_truth", "origin")
"""Sub-folders of a frames folder that are never cameras (the renderer's ground truth, the
origin-triangle capture)."""
TIMESTAMPS = "timestamps.csv"
_DIGITS = re.compile(r"(\d+)")


class InputError(ValueError):
    """Bad input that stops the whole run (exit 2), not only its camera: a video OpenCV cannot
    decode, time stamps that go backwards. The message names the file (and the frame)."""


@dataclass(frozen=True, eq=False)
class CameraSource:
    """Where one camera's frames come from.

    Attributes
    ----------
    name : str
        Camera name (folder name or video file stem).
    kind : str
        ``"images"`` or ``"video"``.
    path : Path
        The camera folder or the video file.
    frames : (n,) int64
        Frame numbers in increasing order (images only; empty for a video until it is decoded).
    files : tuple of Path
        The image file of each frame (images only).
    time_s : (n,) float64 or None
        Timestamps per frame from the timestamps file (images), or the whole ``frame -> time_s``
        table for a video as a ``(m, 2)`` array; None without a timestamps file.
    ignored : tuple of str
        Files in the camera folder that are not frames (named so the user sees them).
    """

    name: str
    kind: str
    path: Path
    frames: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    files: tuple = ()
    time_s: np.ndarray | None = None
    ignored: tuple = ()


@dataclass(frozen=True, eq=False)
class Session:
    """The cameras of a frames folder: usable ``cameras`` and, per unusable one, ``problems``
    (camera name -> one-line reason)."""

    folder: Path
    cameras: tuple
    problems: dict


def frame_of_file(name: str) -> int | None:
    """The frame number of an image file's name (the last run of digits of its stem), or None for
    a name that is not a frame: hidden, not one of :data:`IMAGE_SUFFIXES`, or without digits."""
    stem, dot, ext = name.rpartition(".")
    if name.startswith(".") or not dot or f".{ext.lower()}" not in IMAGE_SUFFIXES:
        return None
    runs = _DIGITS.findall(stem)
    return int(runs[-1]) if runs else None


def read_timestamps_csv(path: Path) -> dict:
    """``{frame: time_s}`` from a ``frame,time_s`` CSV.

    Raises
    ------
    ValueError
        Naming the file and 1-based line: missing columns, a non-integer frame, a time that is
        not a finite number, a frame listed twice.
    """
    out = {}
    with csv_reader(path) as reader:
        header = [h.strip() for h in (next(reader, None) or [])]
        if "frame" not in header or "time_s" not in header:
            raise ValueError(f"{path}: line 1: expected the columns frame,time_s, got {','.join(header)!r}")
        i_f, i_t = header.index("frame"), header.index("time_s")
        for row in reader:
            if not any(x.strip() for x in row):
                continue
            where = f"{path}: line {reader.line_num}"
            if i_f >= len(row):
                raise ValueError(f"{where}: frame must be an integer, got {row!r}")
            frame = frame_number(where, row[i_f])
            try:
                t = float(row[i_t])
            except (ValueError, IndexError):
                t = math.nan
            if not math.isfinite(t):
                raise ValueError(f"{where}: time_s must be a finite number, got {row!r}")
            if frame in out:
                raise ValueError(f"{where}: frame {frame} listed twice")
            out[frame] = t
    return out


def _check_increasing(path: Path, frames: np.ndarray, time_s: np.ndarray) -> None:
    """A camera's times must increase with its frame numbers (a clock that runs backwards, or
    stands still between two frames, is not a clock a frame can be matched with): backwards is
    :class:`InputError` (the run stops), standing still a ValueError (the camera is left out)."""
    step = np.diff(time_s)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        back = np.flatnonzero(step < 0)
        k = int(back[0] if back.size else bad[0])
        error = InputError if back.size else ValueError
        raise error(f"{path}: time_s must increase with the frame number, but frame {frames[k + 1]} is at "
                    f"{time_s[k + 1]:.6g} s and frame {frames[k]} at {time_s[k]:.6g} s "
                    f"({'it goes backwards' if back.size else 'they are equal'}; {bad.size} such step(s))")


def _image_camera(folder: Path) -> CameraSource:
    """A camera folder's frames; ValueError (one line, naming the camera) if it is unusable."""
    by_frame, ignored = {}, []
    with os.scandir(folder) as entries:  # names and file types in one pass (no stat per file)
        entries = sorted(entries, key=lambda e: natural_key(e.name))
    for e in entries:
        name = e.name
        if name.startswith(".") or name == TIMESTAMPS:
            continue
        number = frame_of_file(name) if e.is_file() else None
        if number is None:
            ignored.append(name)
            continue
        if number in by_frame:
            raise ValueError(f"camera {folder.name!r}: {by_frame[number].name} and {name} both have frame "
                             f"number {number}")
        by_frame[number] = folder / name
    if ignored:
        log.warning("camera %r: ignored %d file(s) that are not frames: %s", folder.name, len(ignored),
                    ", ".join(ignored[:5]) + (", ..." if len(ignored) > 5 else ""))
    if not by_frame:
        raise ValueError(f"camera {folder.name!r}: folder {folder} holds no frames "
                         f"({'/'.join(s[1:] for s in IMAGE_SUFFIXES)} files with a frame number in the name)")
    frames = np.array(sorted(by_frame), dtype=np.int64)
    time_s = None
    if (folder / TIMESTAMPS).is_file():
        table = read_timestamps_csv(folder / TIMESTAMPS)
        missing = [f for f in frames if f not in table]
        if missing:
            raise ValueError(f"{folder / TIMESTAMPS}: no time for frame {missing[0]} "
                             f"({len(missing)} frame(s) of camera {folder.name!r} missing)")
        time_s = np.array([table[f] for f in frames], dtype=np.float64)
        _check_increasing(folder / TIMESTAMPS, frames, time_s)
    return CameraSource(folder.name, "images", folder, frames, tuple(by_frame[f] for f in frames), time_s,
                        tuple(ignored))


def _video_camera(path: Path) -> CameraSource:
    stamps = path.with_name(path.stem + ".timestamps.csv")
    table = None
    if stamps.is_file():
        t = read_timestamps_csv(stamps)
        table = np.array(sorted(t.items()), dtype=np.float64).reshape(-1, 2)
        _check_increasing(stamps, table[:, 0].astype(np.int64), table[:, 1])
    if path.stat().st_size == 0:
        raise InputError(f"camera {path.stem!r}: video {path} is empty (0 bytes)")
    with _quiet_opencv():  # its own error lines would come before the one that names the file
        cap = cv2.VideoCapture(str(path))
        try:  # opening and decoding one frame is cheap: a video that cannot be decoded is named before any work
            opened = cap.isOpened()
            decoded = opened and cap.read()[0]
            fourcc = _fourcc(cap) if opened else None
        finally:
            cap.release()
    if not decoded:
        raise InputError(f"camera {path.stem!r}: OpenCV cannot decode video {path}: " + _why_undecodable(path, opened,
                                                                                                      fourcc))
    return CameraSource(path.stem, "video", path, time_s=table)


@contextlib.contextmanager
def _quiet_opencv():
    """OpenCV's log silenced within the block (restored after)."""
    logging_ = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging_ is None:
        yield
        return
    level = logging_.getLogLevel()
    logging_.setLogLevel(logging_.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging_.setLogLevel(level)


def _fourcc(cap) -> str | None:
    """The four-character code of an open capture's codec, or None where OpenCV gives none."""
    code = int(cap.get(cv2.CAP_PROP_FOURCC) or 0)
    text = code.to_bytes(4, "little").decode("latin-1") if 0 < code < 2 ** 32 else ""
    return text if text.isprintable() and text.strip() else None


_CODEC_IN_HEADER = {"MP4/MOV": re.compile(rb"stsd.{8}(.{4})", re.S), "AVI": re.compile(rb"strf.{20}(.{4})", re.S),
                    "Matroska": re.compile(rb"\x86[\x81-\xa0]([VA]_[A-Za-z0-9_/.-]{1,30})")}


def _container(head: bytes) -> str | None:
    """The container a file's first bytes announce (MP4/MOV, AVI, Matroska), or None."""
    if head[4:8] in (b"ftyp", b"moov", b"mdat", b"wide", b"free", b"skip"):
        return "MP4/MOV"
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "AVI"
    if head[:4] == b"\x1a\x45\xdf\xa3":
        return "Matroska"
    return None


def _why_undecodable(path: Path, opened: bool, fourcc: str | None) -> str:
    """Why a video gives no frame, as far as its first 64 KiB tell: not a video at all, or a
    container whose codec (named where the header or OpenCV gives it) this OpenCV cannot decode,
    or a truncated or damaged file."""
    with open(path, "rb") as f:
        head = f.read(65536)
    kind = _container(head)
    if kind is None:
        return "its first bytes are not an MP4/MOV, AVI or Matroska header (not a video, or damaged)"
    if fourcc is None:
        m = _CODEC_IN_HEADER[kind].search(head)
        name = m.group(1).decode("latin-1") if m else ""
        fourcc = name if name.isprintable() and name.strip() else None
    codec = f"codec {fourcc!r}" if fourcc else "codec"
    return (f"a {kind} file {'that OpenCV opens but' if opened else 'that OpenCV cannot open, or'} decodes no "
            f"frame of: its {codec} could not be decoded (one this OpenCV build lacks), or the file is truncated or "
            "damaged")


def is_camera_entry(path: Path) -> bool:
    """True for an entry of a frames folder that is a camera: a sub-folder (not hidden, not one of
    :data:`NOT_CAMERAS`) or a video file."""
    if path.name.startswith(".") or path.name in NOT_CAMERAS:
        return False
    return path.is_dir() or (path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES)


def discover_session(folder) -> Session:
    """The cameras of a frames folder.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    Session
        Usable cameras in natural name order, and the unusable ones with their reasons.

    Raises
    ------
    ValueError
        The folder is missing, is a file, or holds no camera at all (then the message lists what
        it found), or a camera appears both as a folder and as a video.
    """
    folder = Path(folder)
    if not folder.exists():
        raise ValueError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise ValueError(f"{folder}: expected a frames folder (one sub-folder or video per camera)")
    cameras, problems = {}, {}
    for p in sorted(folder.iterdir(), key=lambda q: natural_key(q.name)):
        if not is_camera_entry(p):
            continue
        is_video = p.is_file()
        name = p.stem if is_video else p.name
        if name in cameras or name in problems:
            raise ValueError(f"{folder}: camera {name!r} appears twice (a folder and a video?)")
        try:
            cameras[name] = _video_camera(p) if is_video else _image_camera(p)
        except InputError:
            raise
        except ValueError as e:
            problems[name] = " ".join(str(e).split())
            log.warning("%s", problems[name])
    if not cameras and not problems:
        raise ValueError(f"{folder}: no camera folders or videos (expected {folder}/<camera>/<frame>.png "
                         f"or {folder}/<camera>.mp4)")
    if not cameras:
        raise ValueError(f"{folder}: no usable camera: " + "; ".join(problems.values()))
    return Session(folder, tuple(cameras.values()), problems)


def read_frame(path) -> tuple[np.ndarray | None, str]:
    """Decode one image file as stored (8/16-bit, grey or colour).

    Returns
    -------
    image : ndarray or None
        None when the file cannot be used.
    reason : str
        Empty on success, else why (``"zero-byte file"``, ``"not a readable image"``, ...).
    """
    try:
        data = Path(path).read_bytes()  # one open and read (np.fromfile and a stat first cost 30 us more a frame)
    except OSError as e:
        return None, f"unreadable ({e.strerror or e})"
    if not data:
        return None, "zero-byte file"
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        return None, "not a readable image"
    if image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    return image, ""


def iter_video_frames(path, with_times: bool = False):
    """Yield ``(frame_number, image)`` for every decodable frame of a video, in order; with
    ``with_times``, ``(frame_number, image, time_s)`` with the container's time stamp of the frame
    (``CAP_PROP_POS_MSEC`` after reading it; NaN where the container gives none).

    Raises
    ------
    ValueError
        If OpenCV cannot open the video (naming the file).
    InputError
        The container's time stamps go backwards (naming the file and frame).
    """
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"{path}: OpenCV cannot open this video")
    try:
        claimed = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        k, last = 0, -math.inf
        while True:
            ok, image = cap.read()
            if not ok:
                break
            if not with_times:
                yield k, image
            else:
                ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = ms / 1000.0 if math.isfinite(ms) and ms >= 0 and (ms > 0 or k == 0) else math.nan
                if t < last:
                    raise InputError(f"{path}: the container's time stamps go backwards at frame {k}: {ms:.3f} ms, "
                                     f"after {1000.0 * last:.3f} ms at frame {k - 1}")
                last = t if math.isfinite(t) else last
                yield k, image, t
            k += 1
        if math.isfinite(claimed) and claimed > k:
            log.warning("%s: the container says %d frames, %d could be decoded (a truncated or damaged file?); "
                        "the %d decoded are used", path, int(claimed), k, k)
    finally:
        cap.release()
