"""The import stage: another tool's point files in, a wandcal work folder out.

``run_import("easywand" | "dltdv" | "argus", WANDPOINTS.csv, WORK_DIR, ImportConfig(...))``
(``run_import("mcsc", MCSC_DIR, WORK_DIR)``: MultiCamSelfCal's single-LED folder, see the end)
reads the wand points (and optionally background points, axis points and a camera profile) in
DLTdv's column layout (:mod:`wandcal.formats.dltdv`), converts every pixel and principal point
to wandcal's convention (OpenCV: u right, v down, (0, 0) the centre of the top-left pixel) and
writes, each file atomically and only once every input is validated:

- ``cameras.json``: ``cam1`` ... ``camN`` in the files' column order, sizes from the profile or
  ``image_size``, ``frame_offset`` 0 (the rows are simultaneous: no offsets are searched);
- ``observations.csv``: ``camera,frame,marker,u,v``, ``frame`` the row's 0-based index, the
  wand's ends ``pt1``, ``pt2`` as markers A and C (a 3-point file: A, B, C);
- ``points.csv`` (background points): ``camera,point,u,v``, ``point`` the 0-based row index
  (with ``k`` tracks per row, an Argus unpaired-points file, ``row * k + track``);
- ``axis.csv`` (axis points, same layout and ids as ``points.csv``): kept for a world-frame step,
  not used by ``calibrate`` yet;
- ``intrinsics.json`` (profile): per camera ``{"model": "pinhole", "K", "dist"}``.

Files of those names that a previous import left and this one does not write are removed, so
that ``calibrate`` never mixes two imports.

``mcsc`` reads a MultiCamSelfCal folder (:mod:`wandcal.formats.mcsc`: ``points.dat``,
``IdMat.dat``, ``Res.dat``, optionally ``camera_order.txt`` and the ``.rad`` files) and writes
``cameras.json`` (sizes from ``Res.dat``, ``frame_offset`` 0, the camera_order.txt name as
``mcsc_name``), ``observations.csv`` (marker ``A`` only, a single LED; ``frame`` the column's
0-based index; a view where ``IdMat.dat`` says seen and ``points.dat`` gives finite
coordinates) and, from the ``.rad`` files, ``intrinsics.json``. A camera with no points is kept
(cam1..camN stay points.dat's order, which flydra/braid and camera_order.txt refer to) and
named in a warning; ``calibrate`` then says what it cannot do without it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.calib.observations import ONE_MARKER, WandObservations
from wandcal.formats import argus, dltdv, easywand, mcsc
from wandcal.formats.atomic import write_json_atomic
from wandcal.formats.dltdv import PIXEL_ORIGINS, PointTable, to_opencv_pixels
from wandcal.formats.observations_csv import BOUNDS_MARGIN_PX, write_observations_csv
from wandcal.formats.points_csv import POINT_COLUMNS, write_points_csv

__all__ = ["IMPORT_KINDS", "ImportConfig", "ImportResult", "run_import", "format_import_summary",
           "POINT_COLUMNS"]

log = logging.getLogger(__name__)

TOOLS = {"easywand": easywand.TOOL, "dltdv": dltdv.TOOL, "argus": argus.TOOL}
IMPORT_KINDS = tuple(TOOLS) + ("mcsc",)
WORK_FILES = ("cameras.json", "observations.csv", "points.csv", "axis.csv", "intrinsics.json")
_MARKERS_OF = {2: (0, 2), 3: (0, 1, 2)}
"""Where a wand file's points go among markers A, B, C: 2 points are the ends A and C."""


def _optional_path(value, name: str):
    if value is None:
        return None
    if not isinstance(value, (str, Path)) or not str(value):
        raise ValueError(f"{name} must be a file path, got {value!r}")
    return Path(value)


@dataclass(frozen=True)
class ImportConfig:
    """What an import is told besides the tool and its wand points file.

    Attributes
    ----------
    background : str or Path, optional
        Background (static) points, DLTdv's layout, the wand file's cameras.
    axis : str or Path, optional
        easyWand's axis points (or Argus's reference points), same layout; written as ``axis.csv``.
    profile : str or Path, optional
        easyWand/Argus camera profile (:mod:`wandcal.formats.easywand`): image sizes and intrinsics.
    image_size : (int, int), optional
        Every camera's ``(width, height)`` in pixels, when there is no profile (or to confirm it).
    pixel_origin : {"top-left", "bottom-left"}, optional
        The files' pixel convention (:mod:`wandcal.formats.dltdv`); by default the tool's:
        top-left for easyWand and DLTdv (DLTdv 8), bottom-left for Argus (and DLTdv 1-7).
    """

    background: object = None
    axis: object = None
    profile: object = None
    image_size: tuple | None = None
    pixel_origin: str | None = None

    def __post_init__(self):
        for name in ("background", "axis", "profile"):
            object.__setattr__(self, name, _optional_path(getattr(self, name), name))
        if self.image_size is not None:
            size = tuple(self.image_size) if isinstance(self.image_size, (tuple, list)) else ()
            if len(size) != 2 or not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n > 0
                                         for n in size):
                raise ValueError(f"image_size must be two positive integers (width, height) in pixels, "
                                 f"got {self.image_size!r}")
            object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        if self.pixel_origin is not None and self.pixel_origin not in PIXEL_ORIGINS:
            raise ValueError(f"pixel_origin must be one of {', '.join(PIXEL_ORIGINS)}, got {self.pixel_origin!r}")


@dataclass(frozen=True, eq=False)
class ImportResult:
    """What :func:`run_import` wrote.

    Attributes
    ----------
    kind : str
        The tool (:data:`IMPORT_KINDS`).
    out_dir : Path
    paths : tuple of Path
        The files written, in writing order.
    camera_names : tuple of str
        ``cam1`` ... ``camN``.
    n_rows : int
        Rows (frames) of the wand points file.
    n_markers : int
        2 (the wand's ends, markers A and C) or 3 (A, B, C).
    n_wand_frames : int
        Rows in which at least two cameras see every marker (what a calibration can use).
    n_background_points, n_background_points_2cams : int
        Background points seen by at least one camera (written), and by two or more.
    n_axis_points : int
        Axis points seen by at least one camera.
    pixel_origin : str
        The pixel convention the files were read in.
    has_intrinsics : bool
        Whether ``intrinsics.json`` was written (a profile was given).
    warnings : tuple of str
        Everything the import had to assume or drop (also logged).
    n_views : tuple of int
        ``mcsc``: each camera's LED views written (``()`` for the other kinds).
    notes : tuple of str
        ``mcsc``: what the summary says besides the counts (the pixel convention, views left out).
    """

    kind: str
    out_dir: Path
    paths: tuple
    camera_names: tuple
    n_rows: int
    n_markers: int
    n_wand_frames: int
    n_background_points: int
    n_background_points_2cams: int
    n_axis_points: int
    pixel_origin: str
    has_intrinsics: bool
    warnings: tuple
    n_views: tuple = ()
    notes: tuple = ()

    @property
    def n_cameras(self) -> int:
        return len(self.camera_names)


def _image_sizes(profile, config: ImportConfig, n_cams: int, origin: str) -> np.ndarray:
    """(n_cams, 2) width, height of each camera, or a ValueError saying what is missing."""
    if profile is not None:
        sizes = np.array(profile.sizes(), dtype=np.int64)
        if config.image_size is not None and np.any(sizes != config.image_size):
            i = int(np.flatnonzero(np.any(sizes != config.image_size, axis=1))[0])
            raise ValueError(f"--image-size {config.image_size[0]},{config.image_size[1]} disagrees with the profile "
                             f"{profile.path} (camera {i + 1}: {sizes[i, 0]}x{sizes[i, 1]})")
        return sizes
    if config.image_size is not None:
        return np.tile(np.array(config.image_size, dtype=np.int64), (n_cams, 1))
    if origin == "bottom-left":
        raise ValueError("--pixel-origin bottom-left needs each image's height (v = H - Y): give --profile or "
                         "--image-size W,H")
    raise ValueError("cameras.json needs each camera's image size: give --profile (easyWand camera profile) or "
                     "--image-size W,H")


def _to_opencv(table: PointTable, origin: str, sizes: np.ndarray, size_source: str) -> np.ndarray:
    """A table's pixels in OpenCV convention, (n_rows, n_points, n_cams, 2), checked against the image sizes."""
    uv = to_opencv_pixels(table.xy, origin, sizes[:, 1].astype(np.float64)[None, None, :])
    lo = -0.5 - BOUNDS_MARGIN_PX
    hi = sizes.astype(np.float64) - 0.5 + BOUNDS_MARGIN_PX  # (n_cams, 2)
    with np.errstate(invalid="ignore"):
        bad = np.any((uv < lo) | (uv > hi[None, None]), axis=-1)
    if bad.any():
        r, p, c = (int(i[0]) for i in np.nonzero(bad))
        w, h = sizes[c]
        raise ValueError(f"{table.where(r, p, c)}: camera cam{c + 1}'s point (u, v) = ({uv[r, p, c, 0]:.6g}, "
                         f"{uv[r, p, c, 1]:.6g}) lies outside its {w}x{h} image ({size_source}) by more than a pixel: "
                         f"wrong image size, or wrong --pixel-origin ({origin})?")
    return uv


def _usable(xy: np.ndarray, table: PointTable, what: str, warnings: list) -> np.ndarray:
    """NaN both coordinates where only one is given (warned once per file)."""
    half = np.isfinite(xy[..., 0]) != np.isfinite(xy[..., 1])
    if half.any():
        r, p, c = (int(i[0]) for i in np.nonzero(half))
        warnings.append(f"{table.path}: {int(half.sum())} {what} with only one of X, Y given ignored "
                        f"(first at {table.where(r, p, c)})")
        xy = np.where(half[..., None], np.nan, xy)
    return xy


def _static_uv(table: PointTable, uv: np.ndarray) -> np.ndarray:
    """(n_cams, n_points, 2) of a static table, point id ``row * n_tracks + track``."""
    return uv.reshape(table.n_rows * table.n_points, table.n_cams, 2).transpose(1, 0, 2)


def _check_out_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"{out_dir}: exists and is not a folder (the work folder to write)")
    for parent in out_dir.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{out_dir}: {parent} is not a folder")
            break


def run_import(kind: str, wandpoints, out_dir, config: ImportConfig | None = None) -> ImportResult:
    """Import another tool's wand calibration points into a wandcal work folder (module docstring).

    Parameters
    ----------
    kind : {"easywand", "dltdv", "argus"}
    wandpoints : str or Path
        The wand points file (DLTdv's layout, 2 or 3 points per row).
    out_dir : str or Path
        The work folder; created if missing.
    config : ImportConfig, optional

    Returns
    -------
    ImportResult

    Raises
    ------
    ValueError
        Bad input, one line naming the file (and line, column): see
        :func:`wandcal.formats.dltdv.read_point_table` and
        :func:`wandcal.formats.easywand.read_camera_profile`; a background or axis file with
        another camera count, a profile whose camera count differs, points outside the images
        by more than a pixel (a wrong size or origin), no image size, ``bottom-left`` without
        the heights. Nothing is written then.
    """
    config = ImportConfig() if config is None else config
    if not isinstance(config, ImportConfig):
        raise ValueError(f"config must be an ImportConfig, got {type(config).__name__}")
    if kind == "mcsc":
        return _run_import_mcsc(wandpoints, Path(out_dir), config)
    if kind not in TOOLS:
        raise ValueError(f"unknown import kind {kind!r}: expected one of {', '.join(IMPORT_KINDS)}")
    tool = TOOLS[kind]
    origin = config.pixel_origin or tool.default_pixel_origin
    out_dir = Path(out_dir)
    _check_out_dir(out_dir)
    warnings: list[str] = []

    profile = easywand.read_camera_profile(config.profile) if config.profile is not None else None
    wand = tool.read_wand_points(wandpoints, n_cams=len(profile) if profile else None,
                                 cams_source=f"the profile {profile.path}" if profile else "")
    warnings.extend(wand.warnings)
    n_cams = wand.n_cams
    sizes = _image_sizes(profile, config, n_cams, origin)
    size_source = f"from {profile.path}" if profile else "from --image-size"
    source = f"the wand points file {wand.path}"
    statics = {}
    for name, path in (("background", config.background), ("axis", config.axis)):
        if path is not None:
            statics[name] = tool.read_static_points(path, n_cams, source, what=f"{name} points")
            warnings.extend(statics[name].warnings)

    wand_uv = _to_opencv(wand, origin, sizes, size_source)
    wand_uv = _usable(wand_uv, wand, "wand points", warnings)
    static_uv = {}
    for name, table in statics.items():
        uv = _usable(_to_opencv(table, origin, sizes, size_source), table, f"{name} points", warnings)
        static_uv[name] = _static_uv(table, uv)

    names = tuple(f"cam{c + 1}" for c in range(n_cams))
    markers = list(_MARKERS_OF[wand.n_points])
    uv = np.full((n_cams, wand.n_rows, 3, 2), np.nan)
    uv[:, :, markers] = wand_uv.transpose(2, 0, 1, 3)
    obs = WandObservations(names, np.arange(wand.n_rows), uv)
    all_seen = np.all(np.isfinite(uv[:, :, markers]), axis=(2, 3))  # (n_cams, n_rows)
    n_wand_frames = int(np.sum(all_seen.sum(axis=0) >= 2))
    for c in range(n_cams):
        if not np.isfinite(wand_uv[:, :, c]).any():
            warnings.append(f"{wand.path}: camera cam{c + 1} has no wand points")
    intrinsics = None
    if profile is not None:
        intrinsics = {}
        for name, cam in zip(names, profile.cameras):
            intr = easywand.profile_intrinsics(cam, origin)
            intrinsics[name] = {"model": "pinhole", "K": intr.K.tolist(), "dist": intr.dist.tolist()}

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    # frame_offset 0: the files' rows are one clock (wandcal.formats.json_io.read_frame_offsets)
    cameras = {name: {"width": int(w), "height": int(h), "frame_offset": 0} for name, (w, h) in zip(names, sizes)}
    write_json_atomic(out_dir / "cameras.json", cameras)
    written.append(out_dir / "cameras.json")
    write_observations_csv(out_dir / "observations.csv", obs)
    written.append(out_dir / "observations.csv")
    for name, filename in (("background", "points.csv"), ("axis", "axis.csv")):
        if name in static_uv:
            write_points_csv(out_dir / filename, names, static_uv[name])
            written.append(out_dir / filename)
    if intrinsics is not None:
        write_json_atomic(out_dir / "intrinsics.json", intrinsics)
        written.append(out_dir / "intrinsics.json")
    _remove_stale(out_dir, written, warnings)
    for message in warnings:
        log.warning("%s", message)

    def seen_count(name: str, at_least: int) -> int:
        if name not in static_uv:
            return 0
        return int(np.sum(np.all(np.isfinite(static_uv[name]), axis=-1).sum(axis=0) >= at_least))

    return ImportResult(kind, out_dir, tuple(written), names, wand.n_rows, wand.n_points, n_wand_frames,
                        seen_count("background", 1), seen_count("background", 2), seen_count("axis", 1), origin,
                        intrinsics is not None, tuple(warnings))


def _remove_stale(out_dir: Path, written: list, warnings: list) -> None:
    """Remove the work files (:data:`WORK_FILES`) an earlier import left and this one did not write."""
    for filename in WORK_FILES:
        stale = out_dir / filename
        if stale not in written and stale.is_file():
            stale.unlink()
            warnings.append(f"{stale}: removed (left by an earlier import; this one has no such input)")


_MCSC_OPTIONS = {"background": "--background", "axis": "--axis", "profile": "--profile",
                 "image_size": "--image-size", "pixel_origin": "--pixel-origin"}


def _run_import_mcsc(folder, out_dir: Path, config: ImportConfig) -> ImportResult:
    """``run_import("mcsc", MCSC_DIR, WORK_DIR)`` (module docstring)."""
    for name, flag in _MCSC_OPTIONS.items():
        if getattr(config, name) is not None:
            raise ValueError(f"{flag} is not taken by the mcsc import: MultiCamSelfCal's folder gives the image sizes "
                             "(Res.dat), the intrinsics (.rad files) and its own pixel convention")
    if folder is None or not str(folder):
        raise ValueError("the mcsc import needs the MultiCamSelfCal folder (points.dat, IdMat.dat, Res.dat)")
    _check_out_dir(out_dir)
    data = mcsc.read_mcsc_folder(folder)
    warnings = list(data.warnings)
    names = tuple(f"cam{c + 1}" for c in range(data.n_cams))
    uv = np.full((data.n_cams, data.n_frames, 3, 2), np.nan)
    uv[:, :, 0] = data.uv
    obs = WandObservations(names, np.arange(data.n_frames), uv, marker_names=ONE_MARKER)
    views = np.all(np.isfinite(data.uv), axis=-1)  # (n_cams, n_frames)
    points = data.folder / "points.dat"
    for c in np.flatnonzero(~views.any(axis=1)):
        warnings.append(f"{points}: camera cam{c + 1} has no points (IdMat.dat and points.dat): kept, calibrate "
                        "cannot place it")
    notes = [f"pixels: points.dat read as OpenCV pixels, (0, 0) the centre of the top-left pixel (flydra's and braid's "
             f"convention, shift {mcsc.MCSC_PIXEL_SHIFT_PX:g} px; MultiCamSelfCal's own MATLAB finder writes 1-based "
             "pixels, which this reads 1 px off: not stated by the files)"]
    n_disagree = int(data.n_seen_without_point.sum() + data.n_point_not_seen.sum())
    if n_disagree == 0:
        notes.append("IdMat.dat and points.dat agree on every view")
    for what, counts in (("seen in IdMat.dat but NaN in points.dat", data.n_seen_without_point),
                         ("with coordinates in points.dat but unseen in IdMat.dat", data.n_point_not_seen)):
        if counts.any():
            notes.append(f"{int(counts.sum())} views {what}, not used: "
                         + ", ".join(f"{n} {int(k)}" for n, k in zip(names, counts)))
    notes.insert(0, f"{int(np.all(views, axis=0).sum())} frames with the LED in all {len(names)} cameras")
    intrinsics = {names[c]: {"model": "pinhole", "K": intr.K.tolist(), "dist": intr.dist.tolist()}
                  for c, intr in sorted(data.intrinsics.items())}

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    cameras = {}
    for c, name in enumerate(names):
        cameras[name] = {"width": int(data.sizes[c, 0]), "height": int(data.sizes[c, 1]), "frame_offset": 0}
        if data.names is not None:
            cameras[name]["mcsc_name"] = data.names[c]
    write_json_atomic(out_dir / "cameras.json", cameras)
    written.append(out_dir / "cameras.json")
    write_observations_csv(out_dir / "observations.csv", obs)
    written.append(out_dir / "observations.csv")
    if intrinsics:
        write_json_atomic(out_dir / "intrinsics.json", intrinsics)
        written.append(out_dir / "intrinsics.json")
    _remove_stale(out_dir, written, warnings)
    for message in warnings:
        log.warning("%s", message)
    n_frames_2cams = int(np.sum(views.sum(axis=0) >= 2))
    return ImportResult("mcsc", out_dir, tuple(written), names, data.n_frames, 1, n_frames_2cams, 0, 0, 0,
                        "top-left", bool(intrinsics), tuple(warnings), tuple(int(n) for n in views.sum(axis=1)),
                        tuple(notes))


def format_import_summary(result: ImportResult) -> str:
    """What ``wandcal import`` prints: the counts, the files and the command to run next."""
    if result.kind == "mcsc":
        return _format_mcsc_summary(result)
    ends = "both ends" if result.n_markers == 2 else "all three markers"
    lines = [f"{result.kind}: {result.n_cameras} cameras ({', '.join(result.camera_names)}), pixel origin "
             f"{result.pixel_origin}",
             f"wand: {result.n_rows} rows, {result.n_wand_frames} frames with {ends} in 2+ cameras"]
    if result.n_background_points:
        lines.append(f"background: {result.n_background_points} points ({result.n_background_points_2cams} "
                     f"seen by 2+ cameras)")
    if result.n_axis_points:
        lines.append(f"axis: {result.n_axis_points} points (axis.csv, not used by calibrate yet)")
    if result.warnings:
        lines.append(f"{len(result.warnings)} warning(s), see above")
    lines.append(f"wrote {', '.join(p.name for p in result.paths)} in {result.out_dir}")
    wand = "L" if result.n_markers == 2 else "AB,BC"
    lines.append(f"next: wandcal calibrate {result.out_dir} -o OUT --wand {wand}"
                 + ("   (L: the wand's length in mm)" if result.n_markers == 2 else "   (|AB|,|BC| in mm)"))
    return "\n".join(lines)


def _format_mcsc_summary(result: ImportResult) -> str:
    views = ", ".join(f"{name} {n}" for name, n in zip(result.camera_names, result.n_views))
    lines = [f"mcsc: {result.n_cameras} cameras ({', '.join(result.camera_names)}), a single LED (marker A)",
             f"led: {result.n_rows} frames, {result.n_wand_frames} with the LED in 2+ cameras; views per camera: {views}",
             *result.notes]
    if result.has_intrinsics:
        lines.append("intrinsics.json: known K and distortion from the .rad files")
    if result.warnings:
        lines.append(f"{len(result.warnings)} warning(s), see above")
    lines.append(f"wrote {', '.join(p.name for p in result.paths)} in {result.out_dir}")
    lines.append(f"next: wandcal calibrate {result.out_dir} -o OUT --object led")
    return "\n".join(lines)
