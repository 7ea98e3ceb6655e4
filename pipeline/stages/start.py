"""The start stage: the samples in; the paper's rig (Fu, Quan and Cai) out, cached in the work folder.

``run_start`` calibrates every camera pair with the paper's method and chains the pairs over the
view graph (:func:`wandcal.calib.paper.calibrate_paper`). For ``--method bundle`` the start only
has to reach the bundle adjustment's basin: one pair by the paper's method and every other camera
resected on the wand markers it triangulates (:func:`wandcal.calib.resection_start.calibrate_resection`),
or, where that cannot place every camera, the paper's pairs, each on a seeded subset of its
shared samples: first on the central views (a wide lens's outer views fit no pinhole; the pairs
on them are slow, :func:`wandcal.calib.paper.calibrate_paper_central_first`), then, where those leave a camera out, on every view.

With a 2-marker wand ``--method paper`` runs the same steps, its pairs refined on the terms of
cost (6) that exist without B (:data:`wandcal.calib.paper.PAIR_COSTS`, also in ``report.json``
``pair_cost``), and says so: the paper's own cost (6) is the 3-marker wand's.

A single LED has no wand for the paper's method: its start is an incremental reconstruction up
to scale (:func:`wandcal.calib.point_start.calibrate_points`), refined by the bundle adjustment.
"""

from __future__ import annotations

import dataclasses
import logging

from wandcal.calib import paper
from wandcal.calib.camera import Wand
from wandcal.calib.fisheye_start import calibrate_fisheye_start
from wandcal.calib.observations import WandObservations
from wandcal.calib.resection_start import calibrate_resection
from wandcal.stages.cache import StageCache, fingerprint

__all__ = ["BUNDLE_START_PAIR_SAMPLES", "StartResult", "run_start"]

log = logging.getLogger(__name__)

BUNDLE_START_PAIR_SAMPLES = 600
"""Shared samples per pair for the paper's start of ``--method bundle`` (a seeded subset);
``--method paper`` uses every sample."""


@dataclasses.dataclass(frozen=True, eq=False)
class StartResult:
    """``paper``: the paper's calibration; ``config``: the resolved configuration it ran with;
    ``key``: its cache fingerprint (later stages chain theirs from it)."""

    paper: paper.PaperCalibration
    config: paper.PaperConfig
    key: str


def run_start(obs: WandObservations, specs, wand: Wand, reference: str | None, method: str,
              config: paper.PaperConfig, stages: StageCache, *, known: dict | None = None,
              refine_known: bool = False, fisheye: bool = False) -> StartResult:
    """The paper's calibration of ``obs`` (reused from ``stages`` when made from the same samples
    and settings).

    ``known`` (camera -> Intrinsics) and ``refine_known``: known intrinsics start the pairs and
    ride on the start rig (:func:`wandcal.calib.paper.calibrate_paper`). ``fisheye`` (a fisheye
    rig's start, ``--intrinsics fisheye`` without known intrinsics): the pairs run on each
    camera's pixels undistorted by equidistant lens guesses, the best-reprojecting guess is the
    start (:func:`wandcal.calib.fisheye_start.calibrate_fisheye_start`; its cameras fisheye).

    Raises
    ------
    wandcal.calib.CalibrationError
        No camera pair shares enough samples, or the view graph is too weak.
    """
    if wand.is_led:
        return _run_point_start(obs, specs, reference, config, stages, known or {})
    if method == "paper" and wand.n_markers != 3:
        log.warning("--method paper with a 2-marker wand: the paper's cost (6) needs marker B (its terms g1, g2, "
                    "g4); each pair is refined on g3 (|AC| - L) and g5 (epipolar) alone (report.json pair_cost)")
    if method == "bundle" and config.max_pair_samples is None:
        config = dataclasses.replace(config, max_pair_samples=BUNDLE_START_PAIR_SAMPLES)
    parts, extra = (obs.camera_names, obs.frames, obs.uv, specs, wand, reference, config), {}
    if known:  # absent otherwise: a calibration without known intrinsics keeps its key and its call
        parts, extra = parts + (known, refine_known), {"known": known, "refine_known": refine_known}
    if fisheye:  # which start made it (the code that did is in every fingerprint)
        parts = parts + ("fisheye-start",)
    elif method == "bundle":
        parts = parts + ("resection-start",)
    key = fingerprint("start", *parts)

    def compute():
        if fisheye:
            return calibrate_fisheye_start(obs, specs, wand, reference, config, **extra).paper
        if method == "bundle":
            got = calibrate_resection(obs, specs, wand, reference, config, **extra)
            if got is not None:
                return got
            return paper.calibrate_paper_central_first(obs, specs, wand, reference, config, **extra)
        return paper.calibrate_paper(obs, specs, wand, reference, config, **extra)

    result = stages.get_or_compute("start", key, compute)
    return StartResult(result, config, key)


def _run_point_start(obs: WandObservations, specs, reference: str | None, config: paper.PaperConfig,
                     stages: StageCache, known: dict) -> StartResult:
    """A single LED's start (:func:`wandcal.calib.point_start.calibrate_points`, seeded by
    ``config.seed``), cached like the wand's."""
    from wandcal.calib.point_start import PointStartConfig, calibrate_points

    point_config = PointStartConfig(seed=config.seed)
    key = fingerprint("start-led", obs.camera_names, obs.frames, obs.uv, specs, reference, point_config, known)
    result = stages.get_or_compute("start", key, lambda: calibrate_points(obs, specs, reference, point_config,
                                                                          known=known))
    return StartResult(result, config, key)
