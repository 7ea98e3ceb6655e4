"""wandcal.calib.levmar.levenberg_marquardt against known minima and, where none is known, the
minimum scipy's least_squares(method="lm", x_scale="jac") reaches at tolerance 1e-14 (the
solver refine_cost6 used before): classic small problems and cost (6) of a pair (the refinement
it serves)."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from wandcal.calib.camera import Pose
from wandcal.calib.levmar import levenberg_marquardt
from wandcal.calib.pairwise import refine_cost6
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.calib.cost6 import _cost6, cost6_jacobian, cost6_residuals

from .test_pairwise_jacobian import RHO1, RHO2, SCENES, _pair

_T = np.linspace(0.0, 4.0, 50)
_Y = 2.5 * np.exp(-1.3 * _T) + 0.5 + 0.01 * np.random.default_rng(1).normal(size=_T.size)
PROBLEMS = {
    # Rosenbrock as residuals: a curved valley, 16 Jacobians from the classic start
    "rosenbrock": (lambda x: np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]]),
                   lambda x: np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]]), [-1.2, 1.0]),
    # an exponential decay fitted to noisy samples: a minimum with residuals left
    "exponential": (lambda x: x[0] * np.exp(-x[1] * _T) + x[2] - _Y,
                    lambda x: np.column_stack([np.exp(-x[1] * _T), -x[0] * _T * np.exp(-x[1] * _T),
                                               np.ones_like(_T)]), [1.0, 0.5, 0.0]),
    # Brown and Dennis' function (More, Garbow, Hillstrom no. 16): 20 residuals, 4 parameters,
    # a large residual at the minimum (85822.2, More et al.) and a long, flat valley
    "brown-dennis": (lambda x: (x[0] + x[1] * _TB - np.exp(_TB)) ** 2 + (x[2] + x[3] * np.sin(_TB) - np.cos(_TB)) ** 2,
                     lambda x: np.column_stack([2 * (x[0] + x[1] * _TB - np.exp(_TB)),
                                                2 * (x[0] + x[1] * _TB - np.exp(_TB)) * _TB,
                                                2 * (x[2] + x[3] * np.sin(_TB) - np.cos(_TB)),
                                                2 * (x[2] + x[3] * np.sin(_TB) - np.cos(_TB)) * np.sin(_TB)]),
                     [25.0, 5.0, -5.0, -1.0]),
}
_TB = np.arange(1, 21) / 5.0


def _scipy(f, j, x0, tol, max_nfev=2000):
    return least_squares(f, np.asarray(x0, float), jac=j, method="lm", x_scale="jac", ftol=tol, xtol=tol,
                         gtol=tol, max_nfev=max_nfev)


def _ours(f, j, x0, tol, max_nfev=2000):
    return levenberg_marquardt(lambda x: (f(x), x.copy()), lambda x, aux: j(x), x0, ftol=tol, xtol=tol, gtol=tol,
                               max_nfev=max_nfev)


@pytest.mark.parametrize("tol", [1e-8, 1e-14])
def test_rosenbrock_reaches_its_minimum(tol):
    """Rosenbrock's valley from the classic start ends at (1, 1): within 1e-7 at tol 1e-8
    (measured 2e-12) and 1e-10 at 1e-14 (measured exact), a zero residual, a converged info."""
    f, j, x0 = PROBLEMS["rosenbrock"]
    got = _ours(f, j, x0, tol)
    np.testing.assert_allclose(got.x, [1.0, 1.0], rtol=0, atol=1e-7 if tol == 1e-8 else 1e-10)
    assert got.sum_sq <= 1e-20 and got.info in (1, 2, 4)
    assert got.nfev <= 60 and got.njev <= got.nfev  # scipy's lm: 21 and 16


@pytest.mark.parametrize("name, x_rtol, cost_rtol", [("exponential", 1e-9, 1e-13), ("brown-dennis", 1e-5, 1e-12)])
def test_classic_problems_reach_the_reference_minimum(name, x_rtol, cost_rtol):
    """Minima with residuals left, at tol 1e-14, against scipy's at 1e-14: the cost to
    ``cost_rtol`` (measured 1e-15 and 5e-14) and the parameters to ``x_rtol`` (measured 1.3e-12
    and 1.1e-7: Brown and Dennis' valley is flat along one direction). The residuals returned
    are those of the returned x, the aux that evaluate gave with them."""
    f, j, x0 = PROBLEMS[name]
    want = _scipy(f, j, x0, 1e-14)
    got = _ours(f, j, x0, 1e-14)
    assert got.sum_sq == pytest.approx(2.0 * want.cost, rel=cost_rtol)
    np.testing.assert_allclose(got.x, want.x, rtol=x_rtol)
    assert np.array_equal(got.fun, f(got.x)) and np.array_equal(got.aux, got.x) and got.info in (1, 2, 4)


def test_brown_dennis_at_a_loose_tolerance():
    """At tol 1e-8 the valley's flat direction is left early: the cost within 1e-6 of the
    minimum's (measured 1.8e-7), above it, and no evaluation beyond what the solve took."""
    f, j, x0 = PROBLEMS["brown-dennis"]
    best = 2.0 * _scipy(f, j, x0, 1e-14).cost
    got = _ours(f, j, x0, 1e-8)
    assert best * (1 - 1e-12) <= got.sum_sq <= best * (1 + 1e-6)
    assert 0 < got.njev <= got.nfev < 2000 and got.info in (1, 2, 4)


def test_stops_at_max_nfev_with_the_best_point():
    """Rosenbrock stopped after 12 evaluations (its first Gauss-Newton steps overshoot and are
    refused until the damping has grown, then steps are taken; it converges after 20): info 5, 12
    evaluations, and the point returned is the lowest one evaluated, with its own residuals and
    aux."""
    f, j, x0 = PROBLEMS["rosenbrock"]
    seen = []

    def evaluate(x):
        seen.append(float(f(x) @ f(x)))
        return f(x), x.copy()

    got = levenberg_marquardt(evaluate, lambda x, aux: j(x), x0, max_nfev=12)
    assert got.info == 5 and got.nfev == len(seen) == 12
    assert got.sum_sq == min(seen) < seen[0]
    assert np.array_equal(got.aux, got.x) and np.array_equal(got.fun, f(got.x))


def test_a_start_at_the_minimum_ends_at_once():
    """Started at the exponential fit's minimum, the solve ends within a few evaluations
    (the gradient test, or steps below the tolerance once the damping has grown), where it
    started to 1e-12."""
    f, j, x0 = PROBLEMS["exponential"]
    x_min = _scipy(f, j, x0, 1e-14).x
    got = _ours(f, j, x_min, 1e-10)
    assert got.nfev <= 20 and got.info in (1, 2, 4)
    np.testing.assert_allclose(got.x, x_min, rtol=1e-12)


@pytest.mark.parametrize("tol", [1e-8, 1e-14])
@pytest.mark.parametrize("two_marker", [False, True])
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_cost6_reaches_the_reference_minimum(scene, two_marker, tol):
    """Cost (6) of a pair from a start 5 % / 0.02 rad / 2 % off, against scipy's minimum at tol
    1e-14: the cost within 1e-10 relative at tol 1e-8 (measured <= 1.5e-11) and 1e-12 at 1e-14
    (measured <= 6.4e-14); the parameters within 1e-3 and 1e-5 relative (measured 4e-5 and 9e-7:
    the cost is flat along its least determined direction, and tol 1e-8 leaves it early). The
    result's aux is the triangulation of its x."""
    x, c_i, c_j, wand = _pair(SCENES[scene](), 3, two_marker=two_marker)
    rng = np.random.default_rng(7)
    x0 = x + np.concatenate([x[:2] * rng.uniform(-0.05, 0.05, 2), rng.normal(0, 0.02, 3),
                             np.linalg.norm(x[5:]) * rng.normal(0, 0.02, 3)])

    def f(z):
        return cost6_residuals(z, c_i, c_j, wand, RHO1, RHO2)

    def j(z):
        return cost6_jacobian(z, c_i, c_j, wand, RHO1, RHO2)

    want = _scipy(f, j, x0, 1e-14)
    got = levenberg_marquardt(lambda z: _cost6(z, c_i, c_j, wand, RHO1, RHO2),
                              lambda z, dlt: cost6_jacobian(z, c_i, c_j, wand, RHO1, RHO2, dlt=dlt), x0,
                              ftol=tol, xtol=tol, gtol=tol, max_nfev=2000)
    assert got.sum_sq == pytest.approx(2.0 * want.cost, rel=1e-10 if tol == 1e-8 else 1e-12)
    np.testing.assert_allclose(got.x, want.x, rtol=1e-3 if tol == 1e-8 else 1e-5)
    assert got.nfev <= 40 and got.info in (1, 2, 4)  # scipy's: 5-18
    np.testing.assert_array_equal(got.aux.points, _cost6(got.x, c_i, c_j, wand, RHO1, RHO2)[1].points)


def test_refuses_residuals_not_finite_at_the_start():
    """As least_squares: a NaN residual at x0 is a ValueError (no iteration on it)."""
    with pytest.raises(ValueError, match="not finite at x0"):
        levenberg_marquardt(lambda x: (np.array([x[0], np.nan]), None), lambda x, aux: np.eye(2)[:, :1], [1.0])


def test_a_jacobian_not_finite_ends_the_solve_at_the_last_point():
    """A NaN in the Jacobian (e.g. cost (6) of a sample whose two markers coincide: a length's
    direction 0 / 0) ends the solve with info 7 at the last point taken, here the start, with
    its residuals, instead of raising."""
    calls = []

    def jac(x, aux):
        calls.append(1)
        return np.array([[1.0, 0.0], [0.0, np.nan], [1.0, 1.0]])

    got = levenberg_marquardt(lambda x: (np.array([x[0] - 1.0, x[1], x[0] + x[1]]), None), jac, [3.0, 2.0])
    assert got.info == 7 and got.nfev == 1 and got.njev == len(calls) == 1
    np.testing.assert_array_equal(got.x, [3.0, 2.0])
    assert got.sum_sq == 2.0**2 + 2.0**2 + 5.0**2


def test_refine_cost6_with_two_markers_at_one_pixel_returns():
    """A stereo pair one of whose samples shows B at A's pixel in both views: its AB length's
    derivative is not finite, and refine_cost6 returns a pair (the refinement stops where it is)
    rather than raising, as calibrate_pair's callers expect."""
    x, c_i, c_j, wand = _pair(SCENES["stereo"](), 3)
    c_i, c_j = c_i.copy(), c_j.copy()
    c_i[0, 1], c_j[0, 1] = c_i[0, 0], c_j[0, 0]
    f_i, f_j, pose, cost = refine_cost6(x[0] * 1.02, x[1] * 0.98, Pose(matrix_from_rotvec(x[2:5]), x[5:8]), c_i, c_j,
                                        wand, RHO1, RHO2, tol=1e-8)
    assert np.isfinite([f_i, f_j, cost]).all() and f_i > 0 and f_j > 0


def test_a_degenerate_pairs_focal_starts_reach_the_minimum_where_scipys_lm_does():
    """The first pair of bench scale's 6-camera ring (optical axes meeting at one point: Hartley's
    focal is 345 px where the lenses have about 800) refined on 60 of its samples from Hartley's
    focal and each of the ten fields of view of the pair's search (30-120 deg): from every start
    where least_squares(method="lm", x_scale="jac") ends at the pair's minimum (10 of the 11 here:
    all but the widest field of view's, 296 px), refine_cost6 ends there too, to 1e-6 of its
    cost. With the first damping at 1e-3, Hartley's start ended nearly 8,000-fold above it."""
    from wandcal.calib.camera import image_center_px
    from wandcal.calib.focal import focal_hartley
    from wandcal.calib.fundamental import fundamental_8point
    from wandcal.calib.pairwise import _start_from_focal, focal_from_fov
    from wandcal.calib.rotations import rotvec_from_matrix

    from .test_pairwise import degenerate_ring_pair

    uv_i, uv_j, spec_i, spec_j, wand, f_true = degenerate_ring_pair()
    c = [uv - image_center_px(spec.width, spec.height) for uv, spec in ((uv_i, spec_i), (uv_j, spec_j))]
    F = fundamental_8point(c[0].reshape(-1, 2), c[1].reshape(-1, 2))
    h = focal_hartley(F)
    assert 300 < h.f_i < 400 and 300 < h.f_j < 400 and f_true > 700  # degenerate for Hartley
    sub = np.unique(np.linspace(0, uv_i.shape[0] - 1, 60).round().astype(int))
    s_i, s_j = c[0][sub], c[1][sub]
    starts = [(h.f_i, h.f_j)] + [(focal_from_fov(spec_i.width, d), focal_from_fov(spec_j.width, d))
                                 for d in np.linspace(30.0, 120.0, 10)]
    ours, theirs = [], []
    for f_i, f_j in starts:
        pose = _start_from_focal(F, f_i, f_j, s_i, s_j, wand)
        ours.append(refine_cost6(f_i, f_j, pose, s_i, s_j, wand, RHO1, RHO2, max_nfev=60, tol=1e-8)[3])
        res = least_squares(lambda x: cost6_residuals(x, s_i, s_j, wand, RHO1, RHO2),
                            np.concatenate([[f_i, f_j], rotvec_from_matrix(pose.R), pose.t]),
                            jac=lambda x: cost6_jacobian(x, s_i, s_j, wand, RHO1, RHO2), method="lm",
                            x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)
        theirs.append(float(res.fun @ res.fun))
    best = min(theirs)
    at_min = np.isclose(theirs, best, rtol=1e-6)
    assert at_min[0] and at_min.sum() >= 9  # Hartley's start among them
    np.testing.assert_allclose(np.array(ours)[at_min], best, rtol=1e-6)
