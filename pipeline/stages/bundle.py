"""The bundle stage: the samples and the paper's start in; the bundle-adjusted rig out, cached.

``run_bundle`` refines the start by the global bundle adjustment
(:func:`wandcal.calib.bundle.bundle_adjust`: every camera and wand pose at once, the camera model
chosen from the data, robust loss, outlier rejection, uncertainties), then lets it judge every
clock shift that the synchronizer's epipolar check applied (:func:`check_clock_shifts`).
"""

from __future__ import annotations

import copy
import dataclasses
import logging

from wandcal.calib.bundle import BundleConfig, BundleResult, bundle_adjust
from wandcal.calib.camera import Wand
from wandcal.calib.errors import CalibrationError
from wandcal.stages.cache import StageCache, fingerprint
from wandcal.stages.start import StartResult
from wandcal.stages.synchronize import SyncConfig, run_synchronize
from wandcal.sync.match import SyncResult

__all__ = ["BundleStepResult", "check_clock_shifts", "run_bundle", "with_clock_checks"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, eq=False)
class BundleStepResult:
    """``fit``: the bundle adjustment; ``sync``: the samples it was made from (re-matched when a
    clock shift was undone); ``clock_checks``: :func:`check_clock_shifts`' verdicts;
    ``timings_s``: the bundle adjustment's parts (:attr:`BundleResult.timings_s`) when it ran here,
    empty when reused (the cached result holds no clock readings, so that it is the same file
    whenever its inputs are)."""

    fit: BundleResult
    sync: SyncResult
    clock_checks: list
    timings_s: dict = dataclasses.field(default_factory=dict)


def run_bundle(sync: SyncResult, tracks: dict, start: StartResult, wand: Wand, config: BundleConfig,
               sync_config: SyncConfig, stages: StageCache, *, intrinsics_prior=None,
               points=None) -> BundleStepResult:
    """Bundle-adjust ``start``'s rig on ``sync.obs`` (reused from ``stages`` when made from the
    same start and settings), then check the applied clock shifts against it.

    ``tracks`` and ``sync_config`` are what ``sync`` was matched from, so that a camera can be
    matched again without its clock shift. ``intrinsics_prior`` (known intrinsics,
    :class:`wandcal.calib.priors.IntrinsicsPrior`) and ``points`` (background points) go to every
    :func:`wandcal.calib.bundle.bundle_adjust` call.

    Raises
    ------
    wandcal.calib.CalibrationError
        The bundle adjustment cannot run (e.g. too few samples left after rejection).
    """
    extra = {k: v for k, v in (("intrinsics_prior", intrinsics_prior), ("points", points)) if v is not None}
    key = fingerprint("bundle", start.key, config, *extra.items())
    parts = {}

    def compute() -> BundleResult:
        fit = bundle_adjust(sync.obs, start.paper.rig, wand, config, reference=start.paper.reference, **extra)
        parts.update(fit.timings_s)
        return dataclasses.replace(fit, timings_s={})

    fit = stages.get_or_compute("bundle", key, compute)
    sync, fit, checks = check_clock_shifts(sync, fit, tracks, sync_config, wand, config, start.paper.reference,
                                           stages, key, **extra)
    return BundleStepResult(fit, sync, checks, parts)


def check_clock_shifts(sync: SyncResult, fit: BundleResult, tracks: dict, sync_config: SyncConfig, wand: Wand,
                       bundle_config: BundleConfig, reference: str, stages: StageCache, bundle_key: str,
                       **extra) -> tuple:
    """``(sync, fit, checks)``: the bundle adjustment's verdict on the clock shifts that the
    epipolar check of :func:`wandcal.sync.clock.refine_clock` applied.

    That check scores a shift by the Sampson distance to a fundamental matrix, a model without
    lens distortion: with a strongly distorted lens a shift can lower it while the cameras are
    in fact synchronised (seen on studio12's synchronised renders, where a shift of a fraction
    of a millisecond moved a camera's rotation error tenfold). So each camera whose clock was
    shifted is tried without the shift (``keep_clocks``: ``tracks`` matched again), the bundle
    restarted from ``fit``'s rig with its model: the shift is undone when the pixel-noise
    estimate ``sigma_px`` is lower without it. Cameras are tried in the sync report's order, each
    against the best fit so far. The result is a stage of ``stages`` (``"clocks"``); ``checks``
    lists, per camera tried, ``camera``, ``shift_ms``, ``sigma_px_with``, ``sigma_px_without``
    and ``undone`` (its ``clock`` dict as the epipolar check left it under ``clock``).
    """
    cams = (sync.report.get("subframe") or {}).get("cameras", {})
    shifted = {n: c["clock"] for n, c in cams.items() if (c.get("clock") or {}).get("applied")}
    if not shifted:
        return sync, fit, []
    best_sync = sync

    def matched_keeping(kept: tuple) -> SyncResult:
        subframe = dataclasses.replace(sync_config.subframe, keep_clocks=tuple(kept))
        return run_synchronize(tracks, dataclasses.replace(sync_config, subframe=subframe))

    def compute():
        nonlocal best_sync
        kept, best, checks = (), fit, []
        for name, clock in shifted.items():
            trial = (*kept, name)
            trial_sync = matched_keeping(trial)
            try:
                same_model = dataclasses.replace(bundle_config, intrinsics=best.model)
                # the re-fit keeps the model its first fit chose, and the numbers that chose it; cached: no clock
                alt = dataclasses.replace(bundle_adjust(trial_sync.obs, best.rig, wand, same_model, reference=reference,
                                                        **extra), timings_s={}, model_scores=best.model_scores,
                                          lens_families=best.lens_families, model_tests=best.model_tests)
            except (CalibrationError, ValueError) as e:  # e.g. without the shift no view of the camera matches
                log.info("camera %s: clock shift kept (without it the bundle adjustment fails: %s)", name, e)
                continue
            undone = bool(alt.sigma_px < best.sigma_px)
            checks.append({"camera": name, "shift_ms": 1e3 * clock["shift_s"], "sigma_px_with": float(best.sigma_px),
                           "sigma_px_without": float(alt.sigma_px), "undone": undone, "clock": clock})
            log.log(logging.WARNING if undone else logging.INFO,
                    "camera %s: clock shift %+.3f ms %s by the bundle adjustment (pixel noise %.4f px with it, "
                    "%.4f px without)", name, 1e3 * clock["shift_s"], "undone" if undone else "confirmed",
                    best.sigma_px, alt.sigma_px)
            if undone:
                kept, best, best_sync = trial, alt, trial_sync
        return kept, best, checks

    kept, best, checks = stages.get_or_compute("clocks", fingerprint("clocks", bundle_key), compute)
    if kept and best_sync is sync:  # the stage was reused: match the samples it kept again
        best_sync = matched_keeping(tuple(kept))
    return best_sync, best, checks


def with_clock_checks(sync: dict, checks: list) -> dict:
    """The sync report with :func:`check_clock_shifts`' verdicts: ``clock_checks``, and for an
    undone shift the camera's ``clock`` as the epipolar check found it, ``applied`` false and
    the reason in ``status``."""
    sync = {**copy.deepcopy(sync), "clock_checks": [{k: v for k, v in c.items() if k != "clock"} for c in checks]}
    cams = (sync.get("subframe") or {}).get("cameras", {})
    for c in checks:
        if c["undone"] and c["camera"] in cams:
            cams[c["camera"]]["clock"] = {
                **c["clock"], "shift_s": 0.0, "rate_ppm": 0.0, "applied": False,
                "status": ("undone: the bundle adjustment fits better without it (pixel noise "
                           f"{c['sigma_px_without']:.4f} px without, {c['sigma_px_with']:.4f} px with)")}
    return sync
