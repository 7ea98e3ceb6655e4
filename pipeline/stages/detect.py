"""The detect stage: a frames folder in; ``blobs.csv``, ``observations.csv`` and ``cameras.json`` out.

``run_detect`` finds the cameras (:mod:`wandcal.stages.ingest`), runs the blob detector
(:func:`wandcal.detectors.blobs.detect_blobs`) over every frame in worker processes — each worker decodes
its own frames, so only the small blob arrays travel between processes — then, per camera,
sets static distractors aside and identifies the wand (:func:`wandcal.detectors.ordering.identify_camera`,
the same code that orders a user's ``blobs.csv``), in this process, each camera as soon as its
frames are in. It writes, atomically, into the work folder::

    blobs.csv           camera,frame,time_s,u,v,area,peak   every blob of every readable frame
    observations.csv    camera,frame,marker,u,v[,time_s]    the identified wand (A, B, C; a
                        2-marker wand's ends A and C, labelled alike in every camera; a
                        single LED's A)
    cameras.json        {"<camera>": {"width", "height", "n_frames", ...}}
    detect_report.json  per camera counts (frames, unreadable frames, blobs, static blobs, wand
                        frames, skipped frames by reason; a 2-marker wand's ``ends``), the
                        problems, b_fraction (null for a 2-marker wand, whose ``ends`` says how
                        they were labelled: :mod:`wandcal.stages.ends`), timing; a single
                        LED's ``object`` ("led") and ``object_source`` ("given" with
                        ``--object led``, "inferred" from the frames: no wand's ratio could be
                        estimated and the frames show one blob, :func:`wandcal.detectors.ordering.infer_led`)

``detect_report.json`` is written last: a work folder without it holds no finished detection.
Each finished task's blobs are saved as they come in (``WORK/.detect/``, :mod:`wandcal.stages.detect_pieces`):
a killed or interrupted detection resumes from them, detecting only the frames they lack.
A camera that cannot be used (empty folder, mixed resolutions, every frame unreadable) is named
in the report and left out; the others still run. An unreadable frame is skipped and counted.
A frame whose wand passes by a fused pair of markers or a long streak
(:mod:`wandcal.detectors.blob_shapes`, found by the workers with the blobs) is skipped for that
camera, its reason ``"fused"`` or ``"streak"``; never measured.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wandcal.calib.checks import check_instance, check_int
from wandcal.calib.camera import Wand
from wandcal.calib.observations import WandObservations
from wandcal.detectors.blob_shapes import no_elongated, untrusted_frames
from wandcal.detectors.blobs import NATIVE, BlobConfig
from wandcal.detectors.wand import WandConfig
from wandcal.formats.atomic import atomic_open, remove_stale_temporaries, write_bytes_atomic, write_json_atomic
from wandcal.detectors.ordering import BlobFrames, OrderingResult, WandOrdering
from wandcal.executors import detection_executor, exit_with_parent, import_in_background
from wandcal.stages.detect_pieces import PieceStore, piece_fingerprint, uncovered_runs
from wandcal.stages.detect_summary import format_detect_summary
from wandcal.stages.detect_tasks import _ChunkResult, detect_camera, detect_camera_chunk, detect_video, known_chunk
from wandcal.stages.ingest import CameraSource, discover_session
from wandcal.formats.json_io import write_observations_csv
from wandcal.progress import Progress

__all__ = ["DetectConfig", "run_detect", "session_fingerprint", "detect_camera", "detect_camera_chunk", "detect_video",
           "worker_init", "one_opencv_thread", "process_pool", "task_frames", "format_detect_summary",
           "DETECT_REPORT"]

log = logging.getLogger(__name__)

DETECT_REPORT = "detect_report.json"
DETECT_FORMAT = "wandcal-detect/1"
MAX_LISTED_BAD_FRAMES = 20
"""Unreadable frames named per camera in the report (all are counted)."""
TASKS_PER_JOB = 16
"""With several workers, image frames are cut into at least this many tasks per worker (:func:`task_frames`)."""
MIN_TASK_FRAMES = 8
"""...of at least this many frames each (a task's own cost is about a millisecond)."""


@dataclass(frozen=True)
class DetectConfig:
    """Settings of the detect stage.

    Attributes
    ----------
    blobs : BlobConfig
        Blob detector settings (:class:`wandcal.detectors.blobs.BlobConfig`).
    wand : WandConfig
        Wand identification settings, static distractors included (:class:`wandcal.detectors.wand.WandConfig`).
    chunk_frames : int
        Frames per worker task at most, default 64; with several workers the tasks are smaller
        (:func:`task_frames`).
    """

    blobs: BlobConfig = field(default_factory=BlobConfig)
    wand: WandConfig = field(default_factory=WandConfig)
    chunk_frames: int = 64

    def __post_init__(self):
        check_instance(self.blobs, BlobConfig, "blobs")
        check_instance(self.wand, WandConfig, "wand")
        object.__setattr__(self, "chunk_frames", check_int(self.chunk_frames, "chunk_frames", ge=1))


def worker_init() -> None:
    """One OpenCV thread per worker process: the processes are the parallelism. The worker ends
    when the detection that started it is gone (killed: :func:`wandcal.executors.exit_with_parent`)."""
    import cv2

    cv2.setNumThreads(1)
    exit_with_parent()


@contextlib.contextmanager
def one_opencv_thread():
    """OpenCV on one thread within the block, as in a worker process (:func:`worker_init`), and
    as many as before afterwards: ``jobs == 1`` is one worker, in this process. OpenCV's own
    threads cost more than they give on frame-sized calls (``wandcal bench detect`` measures
    the detect stage with one and two workers)."""
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(n)


def process_pool(jobs: int) -> cf.ProcessPoolExecutor:
    """``jobs`` worker processes for frame decoding and detection.

    Workers are forked from a server process that has only imported this module (``forkserver``
    with a preload; ``spawn`` where the platform has no fork), never from the caller: forking a
    process that runs other threads (OpenCV's pool among them) can leave a lock held in the
    child, and the worker hangs. A script that calls :func:`run_detect`
    with ``jobs > 1`` therefore needs the usual ``if __name__ == "__main__":`` guard.
    """
    import multiprocessing as mp

    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["wandcal.stages.detect"])  # imported once in the server, not per worker
    else:
        ctx = mp.get_context("spawn")
    return cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=worker_init)


def task_frames(n_frames: int, jobs: int, config: DetectConfig) -> int:
    """Frames per task for ``n_frames`` image frames in all and ``jobs`` workers.

    ``config.chunk_frames``; with several workers fewer, so that each worker gets at least
    :data:`TASKS_PER_JOB` tasks (but no fewer than :data:`MIN_TASK_FRAMES` frames a task): the
    workers then run out of work within a short task of each other, where otherwise one may
    wait up to a whole task for the other at the end whenever the tasks do not split evenly.
    """
    if jobs <= 1:
        return config.chunk_frames
    return min(config.chunk_frames, max(MIN_TASK_FRAMES, -(-n_frames // (jobs * TASKS_PER_JOB))))


def _tasks(cameras, config: DetectConfig, jobs: int = 1, known=None, pieces=None) -> list:
    """The tasks for the frames that no piece of ``pieces`` (:mod:`wandcal.stages.detect_pieces`) holds."""
    size = task_frames(sum(c.frames.size for c in cameras if c.kind == "images"), jobs, config)
    tasks = []
    for whole in cameras:
        if whole.kind == "video":
            if not (pieces or {}).get(whole.name):
                tasks.append((detect_video, (whole.name, whole.path, config.blobs), None))
            continue
        for cam in uncovered_runs(whole, (pieces or {}).get(whole.name)):
            if known:
                cam, found = _known_frames(cam, known)
                if found is not None:
                    tasks.append((known_chunk, found, len(found[1])))
            for i in range(0, cam.frames.size, size):
                sl = slice(i, i + size)
                tasks.append((detect_camera_chunk, (cam.name, cam.frames[sl].tolist(), cam.files[sl], config.blobs),
                              len(cam.frames[sl])))
    return tasks


def _known_frames(cam: CameraSource, known: dict) -> tuple:
    """``(cam, args)``: the camera's frames not in ``known`` (``{(camera, file name): (size,
    mtime_ns, (height, width), blobs[, elongated])}``, or whose file's size or modification time changed since),
    and :func:`known_chunk`'s arguments for the others (None if there are none)."""
    keep, frames, shapes, blobs, elongated = [], [], [], [], []
    for k, (frame, path) in enumerate(zip(cam.frames.tolist(), cam.files)):
        entry = known.get((cam.name, path.name))
        try:
            st = path.stat() if entry is not None else None
        except OSError:
            st = None
        if st is None or (st.st_size, st.st_mtime_ns) != tuple(entry[:2]):
            keep.append(k)
            continue
        frames.append(frame)
        shapes.append(entry[2])
        blobs.append(entry[3])
        elongated.append(entry[4] if len(entry) > 4 and entry[4] is not None else no_elongated())
    if not frames:
        return cam, None
    cam = dataclasses.replace(cam, frames=cam.frames[keep], files=tuple(cam.files[k] for k in keep))
    return cam, (cam.name, frames, shapes, tuple(blobs), tuple(elongated))


def _run_tasks(tasks, bar: Progress, pool=None, on_result=None, at_hand=(), on_at_hand=None) -> None:
    """Run the detection tasks: in this process (``pool`` None) or on ``pool`` (an executor of
    worker processes or a Dask cluster, :func:`wandcal.executors.detection_executor`); each
    result goes to ``on_result`` as it comes. The results ``at_hand`` (an interrupted run's
    pieces) go to ``on_at_hand`` first, once the tasks are on their way."""
    futures = {pool.submit(fn, *args): n for fn, args, n in tasks} if pool is not None else {}
    try:
        for r in at_hand:
            bar.step(r.frames.size + len(r.bad))
            on_at_hand(r)
        if pool is None:
            with one_opencv_thread():
                for fn, args, n in tasks:
                    r = fn(*args)
                    bar.step(n if n is not None else r.frames.size + len(r.bad))
                    on_result(r)
            return
        for fut in cf.as_completed(futures):
            r = fut.result()
            n = futures[fut]
            bar.step(n if n is not None else r.frames.size + len(r.bad))
            on_result(r)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise


def _merge(cam: CameraSource, chunks: list) -> dict:
    """One camera's chunk results in frame order, with its resolution checked."""
    chunks = sorted(chunks, key=lambda r: int(r.frames[0]) if r.frames.size else -1)
    frames = np.concatenate([r.frames for r in chunks]) if chunks else np.zeros(0, np.int64)
    shapes = np.concatenate([r.shapes for r in chunks]) if chunks else np.zeros((0, 2), np.int64)
    blobs = [b for r in chunks for b in r.blobs]
    elongated = [e for r in chunks for e in (r.elongated or [no_elongated()] * len(r.blobs))]
    bad = sorted((b for r in chunks for b in r.bad), key=lambda b: b[0])
    duplicates = sorted(f for r in chunks for f in r.duplicates)
    stamped = cam.kind == "video" and bool(chunks) and all(r.time_s is not None for r in chunks)
    container_s = np.concatenate([r.time_s for r in chunks]) if stamped else None
    order = np.argsort(frames, kind="stable")
    frames, shapes, blobs = frames[order], shapes[order], [blobs[i] for i in order]
    elongated = [elongated[i] for i in order]
    container_s = container_s[order] if container_s is not None else None
    keep = _not_repeats(blobs)
    if not keep.all():  # frames that repeat the one before them: the earlier frame's image, at the earlier time
        duplicates = sorted(duplicates + frames[~keep].tolist())
        frames, shapes = frames[keep], shapes[keep]
        blobs, elongated = [b for b, k in zip(blobs, keep) if k], [e for e, k in zip(elongated, keep) if k]
        container_s = container_s[keep] if container_s is not None else None
    problem = None
    if frames.size == 0:
        problem = f"camera {cam.name!r}: no readable frame ({len(bad)} unreadable, e.g. {bad[0][1]}: {bad[0][2]})" \
            if bad else f"camera {cam.name!r}: no frames"
    else:
        sizes, counts = np.unique(shapes, axis=0, return_counts=True)
        if sizes.shape[0] > 1:
            main = sizes[np.argmax(counts)]
            odd = np.flatnonzero(np.any(shapes != main, axis=1))[0]
            name = cam.files[int(np.searchsorted(cam.frames, frames[odd]))].name if cam.kind == "images" \
                else f"frame {frames[odd]}"
            problem = (f"camera {cam.name!r}: mixed resolutions ({', '.join(f'{w}x{h}' for h, w in sizes)}; e.g. "
                       f"{name} is {shapes[odd][1]}x{shapes[odd][0]}, most frames {main[1]}x{main[0]}): one "
                       "camera must keep one resolution")
    time_s = np.full(frames.size, np.nan)
    time_source = None
    if cam.kind == "video":
        time_source = "timestamps file" if cam.time_s is not None else "container" if stamped else None
    if cam.time_s is None and container_s is not None and frames.size:
        time_s = container_s
    if cam.time_s is not None and frames.size:
        if cam.kind == "images":
            time_s = cam.time_s[np.searchsorted(cam.frames, frames)]
        elif frames.max() >= cam.time_s.shape[0]:
            problem = problem or (f"camera {cam.name!r}: the video has more frames than its timestamps file has rows "
                                  f"({cam.time_s.shape[0]})")
        else:  # row i of a video's timestamps is its i-th decoded frame: frame number and time
            frames, time_s = cam.time_s[frames, 0].astype(np.int64), cam.time_s[frames, 1]
            duplicates = [int(cam.time_s[k, 0]) if k < cam.time_s.shape[0] else k for k in duplicates]
    height, width = (int(shapes[0][0]), int(shapes[0][1])) if frames.size else (0, 0)
    return {"frames": frames, "time_s": time_s, "blobs": blobs, "bad": bad, "problem": problem,
            "width": width, "height": height, "elongated": elongated, "duplicates": duplicates,
            "time_source": time_source}


def _not_repeats(blobs: list) -> np.ndarray:
    """(n,) bool: False for a frame whose blobs are those of the frame before it to the last bit (and
    not none): a repeated image (a recorder that writes a frame twice; a new exposure's sensor noise
    moves every centroid). Video repeats that a lossy codec re-encoded are found on the images
    (:func:`wandcal.stages.detect_tasks.is_repeat`). Measured: no such pair on ci-small (seed 5),
    the committed sample or the wide preset (150 frames, seed 1)."""
    keep = np.ones(len(blobs), bool)
    for k in range(1, len(blobs)):
        a, b = blobs[k], blobs[k - 1]
        keep[k] = not (a.shape[0] and a.shape == b.shape and np.array_equal(a, b))
    return keep


def _blobs_csv_writer(f):
    """A function writing one camera's rows of ``blobs.csv`` (the header first) to the text file
    ``f``: ``write(name, merged)`` with :func:`_merge`'s dict; returns the number of blobs."""
    writer = csv.writer(f, lineterminator="\n")
    writer.writerow(("camera", "frame", "time_s", "u", "v", "area", "peak"))

    def write(name: str, d: dict) -> int:
        n = 0
        for frame, t, b in zip(d["frames"].tolist(), d["time_s"].tolist(), d["blobs"]):
            ts = "" if t != t else repr(t)
            writer.writerows((name, frame, ts, *row) for row in b.tolist())
            n += b.shape[0]
        return n

    return write


def session_fingerprint(session, config: DetectConfig, b_fraction: float | None, two_marker=None) -> str:
    """A hash of what the detection depends on: every camera's frame files (name, size, mtime),
    the settings, the wand ratio (``two_marker``: a 2-marker wand's kind and ``wand_ends``) and
    the code (:func:`wandcal.stages.cache.code_fingerprint`). Equal fingerprints -> the same detection."""
    from wandcal.stages.cache import code_fingerprint

    h = hashlib.sha256()
    what = {"config": dataclasses.asdict(config), "b_fraction": b_fraction, "format": DETECT_FORMAT,
            "code": code_fingerprint()}
    if two_marker is not None:  # (a 3-marker wand's fingerprint stays as it was)
        what["wand"] = two_marker
    h.update(json.dumps(what, sort_keys=True, default=str).encode())
    for cam in session.cameras:
        h.update(f"|{cam.name}|{cam.kind}|".encode())
        paths = cam.files if cam.kind == "images" else (cam.path,)
        stamps = [cam.path / "timestamps.csv"] if cam.kind == "images" else \
            [cam.path.with_name(cam.path.stem + ".timestamps.csv")]
        for p in (*paths, *stamps):
            try:
                st = p.stat()
                h.update(f"{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
            except OSError:
                h.update(f"{p.name}:-;".encode())
    for name, why in sorted(session.problems.items()):
        h.update(f"|problem|{name}|{why}".encode())
    return h.hexdigest()


def _finished_report(work: Path) -> dict | None:
    """The previous detect report of ``work`` when it and every file it describes exist."""
    path = work / DETECT_REPORT
    if not path.is_file() or not all((work / n).is_file()
                                     for n in ("blobs.csv", "observations.csv", "cameras.json", WAND_TRACKS)):
        return None
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and report.get("format") == DETECT_FORMAT else None


def run_detect(frames_dir, work_dir, wand: Wand | None = None, jobs: int = 1, config: DetectConfig | None = None,
               progress=True, reuse: bool = False, rerun: bool = False, scheduler: str | None = None,
               wand_ends=None, known=None, resume: bool = True) -> dict:
    """Detect blobs and the wand in every frame of a frames folder.

    ``known``: blobs already found per frame file, ``{(camera, file name): (size, mtime_ns,
    (height, width), blobs)}`` (``wandcal detect --watch``, which found them with
    :func:`detect_camera_chunk`): a file whose size and modification time are still those is not
    decoded again.

    With ``rerun``, also write ``WORK/recording.rrd`` (:func:`wandcal.viz.detection.write_detection_recording`;
    made from the work files, so a reused detection is recorded too) and add its summary to the
    returned report as ``recording`` (not in ``detect_report.json``). ``scheduler`` (a Dask
    scheduler address, or ``local`` / ``local:N``) runs the frame tasks on a Dask cluster instead
    of ``jobs`` local processes (:mod:`wandcal.executors`). See :func:`_detect` for the other
    parameters.
    """
    from wandcal.formats.lock import folder_lock

    with folder_lock(work_dir, "detect"):  # one writer per work folder (calibrate's holds OUT above it too)
        report = _detect(frames_dir, work_dir, wand, jobs, config, progress, reuse, scheduler, wand_ends, known,
                         resume)
        if rerun:
            from wandcal.viz.detection import write_detection_recording

            report = {**report, "recording": write_detection_recording(Path(work_dir) / "recording.rrd", work_dir,
                                                                       frames_dir)}
    return report


def _detect(frames_dir, work_dir, wand: Wand | None, jobs: int, config: DetectConfig | None, progress,
            reuse: bool, scheduler: str | None = None, wand_ends=None, known=None, resume: bool = True) -> dict:
    """Detect blobs and the wand in every frame of a frames folder (:func:`run_detect`).

    Parameters
    ----------
    frames_dir : str or Path
        ``DIR/<camera>/<frame>.png`` (or jpg, tif, bmp) or ``DIR/<camera>.mp4`` (DESIGN.md).
    work_dir : str or Path
        Output folder (created).
    wand : Wand, optional
        Gives ``b_fraction = |AB| / |AC|`` for the identification; without it the ratio is
        estimated from the frames (reported). A 2-marker wand: its ends are tracked per camera
        and labelled alike across cameras (:func:`wandcal.stages.ends.run_ends`; the report's
        ``ends`` and each camera's ``ends`` say how).
    wand_ends : ("small", "large") or ("large", "small"), optional
        A 2-marker wand's ends labelled by blob area instead (A the smaller or the larger).
    jobs : int
        Worker processes (>= 1); each decodes its own frames.
    config : DetectConfig, optional
    progress : bool or callable
        As :class:`wandcal.progress.Progress`.
    reuse : bool
        Return the previous result of ``work_dir`` without detecting again when it was made from
        the same frame files with the same settings (:func:`session_fingerprint`).
    resume : bool
        Take the blobs of the frames an interrupted detection of the same frames and blob settings
        saved (:mod:`wandcal.stages.detect_pieces`) instead of detecting them again; False: ignore them.

    Returns
    -------
    dict
        The detect report (also written to ``WORK/detect_report.json``).

    Raises
    ------
    ValueError
        A missing or empty frames folder, no usable camera, bad ``jobs``, an unwritable work
        folder.
    """
    t0 = time.perf_counter()
    config = config or DetectConfig()
    jobs = check_int(jobs, "jobs (--jobs)", ge=1)
    from wandcal.stages.identify import check_identifiable

    wand, wand_ends = check_identifiable(wand, f"frames folder {frames_dir}", wand_ends)
    two_marker = wand is not None and wand.n_markers == 2
    session = discover_session(frames_dir)
    work = Path(work_dir)
    fingerprint = session_fingerprint(session, config, None if wand is None else wand.b_fraction,
                                      ("two-marker", wand_ends) if two_marker else "led" if wand is not None
                                      and wand.is_led else None)
    if reuse:
        previous = _finished_report(work)
        if previous is not None and previous.get("fingerprint") == fingerprint:
            log.info("%s: detection is up to date (same frames and settings): reused", work)
            return {**previous, "reused": True}
    if not NATIVE:
        log.warning("the compiled blob kernel (wandcal.detectors._blobs_native) is not built: blobs are found by its numpy "
                    "reference, several times slower (reinstall wandcal with a C compiler at hand)")
    try:
        work.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{work}: cannot create the work folder ({e.strerror or e})") from None
    if not os.access(work, os.W_OK):
        raise ValueError(f"{work}: work folder is not writable")
    remove_stale_temporaries(work)  # a killed detection's half-written files
    n_total = sum(c.frames.size for c in session.cameras if c.kind == "images")
    bar = Progress(n_total or len(session.cameras), progress, "detect")
    store = PieceStore(work, piece_fingerprint(session, config))  # the pieces of an interrupted run: resumed
    pieces = store.load(session.cameras) if resume else {}
    reused = [r for rs in pieces.values() for r in rs]
    tasks = _tasks(session.cameras, config, int(jobs), known, pieces)
    parallel = tasks and (scheduler is not None or (jobs > 1 and len(tasks) > 1))
    import_in_background("scipy.spatial")  # for the static distractors, while the workers start
    with atomic_open(work / "blobs.csv", newline="") as blobs_file:  # in place only if the detection succeeds
        ident = _Identification(session, tasks + [(None, (r.camera,), None) for r in reused], wand, config,
                                _blobs_csv_writer(blobs_file), wand_ends)
        kinds = {c.name: c.kind for c in session.cameras}
        with detection_executor(int(jobs), scheduler) if parallel else contextlib.nullcontext() as pool:
            _run_tasks(tasks, bar, pool, lambda r: (store.save(r, kinds[r.camera]), ident.add(r)), reused, ident.add)
        t_detect = time.perf_counter() - t0
        ordering = ident.finish()
    _write_observations(work / "observations.csv", ordering.tracks)
    write_wand_tracks(work / WAND_TRACKS, ordering.wand_tracks, fingerprint)
    cameras = {n: {"width": d["width"], "height": d["height"], "n_frames": int(d["frames"].size)}
               for n, d in ident.per_cam.items()}
    write_json_atomic(work / "cameras.json", cameras)
    _write_coverage_images(work, ordering.tracks, cameras)
    settings = {"fingerprint": fingerprint, "frames_dir": str(session.folder), "work_dir": str(work),
                "jobs": int(jobs), "scheduler": scheduler}
    if reused:  # only then: the report of an uninterrupted run has no such key
        settings["resumed"] = {"pieces": len(reused), "frames": sum(r.frames.size + len(r.bad) for r in reused)}
        log.info("%s: resumed an interrupted detection: %d pieces reused", work, len(reused))
    report = _finish(work, settings, wand, config, ident, ordering, t0, t_detect)
    store.clear()  # the files are written: the pieces are not needed any more
    return report


class _Identification:
    """The detection's results camera by camera, in this process, as soon as a camera's frames
    are all in (:meth:`add`), while the workers go on with the other cameras' frames: its chunks
    merged (:func:`_merge`), then handed to :class:`wandcal.detectors.ordering.WandOrdering` (with a
    given wand, identified there and then). ``write_blobs(name, merged)``
    gets each usable camera's blobs in the session's order as soon as it and the cameras before
    it are in (so ``blobs.csv`` is written while the workers go on); :attr:`n_blobs` counts them."""

    def __init__(self, session, tasks: list, wand: Wand | None, config: DetectConfig, write_blobs=None,
                 wand_ends=None):
        self.session, self.write_blobs, self.config = session, write_blobs, config.wand
        self.two_marker, self.wand_ends, self.ends = wand is not None and wand.n_markers == 2, wand_ends, None
        self.ordering = WandOrdering(None if wand is None else wand.b_fraction, config.wand, self.two_marker,
                                     wand is not None and wand.is_led)
        self.n_written, self.n_blobs = 0, 0
        self.left = {c.name: 0 for c in session.cameras}
        for _, args, _ in tasks:
            self.left[args[0]] += 1  # every task's first argument is its camera's name
        self.chunks = {c.name: [] for c in session.cameras}
        self.per_cam, self.problems = {}, dict(session.problems)

    def add(self, r: _ChunkResult) -> None:
        self.chunks[r.camera].append(r)
        self.left[r.camera] -= 1
        if self.left[r.camera] == 0:
            self._camera_done(next(c for c in self.session.cameras if c.name == r.camera))

    def _camera_done(self, cam: CameraSource) -> None:
        d = _merge(cam, self.chunks.pop(cam.name))
        for frame, file, why in d["bad"][:MAX_LISTED_BAD_FRAMES]:
            log.warning("camera %r frame %d (%s): skipped, %s", cam.name, frame, file, why)
        if d["duplicates"]:
            log.warning("camera %r: %d frame(s) repeat the frame before them (a repeated image, e.g. frame %d of %s): "
                        "dropped", cam.name, len(d["duplicates"]), d["duplicates"][0], cam.path.name)
        if d["problem"]:
            self.problems[cam.name] = d["problem"]
            log.warning("%s", d["problem"])
        else:
            d["n_blobs"] = int(sum(b.shape[0] for b in d["blobs"]))
            self.per_cam[cam.name] = d
            self.ordering.add(BlobFrames(cam.name, d["frames"], d["time_s"], tuple(d["blobs"])))
        self._write_ready()

    def _write_ready(self) -> None:
        """Hand the cameras that are in, from the first not yet written, to ``write_blobs``."""
        cams = self.session.cameras
        while self.n_written < len(cams) and cams[self.n_written].name not in self.chunks:
            name = cams[self.n_written].name
            if name in self.per_cam and self.write_blobs is not None:
                self.n_blobs += self.write_blobs(name, self.per_cam[name])
            if name in self.per_cam:
                self.per_cam[name]["blobs"] = None  # written and identified: memory stays one camera's, not all
            self.n_written += 1

    def finish(self) -> OrderingResult:
        """The usable cameras' wand frames, in the session's order (:attr:`per_cam` and
        :attr:`problems` then hold every camera); raises ValueError when no camera is usable or
        the wand ratio is refused (:func:`wandcal.detectors.ordering.choose_b_fraction`)."""
        for cam in self.session.cameras:
            if cam.name in self.chunks:  # a camera without a task
                self._camera_done(cam)
        names = [c.name for c in self.session.cameras if c.name in self.per_cam]
        if not names:
            raise ValueError(f"{self.session.folder}: no usable camera: " + "; ".join(self.problems.values()))
        found = _without_untrusted(self.ordering.finish(), self.per_cam, self.config)  # in the order the cameras came in
        self.per_cam = {n: self.per_cam[n] for n in names}
        if self.two_marker:
            from wandcal.stages.ends import run_ends

            found = OrderingResult({n: found.tracks[n] for n in names}, {n: found.stats[n] for n in names},
                                   found.b_fraction, {n: found.wand_tracks[n] for n in names})
            found, self.ends = run_ends(found, self.wand_ends)
        return OrderingResult({n: found.tracks[n] for n in names}, {n: found.stats[n] for n in names},
                              found.b_fraction, {n: found.wand_tracks[n] for n in names}, found.led)


def _without_untrusted(found: OrderingResult, per_cam: dict, config: WandConfig) -> OrderingResult:
    """``found`` without the wand frames that fused markers or long streaks spoil, and those frames'
    skip reasons saying so (:func:`wandcal.detectors.blob_shapes.untrusted_frames`)."""
    tracks, stats, wand_tracks = dict(found.tracks), dict(found.stats), dict(found.wand_tracks)
    for n, t in found.wand_tracks.items():
        d = per_cam.get(n)
        if d is None or not np.array_equal(t.frames, d["frames"]):
            continue
        new, dropped = untrusted_frames(t, d["elongated"], d["blobs"], static_radius_px=config.static_radius_px,
                                        static_min_fraction=config.static_min_fraction,
                                        static_min_frames=config.static_min_frames)
        if new is t:
            continue
        wand_tracks[n] = new
        stats[n] = {**stats[n], "n_wand_frames": new.n_wand, "skipped": new.skipped_counts()}
        if dropped.any():
            old = tracks[n]
            keep = ~np.isin(old.frames, t.frames[dropped])
            tracks[n] = type(old)(old.frames[keep], None if old.time_s is None else old.time_s[keep], old.uv[keep])
    return dataclasses.replace(found, tracks=tracks, stats=stats, wand_tracks=wand_tracks)


def _finish(work: Path, settings: dict, wand, config: DetectConfig, ident: _Identification,
            ordering: OrderingResult, t0: float, t_detect: float) -> dict:
    """The detect report (``settings``: fingerprint, frames_dir, work_dir, jobs, scheduler), written
    to ``WORK/detect_report.json``."""
    elapsed = time.perf_counter() - t0
    per_cam, stats = ident.per_cam, ordering.stats
    n_frames = sum(int(d["frames"].size) + len(d["bad"]) + len(d["duplicates"]) for d in per_cam.values())
    two_marker, led = ident.two_marker, ordering.led is not None
    report = {"format": DETECT_FORMAT, **settings,
              "b_fraction": None if two_marker or led else ordering.b_fraction,
              "b_fraction_source": "2-marker wand" if two_marker else "single LED" if led
              else "wand" if wand is not None else "estimated",
              **({"object": "led", "object_source": ordering.led} if led else {}),
              "cameras": {}, "problems": ident.problems, "n_blobs": ident.n_blobs,
              "config": dataclasses.asdict(config), "elapsed_s": elapsed, "detect_s": t_detect, "reused": False,
              "frames_per_s": n_frames / max(elapsed, 1e-9)}
    for n, d in per_cam.items():
        report["cameras"][n] = {"n_frames": int(d["frames"].size) + len(d["bad"]),
                                "n_unreadable": len(d["bad"]),
                                "unreadable": [{"frame": f, "file": fl, "reason": w}
                                               for f, fl, w in d["bad"][:MAX_LISTED_BAD_FRAMES]],
                                "n_blobs": d["n_blobs"], **stats[n]}
        if d["time_source"] is not None:  # a video's frame times: its timestamps file's, the container's
            report["cameras"][n]["time_source"] = d["time_source"]
        if report["cameras"][n]["n_blobs"] == 0:  # say why, where the frames tell
            from wandcal.stages.detect_checks import diagnose_blank_camera

            warning = diagnose_blank_camera(next(c for c in ident.session.cameras if c.name == n), d["frames"])
            if warning:
                report["cameras"][n]["warning"] = warning
                log.warning("%s", warning)
        if d["duplicates"]:
            report["cameras"][n]["n_duplicates"] = len(d["duplicates"])
            report["cameras"][n]["duplicates"] = d["duplicates"][:MAX_LISTED_BAD_FRAMES]
    from wandcal.stages.coverage_plan import camera_coverage, shared_frames

    coverage = camera_coverage(ordering.tracks, {n: (d["width"], d["height"]) for n, d in per_cam.items()})
    for n in per_cam:
        report["cameras"][n]["coverage"] = coverage[n]
    report["pairs"] = shared_frames(ordering.tracks)
    if two_marker:
        report["ends"] = ident.ends
    write_json_atomic(work / DETECT_REPORT, report)
    log.info("detected %d cameras x %d frames in %.1f s (%.0f frames/s)", len(per_cam), n_frames, elapsed,
             report["frames_per_s"])
    return report


def _write_coverage_images(work: Path, tracks: dict, cameras: dict) -> None:
    """``WORK/coverage_<camera>.png`` of each camera's wand markers (:func:`wandcal.viz.coverage.coverage_png`)."""
    from wandcal.viz.coverage import coverage_png

    for n, t in tracks.items():
        png, _ = coverage_png(np.asarray(t[2], np.float64).reshape(-1, 2), cameras[n]["width"], cameras[n]["height"],
                              camera=n)
        write_bytes_atomic(work / f"coverage_{n}.png", png)


WAND_TRACKS = "wand_tracks.npz"
"""Work file with each camera's identification (chosen blob rows, confidence, skip reasons, static
blobs) for the rerun recordings, so that they need not identify the wand again."""


def write_wand_tracks(path: Path, wand_tracks: dict, fingerprint: str) -> None:
    """Save ``{camera: WandTrack}`` as ``.npz`` (atomically), tagged with the detection's fingerprint."""
    import io

    arrays = {"fingerprint": np.array(fingerprint), "cameras": np.array(list(wand_tracks), dtype=str)}
    for k, t in enumerate(wand_tracks.values()):
        arrays[f"{k}_frames"] = t.frames
        arrays[f"{k}_indices"] = t.indices
        arrays[f"{k}_confidence"] = t.confidence
        arrays[f"{k}_reasons"] = np.array(t.reasons, dtype=str)
        arrays[f"{k}_static"] = t.static
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes_atomic(path, buf.getvalue())


def read_wand_tracks(path: Path, fingerprint: str) -> dict | None:
    """``{camera: (frames, indices, confidence, reasons, static)}`` of :func:`write_wand_tracks`, or
    None when the file is missing, unreadable or from another detection."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["fingerprint"]) != fingerprint:
                return None
            return {str(n): (z[f"{k}_frames"], z[f"{k}_indices"], z[f"{k}_confidence"],
                             tuple(str(r) for r in z[f"{k}_reasons"]), z[f"{k}_static"])
                    for k, n in enumerate(z["cameras"])}
    except (OSError, KeyError, ValueError):
        return None


def _write_observations(path: Path, tracks: dict) -> None:
    """``observations.csv`` from per-camera tracks ``(frames, time_s, uv)``; with ``time_s`` when
    every camera has timestamps."""
    names = list(tracks)
    frames = np.unique(np.concatenate([np.asarray(tracks[n][0], np.int64) for n in names]))
    uv = np.full((len(names), frames.size, 3, 2), np.nan)
    t = np.full((len(names), frames.size), np.nan)
    for k, n in enumerate(names):
        f, ts, u = tracks[n]
        idx = np.searchsorted(frames, f)
        uv[k, idx] = u
        if ts is not None:
            t[k, idx] = ts
    timed = all(tracks[n][1] is not None and np.all(np.isfinite(tracks[n][1])) for n in names)
    write_observations_csv(path, WandObservations(tuple(names), frames, uv), time_s=t if timed else None)
