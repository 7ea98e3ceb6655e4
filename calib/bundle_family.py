"""The ``"auto"`` rule's lens family, camera by camera: OpenCV's pinhole or its fisheye model.

The pinhole model's ``(k1, k2, p1, p2, k3)`` follow lenses to ~120 deg; past that (many IR mocap
cameras, GoPro-class and Raspberry Pi wide lenses) only the fisheye model's ``theta_d(theta)``
does. Once :func:`wandcal.calib.bundle_auto.choose_model` has chosen a model with distortion,
:func:`choose_family` fits the same training samples with every camera as a fisheye (started
from the chosen fit, :func:`wandcal.calib.lens_models.fisheye_like`; the pinhole side is the
choice's own training fit, and every fit here stops at the choice's ``CHOICE_FTOL``), re-fits
the held-out samples' poses under each family with the cameras fixed, and gives a camera the fisheye model
where its own held-out views fit better: a lens both models follow stays a pinhole, the model
every other tool reads.

A camera's held-out views are fitted better in the all-fisheye fit as soon as the other cameras'
are, their wand poses being better (measured: pinhole lenses among fisheye ones improved by 2 %):
so the fisheye lenses are those that improve by :data:`CLEAR_MARGIN` (and by
:data:`FAMILY_FLOOR_PX`); where they are some of the
cameras, the rig is fitted again with them fisheye and the rest pinhole, and each of the rest is a
fisheye only if the all-fisheye fit beats that mixed one on its views by ``auto_margin``.

Where ``f+pp+k2``'s training residuals hold no radial pattern on any camera (:func:`radial_gain`
under :data:`RADIAL_HINT`), the all-fisheye fit is not made: every camera stays a pinhole.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from wandcal.calib.bundle_auto import CHOICE_FTOL, camera_rms, holdout_split
from wandcal.calib.bundle_problem import BundleState
from wandcal.calib.bundle_rounds import Setup, solve
from wandcal.calib.camera import Camera, Intrinsics, Pose
from wandcal.calib.lens_models import fisheye_like

__all__ = ["CLEAR_MARGIN", "EARLY_RATIO", "FAMILY_FLOOR_PX", "FAMILY_MODELS", "RADIAL_HINT", "choose_family",
           "clearly_fisheye", "fisheye_fit", "no_radial_pattern", "radial_gain"]

log = logging.getLogger(__name__)

FAMILY_MODELS = ("f+pp+k2", "full")
"""The pinhole models after which the fisheye family is tried: the lens needs distortion."""
CLEAR_MARGIN = 0.05
"""A camera whose held-out RMS is this much lower in the all-fisheye fit has a fisheye lens
(measured on a 4-camera ring, 118 deg fields, sigma 0.3 px: fisheye lenses 6-15 %, pinhole lenses
among them 2 %; the wide preset's 140-170 deg lenses 70-78 %)."""


FAMILY_FLOOR_PX = 1e-3
"""A held-out RMS gain below this (px) never makes a lens a fisheye, whatever its fraction: on
noise-free data both families fit to the solvers' stopping level (1e-9-1e-6 px), where 5 % is
no evidence (measured: a noise-free pinhole rig whose markers' centres were observed but modelled
as 14 mm spheres, pinhole 2.3e-6 px vs fisheye 1e-9 px, the fisheye model having no sphere
offset). Real lens-family gains are 6-78 % of 0.05-1 px noise, 3e-3 px and up."""


def _better(rms_f: np.ndarray, rms_p: np.ndarray, margin: float) -> np.ndarray:
    """Where the fisheye RMS ``rms_f`` beats ``rms_p`` by the fraction ``margin`` and by
    :data:`FAMILY_FLOOR_PX` (False where either is NaN)."""
    with np.errstate(invalid="ignore"):
        return (np.isfinite(rms_f) & np.isfinite(rms_p) & (rms_f < (1.0 - margin) * rms_p)
                & (rms_p - rms_f > FAMILY_FLOOR_PX))


def _as_fisheye(setup: Setup, state: BundleState) -> BundleState:
    """``state`` with every pinhole camera replaced by :func:`fisheye_like` of it."""
    intr = state.intrinsics.copy()
    fisheye = state.fisheye_mask.copy()
    for k in np.flatnonzero(~fisheye):
        width = int(setup.widths[k])
        height = int(round(2.0 * setup.image_centers[k, 1] + 1.0))
        cam = Camera(setup.names[k], width, height, Intrinsics.from_slots(intr[k], state.aspect[k]), Pose.identity())
        intr[k] = fisheye_like(cam).intrinsics.slots
        fisheye[k] = True
    return replace(state, intrinsics=intr, fisheye=fisheye)


EARLY_RATIO = 0.5
"""Where every camera's held-out RMS in the all-fisheye fit is below this fraction of its RMS
under ``f+pp+k2`` (:func:`clearly_fisheye`), the model choice stops there: no pinhole model can
close such a gap (``full``'s tangential terms and k3 gave 1-3 % over ``f+pp+k2`` on the wide
radial rig), and the rig is a fisheye rig. Measured (``wandcal bench lens``'s rigs, sigma 0.5 px,
1500 samples, seeds 0-2): the wide preset's 140-170 deg lenses 0.105-0.177 of ``f+pp+k2``'s RMS
on every camera; the 99-116 deg wide radial rig's 1.02-1.17."""


RADIAL_HINT = 0.01
"""Where no camera's :func:`radial_gain` under ``f+pp+k2``'s training fit reaches this fraction of
its RMS, the all-fisheye fit is not made and every camera stays a pinhole: its residuals hold no
radial pattern a fisheye mapping could take up. The gain is a linear, fixed-pose estimate and
falls short of the joint fit's where the pinhole model fails badly (the wide preset's 140-170 deg
lenses: 8-14 % against 82-90 %), so it only says where the family is worth trying. Measured at
sigma 0.3-0.5 px: the wide radial rig (99-116 deg, ``wandcal bench lens``, seeds 0-4) 0.02-0.31 %
on every camera (the all-fisheye fit 2-17 % worse there); the 118 deg ring of
tests/calib/test_bundle_fisheye.py with radial-tangential lenses 0.16-2.0 %, its fisheye lenses
3.2-8.7 % (all fisheye) and 21 % (two of four; the fisheye fit 14 % better on each), the wide
preset 8-14 %."""

RADIAL_MIN_VIEWS = 50
"""A camera with fewer training views in :func:`radial_gain` has no estimate (infinite: the
all-fisheye fit decides)."""


def radial_gain(fit) -> np.ndarray:
    """(n_cams,) the fraction of each camera's RMS training marker error in the pinhole ``fit``
    that a change of its radial mapping alone could remove, poses and wand samples held: the
    radial component of its residuals (markers beyond 4 sigma left out) fitted, by linear least
    squares, with the fisheye model's ``f theta^(2i+1)`` (i = 0..4) and the pinhole's ``f r^(2i+1)``
    (i = 0..2) of each marker's ray (``theta`` its angle off axis, ``r = tan theta``), the gain
    ``1 - sqrt(1 - removed / total)`` of its squared residuals. Infinite for a fisheye camera, and
    for a camera with fewer than :data:`RADIAL_MIN_VIEWS` views."""
    p, st = fit.problem, fit.state
    n_cams = st.R.shape[0]
    out = np.full(n_cams, np.inf)
    if p.n_obs == 0:
        return out
    samples = p.sample_index[p.obs_sample]
    X = (st.centers[samples][:, None, :]
         + p.offsets_mm[None, :, None] * st.directions[samples][:, None, :])  # (n_obs, m, 3) mm
    Xc = np.einsum("nij,nmj->nmi", st.R[p.obs_cam], X - st.C[p.obs_cam][:, None, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        xy = Xc[..., :2] / Xc[..., 2:3]
        r = np.hypot(xy[..., 0], xy[..., 1])
        radial = np.sum(fit.errors * xy, axis=-1) / r  # (n_obs, m) px along the ray's image direction
    d2 = np.sum(fit.errors**2, axis=-1)
    ok = (Xc[..., 2] > 0) & (r > 0) & np.isfinite(radial) & (d2 <= (4.0 * fit.sigma_px) ** 2)
    if p.marker_mask is not None:
        ok &= p.marker_mask
    theta = np.arctan(np.where(ok, r, 0.0))
    basis = np.stack([theta ** (2 * i + 1) for i in range(5)] + [r ** (2 * i + 1) for i in range(3)], axis=-1)
    for k in np.flatnonzero(~st.fisheye_mask):
        m = ok & (p.obs_cam == k)[:, None]
        total = float(d2[m].sum())
        if int((p.obs_cam == k).sum()) < RADIAL_MIN_VIEWS or total <= 0.0:
            continue
        A, y = basis[m], radial[m]
        A = A / np.abs(A).max(axis=0)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        removed = float(y @ y - np.sum((y - A @ coef) ** 2))
        out[k] = 1.0 - np.sqrt(max(1.0 - removed / total, 0.0))
    return out


def no_radial_pattern(gain) -> bool:
    """No camera's :func:`radial_gain` reaches :data:`RADIAL_HINT` (``gain`` None: not measured,
    False): no fisheye lens could take up the residuals, and the all-fisheye fit is not made."""
    return gain is not None and bool(np.all(np.asarray(gain) < RADIAL_HINT))


def fisheye_fit(setup: Setup, state: BundleState, keep: np.ndarray, sigma_px: float):
    """The all-fisheye training fit from the pinhole fit ``state`` and its held-out re-fit:
    ``(fish, fish_ho)`` (:func:`choose_family` takes it as ``fish_fit``)."""
    cfg = setup.config
    train, test = holdout_split(cfg, keep)
    loose = max(cfg.ftol, CHOICE_FTOL)
    fish = solve(setup, _as_fisheye(setup, state), "full", train, sigma_px, ftol=loose)
    fish_ho = solve(setup, fish.state, "full", test, fish.sigma_px, fix_cameras=True, ftol=loose)
    return fish, fish_ho


def clearly_fisheye(setup: Setup, model: str, fish_fit, rms: np.ndarray):
    """True where every camera's held-out RMS in ``fish_fit`` (:func:`fisheye_fit`) is below
    :data:`EARLY_RATIO` times ``rms``, its held-out RMS under the pinhole fit of ``model`` (the
    choice's, :func:`wandcal.calib.bundle_auto.camera_rms`), and by :data:`FAMILY_FLOOR_PX`."""
    rms_p, rms_f = rms, camera_rms(fish_fit[1])
    clear = _better(rms_f, rms_p, 1.0 - EARLY_RATIO)
    log.info("auto lens family after %s (held-out RMS fisheye / pinhole): %s", model,
             ", ".join(f"{n} {f:.3f}" for n, f in zip(setup.names, rms_f / rms_p)))
    return bool(clear.all())


def choose_family(setup: Setup, state: BundleState, keep: np.ndarray, sigma_px: float, model: str, rms: np.ndarray,
                  fish_fit=None, gain=None):
    """Each camera's lens family under the model ``model`` chosen by ``"auto"`` (module docstring).

    ``state`` is the choice's (its training fit). Returns ``(state, model, scores)``: the state to
    run the rounds from (unchanged when every camera stays a pinhole; else the fisheye fit's,
    the pinhole cameras' intrinsics from the pinhole fit, and every sample of ``keep`` posed
    under those cameras, the training fits having seen a subset) and its model (``"full"`` once a camera
    is a fisheye: the rounds free each camera's every term), and ``scores`` ``{camera:
    {"pinhole_px", "fisheye_px", "mixed_px", "model"}}`` (held-out RMS per camera in the all-pinhole,
    all-fisheye and, where fitted, mixed fits), empty when not tried. ``fish_fit``: the all-fisheye
    fit already made (:func:`fisheye_fit`, from another pinhole model's fit), else it is made here;
    ``rms``: the choice's held-out RMS per camera of ``state``. ``gain``: :func:`radial_gain` per camera of ``f+pp+k2``'s training fit; where
    no camera's reaches :data:`RADIAL_HINT` (and none is a known fisheye) and no all-fisheye fit
    is given, every camera stays a pinhole unfitted (``scores``: ``{"pinhole_px",
    "radial_gain", "model"}``).
    """
    cfg = setup.config
    if model not in FAMILY_MODELS or setup.wand.is_led:
        return state, model, {}
    train, test = holdout_split(cfg, keep)
    loose = max(cfg.ftol, CHOICE_FTOL)
    # the pinhole side is the choice's own training fit (``state``, ``sigma_px``) and its held-out re-fit
    rms_p = rms
    if fish_fit is None and no_radial_pattern(gain) and not state.fisheye_mask.any():
        log.info("auto lens family: no camera's radial gain reaches %.3g (%s): every camera a pinhole", RADIAL_HINT,
                 ", ".join(f"{n} {g:.4f}" for n, g in zip(setup.names, gain)))
        return state, model, {name: {"pinhole_px": float(rms_p[k]), "radial_gain": float(gain[k]), "model": "pinhole"}
                              for k, name in enumerate(setup.names)}
    fish, fish_ho = fisheye_fit(setup, state, keep, sigma_px) if fish_fit is None else fish_fit
    rms_f = camera_rms(fish_ho)
    chosen = _better(rms_f, rms_p, CLEAR_MARGIN)
    chosen |= state.fisheye_mask  # a known fisheye lens stays one
    base, base_rms = state, rms_p
    if chosen.any() and not chosen.all():  # the rest against a fit whose fisheye lenses are fisheye
        mixed = solve(setup, _mixed(fish.state, state, chosen), "full", train, fish.sigma_px, ftol=loose)
        mixed_ho = solve(setup, mixed.state, "full", test, mixed.sigma_px, fix_cameras=True, ftol=loose)
        base, base_rms = mixed.state, camera_rms(mixed_ho)
        chosen |= _better(rms_f, base_rms, cfg.auto_margin)
    scores = {name: {"pinhole_px": float(rms_p[k]), "fisheye_px": float(rms_f[k]),
                     **({"mixed_px": float(base_rms[k])} if base is not state else {}),
                     "model": "fisheye" if chosen[k] else "pinhole"} for k, name in enumerate(setup.names)}
    log.info("auto lens family (held-out RMS pinhole / fisheye / mixed px): %s",
             ", ".join(f"{n} {s['pinhole_px']:.4f} / {s['fisheye_px']:.4f} / {s.get('mixed_px', float('nan')):.4f} -> "
                       f"{s['model']}" for n, s in scores.items()))
    if not (chosen & ~state.fisheye_mask).any():
        return state, model, scores
    # every sample's pose under the chosen lenses, cameras fixed: the training fits saw a subset
    # (CHOICE_TRAIN_PER_CAMERA) and the rest still have their poses from the pinhole start
    out = solve(setup, _mixed(fish.state, base, chosen), "full", keep, fish.sigma_px, fix_cameras=True, ftol=loose)
    return out.state, "full", scores


def _mixed(fish: BundleState, pin: BundleState, chosen: np.ndarray) -> BundleState:
    """``fish`` (an all-fisheye fit's state) with the cameras not ``chosen`` taken from ``pin``
    (their pinhole intrinsics)."""
    intr = fish.intrinsics.copy()
    intr[~chosen] = pin.intrinsics[~chosen]
    return replace(fish, intrinsics=intr, fisheye=chosen.copy())
