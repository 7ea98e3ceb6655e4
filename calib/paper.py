"""The method of Fu, Quan and Cai: pairwise calibration chained over the view graph.

(Interface fixed; implementation in progress.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from calib.camera import CameraSpec, Pose, Rig, Wand
from calib.observations import WandObservations


@dataclass(frozen=True)
class PaperConfig:
    """Settings of the paper's method.

    rho1, rho2 : weights of cost (6) (the paper: 1500 and 1).
    min_shared : a pair needs at least this many shared wand samples to be an edge.
    robust : RANSAC in front of the 8-point algorithm.
    fov_range_deg : horizontal fields of view searched when Hartley's focal is degenerate.
    """

    rho1: float = 1500.0
    rho2: float = 1.0
    min_shared: int = 8
    robust: bool = True
    fov_range_deg: tuple = (30.0, 120.0)
    seed: int = 0


@dataclass(frozen=True, eq=False)
class PairCalibration:
    """One edge of the view graph: ``X_j = R X_i + t`` (``j_from_i``), focal lengths in px."""

    cam_i: str
    cam_j: str
    n_shared: int
    f_i: float
    f_j: float
    j_from_i: Pose
    focal_source: str  # "hartley" or "fov-search"
    cost: float


@dataclass(frozen=True, eq=False)
class ViewGraphSummary:
    """Edges ``(a, b, n_shared)``, the chosen path of every camera to the reference, cameras left out."""

    edges: tuple
    paths: dict
    left_out: tuple


@dataclass(frozen=True, eq=False)
class PaperCalibration:
    rig: Rig
    reference: str
    pairs: tuple
    graph: ViewGraphSummary


def calibrate_paper(obs: WandObservations, specs, wand: Wand, reference: str | None = None,
                    config: PaperConfig = PaperConfig()) -> PaperCalibration:
    """Calibrate a rig from ordered wand observations by the paper's method."""
    raise NotImplementedError
