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

from dataclasses import dataclass

import numpy as np

from calib.camera import Wand
from calib.checks import check_array
from calib.rotations import matrix_from_rotvec
from sample_renders.fields import check_fields

__all__ = ["MotionConfig", "WandTrajectory", "wave_trajectory"]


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
        check_fields(self, {"n_drift": "positive_count", "drift_cycles": "range_positive",
                            "drift_speed_mm_s": "positive", "spread": "positive",
                            "n_wave": "count", "wave_hz": "range_positive", "wave_mm": "nonnegative",
                            "angular_rms_rad_s": "nonnegative", "angular_hz": "range_positive",
                            "turn_rms_rad_s": "nonnegative"})


@dataclass(frozen=True, eq=False)
class WandTrajectory:
    """The wand at every frame.

    Attributes
    ----------
    times_s : (n,) float64
        Frame times, ``frame / fps`` (s).
    center_mm : (n, 3) float64
        A->C midpoint, world frame (mm).
    direction : (n, 3) float64
        Unit vector from A to C.
    markers_mm : (n, 3, 3) float64
        World A, B, C (mm).
    """

    times_s: np.ndarray
    center_mm: np.ndarray
    direction: np.ndarray
    markers_mm: np.ndarray

    def __post_init__(self):
        n = np.asarray(self.times_s).shape[0]
        for name, shape in (("times_s", (n,)), ("center_mm", (n, 3)), ("direction", (n, 3)),
                            ("markers_mm", (n, 3, 3))):
            arr = np.array(check_array(getattr(self, name), shape, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def n_frames(self) -> int:
        return self.times_s.shape[0]


def _sinusoid_sum(t: np.ndarray, freqs_hz: np.ndarray, amps: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """``sum_k amps[k] sin(2 pi freqs[k] t + phases[k])`` for (n,) times; (K,) or (K, d) parameters."""
    arg = 2.0 * np.pi * t[:, None, None] * freqs_hz[None] + phases[None]
    return np.einsum("nkd,kd->nd", np.sin(arg), amps)


def _unit_sum(t: np.ndarray, freqs_hz: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, d) sums of equal-amplitude sinusoids with random phases, unit standard deviation."""
    phases = rng.uniform(0.0, 2.0 * np.pi, freqs_hz.shape)
    return _sinusoid_sum(t, freqs_hz, np.ones(freqs_hz.shape), phases) / np.sqrt(0.5 * freqs_hz.shape[0])


def _directions(t: np.ndarray, fps: float, duration_s: float, config: MotionConfig,
                rng: np.random.Generator) -> np.ndarray:
    """(n, 3) unit directions turned by a smooth random angular velocity."""
    d0 = rng.normal(size=3)
    d0 /= np.linalg.norm(d0)
    # evaluated at the middle of each frame interval; each axis carries 1/sqrt(3) of the RMS
    tm = t + 0.5 / fps
    fast = _unit_sum(tm, rng.uniform(*config.angular_hz, (4, 3)), rng)
    slow = _unit_sum(tm, rng.uniform(*config.drift_cycles, (2, 3)) / duration_s, rng)
    omega = (config.angular_rms_rad_s * fast + config.turn_rms_rad_s * slow) / np.sqrt(3.0)
    out = np.empty((t.shape[0], 3))
    d = d0
    for i in range(t.shape[0]):
        out[i] = d
        d = matrix_from_rotvec(omega[i] / fps) @ d
        d /= np.linalg.norm(d)
    return out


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
        Number of frames (>= 1); frame ``i`` is at ``t = i / fps``.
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
        raise ValueError(f"box_max_mm must exceed box_min_mm, got {lo.tolist()} and {hi.tolist()}")
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(wand, Wand):
        raise ValueError(f"wand must be a Wand, got {type(wand).__name__}")
    if not isinstance(config, MotionConfig):
        raise ValueError(f"config must be a MotionConfig, got {type(config).__name__}")
    t = np.arange(int(n_frames)) / fps
    duration = max(int(n_frames), 2) / fps
    half = 0.5 * (hi - lo)
    drift_hz = rng.uniform(*config.drift_cycles, (config.n_drift, 3)) / duration
    # RMS speed of h * spread * s along each axis where tanh is linear
    speed = half * config.spread * 2.0 * np.pi * np.sqrt(np.mean(drift_hz**2, axis=0))
    drift_hz = drift_hz * np.minimum(1.0, config.drift_speed_mm_s / speed)
    arg = config.spread * _unit_sum(t, drift_hz, rng)
    if config.n_wave and config.wave_mm > 0:
        swing_mm = config.wave_mm * _unit_sum(t, rng.uniform(*config.wave_hz, (config.n_wave, 3)), rng)
        arg = arg + swing_mm / half
    center = 0.5 * (lo + hi) + half * np.tanh(arg)
    direction = _directions(t, fps, duration, config, rng)
    a = center - 0.5 * wand.ac_mm * direction
    markers = np.stack([a, a + wand.ab_mm * direction, a + wand.ac_mm * direction], axis=1)
    return WandTrajectory(t, center, direction, markers)
