"""Footage that fights back: fused markers, irregular frame timing, duplicated frames, 16-bit frames.

What a real capture does to the frames beyond the faults of :mod:`wandcal.renders.faults`
(``[footage]`` in a scene TOML, :class:`FootageConfig`; all off by default, and a scene with
none of them renders exactly as before):

- fused markers: now and then the wand is turned to point (nearly) at one camera, so that two
  or three of its markers lie on one line of sight and their images overlap into one blob. The
  wand's direction is blended towards the line from the wand's centre to that camera's centre
  over ``fused_s`` seconds (weight ``cos^2`` of the time from the event's middle, 1 there: the
  markers exactly behind one another); :func:`fused_markers` then finds, in every camera frame,
  the markers whose drawn shapes touch (which camera was aimed at does not matter: any camera
  can see a fusion). The ground truth never counts a fused marker as observed (it is ``merged``);
  ``ground_truth/fused.csv`` lists the camera frames;
- irregular frame timing: each frame interval of a camera's own clock is ``(1 + u) / fps``, ``u``
  uniform in ``[-interval_jitter, interval_jitter]`` (a variable-frame-rate camera); the
  accumulated deviation from ``j / fps`` is the clock's ``jitter_s``, so time stamps
  (``timestamps.csv``) and true times follow the same formula as the jitter of
  :mod:`wandcal.renders.timing`, and the cameras count as unsynchronised;
- duplicated frames: a frame that repeats the one before it, byte for byte (a capture chain that
  fills a missed slot), with its own, later, time stamp; its true time, wand, occlusions and
  spurious blobs are its source frame's, so the ground truth (observations, camera_frames.csv)
  describes what the image shows. ``ground_truth/duplicates.csv`` lists them;
- 16-bit frames (``bit_depth = 16``): the sensor's signal on 8-bit DN scale times 256, rounded
  to 16 bits (saturating at the same light as 8 bits, with 256 times finer steps), written as
  16-bit PNGs.

Saturation needs no option of its own: ``[imaging] marker_dn`` above 255 saturates the markers
(flat-topped blobs), ``background_dn`` near 255 the background, and ``[faults]``
``distractor_dn`` / ``distractor_radius_px`` make large saturated distractors.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import describe
from wandcal.calib.projection import in_image, project_points
from wandcal.renders.fields import convert_fields

__all__ = ["FootageConfig", "Pointing", "plan_pointing", "fused_markers", "irregular_clocks", "duplicated_frames",
           "repeat_sources", "check_footage_for_video", "FUSED_TOUCH_PX"]

FUSED_TOUCH_PX = 0.0
"""Gap (px) between the drawn shapes (before the PSF) of two markers at or under which they are
one blob: shapes that touch or overlap."""


@dataclass(frozen=True)
class FootageConfig:
    """How the footage fights back (module docstring); every default is off.

    Attributes
    ----------
    fused_rate_hz : float
        Times per second (>= 0) the wand is pointed at a camera, default 0.
    fused_s : float
        Length of each pointing (s, > 0), default 0.5.
    interval_jitter : float
        Largest relative deviation of a frame interval, in [0, 1), default 0 (regular frames).
    duplicate_rate : float
        Probability that a frame repeats the frame before it, default 0.
    bit_depth : int
        8 or 16 bits per pixel, default 8.
    """

    fused_rate_hz: float = 0.0
    fused_s: float = 0.5
    interval_jitter: float = 0.0
    duplicate_rate: float = 0.0
    bit_depth: int = 8

    def __post_init__(self):
        convert_fields(self, {"fused_rate_hz": "nonnegative", "fused_s": "positive", "interval_jitter": "fraction",
                            "duplicate_rate": "probability", "bit_depth": "positive_count"})
        if self.bit_depth not in (8, 16):
            raise ValueError(f"bit_depth must be 8 or 16, got {describe(self.bit_depth)}")

    @property
    def is_default(self) -> bool:
        return self == FootageConfig()


@dataclass(frozen=True, eq=False)
class Pointing:
    """Times the wand is turned to point at a camera.

    Attributes
    ----------
    times_s : (E,) float64
        Middle of each event on the session clock (s).
    half_s : float
        Half its length (s).
    targets_mm : (E, 3) float64
        The camera centre pointed at (world, mm).
    cameras : tuple of str
        Its name.
    """

    times_s: np.ndarray
    half_s: float
    targets_mm: np.ndarray
    cameras: tuple

    def turn(self, times_s: np.ndarray, center_mm: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """The (n, 3) unit directions blended towards each event's line of sight (module docstring).
        The line's sign is chosen once per event, the one nearer the wave's direction over the
        event (weighted by the blend): chosen frame by frame it flipped where the wave turned
        across the line of sight, and the wand turned end for end between two frames (the wide
        preset, seed 11: 174 deg in one frame)."""
        d = np.array(direction, dtype=np.float64)
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        for tc, target in zip(self.times_s, self.targets_mm):
            active = np.flatnonzero(np.abs(t - tc) < self.half_s)
            if not active.size:
                continue
            w = np.cos(0.5 * np.pi * (t[active] - tc) / self.half_s)[:, None] ** 2
            sight = target - center_mm[active]
            sight /= np.linalg.norm(sight, axis=1, keepdims=True)
            sight *= -1.0 if np.sum(w[:, 0] * np.sum(sight * d[active], axis=1)) < 0.0 else 1.0
            blend = (1.0 - w) * d[active] + w * sight
            d[active] = blend / np.linalg.norm(blend, axis=1, keepdims=True)
        return d


def plan_pointing(config: FootageConfig, cameras, center_at, duration_s: float, rng: np.random.Generator):
    """The pointing events of a session, or None when ``config.fused_rate_hz`` is 0.

    ``round(rate * duration)`` events (at least one), one in each equal slice of the session at a
    uniform time in its middle half; each aimed at a camera drawn among those whose image holds
    the wand's centre then (any camera if none does). ``center_at(times) -> (n, 3)`` is the
    wand's centre (mm).
    """
    if config.fused_rate_hz == 0:
        return None
    count = max(1, int(round(config.fused_rate_hz * duration_s)))
    slot = duration_s / count
    times = (np.arange(count) + 0.5 + rng.uniform(-0.25, 0.25, count)) * slot
    centers = center_at(times)
    sees = np.zeros((count, len(cameras)), dtype=bool)
    for k, cam in enumerate(cameras):
        uv, depth = project_points(centers, cam.intrinsics, cam.pose)
        sees[:, k] = (depth > 0) & in_image(uv, cam.width, cam.height)
    picks = []
    for i in range(count):
        pool = np.flatnonzero(sees[i]) if sees[i].any() else np.arange(len(cameras))
        picks.append(int(pool[rng.integers(0, pool.size)]))
    targets = np.stack([cameras[k].pose.center for k in picks])
    return Pointing(times, 0.5 * config.fused_s, targets, tuple(cameras[k].name for k in picks))


def fused_markers(blob_uv: np.ndarray, extent_px: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    """(n, 3) True where a drawn marker's shape (``extent_px`` about ``blob_uv``, before the PSF)
    touches another drawn marker's: their images are one blob (:data:`FUSED_TOUCH_PX`)."""
    fused = np.zeros(drawn.shape, dtype=bool)
    uv = np.nan_to_num(blob_uv)
    ext = np.nan_to_num(extent_px)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        d = np.linalg.norm(uv[:, a] - uv[:, b], axis=-1)
        touch = drawn[:, a] & drawn[:, b] & (d <= ext[:, a] + ext[:, b] + FUSED_TOUCH_PX)
        fused[:, a] |= touch
        fused[:, b] |= touch
    return fused


def irregular_clocks(clocks: tuple, config: FootageConfig, fps: float, rng: np.random.Generator) -> tuple:
    """The clocks with irregular frame intervals (module docstring); unchanged when
    ``config.interval_jitter`` is 0. Per camera in rig order, one uniform per frame interval."""
    if config.interval_jitter == 0:
        return clocks
    out = []
    for c in clocks:
        n = c.local_s.shape[0]
        u = rng.uniform(-config.interval_jitter, config.interval_jitter, max(n - 1, 0))
        jitter = c.jitter_s + np.concatenate([[0.0], np.cumsum(u)]) / fps
        local = np.arange(n) / fps + jitter
        time = c.offset_frames / fps + local * (1.0 + c.rate_ppm * 1e-6)
        out.append(dataclasses.replace(c, jitter_s=jitter, local_s=local, time_s=time))
    return tuple(out)


def duplicated_frames(config: FootageConfig, dropped: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n,) int64: for each frame, the earlier frame it repeats (-1: none). A frame ``j >= 1`` is a
    duplicate with probability ``config.duplicate_rate`` when neither it nor ``j - 1`` is dropped;
    a run of duplicates repeats the frame before the run. One uniform per frame (always drawn
    when the rate is not 0)."""
    n = dropped.shape[0]
    source = np.full(n, -1, dtype=np.int64)
    if config.duplicate_rate == 0:
        return source
    hit = rng.uniform(size=n) < config.duplicate_rate
    for j in range(1, n):
        if hit[j] and not dropped[j] and not dropped[j - 1]:
            source[j] = source[j - 1] if source[j - 1] >= 0 else j - 1
    return source


def check_footage_for_video(config: FootageConfig, where: str) -> None:
    """Refuse footage a video cannot carry (16-bit frames: the video codecs written here are 8-bit)."""
    if config.bit_depth != 8:
        raise ValueError(f"{where}: footage.bit_depth = {config.bit_depth} cannot be written as video (8-bit "
                         f"codecs only); render PNG frames instead")


def repeat_sources(source: np.ndarray, clock, faults: dict) -> tuple:
    """A camera's clock and faults (:func:`wandcal.renders.render.plan_session`'s dict) with each
    duplicated frame taking its source frame's true time, occlusions and spurious blobs (its time
    stamp, ``local_s``, stays its own)."""
    dup = np.flatnonzero(source >= 0)
    if not dup.size:
        return clock, faults
    time_s = clock.time_s.copy()
    time_s[dup] = time_s[source[dup]]
    occluded = faults["occluded"].copy()
    occluded[dup] = occluded[source[dup]]
    spurious = faults["spurious"]
    for j in dup.tolist():
        copy = spurious.select(spurious.frame == source[j])
        if len(copy):
            spurious = spurious.concat(dataclasses.replace(copy, frame=np.full(len(copy), j, np.int64)))
    return dataclasses.replace(clock, time_s=time_s), {**faults, "occluded": occluded, "spurious": spurious}
