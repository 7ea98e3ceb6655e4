"""Procedural scenes and synthetic wand sessions with ground truth.

:mod:`sample_renders.scenes` defines the paper's two simulated rigs (Fu, Quan, Cai, sec. 4.1 and
4.2) and an aimed ring; :mod:`sample_renders.observations` waves a virtual wand through a scene's
sampling box and returns noisy and exact 2-D observations. No images yet, no file I/O.
"""

from sample_renders.observations import SyntheticSession, generate_observations
from sample_renders.scenes import Scene, ring_aimed, scene_by_name, six_paper, stereo_paper

__all__ = [
    "Scene",
    "SyntheticSession",
    "generate_observations",
    "ring_aimed",
    "scene_by_name",
    "six_paper",
    "stereo_paper",
]
