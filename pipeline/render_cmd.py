"""``wandcal render``: a procedural wand session written as a frames folder with its ground truth.

Layout written into ``out_dir`` (DESIGN.md, Files)::

    <camera>/<frame>.png              8-bit grey, frame number zero-padded to 6 digits; dropped
                                      frames have no file
    ground_truth/rig.json             the true rig (pipeline.io.rig_to_dict)
    ground_truth/observations.csv     exact projections of the markers that are fully visible
                                      and separate (sample_renders.render)
    ground_truth/trajectory.csv       frame,time_s,A_x_mm,...,C_z_mm (world frame)
    ground_truth/faults.json          every injected fault (sample_renders.render.faults_record)
    ground_truth/cameras.json         {"<camera>": {"width": W, "height": H}}
    ground_truth/render_config.json   the resolved scene and settings, the seed, "complete"

``render_config.json`` is written first with ``"complete": false`` and rewritten with ``true`` at
the end, so an interrupted render is recognisable. A folder that is not empty is refused unless it
holds a previous render; then that render's frame files are removed before the new one is written.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import re
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from calib.observations import MARKERS
from pipeline.atomic import atomic_open, write_json_atomic
from pipeline.io import read_json, rig_to_dict, write_observations_csv
from sample_renders.presets import PRESETS, render_scene_by_name, render_scene_from_toml
from sample_renders.render import RenderScene, SessionPlan, faults_record, iter_frames, plan_session

__all__ = ["run_render", "load_render_scene", "format_render_summary", "frame_file_name"]

log = logging.getLogger(__name__)

GROUND_TRUTH = "ground_truth"
CONFIG_FORMAT = "wandcal-render/1"
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
"""Huffman coding only: for noisy IR frames it is both the fastest and the smallest of zlib's modes
(about 0.23 MB for 1024 x 768 at 1 DN read noise: near the entropy of the noise)."""
if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # unfiltered rows: faster and smaller still for sensor noise
    PNG_PARAMS += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
_FRAME_FILE = re.compile(r"^\d+\.png$")
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def frame_file_name(frame: int, n_frames: int) -> str:
    """``000123.png``: the frame number zero-padded to 6 digits (more if ``n_frames`` needs it)."""
    return f"{frame:0{max(6, len(str(n_frames - 1)))}d}.png"


def load_render_scene(preset_or_toml) -> RenderScene:
    """A preset name (``ci-small``, ``paper6``, ``studio12``, ``stress``) or a scene ``.toml`` file.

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


def _config_dict(rs: RenderScene, seed: int, n_frames: int, complete: bool) -> dict:
    sc = rs.scene
    return {"format": CONFIG_FORMAT, "complete": complete, "scene": sc.name, "seed": seed, "n_frames": n_frames,
            "fps": rs.fps, "marker_diameter_mm": rs.marker_diameter_mm,
            "volume": {"min_mm": sc.box_min_mm.tolist(), "max_mm": sc.box_max_mm.tolist()},
            "imaging": dataclasses.asdict(rs.imaging), "faults": dataclasses.asdict(rs.faults),
            "motion": dataclasses.asdict(rs.motion)}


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
        if not _SAFE_NAME.match(name):
            continue
        folder = out_dir / name
        if folder.is_dir():
            for f in folder.iterdir():
                if _FRAME_FILE.match(f.name):
                    f.unlink()
                    n_removed += 1
    log.info("%s: removed %d frame files of the previous render", out_dir, n_removed)


def _write_trajectory_csv(path: Path, plan: SessionPlan) -> None:
    traj = plan.trajectory
    header = ["frame", "time_s"] + [f"{m}_{axis}_mm" for m in MARKERS for axis in "xyz"]
    with atomic_open(path, newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        pts = traj.markers_mm.reshape(traj.n_frames, 9).tolist()
        writer.writerows([i, t] + p for i, (t, p) in enumerate(zip(traj.times_s.tolist(), pts)))


class _Progress:
    """A one-line progress bar on stderr when it is a terminal, else a log line every 10 %."""

    def __init__(self, total: int, enabled, label: str):
        self.total, self.label, self.done = max(total, 1), label, 0
        self.callback = enabled if callable(enabled) else None
        self.enabled = bool(enabled)
        self.tty = self.enabled and self.callback is None and sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.next_log = 0.1

    def step(self) -> None:
        self.done += 1
        if self.callback is not None:
            self.callback(self.done, self.total)
        elif self.tty:
            frac = self.done / self.total
            bar = "#" * int(30 * frac)
            rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} ({rate:.0f} frames/s)")
            if self.done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif self.enabled and self.done / self.total >= self.next_log:
            log.info("%s: %d/%d frames", self.label, self.done, self.total)
            self.next_log += 0.1


def run_render(preset_or_toml, out_dir, seed: int = 0, n_frames: int | None = None, progress=True) -> dict:
    """Render a procedural session with ground truth into ``out_dir``.

    Parameters
    ----------
    preset_or_toml : str or Path or RenderScene
        A preset name, a scene ``.toml`` file (:mod:`sample_renders.presets`), or a scene.
    out_dir : str or Path
        Output folder: created, or empty, or a previous render (whose frames are replaced).
    seed : int
        Seed (>= 0) of ``np.random.default_rng``: the same seed, scene and frame count give
        identical files.
    n_frames : int, optional
        Number of frames (default: the scene's).
    progress : bool or callable
        ``True``: a progress bar on a terminal, else a log line every 10 %; a callable is called
        as ``progress(done, total)`` after each image; ``False``: silent.

    Returns
    -------
    dict
        ``scene``, ``out_dir``, ``seed``, ``n_frames``, ``cameras`` (per camera ``n_images``,
        ``n_dropped``, ``n_observed`` marker rows, ``n_distractors``, ``n_spurious``,
        ``n_occlusions``), ``n_images``, ``n_observations``, ``elapsed_s``, ``images_per_s``,
        ``frames_per_s`` (session frames, all cameras, per second).

    Raises
    ------
    ValueError
        Bad preset or scene file, bad seed or frame count, or an output folder that is neither
        empty nor a previous render.
    """
    t0 = time.perf_counter()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if n_frames is not None and (isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer))
                                 or n_frames < 1):
        raise ValueError(f"n_frames (--frames) must be an integer >= 1, got {n_frames!r}")
    rs = preset_or_toml if isinstance(preset_or_toml, RenderScene) else load_render_scene(preset_or_toml)
    for cam in rs.cameras:
        if not _SAFE_NAME.match(cam.name) or cam.name == GROUND_TRUTH:
            raise ValueError(f"camera name {cam.name!r} cannot be a folder name (letters, digits, '_', '.', '-'; "
                             f"not {GROUND_TRUTH!r})")
    out_dir = Path(out_dir)
    plan = plan_session(rs, n_frames, np.random.default_rng(int(seed)))
    n = plan.n_frames
    _prepare_out_dir(out_dir)
    gt = out_dir / GROUND_TRUTH
    gt.mkdir(exist_ok=True)
    write_json_atomic(gt / "render_config.json", _config_dict(rs, int(seed), n, complete=False))
    write_json_atomic(gt / "cameras.json", {c.name: {"width": c.width, "height": c.height} for c in rs.cameras})
    for cam in rs.cameras:
        (out_dir / cam.name).mkdir(exist_ok=True)

    n_images = sum(int((~cp.dropped).sum()) for cp in plan.cameras)
    bar = _Progress(n_images, progress, f"render {rs.name}")
    names = plan.camera_names
    for k, frame, image in iter_frames(plan):
        path = out_dir / names[k] / frame_file_name(frame, n)
        if not cv2.imwrite(str(path), image, PNG_PARAMS):
            raise OSError(f"{path}: could not write the PNG")
        bar.step()

    write_json_atomic(gt / "rig.json", rig_to_dict(rs.scene.rig, rs.scene.wand))
    obs = plan.observations()
    write_observations_csv(gt / "observations.csv", obs)
    _write_trajectory_csv(gt / "trajectory.csv", plan)
    faults = faults_record(plan)
    faults["seed"] = int(seed)
    write_json_atomic(gt / "faults.json", faults)
    write_json_atomic(gt / "render_config.json", _config_dict(rs, int(seed), n, complete=True))

    elapsed = time.perf_counter() - t0
    cameras = {}
    for cp in plan.cameras:
        cameras[cp.camera.name] = {"n_images": int((~cp.dropped).sum()), "n_dropped": int(cp.dropped.sum()),
                                   "n_observed": int(cp.observed.sum()), "n_distractors": len(cp.distractors),
                                   "n_spurious": len(cp.spurious), "n_occlusions": len(cp.occlusion_events)}
    report = {"scene": rs.name, "out_dir": str(out_dir), "seed": int(seed), "n_frames": n, "cameras": cameras,
              "n_images": n_images, "n_observations": int(np.isfinite(obs.uv[..., 0]).sum()),
              "elapsed_s": elapsed, "images_per_s": n_images / elapsed, "frames_per_s": n / elapsed}
    log.info("rendered %s: %d cameras x %d frames in %.1f s (%.1f frames/s)", rs.name, len(names), n, elapsed,
             report["frames_per_s"])
    return report


def format_render_summary(report: dict) -> str:
    """A short table: per camera images, dropped frames, ground-truth marker rows, faults."""
    lines = [f"{report['scene']}: {len(report['cameras'])} cameras x {report['n_frames']} frames, seed "
             f"{report['seed']}, {report['elapsed_s']:.1f} s ({report['frames_per_s']:.1f} frames/s, "
             f"{report['images_per_s']:.0f} images/s)",
             f"{'camera':<10} images  dropped  observed  distractors  spurious  occlusions"]
    for name, c in report["cameras"].items():
        lines.append(f"{name:<10} {c['n_images']:6d}  {c['n_dropped']:7d}  {c['n_observed']:8d}  "
                     f"{c['n_distractors']:11d}  {c['n_spurious']:8d}  {c['n_occlusions']:10d}")
    lines.append(f"wrote {report['out_dir']} (frames) and {Path(report['out_dir']) / GROUND_TRUTH}")
    return "\n".join(lines)
