"""The start of a fisheye rig (``--intrinsics fisheye``): the paper's pairs on equidistant-undistorted pixels.

A fisheye lens is far from any pinhole camera: the paper's pairs on its raw pixels (Hartley's
focal, a field-of-view search for a pinhole) fit focals up to several times off and can start the
bundle adjustment in a wrong basin. Every fisheye lens is near the equidistant one, ``r = f
theta`` (OpenCV's fisheye model with ``k1 = .. = k4 = 0``), whose ``f`` follows from its field of
view: a horizontal field ``hfov`` puts the image's side edge at ``theta = hfov / 2``, ``f = (w / 2)
/ (hfov / 2)``. :func:`calibrate_fisheye_start` tries a few fields (:data:`FOV_HYPOTHESES_DEG`, the
same for every camera): each undistorts every camera's pixels with its equidistant guess
(principal point at the image centre) into an ideal pinhole camera, keeps the views whose rays all
lie within :data:`MAX_RAY_DEG` of the axis (``tan(theta)`` grows without bound towards 90 deg),
and runs the paper's pairs on them with the guess as known intrinsics
(:func:`wandcal.calib.paper.calibrate_paper` ``known``: the pairs search no focal). The guess whose
start rig (fisheye cameras, the guessed focal, no distortion terms) reprojects the observations
best (:func:`wandcal.calib.evaluate.evaluate_rig`, the RMS over every view, after the cameras it
places: more first) is the start; the bundle adjustment frees each camera's focal and ``k1..k4``.

Where the best guess is a narrow field (at most :data:`PINHOLE_BELOW_DEG`: lenses a pinhole with
radial distortion follows), the paper's own pinhole start (its focal search on the raw pixels of
the central views, or of every view where those leave cameras out:
:func:`wandcal.calib.paper.calibrate_paper_central_first`) is scored too, as the fisheye
camera nearest it (:func:`wandcal.calib.lens_models.fisheye_like`), and the better of the two is
the start: ``--intrinsics fisheye`` on a pinhole rig keeps the start it had.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from wandcal.calib.camera import Intrinsics, Rig, image_center_px
from wandcal.calib.errors import CalibrationError
from wandcal.calib.evaluate import evaluate_rig
from wandcal.calib.lens_models import fisheye_like, views_within
from wandcal.calib.observations import WandObservations

__all__ = ["FOV_HYPOTHESES_DEG", "TRIAL_PAIR_SAMPLES", "MAX_RAY_DEG", "PINHOLE_BELOW_DEG", "StartTrial", "FisheyeStart",
           "equidistant_guess", "calibrate_fisheye_start"]

log = logging.getLogger(__name__)

FOV_HYPOTHESES_DEG = (60.0, 90.0, 120.0, 150.0, 180.0, 210.0)
"""Horizontal fields of view (deg) of the equidistant guesses, the same for every camera, searched
from the two middle ones towards the better, while the next field is better still (the
reprojection RMS of the guesses has had one minimum over the fields on every rig measured: wide
preset 101, 67, 35, 22, 158, 315 px; a fisheye ring 39, 27, 21, 15, 5.0, 6.7 px; a 57-65 deg
pinhole ring 3.3, 10, 27, 161 px). Measured on
the ``wide`` preset (8 cameras whose equidistant fields are 144-190 deg, seed 11, 600 frames,
ground-truth observations + 0.051 px noise, draw 0): the guesses 140, 160 and 180 deg start the
rig 19-36 % / 14-28 deg off, and the fisheye bundle adjustment from each reaches the same minimum
(0.103 % / 0.032 deg / 1.00 mm) where the pinhole start (37 % / 49 deg after the adjustment) did
not; a 30 deg step is therefore fine enough."""
TRIAL_PAIR_SAMPLES = 200
"""Shared samples per pair (a seeded subset, :class:`wandcal.calib.paper.PaperConfig`
``max_pair_samples``) of each equidistant guess's pairs: a start only has to reach the bundle
adjustment's basin. Measured on the ``wide`` rig (1500 samples drawn in its volume, sigma 0.5 px):
a guess's pairs 1.6-3.4 s CPU instead of 5.5-8.7 s with 600, the guesses' RMS within 20 % of
theirs (150 deg best either way)."""
MAX_RAY_DEG = 75.0
"""Views with a marker farther off axis than this under a guess are left out of its pairs (an
ideal pinhole's coordinates are ``tan(theta)``: 3.7 at 75 deg, unbounded at 90)."""
PINHOLE_BELOW_DEG = 120.0
"""The paper's pinhole start is scored too where the best guess's field is at most this (deg)."""


@dataclass(frozen=True)
class StartTrial:
    """One start tried: ``label`` (``"equidistant 150 deg"``, ``"pinhole"``), the cameras it placed,
    its reprojection RMS (px, over every view; NaN where it failed) and ``error`` (why it failed,
    else ``""``)."""

    label: str
    n_cameras: int
    reproj_rms_px: float
    error: str = ""


@dataclass(frozen=True, eq=False)
class FisheyeStart:
    """``paper``: the chosen start (:class:`wandcal.calib.paper.PaperCalibration`, its rig's cameras
    fisheye); ``chosen``: its label; ``trials``: every start tried, in order."""

    paper: object
    chosen: str
    trials: tuple


def equidistant_guess(width: int, height: int, hfov_deg: float) -> Intrinsics:
    """The equidistant fisheye camera (``r = f theta``, OpenCV fisheye with ``k = 0``) whose image
    side edges lie ``hfov_deg / 2`` off its axis, principal point at the image centre."""
    f = 0.5 * width / np.radians(0.5 * hfov_deg)
    return Intrinsics(f, f, *image_center_px(width, height), (0.0, 0.0, 0.0, 0.0), "fisheye")


def _score(rig: Rig, obs: WandObservations) -> float:
    rms = evaluate_rig(rig, obs).overall_reproj_rms_px
    return float(rms) if np.isfinite(rms) else float("inf")


def calibrate_fisheye_start(obs: WandObservations, specs, wand, reference: str | None, config,
                            hypotheses_deg=FOV_HYPOTHESES_DEG, max_ray_deg: float = MAX_RAY_DEG, *,
                            known: dict | None = None, refine_known: bool = False) -> FisheyeStart:
    """The start rig of a fisheye fit (module docstring): the best of the equidistant guesses
    ``hypotheses_deg`` (and, for a narrow best guess, the paper's pinhole start), by the cameras
    placed, then the reprojection RMS.

    ``config``: the paper's settings (:class:`wandcal.calib.paper.PaperConfig`). ``known``
    (camera -> Intrinsics) and ``refine_known``: as :func:`wandcal.calib.paper.calibrate_paper`'s;
    a known camera keeps its intrinsics in every trial (its views cut at ``max_ray_deg`` by its
    own model, :func:`wandcal.calib.lens_models.views_within`) and only the others are guessed;
    with every camera known there is one trial, the paper's on every view.

    Raises
    ------
    wandcal.calib.CalibrationError
        No start placed two cameras (the last start's message).
    """
    from wandcal.calib import paper

    size = {s.name: (s.width, s.height) for s in paper.specs_by_name(obs, specs, reference).values()}
    trials, best, last_error = [], None, None

    def consider(label, run, pinhole=False):
        nonlocal best, last_error
        try:
            p = run()
        except CalibrationError as e:
            last_error = e
            trials.append(StartTrial(label, 0, float("nan"), str(e).splitlines()[0]))
            log.info("start: %s failed: %s", label, e)
            return
        if pinhole:  # the paper's pinhole cameras as fisheye ones; a known camera stays as it is
            p = paper.PaperCalibration(Rig(tuple(c if c.name in known else fisheye_like(c) for c in p.rig.cameras),
                                           p.rig.world_frame), p.reference, p.pairs, p.graph)
        rig = p.rig
        trial = StartTrial(label, len(rig.cameras), _score(rig, obs))
        trials.append(trial)
        log.info("start: %s places %d camera(s), reprojection RMS %.3g px", label, trial.n_cameras,
                 trial.reproj_rms_px)
        rank = (-trial.n_cameras, trial.reproj_rms_px)
        if best is None or rank < best[0]:
            best = (rank, label, p, trial)

    known = {n: i for n, i in (known or {}).items() if n in size}
    if len(known) == len(size):
        consider("known intrinsics", lambda: paper.calibrate_paper(obs, specs, wand, reference, config, known=known,
                                                                   refine_known=refine_known))
        hypotheses_deg = ()
    grid = sorted(float(h) for h in hypotheses_deg)
    trial_config = config
    if grid and (config.max_pair_samples is None or config.max_pair_samples > TRIAL_PAIR_SAMPLES):
        trial_config = dataclasses.replace(config, max_pair_samples=TRIAL_PAIR_SAMPLES)
    fov_of, rank_of = {}, {}

    def guess_rank(i: int) -> tuple:  # tries grid[i] (once) and returns its rank
        if i not in rank_of:
            hfov = grid[i]
            guess = {n: known.get(n) or equidistant_guess(*size[n], hfov) for n in obs.camera_names}
            label = f"equidistant {hfov:g} deg"
            fov_of[label] = hfov
            consider(label, lambda: paper.calibrate_paper(views_within(obs, guess, max_ray_deg), specs, wand,
                                                          reference, trial_config, known=guess,
                                                          refine_known=refine_known))
            t = trials[-1]
            rank_of[i] = (-t.n_cameras, t.reproj_rms_px if t.n_cameras else float("inf"))
        return rank_of[i]

    if grid:  # from the two middle fields on, towards the better one while the next is better still
        i = max(0, (len(grid) - 1) // 2)
        j = min(i + 1, len(grid) - 1)
        step = 1 if guess_rank(j) < guess_rank(i) else -1
        k = j if step == 1 else i
        while 0 <= k + step < len(grid) and guess_rank(k + step) < guess_rank(k):
            k += step
    if hypotheses_deg and (best is None or fov_of[best[1]] <= PINHOLE_BELOW_DEG):
        consider("pinhole", lambda: paper.calibrate_paper_central_first(obs, specs, wand, reference, config,
                                                                        known=known, refine_known=refine_known),
                 pinhole=True)
    if best is None:
        raise last_error
    log.info("start: %s chosen (%d camera(s), reprojection RMS %.3g px)", best[1], best[3].n_cameras,
             best[3].reproj_rms_px)
    return FisheyeStart(best[2], best[1], tuple(trials))
