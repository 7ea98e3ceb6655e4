"""Wand observations in one documented layout.

``uv`` has shape ``(n_cams, n_samples, 3, 2)``: pixel coordinates (OpenCV convention) of markers
A, B, C of wand sample ``s`` in camera ``c``; NaN where the camera does not see that marker.
A sample is one instant; ``frames[s]`` is its frame number (or synchronised sample id). A
2-marker wand keeps the layout, its B all NaN (its ends are A and C); so does a single LED, its
B and C all NaN (the LED is A).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from wandcal.calib.checks import check_array

MARKERS = ("A", "B", "C")
TWO_MARKERS = ("A", "C")
"""The markers of a 2-marker wand: its ends, A and C of the A, B, C layout."""
ONE_MARKER = ("A",)
"""The marker of a single LED: A of the layout."""


def markers_shown(uv) -> tuple:
    """The markers that (..., 3, 2) observations hold: :data:`ONE_MARKER` when A alone is seen
    anywhere (a single LED), :data:`TWO_MARKERS` when B is seen nowhere but C is (a 2-marker
    wand), else :data:`MARKERS`."""
    uv = np.asarray(uv)
    seen = np.isfinite(uv[..., 0]) & np.isfinite(uv[..., 1])
    if not seen[..., 1].any():
        if seen[..., 2].any():
            return TWO_MARKERS
        if seen[..., 0].any():
            return ONE_MARKER
    return MARKERS


def complete_views(uv, marker_names: tuple | None = None) -> np.ndarray:
    """(...) bool of (..., 3, 2) observations: every marker of ``marker_names`` (default: the
    markers they hold, :func:`markers_shown`) is seen, u and v finite."""
    uv = np.asarray(uv)
    names = markers_shown(uv) if marker_names is None else tuple(marker_names)
    ok = np.ones(uv.shape[:-2], bool)
    for i in [MARKERS.index(m) for m in names]:  # slice by slice: NumPy's all() over the two short
        for k in range(uv.shape[-1]):  # last axes is over ten times slower
            ok &= np.isfinite(uv[..., i, k])
    return ok if ok.ndim else ok[()]


def natural_key(name: str) -> tuple:
    """Sort key for camera names that orders ``cam2`` before ``cam10`` (ties such as ``c02``/``c2``
    by the name). A run of ASCII digits is compared by its value, as (digits without leading zeros,
    them): the order of ``int`` without its 4300-digit limit."""
    parts = re.split(r"([0-9]+)", name)
    return tuple((len(p.lstrip("0")), p.lstrip("0")) if i % 2 else p for i, p in enumerate(parts)), name


class CameraTrack(NamedTuple):
    """One camera's wand frames before the cameras are matched in time.

    ``frames`` (n,) int frame numbers; ``time_s`` (n,) float seconds, or None when the camera
    has no time stamps (NaN entries: unknown); ``uv`` (n, 3, 2) pixels of A, B, C, NaN where a
    marker is missing. A tuple, so ``frames, time_s, uv = track`` works.
    """

    frames: np.ndarray
    time_s: np.ndarray | None
    uv: np.ndarray


@dataclass(frozen=True, eq=False)
class WandObservations:
    """Ordered A, B, C wand markers seen by several cameras over many samples.

    ``marker_names``: the wand's markers, :data:`MARKERS`, :data:`TWO_MARKERS` (B all NaN) or
    :data:`ONE_MARKER` (a single LED, B and C all NaN); by default the markers ``uv`` holds
    (:func:`markers_shown`).
    """

    camera_names: tuple
    frames: np.ndarray
    uv: np.ndarray
    marker_names: tuple | None = None

    def __post_init__(self):
        names = tuple(self.camera_names)
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {list(names)}")
        frames = np.asarray(self.frames)
        if frames.ndim != 1:
            raise ValueError(f"frames must be 1-D, got shape {frames.shape}")
        uv = check_array(self.uv, (len(names), frames.shape[0], 3, 2), "uv", finite=False)
        if np.any(np.isinf(uv)):
            raise ValueError("uv must not contain infinities (use NaN for missing)")
        markers = markers_shown(uv) if self.marker_names is None else tuple(self.marker_names)
        if markers not in (MARKERS, TWO_MARKERS, ONE_MARKER):
            raise ValueError(f"marker_names must be {MARKERS}, {TWO_MARKERS} or {ONE_MARKER}, got {markers!r}")
        if markers == TWO_MARKERS and np.isfinite(uv[:, :, 1]).any():
            raise ValueError("uv must have marker B all NaN for a 2-marker wand (marker_names A, C), got "
                             f"{int(np.isfinite(uv[:, :, 1, 0]).sum())} views with B")
        if markers == ONE_MARKER and np.isfinite(uv[:, :, 1:]).any():
            raise ValueError("uv must have markers B and C all NaN for a single LED (marker_names A), got "
                             f"{int(np.isfinite(uv[:, :, 1:, 0]).any(axis=-1).sum())} views with B or C")
        object.__setattr__(self, "marker_names", tuple(markers))
        uv = uv.copy()
        uv.setflags(write=False)
        frames = frames.copy()
        frames.setflags(write=False)
        object.__setattr__(self, "camera_names", names)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "uv", uv)

    @property
    def n_cams(self) -> int:
        return len(self.camera_names)

    @property
    def n_samples(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)

    def seen(self) -> np.ndarray:
        """(n_cams, n_samples) bool: the camera sees every marker of the wand in the sample."""
        return complete_views(self.uv, self.marker_names)

    def index(self, name: str) -> int:
        try:
            return self.camera_names.index(name)
        except ValueError:
            raise KeyError(f"no camera {name!r} in observations (cameras: {', '.join(self.camera_names)})") from None

    def shared(self, i: int, j: int) -> np.ndarray:
        """Indices of samples where cameras ``i`` and ``j`` both see every marker of the wand."""
        s = self.seen()
        return np.flatnonzero(s[i] & s[j])

    def subset(self, names) -> "WandObservations":
        """The observations of the named cameras only, in that order."""
        idx = [self.index(n) for n in names]
        return WandObservations(tuple(names), self.frames, self.uv[idx], self.marker_names)
