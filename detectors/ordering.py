"""The wand identified camera by camera and the wand ratio chosen for all: blobs per frame in,
ordered A, B, C per frame out.

Per camera, static distractors are learned and dropped (:mod:`wandcal.detectors.distractors`)
and the wand is identified among the remaining blobs and ordered A, B, C with temporal tracking
(:func:`wandcal.detectors.wand.identify_wands`); frames without a credible wand are skipped and
counted by reason. The ratio ``|AB| / |AC|`` is the given wand's, checked against what the
frames show, or estimated from them (:func:`choose_b_fraction`). A single LED (``--object led``,
or inferred where no wand can be ordered and the frames show one blob: :func:`infer_led`) is
tracked as one point per frame (:func:`wandcal.detectors.led.identify_led`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from wandcal.calib.errors import CalibrationError
from wandcal.calib.observations import CameraTrack

__all__ = ["BlobFrames", "CameraIdentification", "ONE_BLOB_SHARE", "OrderingResult", "THREE_MARKER_SHARE",
           "TWO_MARKER_SHARE", "WAND_RATIO_TOLERANCE", "WandOrdering", "check_led_frames", "check_one_blob_frames",
           "check_three_marker_frames", "check_two_marker_frames", "choose_b_fraction", "estimate_camera",
           "estimate_cameras", "identify_camera", "identify_led_camera", "identify_two_marker_camera", "infer_led",
           "order_blob_frames", "seen_b_fractions", "two_marker_stats"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class BlobFrames:
    """One camera's blobs grouped by frame: ``frames`` (n,), ``time_s`` (n,) NaN if unknown,
    ``blobs`` a tuple of (k_i, 2) pixel arrays."""

    camera: str
    frames: np.ndarray
    time_s: np.ndarray
    blobs: tuple


@dataclass(frozen=True, eq=False)
class CameraIdentification:
    """One camera's wand frames (:func:`identify_camera`).

    ``track``: its wand frames; ``stats``: ``n_frames``, ``n_static`` (static blobs set aside),
    ``n_wand_frames``, ``skipped`` (reason -> frames); ``wand_track``: the
    :class:`wandcal.detectors.wand.WandTrack` (chosen blob rows, confidence, skip reasons,
    static blobs)."""

    track: CameraTrack
    stats: dict
    wand_track: object


@dataclass(frozen=True, eq=False)
class OrderingResult:
    """Every camera's wand frames (:func:`order_blob_frames`, :meth:`WandOrdering.finish`), cameras
    in the order they were given.

    ``tracks``: camera -> :class:`~wandcal.calib.observations.CameraTrack` (times NaN where
    unknown); ``stats``: camera -> counts as :class:`CameraIdentification`; ``b_fraction``: the
    ratio ``|AB| / |AC|`` used (NaN for a 2-marker wand or a single LED); ``wand_tracks``: camera ->
    ``WandTrack`` (``EndsTrack``, ``LedTrack``); ``led``: None for a wand, ``"given"`` (``--object
    led``) or ``"inferred"`` (:func:`infer_led`) for a single LED."""

    tracks: dict
    stats: dict
    b_fraction: float
    wand_tracks: dict
    led: str | None = None


WAND_RATIO_TOLERANCE = 0.03
"""Largest difference between the ``|AB|/|AC|`` a given wand implies and the one the frames show
(:func:`wandcal.detectors.wand.estimate_b_fraction`, median over cameras) before ``--wand`` is refused.
The estimate was 0.005 off on ci-small renders and 0.004-0.007 off on the real recording
(0.354, 0.358 for 55/157 = 0.350); a wand 60,150 given for a 70,140 one differs by 0.048."""


def estimate_camera(blobs, config=None) -> tuple:
    """``(estimate, None)`` of one camera's ``|AB| / |AC|`` (:func:`wandcal.detectors.wand.estimate_b_fraction`
    over its frames' blobs), or ``(None, why)`` when its frames cannot give one."""
    from wandcal.detectors.wand import estimate_b_fraction

    try:
        return estimate_b_fraction(blobs, config), None
    except CalibrationError as e:
        return None, str(e)


def estimate_cameras(blob_frames: dict, config=None) -> dict:
    """``{camera: estimate}`` (:func:`estimate_camera`) of the cameras that give one; the others
    are logged with the reason."""
    out = {}
    for n, bf in blob_frames.items():
        est, why = estimate_camera(bf.blobs, config)
        if est is None:
            log.info("camera %s: %s", n, why)
        else:
            out[n] = est
    return out


def seen_b_fractions(wand_tracks: dict) -> dict:
    """``{camera: estimate}`` from identified cameras (``{camera: WandTrack}``): each one's own
    :attr:`wandcal.detectors.wand.WandTrack.b_fraction_seen`, where its frames gave one."""
    return {n: t.b_fraction_seen for n, t in wand_tracks.items() if math.isfinite(t.b_fraction_seen)}


def choose_b_fraction(b_fraction: float | None, estimates: dict) -> float:
    """The wand ratio to identify with: ``b_fraction`` when given and it agrees with the cameras'
    ``estimates`` (camera -> estimate, :func:`estimate_camera`), else their median.

    Raises
    ------
    ValueError
        ``b_fraction`` is None and ``estimates`` is empty, or it is given and differs from their
        median by more than :data:`WAND_RATIO_TOLERANCE` (a wrong ``--wand``).
    """
    seen = float(np.median(list(estimates.values()))) if estimates else None
    if b_fraction is None:
        if seen is None:
            raise ValueError("cannot estimate the wand's |AB|/|AC| from the frames (no camera shows enough clean "
                             "three-marker wand frames): give --wand AB,BC")
        log.info("wand |AB|/|AC| estimated at %.4f (per camera %s)", seen,
                 ", ".join(f"{e:.4f}" for e in estimates.values()))
        return seen
    if seen is not None and abs(min(b_fraction, 1.0 - b_fraction) - seen) > WAND_RATIO_TOLERANCE:
        raise ValueError(f"--wand gives |AB|/|AC| = {min(b_fraction, 1.0 - b_fraction):.3f} but the frames show "
                         f"{seen:.3f} (median over cameras {', '.join(estimates)}): check --wand AB,BC (the "
                         "spacings from the middle marker B to each end, in mm)")
    return float(b_fraction)


def identify_camera(bf: BlobFrames, b_fraction: float, config=None) -> CameraIdentification:
    """:func:`wandcal.detectors.wand.identify_wands` over one camera's frames."""
    from wandcal.detectors.wand import identify_wands

    t = identify_wands(bf.frames, bf.blobs, b_fraction, config)
    stats = {"n_frames": int(bf.frames.size), "n_static": int(t.static.shape[0]), "n_wand_frames": t.n_wand,
             "skipped": t.skipped_counts()}
    return CameraIdentification(CameraTrack(bf.frames[t.found], bf.time_s[t.found], t.uv[t.found]), stats, t)


def identify_two_marker_camera(bf: BlobFrames, config=None) -> CameraIdentification:
    """:func:`wandcal.detectors.two_marker.identify_two_marker` over one camera's frames: its
    ``wand_track`` an :class:`~wandcal.detectors.two_marker.EndsTrack` (segments still labelled
    each their own way), ``stats`` as :func:`identify_camera`'s plus ``n_segments``."""
    from wandcal.detectors.two_marker import identify_two_marker

    t = identify_two_marker(bf.frames, bf.blobs, config)
    return CameraIdentification(CameraTrack(bf.frames[t.found], bf.time_s[t.found], t.uv[t.found]),
                                two_marker_stats(t), t)


def identify_led_camera(bf: BlobFrames, config=None) -> CameraIdentification:
    """:func:`wandcal.detectors.led.identify_led` over one camera's frames: its ``wand_track`` a
    :class:`~wandcal.detectors.led.LedTrack`, ``stats`` as :func:`identify_two_marker_camera`'s
    (``n_wand_frames`` the LED's frames, ``n_segments`` its tracks)."""
    from wandcal.detectors.led import identify_led

    t = identify_led(bf.frames, bf.blobs, config)
    return CameraIdentification(CameraTrack(bf.frames[t.found], bf.time_s[t.found], t.uv[t.found]),
                                two_marker_stats(t), t)


def two_marker_stats(t) -> dict:
    """The counts of :func:`identify_two_marker_camera` of an ``EndsTrack`` (or a ``LedTrack``)."""
    return {"n_frames": int(t.frames.size), "n_static": int(t.static.shape[0]), "n_wand_frames": t.n_wand,
            "skipped": t.skipped_counts(), "n_segments": t.n_segments}


THREE_MARKER_SHARE = 0.5
"""A 2-marker ``--wand L`` is refused when, in the median camera, more than this share of the frames
shows exactly three collinear blobs (a 3-marker wand): measured 0-0.003 per camera on ci-small-2m's
rendered frames, 0.78-0.94 on ci-small's (seed 5)."""
TWO_MARKER_SHARE = 0.5
"""A 3-marker ``--wand AB,BC`` is refused when its identification found the wand in under a tenth
of every camera's frames and, in the median camera, more than this share of the frames shows
exactly two blobs (a 2-marker wand): measured 0.94-1.0 per camera on ci-small-2m's rendered
frames, 0.02-0.07 on ci-small's (seed 5)."""


ONE_BLOB_SHARE = 0.5
"""The frames show a single LED when, in the median camera, more than this share of the frames
(with any blob, static blobs set aside) holds exactly one blob
(:func:`wandcal.detectors.led.one_blob_share`): measured 0.985-1.0 per camera on ci-small-led's
rendered frames, 0.03-0.14 on ci-small's and 0.00-0.04 on ci-small-2m's (seed 5)."""


def _median_one_blob_share(blob_frames: dict, config=None) -> float:
    from wandcal.detectors.led import one_blob_share

    return float(np.median([one_blob_share(bf.blobs, config) for bf in blob_frames.values()])) if blob_frames \
        else 0.0


def infer_led(blob_frames: dict, config=None) -> bool:
    """True when ``{camera: BlobFrames}`` show a single LED (:data:`ONE_BLOB_SHARE`) and no wand:
    in the median camera, neither three collinear blobs (:data:`THREE_MARKER_SHARE`) nor two
    (:data:`TWO_MARKER_SHARE`) in most frames. The detection asks only where no wand's ratio can
    be estimated, so a wand session is never taken for a LED."""
    if not blob_frames or _median_one_blob_share(blob_frames, config) <= ONE_BLOB_SHARE:
        return False
    from wandcal.detectors.two_marker import three_marker_share, two_marker_share

    three = float(np.median([three_marker_share(bf.blobs, config) for bf in blob_frames.values()]))
    two = float(np.median([two_marker_share(bf.blobs, config) for bf in blob_frames.values()]))
    return three <= THREE_MARKER_SHARE and two <= TWO_MARKER_SHARE


def check_led_frames(blob_frames: dict, config=None) -> None:
    """ValueError when frames given as a single LED's (``--object led``) show a wand: three
    collinear blobs (:data:`THREE_MARKER_SHARE`) or two blobs (:data:`TWO_MARKER_SHARE`) in most
    frames of the median camera."""
    if not blob_frames:
        return
    from wandcal.detectors.two_marker import three_marker_share, two_marker_share

    three = float(np.median([three_marker_share(bf.blobs, config) for bf in blob_frames.values()]))
    if three > THREE_MARKER_SHARE:
        raise ValueError(f"--object led gives a single LED, but the frames show three collinear blobs moving together "
                         f"in {three:.0%} of the frames (median camera): a 3-marker wand; give --wand AB,BC (its "
                         "spacings in mm)")
    two = float(np.median([two_marker_share(bf.blobs, config) for bf in blob_frames.values()]))
    if two > TWO_MARKER_SHARE:
        raise ValueError(f"--object led gives a single LED, but the frames show two blobs in {two:.0%} of the frames "
                         "(median camera): a 2-marker wand; give --wand L (its length in mm)")


def _found_enough(found) -> bool:
    """True when some camera's identification (:class:`CameraIdentification`) found the wand in a
    tenth of its frames or more: then the frames need no check for another object."""
    return any(f.stats["n_wand_frames"] >= 0.1 * max(f.stats["n_frames"], 1) for f in found)


def check_one_blob_frames(blob_frames: dict, found: dict, config=None) -> None:
    """ValueError when a wand's identification ``{camera: CameraIdentification}`` found almost
    nothing (under a tenth of every camera's frames) in frames that show one blob
    (:data:`ONE_BLOB_SHARE`): a single LED."""
    if not found or _found_enough(found.values()):
        return
    share = _median_one_blob_share(blob_frames, config)
    if share > ONE_BLOB_SHARE:
        raise ValueError(f"--wand gives a wand, but the frames show one blob in {share:.0%} of the frames (median "
                         "camera) and the wand in almost none: a single LED; give --object led")


def check_three_marker_frames(found: dict) -> None:
    """ValueError when ``{camera: CameraIdentification}`` of a 2-marker wand show a 3-marker one."""
    shares = [f.wand_track.three_marker_share for f in found.values()]
    if shares and float(np.median(shares)) > THREE_MARKER_SHARE:
        raise ValueError(f"--wand gives a 2-marker wand (one length), but the frames show three collinear blobs "
                         f"moving together in {float(np.median(shares)):.0%} of the frames (median camera): a "
                         "3-marker wand; give --wand AB,BC (its spacings in mm)")


def check_two_marker_frames(blob_frames: dict, found: dict, config=None) -> None:
    """ValueError when a 3-marker wand's identification ``{camera: CameraIdentification}`` found
    almost nothing in frames that show two blobs (:data:`TWO_MARKER_SHARE`)."""
    if not found or _found_enough(found.values()):
        return
    from wandcal.detectors.two_marker import two_marker_share

    share = float(np.median([two_marker_share(bf.blobs, config) for bf in blob_frames.values()]))
    if share > TWO_MARKER_SHARE:
        raise ValueError(f"--wand gives a 3-marker wand, but the frames show two blobs in {share:.0%} of the frames "
                         "(median camera) and the 3-marker wand in almost none: a 2-marker wand; give --wand L "
                         "(its length in mm)")


class WandOrdering:
    """The wand identified camera by camera (:meth:`add`, as each camera's blobs become known),
    the wand ratio chosen and checked once all are in (:meth:`finish`).

    With ``b_fraction`` given each camera is identified as it comes, its own estimate coming with
    it (:attr:`wandcal.detectors.wand.WandTrack.b_fraction_seen`) for the check of ``--wand``; without,
    each camera is estimated as it comes (:func:`estimate_camera`) and all are identified with the
    median once every estimate is in.
    """

    def __init__(self, b_fraction: float | None, config=None, two_marker: bool = False, led: bool = False):
        self.b_fraction, self.config, self.two_marker, self.led = b_fraction, config, two_marker, led
        self.blob_frames, self.estimates, self.found, self.names = {}, {}, {}, []

    def add(self, bf: BlobFrames) -> None:
        self.names.append(bf.camera)
        self.blob_frames[bf.camera] = bf
        if self.led:
            self.found[bf.camera] = identify_led_camera(bf, self.config)
        elif self.two_marker:
            self.found[bf.camera] = identify_two_marker_camera(bf, self.config)
        elif self.b_fraction is not None:
            self.found[bf.camera] = identify_camera(bf, self.b_fraction, self.config)
        else:
            self.estimates.update(estimate_cameras({bf.camera: bf}, self.config))
        if not self.led and self.found and _found_enough(self.found.values()):
            self.blob_frames = {}  # the frame checks of finish() pass on the found wand alone: no blobs kept

    def finish(self) -> OrderingResult:
        """Every camera added, in the order they were added; ValueError as :func:`choose_b_fraction`."""
        names = list(self.names)
        if self.led:
            check_led_frames(self.blob_frames, self.config)
            return self._result({n: self.found[n] for n in names}, math.nan, "given")
        if self.two_marker:  # the ends are labelled across cameras by wandcal.stages.ends
            found = {n: self.found[n] for n in names}
            check_three_marker_frames(found)
            check_one_blob_frames(self.blob_frames, found, self.config)
            return self._result(found, math.nan)
        if self.b_fraction is None and not self.estimates and infer_led(self.blob_frames, self.config):
            log.info("no wand in the frames, one blob in most: a single LED (give --wand for a wand)")
            return self._result({n: identify_led_camera(self.blob_frames[n], self.config) for n in names}, math.nan,
                                "inferred")
        if self.b_fraction is None:
            b_fraction = choose_b_fraction(None, self.estimates)
            self.found = {n: identify_camera(self.blob_frames[n], b_fraction, self.config) for n in names}
        else:
            b_fraction = choose_b_fraction(self.b_fraction,
                                           seen_b_fractions({n: self.found[n].wand_track for n in names}))
        found = {n: self.found[n] for n in names}
        check_two_marker_frames(self.blob_frames, found, self.config)
        check_one_blob_frames(self.blob_frames, found, self.config)
        return self._result(found, b_fraction)

    @staticmethod
    def _result(found: dict, b_fraction: float, led: str | None = None) -> OrderingResult:
        return OrderingResult({n: f.track for n, f in found.items()}, {n: f.stats for n, f in found.items()},
                              b_fraction, {n: f.wand_track for n, f in found.items()}, led)


def order_blob_frames(blob_frames: dict, b_fraction: float | None, config=None,
                      two_marker: bool = False, led: bool = False) -> OrderingResult:
    """Per camera: identify and order the wand in every frame (static distractors set aside).

    Parameters
    ----------
    blob_frames : dict camera -> BlobFrames
        Blobs per frame, ``(k_i, >=2)`` with (u, v) first (area, peak may follow).
    b_fraction : float or None
        ``|AB| / |AC|`` of the wand; None: estimated from the frames of all cameras (the median
        of the cameras' estimates, :func:`choose_b_fraction`).
    config : wandcal.detectors.wand.WandConfig, optional
    two_marker : bool
        A 2-marker wand (``b_fraction`` unused): each camera's ends tracked in segments
        (:func:`identify_two_marker_camera`), not yet labelled alike across cameras.
    led : bool
        A single LED (``b_fraction`` unused): one point tracked per camera
        (:func:`identify_led_camera`). Without ``b_fraction``, ``two_marker`` and ``led``, a LED
        is inferred where no camera's frames give a wand ratio and the frames show one blob
        (:func:`infer_led`; the result's ``led`` then says ``"inferred"``).

    Returns
    -------
    OrderingResult

    Raises
    ------
    ValueError
        As :func:`choose_b_fraction` (no estimate, or a wrong ``--wand``); a 2-marker wand on a
        3-marker wand's frames (:func:`check_three_marker_frames`) or the reverse
        (:func:`check_two_marker_frames`); a LED for a wand's frames (:func:`check_led_frames`)
        or a wand for a LED's (:func:`check_one_blob_frames`).
    """
    ordering = WandOrdering(b_fraction, config, two_marker, led)
    for bf in blob_frames.values():
        ordering.add(bf)
    return ordering.finish()
