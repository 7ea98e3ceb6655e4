"""The peer column of ``wandcal bench scale --peers``: aniposelib's bundle adjustment on the same observations.

`aniposelib <https://github.com/lambdaloop/aniposelib>`_ (``pip install 'wandcal[bench]'``) is
run as its users run it: ``CameraGroup.bundle_adjust_iter(p2ds)`` with its defaults (six rounds
of resampling at most 1000 points per camera pair, a robust threshold shrinking from 15 to 1 px,
then one fit of the kept points), in a child process of its own so that its peak resident memory
is its own. What it is given, and how it differs from wandcal's problem:

- no wand constraint: every marker of every sample is a free 3-D point (``p2ds`` is
  ``(n_cams, n_samples * n_markers, 2)``, NaN where a camera does not see the sample);
- the start is the truth slightly perturbed (:data:`START`; the first camera's pose unperturbed),
  with the true principal point, which aniposelib cannot estimate;
- its camera model: one focal length (``fx = fy``), OpenCV's radial ``k1`` only (``dist[1:]``
  stay 0), poses as OpenCV's ``rvec``/``tvec`` (Rodrigues vector, world to camera,
  ``X_cam = R X + t``: wandcal's :class:`~wandcal.calib.camera.Pose`), lengths in the units of the
  start (mm here);
- no scale or gauge is fixed: the fit is compared with the truth in the reference camera's
  frame (:func:`wandcal.calib.evaluate.rig_in_camera_frame`), its free scale set afterwards by the
  wand's length (the mean triangulated ``|AC|`` made ``ac_mm``, the wand's only use; a single LED:
  the least-squares scale to the truth's centres, :func:`wandcal.calib.scale.scale_to`).

aniposelib draws its samples from NumPy's global generator; the child seeds it (``seed``).
"""

from __future__ import annotations

import json
import pickle
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["MISSING", "START", "PeersUnavailable", "require_aniposelib", "peer_row", "ring_session"]

MISSING = "bench scale --peers needs aniposelib: pip install 'wandcal[bench]'"

START = {"focal_sd": 0.01, "rot_sd_deg": 0.5, "pos_sd_mm": 10.0}
"""The peer's start: the truth with focal x (1 + N(0, 1 %)), each camera's rotation turned by
N(0, 0.5 deg) per axis and its centre moved by N(0, 10 mm) per axis (every camera but the
first), :func:`wandcal.bench.bundle.perturbed_rig` seeded with ``seed``, principal point true."""


class PeersUnavailable(ValueError):
    """aniposelib is not installed (a ValueError: the CLI's exit 2)."""


def require_aniposelib() -> None:
    """Raise :class:`PeersUnavailable` (:data:`MISSING`) when aniposelib cannot be imported."""
    try:
        import aniposelib  # noqa: F401
    except ImportError:
        raise PeersUnavailable(MISSING) from None


def ring_session(n_cams: int, n_samples: int):
    """``(scene, session)`` of ``wandcal bench scale``'s ring: ``n_cams`` cameras 1.5 m out and
    0.75 m up aimed at one point, ``n_samples`` wand samples, sigma 0.5 px, generator seeded
    ``n_cams``."""
    from wandcal.renders.observations import generate_observations
    from wandcal.renders.scenes import ring_aimed

    scene = ring_aimed(n_cams=n_cams, radius_mm=1500.0, height_mm=750.0)
    return scene, generate_observations(scene, n_samples, 0.5, np.random.default_rng(n_cams))


def peer_row(truth, obs, wand, seed: int = 0, reference: str | None = None, timeout_s: float | None = None) -> dict:
    """aniposelib's ``bundle_adjust_iter`` on ``obs`` from the perturbed ``truth``, in a child process.

    Parameters
    ----------
    truth : Rig
        The true rig (its cameras in any order; those of ``obs`` are used).
    obs : WandObservations
        The observations wandcal calibrates from (pixels, NaN where unseen).
    wand : Wand
        Only its length, to set the peer's free scale afterwards (no constraint in the fit).
    seed : int
        Seeds the start's perturbation and NumPy's global generator (aniposelib's resampling).
    reference : str, optional
        The camera whose frame the errors are taken in (default: the first of ``obs``).
    timeout_s : float, optional
        Give up after this long: the row then has ``timed_out`` True and NaN numbers.

    Returns
    -------
    dict
        ``time_s`` (``bundle_adjust_iter`` alone), ``peak_rss_mb`` (the child's peak),
        ``base_rss_mb`` (the child's resident memory before the fit: imports and inputs),
        ``worst_focal_pct``, ``worst_rotation_deg``, ``worst_position_mm`` (worst camera against
        the truth), ``median_error_px`` (aniposelib's last reprojection error, the median over
        the points of the mean over their views), ``scale`` (the factor applied to its lengths:
        ``ac_mm`` over its mean triangulated ``|AC|``),
        ``n_points``, ``n_views``, ``timed_out``.

    Raises
    ------
    PeersUnavailable
        aniposelib is not installed (:data:`MISSING`).
    RuntimeError
        The child failed (its last line of error output).
    """
    require_aniposelib()
    reference = obs.camera_names[0] if reference is None else reference
    with tempfile.TemporaryDirectory(prefix="wandcal-peers-") as tmp:
        path = Path(tmp) / "input.pickle"
        path.write_bytes(pickle.dumps((truth, obs, wand, int(seed), reference)))
        try:
            res = subprocess.run([sys.executable, "-m", "wandcal.bench.peers", str(path)], capture_output=True,
                                 text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            nan = float("nan")
            return {"time_s": nan, "peak_rss_mb": nan, "base_rss_mb": nan, "worst_focal_pct": nan,
                    "worst_rotation_deg": nan, "worst_position_mm": nan, "median_error_px": nan, "scale": nan,
                    "n_points": 0, "n_views": 0, "timed_out": True}
    if res.returncode != 0:
        lines = res.stderr.strip().splitlines() or ["(no error output)"]
        raise RuntimeError(f"bench scale --peers: aniposelib failed: {lines[-1]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _rss_mb(now: bool = False) -> float:
    """The process's peak resident memory (MB); ``now``: the current one (Linux /proc)."""
    if now:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _camera_group(start, names):
    """aniposelib's CameraGroup of the ``start`` rig's cameras ``names`` (OpenCV pinhole, k1 only)."""
    import cv2
    from aniposelib.cameras import Camera, CameraGroup

    cams = []
    for name in names:
        c = start[name]
        rvec, _ = cv2.Rodrigues(np.asarray(c.pose.R, np.float64))
        cams.append(Camera(matrix=c.intrinsics.K, dist=np.zeros(5), size=(c.width, c.height), rvec=rvec.ravel(),
                           tvec=np.asarray(c.pose.t, np.float64), name=name))
    return CameraGroup(cams)


def _rig_of(group, truth, world_frame: str):
    """The wandcal Rig of an aniposelib CameraGroup (focal, k1, rvec, tvec; principal point as given)."""
    import cv2

    from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig

    cams = []
    for cam in group.cameras:
        t = truth[cam.get_name()]
        K = cam.get_camera_matrix()
        R, _ = cv2.Rodrigues(cam.get_rotation().reshape(3, 1))
        intr = Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                          dist=np.asarray(cam.get_distortions(), np.float64)[:5])
        cams.append(Camera(t.name, t.width, t.height, intr, Pose(R, cam.get_translation())))
    return Rig(tuple(cams), world_frame)


def _true_pp_start(truth, rng: np.random.Generator):
    """:data:`START` from ``truth``, the principal point put back to the true one."""
    from wandcal.bench.bundle import perturbed_rig
    from wandcal.calib.camera import Camera, Intrinsics, Rig

    start = perturbed_rig(truth, rng, **START)
    cams = tuple(Camera(c.name, c.width, c.height,
                        Intrinsics(c.intrinsics.f_px, c.intrinsics.f_px, truth[c.name].intrinsics.cx,
                                   truth[c.name].intrinsics.cy), c.pose) for c in start.cameras)
    return Rig(cams, start.world_frame)


def run_peer(truth, obs, wand, seed: int, reference: str) -> dict:
    """:func:`peer_row`'s work, in this process (the child's)."""
    from wandcal.bench.bundle import worst_errors
    from wandcal.calib.camera import Rig
    from wandcal.calib.evaluate import rig_in_camera_frame, triangulate_samples, wand_score_pct
    from wandcal.calib.scale import scale_to, scaled_rig

    names = list(obs.camera_names)
    truth = Rig(tuple(truth[n] for n in names), truth.world_frame)
    start = _true_pp_start(truth, np.random.default_rng(seed))
    group = _camera_group(start, names)
    markers = list(wand.marker_index)
    p2ds = np.ascontiguousarray(obs.uv[:, :, markers].reshape(len(names), -1, 2), dtype=np.float64)
    keep = np.isfinite(p2ds[..., 0]).sum(axis=0) >= 2  # a point seen by two cameras at least
    p2ds = np.ascontiguousarray(p2ds[:, keep])
    base = _rss_mb(now=True)
    np.random.seed(seed)  # aniposelib's resampling draws from the global generator
    t0 = time.perf_counter()
    error = group.bundle_adjust_iter(p2ds)
    dt = time.perf_counter() - t0
    fit = rig_in_camera_frame(_rig_of(group, truth, truth.world_frame), reference)
    true_ref = rig_in_camera_frame(truth, reference)
    if wand.ac_mm is not None:
        scale = wand.ac_mm / wand_score_pct(triangulate_samples(fit, obs))[1]
    else:
        scale = scale_to(fit, true_ref)
    worst = worst_errors(scaled_rig(fit, scale), true_ref)
    return {"time_s": dt, "peak_rss_mb": _rss_mb(), "base_rss_mb": base, "worst_focal_pct": float(worst[0]),
            "worst_rotation_deg": float(worst[1]), "worst_position_mm": float(worst[2]),
            "median_error_px": float(error), "scale": float(scale), "n_points": int(keep.sum()),
            "n_views": int(np.isfinite(p2ds[..., 0]).sum()), "timed_out": False}


def _main(argv) -> int:
    truth, obs, wand, seed, reference = pickle.loads(Path(argv[0]).read_bytes())
    try:
        require_aniposelib()
    except PeersUnavailable as e:
        print(e, file=sys.stderr)
        return 2
    print(json.dumps(run_peer(truth, obs, wand, seed, reference)))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
