"""Frozen types for what has identity: intrinsics, poses, cameras, rigs, the wand.

Conventions (DESIGN.md): pixels are OpenCV (u right, v down, (0, 0) the centre of the top-left
pixel); a pose maps world to camera, ``X_cam = R X_world + t``, millimetres; ``dist`` is OpenCV's
``(k1, k2, p1, p2, k3)`` for the ``"pinhole"`` model (the default) and OpenCV's fisheye
``(k1, k2, k3, k4)`` for the ``"fisheye"`` model (:data:`CAMERA_MODELS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import (check_array, check_bool, check_choice, check_int, check_number, check_positive,
                                  check_string)
from wandcal.calib.rotations import check_matrix

CAMERA_MODELS = {"pinhole": 5, "fisheye": 4}
"""The lens models and the length of their ``dist``: ``"pinhole"``, OpenCV's radial-tangential
``(k1, k2, p1, p2, k3)``; ``"fisheye"``, OpenCV's fisheye (Kannala-Brandt) model ``(k1, k2, k3,
k4)``, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``
(:mod:`wandcal.calib.projection`)."""

SLOT_NAMES = {"pinhole": ("f", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
              "fisheye": ("f", "cx", "cy", "k1", "k2", "k3", "k4")}
"""Each model's intrinsic slots, the order the bundle adjustment stores them in (8 slots; a fisheye
camera's eighth is unused and held at 0): ``f`` the mean focal (px), the principal point (px),
then the model's ``dist`` terms."""
N_SLOTS = 8


def image_center_px(width: int, height: int) -> np.ndarray:
    """``((w - 1) / 2, (h - 1) / 2)``: the image centre in OpenCV pixel coordinates (the paper's
    principal point)."""
    return np.array([(width - 1) / 2.0, (height - 1) / 2.0])


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class Wand:
    """A rigid wand of collinear markers: the ends A and C, ``|AC| = ac_mm``, and between them,
    on a 3-marker wand, B with ``|AB| = ab_mm`` and ``|BC| = bc_mm``.

    ``Wand(ab_mm, bc_mm)`` is the paper's 3-marker wand (``ac_mm`` follows, ``ab_mm + bc_mm``);
    :meth:`two_marker` a 2-marker wand of length ``ac_mm`` (``ab_mm`` and ``bc_mm`` None: it has
    no B). Observations keep the A, B, C layout either way (DESIGN.md: a 2-marker wand's
    ``observations.csv`` has A and C rows only); :attr:`marker_index` says which of the three
    slots the wand's markers occupy, so that one implementation serves both.

    :meth:`led` is the degenerate calibration object, one point (a single LED, DESIGN.md's
    ``--object led``): marker A alone, no length (``ac_mm`` None), so no metric scale.
    """

    ab_mm: float | None
    bc_mm: float | None
    ac_mm: float | None = None
    is_led: bool = False

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "is_led", check_bool(self.is_led, "is_led"))
        if self.is_led:
            if self.ab_mm is not None or self.bc_mm is not None or self.ac_mm is not None:
                raise ValueError(f"a single LED (is_led=True) has no marker spacings, got ab_mm={self.ab_mm!r}, "
                                 f"bc_mm={self.bc_mm!r}, ac_mm={self.ac_mm!r}")
            return
        if self.ab_mm is None and self.bc_mm is None:
            set_(self, "ac_mm", check_positive(self.ac_mm, "wand length |AC| (mm)"))
            return
        ab = check_positive(self.ab_mm, "wand |AB| (mm)")
        bc = check_positive(self.bc_mm, "wand |BC| (mm)")
        set_(self, "ab_mm", ab)
        set_(self, "bc_mm", bc)
        ac = ab + bc
        if self.ac_mm is not None:  # as a cache rebuilds it: every field given
            check_number(self.ac_mm, "wand |AC| (mm)", ge=ac, le=ac, what=f"|AB| + |BC| = {ac:g} on a 3-marker wand")
        set_(self, "ac_mm", ac)

    @classmethod
    def two_marker(cls, length_mm: float) -> "Wand":
        """A 2-marker wand: ends A and C, ``length_mm`` apart, no B."""
        return cls(None, None, length_mm)

    @classmethod
    def led(cls) -> "Wand":
        """A single LED (or any one point): marker A only, no length, no scale."""
        return cls(None, None, None, is_led=True)

    def __repr__(self) -> str:
        if self.is_led:
            return "Wand.led()"
        if self.n_markers == 2:
            return f"Wand.two_marker({self.ac_mm!r})"
        return f"Wand({self.ab_mm!r}, {self.bc_mm!r})"

    @property
    def n_markers(self) -> int:
        """3 (A, B, C), 2 (A and C, the ends) or 1 (A, a single LED)."""
        return 1 if self.is_led else 2 if self.ab_mm is None else 3

    @property
    def marker_names(self) -> tuple:
        """``("A", "B", "C")``, ``("A", "C")`` or ``("A",)``."""
        return ("A",) if self.is_led else ("A", "C") if self.ab_mm is None else ("A", "B", "C")

    @property
    def marker_index(self) -> tuple:
        """Positions of the wand's markers in the A, B, C layout of observations: ``(0, 1, 2)``, ``(0, 2)``
        or ``(0,)``."""
        return (0,) if self.is_led else (0, 2) if self.ab_mm is None else (0, 1, 2)

    @property
    def kind(self) -> str:
        """The calibration object's name in reports: ``"wand-3"``, ``"wand-2"`` or ``"led"``."""
        return "led" if self.is_led else f"wand-{self.n_markers}"

    @property
    def b_fraction(self) -> float | None:
        """Position of B along A->C, ``|AB| / |AC|``; None on a 2-marker wand."""
        return None if self.ab_mm is None else self.ab_mm / self.ac_mm

    @property
    def offsets_mm(self) -> np.ndarray:
        """(n_markers,) positions of the wand's markers along A->C from its midpoint (mm)."""
        if self.is_led:
            return np.zeros(1)
        half = 0.5 * self.ac_mm
        if self.ab_mm is None:
            return np.array([-half, half])
        return np.array([-half, -half + self.ab_mm, half])

    def marker_points(self, centers_mm: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """A, B, C (..., 3, 3) of wands whose A->C midpoints are ``centers_mm`` (..., 3) along the
        unit ``directions`` (..., 3), B NaN on a 2-marker wand. Not validated, not normalised
        (the inner loops' form; :meth:`markers` checks its arguments). A single LED is its
        ``centers_mm``, B and C NaN (``directions`` unused)."""
        if self.is_led:
            nan = np.full_like(np.asarray(centers_mm, dtype=np.float64), np.nan)
            return np.stack([np.asarray(centers_mm, dtype=np.float64), nan, nan], axis=-2)
        a = centers_mm - 0.5 * self.ac_mm * directions
        b = np.full_like(a, np.nan) if self.ab_mm is None else a + self.ab_mm * directions
        return np.stack([a, b, a + self.ac_mm * directions], axis=-2)

    def markers(self, center_mm, direction) -> np.ndarray:
        """A, B, C (3, 3) for a wand whose A->C midpoint is ``center_mm`` along ``direction``
        (normalised here); B is NaN on a 2-marker wand."""
        c = check_array(center_mm, (3,), "center_mm")
        d = check_array(direction, (3,), "direction")
        return self.marker_points(c, d / np.linalg.norm(d))


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """Camera intrinsics in pixels: ``K`` (``fx``, ``fy``, ``cx``, ``cy``, no skew) and a lens
    ``model`` with its distortion ``dist``.

    ``model`` is ``"pinhole"`` (the default: OpenCV's ``(k1, k2, p1, p2, k3)``, ``dist`` (5,)) or
    ``"fisheye"`` (OpenCV's fisheye model, ``dist`` (4,) = ``(k1, k2, k3, k4)``); ``dist`` None
    (the default) is no distortion, zeros of the model's length (:data:`CAMERA_MODELS`).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray | None = None
    model: str = "pinhole"

    def __post_init__(self):
        object.__setattr__(self, "fx", check_positive(self.fx, "fx"))
        object.__setattr__(self, "fy", check_positive(self.fy, "fy"))
        for name in ("cx", "cy"):
            object.__setattr__(self, name, check_number(getattr(self, name), name))
        n = CAMERA_MODELS[check_choice(self.model, "model", tuple(CAMERA_MODELS))]
        dist = np.zeros(n) if self.dist is None else self.dist
        name = "dist" if self.model == "pinhole" else "fisheye dist (k1, k2, k3, k4)"
        object.__setattr__(self, "dist", _frozen(check_array(dist, (n,), name)))

    @property
    def is_fisheye(self) -> bool:
        """True for OpenCV's fisheye model."""
        return self.model == "fisheye"

    @property
    def slots(self) -> np.ndarray:
        """(8,) ``f, cx, cy`` and the model's ``dist`` (:data:`SLOT_NAMES`), zero-padded."""
        out = np.zeros(N_SLOTS)
        out[:3] = self.f_px, self.cx, self.cy
        out[3:3 + self.dist.size] = self.dist
        return out

    @classmethod
    def from_slots(cls, slots, aspect=(1.0, 1.0), model: str = "pinhole") -> "Intrinsics":
        """The intrinsics of :attr:`slots` values ``(8,)`` with ``fx = aspect[0] f``, ``fy = aspect[1] f``
        (a fisheye camera's eighth slot is ignored)."""
        v = check_array(slots, (N_SLOTS,), "intrinsic slots")
        n = CAMERA_MODELS[check_choice(model, "model", tuple(CAMERA_MODELS))]
        return cls(v[0] * float(aspect[0]), v[0] * float(aspect[1]), v[1], v[2], v[3:3 + n].copy(), model)

    @classmethod
    def from_focal(cls, f_px: float, width: int, height: int) -> "Intrinsics":
        """Square pixels, principal point at the image centre ``((w-1)/2, (h-1)/2)``, no distortion."""
        return cls(f_px, f_px, *image_center_px(width, height))

    @classmethod
    def from_K(cls, K, dist=None, model: str = "pinhole") -> "Intrinsics":
        K = check_array(K, (3, 3), "K")
        if abs(K[0, 1]) > 1e-9 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9 or abs(K[1, 0]) > 1e-9:
            raise ValueError(f"K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist, model)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def f_px(self) -> float:
        """Mean focal length in pixels."""
        return 0.5 * (self.fx + self.fy)


@dataclass(frozen=True, eq=False)
class Pose:
    """World-to-camera rigid transform: ``X_cam = R @ X_world + t`` (mm)."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "R", _frozen(check_matrix(self.R, "R")))
        object.__setattr__(self, "t", _frozen(check_array(self.t, (3,), "t")))

    @classmethod
    def identity(cls) -> "Pose":
        return cls(np.eye(3), np.zeros(3))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    def inverse(self) -> "Pose":
        """The transform in the opposite direction, ``(R^T, -R^T t)``."""
        return Pose(self.R.T, -self.R.T @ self.t)

    def then(self, other: "Pose") -> "Pose":
        """Compose: apply ``self`` first, then ``other`` (``X'' = R2 (R1 X + t1) + t2``)."""
        return Pose(other.R @ self.R, other.R @ self.t + other.t)

    def apply(self, points) -> np.ndarray:
        """Transform (n, 3) points."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    @property
    def P(self) -> np.ndarray:
        """``[R | t]`` (3, 4)."""
        return np.hstack([self.R, self.t[:, None]])


@dataclass(frozen=True, eq=False)
class CameraSpec:
    """A camera not yet calibrated: a name and an image size in pixels."""

    name: str
    width: int
    height: int

    def __post_init__(self):
        check_string(self.name, "camera name")
        for key in ("width", "height"):
            object.__setattr__(self, key, check_int(getattr(self, key), f"camera {self.name}: {key}", ge=1,
                                                    what="a positive integer"))


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera."""

    name: str
    width: int
    height: int
    intrinsics: Intrinsics
    pose: Pose

    def __post_init__(self):
        CameraSpec(self.name, self.width, self.height)  # validates
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def spec(self) -> CameraSpec:
        return CameraSpec(self.name, self.width, self.height)

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]`` (3, 4), distortion ignored."""
        return self.intrinsics.K @ self.pose.P


@dataclass(frozen=True, eq=False)
class Rig:
    """Calibrated cameras in one world frame (``"camera:<name>"`` or ``"origin"``)."""

    cameras: tuple
    world_frame: str

    def __post_init__(self):
        cams = tuple(self.cameras)
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        object.__setattr__(self, "cameras", cams)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def __getitem__(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"no camera {name!r} in rig (cameras: {', '.join(self.names)})")

    def transformed(self, world_from_new: Pose, world_frame: str) -> "Rig":
        """The same rig expressed in a new world frame.

        ``world_from_new`` maps new-world coordinates to old-world ones.
        """
        cams = tuple(
            Camera(c.name, c.width, c.height, c.intrinsics, world_from_new.then(c.pose)) for c in self.cameras
        )
        return Rig(cams, world_frame)
