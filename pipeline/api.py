"""The Python API: what the command line does, for notebooks and downstream tools.

::

    import wandcal

    cal = wandcal.calibrate("session/", wand="70,140")     # writes nothing unless out= is given
    print(cal.summary())
    rig = cal.rig                                           # a wandcal.Rig
    uv = rig.project([[0.0, 0.0, 0.0]])                     # (n_cams, n, 2) pixels
    rig.save("rig.json")
    same = wandcal.Rig.load("rig.json")
    wandcal.export(same, "opencv", "calibration.yml")

Every function validates its arguments first and raises ``ValueError`` for bad input (the message
names the argument, file, camera or frame) and :class:`wandcal.calib.CalibrationError` for data
that are valid but too weak to calibrate.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

from wandcal.calib import camera as _camera
from wandcal.calib.bundle import BundleConfig
from wandcal.calib.camera import Wand
from wandcal.calib.paper import PaperConfig
from wandcal.calib.projection import normalize_pixels, project_points
from wandcal.calib.triangulation import triangulate_dlt

__all__ = ["Calibration", "Rig", "calibrate", "detect", "export", "parse_wand"]

INTRINSICS = ("auto", "f", "f+pp", "f+pp+k2", "full", "fisheye", "fixed", "prior", "free")
"""``intrinsics=``: a bundle-adjustment model (the first six; ``fisheye``: every camera as OpenCV's
fisheye model, f, pp and k1..k4 free), or how known intrinsics are used (the last three, :data:`wandcal.stages.calibrate.KNOWN_INTRINSICS`)."""
MIN_WAND_MM = 1.0
"""Shortest wand (|AC|, mm) taken at its word: below it the lengths were almost surely given in
metres (a 0.07,0.14 wand would make the rig 1000 times too small, silently)."""


@dataclasses.dataclass(frozen=True)
class Rig(_camera.Rig):
    """A calibrated rig (:class:`wandcal.calib.camera.Rig`) with its wand, that reads and writes
    ``rig.json`` and projects and triangulates points.

    ``cameras`` (tuple of :class:`wandcal.calib.camera.Camera`), ``world_frame``
    (``"camera:<name>"`` or ``"origin"``), ``wand`` (the :class:`wandcal.calib.camera.Wand` it
    was scaled with, or None).
    """

    wand: Wand | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.wand is not None and not isinstance(self.wand, Wand):
            raise ValueError(f"wand must be a wandcal.calib.camera.Wand or None, got {type(self.wand).__name__}")

    @classmethod
    def from_rig(cls, rig: _camera.Rig, wand: Wand | None = None) -> "Rig":
        """The same cameras and world frame as ``rig``, with ``wand``."""
        return cls(rig.cameras, rig.world_frame, wand)

    @classmethod
    def load(cls, path) -> "Rig":
        """Read ``rig.json`` (DESIGN.md, Files); ValueError naming the file and key at fault."""
        from wandcal.formats.json_io import read_rig_json

        rig, wand = read_rig_json(path)
        return cls.from_rig(rig, wand)

    def save(self, path) -> Path:
        """Write ``rig.json`` at ``path`` (atomically); returns the path."""
        from wandcal.formats.json_io import rig_to_dict, write_json_atomic

        if self.wand is None:
            raise ValueError("this rig has no wand: rig.json records the wand it was scaled with")
        path = Path(path)
        write_json_atomic(path, rig_to_dict(self, self.wand))
        return path

    def project(self, points_mm) -> np.ndarray:
        """Project world points into every camera, with its lens model.

        Parameters
        ----------
        points_mm : (n, 3) array_like
            World points (mm).

        Returns
        -------
        (n_cams, n, 2) float64
            Pixels per camera in rig order (OpenCV convention); NaN where a point lies behind
            the camera.
        """
        points = _points(points_mm)
        out = np.empty((len(self.cameras), points.shape[0], 2))
        for k, cam in enumerate(self.cameras):
            uv, depth = project_points(points, cam.intrinsics, cam.pose)
            out[k] = np.where((depth > 0)[:, None], uv, np.nan)
        return out

    def triangulate(self, uv_by_camera) -> np.ndarray:
        """Triangulate points seen by several cameras (linear, after undoing each camera's lens).

        Parameters
        ----------
        uv_by_camera : mapping camera name -> (n, 2) array_like, or (n_cams, n, 2) array_like
            Pixels of the same ``n`` points in each camera (rig order for an array); NaN where a
            camera does not see a point. Cameras not in the mapping see nothing.

        Returns
        -------
        (n, 3) float64
            World points (mm); NaN where fewer than two cameras see the point.
        """
        uv = self._stacked(uv_by_camera)
        xy = np.stack([normalize_pixels(uv[k], cam.intrinsics) for k, cam in enumerate(self.cameras)])
        projections = np.stack([np.hstack([cam.pose.R, cam.pose.t[:, None]]) for cam in self.cameras])
        return triangulate_dlt(projections, xy)

    def _stacked(self, uv_by_camera) -> np.ndarray:
        if isinstance(uv_by_camera, dict):
            unknown = [n for n in uv_by_camera if n not in self.names]
            if unknown:
                raise ValueError(f"uv_by_camera: unknown camera(s) {', '.join(map(str, unknown))} (rig cameras: "
                                 f"{', '.join(self.names)})")
            arrays = {n: np.asarray(v, np.float64) for n, v in uv_by_camera.items()}
            shapes = {a.shape for a in arrays.values()}
            if len(shapes) != 1 or len(next(iter(shapes))) != 2 or next(iter(shapes))[1] != 2:
                raise ValueError(f"uv_by_camera: every camera needs an (n, 2) array of the same n, got "
                                 f"{ {n: a.shape for n, a in arrays.items()} }")
            n = next(iter(shapes))[0]
            return np.stack([arrays.get(c, np.full((n, 2), np.nan)) for c in self.names])
        uv = np.asarray(uv_by_camera, np.float64)
        if uv.ndim != 3 or uv.shape[0] != len(self.cameras) or uv.shape[2] != 2:
            raise ValueError(f"uv_by_camera must be a mapping camera -> (n, 2) or an array of shape "
                             f"({len(self.cameras)}, n, 2), got shape {uv.shape}")
        return uv


def _points(points_mm) -> np.ndarray:
    points = np.asarray(points_mm, np.float64)
    if points.ndim == 1 and points.shape == (3,):
        points = points[None]
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_mm must have shape (n, 3), got {points.shape}")
    return points


@dataclasses.dataclass(frozen=True, eq=False)
class Calibration:
    """What :func:`calibrate` found.

    Attributes
    ----------
    rig : Rig
        The calibrated rig, in its final world frame.
    report : dict
        The report (``report.json``'s content; DESIGN.md, Files), JSON-ready.
    timings_s : dict
        Seconds per step (input, synchronize, start, bundle, world_frame, record).
    out_dir : Path or None
        Where ``rig.json`` and ``report.json`` were written, None when nothing was kept.
    """

    rig: Rig
    report: dict
    timings_s: dict
    out_dir: Path | None = None

    @property
    def rejected(self) -> list:
        """Every observation the bundle adjustment dropped or repaired, with its reason."""
        return list(self.report.get("rejected", []))

    @property
    def reproj_rms_px(self) -> float | None:
        return self.report.get("reproj_rms_px")

    @property
    def wand_score_pct(self) -> float | None:
        """100 * std / mean of the reconstructed |AC| over the samples used."""
        return self.report.get("wand_score_pct")

    def summary(self) -> str:
        """The lines ``wandcal calibrate`` prints."""
        from wandcal.stages.report import format_calibration_summary

        return format_calibration_summary(self.report)


def parse_wand(wand, name: str = "wand") -> Wand:
    """A :class:`wandcal.calib.camera.Wand` from a Wand, ``"AB,BC"`` (mm, a 3-marker wand), ``"L"``
    (mm, a 2-marker wand of length L: its ends are markers A and C), a pair of numbers or one
    number, or ``"led"`` (a single LED, :meth:`Wand.led`: no scale); ``name`` is the argument named in the message (``--wand`` for the command line)."""
    if isinstance(wand, Wand):
        return wand
    if isinstance(wand, str) and wand.strip().lower() == "led":  # the API's name of --object led
        return Wand.led()
    cli = name.startswith("--")
    examples = ("--wand 70,140", "--wand 289.6") if cli else ("'70,140'", "289.6")
    usage = (f"{name} must be AB,BC (a 3-marker wand, mm, e.g. {examples[0]}) or L (a 2-marker wand's length, "
             f"mm, e.g. {examples[1]}), positive numbers, got {wand!r}")
    if isinstance(wand, str):
        parts = wand.split(",")
    elif isinstance(wand, (tuple, list)):
        parts = list(wand)
    elif isinstance(wand, (int, float, np.integer, np.floating)) and not isinstance(wand, (bool, np.bool_)):
        parts = [wand]
    else:
        raise ValueError(f"{name} must be a Wand, 'AB,BC' or 'L' in mm, (AB, BC) or L, got {type(wand).__name__}")
    try:
        if len(parts) not in (1, 2) or any(isinstance(p, (bool, np.bool_)) for p in parts):
            raise ValueError
        values = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(usage) from None
    if not all(math.isfinite(x) and x > 0 for x in values):
        raise ValueError(usage)
    if sum(values) < MIN_WAND_MM:
        raise ValueError(f"{name} {','.join(f'{x:g}' for x in values)} gives a wand {sum(values):g} mm long: lengths are "
                         f"in millimetres (did you give metres? then {name} "
                         f"{','.join(f'{1000 * x:g}' for x in values)})")
    return Wand.two_marker(values[0]) if len(values) == 1 else Wand(*values)


def parse_scale(scale, name: str = "--scale") -> tuple:
    """``(camera_a, camera_b, distance_mm)`` from ``"A,B=MM"`` (e.g. ``"cam1,cam3=2450"``: the
    centres of cam1 and cam3 are 2450 mm apart) or such a tuple, or the Path of a ``rig.json``
    (a path ending in ``.json``: the same cameras calibrated with a wand, whose camera distances
    set the scale); ValueError naming ``name``."""
    usage = (f"{name} must be A,B=MM (two camera names and their centres' distance in mm, e.g. cam1,cam3=2450) or "
             "a rig.json of the same cameras calibrated with a wand, got")
    if isinstance(scale, Path) or (isinstance(scale, str) and scale.lower().endswith(".json")):
        return Path(scale)
    if isinstance(scale, (tuple, list)) and len(scale) == 3:
        a, b, d = scale
    elif isinstance(scale, str) and scale.count("=") == 1 and scale.split("=")[0].count(",") == 1:
        pair, d = scale.split("=")
        a, b = (x.strip() for x in pair.split(","))
    else:
        raise ValueError(f"{usage} {scale!r}")
    try:
        d = float(d)
    except (TypeError, ValueError):
        raise ValueError(f"{usage} {scale!r}") from None
    if not (isinstance(a, str) and isinstance(b, str) and a and b and math.isfinite(d) and d > 0):
        raise ValueError(f"{usage} {scale!r}")
    return a, b, d


def calibrate(input, wand, *, out=None, method: str = "bundle", intrinsics: str = "auto", reference=None,
              origin=None, origin_legs_mm=(400.0, 300.0), marker_diameter_mm=None, jobs: int = 1,
              scheduler=None, rerun: bool = False, overwrite: bool = False, paper_config=None,
              bundle_config=None, sync_config=None, wand_ends=None, intrinsics_from=None,
              origin_below: bool = False, scale=None) -> Calibration:
    """Calibrate a rig from a frames folder or a work folder (what ``wandcal calibrate`` does).

    Parameters
    ----------
    input : str or Path
        A frames folder (one sub-folder of frames or one video per camera) or a work folder with
        ``cameras.json`` and ``observations.csv`` or ``blobs.csv`` (DESIGN.md).
    wand : Wand, str, (float, float) or float
        The 3-marker wand's |AB|, |BC| in mm (``"70,140"``), or a 2-marker wand's length in mm
        (``"289.6"`` or ``289.6``; its ends are markers A and C). From frames or ``blobs.csv`` a
        2-marker wand's ends are labelled alike in every camera by epipolar votes, or by size
        with ``wand_ends``.
    out : str or Path, optional
        Folder for ``rig.json``, ``report.json`` and the work files (cached steps, so a second
        call redoes only what changed). None (default): nothing is kept. Locked while the call
        runs (:func:`wandcal.formats.lock.folder_lock`): a second run on it meanwhile is refused
        with :class:`wandcal.formats.lock.FolderBusyError` (a ValueError) naming the first.
    method : {"bundle", "paper"}
    intrinsics : {"auto", "f", "f+pp", "f+pp+k2", "full", "fisheye", "fixed", "prior", "free"}
        The bundle adjustment's camera model (``auto``: chosen by held-out error), or what known
        intrinsics do: ``fixed`` held, ``prior`` a start and a prior with the model chosen as
        ``auto`` does (the default whenever there are known intrinsics), ``free`` only a start.
        A model name with known intrinsics is that model with the prior. ``fixed``, ``prior``
        and ``free`` need known intrinsics.
    intrinsics_from : str or Path, optional
        Each camera's known K and distortion: an easyWand camera profile, an anipose
        ``calibration.toml``, an OpenCV ``FileStorage`` yml, a ``rig.json`` or an
        ``intrinsics.json`` (:mod:`wandcal.formats.intrinsics`); cameras are matched by name and
        may be a subset. By default a work folder's ``intrinsics.json`` is read, if any.
    reference : str, optional
        Camera whose frame is the world frame.
    origin : str or Path, optional
        Frames of the origin triangle: the rig in its frame; legs ``origin_legs_mm`` (|OX|, |OY|).
        A frame whose Z points away from every camera is refused (swapped legs or a mirrored
        triangle) unless ``origin_below`` (the cameras look at the triangle from below).
    marker_diameter_mm : float, optional
        The markers are spheres of this diameter (the bundle adjustment fits their images'
        centres).
    jobs, scheduler
        Detection workers (local processes) or a Dask scheduler address.
    rerun : bool
        Also write ``recording.rrd`` and the coverage images (needs ``out``).
    overwrite : bool
        Recompute every cached step.
    paper_config, bundle_config, sync_config : optional
        Full configurations (:class:`wandcal.calib.paper.PaperConfig`,
        :class:`wandcal.calib.bundle.BundleConfig`, :class:`wandcal.stages.synchronize.SyncConfig`);
        ``intrinsics`` and ``marker_diameter_mm`` override the bundle configuration's.
    wand_ends : ("small", "large"), ("large", "small") or "small,large", optional
        A 2-marker wand whose balls differ in size, from frames or ``blobs.csv``: its ends labelled
        by blob area, ``("small", "large")`` meaning A is the small ball.
    scale : "A,B=MM", (str, str, float) or a rig.json path, optional
        A single LED (``wand="led"``) fixes no scale: the distance (mm) between the centres of
        cameras A and B sets it, or a rig of the same cameras calibrated with a wand (its camera
        distances; :func:`parse_scale`). Without it the rig is up to scale.

    Returns
    -------
    Calibration

    Raises
    ------
    ValueError
        Bad input; nothing is written.
    wandcal.calib.CalibrationError
        Valid data too weak to calibrate; the message says what to record.
    """
    from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
    from wandcal.stages.ends import check_wand_ends
    from wandcal.stages.synchronize import SyncConfig

    if intrinsics not in INTRINSICS:
        raise ValueError(f"intrinsics must be one of {', '.join(INTRINSICS)}, got {intrinsics!r}")
    if rerun and out is None:
        raise ValueError("rerun=True writes a recording: give out= a folder")
    bundle = BundleConfig() if bundle_config is None else bundle_config
    if not isinstance(bundle, BundleConfig):
        raise ValueError(f"bundle_config must be a wandcal.calib.bundle.BundleConfig, got {type(bundle).__name__}")
    from wandcal.stages.calibrate import KNOWN_INTRINSICS

    known_mode = intrinsics if intrinsics in KNOWN_INTRINSICS else None
    model = "auto" if known_mode is not None else intrinsics
    changes = {"intrinsics": model} if bundle_config is None or model != "auto" else {}
    if marker_diameter_mm is not None:
        changes["marker_diameter_mm"] = marker_diameter_mm
    bundle = dataclasses.replace(bundle, **changes)
    config = CalibrateConfig(parse_wand(wand), method=method, reference=reference,
                             paper=PaperConfig() if paper_config is None else paper_config, bundle=bundle,
                             sync=SyncConfig() if sync_config is None else sync_config,
                             origin_dir=None if origin is None else Path(origin),
                             origin_legs_mm=tuple(float(x) for x in origin_legs_mm), origin_below=origin_below,
                             jobs=jobs,
                             scheduler=scheduler, rerun=rerun, overwrite=overwrite,
                             wand_ends=check_wand_ends(wand_ends, "wand_ends"),
                             intrinsics_from=intrinsics_from, known_intrinsics=known_mode,
                             scale=None if scale is None else parse_scale(scale))
    if out is not None:
        result = run_calibrate(input, out, config)
        return Calibration(Rig.from_rig(result.rig, config.wand), result.report, result.timings_s, Path(out))
    with tempfile.TemporaryDirectory(prefix="wandcal-") as tmp:  # the work files, dropped afterwards
        result = run_calibrate(input, tmp, config)
    return Calibration(Rig.from_rig(result.rig, config.wand), result.report, result.timings_s, None)


def detect(frames, out, *, wand=None, jobs: int = 1, scheduler=None, rerun: bool = False, progress=True,
           wand_ends=None, watch: bool = False, watch_until=None) -> dict:
    """Detect blobs and the wand in every frame of a frames folder into the work folder ``out``
    (what ``wandcal detect`` does): ``blobs.csv``, ``observations.csv``, ``cameras.json``,
    ``detect_report.json``; ``out`` is locked meanwhile, as :func:`calibrate`'s. Returns the
    detect report. ``wand`` (as for :func:`calibrate`) gives the ratio |AB|/|AC|; without it
    the ratio is estimated from the frames. A 2-marker
    ``wand``: its ends are labelled alike in every camera (``wand_ends`` as for :func:`calibrate`).
    ``watch``: first follow ``frames`` while it is being written, printing each camera's coverage
    live, until Ctrl-C or ``watch_until`` seconds without a new frame (:mod:`wandcal.stages.watch`)."""
    from wandcal.stages.detect import run_detect
    from wandcal.stages.ends import check_wand_ends

    wand = None if wand is None else parse_wand(wand)
    if watch_until is not None and not watch:
        raise ValueError("watch_until (--watch-until) needs watch (--watch)")
    if watch:
        from wandcal.stages.watch import run_watch_detect

        return run_watch_detect(frames, out, wand=wand, until_s=watch_until, jobs=jobs, progress=progress,
                                rerun=rerun, scheduler=scheduler, wand_ends=check_wand_ends(wand_ends, "wand_ends"))
    return run_detect(frames, out, wand=wand, jobs=jobs, progress=progress,
                      rerun=rerun, scheduler=scheduler, wand_ends=check_wand_ends(wand_ends, "wand_ends"))


def export(rig, format: str, path=None) -> dict:
    """Write ``rig`` (a :class:`Rig`, or the path of a ``rig.json``) for another tool (what
    ``wandcal export`` does): ``format`` one of anipose, opencv, pose2sim, dlt, easywand, argus
    (these three write DLT coefficients and a camera profile beside them), mcsc (a folder of
    MultiCamSelfCal's outputs, :mod:`wandcal.formats.mcsc`). ``path`` defaults
    to the format's usual file name next to the ``rig.json`` (for a path) or in the current
    folder. Returns ``path``, ``files`` (all written), ``format``, ``n_cameras`` and
    ``warnings``."""
    from wandcal.formats.export import DEFAULT_FILENAMES, export_rig, run_export

    if isinstance(rig, (str, Path)):
        return run_export(rig, format, path)
    if not isinstance(rig, _camera.Rig):
        raise ValueError(f"rig must be a wandcal.Rig or the path of a rig.json, got {type(rig).__name__}")
    if path is None:
        if format not in DEFAULT_FILENAMES:
            raise ValueError(f"unknown export format {format!r}: expected one of {', '.join(DEFAULT_FILENAMES)}")
        path = Path(DEFAULT_FILENAMES[format])
    return export_rig(rig, format, path)
