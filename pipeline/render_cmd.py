"""``wandcal render``: a procedural wand session written as a frames folder with its ground truth.

Layout written into ``out_dir`` (DESIGN.md, Files)::

    <camera>/<frame>.png              8-bit grey, frame number zero-padded to 6 digits; dropped
                                      frames have no file
    <camera>/timestamps.csv           frame,time_s: one row per written frame, the time stamp on
                                      the camera's own clock (s; frame / fps + jitter, see
                                      wandcal.renders.timing); frame / fps for synchronised cameras
    origin/<camera>/<frame>.png       the origin capture: the static right-angle triangle, a few
                                      frames per camera (wandcal.renders.origin); no timestamps
    ground_truth/rig.json             the true rig (wandcal.formats.json_io.rig_to_dict; no
                                      "wand" for a single LED)
    ground_truth/observations.csv     exact projections of the markers that are fully visible
                                      and separate (wandcal.renders.render): camera,frame,marker,u,v
                                      with synchronised cameras; camera,frame,marker,u,v,time_s
                                      when they are not, time_s being the frame's mid-exposure time
                                      on the session clock (s), so rows of equal frame number in
                                      different cameras are not taken as simultaneous
    ground_truth/camera_frames.csv    camera,frame,time_s,dropped,A_x_mm,...,C_z_mm: every frame of
                                      every camera (dropped ones too, dropped = 1), its mid-exposure
                                      time on the session clock and the wand then (world frame)
    ground_truth/trajectory.csv       frame,time_s,A_x_mm,...,C_z_mm: the wand at i / fps on the
                                      session clock (= camera frame i when synchronised)
                                      (a 2-marker wand: A and C only, in these files, in
                                      observations.csv and in faults.json; a single LED: A only)
    ground_truth/points.csv           scenes with background points (wandcal.renders.background):
                                      camera,point,u,v, the exact projections of each static point
                                      in the cameras that see it (not drawn into the frames)
    ground_truth/points_xyz.csv       point,x_mm,y_mm,z_mm: those points, world frame
    ground_truth/origin.json          the triangle: marker centres (world mm), its pose, and per
                                      camera the exact projections of the markers it sees
                                      (wandcal.renders.origin.origin_record)
    ground_truth/faults.json          every injected fault, and each camera's true clock offset and
                                      rate (wandcal.renders.render.faults_record)
    ground_truth/cameras.json         {"<camera>": {"width": W, "height": H}}
    ground_truth/render_config.json   the resolved scene and settings, the seed, "complete"

With ``video=True`` or ``"ffv1"`` (``--video``) each folder of PNGs is one lossless video instead:
``<camera>.avi`` (FFV1, 8-bit; OpenCV reads it back as 3 equal channels) with its time stamps in
``<camera>.timestamps.csv`` (``frame,time_s``; row ``i`` is the ``i``-th frame of the video, so
the frame numbers of the frames after a dropped one come from this file), and
``origin/<camera>.avi`` for the origin capture. The ground truth is the same. With
``video="mp4"`` (``--video mp4``) the videos are lossy ``<camera>.mp4``: H.264 where this OpenCV
can write it (fourcc ``avc1``, then ``H264``), else MPEG-4 Part 2 (``mp4v``), the first that
opens; the one used is ``video_codec`` in ``render_config.json`` and in the summary. OpenCV
writes a constant frame rate into the container: irregular frame times and dropped frames are
only in the time-stamp files.

Footage options (``[footage]`` of a scene file, :mod:`wandcal.renders.footage`) add, where set:
``ground_truth/fused.csv`` (``camera,frame,markers,gap_px``: camera frames whose markers are one
blob, ``fused_rate_hz``), ``ground_truth/duplicates.csv`` (``camera,frame,source_frame``: frames
that repeat an earlier one byte for byte, ``duplicate_rate``), 16-bit PNGs (``bit_depth = 16``;
not with video), and ``"footage"`` in ``render_config.json`` and ``faults.json``.

``wandcal detect DIR`` reads the wand session: the camera folders (or videos) directly under
``DIR``; it must skip ``ground_truth/`` and ``origin/``, which are not cameras (no camera may have
either name). ``wandcal detect DIR/origin`` reads the origin capture, whose camera names are the
session's.

``render_config.json`` is written first with ``"complete": false`` and rewritten with ``true`` at
the end, so an interrupted render is recognisable. A folder that is not empty is refused unless it
holds a previous render; then that render's frame files, videos and time stamps are removed before
the new one is written.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import re
import time
from pathlib import Path

import cv2
import numpy as np

from wandcal.calib.checks import check_int
from wandcal.formats.atomic import atomic_open, write_json_atomic
from wandcal.formats.json_io import read_json, rig_to_dict, wand_to_dict, write_observations_csv
from wandcal.progress import Progress
from wandcal.renders.footage import check_footage_for_video
from wandcal.renders.origin import origin_record
from wandcal.renders.presets import PRESETS, RESERVED_FOLDER_NAMES, render_scene_by_name, render_scene_from_toml
from wandcal.renders.render import RenderScene, SessionPlan, iter_frames, iter_origin_frames, plan_session
from wandcal.renders.truth import duplicate_rows, faults_record, fused_rows
from wandcal.formats.points_csv import write_points_csv

__all__ = ["run_render", "load_render_scene", "format_render_summary", "frame_file_name"]

log = logging.getLogger(__name__)

GROUND_TRUTH = "ground_truth"
ORIGIN = "origin"
VIDEO_SUFFIX = ".avi"
VIDEO_FOURCC = "FFV1"
"""Lossless FFV1 in AVI: checked to read back bit-identical through OpenCV (opencv-contrib-python-headless)."""
MP4_FOURCCS = ("avc1", "H264", "mp4v")
"""``--video mp4``: the codecs tried in turn, H.264 first (the opencv-python wheels lack an H.264
encoder: there ``mp4v``, MPEG-4 Part 2, is used)."""
VIDEO_FORMATS = {"ffv1": (VIDEO_SUFFIX, (VIDEO_FOURCC,)), "mp4": (".mp4", MP4_FOURCCS)}
"""``video`` choice -> (file suffix, fourccs to try)."""
TIMESTAMPS = "timestamps.csv"
CONFIG_FORMAT = "wandcal-render/1"
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
"""Huffman coding only: for noisy IR frames it is both the fastest and the smallest of zlib's modes
(the noise leaves nothing for matching to find: the files come out near its entropy)."""
if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # unfiltered rows: faster and smaller still for sensor noise
    PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
_FRAME_FILE = re.compile(r"^(\d+\.png|timestamps\.csv)$")
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def frame_file_name(frame: int, n_frames: int) -> str:
    """``000123.png``: the frame number zero-padded to 6 digits (more if ``n_frames`` needs it)."""
    return f"{frame:0{max(6, len(str(n_frames - 1)))}d}.png"


def load_render_scene(preset_or_toml) -> RenderScene:
    """A preset name (:data:`wandcal.renders.presets.PRESETS`: ``ci-small``, ``paper6``, ``studio12``,
    ``stress``, ``ci-small-2m``, ``studio12-2m``, ``ci-small-led``, ``studio12-led``, ``wide``) or a scene
    ``.toml`` file.

    Raises
    ------
    ValueError
        Unknown preset, missing or unreadable file, or a bad scene file (the message names the
        file, the key and the value).
    """
    text = str(preset_or_toml)
    if text in PRESETS:
        return render_scene_by_name(text)
    path = Path(text)
    if path.suffix.lower() != ".toml" and not path.is_file():
        return render_scene_by_name(text)  # raises, listing the presets
    if not path.is_file():
        raise ValueError(f"{path}: scene file not found")
    try:
        source = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    return render_scene_from_toml(source, str(path))


def _config_dict(rs: RenderScene, seed: int, n_frames: int, video, complete: bool, codec: str | None = None) -> dict:
    sc = rs.scene
    extras = {} if rs.footage.is_default else {"footage": dataclasses.asdict(rs.footage)}
    if video == "mp4":
        extras["video_codec"] = codec
    return {"format": CONFIG_FORMAT, "complete": complete, "scene": sc.name, "seed": seed, "n_frames": n_frames,
            "fps": rs.fps, "marker_diameter_mm": rs.marker_diameter_mm,
            "video": video if video == "mp4" else video is not None, **extras,
            "volume": {"min_mm": sc.box_min_mm.tolist(), "max_mm": sc.box_max_mm.tolist()},
            "imaging": dataclasses.asdict(rs.imaging), "faults": dataclasses.asdict(rs.faults),
            "motion": dataclasses.asdict(rs.motion), "sync": dataclasses.asdict(rs.sync),
            "origin": dataclasses.asdict(rs.origin), **_wand_extras(rs)}


def _wand_extras(rs: RenderScene) -> dict:
    """``render_config.json``'s keys beyond a 3-marker session's (written only where they apply, so
    that a 3-marker session's file is as it was): the 2-marker wand and its ends, the single LED and
    its size, the background."""
    extras = {}
    if rs.scene.wand.n_markers == 2:
        extras["wand"] = {**wand_to_dict(rs.scene.wand), "end_diameters_mm": rs.wand_diameters_mm.tolist()}
    elif rs.scene.wand.is_led:
        extras["wand"] = {"kind": "led", "diameter_mm": float(rs.wand_diameters_mm[0])}
    if rs.background.n_points:
        extras["background"] = dataclasses.asdict(rs.background)
    return extras


def _object_words(rs: RenderScene) -> str:
    """The calibration object in the summary's words: ``3-marker wand (70 + 140 mm)``,
    ``2-marker wand (200 mm)`` or ``single LED (10 mm)``."""
    wand = rs.scene.wand
    if wand.is_led:
        return f"single LED ({rs.wand_diameters_mm[0]:g} mm)"
    if wand.n_markers == 2:
        return f"2-marker wand ({wand.ac_mm:g} mm)"
    return f"3-marker wand ({wand.ab_mm:g} + {wand.bc_mm:g} mm)"


def _prepare_out_dir(out_dir: Path) -> None:
    """Create ``out_dir``, or clear a previous render's frames from it; refuse any other content."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a folder")
    if not out_dir.exists():
        out_dir.mkdir(parents=True)
        return
    if not any(out_dir.iterdir()):
        return
    config = out_dir / GROUND_TRUTH / "render_config.json"
    if not config.is_file():
        raise ValueError(f"{out_dir}: folder is not empty and holds no previous render "
                         f"({GROUND_TRUTH}/render_config.json): choose an empty or new folder")
    try:
        old_names = list(read_json(out_dir / GROUND_TRUTH / "cameras.json"))
    except ValueError:
        old_names = []
    n_removed = 0
    for name in old_names:
        if not _SAFE_NAME.match(name) or name in RESERVED_FOLDER_NAMES:
            continue
        for base in (out_dir, out_dir / ORIGIN):
            folder = base / name
            if folder.is_dir():
                for f in folder.iterdir():
                    if _FRAME_FILE.match(f.name):
                        f.unlink()
                        n_removed += 1
                if not any(folder.iterdir()):
                    folder.rmdir()
            for f in (base / (name + VIDEO_SUFFIX), base / (name + ".mp4"), base / (name + "." + TIMESTAMPS)):
                if f.is_file():
                    f.unlink()
                    n_removed += 1
    if (out_dir / ORIGIN).is_dir() and not any((out_dir / ORIGIN).iterdir()):
        (out_dir / ORIGIN).rmdir()
    log.info("%s: removed %d frame, video and time-stamp files of the previous render", out_dir, n_removed)


def _wand_columns(plan: SessionPlan) -> tuple[list, list]:
    """The wand's marker slots (A, B, C or A, C) and their ``<m>_<axis>_mm`` column names."""
    wand = plan.render_scene.scene.wand
    return list(wand.marker_index), [f"{m}_{axis}_mm" for m in wand.marker_names for axis in "xyz"]


def _write_trajectory_csv(path: Path, plan: SessionPlan) -> None:
    traj = plan.trajectory
    index, columns = _wand_columns(plan)
    header = ["frame", "time_s"] + columns
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        pts = traj.markers_mm[:, index].reshape(traj.n_frames, len(columns)).tolist()
        writer.writerows([i, t] + p for i, (t, p) in enumerate(zip(traj.times_s.tolist(), pts)))


def _write_camera_frames_csv(path: Path, plan: SessionPlan) -> None:
    index, columns = _wand_columns(plan)
    header = ["camera", "frame", "time_s", "dropped"] + columns
    traj = plan.trajectory
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        for cp in plan.cameras:
            times = cp.clock.time_s
            same = times.shape == traj.times_s.shape and np.array_equal(times, traj.times_s)
            pts = (traj.markers_mm if same else traj.markers_at(times))[:, index].reshape(-1, len(columns)).tolist()
            writer.writerows([cp.camera.name, j, t, int(d)] + p
                             for j, (t, d, p) in enumerate(zip(times.tolist(), cp.dropped.tolist(), pts)))


def _write_points_xyz_csv(path: Path, xyz_mm: np.ndarray) -> None:
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["point", "x_mm", "y_mm", "z_mm"])
        writer.writerows([i, *p] for i, p in enumerate(xyz_mm.tolist()))


def _write_timestamps_csv(path: Path, frames, local_s: np.ndarray) -> None:
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["frame", "time_s"])
        writer.writerows([j, local_s[j]] for j in frames)


def _open_video(path: Path, fourccs: tuple, fps: float, width: int, height: int):
    """``(writer, fourcc)``: the first of ``fourccs`` OpenCV opens for writing ``path`` (grey)."""
    for fourcc in fourccs:
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), (width, height),
                                 isColor=False)
        if writer.isOpened():
            return writer, fourcc
        writer.release()
    raise OSError(f"{path}: OpenCV cannot write {' or '.join(fourccs)} video here (is this "
                  "opencv-contrib-python-headless with FFmpeg?); render without --video")


class _ImageSink:
    """Writes one camera's frames as PNG files into a folder, or as one video (``"ffv1"``, ``"mp4"``)."""

    def __init__(self, folder: Path, name: str, width: int, height: int, fps: float, n_frames: int, video):
        self.n_frames, self.video = n_frames, video
        folder.mkdir(parents=True, exist_ok=True)
        if video:
            suffix, fourccs = VIDEO_FORMATS[video]
            self.path = folder / (name + suffix)
            self.writer, self.fourcc = _open_video(self.path, fourccs, fps, width, height)
        else:
            self.path = folder / name
            self.path.mkdir(parents=True, exist_ok=True)

    def write(self, frame: int, image: np.ndarray) -> None:
        if self.video:
            self.writer.write(image)
            return
        path = self.path / frame_file_name(frame, self.n_frames)
        if not cv2.imwrite(str(path), image, PNG_PARAMS):
            raise OSError(f"{path}: could not write the PNG")

    def close(self) -> None:
        if self.video:
            self.writer.release()


def _write_images(frames, out: Path, plan: SessionPlan, n_frames: int, video, bar) -> str | None:
    """Write ``(cam_index, frame, image)`` items (camera by camera) under ``out``; the video fourcc
    used (the last camera's; every camera tries the same list), None for PNGs."""
    sink, current, fourcc = None, None, None
    try:
        for k, frame, image in frames:
            if k != current:
                if sink is not None:
                    sink.close()
                cam = plan.cameras[k].camera
                sink, current = _ImageSink(out, cam.name, cam.width, cam.height, plan.render_scene.fps, n_frames,
                                           video), k
                fourcc = getattr(sink, "fourcc", None)
            sink.write(frame, image)
            bar.step()
    finally:
        if sink is not None:
            sink.close()
    return fourcc


def _video_choice(video):
    """``video`` as None (PNGs), ``"ffv1"`` or ``"mp4"`` (``True`` = ``"ffv1"``)."""
    if video is False or video is None:
        return None
    if video is True:
        return "ffv1"
    if isinstance(video, str) and video in VIDEO_FORMATS:
        return video
    raise ValueError(f"video must be false, true, {' or '.join(map(repr, VIDEO_FORMATS))}, got {video!r}")


def _write_csv(path: Path, header: list, rows: list) -> None:
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)


def _with_sync(rs: RenderScene, sync) -> RenderScene:
    """``rs`` with the fields of ``sync`` (a dict of :class:`wandcal.renders.timing.SyncConfig` fields)
    replacing those of its camera clocks."""
    if not sync:
        return rs
    if not isinstance(sync, dict):
        raise ValueError(f"sync must be a dict of SyncConfig fields, got {type(sync).__name__}")
    known = [f.name for f in dataclasses.fields(rs.sync)]
    unknown = sorted(set(sync) - set(known))
    if unknown:
        raise ValueError(f"sync: unknown key(s) {', '.join(unknown)} (known: {', '.join(known)})")
    try:
        return dataclasses.replace(rs, sync=dataclasses.replace(rs.sync, **sync))
    except ValueError as e:
        raise ValueError(f"sync.{e}") from None


def run_render(preset_or_toml, out_dir, seed: int = 0, n_frames: int | None = None, progress=True,
               video=False, sync: dict | None = None) -> dict:
    """Render a procedural session with ground truth into ``out_dir``.

    Parameters
    ----------
    preset_or_toml : str or Path or RenderScene
        A preset name, a scene ``.toml`` file (:mod:`wandcal.renders.presets`), or a scene.
    out_dir : str or Path
        Output folder: created, or empty, or a previous render (whose frames are replaced).
    seed : int
        Seed (>= 0) of ``np.random.default_rng``: the same seed, scene and frame count give
        identical files.
    n_frames : int, optional
        Number of frames (default: the scene's).
    progress : bool or callable
        ``True``: a progress bar on a terminal, else a log line every 10 %; a callable is called
        as ``progress(done, total)`` after each image (session and origin capture); ``False``: silent.
    video : bool or str
        Write each camera as one video instead of a folder of PNGs (module docstring): ``True`` or
        ``"ffv1"``, a lossless ``<camera>.avi``; ``"mp4"``, a lossy ``<camera>.mp4`` (H.264 or
        MPEG-4 Part 2, whichever OpenCV can write).
    sync : dict, optional
        Fields of :class:`wandcal.renders.timing.SyncConfig` replacing the scene's camera clocks,
        e.g. ``{"max_offset_frames": 50, "jitter_ms": 0.5}`` (``--sync-offset``, ``--jitter-ms``,
        ``--clock-ppm``); each camera's true offset is in ``ground_truth/faults.json``.

    Returns
    -------
    dict
        ``scene``, ``object`` (:attr:`wandcal.calib.camera.Wand.kind`: ``"wand-3"``, ``"wand-2"``,
        ``"led"``, as the calibrate and detect reports), ``object_words`` (``"single LED (10 mm)"``,
        ``"2-marker wand (200 mm)"``, ...), ``out_dir``, ``seed``, ``n_frames``, ``cameras`` (per camera ``n_images``,
        ``n_dropped``, ``n_observed`` marker rows, ``n_distractors``, ``n_spurious``,
        ``n_occlusions``, ``start_offset_frames``, ``n_origin_observed``), ``n_images``,
        ``n_origin_images``, ``n_observations``, ``synchronised``, ``video`` (False, True for FFV1,
        ``"mp4"``), ``video_codec`` (the fourcc written, None for PNGs), ``n_fused`` (camera frames
        with fused markers), ``n_duplicated``, ``elapsed_s``,
        ``images_per_s``, ``frames_per_s`` (session frames, all cameras, per second).

    Raises
    ------
    ValueError
        Bad preset or scene file, bad seed or frame count, bad ``sync`` field, or an output
        folder that is neither empty nor a previous render.
    """
    t0 = time.perf_counter()
    seed = check_int(seed, "seed", ge=0)
    n_frames = None if n_frames is None else check_int(n_frames, "n_frames (--frames)", ge=1)
    video = _video_choice(video)
    rs = preset_or_toml if isinstance(preset_or_toml, RenderScene) else load_render_scene(preset_or_toml)
    rs = _with_sync(rs, sync)
    if video:
        check_footage_for_video(rs.footage, f"scene {rs.name}")
    for cam in rs.cameras:
        if not _SAFE_NAME.match(cam.name) or cam.name in RESERVED_FOLDER_NAMES:
            raise ValueError(f"camera name {cam.name!r} cannot be a folder name (letters, digits, '_', '.', '-'; "
                             f"not {' or '.join(map(repr, RESERVED_FOLDER_NAMES))})")
    out_dir = Path(out_dir)
    plan = plan_session(rs, n_frames, np.random.default_rng(int(seed)))
    n = plan.n_frames
    _prepare_out_dir(out_dir)
    gt = out_dir / GROUND_TRUTH
    gt.mkdir(exist_ok=True)
    write_json_atomic(gt / "render_config.json", _config_dict(rs, int(seed), n, video, complete=False))
    write_json_atomic(gt / "cameras.json", {c.name: {"width": c.width, "height": c.height} for c in rs.cameras})

    n_images = sum(int((~cp.dropped).sum()) for cp in plan.cameras)
    n_origin = len(plan.origin) * rs.origin.n_frames
    bar = Progress(n_images + n_origin, progress, f"render {rs.name}", unit="images")
    if not video:
        for cam in rs.cameras:
            (out_dir / cam.name).mkdir(exist_ok=True)
    codec = _write_images(iter_frames(plan), out_dir, plan, n, video, bar)
    if codec is not None:
        log.info("%s: videos written with fourcc %s", out_dir, codec)
    for cp in plan.cameras:
        name = cp.camera.name
        path = out_dir / (name + "." + TIMESTAMPS) if video else out_dir / name / TIMESTAMPS
        _write_timestamps_csv(path, np.flatnonzero(~cp.dropped).tolist(), cp.clock.local_s.tolist())
    if n_origin:
        _write_images(iter_origin_frames(plan), out_dir / ORIGIN, plan, rs.origin.n_frames, video, bar)

    write_json_atomic(gt / "rig.json", rig_to_dict(rs.scene.rig, rs.scene.wand))
    obs = plan.observations()
    # unsynchronised cameras: each camera's own frame numbers with the mid-exposure time on the
    # session clock, so that rows match by time, not by frame number
    write_observations_csv(gt / "observations.csv", obs, time_s=None if plan.synchronised else
                           np.stack([cp.clock.time_s for cp in plan.cameras]))
    _write_trajectory_csv(gt / "trajectory.csv", plan)
    _write_camera_frames_csv(gt / "camera_frames.csv", plan)
    if plan.origin:
        write_json_atomic(gt / "origin.json", origin_record(rs.origin, plan.origin, rs.marker_diameter_mm))
    if plan.background is not None:
        write_points_csv(gt / "points.csv", rs.scene.camera_names, plan.background.uv)
        _write_points_xyz_csv(gt / "points_xyz.csv", plan.background.xyz_mm)
    fused = fused_rows(plan) if rs.footage.fused_rate_hz > 0 else []
    if rs.footage.fused_rate_hz > 0:
        _write_csv(gt / "fused.csv", ["camera", "frame", "markers", "gap_px"], fused)
    duplicates = duplicate_rows(plan)
    if rs.footage.duplicate_rate > 0:
        _write_csv(gt / "duplicates.csv", ["camera", "frame", "source_frame"], duplicates)
    faults = faults_record(plan)
    faults["seed"] = int(seed)
    write_json_atomic(gt / "faults.json", faults)
    write_json_atomic(gt / "render_config.json", _config_dict(rs, int(seed), n, video, complete=True, codec=codec))

    elapsed = time.perf_counter() - t0
    cameras = {}
    for cp in plan.cameras:
        cameras[cp.camera.name] = {"n_images": int((~cp.dropped).sum()), "n_dropped": int(cp.dropped.sum()),
                                   "n_observed": int(cp.observed.sum()), "n_distractors": len(cp.distractors),
                                   "n_spurious": len(cp.spurious), "n_occlusions": sum(m in rs.scene.wand.marker_index for m, _, _ in cp.occlusion_events),
                                   "start_offset_frames": int(cp.clock.offset_frames)}
    for op in plan.origin:
        cameras[op.camera.name]["n_origin_observed"] = int(op.observed.sum())
    report = {"scene": rs.name, "object": rs.scene.wand.kind, "object_words": _object_words(rs),
              "out_dir": str(out_dir), "seed": int(seed),
              "n_frames": n, "cameras": cameras,
              "n_images": n_images, "n_origin_images": n_origin, "n_observations": int(np.isfinite(obs.uv[..., 0]).sum()),
              "synchronised": plan.synchronised, "video": video if video == "mp4" else video is not None,
              "video_codec": codec, "n_fused": len(fused), "n_duplicated": len(duplicates), "elapsed_s": elapsed,
              "images_per_s": (n_images + n_origin) / elapsed, "frames_per_s": n / elapsed}
    log.info("rendered %s: %d cameras x %d frames in %.1f s (%.1f frames/s)", rs.name, len(rs.cameras), n, elapsed,
             report["frames_per_s"])
    return report


def format_render_summary(report: dict) -> str:
    """A short table: per camera images, dropped frames, ground-truth marker rows, faults, start offset
    (frames) and origin markers observed."""
    lines = [f"{report['scene']}: {len(report['cameras'])} cameras x {report['n_frames']} frames, seed "
             f"{report['seed']}, {report['object_words']}, {report['elapsed_s']:.1f} s "
             f"({report['frames_per_s']:.1f} frames/s, "
             f"{report['images_per_s']:.0f} images/s)",
             f"{'camera':<10} images  dropped  observed  distractors  spurious  occlusions  offset  origin"]
    for name, c in report["cameras"].items():
        origin = f"{c['n_origin_observed']}/3" if "n_origin_observed" in c else "-"
        lines.append(f"{name:<10} {c['n_images']:6d}  {c['n_dropped']:7d}  {c['n_observed']:8d}  "
                     f"{c['n_distractors']:11d}  {c['n_spurious']:8d}  {c['n_occlusions']:10d}  "
                     f"{c.get('start_offset_frames', 0):6d}  {origin:>6}")
    if report.get("video_codec"):
        lines.append(f"videos: fourcc {report['video_codec']}")
    if report.get("n_fused"):
        lines.append(f"footage: {report['n_fused']} camera frames with fused markers (ground_truth/fused.csv)")
    if report.get("n_duplicated"):
        lines.append(f"footage: {report['n_duplicated']} duplicated frames (ground_truth/duplicates.csv)")
    lines.append(f"wrote {report['out_dir']} (frames) and {Path(report['out_dir']) / GROUND_TRUTH}")
    return "\n".join(lines)
