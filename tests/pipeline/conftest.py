"""Synthetic rigs and wand sessions for the pipeline tests, seeded with ``np.random.default_rng``."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from wandcal.calib.camera import Camera, CameraSpec, Intrinsics, Pose, Rig, Wand
from wandcal.calib.observations import WandObservations
from wandcal.calib.projection import in_image, project
from wandcal.formats.json_io import write_observations_csv

WAND = Wand(70.0, 140.0)
WIDTH, HEIGHT = 1024, 768


def look_at(center_mm, target_mm) -> Pose:
    """World-to-camera pose of a camera at ``center_mm`` looking at ``target_mm`` (world z is up)."""
    center = np.asarray(center_mm, float)
    z = np.asarray(target_mm, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, -1.0]), z)  # camera y points roughly down the world z axis
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return Pose(R, -R @ center)


def make_rig(rng, n_cams: int = 3, distance_mm: float = 3000.0, distortion: bool = False,
             paper_model: bool = False) -> Rig:
    """``n_cams`` cameras on an arc 90 deg wide around the origin, world frame ``"origin"``.

    Principal points are up to 10 px off centre and fx/fy differ by up to 1 %, unless
    ``paper_model`` (square pixels, principal point at the image centre: the paper's assumption).
    """
    cams = []
    for k, angle in enumerate(np.linspace(0.0, np.pi / 2, n_cams) + rng.uniform(-0.1, 0.1, n_cams)):
        center = distance_mm * np.array([np.cos(angle), np.sin(angle), rng.uniform(0.2, 0.5)])
        f = rng.uniform(900.0, 1300.0)
        dist = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05), 1e-4, -1e-4, 0.0]) if distortion \
            else np.zeros(5)
        aspect, du, dv = rng.uniform(0.99, 1.01), rng.uniform(-10, 10), rng.uniform(-10, 10)
        if paper_model:
            aspect, du, dv = 1.0, 0.0, 0.0
        intr = Intrinsics(f, f * aspect, (WIDTH - 1) / 2 + du, (HEIGHT - 1) / 2 + dv, dist)
        cams.append(Camera(f"cam{k}", WIDTH, HEIGHT, intr, look_at(center, rng.uniform(-50, 50, 3))))
    return Rig(tuple(cams), "origin")


def wand_points(rng, n_samples: int, wand: Wand = WAND, half_extent_mm: float = 500.0) -> np.ndarray:
    """(n_samples, 3, 3) marker positions A, B, C of randomly placed and oriented wands (mm)."""
    centers = rng.uniform(-half_extent_mm, half_extent_mm, (n_samples, 3))
    dirs = rng.normal(size=(n_samples, 3))
    return np.stack([wand.markers(c, d) for c, d in zip(centers, dirs)])


def observe(rig: Rig, points: np.ndarray, frames, rng=None, noise_px: float = 0.0) -> WandObservations:
    """Project (n, 3, 3) points into every camera; NaN where a marker is outside the image or behind."""
    uv = []
    for cam in rig.cameras:
        p, depth = project(points, cam)
        if noise_px:
            p = p + rng.normal(scale=noise_px, size=p.shape)
        ok = in_image(p, cam.width, cam.height) & (depth > 0)
        uv.append(np.where(ok[..., None], p, np.nan))
    return WandObservations(tuple(rig.names), np.asarray(frames), np.stack(uv))


@dataclass(frozen=True, eq=False)
class Scene:
    rig: Rig
    wand: Wand
    points: np.ndarray
    obs: WandObservations

    @property
    def specs(self) -> list[CameraSpec]:
        return [c.spec for c in self.rig.cameras]


def make_scene(seed: int = 0, n_cams: int = 3, n_samples: int = 60, noise_px: float = 0.0,
               distortion: bool = False, paper_model: bool = False) -> Scene:
    """A rig and a wand session; frame numbers are increasing with gaps (not 0..n-1)."""
    rng = np.random.default_rng(seed)
    rig = make_rig(rng, n_cams, distortion=distortion, paper_model=paper_model)
    points = wand_points(rng, n_samples)
    frames = np.sort(rng.choice(10 * n_samples, n_samples, replace=False)) + 3
    return Scene(rig, WAND, points, observe(rig, points, frames, rng, noise_px))


def write_session(folder, scene: Scene) -> None:
    """Write ``cameras.json`` and ``observations.csv`` of ``scene`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    cameras = {c.name: {"width": c.width, "height": c.height} for c in scene.rig.cameras}
    (folder / "cameras.json").write_text(json.dumps(cameras, indent=2))
    write_observations_csv(folder / "observations.csv", scene.obs)


def copy_sample_frames(folder, n_frames: int, timestamps: bool = False) -> None:
    """Copy the committed frames sample's first ``n_frames`` frames of each camera into
    ``folder/<camera>/`` (``timestamps``: with their rows of its ``timestamps.csv``)."""
    import shutil

    from wandcal.renders.sample_session import FRAMES_DIR

    for cam in ("cam0", "cam1", "cam2"):
        (folder / cam).mkdir(parents=True)
        for png in sorted((FRAMES_DIR / cam).glob("*.png")):
            if int(png.stem) < n_frames:
                shutil.copy2(png, folder / cam / png.name)
        if timestamps:
            lines = (FRAMES_DIR / cam / "timestamps.csv").read_text().splitlines()
            kept = [lines[0]] + [row for row in lines[1:] if int(row.split(",")[0]) < n_frames]
            (folder / cam / "timestamps.csv").write_text("\n".join(kept) + "\n")


@pytest.fixture
def scene() -> Scene:
    """Three noise-free cameras, 60 wand samples, seed 0."""
    return make_scene()


@pytest.fixture
def session(tmp_path, scene):
    """``(work_folder, scene)`` with ``cameras.json`` and ``observations.csv`` written."""
    folder = tmp_path / "work"
    write_session(folder, scene)
    return folder, scene


@pytest.fixture
def scene_factory():
    """:func:`make_scene`, for tests that need another seed, size, noise or distortion."""
    return make_scene


@pytest.fixture
def session_writer():
    """:func:`write_session`, for tests that write a session of their own."""
    return write_session
