"""The small committed sample session used by ``wandcal demo`` and the tests.

Three cameras on an aimed ring (every pair degenerate for Hartley's focal formula, as in a studio),
150 wand samples, 0.3 px noise. Until the renderer and detectors exist the sample is a work
folder of observations (``cameras.json``, ``observations.csv``) with ``ground_truth/rig.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sample_renders.observations import generate_observations
from sample_renders.scenes import ring_aimed

SAMPLE_DIR = Path(__file__).with_name("sample")
SAMPLE_SEED = 2026
SAMPLE_SIGMA_PX = 0.3
SAMPLE_N_POSES = 150


def sample_scene():
    """The sample's rig: 3 cameras, 1.5 m from the aim point, 0.75 m up, 1024x768, f = 800 px."""
    return ring_aimed(n_cams=3, radius_mm=1500.0, height_mm=750.0, seed=SAMPLE_SEED)


def write_sample_session(folder) -> Path:
    """(Re)write the sample session into ``folder``; deterministic for the module's seed."""
    from pipeline.atomic import write_json_atomic
    from pipeline.io import rig_to_dict, write_observations_csv

    folder = Path(folder)
    scene = sample_scene()
    sess = generate_observations(scene, SAMPLE_N_POSES, SAMPLE_SIGMA_PX, np.random.default_rng(SAMPLE_SEED))
    (folder / "ground_truth").mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "cameras.json", {c.name: {"width": c.width, "height": c.height}
                                                for c in scene.rig.cameras})
    write_observations_csv(folder / "observations.csv", sess.obs)
    write_observations_csv(folder / "ground_truth" / "observations.csv", sess.obs_exact)
    write_json_atomic(folder / "ground_truth" / "rig.json", rig_to_dict(scene.rig, scene.wand))
    return folder
