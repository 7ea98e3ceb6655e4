"""A continuous, human-like wand waving trajectory through a capture volume.

Position: each axis of the wand's A->C midpoint combines a few slow "drift" sinusoids, which
carry the wand across the whole volume during the session (the person walking and reaching), and
faster "swing" sinusoids of a fixed size in mm (the arm, about 0.3-1.5 Hz), passed through
``tanh`` so the centre is smooth (C-infinity) and never leaves the box:

    x(t) = c + h * tanh(spread * s(t) + w(t) / h)

with ``c``, ``h`` the box centre and half-size per axis, ``s`` the drift sum normalised to unit
standard deviation, and ``w`` the swing (mm, RMS ``wave_mm``; near the middle of the box it moves
the wand by ``w`` mm, near the walls less).

Orientation: the wand's unit direction A->C is turned frame by frame by a smooth random angular
velocity, per axis a sum of fast sinusoids (the wrist, RMS ``angular_rms_rad_s``) and slow ones
at the drift's cycles per session (turning the wand over, RMS ``turn_rms_rad_s``). A sinusoidal
angular velocity alone only rocks the wand about its first direction; the slow part integrates
to turns of several radians, so the direction sweeps the whole sphere without jumps.

Everything is drawn from the generator passed in; the same generator state, box, wand, frame
count and frame rate give the same trajectory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Wand
from wandcal.calib.checks import check_array, check_instance, check_int, check_positive
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.renders.fields import convert_fields

__all__ = ["MotionConfig", "WandTrajectory", "WaveMotion", "wave_trajectory", "with_pointing"]


@dataclass(frozen=True)
class MotionConfig:
    """How the wand is waved.

    Attributes
    ----------
    n_drift : int
        Slow components per axis (>= 1), default 3.
    drift_cycles : (float, float)
        Range of the number of cycles each drift component makes over the whole session, default
        (0.6, 2.5): the wand crosses the volume a few times whatever the session length, unless
        that would be faster than ``drift_speed_mm_s``.
    drift_speed_mm_s : float
        Upper bound on the RMS speed of the drift along each axis (mm/s, > 0), default 600 (a
        person walking while waving): in a short session in a large volume the drift frequencies
        are scaled down, and the wand covers only part of the volume.
    spread : float
        Gain of the drift before ``tanh`` (> 0), default 0.8: the time spent in each tenth of an
        axis is then within 15 % of uniform (measured over 200 sessions of 300 frames at 30 Hz);
        higher values push the wand to the walls of the box more often.
    n_wave : int
        Arm-swing components per axis (>= 0), default 2.
    wave_hz : (float, float)
        Frequency range of the swing components (Hz), default (0.3, 1.5).
    wave_mm : float
        RMS amplitude of the swing per axis (mm, >= 0), default 120.
    angular_rms_rad_s : float
        RMS of the fast part of the angular velocity (rad/s, >= 0), default 2.0.
    angular_hz : (float, float)
        Frequency range of its components (Hz), default (0.2, 1.0).
    turn_rms_rad_s : float
        RMS of the slow part (rad/s, >= 0), at ``drift_cycles`` per session, default 1.0.
    """

    n_drift: int = 3
    drift_cycles: tuple = (0.6, 2.5)
    drift_speed_mm_s: float = 600.0
    spread: float = 0.8
    n_wave: int = 2
    wave_hz: tuple = (0.3, 1.5)
    wave_mm: float = 120.0
    angular_rms_rad_s: float = 2.0
    angular_hz: tuple = (0.2, 1.0)
    turn_rms_rad_s: float = 1.0

    def __post_init__(self):
        convert_fields(self, {"n_drift": "positive_count", "drift_cycles": "range_positive",
                            "drift_speed_mm_s": "positive", "spread": "positive",
                            "n_wave": "count", "wave_hz": "range_positive", "wave_mm": "nonnegative",
                            "angular_rms_rad_s": "nonnegative", "angular_hz": "range_positive",
                            "turn_rms_rad_s": "nonnegative"})


@dataclass(frozen=True, eq=False)
class WaveMotion:
    """The wand's motion as a function of time: every random parameter of :func:`wave_trajectory`.

    The centre is the closed form of the module docstring, defined at any time. The direction is
    integrated from ``direction0`` at ``t = 0`` on knots ``t_i = i / fps`` (forwards for ``i > 0``,
    backwards for ``i < 0``); between two knots the wand turns at the constant angular velocity
    ``omega(t_i + 1 / (2 fps))``, so :meth:`direction_at` is continuous and the knot values do
    not depend on which times are asked for.

    Attributes
    ----------
    center0_mm, half_mm : (3,) float64
        Box centre and half-size (mm).
    spread : float
        Drift gain before ``tanh``.
    drift_hz, drift_phase : (K, 3) float64
        Drift frequencies (Hz) and phases (rad).
    swing_mm : float
        RMS swing (mm); 0 for none.
    swing_hz, swing_phase : (J, 3) float64
        Swing frequencies (Hz) and phases (rad); J may be 0.
    direction0 : (3,) float64
        Unit A->C direction at ``t = 0``.
    fast_hz, fast_phase, slow_hz, slow_phase : (4, 3), (4, 3), (2, 3), (2, 3) float64
        The angular velocity's components (Hz, rad).
    fast_rms_rad_s, slow_rms_rad_s : float
        Their RMS (rad/s) before the split over three axes.
    fps : float
        Knot rate of the direction (Hz): the frame rate.
    ab_mm, ac_mm : float
        Marker spacing; ``ab_mm`` None for a 2-marker wand (no B), both None for a single LED
        (marker A at the centre, no direction drawn).
    pointing : Pointing or None
        Times the wand is turned to point at a camera (:class:`wandcal.renders.footage.Pointing`),
        applied to the waved direction at any time; None (default): never.
    """

    center0_mm: np.ndarray
    half_mm: np.ndarray
    spread: float
    drift_hz: np.ndarray
    drift_phase: np.ndarray
    swing_mm: float
    swing_hz: np.ndarray
    swing_phase: np.ndarray
    direction0: np.ndarray
    fast_hz: np.ndarray
    fast_phase: np.ndarray
    slow_hz: np.ndarray
    slow_phase: np.ndarray
    fast_rms_rad_s: float
    slow_rms_rad_s: float
    fps: float
    ab_mm: float | None
    ac_mm: float | None
    pointing: object = None

    def center_at(self, times_s) -> np.ndarray:
        """(n, 3) A->C midpoints (world, mm) at the (n,) times (s)."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        arg = self.spread * _unit_sum_fixed(t, self.drift_hz, self.drift_phase)
        if self.swing_hz.shape[0] and self.swing_mm > 0:
            arg = arg + self.swing_mm * _unit_sum_fixed(t, self.swing_hz, self.swing_phase) / self.half_mm
        return self.center0_mm + self.half_mm * np.tanh(arg)

    def _omega(self, knots: np.ndarray) -> np.ndarray:
        """(n, 3) angular velocity (rad/s) over the knot intervals starting at integer ``knots``."""
        tm = knots / self.fps + 0.5 / self.fps
        fast = _unit_sum_fixed(tm, self.fast_hz, self.fast_phase)
        slow = _unit_sum_fixed(tm, self.slow_hz, self.slow_phase)
        return (self.fast_rms_rad_s * fast + self.slow_rms_rad_s * slow) / np.sqrt(3.0)

    def _knot_directions(self, i_lo: int, i_hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Directions at knots ``i_lo..i_hi`` (``i_lo <= 0 <= i_hi``) and the angular velocity after each."""
        knots = np.arange(i_lo, i_hi + 1)
        omega = self._omega(knots.astype(np.float64))
        out = np.empty((knots.size, 3))
        zero = -i_lo
        d = self.direction0.copy()
        for i in range(zero, knots.size):
            out[i] = d
            d = matrix_from_rotvec(omega[i] / self.fps) @ d
            d /= np.linalg.norm(d)
        d = self.direction0.copy()
        for i in range(zero - 1, -1, -1):
            d = matrix_from_rotvec(-omega[i] / self.fps) @ d
            d /= np.linalg.norm(d)
            out[i] = d
        return out, omega

    def direction_at(self, times_s) -> np.ndarray:
        """(n, 3) unit A->C directions at the (n,) times (s); exactly the knot value at ``i / fps``."""
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        if not t.size:
            return np.zeros((0, 3))
        if not np.all(np.isfinite(t)):
            raise ValueError(f"times_s must be finite, got {np.count_nonzero(~np.isfinite(t))} NaN/inf entries "
                             f"of {t.size}")
        s = t * self.fps
        near = np.round(s)
        on_knot = np.abs(s - near) < 1e-9
        idx = np.where(on_knot, near, np.floor(s)).astype(np.int64)
        i_lo, i_hi = min(int(idx.min()), 0), max(int(idx.max()), 0)
        knots, omega = self._knot_directions(i_lo, i_hi)
        d = knots[idx - i_lo]
        rv = omega[idx - i_lo] * np.where(on_knot, 0.0, t - idx / self.fps)[:, None]
        d = np.where(on_knot[:, None], d, _normalized(_rotate(d, rv)))
        return d if self.pointing is None else self.pointing.turn(t, self.center_at(t), d)

    def markers_at(self, times_s) -> np.ndarray:
        """(n, 3, 3) world A, B, C (mm) at the (n,) times (s); B NaN for a 2-marker wand, B and C for a
        single LED (A, the centre)."""
        center = self.center_at(times_s)
        direction = np.zeros_like(center) if self.ac_mm is None else self.direction_at(times_s)
        return _wand_points(center, direction, self.ab_mm, self.ac_mm)


def with_pointing(traj: "WandTrajectory", pointing) -> "WandTrajectory":
    """``traj`` with its wand turned at the times of ``pointing`` (:class:`wandcal.renders.footage.Pointing`)."""
    motion = dataclasses.replace(traj.motion, pointing=pointing)
    t = traj.times_s
    center, direction = motion.center_at(t), motion.direction_at(t)
    return WandTrajectory(t, center, direction, _wand_points(center, direction, motion.ab_mm, motion.ac_mm), motion)


def _rotate(v: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """Rotate the (n, 3) vectors by the (n, 3) rotation vectors (Rodrigues)."""
    theta = np.linalg.norm(rotvec, axis=1, keepdims=True)
    k = rotvec / np.where(theta > 0, theta, 1.0)
    c, s = np.cos(theta), np.sin(theta)
    return v * c + np.cross(k, v) * s + k * np.sum(k * v, axis=1, keepdims=True) * (1.0 - c)


def _normalized(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _wand_points(center: np.ndarray, direction: np.ndarray, ab_mm: float | None, ac_mm: float | None) -> np.ndarray:
    if ac_mm is None:  # a single LED: A is the centre
        return Wand.led().marker_points(center, direction)
    a = center - 0.5 * ac_mm * direction
    b = np.full_like(a, np.nan) if ab_mm is None else a + ab_mm * direction
    return np.stack([a, b, a + ac_mm * direction], axis=1)


@dataclass(frozen=True, eq=False)
class WandTrajectory:
    """The wand at every frame of the session clock, and the continuous motion behind it.

    Attributes
    ----------
    times_s : (n,) float64
        Frame times, ``frame / fps`` (s).
    center_mm : (n, 3) float64
        A->C midpoint, world frame (mm).
    direction : (n, 3) float64
        Unit vector from A to C.
    markers_mm : (n, 3, 3) float64
        World A, B, C (mm); B NaN for a 2-marker wand, B and C NaN for a single LED.
    motion : WaveMotion, optional
        The motion at any time (:meth:`markers_at`); ``None`` for a trajectory given by samples only.
    """

    times_s: np.ndarray
    center_mm: np.ndarray
    direction: np.ndarray
    markers_mm: np.ndarray
    motion: WaveMotion | None = None

    def __post_init__(self):
        n = np.asarray(self.times_s).shape[0]
        for name, shape in (("times_s", (n,)), ("center_mm", (n, 3)), ("direction", (n, 3)),
                            ("markers_mm", (n, 3, 3))):
            arr = np.array(check_array(getattr(self, name), shape, name, finite=name != "markers_mm"))
            # B may be NaN (2-marker wand), B and C throughout (single LED)
            led = name == "markers_mm" and np.all(np.isnan(arr[:, 1:]))
            if name == "markers_mm" and not np.all(np.isfinite(arr[:, :1] if led else arr[:, ::2])):
                raise ValueError("markers_mm must have finite A and C (A for a single LED), got a NaN or infinite "
                                 "entry")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.motion is not None:
            check_instance(self.motion, WaveMotion, "motion", "a WaveMotion or None")

    @property
    def n_frames(self) -> int:
        return self.times_s.shape[0]

    def markers_at(self, times_s) -> np.ndarray:
        """(n, 3, 3) world A, B, C (mm) at any (n,) times (s), before, during or after the session.

        Raises
        ------
        ValueError
            If the trajectory has no continuous motion, or a time is not finite.
        """
        if self.motion is None:
            raise ValueError("this WandTrajectory holds samples only (motion is None): it cannot be evaluated "
                             "between frames")
        return self.motion.markers_at(times_s)


def _sinusoid_sum(t: np.ndarray, freqs_hz: np.ndarray, amps: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """``sum_k amps[k] sin(2 pi freqs[k] t + phases[k])`` for (n,) times; (K,) or (K, d) parameters."""
    arg = 2.0 * np.pi * t[:, None, None] * freqs_hz[None] + phases[None]
    return np.einsum("nkd,kd->nd", np.sin(arg), amps)


def _unit_sum_fixed(t: np.ndarray, freqs_hz: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """(n, d) sum of equal-amplitude sinusoids normalised to unit standard deviation."""
    return _sinusoid_sum(t, freqs_hz, np.ones(freqs_hz.shape), phases) / np.sqrt(0.5 * freqs_hz.shape[0])


def _phases(rng: np.random.Generator, shape) -> np.ndarray:
    return rng.uniform(0.0, 2.0 * np.pi, shape)


def wave_trajectory(box_min_mm, box_max_mm, wand: Wand, n_frames: int, fps: float, rng: np.random.Generator,
                    config: MotionConfig = MotionConfig()) -> WandTrajectory:
    """Wave ``wand`` through the box for ``n_frames`` frames at ``fps``.

    Parameters
    ----------
    box_min_mm, box_max_mm : (3,) array_like
        Corners of the axis-aligned box (world frame, mm) the wand's A->C midpoint stays in.
    wand : Wand
        Marker spacing.
    n_frames : int
        Number of frames (>= 1); frame ``i`` is at ``t = i / fps``. The motion itself
        (:attr:`WandTrajectory.motion`) is defined at any time, before and after them too.
    fps : float
        Frame rate (Hz, > 0).
    rng : numpy.random.Generator
        The only source of randomness.
    config : MotionConfig
        How the wand is waved.

    Returns
    -------
    WandTrajectory

    Raises
    ------
    ValueError
        On a bad argument; the message names it.
    """
    lo = check_array(box_min_mm, (3,), "box_min_mm")
    hi = check_array(box_max_mm, (3,), "box_max_mm")
    if np.any(hi <= lo):
        raise ValueError(f"box_max_mm must exceed box_min_mm on every axis, got {hi.tolist()} and {lo.tolist()}")
    n_frames = check_int(n_frames, "n_frames", ge=1)
    fps = check_positive(fps, "fps")
    check_instance(rng, np.random.Generator, "rng", "a numpy.random.Generator")
    check_instance(wand, Wand, "wand")
    check_instance(config, MotionConfig, "config")
    duration = max(int(n_frames), 2) / fps
    half = 0.5 * (hi - lo)
    drift_hz = rng.uniform(*config.drift_cycles, (config.n_drift, 3)) / duration
    # RMS speed of h * spread * s along each axis where tanh is linear
    speed = half * config.spread * 2.0 * np.pi * np.sqrt(np.mean(drift_hz**2, axis=0))
    drift_hz = drift_hz * np.minimum(1.0, config.drift_speed_mm_s / speed)
    drift_phase = _phases(rng, drift_hz.shape)
    swing_hz, swing_phase = np.zeros((0, 3)), np.zeros((0, 3))
    if config.n_wave and config.wave_mm > 0:
        swing_hz = rng.uniform(*config.wave_hz, (config.n_wave, 3))
        swing_phase = _phases(rng, swing_hz.shape)
    d0 = rng.normal(size=3)
    d0 /= np.linalg.norm(d0)
    fast_hz = rng.uniform(*config.angular_hz, (4, 3))
    fast_phase = _phases(rng, fast_hz.shape)
    slow_hz = rng.uniform(*config.drift_cycles, (2, 3)) / duration
    slow_phase = _phases(rng, slow_hz.shape)
    motion = WaveMotion(0.5 * (lo + hi), half, config.spread, drift_hz, drift_phase, config.wave_mm, swing_hz,
                        swing_phase, d0, fast_hz, fast_phase, slow_hz, slow_phase, config.angular_rms_rad_s,
                        config.turn_rms_rad_s, fps, wand.ab_mm, wand.ac_mm)
    t = np.arange(int(n_frames)) / fps
    center = motion.center_at(t)
    direction = motion.direction_at(t)
    return WandTrajectory(t, center, direction, _wand_points(center, direction, wand.ab_mm, wand.ac_mm), motion)
