"""Bundle-adjustment tables of ``wandcal bench paper``: distorted ring, corruption, honesty.

(d) Distorted ring of cameras aimed at one point (focal lengths 700-1500 px, principal points
    up to 20 px off centre, k1 = +-0.1), sigma = 0.5 px, 400 poses: the model ``--intrinsics
    auto`` chose, the worst camera's errors of the default run (started from
    :func:`wandcal.calib.paper.calibrate_paper`, as ``wandcal calibrate`` does), of the oracle (the same
    bundle adjustment started from the ground truth: the data's floor, bench only) and of the
    ``f``-only model, per seed. The oracle uses the model ``auto`` chose: ``auto`` itself, from the
    truth, keeps ``f`` (the intrinsics it holds are then the true ones).
(e) Six-camera rig, 10 % of the samples corrupted in one camera (A/C swapped, or one marker
    moved 20-100 px): errors with and without the corruption, and how well the listed
    rejections match the corrupted views.
(f) Uncertainty honesty: across seeds, the share of free parameters whose true error lies
    within 2 sigma of the reported standard deviation, and the RMS of error / sigma.

The scene and corruption helpers here are shared with ``tests/calib/test_bundle.py``.
Errors are against the ground truth in camera 0's frame (:func:`wandcal.calib.evaluate.compare_rigs`):
focal ``100 |f / f_true - 1|`` (%), rotation angle (deg), camera-centre distance (mm).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from wandcal.calib.bundle import BundleConfig, BundleResult, bundle_adjust
from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.observations import WandObservations
from wandcal.calib.paper import calibrate_paper
from wandcal.calib.rotations import matrix_from_rotvec, rotvec_from_matrix
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import Scene, ring_aimed, six_paper, stereo_paper

log = logging.getLogger(__name__)

# The distorted ring: six cameras 1.5 m out and 0.75 m up, aimed at the origin, principal
# points up to 20 px off centre, k1 = +-0.1. The wand box is a 1 m cube (ring_aimed's default
# box is the cube every camera sees whole, 0.46 m here: its markers stay within r < 0.25 of the
# axis, where k1 = 0.1 moves a point by < 1 px and distortion cannot be told from focal
# length; the larger cube reaches the image corners).
RING_PP_PX = np.array([[12, -18], [-20, 7], [5, 20], [-9, -14], [17, 3], [-3, 11]], float)
RING_K1 = np.array([0.1, -0.1, 0.1, -0.1, 0.1, -0.1])
MARKER_NAMES = ("A", "B", "C")


def distorted_ring(focal_range_px: tuple = (700.0, 1500.0)) -> Scene:
    """The distorted six-camera ring, focal lengths evenly spread over ``focal_range_px``."""
    n = len(RING_K1)
    base = ring_aimed(n, 1500.0, 750.0, focal_px=np.linspace(*focal_range_px, n), pp_offset_px=RING_PP_PX,
                      dist=np.column_stack([RING_K1, np.zeros((n, 4))]), seed=3)
    return Scene("ring6-distorted", base.rig, base.wand, np.full(3, -500.0), np.full(3, 500.0))


FISHEYE_RING_DIST = [[0.04, -0.012, 0.003, -0.0004], [0.02, 0.01, -0.004, 0.0006], [0.06, -0.03, 0.01, -0.002],
                     [-0.01, 0.004, 0.0, 0.0]]
"""OpenCV fisheye terms (k1, k2, k3, k4) of :func:`fisheye_ring`'s four lenses."""


def fisheye_ring(which=(0, 1, 2, 3), focal_px=(420.0, 440.0, 400.0, 430.0)) -> Scene:
    """Four aimed cameras (1024 x 768, 1.5 m, 0.75 m up), those in ``which`` OpenCV fisheye lenses
    (:data:`FISHEYE_RING_DIST`; f 400-440 px: a 102-104 deg horizontal field at the image edge),
    the others pinholes with every distortion term (k1 0.08, k2 -0.03, p1, p2, k3 0.005)."""
    base = ring_aimed(4, 1500.0, 750.0, focal_px=list(focal_px), pp_offset_px=[6.0, -4.0],
                      dist=[0.08, -0.03, 0.001, -0.002, 0.005])
    cams = []
    for k, c in enumerate(base.rig.cameras):
        i = c.intrinsics
        if k in which:
            i = Intrinsics(i.fx, i.fy, i.cx, i.cy, FISHEYE_RING_DIST[k], "fisheye")
        cams.append(Camera(c.name, c.width, c.height, i, c.pose))
    return replace(base, name="ring4-fisheye", rig=Rig(tuple(cams), base.rig.world_frame))


def distorted_ring3() -> Scene:
    """Three aimed cameras, focal 750-950 px, pp 10-15 px off, k1 = 0.1, -0.1, 0.05, k2 up to 0.05."""
    base = ring_aimed(3, 1500.0, 750.0, focal_px=[750.0, 850.0, 950.0],
                      pp_offset_px=[[10.0, -5.0], [-15.0, 8.0], [5.0, 12.0]],
                      dist=[[0.1, -0.05, 0, 0, 0], [-0.1, 0.02, 0, 0, 0], [0.05, 0, 0, 0, 0]])
    return Scene("ring3", base.rig, base.wand, np.full(3, -400.0), np.full(3, 400.0))


def perturbed_rig(rig: Rig, rng: np.random.Generator, focal_sd: float = 0.03, rot_sd_deg: float = 1.0,
                  pos_sd_mm: float = 20.0) -> Rig:
    """A start: focal x (1 + N(0, focal_sd)), pp at the image centre, no distortion, rotations and
    centres of every camera but the first (the world) perturbed."""
    cams = []
    for i, c in enumerate(rig.cameras):
        intr = Intrinsics.from_focal(c.intrinsics.f_px * (1.0 + rng.normal(0.0, focal_sd)), c.width, c.height)
        pose = c.pose
        if i:
            R = matrix_from_rotvec(rng.normal(0.0, np.radians(rot_sd_deg), 3)) @ c.pose.R
            pose = Pose(R, -R @ (c.pose.center + rng.normal(0.0, pos_sd_mm, 3)))
        cams.append(Camera(c.name, c.width, c.height, intr, pose))
    return Rig(tuple(cams), rig.world_frame)


def worst_errors(rig: Rig, truth: Rig) -> np.ndarray:
    """Worst camera's (focal %, rotation deg, position mm)."""
    e = compare_rigs(rig, truth)
    return np.array([max(x.focal_pct for x in e), max(x.rotation_deg for x in e), max(x.position_mm for x in e)])


def rms_errors(rig: Rig, truth: Rig, reference: str = "cam0") -> np.ndarray:
    """RMS over the non-reference cameras of (focal %, rotation deg, position mm)."""
    e = [x for x in compare_rigs(rig, truth) if x.name != reference]
    return np.sqrt(np.mean([[x.focal_pct**2, x.rotation_deg**2, x.position_mm**2] for x in e], axis=0))


def corrupt_observations(obs: WandObservations, rng: np.random.Generator, fraction: float = 0.1):
    """Corrupt one camera's view in ``fraction`` of the samples.

    Half (at random) get A and C swapped, the others one marker moved 20-100 px in a random
    direction. Returns the corrupted observations, ``{(camera, frame): "swapped" | "marker A" |
    "marker B" | "marker C"}`` and the observations with exactly those views removed (and the
    samples left with fewer than two views).
    """
    uv = np.array(obs.uv)
    ideal = np.array(obs.uv)
    seen = obs.seen()
    bad = {}
    for f in rng.choice(obs.n_samples, int(round(fraction * obs.n_samples)), replace=False):
        k = rng.choice(np.flatnonzero(seen[:, f]))
        if rng.random() < 0.5:
            uv[k, f] = uv[k, f, ::-1]
            kind = "swapped"
        else:
            ang = rng.uniform(0.0, 2.0 * np.pi)
            i = rng.integers(3)
            uv[k, f, i] += rng.uniform(20.0, 100.0) * np.array([np.cos(ang), np.sin(ang)])
            kind = f"marker {MARKER_NAMES[i]}"
        bad[(obs.camera_names[k], int(obs.frames[f]))] = kind
        ideal[k, f] = np.nan
        if np.all(np.isfinite(ideal[:, f]), axis=(1, 2)).sum() < 2:
            ideal[:, f] = np.nan
    return (WandObservations(obs.camera_names, obs.frames, uv), bad,
            WandObservations(obs.camera_names, obs.frames, ideal))


def rejection_scores(rejected, bad: dict) -> dict:
    """How the listed rejections match the corrupted views ``bad`` (from :func:`corrupt_observations`).

    ``recall``: share of corrupted views listed; ``precision``: share of listed views that are
    corrupted; ``cause_precision``: the same over the views listed as the cause (every reason
    but ``"sample"``, the other views of a sample left with fewer than two);
    ``sample_precision``: share of listed frames with a corrupted view; ``right_cause``: share of
    corrupted views listed with the right reason (``"swapped"``, or ``"marker"`` with the
    right marker); ``reasons``: count per reason.
    """
    listed = {(r["camera"], r["frame"]): r for r in rejected}
    cause = {v for v, r in listed.items() if r["reason"] != "sample"}
    bad_frames, listed_frames = {f for _, f in bad}, {f for _, f in listed}

    def said(r):
        return "swapped" if r["reason"] == "swapped" else f"marker {r.get('marker')}" if r["reason"] == "marker" else ""

    reasons = {}
    for r in rejected:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return dict(recall=len(bad.keys() & listed.keys()) / max(len(bad), 1),
                precision=len(bad.keys() & listed.keys()) / max(len(listed), 1),
                cause_precision=len(bad.keys() & cause) / max(len(cause), 1),
                sample_precision=len(bad_frames & listed_frames) / max(len(listed_frames), 1),
                right_cause=sum(1 for v, kind in bad.items() if v in listed and said(listed[v]) == kind)
                / max(len(bad), 1),
                reasons=reasons)


def uncertainty_z(res: BundleResult, truth: Rig) -> list[float]:
    """True error / reported sigma of every free parameter of ``res``.

    f, cx, cy, k1, k2 where free, rotation about each camera axis and centre along each world
    axis for every camera but the reference (``R_true = exp([e]x) R``).
    """
    z = []
    for cam in res.rig.cameras:
        t, u = truth[cam.name], res.uncertainties[cam.name]
        z.append((cam.intrinsics.f_px - t.intrinsics.f_px) / u["f_px"])
        if u["cx_px"] > 0:
            z += [(cam.intrinsics.cx - t.intrinsics.cx) / u["cx_px"],
                  (cam.intrinsics.cy - t.intrinsics.cy) / u["cy_px"]]
        if u["k1"] > 0:
            z += [(cam.intrinsics.dist[0] - t.intrinsics.dist[0]) / u["k1"],
                  (cam.intrinsics.dist[1] - t.intrinsics.dist[1]) / u["k2"]]
        if u["position_mm"] > 0:
            z += list(rotvec_from_matrix(t.pose.R @ cam.pose.R.T) / np.radians(u["rotation_axes_deg"]))
            z += list((t.pose.center - cam.pose.center) / np.array(u["position_axes_mm"]))
    return [float(v) for v in z]


def honesty_z(scene: Scene, model: str, n_seeds: int, n_poses: int = 100, sigma_px: float = 0.5) -> np.ndarray:
    """|error / sigma| over ``n_seeds`` sessions (seeds 0..), each adjusted from the truth with ``model``."""
    truth = rig_in_camera_frame(scene.rig, "cam0")
    z = []
    for seed in range(n_seeds):
        sess = generate_observations(scene, n_poses, sigma_px, np.random.default_rng(seed))
        res = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics=model))
        z += uncertainty_z(res, truth)
    return np.abs(np.array(z))


def ring_table(n_seeds: int) -> dict:
    scene = distorted_ring()
    specs = [c.spec for c in scene.rig.cameras]
    truth = rig_in_camera_frame(scene.rig, "cam0")
    rows = []
    for seed in range(n_seeds):
        sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
        start = calibrate_paper(sess.obs, specs, scene.wand, reference="cam0").rig
        res = bundle_adjust(sess.obs, start, scene.wand)
        # the chosen model from the truth: "auto" from the truth would keep "f" (the held intrinsics
        # are then the true ones), a floor no run from real data can reach
        oracle = bundle_adjust(sess.obs, truth, scene.wand, BundleConfig(intrinsics=res.model))
        f_only = bundle_adjust(sess.obs, start, scene.wand, BundleConfig(intrinsics="f"))
        w, wo, wf = worst_errors(res.rig, truth), worst_errors(oracle.rig, truth), worst_errors(f_only.rig, truth)
        rows.append([seed, res.model, *w, *wo, float(np.max(w / wo)), *wf])
        log.info("bench bundle: distorted ring seed %d done", seed)
    return {
        "title": f"(d) distorted ring (6 aimed cameras, f 700-1500 px, pp <= 20 px off, k1 +-0.1), sigma 0.5 px, "
                 f"400 poses, worst camera ({n_seeds} seeds)",
        "columns": ["seed", "auto_model", "f_%", "rot_deg", "pos_mm", "oracle_f_%", "oracle_rot", "oracle_mm",
                    "max_ratio", "f_only_f_%", "f_only_rot", "f_only_mm"],
        "rows": rows,
        "notes": ["default run: calibrate_paper, then bundle_adjust with --intrinsics auto (what wandcal calibrate "
                  "does); oracle: the same bundle adjustment (the model auto chose) started from the ground truth "
                  "(bench only)",
                  "max_ratio = largest of default / oracle over focal, rotation, position (acceptance <= 1.25)",
                  "f_only: --intrinsics f from the same start (pp held at the centre, no distortion)"],
    }


def corruption_table(n_seeds: int) -> dict:
    scene = six_paper()
    specs = [c.spec for c in scene.rig.cameras]
    truth = rig_in_camera_frame(scene.rig, "cam0")
    rows = []
    for seed in range(n_seeds):
        sess = generate_observations(scene, 400, 0.5, np.random.default_rng(seed))
        clean = bundle_adjust(sess.obs, calibrate_paper(sess.obs, specs, scene.wand, reference="cam0").rig,
                              scene.wand)
        obs, bad, _ = corrupt_observations(sess.obs, np.random.default_rng(100 + seed))
        res = bundle_adjust(obs, calibrate_paper(obs, specs, scene.wand, reference="cam0").rig, scene.wand)
        ec, eb = rms_errors(clean.rig, truth), rms_errors(res.rig, truth)
        sc = rejection_scores(res.rejected, bad)
        n = sc["reasons"]
        rows.append([seed, *ec, *eb, float(np.max(eb / ec)), sc["recall"], sc["precision"], sc["cause_precision"],
                     sc["right_cause"], n.get("swapped", 0), n.get("marker", 0), n.get("observation", 0),
                     n.get("sample", 0)])
        log.info("bench bundle: corruption seed %d done", seed)
    return {
        "title": f"(e) six-camera rig, sigma 0.5 px, 400 poses, 10 % of samples corrupted in one camera: RMS over "
                 f"cameras 1-5, clean vs corrupted ({n_seeds} seeds)",
        "columns": ["seed", "clean_f_%", "clean_rot", "clean_mm", "corr_f_%", "corr_rot", "corr_mm", "max_ratio",
                    "recall", "precision", "cause_prec", "right_cause", "n_swapped", "n_marker", "n_view",
                    "n_sample"],
        "rows": rows,
        "notes": ["corruption: A/C swapped or one marker moved 20-100 px (half each); both runs start from "
                  "calibrate_paper on their own data; max_ratio = largest corrupted / clean (acceptance <= 1.2)",
                  "recall / precision: corrupted views among the listed rejections; cause_prec leaves out the "
                  "'sample' entries (good views of a sample left with one view); right_cause: listed as "
                  "'swapped', or 'marker' with the moved marker",
                  "n_*: listed entries by reason ('swapped' views are repaired and kept; a 'marker' view loses "
                  "that marker alone and keeps its other two)"],
    }


def honesty_table(n_seeds: int) -> dict:
    rows = []
    for scene, model in [(stereo_paper(), "f"), (distorted_ring3(), "f+pp+k2")]:
        z = honesty_z(scene, model, n_seeds)
        rows.append([scene.name, model, n_seeds, int(z.size), 100.0 * float(np.mean(z < 2.0)),
                     float(np.sqrt(np.mean(z**2)))])
        log.info("bench bundle: honesty %s done", scene.name)
    return {
        "title": f"(f) uncertainty honesty: |true error| / sigma over {n_seeds} seeds, 100 poses, sigma 0.5 px, "
                 "started from the truth",
        "columns": ["scene", "model", "n_seeds", "n_values", "within_2sigma_%", "rms_z"],
        "rows": rows,
        "notes": ["every free parameter: f, cx, cy, k1, k2 where freed, rotation about each camera axis, centre "
                  "along each world axis",
                  "honest Gaussian sigmas: 95.4 % within 2 sigma, RMS z = 1 (acceptance >= 90 %)"],
    }


def bundle_tables(n_seeds: int, n_honesty_seeds: int = 20) -> list[dict]:
    """Tables (d), (e), (f): ``n_seeds`` scenes each for (d) and (e), ``n_honesty_seeds`` for (f)."""
    return [ring_table(n_seeds), corruption_table(n_seeds), honesty_table(n_honesty_seeds)]
