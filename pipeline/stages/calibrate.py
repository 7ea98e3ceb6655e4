"""The calibrate stage: a frames folder or a work folder in; ``rig.json`` and ``report.json`` out.

``run_calibrate`` is the composition of the steps, each a ``run_<step>`` with a typed result
that writes its own product into ``OUT/work``::

    input       frames folder -> detect (wandcal.stages.detect)      blobs.csv, observations.csv, cameras.json
                blobs.csv     -> identify (wandcal.stages.identify)
                observations.csv is read as it is
    synchronize (wandcal.stages.synchronize)                           samples.csv, sync.json
    start       the paper's method (wandcal.stages.start)              start stage cache
    bundle      bundle adjustment, clock checks (wandcal.stages.bundle) bundle and clocks stage caches
    scale       a single LED's --scale (wandcal.stages.scale)
    world frame the origin triangle (wandcal.stages.origin)
    report      (wandcal.stages.report)                                OUT/report.json, then OUT/rig.json
    record      with --rerun (wandcal.stages.record)                   OUT/recording.rrd, coverage images

A re-run reuses every cached step whose inputs and settings are unchanged
(:mod:`wandcal.stages.cache`); ``rig.json`` and ``report.json`` are written only on success.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from pathlib import Path

import numpy as np

from wandcal.calib import paper
from wandcal.calib.bundle import BundleConfig
from wandcal.calib.camera import Rig, Wand
from wandcal.calib.checks import check_bool, check_positive, check_wand_markers
from wandcal.calib.errors import CalibrationError
from wandcal.calib.evaluate import evaluate_rig
from wandcal.calib.observations import markers_shown
from wandcal.executors import import_in_background
from wandcal.formats.atomic import remove_stale_temporaries, write_json_files_atomic
from wandcal.formats.lock import folder_lock
from wandcal.formats.json_io import read_cameras_json, read_frame_offsets, read_observations_csv, rig_to_dict
from wandcal.stages.axis import AXIS_FILE
from wandcal.stages.bundle import run_bundle, with_clock_checks
from wandcal.stages.cache import StageCache
from wandcal.stages.ingest import discover_session
from wandcal.calib.rejections import without_rejected
from wandcal.stages.report import build_report, bundle_report, finite, finite_floats
from wandcal.stages.scale import rescale_report, run_scale
from wandcal.stages.start import run_start
from wandcal.stages.synchronize import SyncConfig, run_synchronize, write_sync

__all__ = ["METHODS", "WORK_SUBDIR", "CalibrateConfig", "CalibrateResult", "InputResult", "check_writable_folder",
           "find_work_files", "load_input", "run_calibrate"]

log = logging.getLogger(__name__)

METHODS = ("paper", "bundle")
KNOWN_INTRINSICS = ("fixed", "prior", "free")
"""How known intrinsics (``--intrinsics-from``, a work folder's ``intrinsics.json``) are used:
held (``fixed``), a start and a prior (``prior``, the default), or only a start (``free``)."""
WORK_SUBDIR = "work"
"""Sub-folder of OUT_DIR where a calibration keeps its steps' products and caches."""


@dataclasses.dataclass(frozen=True)
class CalibrateConfig:
    """Everything a calibration is told.

    Attributes
    ----------
    wand : Wand
        Marker spacings in mm.
    method : {"bundle", "paper"}
        ``"paper"``: Fu, Quan and Cai's method alone. ``"bundle"`` (default): its result refined
        by the global bundle adjustment (:func:`wandcal.calib.bundle.bundle_adjust`).
    reference : str, optional
        Camera whose frame is the world frame; by default the method chooses.
    paper : wandcal.calib.paper.PaperConfig
    bundle : wandcal.calib.bundle.BundleConfig
        Used by ``method="bundle"`` only.
    sync : wandcal.stages.synchronize.SyncConfig
    origin_dir : str or Path, optional
        Frames of the origin triangle (one sub-folder or video per camera): the rig is then
        expressed in the triangle's frame, X along its x leg, Y along its y leg, Z = X x Y, mm
        (:func:`wandcal.stages.origin.run_origin`); otherwise in the reference camera's frame.
    origin_legs_mm : (float, float)
        The triangle's leg lengths |OX|, |OY| (mm).
    origin_below : bool
        The cameras look at the origin triangle from below (``--origin-below``): accept a frame
        whose Z points away from every camera, which is otherwise refused as swapped legs or a
        mirrored triangle (:func:`wandcal.calib.world.locate_origin_triangle`).
    jobs : int
        Detection worker processes when the input is a frames folder.
    scheduler : str, optional
        Run the detection on a Dask cluster instead (``tcp://host:8786``, or ``local`` /
        ``local:N``; :mod:`wandcal.executors`).
    rerun : bool
        Also write ``OUT/recording.rrd`` and ``OUT/coverage_<camera>.png``
        (:mod:`wandcal.stages.record`) once the rig and report are written.
    overwrite : bool
        Recompute every step; by default each one whose inputs and settings are unchanged is
        reused from ``OUT/work``.
    intrinsics_from : str or Path, optional
        Known intrinsics (K, distortion) of some or all cameras
        (:func:`wandcal.formats.intrinsics.read_intrinsics`: an easyWand camera profile, an
        anipose ``calibration.toml``, an OpenCV ``FileStorage`` yml, a ``rig.json`` or an
        ``intrinsics.json``). By default a work folder's own ``intrinsics.json`` is read, if
        there is one.
    known_intrinsics : {"fixed", "prior", "free"}, optional
        What the known intrinsics do (:data:`KNOWN_INTRINSICS`). They always start the fit (the
        pairs' start undistorts with them and holds their focals, except with ``free``); then
        ``fixed``: held, only the poses refined (every camera must be known); ``prior``: a
        Gaussian prior (:class:`wandcal.calib.priors.IntrinsicsPrior`, default sigmas) in the
        bundle adjustment, whose model ``bundle.intrinsics`` still chooses (``auto``: by held-out
        error); ``free``: no prior. None (default): ``prior`` when there are known intrinsics;
        given without any, a ValueError.
    wand_ends : ("small", "large") or ("large", "small"), optional
        A 2-marker wand from frames or ``blobs.csv``: its ends labelled by blob area, A the
        smaller (``small,large``) or the larger ball (:mod:`wandcal.stages.ends`); by default by
        epipolar votes across the cameras.
    scale : (str, str, float) or Path, optional
        A single LED (:meth:`Wand.led`) gives no scale: ``(camera_a, camera_b, distance_mm)``
        sets it from the known distance between two cameras' centres (``--scale A,B=MM``), a
        ``rig.json`` path from a wand calibration of the same cameras (``--scale RIG.json``: the
        median ratio of their camera distances, :func:`wandcal.calib.scale.rig_distance_scale`).
        Without it (and without an origin triangle, whose legs then set it) the rig is up to
        scale (:data:`wandcal.calib.point_start.NOMINAL_SPREAD`), and the report says so.
    """

    wand: Wand
    method: str = "bundle"
    reference: str | None = None
    paper: paper.PaperConfig = dataclasses.field(default_factory=paper.PaperConfig)
    bundle: BundleConfig = dataclasses.field(default_factory=BundleConfig)
    sync: SyncConfig = dataclasses.field(default_factory=SyncConfig)
    origin_dir: object = None
    origin_legs_mm: tuple = (400.0, 300.0)
    origin_below: bool = False
    jobs: int = 1
    scheduler: str | None = None
    rerun: bool = False
    overwrite: bool = False
    intrinsics_from: object = None
    known_intrinsics: str | None = None
    wand_ends: tuple | None = None
    scale: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.wand, Wand):
            raise ValueError(f"wand must be a wandcal.calib.camera.Wand, got {type(self.wand).__name__}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.wand.is_led and self.method == "paper":
            raise ValueError("--method paper is Fu, Quan and Cai's wand method: a single LED (--object led) is "
                             "calibrated with --method bundle (the default)")
        if self.scale is not None:
            if not self.wand.is_led:
                raise ValueError("--scale is for a single LED (--object led): a wand's length sets the scale")
            if isinstance(self.scale, Path):
                pass
            elif (not isinstance(self.scale, (tuple, list)) or len(self.scale) != 3
                    or not all(isinstance(n, str) and n for n in self.scale[:2])):
                raise ValueError(f"scale must be (camera_a, camera_b, distance_mm) or a rig.json Path, got "
                                 f"{self.scale!r}")
            else:
                object.__setattr__(self, "scale", (self.scale[0], self.scale[1],
                                                   check_positive(self.scale[2], "--scale distance (mm)")))
        for name, kind in (("paper", paper.PaperConfig), ("bundle", BundleConfig), ("sync", SyncConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__module__}.{kind.__name__}, got "
                                 f"{type(getattr(self, name)).__name__}")
        if self.reference is not None and not isinstance(self.reference, str):
            raise ValueError(f"reference must be a camera name, got {self.reference!r}")
        object.__setattr__(self, "origin_below", check_bool(self.origin_below, "origin_below"))
        if self.origin_below and self.origin_dir is None:
            raise ValueError("origin_below (--origin-below) is given without an origin folder (--origin DIR)")
        if self.known_intrinsics is not None and self.known_intrinsics not in KNOWN_INTRINSICS:
            raise ValueError(f"known_intrinsics must be one of {', '.join(KNOWN_INTRINSICS)} or None, got "
                             f"{self.known_intrinsics!r}")
        if self.intrinsics_from is not None:
            if not isinstance(self.intrinsics_from, (str, Path)) or not str(self.intrinsics_from):
                raise ValueError(f"intrinsics_from must be a file path, got {self.intrinsics_from!r}")
            object.__setattr__(self, "intrinsics_from", Path(self.intrinsics_from))


@dataclasses.dataclass(frozen=True, eq=False)
class InputResult:
    """What the input gave: ``specs`` (cameras.json), ``tracks`` (camera -> CameraTrack, the wand's
    frames before matching in time), the files read, ``ordering`` (the identify stage's counts
    per camera for a ``blobs.csv``, else None), ``detection`` (the detect report when the
    input was a frames folder, else None), ``intrinsics`` (the known-intrinsics file read,
    :class:`wandcal.formats.intrinsics.KnownIntrinsics`, else None) with ``known`` (camera ->
    Intrinsics, the session's cameras it gives) and ``intrinsics_mode`` (what they do,
    :data:`KNOWN_INTRINSICS`; None without them), and ``points`` (the work folder's
    ``points.csv`` as :class:`wandcal.calib.points.BackgroundPoints`, else None) from
    ``points_path``."""

    specs: list
    tracks: dict
    cameras_path: Path
    data_path: Path
    ordering: dict | None
    detection: dict | None
    intrinsics: object = None
    known: dict = dataclasses.field(default_factory=dict)
    intrinsics_mode: str | None = None
    points: object = None
    points_path: Path | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class CalibrateResult:
    """A finished calibration: ``rig`` (in its final world frame), ``report`` (as written to
    ``report.json``; with ``--rerun`` plus ``recording``, which is not in the file) and
    ``timings_s`` (seconds per step, also in the report)."""

    rig: Rig
    report: dict
    timings_s: dict


def check_writable_folder(folder: Path) -> None:
    """Refuse, before any work, an output folder that could not be written at the end.

    Raises
    ------
    ValueError
        ``folder`` (or the nearest part of its path that exists) is not a folder, or is not
        writable by this process; the message names it.
    """
    import os

    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        what = "exists and is not a folder" if existing == folder else f"cannot be created: {existing} is not a folder"
        raise ValueError(f"{folder}: {what}")
    if not os.access(existing, os.W_OK | os.X_OK):
        where = "" if existing == folder else f" (cannot create it in {existing})"
        raise ValueError(f"{folder}: output folder is not writable{where}")


def find_work_files(input_dir) -> tuple[Path, Path] | None:
    """``(cameras.json, observations.csv or blobs.csv)`` paths of a work folder, or None for a
    frames folder (one sub-folder or video per camera, :mod:`wandcal.stages.ingest`).

    ``observations.csv`` is preferred; ``blobs.csv`` is used when it is the only one.

    Raises
    ------
    ValueError
        If ``input_dir`` is not a folder, or holds neither file nor any camera. A missing
        ``cameras.json`` is reported by :func:`wandcal.formats.json_io.read_cameras_json`.
    """
    folder = Path(input_dir)
    if not folder.exists():
        raise ValueError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise ValueError(f"{folder}: expected a frames folder or a work folder holding cameras.json and "
                         "observations.csv")
    for name in ("observations.csv", "blobs.csv"):
        if (folder / name).exists():
            return folder / "cameras.json", folder / name
    from wandcal.stages.ingest import is_camera_entry

    if any(is_camera_entry(p) for p in folder.iterdir()):
        return None
    raise ValueError(f"{folder}: neither a work folder (observations.csv or blobs.csv with cameras.json) nor a "
                     "frames folder (one sub-folder of frames or one video per camera)")


def _check_two_cameras(names: list, where: str) -> None:
    """A calibration needs two cameras or more: ValueError naming the one found, before any work."""
    if len(names) == 1:
        raise ValueError(f"{where}: only one camera found ({names[0]}): a rig calibration needs two or more cameras "
                         "that see the wand (one sub-folder or video per camera)")


def load_input(input_dir, out_dir: Path, config: CalibrateConfig) -> InputResult:
    """Each camera's wand frames from ``input_dir``: a frames folder is detected into
    ``OUT/work`` first (:func:`wandcal.stages.detect.run_detect`, reused while the frames and
    settings are unchanged; kept whatever the calibration does next), a ``blobs.csv`` identified
    (:func:`wandcal.stages.identify.run_identify`), an ``observations.csv`` read. Of a work
    folder also its ``points.csv`` (background points, :mod:`wandcal.formats.points_csv`) and its
    ``intrinsics.json`` unless ``config.intrinsics_from`` names another file (read before any
    detection); see :class:`InputResult`.

    Raises
    ------
    ValueError
        Besides the readers' and the detection's: a 2-marker wand with frames or ``blobs.csv``
        (identified for 3-marker wands only, :func:`wandcal.stages.identify.check_identifiable`),
        or an ``observations.csv`` whose markers are not the wand's (B rows with a 2-marker
        wand, none with a 3-marker one; the message says which wand the file shows); a bad
        ``points.csv`` or known-intrinsics file (naming it, the line or camera).
    """
    from wandcal.stages.ingest import discover_session

    work_files, detection = find_work_files(input_dir), None
    given = None  # --intrinsics-from: read (and refused if bad) before any work
    if config.intrinsics_from is not None:
        from wandcal.formats.intrinsics import read_intrinsics

        given = read_intrinsics(config.intrinsics_from)
    if work_files is None:
        from wandcal.stages.detect import run_detect

        _check_two_cameras([c.name for c in discover_session(input_dir).cameras], f"frames folder {input_dir}")
        work = out_dir / WORK_SUBDIR
        detection = run_detect(input_dir, work, wand=config.wand, wand_ends=config.wand_ends, jobs=config.jobs,
                               reuse=not config.overwrite, resume=not config.overwrite,
                               scheduler=config.scheduler)
        cameras_path, data_path = work / "cameras.json", work / "observations.csv"
    else:
        cameras_path, data_path = work_files
    specs = read_cameras_json(cameras_path)
    _check_two_cameras([spec.name for spec in specs], str(cameras_path))
    extras = _known_intrinsics(config, specs, given, None if work_files is None else cameras_path.parent)
    points_path = None if work_files is None else cameras_path.parent / "points.csv"
    if points_path is not None and points_path.is_file():
        from wandcal.formats.points_csv import read_points_csv

        extras.update(points=read_points_csv(points_path, specs), points_path=points_path)
    if data_path.name == "blobs.csv":
        from wandcal.stages.identify import run_identify

        identified = run_identify(data_path, specs, config.wand, wand_ends=config.wand_ends)
        return InputResult(specs, identified.tracks, cameras_path, data_path, identified.stats, detection, **extras)
    tracks = read_observations_csv(data_path, specs)
    uv = np.concatenate([t.uv for t in tracks.values()]) if tracks else np.zeros((0, 3, 2))
    check_wand_markers(config.wand, markers_shown(uv), "wand (--wand)", f"the rows of {data_path}")
    return InputResult(specs, tracks, cameras_path, data_path, None, detection, **extras)


def _known_intrinsics(config: CalibrateConfig, specs, given, work_dir: Path | None) -> dict:
    """``intrinsics``, ``known`` and ``intrinsics_mode`` of :class:`InputResult`: the file of
    ``--intrinsics-from``, else the work folder's ``intrinsics.json``, matched to ``specs``.

    Raises
    ------
    ValueError
        Besides the reader's (:mod:`wandcal.formats.intrinsics`): ``fixed``/``prior``/``free``
        without known intrinsics, ``fixed`` with some cameras unknown.
    """
    if given is None and work_dir is not None and (work_dir / "intrinsics.json").is_file():
        from wandcal.formats.intrinsics import read_intrinsics

        given = read_intrinsics(work_dir / "intrinsics.json")
    if given is None:
        if config.known_intrinsics is not None:
            raise ValueError(f"--intrinsics {config.known_intrinsics} needs known intrinsics: give --intrinsics-from "
                             "FILE (an easyWand profile, calibration.toml, calibration.yml, rig.json or "
                             "intrinsics.json), or a work folder holding intrinsics.json")
        return {}
    from wandcal.formats.intrinsics import match_intrinsics  # imported only with known intrinsics

    known_file, path = given, given.path
    known = match_intrinsics(known_file, specs)
    mode = config.known_intrinsics or "prior"
    unknown = [s.name for s in specs if s.name not in known]
    if mode == "fixed" and unknown:
        raise ValueError(f"--intrinsics fixed holds every camera's intrinsics, but {path} has none for "
                         f"{', '.join(unknown)}: use --intrinsics prior (the default) or free, or give them all")
    if unknown:
        log.warning("%s gives no intrinsics for camera(s) %s: they are calibrated without (the report lists which "
                    "cameras had known intrinsics)", path, ", ".join(unknown))
    return {"intrinsics": known_file, "known": known, "intrinsics_mode": mode}


def run_calibrate(input_dir, out_dir, config: CalibrateConfig) -> CalibrateResult:
    """Calibrate the rig of a frames or work folder and write ``OUT/rig.json`` and ``OUT/report.json``.

    Parameters
    ----------
    input_dir : str or Path
        Work folder holding ``cameras.json`` and ``observations.csv`` (or ``blobs.csv``), or a
        frames folder: then the detect stage runs first into ``OUT/work``.
    out_dir : str or Path
        Output folder, created if needed.
    config : CalibrateConfig

    Returns
    -------
    CalibrateResult

    Raises
    ------
    ValueError
        Bad input: a reference camera that is not in ``cameras.json``, or any problem reading the
        files (message names the file, line, camera or key).
    wandcal.calib.CalibrationError
        The data are valid but too weak to calibrate: ``rig.json`` and ``report.json`` are not
        written (nor for a ValueError). Or the rig was calibrated but the origin triangle was not
        found: the rig is written in the reference camera's frame (``report.json`` ``origin``
        holds the error), then this is raised. With ``config.rerun``, a failure of the start or
        the bundle adjustment leaves ``OUT/recording.rrd`` drawing what was found
        (:func:`wandcal.stages.record.run_failure_record`), named in the message.
    """
    if not isinstance(config, CalibrateConfig):
        raise ValueError(f"config must be a wandcal.stages.calibrate.CalibrateConfig, got {type(config).__name__}")
    out_dir = Path(out_dir)
    check_writable_folder(out_dir)
    if config.origin_dir is not None:  # before any work: a wrong folder must not cost a calibration
        if not Path(config.origin_dir).is_dir():
            raise ValueError(f"{config.origin_dir}: no such folder (--origin: the origin triangle's frames)")
        discover_session(config.origin_dir)
    with folder_lock(out_dir, "calibrate"):  # one writer per OUT (OUT/work included)
        return _calibrate_locked(input_dir, out_dir, config)


def _calibrate_locked(input_dir, out_dir: Path, config: CalibrateConfig) -> CalibrateResult:
    """:func:`run_calibrate`'s work, once its arguments are checked and OUT is locked."""
    remove_stale_temporaries(out_dir)  # a killed run's half-written files (the work folder's: StageCache)
    if config.rerun:
        import_in_background("rerun")
    timings, clock = {}, time.perf_counter()
    bundle_parts = {}  # the bundle step's parts (calib.bundle's timings_s), when it ran

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[step] = now - clock
        clock = now

    work = out_dir / WORK_SUBDIR
    inputs = load_input(input_dir, out_dir, config)
    lap("input")
    names = [s.name for s in inputs.specs]
    metric = None
    if isinstance(config.scale, Path):  # read before any calibration work
        from wandcal.formats.json_io import read_rig_json

        metric = read_rig_json(config.scale)[0]
    unknown = [] if config.scale is None or metric is not None else [n for n in config.scale[:2] if n not in names]
    if unknown:  # before any calibration work
        raise ValueError(f"{inputs.cameras_path}: --scale names camera(s) {', '.join(unknown)}, not among "
                         f"{', '.join(names)}")
    if config.reference is not None and config.reference not in names:
        raise ValueError(f"{inputs.cameras_path}: reference camera {config.reference!r} is not one of "
                         f"{', '.join(names)}")
    sync = run_synchronize(inputs.tracks, _sync_config(config.sync, inputs.cameras_path), work)
    lap("synchronize")
    log.info("calibrating %d cameras from %d samples (method %s)", len(names), sync.obs.n_samples, config.method)
    try:
        stages = StageCache(work, enabled=not config.overwrite)
        start = run_start(sync.obs, inputs.specs, config.wand, config.reference, config.method, config.paper, stages,
                          known=inputs.known, refine_known=inputs.intrinsics_mode == "free",
                          fisheye=config.method == "bundle" and config.bundle.intrinsics == "fisheye")
        lap("start")
        result, rig, fit, clock_checks, used = start.paper, start.paper.rig, None, [], sync.obs
        if config.method == "paper" and inputs.points is not None:
            log.warning("%s: background points are used by the bundle adjustment only (--method bundle); "
                        "--method paper ignores them", inputs.points_path)
        if config.method == "bundle":
            bundle_config, prior = bundle_settings(config.bundle, inputs.intrinsics_mode, inputs.known,
                                                   start.paper.rig)
            step = run_bundle(sync, inputs.tracks, start, config.wand, bundle_config, config.sync, stages,
                              intrinsics_prior=prior, points=inputs.points)
            if step.sync is not sync:  # a clock shift was undone: the samples calibrated are the re-matched ones
                sync = step.sync
                write_sync(work, sync)
            fit, clock_checks, rig = step.fit, step.clock_checks, step.fit.rig
            used = without_rejected(sync.obs, fit.rejected)
            lap("bundle")
            bundle_parts = dict(step.timings_s)
    except CalibrationError as e:
        if not config.rerun:
            raise
        drawn = _failure_recording(e, out_dir, sync, names, inputs, input_dir)
        raise CalibrationError(f"{e} (what was found is drawn in {drawn})") from e
    scale = None
    if config.wand.is_led:
        rig, scale = run_scale(rig, config.scale, metric)
    report = _report(inputs, sync, names, config, start, rig, used, fit, clock_checks, stages.status)
    if scale is not None:
        rescale_report(report, scale["factor"], scale)
    world_error = None
    if config.origin_dir is not None:
        from wandcal.stages.origin import run_origin

        located_in = rig.world_frame
        try:
            world = run_origin(config.origin_dir, rig, float(config.origin_legs_mm[0]),
                               float(config.origin_legs_mm[1]), cameras_below=config.origin_below,
                               scale_free=config.wand.is_led and config.scale is None)
        except CalibrationError as e:  # the rig stands; only its world frame is missing
            world_error = " ".join(str(e).split())
            report["origin"] = {"origin_dir": str(config.origin_dir), "error": world_error}
        else:
            rig, report["origin"] = world.rig, world.report
            report["world_frame"] = rig.world_frame
            if "scale_factor" in world.report:  # a single LED's scale, from the triangle's legs
                rescale_report(report, world.report["scale_factor"], {
                    "source": "origin", "factor": world.report["scale_factor"],
                    "legs_mm": [float(x) for x in config.origin_legs_mm]})
            if "uncertainties" in report:  # the per-axis sigmas were computed along the bundle's world axes
                report["uncertainties_axes_frame"] = located_in
        lap("world_frame")
    drawn_rig, axis_path = rig, inputs.cameras_path.parent / AXIS_FILE
    if config.origin_dir is None and inputs.detection is None and axis_path.is_file():  # an import's --axis
        from wandcal.stages.axis import run_axis

        try:
            axis = run_axis(axis_path, rig, inputs.specs)
        except CalibrationError as e:  # the rig stands; only its world frame is missing
            world_error = " ".join(str(e).split())
            report["axis"] = {"from": str(axis_path), "error": world_error}
        else:
            rig, report["axis"] = axis.rig, axis.report
            report["world_frame"] = rig.world_frame
            if "uncertainties" in report:
                report["uncertainties_axes_frame"] = axis.report["located_in"]
        lap("world_frame")
    report["timings_s"] = {**timings, **({"bundle_parts": bundle_parts} if bundle_parts else {}),  # the report's
                           **_detection_timings(inputs.detection)}  # only clock readings
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_files_atomic({out_dir / "report.json": report,  # both written before either replaces: a failure
                             out_dir / "rig.json": rig_to_dict(rig, config.wand)})  # leaves the previous pair
    log.info("wrote %s and %s", out_dir / "rig.json", out_dir / "report.json")
    if config.rerun:
        from wandcal.stages.record import run_record

        recording = run_record(out_dir, sync=sync, names=names, specs=inputs.specs,  # axis points: drawn in
                               result=result if fit is None else fit, rig=drawn_rig,  # the frame they were found in
                               wand=config.wand, report=report,
                               origin=config.origin_dir is not None and world_error is None,
                               detection=inputs.detection,
                               work_dir=inputs.cameras_path.parent, input_dir=input_dir)
        lap("record")
        report = {**report, "recording": recording}
    if world_error is not None:
        hint = ("check that --origin names the origin triangle's capture (e.g. SESSION/origin), not the wand session"
                if config.origin_dir is not None else f"check the axis points of {axis_path}")
        raise CalibrationError(f"the world frame could not be set from {config.origin_dir or axis_path} "
                               f"({world_error}); the rig was written in the frame of camera "
                               f"{rig.world_frame.split(':', 1)[-1]} ({out_dir / 'rig.json'}): {hint}")
    return CalibrateResult(rig, report, dict(timings))


def _detection_timings(detection: dict | None) -> dict:
    """``report.json`` ``timings_s``'s ``detection`` (the detect stage's ``elapsed_s``, ``detect_s``
    and ``frames_per_s``, as it measured them when it ran; part of the ``input`` step) when the
    input was a frames folder: every clock reading of the report is under ``timings_s``, so
    that the rest is the same, byte for byte, whenever the inputs and settings are."""
    if detection is None:
        return {}
    return {"detection": {k: detection[k] for k in ("elapsed_s", "detect_s", "frames_per_s") if k in detection}}


def _sync_config(sync: SyncConfig, cameras_path: Path) -> SyncConfig:
    """``sync``, with the start offsets that ``cameras.json`` gives (``frame_offset``, e.g. an
    import's zeros) in place of the search when the offsets are left to ``"auto"``."""
    given = read_frame_offsets(cameras_path)
    if given is None or not (isinstance(sync.offsets, str) and sync.offsets == "auto"):
        return sync
    log.info("%s: start offsets given (frame_offset): %s", cameras_path,
             ", ".join(f"{n} {o:+d}" for n, o in given.items()))
    return dataclasses.replace(sync, offsets=given)


def _failure_recording(error: CalibrationError, out_dir: Path, sync, names, inputs: InputResult, input_dir) -> str:
    """Write the recording of a failed calibration (``--rerun``); its path, or why it could not
    be written (the failure itself is what the user must see, so a failing recording only warns)."""
    from wandcal.stages.record import run_failure_record

    try:
        rec = run_failure_record(out_dir, sync=sync, names=names, specs=inputs.specs,
                                 error=" ".join(str(error).split()), detection=inputs.detection,
                                 work_dir=inputs.cameras_path.parent, input_dir=input_dir)
    except (OSError, ValueError) as e:  # pragma: no cover - a full disk or a broken detection folder
        log.warning("could not write the recording of the failure: %s", e)
        return "no recording (it could not be written)"
    return f"{rec['path']}: wandcal view {rec['path']}"


def bundle_settings(bundle: BundleConfig, mode: str | None, known: dict, start_rig: Rig) -> tuple:
    """``(bundle config, intrinsics prior or None)`` for known intrinsics used as ``mode``.

    ``fixed``: the model ``"fixed"`` (the start rig already holds the known values); ``prior``:
    :meth:`wandcal.calib.priors.IntrinsicsPrior.from_cameras` at the start rig's cameras with the
    default sigmas on the known cameras and none (inf) on the others, the model as configured;
    ``free`` or None: no prior.
    """
    if mode == "fixed":
        return dataclasses.replace(bundle, intrinsics="fixed"), None
    if mode != "prior":
        return bundle, None
    from wandcal.calib.priors import PRIOR_SLOTS, IntrinsicsPrior

    none = {slot: float("inf") for slot in PRIOR_SLOTS}
    prior = IntrinsicsPrior.from_cameras(start_rig.cameras, sigmas_by_camera={
        c.name: none for c in start_rig.cameras if c.name not in known})
    return bundle, prior


def intrinsics_report(inputs: InputResult, names, fit, method: str) -> dict | None:
    """``report.json``'s ``intrinsics``: where the known intrinsics came from, how they were used
    (``mode``), and per camera whether they were known and which slots the calibration refined
    (``refined``, :data:`wandcal.calib.bundle_problem.INTRINSIC_NAMES`); None without them."""
    if inputs.intrinsics is None:
        return None
    from wandcal.calib.bundle_problem import INTRINSIC_NAMES, N_INTRINSICS

    model = None if fit is None else fit.model
    refined = [] if model is None else list(INTRINSIC_NAMES[:N_INTRINSICS[model]])
    prior = {} if fit is None else fit.intrinsics_prior
    cameras = {}
    for name in names:
        known = name in inputs.known
        entry = {"known": known, "refined": refined if model is not None else
                 ([] if known and inputs.intrinsics_mode != "free" else ["f"])}
        freed = {slot: {"value": v["value"], "sigma": v["sigma"]} for slot, v in prior.get(name, {}).items()
                 if v.get("free")}
        if freed:
            entry["prior"] = freed  # the slots the prior acted on (refined and with a finite sigma)
        cameras[name] = entry
    return {"from": str(inputs.intrinsics.path), "format": inputs.intrinsics.format, "mode": inputs.intrinsics_mode,
            "model": model if model is not None else method, "cameras": cameras}


def points_report(inputs: InputResult, fit) -> dict:
    """``report.json``'s ``points``: the background points read (``points.csv``) and, from the
    bundle adjustment, how many it used and their reprojection RMS."""
    rows = inputs.points
    out = {"file": str(inputs.points_path), "n_points": int(len(rows.point_ids)),
           "n_points_2cams": int(np.sum(np.bincount(np.asarray(rows.point), minlength=len(rows.point_ids)) >= 2)),
           "n_views": int(len(rows.point))}
    if fit is not None:
        stats = fit.point_stats
        n = sum(c["n_observations"] for c in stats.values())
        sq = sum(c["n_observations"] * c["reproj_rms_px"] ** 2 for c in stats.values() if c["n_observations"])
        out.update(n_points_used=int(fit.n_points_used), n_points_unused=int(fit.n_points_unused),
                   n_views_used=int(n), reproj_rms_px=finite(math.sqrt(sq / n)) if n else None,
                   cameras={name: {"n_observations": int(c["n_observations"]),
                                   "reproj_rms_px": finite(c["reproj_rms_px"])} for name, c in stats.items()},
                   rejected=[finite_floats(r) for r in fit.rejected_points])
    return out


def _report(inputs: InputResult, sync, names, config: CalibrateConfig, start, rig, used, fit, clock_checks,
            cached: dict) -> dict:
    """The report of a calibration before the world frame is set (:mod:`wandcal.stages.report`)."""
    evaluation = evaluate_rig(rig, used)
    report = build_report(sync.obs, names, config.wand, start.paper, evaluation, config.method, start.config,
                          {"cameras": str(inputs.cameras_path), "observations": str(inputs.data_path)}, rig=rig)
    if fit is not None:
        report.update(bundle_report(fit, config.bundle))
        report["uncertainties_axes_frame"] = rig.world_frame
    detection = inputs.detection
    report["stages"] = {"detect": None if detection is None else ("reused" if detection["reused"] else "computed"),
                        **cached}
    if inputs.ordering is not None:
        report["ordering"] = inputs.ordering
    report["sync"] = with_clock_checks(sync.report, clock_checks)
    intrinsics = intrinsics_report(inputs, names, fit, config.method)
    if intrinsics is not None:
        report["intrinsics"] = intrinsics
    if inputs.points is not None:
        report["points"] = points_report(inputs, fit)
    if detection is not None:
        report["detection"] = {k: detection[k] for k in ("work_dir", "b_fraction", "cameras", "problems", "reused",
                                                         "resumed") if k in detection}
    return report
