"""Known camera intrinsics as a Gaussian prior in the bundle adjustment.

A camera profile (a lab calibration of each camera's focal length, principal point and lens
distortion) gives values the wand data can refine but need not rediscover. :class:`IntrinsicsPrior`
holds one value and one standard deviation per intrinsic slot of every camera, in the bundle
state's order :data:`wandcal.calib.bundle_problem.INTRINSIC_NAMES` (``f, cx, cy, k1, k2, p1, p2,
k3``; ``f`` the mean focal ``(fx + fy) / 2`` in px, as the state stores it, the aspect ``fx / f``,
``fy / f`` kept from the initial rig). :func:`wandcal.calib.bundle.bundle_adjust` adds one row
``(x_slot - value) sigma_px / sigma`` per free slot with a finite ``sigma`` (``sigma_px`` the
current pixel-noise estimate): a Gaussian prior of ``sigma`` in the slot's units, weighed against
pixel residuals of noise ``sigma_px``. ``inf`` is no prior on that slot.

Default sigmas (:func:`default_prior_sigmas`) and why: a profile from a checkerboard calibration
is usually good to well under 1 % in focal and a few px in principal point, but refocusing, a
changed aperture or a lens moved on its mount shift the focal by up to ~1 % and the principal
point by several px between sessions, and a profile made at another resolution or from a fit
with few views can be worse. The defaults are therefore loose: focal 2 % of ``f``, principal
point 1 % of the image width (25 px on a 2560 px sensor), ``k1``, ``k2``, ``k3`` 0.05, ``p1``,
``p2`` 0.002 (tangential terms of a centred lens are ~1e-3 or below). A wand session of a few
hundred samples fixes the focal to ~0.1 % and the principal point to ~1-2 px, well inside
these, so the data win where they are strong; with a few dozen samples the prior holds the
parameters the data leave loose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from wandcal.calib.camera import SLOT_NAMES
from wandcal.calib.checks import check_array, check_positive, describe

__all__ = ["DEFAULT_SIGMA_RULES", "IntrinsicsPrior", "PRIOR_SLOTS", "default_prior_sigmas"]

PRIOR_SLOTS = SLOT_NAMES["pinhole"]  # = bundle_problem.INTRINSIC_NAMES; a fisheye camera's: SLOT_NAMES["fisheye"]
ALL_SLOT_NAMES = tuple(dict.fromkeys(SLOT_NAMES["pinhole"] + SLOT_NAMES["fisheye"]))
# focal as a fraction of f, principal point as a fraction of the width, distortion absolute
DEFAULT_SIGMA_RULES = dict(f_frac=0.02, pp_frac_of_width=0.01, k_radial=0.05, p_tangential=0.002)


def default_prior_sigmas(f_px: float, width: int, height: int, model: str = "pinhole") -> np.ndarray:
    """The default prior sigmas (8,) of one camera, in its model's slot order
    (:data:`wandcal.calib.camera.SLOT_NAMES`; see module doc). A fisheye camera's ``k1 .. k4`` are
    radial terms (``k_radial`` each); its unused eighth slot has no prior (inf).

    ``height`` is taken for symmetry with the image size and not used: the principal point's
    sigma is a fraction of the width on both axes.
    """
    f = check_positive(f_px, "f_px")
    w = check_positive(width, "width")
    check_positive(height, "height")
    r = DEFAULT_SIGMA_RULES
    pp = r["pp_frac_of_width"] * w
    k, p = r["k_radial"], r["p_tangential"]
    if model == "fisheye":
        return np.array([r["f_frac"] * f, pp, pp, k, k, k, k, np.inf])
    return np.array([r["f_frac"] * f, pp, pp, k, k, p, p, k])


@dataclass(frozen=True, eq=False)
class IntrinsicsPrior:
    """Known intrinsics (values and standard deviations) of every camera of the initial rig.

    values : (n_cams, 8) float, ``f, cx, cy, k1, k2, p1, p2, k3`` (px, px, px, dimensionless;
        ``f`` the mean focal); finite.
    sigmas : (n_cams, 8) float, each ``> 0``, ``inf`` where the slot has no prior. A camera's
        ``cx`` and ``cy`` sigmas are both finite or both ``inf``: a finite pair replaces the
        bundle adjustment's image-centre principal-point prior for that camera.
    camera_names : optional tuple of the cameras' names in row order (the initial rig's order);
        when given, :func:`wandcal.calib.bundle.bundle_adjust` checks it against the rig.
    models : optional tuple of the cameras' lens models (``"pinhole"`` or ``"fisheye"``): the
        meaning of each row's slots (:data:`wandcal.calib.camera.SLOT_NAMES`); None: pinholes.
    """

    values: np.ndarray
    sigmas: np.ndarray
    camera_names: tuple | None = None
    models: tuple | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        values = check_array(self.values, (-1, len(PRIOR_SLOTS)), "intrinsics prior values")
        sigmas = check_array(self.sigmas, (values.shape[0], len(PRIOR_SLOTS)), "intrinsics prior sigmas",
                             finite=False)
        if values.shape[0] == 0:
            raise ValueError("intrinsics prior values must have a row per camera, got shape (0, 8)")
        if np.any(np.isnan(sigmas)) or np.any(sigmas <= 0):
            bad = np.argwhere(np.isnan(sigmas) | (sigmas <= 0))[0]
            raise ValueError(f"intrinsics prior sigmas must be > 0 (inf = no prior), got "
                             f"{sigmas[bad[0], bad[1]]!r} for {self._where(bad[0])} {PRIOR_SLOTS[bad[1]]}")
        if np.any(values[:, 0] <= 0):
            k = int(np.flatnonzero(values[:, 0] <= 0)[0])
            raise ValueError(f"intrinsics prior values must have a positive focal f, got {values[k, 0]!r} "
                             f"for {self._where(k)}")
        mixed = np.isfinite(sigmas[:, 1]) != np.isfinite(sigmas[:, 2])
        if mixed.any():
            k = int(np.flatnonzero(mixed)[0])
            raise ValueError(f"intrinsics prior sigmas of cx and cy must be both finite or both inf, got "
                             f"{sigmas[k, 1]!r}, {sigmas[k, 2]!r} for {self._where(k)}")
        if self.camera_names is not None:
            names = self.camera_names
            if isinstance(names, str) or not all(isinstance(n, str) for n in names) or len(names) != values.shape[0]:
                raise ValueError(f"intrinsics prior camera_names must be {values.shape[0]} camera names, got "
                                 f"{describe(names)}")
            set_(self, "camera_names", tuple(names))
        if self.models is not None:
            models = tuple(self.models)
            if len(models) != values.shape[0] or any(m not in SLOT_NAMES for m in models):
                raise ValueError(f"intrinsics prior models must be {values.shape[0]} of "
                                 f"{', '.join(SLOT_NAMES)}, got {describe(self.models)}")
            set_(self, "models", models)
        values, sigmas = values.copy(), sigmas.copy()
        values.flags.writeable = False
        sigmas.flags.writeable = False
        set_(self, "values", values)
        set_(self, "sigmas", sigmas)

    def _where(self, k: int) -> str:
        names = self.camera_names
        if names is not None and not isinstance(names, str) and len(names) > k:
            return f"camera {names[k]}"
        return f"camera row {k}"

    @property
    def n_cams(self) -> int:
        return int(self.values.shape[0])

    @property
    def has_pp(self) -> np.ndarray:
        """(n_cams,) bool: the camera's principal point has a prior (cx and cy sigmas finite)."""
        return np.isfinite(self.sigmas[:, 1])

    @classmethod
    def from_cameras(cls, cameras, sigmas: Mapping[str, float] | None = None,
                     sigmas_by_camera: Mapping[str, Mapping[str, float]] | None = None) -> "IntrinsicsPrior":
        """The prior at each camera's own intrinsics, with the default sigmas unless overridden.

        Parameters
        ----------
        cameras : sequence of :class:`wandcal.calib.camera.Camera`
            The initial rig's cameras, in its order (e.g. ``rig.cameras``); their intrinsics are
            the values (``f`` their mean focal).
        sigmas : mapping slot name -> sigma, optional
            Overrides for every camera (``float("inf")``: no prior on that slot), slot names
            from :data:`PRIOR_SLOTS`; ``"pp"`` sets ``cx`` and ``cy`` together.
        sigmas_by_camera : mapping camera name -> (mapping slot name -> sigma), optional
            Per-camera overrides, applied after ``sigmas``.
        """
        cams = tuple(cameras)
        names = tuple(c.name for c in cams)
        values = np.stack([c.intrinsics.slots for c in cams])
        sig = np.stack([default_prior_sigmas(c.intrinsics.f_px, c.width, c.height, c.intrinsics.model) for c in cams])
        models = tuple(c.intrinsics.model for c in cams)
        sigmas_by_camera = dict(sigmas_by_camera or {})
        unknown = [n for n in sigmas_by_camera if n not in names]
        if unknown:
            raise ValueError(f"intrinsics prior sigmas_by_camera names camera(s) {', '.join(map(str, unknown))} "
                             f"not among the cameras ({', '.join(names)})")
        for k, name in enumerate(names):
            for over in (sigmas or {}, sigmas_by_camera.get(name, {})):
                for slot, value in dict(over).items():
                    targets = ("cx", "cy") if slot == "pp" else (slot,)
                    for t in targets:
                        if t not in ALL_SLOT_NAMES:
                            raise ValueError(f"intrinsics prior sigma slot must be one of "
                                             f"{', '.join(ALL_SLOT_NAMES)}, pp, got {describe(slot)}")
                        own = SLOT_NAMES[models[k]]
                        if t not in own:  # a term of the other lens model (p1 of a fisheye camera)
                            continue
                        if not (isinstance(value, (int, float, np.integer, np.floating))
                                and not isinstance(value, bool) and value > 0):
                            raise ValueError(f"intrinsics prior sigma of {t} must be a number > 0 (inf = no "
                                             f"prior), got {describe(value)} for camera {name}")
                        sig[k, own.index(t)] = float(value)
        return cls(values, sig, names, models)

    def summary(self, free_slots: np.ndarray | None = None) -> dict:
        """``{camera: {slot: {"value", "sigma", "free"}}}`` over the slots with a finite sigma.

        ``free_slots`` (n_cams, 8) bool: whether the fit freed each slot (a prior on a slot the
        model holds has no effect); ``free`` is omitted without it. Cameras without any prior are
        left out.
        """
        names = self.camera_names or tuple(f"row{k}" for k in range(self.n_cams))
        out = {}
        for k, name in enumerate(names):
            entry = {}
            for i, slot in enumerate(SLOT_NAMES[self.models[k]] if self.models else PRIOR_SLOTS):
                if np.isfinite(self.sigmas[k, i]):
                    entry[slot] = dict(value=float(self.values[k, i]), sigma=float(self.sigmas[k, i]))
                    if free_slots is not None:
                        entry[slot]["free"] = bool(free_slots[k, i])
            if entry:
                out[name] = entry
        return out
