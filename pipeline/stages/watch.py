"""``wandcal detect --watch``: follow a frames folder while it is being written, and say live how
well each camera has been covered, so that the person waving the wand knows when to stop.

The folder is polled every :data:`POLL_S` seconds (a listing of each camera sub-folder: portable,
no dependency). Each new image file is detected as it lands by the detect stage's own per-frame
code (:func:`wandcal.stages.detect.detect_camera_chunk`, the blob detector); a file that cannot
be decoded yet (still being written: a truncated PNG) is tried again on the next polls and left
to the final detection after :data:`MAX_TRIES`. About every :data:`UPDATE_S` seconds, when new
frames came in, the wand is identified again in every camera's blobs so far
(:func:`wandcal.detectors.ordering.order_blob_frames`) and one line per camera is shown: frames,
wand frames, image covered, regions not reached (:mod:`wandcal.stages.coverage_plan`), with the
weakest camera pairs. The block is rewritten in place on a terminal, printed anew otherwise.

The watch ends on Ctrl-C, or after ``until_s`` seconds without a new frame; then the frames
present are detected as a plain ``wandcal detect`` does (:func:`wandcal.stages.detect.run_detect`),
which writes the work files: the blobs found live are handed to it (``known``), so only the frames
it did not read, or whose file changed since (size, modification time), are decoded again. Videos (``DIR/<camera>.mp4``) are not followed live: the final
detection reads them.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from wandcal.calib.checks import check_number
from wandcal.calib.errors import CalibrationError
from wandcal.stages.ingest import frame_of_file, is_camera_entry

__all__ = ["POLL_S", "POLL_BUDGET_S", "UPDATE_S", "MAX_TRIES", "BLOCK_FRAMES", "FolderWatch", "TerminalBlock", "run_watch", "run_watch_detect"]

log = logging.getLogger(__name__)

POLL_S = 0.2
"""Seconds between two listings of the frames folder."""
POLL_BUDGET_S = 0.3
"""Seconds one poll detects new frames for at most, so that a folder with many frames already in
(or coming faster than one process detects them) still gets updates; the rest wait for the next poll."""
UPDATE_S = 0.5
"""Seconds between two coverage updates at most often (only when new frames came in); longer when
identifying the wand in every frame so far takes longer (twice that time)."""
BLOCK_FRAMES = 500
"""Frames per camera identified together at most in the live view (:meth:`FolderWatch.identify`):
identifying one frame costs about 0.1-0.2 ms (measured on the sample session: 0.08-0.11 s for its
450 frames), so an update stays under a tenth of a second per camera with new frames."""
MAX_TRIES = 3
"""Polls a frame file that cannot be decoded is tried on (a file still being written) before it is
left to the final detection, which counts it as unreadable if it still is."""


class FolderWatch:
    """The frames of a folder being written, detected as they land (:meth:`poll`), and the
    coverage so far (:meth:`lines`).

    Parameters
    ----------
    frames_dir : Path
        An existing folder; camera sub-folders may appear in it later.
    config : wandcal.stages.detect.DetectConfig
    b_fraction : float or None
        A given wand's ``|AB| / |AC|`` (None: estimated from the frames so far).
    two_marker : bool
        A 2-marker wand.
    led : bool
        A single LED (``--object led``); also set once the frames so far show one (inferred).
    """

    def __init__(self, frames_dir: Path, config, b_fraction: float | None = None, two_marker: bool = False,
                 led: bool = False):
        self.folder, self.config = Path(frames_dir), config
        self.b_fraction, self.two_marker, self.led = b_fraction, two_marker, led
        self.blobs = {}  # camera -> {frame: (k, 4) blobs}
        self.size = {}  # camera -> (width, height) of its first frame
        self.done = {}  # camera -> file names detected or given up on
        self.tries = {}  # (camera, file name) -> failed decodes
        self.videos = set()
        self.n_given_up = 0
        self.lines_cache = None
        self.last_tracks = {}  # camera -> (frames, None, uv) of the last update
        self.known = {}  # (camera, file name) -> (size, mtime_ns, (height, width), blobs): for the final detection
        self.b_kept = None  # the ratio estimated when the first block closed
        self.tail = {}  # camera -> (frames, CameraTrack, wand frames) of its open block
        self.closed = {}  # camera -> [(CameraTrack, wand frames)] of its closed blocks
        self.closed_frames = {}  # camera -> frame numbers in its closed blocks

    def poll(self, budget_s: float | None = None) -> int:
        """Detect the frame files that appeared since the last poll, by frame number across the
        cameras, for ``budget_s`` seconds at most but one frame at least (None: all; the others wait
        for the next poll);
        returns how many were added."""
        from wandcal.stages.detect import detect_camera_chunk, one_opencv_thread

        todo = []
        for k, (cam, folder) in enumerate(self._cameras()):
            self.blobs.setdefault(cam, {})
            todo += [(frame, k, cam, folder, name) for name, frame in self._new_files(folder, self.done.setdefault(cam, set()))]
        todo.sort(key=lambda x: x[:2])
        added, t0 = 0, time.perf_counter()
        with one_opencv_thread():
            for i, (frame, _, cam, folder, name) in enumerate(todo):
                if i and budget_s is not None and time.perf_counter() - t0 > budget_s:  # one frame at least
                    break
                done, frames = self.done[cam], self.blobs[cam]
                if frame in frames:  # two files with one number: the final detection names them
                    done.add(name)
                    continue
                try:
                    st = (folder / name).stat()  # before reading: a file still growing is detected again at the end
                except OSError:
                    continue
                r = detect_camera_chunk(cam, [frame], [folder / name], self.config.blobs)
                if r.bad:
                    key = (cam, name)
                    self.tries[key] = self.tries.get(key, 0) + 1
                    if self.tries[key] >= MAX_TRIES:
                        done.add(name)
                        self.n_given_up += 1
                        log.info("camera %r: %s still unreadable after %d tries (%s): left to the final "
                                 "detection", cam, name, MAX_TRIES, r.bad[0][2])
                    continue
                height, width = (int(x) for x in r.shapes[0])
                if self.size.setdefault(cam, (width, height)) != (width, height):
                    done.add(name)  # another resolution: the final detection names the camera's problem
                    continue
                frames[frame] = r.blobs[0]
                self.known[(cam, name)] = (st.st_size, st.st_mtime_ns, (height, width), r.blobs[0],
                                           r.elongated[0] if r.elongated else None)
                done.add(name)
                added += 1
        if added:
            self.lines_cache = None
        return added

    def _cameras(self):
        """``(camera, folder)`` of the image camera sub-folders now present, in name order."""
        from wandcal.calib.observations import natural_key

        try:
            entries = sorted(self.folder.iterdir(), key=lambda q: natural_key(q.name))
        except OSError:
            return []
        out = []
        for p in entries:
            try:
                if not is_camera_entry(p):
                    continue
                if p.is_file():
                    if p.stem not in self.videos:
                        self.videos.add(p.stem)
                        log.warning("%s: a video, not followed live (the final detection reads it)", p)
                    continue
            except OSError:
                continue
            out.append((p.name, p))
        return out

    @staticmethod
    def _new_files(folder: Path, done: set) -> list:
        """``(file name, frame)`` of the image files in ``folder`` not yet in ``done``, by frame."""
        found = []
        try:
            with os.scandir(folder) as entries:
                names = [e.name for e in entries if e.name not in done]
        except OSError:
            return []
        for name in names:
            frame = frame_of_file(name)
            if frame is not None:
                found.append((name, frame))
        return sorted(found, key=lambda x: x[1])

    @property
    def n_frames(self) -> int:
        return sum(len(f) for f in self.blobs.values())

    def lines(self) -> list[str]:
        """One line per camera (frames, wand frames, image covered, regions not reached) and the
        weakest camera pairs, for the frames detected so far (:meth:`identify`)."""
        if self.lines_cache is not None:
            return self.lines_cache
        from wandcal.stages.coverage_plan import camera_coverage, pair_words, shared_frames, where_to_wave

        cams = [n for n, f in self.blobs.items() if f]
        if not cams:
            return ["no frame yet"]
        tracks, n_wand, why = self.identify()
        self.last_tracks = tracks
        width = max(len(n) for n in cams)
        coverage = camera_coverage({n: tracks[n] for n in cams if n in tracks}, self.size)
        out = []
        for n in cams:
            head = f"{n:<{width}}  frames {len(self.blobs[n]):>5}  "
            if n not in tracks:
                out.append(head + "wand not identified yet" + (f" ({why[n]})" if why.get(n) else ""))
                continue
            c = coverage[n]
            out.append(head + f"wand {n_wand[n]:>5}  covered {c['covered_pct']:3.0f} %  "
                       + (f"wave more in: {where_to_wave(c)}" if c["missing"] else "every region reached"))
        if len(tracks) > 1:
            out.extend(pair_words(shared_frames(tracks), "all pairs in detect_report.json at the end"))
        self.lines_cache = out
        return out

    def identify(self) -> tuple[dict, dict, dict]:
        """``(tracks, n_wand, why)``: per camera its wand frames so far as ``(frames, None, uv)``, their
        number, and for a camera not identified yet the reason.

        The wand is identified per camera in its frames since the last closed block
        (:data:`BLOCK_FRAMES`: a block is closed, its result kept, once that many frames are in),
        so that an update costs the identification of at most a block per camera, and only of
        cameras with new frames. Without a given wand ratio, the ratio is estimated from the
        cameras' open blocks together (:func:`wandcal.detectors.ordering.order_blob_frames`)
        until the first block closes, then kept.
        """
        from wandcal.detectors.ordering import BlobFrames, identify_camera, identify_led_camera, \
            identify_two_marker_camera, order_blob_frames

        tails, why = {}, {}
        for n, fr in self.blobs.items():
            frames = np.array(sorted(f for f in fr if f not in self.closed_frames.get(n, ())), np.int64)
            if frames.size and self.tail.get(n, (None,))[0] != frames.size:
                tails[n] = BlobFrames(n, frames, np.full(frames.size, np.nan), tuple(fr[f] for f in frames))
        b = self.b_fraction if self.b_fraction is not None else self.b_kept
        try:
            if not tails:
                found = {}
            elif self.led:
                found = {n: identify_led_camera(bf, self.config.wand) for n, bf in tails.items()}
            elif self.two_marker:
                found = {n: identify_two_marker_camera(bf, self.config.wand) for n, bf in tails.items()}
            elif b is not None:
                found = {n: identify_camera(bf, b, self.config.wand) for n, bf in tails.items()}
            else:
                r = order_blob_frames(tails, None, self.config.wand)
                found = {n: _Found(r.tracks[n], r.stats[n]) for n in tails}
                b, self.led = r.b_fraction, r.led is not None
        except (ValueError, CalibrationError) as e:
            found, why = {}, {n: " ".join(str(e).split()) for n in tails}
            for n in tails:
                self.tail.pop(n, None)
        for n, f in found.items():
            self.tail[n] = (tails[n].frames.size, f.track, int(f.stats["n_wand_frames"]))
            if tails[n].frames.size >= BLOCK_FRAMES:  # close the block: its frames are not identified again
                self.closed.setdefault(n, []).append(self.tail.pop(n)[1:])
                self.closed_frames.setdefault(n, set()).update(tails[n].frames.tolist())
                if not self.two_marker and not self.led:
                    self.b_kept = b
        tracks, n_wand = {}, {}
        for n in self.blobs:
            parts = self.closed.get(n, []) + ([self.tail[n][1:]] if n in self.tail else [])
            if not parts:
                continue
            tracks[n] = (np.concatenate([t.frames for t, _ in parts]), None,
                         np.concatenate([np.asarray(t.uv, np.float64).reshape(len(t.frames), 3, 2) for t, _ in parts]))
            n_wand[n] = sum(k for _, k in parts)
        return tracks, n_wand, why


class _Found:
    """A camera's identification from :func:`order_blob_frames` (its ``track`` and ``stats``)."""

    def __init__(self, track, stats):
        self.track, self.stats = track, stats


class TerminalBlock:
    """Shows a block of lines on ``stream``: rewritten in place when it is a terminal (each line cut
    to the terminal's width), printed anew (after a blank line) otherwise; flushed every time."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.n_shown = 0

    def __call__(self, lines: list[str]) -> None:
        if self.tty:  # a line longer than the terminal wraps, and the block would not be rewritten where it is
            import shutil

            width = shutil.get_terminal_size().columns - 1
            lines = [line if len(line) <= width else line[:max(width - 3, 0)] + "..." for line in lines]
        text = "\n".join(lines) + "\n"
        if self.tty and self.n_shown:
            text = f"\x1b[{self.n_shown}F\x1b[J" + text  # up to the block's first line, clear to the end
        elif self.n_shown:
            text = "\n" + text
        self.stream.write(text)
        self.stream.flush()
        self.n_shown = len(lines)


def run_watch(frames_dir, *, config=None, b_fraction: float | None = None, two_marker: bool = False, led: bool = False,
              until_s: float | None = None, show=None, record=None, clock=time.monotonic,
              sleep=time.sleep) -> FolderWatch:
    """Follow ``frames_dir`` until Ctrl-C or ``until_s`` seconds without a new frame, showing the
    coverage (see the module's docstring) through ``show(lines)`` (default :class:`TerminalBlock`
    on stdout) and, when given, ``record(t_s, watch, lines)`` (seconds since the start, the
    :class:`FolderWatch`, the lines shown). Returns the :class:`FolderWatch` (its frames detected so far).

    Raises
    ------
    ValueError
        ``frames_dir`` is not an existing folder, or ``until_s`` is not a positive number.
    """
    from wandcal.stages.detect import DetectConfig

    folder = Path(frames_dir)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder (--watch follows an existing frames folder; create it first)")
    if until_s is not None:
        until_s = check_number(until_s, "until_s (--watch-until)", gt=0)
    show = show or TerminalBlock()
    import scipy.spatial  # noqa: F401  (the identification's; imported now, not at the first update: 0.7 s)

    watch = FolderWatch(folder, config or DetectConfig(), b_fraction, two_marker, led)
    t0 = clock()
    last_new, last_shown, cost = t0, -math.inf, 0.0
    stop = "" if until_s is None else f", stops after {until_s:g} s without a new frame"
    show([f"watching {folder} (every {POLL_S:g} s; Ctrl-C stops{stop})"])
    try:
        while True:
            t = clock()
            if watch.poll(POLL_BUDGET_S):
                last_new = clock()
            now = clock()
            if watch.lines_cache is None and watch.n_frames and now - last_shown >= max(UPDATE_S, 2 * cost):
                lines = watch.lines()
                cost = clock() - now
                last_shown = clock()
                block = [f"{time.strftime('%H:%M:%S')} (+{last_shown - t0:.1f} s) {watch.n_frames} frames in "
                         f"{len([f for f in watch.blobs.values() if f])} cameras" + stop] + lines
                show(block)
                if record is not None:
                    record(last_shown - t0, watch, block)
            if until_s is not None and clock() - last_new >= until_s:
                break
            sleep(max(0.0, POLL_S - (clock() - t)))
    except KeyboardInterrupt:
        pass
    return watch


def run_watch_detect(frames_dir, work_dir, *, wand=None, until_s: float | None = None, show=None, **detect) -> dict:
    """:func:`run_watch` on ``frames_dir``, then :func:`wandcal.stages.detect.run_detect` of the
    frames present into ``work_dir`` (``wand`` and ``detect``'s keywords as there); returns its report.

    With ``detect["rerun"]``, the live coverage also goes to ``WORK/watch.rrd``
    (:class:`wandcal.viz.watch.WatchRecording`; the report's ``watch_recording`` gives its path
    and number of updates), beside the detection's own ``WORK/recording.rrd``.
    """
    from wandcal.stages.detect import run_detect

    two_marker = wand is not None and wand.n_markers == 2
    recording = record = None
    if detect.get("rerun"):
        from wandcal.viz.watch import WatchRecording

        if not Path(frames_dir).is_dir():
            raise ValueError(f"{frames_dir}: no such folder (--watch follows an existing frames folder; create it "
                             "first)")
        try:
            Path(work_dir).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"{work_dir}: cannot create the work folder ({e.strerror or e})") from None
        recording = WatchRecording(Path(work_dir) / "watch.rrd")

        def record(t_s, watch, lines):
            recording.log(t_s, watch.last_tracks, watch.size, lines)
    try:
        watch = run_watch(frames_dir, config=detect.get("config"),
                          b_fraction=None if wand is None or two_marker else wand.b_fraction, two_marker=two_marker,
                          led=wand is not None and wand.is_led, until_s=until_s, show=show, record=record)
    finally:
        if recording is not None:
            recording.close()
    report = run_detect(frames_dir, work_dir, wand=wand, known=watch.known, **detect)
    if recording is not None:
        report = {**report, "watch_recording": {"path": str(recording.path), "n_updates": recording.n_updates}}
    return report
