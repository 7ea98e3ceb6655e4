"""wandcal.calib.cost6.cost6_jacobian against central differences of cost6_residuals, and
wandcal.calib.pairwise.refine_cost6 (which uses it) stopping at a stationary point of cost (6) itself.

Pairs: the paper's stereo rig and an aimed ring pair (degenerate for Hartley: optical axes
coplanar), 3-marker and 2-marker wands, sampled at sigma 0.5 px, evaluated at the truth moved
by a seeded random step (so every residual term is away from zero)."""

import numpy as np
import pytest

from wandcal.calib.camera import Wand, image_center_px
from wandcal.calib.cost6 import cost6_jacobian, cost6_residuals
from wandcal.calib.pairwise import refine_cost6
from wandcal.calib.rotations import matrix_from_rotvec, rotvec_from_matrix
from wandcal.renders.observations import generate_observations
from wandcal.renders.scenes import ring_aimed, stereo_paper

from .conftest import central_differences

RHO1, RHO2 = 1500.0, 1.0


def _pair(scene, seed, n_poses=40, i=0, j=1, two_marker=False):
    """``(x_true, c_i, c_j, wand)``: centred pixels of the samples both cameras see and the true
    ``(f_i, f_j, rvec, t)``."""
    sess = generate_observations(scene, n_poses, 0.5, np.random.default_rng(seed))
    shared = sess.obs.shared(i, j)
    cam_i, cam_j = scene.rig.cameras[i], scene.rig.cameras[j]
    wand = Wand.two_marker(scene.wand.ac_mm) if two_marker else scene.wand
    index = [0, 2] if two_marker else [0, 1, 2]
    c_i = sess.obs.uv[i][shared][:, index] - image_center_px(cam_i.width, cam_i.height)
    c_j = sess.obs.uv[j][shared][:, index] - image_center_px(cam_j.width, cam_j.height)
    pose = cam_i.pose.inverse().then(cam_j.pose)
    x = np.concatenate([[cam_i.intrinsics.f_px, cam_j.intrinsics.f_px], rotvec_from_matrix(pose.R), pose.t])
    return x, c_i, c_j, wand


SCENES = {"stereo": lambda: stereo_paper(), "ring": lambda: ring_aimed(n_cams=6, radius_mm=1500.0, height_mm=750.0)}


@pytest.mark.parametrize("two_marker", [False, True])
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("seed", [0, 1])
def test_jacobian_matches_central_differences(scene, seed, two_marker):
    """Every column within 1e-6 of its norm (measured at most 1.0e-8 to 2.3e-8 per case: the
    central differences' own truncation and rounding error at step 1e-6 |x|)."""
    x, c_i, c_j, wand = _pair(SCENES[scene](), seed, two_marker=two_marker)
    rng = np.random.default_rng(100 + seed)
    x = x + np.concatenate([x[:2] * rng.uniform(-0.05, 0.05, 2), rng.normal(0, 0.02, 3),
                            np.linalg.norm(x[5:]) * rng.normal(0, 0.02, 3)])
    J = cost6_jacobian(x, c_i, c_j, wand, RHO1, RHO2)
    Jn = central_differences(lambda z: cost6_residuals(z, c_i, c_j, wand, RHO1, RHO2), x)
    assert J.shape == Jn.shape == (cost6_residuals(x, c_i, c_j, wand, RHO1, RHO2).size, 8)
    rel = np.linalg.norm(J - Jn, axis=0) / np.linalg.norm(Jn, axis=0)
    assert rel.max() < 1e-6, f"column errors {rel}"


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_refinement_stops_where_the_cost_is_stationary(scene):
    """From a start 3 % / 0.03 rad / 3 % off, refine_cost6's minimum is one of cost (6) itself:
    its gradient by central differences, scaled per parameter by the column norm of the
    residuals' Jacobian, is below 1e-6 of ``|r|`` (measured 1.1e-9 stereo, 2.9e-9 ring; with
    the Jacobian 1 % off in the |AB| rows of one column, LM stops at 1-2e-4: a column scaled
    or mixed as a whole would keep the stationary points, so only such errors go unseen).
    Holding f_i keeps it exactly."""
    x, c_i, c_j, wand = _pair(SCENES[scene](), 3, n_poses=60)
    rng = np.random.default_rng(7)
    f_i, f_j = x[:2] * (1 + rng.uniform(-0.03, 0.03, 2))
    from wandcal.calib.camera import Pose

    start = Pose(matrix_from_rotvec(x[2:5] + rng.normal(0, 0.03, 3)), x[5:] * (1 + rng.uniform(-0.03, 0.03, 3)))
    for hold in ((False, False), (True, False)):
        fi, fj, pose, cost = refine_cost6(f_i, f_j, start, c_i, c_j, wand, RHO1, RHO2, hold=hold)
        z = np.concatenate([[fi, fj], rotvec_from_matrix(pose.R), pose.t])
        r = cost6_residuals(z, c_i, c_j, wand, RHO1, RHO2)
        assert cost == pytest.approx(float(r @ r), rel=1e-9)
        Jn = central_differences(lambda v: cost6_residuals(v, c_i, c_j, wand, RHO1, RHO2), z)
        free = np.array([not hold[0], not hold[1]] + [True] * 6)
        g = (Jn.T @ r)[free] / np.linalg.norm(Jn[:, free], axis=0)
        assert np.abs(g).max() < 1e-6 * np.linalg.norm(r), f"scaled gradient {g} at |r| {np.linalg.norm(r)}"
        if hold[0]:
            assert fi == f_i


def test_refine_cost6_returns_the_twin_in_front_of_the_cameras():
    """Cost (6) is the same for (R, t) and (R, -t) (every point X becomes -X: it images alike and
    keeps its lengths), so a refinement may end in the mirrored twin with the points behind both
    cameras; refine_cost6 hands back the one that has them in front."""
    import numpy as np

    from wandcal.calib.camera import Pose, Wand
    from wandcal.calib.cost6 import _cost6
    from wandcal.calib.rotations import matrix_from_rotvec

    rng = np.random.default_rng(3)
    R, t = matrix_from_rotvec([0.05, -0.6, 0.02]), np.array([1500.0, 50.0, 400.0])
    wand = Wand.two_marker(210.0)
    centres = rng.uniform([-400, -300, 1800], [400, 300, 2600], (40, 1, 3))
    dirs = rng.normal(size=(40, 1, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    X = np.concatenate([centres - 105.0 * dirs, centres + 105.0 * dirs], axis=1)  # (40, 2, 3) camera i frame
    f = 900.0
    c_i = f * X[..., :2] / X[..., 2:]
    Xj = X @ R.T + t
    c_j = f * Xj[..., :2] / Xj[..., 2:]
    twin = Pose(R, -t)  # start in the mirrored twin: the same cost, points behind both cameras
    x_twin = np.concatenate([[f, f], np.zeros(3), -t])
    x_twin[2:5] = np.array([0.05, -0.6, 0.02])
    assert np.median(_cost6(x_twin, c_i, c_j, wand, 1500.0, 1.0)[1].points[:, 2]) < 0
    f_i, f_j, pose, cost = refine_cost6(f, f, twin, c_i, c_j, wand, 1500.0, 1.0)
    assert cost < 1e-12  # noise-free: the minimum (measured ~1e-20)
    np.testing.assert_allclose(pose.t, t, rtol=1e-6)  # the twin in front, not -t


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_pair_triangulation_is_triangulate_dlt(scene):
    """cost (6)'s own two-view DLT (points last, in the pair's conditioned frame, kept for the
    Jacobian) gives triangulate_dlt's points: within 1e-9 of the wand's scale (measured
    ~1e-13 relative: rounding), NaN where a view is missing; its unit homogeneous points ``v``
    map back to the same points."""
    from wandcal.calib.cost6 import _pair_dlt
    from wandcal.calib.triangulation import triangulate_dlt

    x, c_i, c_j, wand = _pair(SCENES[scene](), 4)
    c_i = c_i.copy()
    c_i[2, 1] = np.nan  # one marker missing in view i
    g = _pair_dlt(x, c_i, c_j)
    R = matrix_from_rotvec(x[2:5])
    P = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, x[5:, None]])])
    want = triangulate_dlt(P, np.stack([c_i.reshape(-1, 2) / x[0], c_j.reshape(-1, 2) / x[1]]))
    assert np.array_equal(np.isnan(g.points), np.isnan(want)) and np.isnan(g.points[7]).all()
    assert np.nanmax(np.abs(g.points - want)) < 1e-9 * wand.ac_mm
    ok = np.isfinite(g.points[:, 0])
    back = (g.v[:3] / g.v[3] * g.s + g.mid[:, None]).T
    assert np.abs(back[ok] - g.points[ok]).max() < 1e-9 * wand.ac_mm
    g5 = cost6_residuals(x, c_i, c_j, wand, RHO1, RHO2)[-ok.size:]  # the epipolar residuals, one a marker
    assert np.isnan(g5[7]) and np.isfinite(np.delete(g5, 7)).all()
