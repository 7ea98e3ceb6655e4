"""easyWand's files: wand, background and axis points in DLTdv's layout, and the camera profile.

The points are read by :mod:`wandcal.formats.dltdv` (easyWand takes DLTdv's files; the default
pixel origin is DLTdv 8's top-left, verified on a real easyWand project against the authors' own
DLT coefficients: ``tests/pipeline/test_import.py``). The camera profile is a text file, one row
per camera, values separated by white space (or commas)::

    cam f width height cx cy AR [k1 k2 t1 t2 k3]

``cam`` the camera number (1..N, the cameras' column order in the point files), ``f`` the focal
length in pixels, the image size in pixels, the principal point ``(cx, cy)`` in the point files'
pixel convention, ``AR`` the aspect ratio ``fy / fx`` (so ``fy = f * AR``), and optionally the
distortion in Bouguet's radial-tangential model on normalised coordinates: ``k1 k2`` radial
(r^2, r^4), ``t1 t2`` tangential, ``k3`` radial (r^6) — OpenCV's ``(k1, k2, p1, p2, k3)`` in the
same order (OpenCV took the model from Bouguet's toolbox). A row without them has no distortion.
Argus writes and reads the same 12-column profile.

References
----------
.. [1] D. H. Theriault et al., "A protocol and calibration method for accurate multi-camera
   field videography", J. Exp. Biol. 217, 1843-1848 (2014) (easyWand).
.. [2] Argus user guide, "Create a camera profile": camera index, fx, width, height, cx, cy, AR,
   r2, r4 ("same as k1, k2 in OpenCV"), t1, t2, r6 ("same as k3 in OpenCV"),
   https://github.com/backyardbiomech/argus_gui/blob/main/docs/user-guide.md
.. [3] Argus Wand, its command line's help: the profile's intrinsics are sba's
   ``fx px py AR s``; sba (M. Lourakis) defines ``ar`` as "the aspect ratio fv/fu".
.. [4] J.-Y. Bouguet, Camera Calibration Toolbox for Matlab, "Description of the calibration
   parameters" (kc = [k1 k2 p1 p2 k3]).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.formats.files import read_text
from wandcal.calib.camera import Intrinsics
from wandcal.formats.dltdv import PIXEL_ORIGINS, PointFileTool, to_opencv_pixels

__all__ = ["PROFILE_COLUMNS", "TOOL", "ProfileCamera", "CameraProfile", "read_camera_profile",
           "profile_intrinsics", "profile_distortion"]

PROFILE_COLUMNS = ("cam", "f", "width", "height", "cx", "cy", "AR", "k1", "k2", "t1", "t2", "k3")
_SHORT, _FULL = 7, 12

TOOL = PointFileTool("easywand", "top-left", "easyWand wand/background/axis points (DLTdv 8's convention)")


@dataclass(frozen=True)
class ProfileCamera:
    """One row of a camera profile, as written (the point files' pixel convention).

    ``dist`` is ``(k1, k2, t1, t2, k3)``; ``line`` the row's 1-based line in the file.
    """

    number: int
    f_px: float
    width: int
    height: int
    cx: float
    cy: float
    aspect: float
    dist: tuple
    line: int


@dataclass(frozen=True, eq=False)
class CameraProfile:
    """A camera profile: its cameras in camera-number order (1..N)."""

    path: Path
    cameras: tuple

    def __len__(self) -> int:
        return len(self.cameras)

    def sizes(self) -> list[tuple[int, int]]:
        """Each camera's ``(width, height)`` in pixels."""
        return [(c.width, c.height) for c in self.cameras]


def _number(path: Path, line: int, j: int, text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not math.isfinite(x):
        raise ValueError(f"{path}: line {line}, value {j + 1} ({PROFILE_COLUMNS[j]}): not a finite number: {text!r}")
    return x


def _positive_int(path: Path, line: int, j: int, x: float) -> int:
    if x <= 0 or x != int(x):
        raise ValueError(f"{path}: line {line}, value {j + 1} ({PROFILE_COLUMNS[j]}): must be a positive whole "
                         f"number of pixels, got {x:g}")
    return int(x)


def read_camera_profile(path) -> CameraProfile:
    """Read an easyWand (or Argus) camera profile (module docstring).

    Blank lines and lines starting with ``#`` or ``%`` are skipped.

    Returns
    -------
    CameraProfile

    Raises
    ------
    ValueError
        One line naming the file and line: missing, not UTF-8, no cameras, a row of other than
        7 or 12 values (13 or more: an omnidirectional Argus profile, not read), a value that
        is not a number, a width/height that is not a positive whole number, ``f`` or ``AR``
        not positive, camera numbers other than 1..N each once.
    """
    path = Path(path)
    text = read_text(path, "a camera profile (text)")
    cameras = []
    for line, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped[0] in "#%":
            continue
        values = [v for v in re.split(r"[\s,;]+", stripped) if v]
        if len(values) not in (_SHORT, _FULL):
            extra = (" (an omnidirectional Argus profile? wandcal reads the pinhole profile only)"
                     if len(values) > _FULL else "")
            raise ValueError(f"{path}: line {line}: expected 7 values (cam f width height cx cy AR) or 12 "
                             f"(... k1 k2 t1 t2 k3), got {len(values)}{extra}")
        x = [_number(path, line, j, v) for j, v in enumerate(values)]
        number = _positive_int(path, line, 0, x[0])
        width, height = _positive_int(path, line, 2, x[2]), _positive_int(path, line, 3, x[3])
        for j in (1, 6):
            if x[j] <= 0:
                raise ValueError(f"{path}: line {line}, value {j + 1} ({PROFILE_COLUMNS[j]}): must be positive, "
                                 f"got {x[j]:g}")
        if not math.isfinite(x[1] * x[6]):
            raise ValueError(f"{path}: line {line}: f x AR (the focal length fy) must be a finite number, got "
                             f"{x[1]:g} x {x[6]:g}")
        dist = tuple(x[7:12]) if len(x) == _FULL else (0.0,) * 5
        cameras.append(ProfileCamera(number, x[1], width, height, x[4], x[5], x[6], dist, line))
    if not cameras:
        raise ValueError(f"{path}: no cameras (expected one row per camera: cam f width height cx cy AR "
                         f"[k1 k2 t1 t2 k3])")
    numbers = sorted(c.number for c in cameras)
    if numbers != list(range(1, len(cameras) + 1)):
        raise ValueError(f"{path}: camera numbers must be 1..{len(cameras)}, each once (the cameras' order in the "
                         f"point files), got {', '.join(str(c.number) for c in cameras)}")
    return CameraProfile(path, tuple(sorted(cameras, key=lambda c: c.number)))


def profile_intrinsics(camera: ProfileCamera, pixel_origin: str) -> Intrinsics:
    """A profile row as wandcal (OpenCV) intrinsics, for point files in ``pixel_origin``'s convention.

    ``fx = f``, ``fy = f * AR``; the principal point is converted like the pixels
    (:func:`wandcal.formats.dltdv.to_opencv_pixels`), the distortion by
    :func:`profile_distortion` (``p1 = -t1`` under ``"bottom-left"``).

    Parameters
    ----------
    camera : ProfileCamera
    pixel_origin : {"top-left", "bottom-left"}

    Returns
    -------
    wandcal.calib.camera.Intrinsics
    """
    if pixel_origin not in PIXEL_ORIGINS:
        raise ValueError(f"pixel origin must be one of {', '.join(PIXEL_ORIGINS)}, got {pixel_origin!r}")
    cx, cy = to_opencv_pixels([camera.cx, camera.cy], pixel_origin, camera.height)
    return Intrinsics(camera.f_px, camera.f_px * camera.aspect, float(cx), float(cy),
                      profile_distortion(camera.dist, pixel_origin))


def profile_distortion(dist, pixel_origin: str) -> np.ndarray:
    """A profile's ``(k1, k2, t1, t2, k3)`` as OpenCV's ``(k1, k2, p1, p2, k3)``, and back.

    Under ``"top-left"`` the two are the same numbers. Under ``"bottom-left"`` the image's y axis
    is flipped (``v = H - Y``), so the normalised ``y`` changes sign: the radial terms and the
    second tangential term are unchanged and the first tangential term changes sign
    (``p1 = -t1``), which leaves the distortion of every point the same. The map is its own
    inverse, so the same function converts a profile's coefficients to OpenCV's
    (:func:`profile_intrinsics`) and OpenCV's to a profile's (the exports of
    :mod:`wandcal.formats.export`).

    Parameters
    ----------
    dist : (5,) array_like
    pixel_origin : {"top-left", "bottom-left"}

    Returns
    -------
    (5,) float64
    """
    if pixel_origin not in PIXEL_ORIGINS:
        raise ValueError(f"pixel origin must be one of {', '.join(PIXEL_ORIGINS)}, got {pixel_origin!r}")
    k1, k2, t1, t2, k3 = np.asarray(dist, dtype=np.float64)
    return np.array([k1, k2, -t1 if pixel_origin == "bottom-left" else t1, t2, k3], dtype=np.float64)
