"""wandcal.calib.levmar.levenberg_marquardt against scipy's least_squares(method="lm",
x_scale="jac") (MINPACK's lmder, which it follows): the same evaluations and the same minimum,
on classic small problems and on cost (6) of a pair (the refinement it serves)."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from wandcal.calib.levmar import levenberg_marquardt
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
    # a large residual at the minimum and steps the trust region cuts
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


@pytest.mark.parametrize("tol", [1e-8, 1e-14])
@pytest.mark.parametrize("name", ["exponential", "rosenbrock"])
def test_follows_minpack_on_classic_problems(name, tol):
    """MINPACK's evaluations (residuals and Jacobians) and its minimum to 1e-12 relative
    (measured: bit for bit; the step bounds, the Levenberg-Marquardt parameters and the tests
    are lmder's, and only the linear algebra's rounding differs)."""
    f, j, x0 = PROBLEMS[name]
    want = _scipy(f, j, x0, tol)
    got = levenberg_marquardt(lambda x: (f(x), None), lambda x, aux: j(x), x0, ftol=tol, xtol=tol, gtol=tol,
                              max_nfev=2000)
    assert (got.nfev, got.njev) == (want.nfev, want.njev)
    np.testing.assert_allclose(got.x, want.x, rtol=1e-12, atol=1e-15)
    assert got.sum_sq == pytest.approx(2.0 * want.cost, rel=1e-12, abs=1e-24)
    assert np.array_equal(got.fun, f(got.x)) and got.info in (1, 2, 3, 4)


def test_follows_minpack_along_a_long_trust_region_path():
    """Brown and Dennis' function from its classic start, tol 1e-8: MINPACK's 266 residual and
    247 Jacobian evaluations exactly (the trust region grown and cut some 250 times as lmder
    does), its end within 1e-6 relative (measured 3e-7: the valley is flat, and the rounding of
    the two linear algebras moves the iterates apart along it) and its cost within 1e-9
    (measured 2e-10)."""
    f, j, x0 = PROBLEMS["brown-dennis"]
    want = _scipy(f, j, x0, 1e-8)
    got = levenberg_marquardt(lambda x: (f(x), None), lambda x, aux: j(x), x0, max_nfev=2000)
    assert (got.nfev, got.njev) == (want.nfev, want.njev) == (266, 247)
    np.testing.assert_allclose(got.x, want.x, rtol=1e-6)
    assert got.sum_sq == pytest.approx(2.0 * want.cost, rel=1e-9)


def test_stops_at_max_nfev_with_the_best_point():
    """Rosenbrock stopped after 5 evaluations: MINPACK's iterate there (info 5), its residuals
    and the aux of that point (what evaluate returned with them)."""
    f, j, x0 = PROBLEMS["rosenbrock"]
    want = _scipy(f, j, x0, 1e-8, max_nfev=5)
    got = levenberg_marquardt(lambda x: (f(x), x.copy()), lambda x, aux: j(x), x0, max_nfev=5)
    assert got.info == 5 and got.nfev == want.nfev == 5
    np.testing.assert_allclose(got.x, want.x, rtol=1e-12)
    assert np.array_equal(got.aux, got.x) and np.array_equal(got.fun, f(got.x))


@pytest.mark.parametrize("tol", [1e-8, 1e-14])
@pytest.mark.parametrize("two_marker", [False, True])
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_follows_minpack_on_cost6(scene, two_marker, tol):
    """Cost (6) of a pair from a start 5 % / 0.02 rad / 2 % off. At tol 1e-8: MINPACK's
    evaluations and its end to 1e-11 relative in every parameter (measured <= 2.1e-13: the
    iterates are the same to rounding). At 1e-14 both polish at the rounding floor of the cost,
    where the two linear algebras' rounding decides how many steps are taken: the same cost to
    1e-12 (measured <= 8e-14) and the parameters within 1e-5 (measured 1.3e-6: the cost is flat
    to its rounding along the least determined direction). The result's aux is the
    triangulation of its x."""
    x, c_i, c_j, wand = _pair(SCENES[scene](), 3, two_marker=two_marker)
    rng = np.random.default_rng(7)
    x0 = x + np.concatenate([x[:2] * rng.uniform(-0.05, 0.05, 2), rng.normal(0, 0.02, 3),
                             np.linalg.norm(x[5:]) * rng.normal(0, 0.02, 3)])

    def f(z):
        return cost6_residuals(z, c_i, c_j, wand, RHO1, RHO2)

    def j(z):
        return cost6_jacobian(z, c_i, c_j, wand, RHO1, RHO2)

    want = _scipy(f, j, x0, tol)
    got = levenberg_marquardt(lambda z: _cost6(z, c_i, c_j, wand, RHO1, RHO2),
                              lambda z, dlt: cost6_jacobian(z, c_i, c_j, wand, RHO1, RHO2, dlt=dlt), x0,
                              ftol=tol, xtol=tol, gtol=tol, max_nfev=2000)
    if tol == 1e-8:
        assert (got.nfev, got.njev) == (want.nfev, want.njev)
        np.testing.assert_allclose(got.x, want.x, rtol=1e-11)
    else:
        np.testing.assert_allclose(got.x, want.x, rtol=1e-5)
    assert got.sum_sq == pytest.approx(2.0 * want.cost, rel=1e-12)
    np.testing.assert_array_equal(got.aux.points, _cost6(got.x, c_i, c_j, wand, RHO1, RHO2)[1].points)


def test_refuses_residuals_not_finite_at_the_start():
    """As least_squares: a NaN residual at x0 is a ValueError (no iteration on it)."""
    with pytest.raises(ValueError, match="not finite at x0"):
        levenberg_marquardt(lambda x: (np.array([x[0], np.nan]), None), lambda x, aux: np.eye(2)[:, :1], [1.0])
