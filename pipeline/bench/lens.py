"""``wandcal bench lens``: the ``"auto"`` camera model on wide rigs, beside the true lens family.

Issue 16's test of the model choice: rigs of wide lenses observed at sigma = 0.5 px (a real
detector on real footage), calibrated with ``--intrinsics auto`` and with the true family alone
(``full`` for radial-tangential lenses, ``fisheye`` for fisheye ones), from one start, side by
side: the worst camera's focal %, rotation and position error against the truth, the bundle
adjustment's time, the model (and per-camera lens family) ``auto`` chose, and the ratios. The
rigs:

- ``wide-fisheye``: the ``wide`` render preset's rig (8 OpenCV fisheye lenses, 140-170 deg).
- ``wide-radial``: the same eight cameras with radial-tangential lenses of 99-116 deg horizontal
  field, ``k1`` -0.22 ... -0.29, ``k2`` 0.06-0.09 (the radius increasing to the image edge), no
  ``k3``, tangential terms up to 1e-3 (the rig issue 16 measured from outside).

Samples are drawn uniformly in the preset's volume (:func:`wandcal.renders.observations.generate_observations`,
seeded per seed). The start is the paper's method on the central views (as ``--intrinsics
fisheye`` starts, :func:`wandcal.calib.lens_models.central_views`), the same for both fits.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from wandcal.bench.tables import machine_description
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.camera import Camera, Intrinsics, Rig
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.lens_models import central_views
from wandcal.calib.paper import PaperConfig, calibrate_paper
from wandcal.renders.observations import generate_observations
from wandcal.renders.preset_wide import wide
from wandcal.renders.scenes import Scene

__all__ = ["run_bench_lens", "wide_radial_scene"]

NOISE_PX = 0.5
RADIAL_HFOV_DEG = (99.0, 116.0)
RADIAL_SEED = 1616


def wide_radial_scene() -> Scene:
    """The ``wide`` preset's eight cameras with radial-tangential lenses (module docstring)."""
    base = wide().scene
    rng = np.random.default_rng(RADIAL_SEED)
    n = len(base.rig.cameras)
    hfov = rng.permutation(np.linspace(*RADIAL_HFOV_DEG, n))
    cams = []
    for k, c in enumerate(base.rig.cameras):
        # k2 >= 0.06 keeps r_d(r) increasing to the edge (1 + 3 k1 r^2 + 5 k2 r^4 > 0.3 for k1 >= -0.29)
        dist = [rng.uniform(-0.29, -0.22), rng.uniform(0.06, 0.09), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3),
                0.0]
        # the distorted side edge at hfov / 2: f r_d(tan(hfov / 2)) = half the width
        r = np.tan(np.radians(0.5 * hfov[k]))
        r_d = r * (1.0 + dist[0] * r**2 + dist[1] * r**4 + dist[4] * r**6)
        f = 0.5 * c.width / r_d
        i = c.intrinsics
        cams.append(Camera(c.name, c.width, c.height, Intrinsics(f, f, i.cx, i.cy, dist), c.pose))
    return dataclasses.replace(base, name="wide-radial", rig=Rig(tuple(cams), base.rig.world_frame))


def _worst(rig, truth) -> tuple:
    e = compare_rigs(rig_in_camera_frame(rig, "cam0"), truth)
    return max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)


def _families(res) -> str:
    models = [c.intrinsics.model for c in res.rig.cameras]
    n_fish = sum(m == "fisheye" for m in models)
    return f"{res.model} ({n_fish}/{len(models)} fisheye)"


def run_bench_lens(seeds: int | None = None, quick: bool = False) -> dict:
    """Both rigs x ``seeds`` seeds (default 3; ``quick``: 1 seed, 600 samples instead of 1500)."""
    n_seeds = 1 if quick else (seeds or 3)
    n_samples = 600 if quick else 1500
    rows = []
    for scene, true_model in ((wide().scene, "fisheye"), (wide_radial_scene(), "full")):
        truth = rig_in_camera_frame(scene.rig, "cam0")
        specs = [c.spec for c in scene.rig.cameras]
        for seed in range(n_seeds):
            obs = generate_observations(scene, n_samples, NOISE_PX, np.random.default_rng(seed)).obs
            start = calibrate_paper(central_views(obs, specs), specs, scene.wand, reference="cam0",
                                    config=PaperConfig(max_pair_samples=600)).rig
            out = {}
            for model in (true_model, "auto"):
                t0, c0 = time.perf_counter(), time.process_time()
                res = bundle_adjust(obs, start, scene.wand, BundleConfig(intrinsics=model))
                out[model] = (time.perf_counter() - t0, time.process_time() - c0, _worst(res.rig, truth),
                              _families(res), res.timings_s["model_choice"])
            (t_true, c_true, e_true, _, _), (t_auto, c_auto, e_auto, chosen, t_choice) = out[true_model], out["auto"]
            rows.append([scene.name, seed, true_model, *e_true, t_true, chosen, *e_auto, t_auto, t_choice,
                         max(a / b for a, b in zip(e_auto, e_true)), t_auto / t_true, c_auto / c_true])
    table = {"title": f"auto vs the true lens family ({n_samples} samples, sigma {NOISE_PX} px, worst camera)",
             "columns": ["rig", "seed", "true", "focal %", "rot deg", "pos mm", "s", "auto chose", "focal %",
                         "rot deg", "pos mm", "s", "choice s", "worst ratio", "time ratio", "cpu ratio"],
             "rows": rows,
             "notes": ["worst ratio: the largest of auto's focal, rotation and position errors over the true "
                       "family's (issue 16: <= 1.25 on every seed); choice s: auto's model choice (wall, within "
                       "its s); time ratio: the bundle adjustments' wall "
                       "times (<= 1.5), cpu ratio: their process CPU times (the same on a quiet machine; "
                       "steadier on a shared one)",
                       "one start (the paper's, central views) for both; truth in cam0's frame"]}
    return {"title": "wandcal bench lens", "machine": machine_description(), "tables": [table]}
