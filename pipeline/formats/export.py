"""Export a calibrated rig (``rig.json``) to other tools' calibration files.

``wandcal export OUT_DIR/rig.json --format anipose|opencv|pose2sim|dlt|easywand|argus|mcsc [-o FILE]``
reads the rig with the validating reader :func:`wandcal.formats.json_io.read_rig_json` and writes
its files atomically (:mod:`wandcal.formats.atomic`), by default next to ``rig.json``:

=========  ==============================  ===================================================
format     default file(s)                 layout
=========  ==============================  ===================================================
anipose    ``calibration.toml``            aniposelib ``CameraGroup.dump``/``load``: tables
                                           ``[cam_0]``, ``[cam_1]``, ... with ``name``,
                                           ``size`` (width, height), ``matrix``,
                                           ``distortions`` (k1, k2, p1, p2, k3), ``rotation``
                                           (Rodrigues vector), ``translation``, and
                                           ``[metadata]``. Translation in **millimetres**:
                                           anipose keeps whatever unit its calibration board
                                           was measured in (usually mm), and so triangulates
                                           in mm here.
opencv     ``calibration.yml``             OpenCV ``FileStorage`` YAML (written by
                                           ``cv2.FileStorage`` itself): ``units``,
                                           ``world_frame``, ``camera_names`` and per camera
                                           ``<name>_size`` ([width, height]), ``<name>_K``
                                           (3x3), ``<name>_dist`` (1x5), ``<name>_R`` (3x3),
                                           ``<name>_t`` (3x1, mm).
pose2sim   ``Calib.toml``                  Pose2Sim ``Calib.toml``: tables ``[cam_01]``,
                                           ``[cam_02]``, ... with ``name``, ``size``,
                                           ``matrix``, ``distortions`` (k1, k2, p1, p2:
                                           Pose2Sim's four), ``rotation`` (Rodrigues),
                                           ``translation`` in **metres**, ``fisheye = false``,
                                           and ``[metadata] adjusted = false, error = 0.0``.
dlt        ``dltCoefs.csv``,               DLTdv's DLT coefficients (see below) and beside
           ``dltCoefs_profile.txt``        them the camera profile with the distortion.
easywand   ``easywand_dltCoefs.csv``,      easyWand's results as it saves them (``Save
           ``easywand_profile.txt``        results`` as ``<name>`` writes the coefficients to
                                           ``<name>_dltCoefs.csv``, the file DLTdv loads) and
                                           its camera profile (its import format).
argus      ``argus-dlt-coefficients.csv``, Argus Wand's outputs ``<name>-dlt-coefficients.csv``
           ``argus-clicker-profile.txt``   and ``<name>-clicker-profile.txt`` (what Clicker
                                           loads), with Argus's pixel origin, bottom-left.
mcsc       folder ``mcsc/``: ``camera<k>``  MultiCamSelfCal's outputs as flydra/braid read them
           ``.Pmat.cal``, ``basename<k>``   (:mod:`wandcal.formats.mcsc`): ``P = K [R | t]``,
           ``.rad``, ``Res.dat``,          K and k1, k2, p1, p2 (k3 dropped, warned), sizes,
           ``camera_order.txt``            names; ``-o`` names the folder.
=========  ==============================  ===================================================

DLT coefficients (``dlt``, ``easywand``, ``argus``)
    A CSV file of 11 rows and one column per camera (rig order), comma separated, no header:
    column ``c`` holds camera ``c``'s ``L1 .. L11`` with ::

        X = (L1 x + L2 y + L3 z + L4) / (L9 x + L10 y + L11 z + 1)
        Y = (L5 x + L6 y + L7 z + L8) / (L9 x + L10 y + L11 z + 1)

    for world points ``(x, y, z)`` in the rig's world frame and unit (mm) and **undistorted**
    pixels ``(X, Y)`` in the tool's convention: ``L`` is ``A K [R | t]`` divided by its (3, 4)
    entry, ``A`` the pixel map of :func:`wandcal.formats.dltdv.from_opencv_pixels` (DLTdv 8 and
    easyWand, ``"top-left"``: ``X = u + 1``, ``Y = v + 1``, MATLAB's 1-based pixels; Argus and
    DLTdv 7, ``"bottom-left"``: ``X = u + 1``, ``Y = H - v``). The (3, 4) entry is the depth of
    the world origin in the camera, ``t_z``: a camera whose focal plane holds the world origin
    (``t_z = 0``, e.g. the reference camera when the world frame is ``camera:<name>``) has no DLT
    with ``L12 = 1``, and the export is refused (re-express the rig, e.g. ``wandcal calibrate
    --origin``). A DLT holds no distortion, hence the profile beside it.
Camera profile (same three formats)
    One row per camera, space separated, ``cam f width height cx cy AR k1 k2 t1 t2 k3``
    (:mod:`wandcal.formats.easywand`, which reads it back): ``cam`` = 1..N in rig order, ``f =
    fx``, ``AR = fy / fx`` (the float for which ``f * AR`` is ``fy`` again, where one exists),
    the principal point converted like the pixels, and Bouguet's distortion, which is OpenCV's:
    under ``"bottom-left"`` the first tangential term changes sign
    (:func:`wandcal.formats.easywand.profile_distortion`). Exactly the inverse of
    :func:`wandcal.formats.easywand.profile_intrinsics`.

The pixel origin is each format's tool's (above); :func:`export_rig` and :func:`run_export` take
``pixel_origin`` to override it (e.g. ``"bottom-left"`` for DLTdv 7); the command line uses the
format's own.

In the anipose, OpenCV and Pose2Sim files the extrinsics keep rig.json's direction, world to
camera (``X_cam = R X_world + t``), which is also what aniposelib, Pose2Sim and OpenCV's
``projectPoints`` expect, and ``K`` and the distortion coefficients follow OpenCV. In every
format the world frame is rig.json's (``world.frame``), unchanged, and the cameras are written in
rig.json's order.

Notes
-----
- aniposelib's ``CameraGroup.load`` orders the camera tables by sorting their keys as strings,
  so with more than ten cameras the keys are zero-padded (``cam_00`` ... ``cam_11``) to keep
  rig.json's order; with ten or fewer they are exactly aniposelib's own ``cam_0`` ... ``cam_9``.
- Pose2Sim's model has no k3: a non-zero k3 is dropped, with a warning (logged and in the
  report) giving how far that moves points at the image corners.
- OpenCV ``FileStorage`` keys must start with a letter or ``_`` and hold only letters, digits,
  ``_`` and ``-``; a camera name that cannot form the ``<name>_K`` keys is refused (the anipose
  and Pose2Sim formats take any name).
- A fisheye camera (rig.json ``"model": "fisheye"``, OpenCV's fisheye ``(k1, k2, k3, k4)``):
  anipose writes aniposelib's ``fisheye = true`` with the 4 ``distortions`` (its
  ``FisheyeCamera``); opencv writes ``camera_<i>_model: fisheye`` and a 1x4 ``camera_<i>_dist``
  (every camera has its ``camera_<i>_model``); dlt writes the coefficients (``K [R | t]``, valid
  for pixels undistorted with the fisheye model) without the camera profile, with a warning;
  pose2sim, easywand, argus and mcsc refuse it, naming the camera and why (their tools undistort
  with the pinhole model only).
- The DLT formats lose the camera names (the tools number cameras 1..N in column order).
- Argus's Clicker undistorts with ``fx`` on both axes (its profile's AR is not used there): a
  camera with ``fx != fy`` and distortion gets a warning with the shift that causes at the
  image corners (:func:`argus_aspect_px`).
- Not confirmed from documentation: whether Argus's X is 1-based like DLTdv's (wandcal reads and
  writes it as DLTdv 7's, ``X = u + 1``, as :mod:`wandcal.formats.dltdv` does); easyWand's file
  name ``<name>_dltCoefs.csv`` (from users' workflow notes and saved projects; no easyWand manual
  was found); easyWand's ``<name>_easyWandData.mat`` (not written: its fields are not
  documented).

References
----------
aniposelib ``cameras.py`` (``Camera.get_dict``/``load_dict``, ``CameraGroup.dump``/``load``);
Pose2Sim ``calibration.py`` (``toml_write``) and ``common.py`` (``retrieve_calib_params``);
OpenCV ``cv::FileStorage``; DLTdv and easyWand: T. L. Hedrick, Bioinspir. Biomim. 3, 034001
(2008) and D. H. Theriault et al., J. Exp. Biol. 217, 1843-1848 (2014) (the 11-coefficient DLT,
``<name>_dltCoefs.csv``); Argus user guide, Wand module, "Output Files" (``*dlt-coefficients.csv``,
the clicker profile's columns),
https://github.com/backyardbiomech/argus_gui/blob/main/docs/user-guide.md, and Argus's
``sbaDriver.py`` for the exact names (``-dlt-coefficients.csv``, ``-clicker-profile.txt``: the
guide spells the latter ``-clicker_profile.txt``). No code is taken from them, only the file
layouts.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wandcal.calib.camera import Camera, Rig
from wandcal.calib.checks import check_choice
from wandcal.calib.projection import distort_normalized, undistort_normalized
from wandcal.calib.rotations import rotvec_from_matrix
from wandcal.formats.atomic import write_text_atomic
from wandcal.formats.dltdv import PIXEL_ORIGINS, from_opencv_pixels
from wandcal.formats.easywand import ProfileCamera, profile_distortion
from wandcal.formats.json_io import read_rig_json

__all__ = ["DEFAULT_FILENAMES", "FORMATS", "anipose_toml", "k3_dropped_px", "opencv_yaml", "pose2sim_toml",
           "export_rig", "run_export", "toml_float", "toml_string", "dlt_coefficients", "dlt_csv",
           "profile_camera", "camera_profile_text", "profile_path", "argus_aspect_px"]

log = logging.getLogger(__name__)

#: Default output file name of each format, written next to rig.json (for dlt, easywand and
#: argus the DLT coefficients; their camera profile goes beside it, :func:`profile_path`).
DEFAULT_FILENAMES = {"anipose": "calibration.toml", "opencv": "calibration.yml", "pose2sim": "Calib.toml",
                     "dlt": "dltCoefs.csv", "easywand": "easywand_dltCoefs.csv",
                     "argus": "argus-dlt-coefficients.csv", "mcsc": "mcsc"}
FORMATS = tuple(DEFAULT_FILENAMES)


@dataclass(frozen=True)
class _DltLayout:
    """A DLT format's pixel origin and file names: ``<name><dlt_suffix>.csv`` for the
    coefficients, ``<name><profile_suffix>`` for the camera profile."""

    pixel_origin: str
    dlt_suffix: str
    profile_suffix: str


_DLT_LAYOUTS = {"dlt": _DltLayout("top-left", "_dltCoefs", "_profile.txt"),
                "easywand": _DltLayout("top-left", "_dltCoefs", "_profile.txt"),
                "argus": _DltLayout("bottom-left", "-dlt-coefficients", "-clicker-profile.txt")}



# ------------------------------------------------------------------------------------------------- TOML

def toml_float(value) -> str:
    """A finite number as a TOML float with ``repr`` precision (reads back bit-exactly).

    Parameters
    ----------
    value : float or int or numpy scalar

    Returns
    -------
    str
        E.g. ``800.0``, ``-0.25``, ``1e-05``, ``1.5e+20``: Python's shortest round-trip ``repr``,
        which is always valid TOML (an integral value keeps its ``.0``, so it reads as a float).

    Raises
    ------
    ValueError
        If ``value`` is NaN or infinite.
    """
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite number {x!r} to a calibration file")
    return repr(x)


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string: quotes, backslashes and control characters escaped."""
    out = []
    for ch in str(text):
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_array(values) -> str:
    """Nested sequences of numbers as a TOML array of floats (``[[1.0, 0.0], [0.0, 1.0]]``)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        return "[" + ", ".join(toml_float(x) for x in arr) + "]"
    return "[" + ", ".join(_toml_array(row) for row in arr) + "]"


def _toml_table(key: str, items: list[tuple[str, str]]) -> str:
    lines = [f"[{key}]"] + [f"{k} = {v}" for k, v in items]
    return "\n".join(lines) + "\n"


def _camera_items(cam: Camera, n_dist: int, unit_mm: float) -> list[tuple[str, str]]:
    """``matrix``, ``distortions`` (the first ``n_dist`` OpenCV coefficients), ``rotation``
    (Rodrigues vector of ``R``, world to camera) and ``translation`` (``t / unit_mm``: 1 for mm,
    1000 for metres): the camera entries anipose and Pose2Sim share."""
    return [("matrix", _toml_array(cam.intrinsics.K)),
            ("distortions", _toml_array(cam.intrinsics.dist[:n_dist])),
            ("rotation", _toml_array(rotvec_from_matrix(cam.pose.R))),
            ("translation", _toml_array(cam.pose.t / unit_mm))]


# ---------------------------------------------------------------------------------------------- formats

def anipose_toml(rig: Rig) -> str:
    """The rig as an aniposelib/anipose ``calibration.toml`` (see the module docstring).

    Parameters
    ----------
    rig : Rig
        Poses world to camera in mm.

    Returns
    -------
    str
        TOML text: ``[cam_<i>]`` tables with ``name``, ``size`` = [width, height] (integers),
        ``matrix`` (3x3), ``distortions`` (k1, k2, p1, p2, k3), ``rotation`` (Rodrigues vector of
        ``R``, radians), ``translation`` (``t``, mm); then ``[metadata]`` (``adjusted = false``
        as anipose's own calibration writes it, plus wandcal's units and world frame).
    """
    width = len(str(len(rig.cameras) - 1))
    header = (f"# wandcal export for anipose: X_cam = R(rotation) X_world + translation, units mm, "
              f"world frame {toml_string(rig.world_frame)}\n")
    tables = [header]
    for i, cam in enumerate(rig.cameras):
        tables.append(_toml_table(f"cam_{i:0{width}d}", [
            ("name", toml_string(cam.name)),
            ("size", f"[{cam.width}, {cam.height}]"),
            *_camera_items(cam, n_dist=5, unit_mm=1.0),  # a fisheye camera's 4 terms, then its flag
            *([("fisheye", "true")] if cam.intrinsics.is_fisheye else []),
        ]))
    tables.append(_toml_table("metadata", [("adjusted", "false"), ("source", toml_string("wandcal")),
                                           ("units", toml_string("mm")),
                                           ("world_frame", toml_string(rig.world_frame))]))
    return "\n".join(tables)


def pose2sim_toml(rig: Rig) -> str:
    """The rig as a Pose2Sim ``Calib.toml`` (see the module docstring).

    Parameters
    ----------
    rig : Rig
        Poses world to camera in mm.

    Returns
    -------
    str
        TOML text: ``[cam_01]``, ``[cam_02]``, ... tables with ``name``, ``size`` = [width,
        height] (floats, as Pose2Sim writes them), ``matrix`` (3x3), ``distortions`` (k1, k2,
        p1, p2; k3 is dropped, see :func:`k3_dropped_px`), ``rotation`` (Rodrigues vector of
        ``R``), ``translation`` (``t / 1000``, metres), ``fisheye = false``; then
        ``[metadata]`` with ``adjusted = false`` and ``error = 0.0``.
    """
    width = max(2, len(str(len(rig.cameras))))
    header = (f"# wandcal export for Pose2Sim: X_cam = R(rotation) X_world + translation, units m, "
              f"world frame {toml_string(rig.world_frame)}\n")
    tables = [header]
    for i, cam in enumerate(rig.cameras):
        tables.append(_toml_table(f"cam_{i + 1:0{width}d}", [
            ("name", toml_string(cam.name)),
            ("size", _toml_array([cam.width, cam.height])),
            *_camera_items(cam, n_dist=4, unit_mm=1000.0),
            ("fisheye", "false"),
        ]))
    tables.append(_toml_table("metadata", [("adjusted", "false"), ("error", "0.0")]))
    return "\n".join(tables)


def opencv_yaml(rig: Rig) -> str:
    """The rig as OpenCV ``FileStorage`` YAML, written by ``cv2.FileStorage`` itself.

    Parameters
    ----------
    rig : Rig
        Poses world to camera in mm.

    Returns
    -------
    str
        ``%YAML 1.2`` text with ``units: mm``, ``world_frame``, ``n_cameras``, ``camera_names`` (a
        sequence, in rig order) and per camera ``i`` (0-based, in that order) ``camera_<i>_name``,
        ``camera_<i>_size: [width, height]``, ``camera_<i>_model`` (``pinhole`` or ``fisheye``),
        ``camera_<i>_K`` (3x3), ``camera_<i>_dist`` (1x5: k1, k2, p1, p2, k3; a fisheye camera's
        1x4: k1, k2, k3, k4), ``camera_<i>_R`` (3x3) and ``camera_<i>_t`` (3x1, mm); matrices as
        ``!!opencv-matrix`` of doubles (17 significant digits: exact). Keys use the index, not the
        name, because a FileStorage key cannot hold every camera name (``1``, ``cam.1``, spaces).
        Read it with ``cv2.FileStorage(path, cv2.FILE_STORAGE_READ)`` and
        ``fs.getNode("camera_0_K").mat()``.
    """
    fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.writeComment("wandcal export: X_cam = camera_<i>_R X_world + camera_<i>_t (mm); K and dist follow OpenCV")
    fs.write("units", "mm")
    fs.write("world_frame", rig.world_frame)
    fs.write("n_cameras", len(rig.cameras))
    fs.write("camera_names", list(rig.names))
    for i, cam in enumerate(rig.cameras):
        key = f"camera_{i}"
        fs.write(f"{key}_name", cam.name)
        fs.startWriteStruct(f"{key}_size", cv2.FileNode_SEQ | cv2.FileNode_FLOW)
        fs.write("", int(cam.width))
        fs.write("", int(cam.height))
        fs.endWriteStruct()
        fs.write(f"{key}_model", cam.intrinsics.model)
        fs.write(f"{key}_K", np.ascontiguousarray(cam.intrinsics.K, dtype=np.float64))
        fs.write(f"{key}_dist", np.array(cam.intrinsics.dist, dtype=np.float64).reshape(1, -1))
        fs.write(f"{key}_R", np.array(cam.pose.R, dtype=np.float64))
        fs.write(f"{key}_t", np.array(cam.pose.t, dtype=np.float64).reshape(3, 1))
    return fs.releaseAndGetString()


def k3_dropped_px(camera: Camera) -> float:
    """How far dropping k3 moves a point at the image corners, in pixels.

    The four corners are taken as undistorted normalised points ``K^-1 (u, v, 1)`` and the
    radial term ``k3 r^6`` is removed; the largest resulting pixel shift is returned (0.0 when
    k3 is 0). An estimate for the warning of the Pose2Sim export, not an exact bound.
    """
    k3 = float(camera.intrinsics.dist[4])
    if k3 == 0.0:
        return 0.0
    intr = camera.intrinsics
    u = np.array([0.0, camera.width - 1.0, 0.0, camera.width - 1.0])
    v = np.array([0.0, 0.0, camera.height - 1.0, camera.height - 1.0])
    x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    r6 = (x * x + y * y) ** 3
    return float(np.max(np.hypot(intr.fx * k3 * r6 * x, intr.fy * k3 * r6 * y)))


_WRITERS = {"anipose": anipose_toml, "opencv": opencv_yaml, "pose2sim": pose2sim_toml}


# -------------------------------------------------------------------------- DLT coefficients, profiles

def _pixel_map(pixel_origin: str, height: int) -> np.ndarray:
    """The 3 x 3 matrix ``A`` of :func:`wandcal.formats.dltdv.from_opencv_pixels` (an affine map,
    read off the images of (0, 0), (1, 0) and (0, 1)): ``(X, Y, 1) = A (u, v, 1)``."""
    o, ex, ey = from_opencv_pixels([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], pixel_origin, height)
    A = np.eye(3)
    A[:2, 0], A[:2, 1], A[:2, 2] = ex - o, ey - o, o
    return A


def dlt_coefficients(camera: Camera, pixel_origin: str = "top-left") -> np.ndarray:
    """The 11 DLT coefficients of ``camera`` for undistorted pixels in a tool's convention.

    Parameters
    ----------
    camera : Camera
        Pose world to camera, mm.
    pixel_origin : {"top-left", "bottom-left"}
        DLTdv 8 / easyWand (``X = u + 1``, ``Y = v + 1``) or DLTdv 7 / Argus (``X = u + 1``,
        ``Y = H - v``), as :func:`wandcal.formats.dltdv.from_opencv_pixels`.

    Returns
    -------
    (11,) float64
        ``L1 .. L11``: the rows of ``A K [R | t]`` (module docstring) divided by its (3, 4) entry
        ``t_z``, that entry left out. Projecting through them gives the undistorted pinhole
        projection ``K [R | t]`` of the rig in the tool's pixels (Hartley & Zisserman sec. 7.1).

    Raises
    ------
    ValueError
        If the world origin lies in the camera's focal plane (``|t_z|`` under 1e-9 of
        ``max(|t|, 1 mm)``): no DLT with ``L12 = 1`` exists.
    """
    check_choice(pixel_origin, "pixel_origin", PIXEL_ORIGINS)
    P = _pixel_map(pixel_origin, camera.height) @ camera.P
    t = camera.pose.t
    if not abs(P[2, 3]) > 1e-9 * max(1.0, float(np.linalg.norm(t))):
        raise ValueError(f"camera {camera.name!r}: the world origin lies in the camera's focal plane (its depth "
                         f"t_z = {t[2]:g} mm, e.g. a world frame that is this camera's own), which 11 DLT "
                         f"coefficients normalised to L12 = 1 cannot hold: express the rig in a world frame whose "
                         f"origin is off every camera's focal plane (wandcal calibrate --origin)")
    return (P / P[2, 3]).reshape(12)[:11]


def dlt_csv(rig: Rig, pixel_origin: str = "top-left") -> str:
    """DLTdv's ``dltCoefs.csv``: 11 rows, one column per camera (rig order), comma separated, no
    header, every number with ``repr`` precision (:func:`toml_float`: reads back bit-exactly)."""
    L = np.stack([dlt_coefficients(cam, pixel_origin) for cam in rig.cameras], axis=1)
    return "".join(",".join(toml_float(x) for x in row) + "\n" for row in L)


def _aspect_ratio(fx: float, fy: float) -> float:
    """``fy / fx``, or a neighbouring float for which ``fx * AR == fy`` exactly (the profile's
    reader computes ``fy = f * AR``), where one of the three does."""
    ar = fy / fx
    for candidate in (ar, math.nextafter(ar, math.inf), math.nextafter(ar, -math.inf)):
        if fx * candidate == fy:
            return candidate
    return ar


def profile_camera(camera: Camera, number: int, pixel_origin: str = "top-left") -> ProfileCamera:
    """``camera``'s row of an easyWand / Argus camera profile: the inverse of
    :func:`wandcal.formats.easywand.profile_intrinsics`.

    ``f = fx``, ``AR = fy / fx``, the principal point converted like the pixels
    (:func:`wandcal.formats.dltdv.from_opencv_pixels`), the distortion as Bouguet's
    ``(k1, k2, t1, t2, k3)`` (:func:`wandcal.formats.easywand.profile_distortion`).
    """
    check_choice(pixel_origin, "pixel_origin", PIXEL_ORIGINS)
    intr = camera.intrinsics
    if intr.is_fisheye:
        raise ValueError(f"camera {camera.name!r}: a camera profile holds Bouguet's pinhole distortion (k1, k2, "
                         "t1, t2, k3), not the fisheye model")
    cx, cy = from_opencv_pixels([intr.cx, intr.cy], pixel_origin, camera.height)
    return ProfileCamera(number, float(intr.fx), camera.width, camera.height, float(cx), float(cy),
                         _aspect_ratio(float(intr.fx), float(intr.fy)),
                         tuple(float(x) for x in profile_distortion(intr.dist, pixel_origin)), number)


def camera_profile_text(rig: Rig, pixel_origin: str = "top-left") -> str:
    """The rig's camera profile: one row per camera, ``cam f width height cx cy AR k1 k2 t1 t2 k3``,
    space separated (``cam`` = 1..N in rig order; numbers with ``repr`` precision)."""
    rows = []
    for number, cam in enumerate(rig.cameras, start=1):
        p = profile_camera(cam, number, pixel_origin)
        values = [str(p.number), toml_float(p.f_px), str(p.width), str(p.height), toml_float(p.cx),
                  toml_float(p.cy), toml_float(p.aspect), *(toml_float(x) for x in p.dist)]
        rows.append(" ".join(values) + "\n")
    return "".join(rows)


def profile_path(dlt_path, fmt: str) -> Path:
    """Where the camera profile goes beside the DLT coefficients ``dlt_path`` of format ``fmt``:
    the name with its format's suffix (``_dltCoefs``, ``-dlt-coefficients``) replaced by the
    profile's (``_profile.txt``, ``-clicker-profile.txt``), e.g. ``dltCoefs.csv`` ->
    ``dltCoefs_profile.txt``, ``wanding_dltCoefs.csv`` -> ``wanding_profile.txt``,
    ``trial-dlt-coefficients.csv`` -> ``trial-clicker-profile.txt``."""
    if fmt not in _DLT_LAYOUTS:
        raise ValueError(f"the {fmt} format has no camera profile (formats with one: {', '.join(_DLT_LAYOUTS)})")
    layout, path = _DLT_LAYOUTS[fmt], Path(dlt_path)
    stem = path.stem
    if stem.endswith(layout.dlt_suffix) and len(stem) > len(layout.dlt_suffix):
        stem = stem[:-len(layout.dlt_suffix)]
    return path.with_name(stem + layout.profile_suffix)


def argus_aspect_px(camera: Camera) -> float:
    """How far Argus's undistortion, which uses ``fx`` on both axes, puts an image corner from the
    rig's own undistorted point, in pixels; 0.0 where ``fx == fy`` or there is no distortion.

    The four corners are taken as undistorted normalised points ``x = K^-1 (u, v, 1)`` (as
    :func:`k3_dropped_px` takes them), distorted with the rig's model and imaged with ``K``, then
    undistorted as Argus does, with ``fy`` replaced by ``fx``; the largest distance to ``K x`` is
    returned. An estimate for the warning of the Argus export: the DLT itself holds the aspect
    ratio, only the undistortion before it is affected.
    """
    intr = camera.intrinsics
    if intr.fx == intr.fy or not np.any(intr.dist):
        return 0.0
    corners = np.array([[0.0, 0.0], [camera.width - 1.0, 0.0], [0.0, camera.height - 1.0],
                        [camera.width - 1.0, camera.height - 1.0]])
    x = (corners - [intr.cx, intr.cy]) / [intr.fx, intr.fy]
    seen_by_argus = distort_normalized(x, intr.dist) * [1.0, intr.fy / intr.fx]  # K'^-1 K d(x), K' = K with fy = fx
    by_argus = undistort_normalized(seen_by_argus, intr.dist, n_iter=50) * intr.fx + [intr.cx, intr.cy]
    return float(np.max(np.linalg.norm(by_argus - corners, axis=1)))


_FISHEYE_REFUSED = {
    "pose2sim": "Pose2Sim reads every camera as a pinhole with OpenCV's (k1, k2, p1, p2) (its Calib.toml's fisheye "
                "flag is not read), so it would undistort this camera wrongly",
    "easywand": "easyWand's camera profile, which it undistorts with, holds Bouguet's pinhole (k1, k2, t1, t2, k3) "
                "only",
    "argus": "Argus's clicker profile, which it undistorts with, holds Bouguet's pinhole (k1, k2, t1, t2, k3) only",
    "mcsc": "MultiCamSelfCal's .rad files hold Bouguet's pinhole kc1..kc4 only",
}
"""Why each format that cannot hold OpenCV's fisheye model refuses a fisheye camera (anipose and
opencv write it; dlt writes its coefficients with a warning, :func:`export_rig`)."""


def _check_models(rig: Rig, fmt: str) -> None:
    """Refuse a fisheye camera in a format that cannot hold it (:data:`_FISHEYE_REFUSED`), naming it."""
    for i, cam in enumerate(rig.cameras):
        if cam.intrinsics.is_fisheye and fmt in _FISHEYE_REFUSED:
            raise ValueError(f"cameras[{i}] ({cam.name!r}): model 'fisheye' cannot be written as {fmt}: "
                             f"{_FISHEYE_REFUSED[fmt]}; export it as anipose or opencv (both hold the fisheye model)")


# -------------------------------------------------------------------------------------------- the stage

def run_export(rig_path, fmt: str, out_path=None, pixel_origin: str | None = None) -> dict:
    """Read ``rig.json`` and write it in another tool's format (:func:`export_rig`), by default
    :data:`DEFAULT_FILENAMES` ``[fmt]`` next to ``rig_path``.

    Raises
    ------
    ValueError
        As :func:`export_rig`; also ``rig_path`` missing, not valid JSON or not a valid rig, a
        camera whose ``model`` is not ``"pinhole"``, or an output that is the input itself.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}: expected one of {', '.join(FORMATS)}")
    rig_path = Path(rig_path)
    rig, _ = read_rig_json(rig_path)
    out = Path(out_path) if out_path is not None else rig_path.parent / DEFAULT_FILENAMES[fmt]
    outputs = [out] + ([profile_path(out, fmt)] if fmt in _DLT_LAYOUTS else [])
    for path in outputs:
        if path.resolve() == rig_path.resolve():
            raise ValueError(f"{path}: refusing to overwrite the input rig.json with the {fmt} export")
    return export_rig(rig, fmt, out, source=rig_path, pixel_origin=pixel_origin)


def export_rig(rig: Rig, fmt: str, out_path, source=None, pixel_origin: str | None = None) -> dict:
    """Write ``rig`` in another tool's format (see the module docstring).

    Parameters
    ----------
    rig : wandcal.calib.camera.Rig
    fmt : {"anipose", "opencv", "pose2sim", "dlt", "easywand", "argus"}
    out_path : str or Path
        Output file (for dlt, easywand and argus the DLT coefficients; the camera profile is
        written to :func:`profile_path` beside it). Its folder must exist; an existing file is
        replaced atomically.
    source : str or Path, optional
        Where ``rig`` came from, to name in messages.
    pixel_origin : {"top-left", "bottom-left"}, optional
        For dlt, easywand and argus: the tools' pixel convention
        (:mod:`wandcal.formats.dltdv`); default the format's (top-left for dlt and easywand,
        bottom-left for argus). Not taken by the other formats.

    Returns
    -------
    dict
        ``path`` (str, the file ``out_path``), ``files`` (every file written, ``path`` first),
        ``format``, ``n_cameras``, ``warnings`` (list of str: a k3 dropped by the Pose2Sim format,
        Argus's undistortion without the aspect ratio; each is also logged), and for the DLT
        formats ``pixel_origin``. Every file is computed before any is written.

    Raises
    ------
    ValueError
        One line naming the file at fault: unknown ``fmt`` or ``pixel_origin``; a camera the
        format cannot hold (a name for OpenCV's keys; for the DLT formats a camera whose focal
        plane holds the world origin); ``out_path`` a folder, in a missing folder, or not
        writable.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}: expected one of {', '.join(FORMATS)}")
    try:
        _check_models(rig, fmt)
    except ValueError as e:
        raise ValueError(f"{source if source is not None else out_path}: {e}") from None
    out = Path(out_path)
    if fmt == "mcsc":  # a folder of files: wandcal.formats.mcsc
        from wandcal.formats.mcsc import export_mcsc

        if pixel_origin is not None:
            raise ValueError("pixel_origin is not taken by the mcsc format (wandcal.formats.mcsc.MCSC_PIXEL_SHIFT_PX)")
        return export_mcsc(rig, out, source=source)
    if out.is_dir():
        raise ValueError(f"{out}: is a folder, expected the path of the {fmt} file to write")
    if not out.parent.is_dir():
        raise ValueError(f"{out}: cannot write, folder {out.parent} does not exist")
    layout = _DLT_LAYOUTS.get(fmt)
    if layout is None and pixel_origin is not None:
        raise ValueError(f"pixel_origin is for the {', '.join(_DLT_LAYOUTS)} formats, not {fmt}")
    origin = pixel_origin if pixel_origin is not None else (layout.pixel_origin if layout else None)
    if layout is not None:
        check_choice(origin, "pixel_origin", PIXEL_ORIGINS)
    try:
        if layout is None:
            texts = {out: _WRITERS[fmt](rig)}
        elif fmt == "dlt" and any(c.intrinsics.is_fisheye for c in rig.cameras):  # no profile can hold it
            texts = {out: dlt_csv(rig, origin)}
        else:
            texts = {out: dlt_csv(rig, origin), profile_path(out, fmt): camera_profile_text(rig, origin)}
    except ValueError as e:
        raise ValueError(f"{source if source is not None else out}: {e}") from None
    for path in texts:
        if path.is_dir():
            raise ValueError(f"{path}: is a folder, expected the path of the {fmt} file to write")
    warnings = []
    for cam in rig.cameras:
        if fmt == "dlt" and cam.intrinsics.is_fisheye:
            k = ", ".join(f"{x:.6g}" for x in cam.intrinsics.dist)
            warnings.append(f"camera {cam.name!r}: fisheye lens: the DLT coefficients are K [R | t] for pixels "
                            f"undistorted with OpenCV's fisheye model (k1..k4 = {k}; cv2.fisheye.undistortPoints with "
                            "P = K), which DLTdv cannot do; the rig's camera profile is not written (Bouguet's model "
                            "cannot hold this camera)")
        if fmt == "pose2sim" and k3_dropped_px(cam) > 0.0:
            warnings.append(f"camera {cam.name!r}: Pose2Sim has no k3, dropped k3 = {float(cam.intrinsics.dist[4]):.6g} "
                            f"(moves image corners by about {k3_dropped_px(cam):.3g} px)")
        if fmt == "argus" and argus_aspect_px(cam) > 0.0:
            warnings.append(f"camera {cam.name!r}: Argus undistorts with fx on both axes, this camera has fy/fx = "
                            f"{cam.intrinsics.fy / cam.intrinsics.fx:.6g} (its undistorted image corners move by "
                            f"about {argus_aspect_px(cam):.3g} px)")
    for path, text in texts.items():
        try:
            write_text_atomic(path, text)
        except OSError as e:
            raise ValueError(f"{path}: cannot write: {e.strerror or e}") from None
    for message in warnings:
        log.warning("%s: %s", out, message)
    report = {"path": str(out), "files": [str(p) for p in texts], "format": fmt, "n_cameras": len(rig.cameras),
              "warnings": warnings}
    if layout is not None:
        report["pixel_origin"] = origin
    return report
