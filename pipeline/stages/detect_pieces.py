"""Resumable detection: the detect stage's work committed in pieces as it is done.

Each finished task of the detect stage (a chunk of one camera's image frames,
:func:`wandcal.stages.detect.task_frames`, or one camera's whole video) is saved as soon as its
result comes in, atomically (:mod:`wandcal.formats.atomic`), as
``WORK/.detect/<fingerprint>/<camera>.<first>-<last>.npz``. A run that finds pieces of its own
fingerprint takes their frames' blobs from them and detects only the other frames, so a killed,
crashed or interrupted detection resumes with at most the tasks that were in flight redone (one
with ``--jobs 1``, up to N with ``--jobs N``). Its files are the same, byte for byte, as an
uninterrupted run's: a piece holds exactly what its task returned, and a camera's results are
merged in frame order whatever tasks they came from (as with ``--jobs 2``, whose tasks are
smaller). A video is one task: it resumes whole or not at all.

The fingerprint (:func:`piece_fingerprint`) is the session's
(:func:`wandcal.stages.detect.session_fingerprint`: every frame file's name, size and
modification time, the code) with the blob detector's settings only: a piece holds blobs, which
the wand's ratio and the identification settings do not change, so a run resumed with another
``--wand`` still reuses them, while a changed frame file, blob setting or code never does.

A piece is a NumPy archive read with ``allow_pickle=False``: member ``entry`` is UTF-8 JSON
``{"format", "fingerprint", "camera", "kind", "bad", "duplicates"}`` (``bad``: the unreadable
frames as ``[frame, file, reason]``; ``duplicates``: a video's frames dropped as repeats); ``frames`` (n,) int64 are the readable frames, ``shapes`` (n, 2)
int64 their (height, width), ``counts`` (n,) int64 their numbers of blobs, ``blobs``
(sum of counts, 4) float64 the blobs in frame order, ``n_elongated`` (n,) int64 and ``elongated``
(sum of those, 6) float64 the frames' fused markers and long streaks
(:func:`wandcal.detectors.blob_shapes.elongated_blobs`), ``time_s`` (n,) float64 a video's
container time stamps (absent for image frames). A piece that cannot be read or does not fit
the session (truncated by a kill or a full disk, damaged, a camera or frame the session does not
have, frames another piece already gave) is not trusted: it is removed (a warning says why) and
its frames are detected again; never an error.

Once the detection's files are written the pieces are removed, those of other fingerprints with
them: ``blobs.csv`` holds the same blobs, and keeping them would double the work folder's size.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import shutil
from pathlib import Path

import numpy as np

from wandcal.detectors.blob_shapes import ELONGATED_COLUMNS, no_elongated
from wandcal.formats.atomic import remove_stale_temporaries, write_bytes_atomic

__all__ = ["PIECES_DIR", "PIECE_FORMAT", "PieceStore", "piece_fingerprint", "uncovered_runs"]

log = logging.getLogger(__name__)

PIECES_DIR = ".detect"
"""Sub-folder of the work folder holding the pieces, one folder per fingerprint."""
PIECE_FORMAT = "wandcal-detect-piece/1"
_ENTRY = "entry"


def piece_fingerprint(session, config) -> str:
    """The fingerprint of ``session``'s blobs with ``config``'s blob settings
    (:class:`wandcal.stages.detect.DetectConfig`): the session's frame files and the code as
    :func:`wandcal.stages.detect.session_fingerprint` hashes them, the other settings left at
    their defaults (they do not change a blob)."""
    from wandcal.stages.detect import DetectConfig, session_fingerprint

    return session_fingerprint(session, DetectConfig(blobs=config.blobs), None)


def uncovered_runs(cam, pieces) -> list:
    """The runs of ``cam``'s image frames that no piece in ``pieces`` (task results of ``cam``)
    holds, each as a :class:`wandcal.stages.ingest.CameraSource` with those frames and files; the
    frames a task was cut from start at a run's first frame, so that the chunks of a resumed run
    are those of the run it resumes."""
    if not pieces:
        return [cam]
    covered = np.zeros(cam.frames.size, bool)
    for r in pieces:
        done = np.concatenate([r.frames, np.array([b[0] for b in r.bad], np.int64)])
        covered[np.searchsorted(cam.frames, done)] = True
    runs, k, n = [], 0, cam.frames.size
    while k < n:
        if covered[k]:
            k += 1
            continue
        end = k
        while end < n and not covered[end]:
            end += 1
        runs.append(dataclasses.replace(cam, frames=cam.frames[k:end], files=tuple(cam.files[k:end])))
        k = end
    return runs


class PieceStore:
    """The pieces of one detection: ``WORK/.detect/<fingerprint>/``.

    Parameters
    ----------
    work : Path
        The work folder (its lock held by the caller, :func:`wandcal.formats.lock.folder_lock`).
    fingerprint : str
        :func:`piece_fingerprint` of the session and settings.
    """

    def __init__(self, work: Path, fingerprint: str):
        self.root = Path(work) / PIECES_DIR
        self.folder = self.root / fingerprint
        self.fingerprint = fingerprint
        self.n_saved = 0
        self._failed = False

    def load(self, cameras) -> dict:
        """``{camera: [task result]}`` of the pieces that fit ``cameras`` (the session's
        :class:`wandcal.stages.ingest.CameraSource`), their frames not overlapping; the others are
        removed."""
        if not self.folder.is_dir():
            return {}
        remove_stale_temporaries(self.folder)  # pieces a killed run was writing
        by_name = {c.name: c for c in cameras}
        found, taken = {}, {}
        for path in sorted(self.folder.glob("*.npz")):
            if path.name.startswith("."):
                continue
            try:
                r = self._read(path, by_name)
            except Exception as e:  # a damaged or foreign piece: detect its frames again, never fail
                log.warning("%s: not reused (%s: %s): its frames are detected again", path, type(e).__name__, e)
                path.unlink(missing_ok=True)
                continue
            done = set(r.frames.tolist()) | {b[0] for b in r.bad}
            seen = taken.setdefault(r.camera, set())
            if done & seen:
                continue  # another piece gave these frames (a run with other task sizes)
            seen |= done
            found.setdefault(r.camera, []).append(r)
        return found

    def _read(self, path: Path, cameras: dict):
        """One piece as a task result; ValueError (or another error) when it is not to be trusted."""
        from wandcal.stages.detect import _ChunkResult

        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}  # reads every member in full: a damaged one fails its CRC
        if set(arrays) - {"time_s"} != {_ENTRY, "frames", "shapes", "counts", "blobs", "n_elongated", "elongated"}:
            raise ValueError(f"members {sorted(arrays)}")
        raw = arrays[_ENTRY]
        if not (raw.dtype == np.uint8 and raw.ndim == 1):
            raise ValueError("no entry")
        entry = json.loads(raw.tobytes().decode("utf-8"))
        if not (type(entry) is dict and set(entry) == {"format", "fingerprint", "camera", "kind", "bad", "duplicates"}):
            raise ValueError("not a piece entry")
        if entry["format"] != PIECE_FORMAT or entry["fingerprint"] != self.fingerprint:
            raise ValueError("another format or fingerprint")
        cam = cameras.get(entry["camera"]) if isinstance(entry["camera"], str) else None
        if cam is None or entry["kind"] != cam.kind:
            raise ValueError(f"camera {entry['camera']!r} is not in the session")
        frames, shapes, counts, blobs = (arrays[k] for k in ("frames", "shapes", "counts", "blobs"))
        n_odd, odd = arrays["n_elongated"], arrays["elongated"]
        n = frames.shape[0] if frames.ndim == 1 else -1
        if not (frames.dtype == shapes.dtype == counts.dtype == n_odd.dtype == np.int64
                and blobs.dtype == odd.dtype == np.float64
                and shapes.shape == (n, 2) and counts.shape == (n,) and blobs.ndim == 2 and blobs.shape[1] == 4
                and np.all(counts >= 0) and int(counts.sum()) == blobs.shape[0] and np.all(shapes > 0)
                and n_odd.shape == (n,) and np.all(n_odd >= 0) and odd.ndim == 2 and odd.shape[1] == len(ELONGATED_COLUMNS)
                and int(n_odd.sum()) == odd.shape[0]):
            raise ValueError("arrays of inconsistent shapes or types")
        time_s = arrays.get("time_s")
        if (time_s is not None) != (cam.kind == "video") or (time_s is not None and not (
                time_s.dtype == np.float64 and time_s.shape == (n,))):
            raise ValueError("time stamps of inconsistent shape or type")
        duplicates = entry["duplicates"]
        if not (isinstance(duplicates, list) and all(type(f) is int for f in duplicates)):
            raise ValueError("duplicates list")
        bad = entry["bad"]
        if not (isinstance(bad, list) and all(isinstance(b, list) and len(b) == 3 and type(b[0]) is int
                                              and isinstance(b[1], str) and isinstance(b[2], str) for b in bad)):
            raise ValueError("bad frames list")
        done = np.concatenate([frames, np.array([b[0] for b in bad], np.int64)])
        if done.size == 0 or np.unique(done).size != done.size or np.any(np.diff(frames) <= 0):
            raise ValueError("no frames, or frames repeated or out of order")
        if cam.kind == "images":
            idx = np.searchsorted(cam.frames, done)
            if np.any(idx >= cam.frames.size) or np.any(cam.frames[np.minimum(idx, cam.frames.size - 1)] != done):
                raise ValueError(f"frames camera {cam.name!r} does not have")
            if any(cam.files[int(i)].name != b[1] for i, b in zip(idx[n:], bad)):
                raise ValueError("an unreadable frame's file is not the camera's")
        split = np.cumsum(counts)[:-1] if n else []
        split_odd = np.cumsum(n_odd)[:-1] if n else []
        return _ChunkResult(cam.name, frames, shapes, tuple(np.split(blobs, split)) if n else (),
                            tuple((int(f), str(fl), str(w)) for f, fl, w in bad),
                            tuple(np.split(odd, split_odd)) if n else (), time_s, tuple(duplicates))

    def save(self, r, kind: str) -> None:
        """Write the task result ``r`` of a ``kind`` camera ("images" or "video") as a piece; a
        failure to write is a warning (the detection goes on, it would only not resume)."""
        bad = [[int(f), str(fl), str(w)] for f, fl, w in r.bad]
        done = [*r.frames.tolist(), *(b[0] for b in bad)]
        if not done or self._failed:
            return
        entry = {"format": PIECE_FORMAT, "fingerprint": self.fingerprint, "camera": r.camera, "kind": kind,
                 "bad": bad, "duplicates": [int(f) for f in r.duplicates]}
        blobs = np.concatenate([np.asarray(b, np.float64).reshape(-1, 4) for b in r.blobs]) if r.blobs \
            else np.zeros((0, 4))
        odd = r.elongated or (no_elongated(),) * len(r.blobs)
        elongated = np.concatenate([np.asarray(e, np.float64).reshape(-1, len(ELONGATED_COLUMNS)) for e in odd]) \
            if odd else no_elongated()
        buf = io.BytesIO()
        np.savez(buf, **{_ENTRY: np.frombuffer(json.dumps(entry, ensure_ascii=False).encode("utf-8"), np.uint8)},
                 frames=np.asarray(r.frames, np.int64), shapes=np.asarray(r.shapes, np.int64).reshape(-1, 2),
                 counts=np.array([len(b) for b in r.blobs], np.int64), blobs=blobs,
                 n_elongated=np.array([len(e) for e in odd], np.int64), elongated=elongated,
                 **({} if r.time_s is None else {"time_s": np.asarray(r.time_s, np.float64)}))
        name = f"{r.camera}.video.npz" if kind == "video" else f"{r.camera}.{min(done)}-{max(done)}.npz"
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(self.folder / name, buf.getvalue(), sync=False)  # checked when read: no fsync
        except OSError as e:
            self._failed = True
            log.warning("%s: the detection's pieces cannot be saved (%s): it goes on, but would start over if "
                        "interrupted", self.folder, e)
            return
        self.n_saved += 1

    def clear(self) -> None:
        """Remove every piece, of every fingerprint (the detection's files are written)."""
        shutil.rmtree(self.root, ignore_errors=True)
