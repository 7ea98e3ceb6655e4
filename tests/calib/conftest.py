"""Helpers shared by the calib tests."""

import numpy as np


def central_differences(f, x: np.ndarray) -> np.ndarray:
    """The Jacobian of ``f`` at ``x`` by central differences, step ``1e-6 * max(1, |x_i|)``: the
    independent oracle the analytic Jacobians are checked against."""
    columns = []
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        columns.append((f(xp) - f(xm)) / (2.0 * h))
    return np.stack(columns, axis=1)


def jacobian_column_error(problem, x: np.ndarray) -> tuple:
    """``(rel, J, Jn)``: the bundle problem's analytic Jacobian ``J`` at ``x`` against
    :func:`central_differences` ``Jn``, ``rel`` the largest column error relative to the
    column's largest entry (what the Jacobian tests bound)."""
    from wandcal.calib.bundle_problem import jacobian, residuals

    J = jacobian(problem, x).toarray()
    Jn = central_differences(lambda v: residuals(problem, v), x)
    rel = float((np.abs(J - Jn).max(axis=0) / np.maximum(np.abs(Jn).max(axis=0), 1e-12)).max())
    return rel, J, Jn


def true_state_problem(scene, **build):
    """``(session, problem)``: 20 samples (sigma 0.5 px, seed 0) of ``scene``'s 4 cameras and the
    bundle problem at the true state, model "full" with a pp prior (``build``: more
    :func:`wandcal.calib.bundle_problem.build_problem` keywords)."""
    from wandcal.calib.bundle_problem import BundleState, build_problem
    from wandcal.renders.observations import generate_observations

    sess = generate_observations(scene, 20, 0.5, np.random.default_rng(0))
    cams = scene.rig.cameras
    m = sess.markers_mm
    d = (m[:, 2] - m[:, 0]) / np.linalg.norm(m[:, 2] - m[:, 0], axis=1, keepdims=True)
    intr = np.stack([c.intrinsics.slots for c in cams])
    fisheye = np.array([c.intrinsics.is_fisheye for c in cams])
    state = BundleState(np.stack([c.pose.R for c in cams]), np.stack([c.pose.center for c in cams]), intr,
                        np.ones((len(cams), 2)), 0.5 * (m[:, 0] + m[:, 2]), d, None, fisheye if fisheye.any() else None)
    return sess, build_problem(state, "full", 0, sess.obs.seen(), sess.obs.uv, scene.wand,
                               image_centers=np.tile([511.5, 383.5], (len(cams), 1)), prior_weight=0.01, **build)


def relative_rig_errors(rig, truth) -> float:
    """Largest relative error of focal, R entries, centre (of its distance, at least 1 mm), pp / f
    and distortion coefficients over the cameras (``truth``: name -> camera)."""
    worst = 0.0
    for cam in rig.cameras:
        t = truth[cam.name]
        worst = max(worst, abs(cam.intrinsics.f_px / t.intrinsics.f_px - 1.0), np.abs(cam.pose.R - t.pose.R).max(),
                    np.linalg.norm(cam.pose.center - t.pose.center) / max(1.0, np.linalg.norm(t.pose.center)),
                    abs(cam.intrinsics.cx - t.intrinsics.cx) / t.intrinsics.fx,
                    abs(cam.intrinsics.cy - t.intrinsics.cy) / t.intrinsics.fy,
                    np.abs(cam.intrinsics.dist - t.intrinsics.dist).max())
    return worst
