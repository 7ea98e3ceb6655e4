"""The detect stage's tasks, run in the worker processes: decode some frames of one camera and find
their blobs and elongated blobs (:mod:`wandcal.stages.detect`).

A task's result (:class:`_ChunkResult`) holds only small arrays (blobs, fused markers and long
streaks: :mod:`wandcal.detectors.blob_shapes`, a video's time stamps and repeated frames), which
is all that travels between the processes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.detectors.blob_shapes import elongated_blobs
from wandcal.detectors.blobs import BlobConfig, detect_blobs
from wandcal.stages.ingest import CameraSource, iter_video_frames, read_frame

__all__ = ["REPEAT_MAX_DN", "REPEAT_MEAN_DN", "detect_camera", "detect_camera_chunk", "detect_video", "is_repeat",
           "known_chunk"]


@dataclass(frozen=True, eq=False)
class _ChunkResult:
    """Blobs of some frames of one camera: ``frames`` (n,), ``shapes`` (n, 2) as (height, width),
    ``blobs`` n arrays (k_i, 4); unreadable frames are in ``bad`` as (frame, file, reason);
    ``elongated`` n arrays (m_i, 6) of fused markers and long streaks
    (:func:`wandcal.detectors.blob_shapes.elongated_blobs`), empty when not known; a video's
    ``time_s`` (n,) the container's time stamps (NaN where none) and ``duplicates`` the frames
    dropped as repeats of the frame before them (None and empty for image frames)."""

    camera: str
    frames: np.ndarray
    shapes: np.ndarray
    blobs: tuple
    bad: tuple
    elongated: tuple = ()
    time_s: np.ndarray | None = None
    duplicates: tuple = ()


def _detect_frames(camera: str, items, blob_config: BlobConfig) -> _ChunkResult:
    """Detect blobs in ``(frame, image or None, file name, why unreadable)`` items of one camera;
    an image the detector refuses counts as unreadable too."""
    out_frames, shapes, blobs, bad, elongated = [], [], [], [], []
    for frame, image, name, why in items:
        if image is not None:
            try:
                found = detect_blobs(image, blob_config)
                odd = elongated_blobs(image, found, blob_config)
            except ValueError as e:
                image, why = None, " ".join(str(e).split())
        if image is None:
            bad.append((int(frame), name, why))
            continue
        out_frames.append(int(frame))
        shapes.append(image.shape[:2])
        blobs.append(found)
        elongated.append(odd)
    return _ChunkResult(camera, np.array(out_frames, np.int64), np.array(shapes, np.int64).reshape(-1, 2),
                        tuple(blobs), tuple(bad), tuple(elongated))


def _read_named(frame: int, path) -> tuple:
    image, why = read_frame(path)
    return frame, image, Path(path).name, why


def detect_camera_chunk(camera: str, frames, files, blob_config: BlobConfig) -> _ChunkResult:
    """Decode and detect some image frames of one camera (run in a worker process).

    Parameters
    ----------
    camera : str
    frames : sequence of int
    files : sequence of Path
        The image file of each frame.
    blob_config : BlobConfig

    Returns
    -------
    _ChunkResult
        The readable frames with their blobs; the unreadable ones listed with the reason.
    """
    return _detect_frames(camera, (_read_named(f, p) for f, p in zip(frames, files)), blob_config)


def detect_video(camera: str, path, blob_config: BlobConfig) -> _ChunkResult:
    """Decode and detect every frame of one camera's video (run in a worker process); frames are
    numbered in decode order, with the container's time stamps. A frame that repeats the one
    before it (:func:`is_repeat`: a recorder that repeats a frame to keep its rate) is dropped and
    listed in ``duplicates``: its image is the earlier frame's, taken at the earlier time."""
    name = Path(path).name
    times, duplicates = {}, []

    def items():
        previous = None
        for f, image, t in iter_video_frames(path, with_times=True):
            if is_repeat(image, previous):
                duplicates.append(int(f))
                continue
            previous = image
            times[int(f)] = t
            yield f, image, name, ""

    r = _detect_frames(camera, items(), blob_config)
    return dataclasses.replace(r, time_s=np.array([times[f] for f in r.frames.tolist()], np.float64),
                               duplicates=tuple(duplicates))


REPEAT_MAX_DN = 8.0
"""A video frame repeats the one before it when no pixel differs from it by more than this (DN of
an 8-bit frame; times 257 for 16 bits)...; a repeat re-encoded by a lossy codec is not bit-identical:
measured 5-6 DN at most (mean 0.006-0.022) for repeats in an MPEG-4 ('mp4v') video of a moving LED,
whose other consecutive frames differ by 199-209 DN at most (mean 0.60-0.74; ``tests/pipeline/test_video_input.py``)."""
REPEAT_MEAN_DN = 0.1
"""...and the mean difference is at most this (DN of an 8-bit frame)."""


def is_repeat(image: np.ndarray, previous: np.ndarray | None) -> bool:
    """Whether a decoded video frame repeats ``previous`` (:data:`REPEAT_MAX_DN`, :data:`REPEAT_MEAN_DN`)."""
    import cv2

    if previous is None or image.shape != previous.shape or image.dtype != previous.dtype:
        return False
    scale = 257.0 if image.dtype == np.uint16 else 1.0
    diff = cv2.absdiff(image, previous).reshape(image.shape[0], -1)
    return cv2.minMaxLoc(diff)[1] <= REPEAT_MAX_DN * scale and float(cv2.mean(diff)[0]) <= REPEAT_MEAN_DN * scale


def detect_camera(cam: CameraSource, blob_config: BlobConfig) -> _ChunkResult:
    """All frames of one camera, images or video, in this process."""
    if cam.kind == "video":
        return detect_video(cam.name, cam.path, blob_config)
    return detect_camera_chunk(cam.name, cam.frames, cam.files, blob_config)


def known_chunk(camera: str, frames, shapes, blobs, elongated=None) -> _ChunkResult:
    """Blobs (and elongated blobs) found before, by the same detector (``wandcal detect --watch``),
    as a task's result."""
    return _ChunkResult(camera, np.asarray(frames, np.int64), np.asarray(shapes, np.int64).reshape(-1, 2),
                        tuple(blobs), (), tuple(elongated) if elongated is not None else ())
