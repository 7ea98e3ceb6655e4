"""wandcal.calib.rotations against closed forms and seeded random rotations.

Every tolerance here is a noise-free round trip: the only error is float64 rounding, so the
bounds are ~1e-9 or tighter unless a docstring says why not.
"""

import numpy as np
import pytest

from wandcal.calib.rotations import (
    check_matrix,
    cross_matrix,
    euler_paper_from_matrix,
    exp_and_left_jacobian,
    matrix_from_euler_paper,
    matrix_from_rotvec,
    rotation_angle_deg,
    rotvec_from_matrix,
)


def _random_axis(rng):
    a = rng.normal(size=3)
    return a / np.linalg.norm(a)


def _rodrigues_reference(axis, angle):
    """``R = cos a I + sin a [k]x + (1 - cos a) k k^T`` written out independently of calib."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.cos(angle) * np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * np.outer(k, k)


# --- check_matrix ------------------------------------------------------------------------------


def test_check_matrix_accepts_a_rotation_and_returns_float64():
    R = check_matrix([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert R.dtype == np.float64 and R.shape == (3, 3)


@pytest.mark.parametrize(
    "bad",
    [np.diag([1.0, 1.0, -1.0]), np.diag([1.0, 1.0, 1.01]), np.ones((3, 3))],
    ids=["reflection", "scaled-axis", "singular"],
)
def test_check_matrix_rejects_non_rotations(bad):
    with pytest.raises(ValueError, match=r"R_test must be a rotation matrix \(\|R\^T R - I\| <= 1e-06, det > 0\), "
                                         r"got one with"):
        check_matrix(bad, "R_test")


def test_check_matrix_rejects_wrong_shape_and_names_it():
    with pytest.raises(ValueError, match=r"R_test must be an array of shape \(3, 3\), got shape \(2, 2\)"):
        check_matrix(np.eye(2), "R_test")


# --- cross_matrix ------------------------------------------------------------------------------


def test_cross_matrix_is_the_cross_product_and_skew():
    """``[v]x w == v x w`` to 1e-12 (relative to |v||w| ~ 1) over seeded random vectors."""
    rng = np.random.default_rng(11)
    for _ in range(100):
        v, w = rng.normal(size=3), rng.normal(size=3)
        K = cross_matrix(v)
        np.testing.assert_allclose(K @ w, np.cross(v, w), atol=1e-12, err_msg="[v]x w != v x w")
        np.testing.assert_array_equal(K, -K.T, err_msg="[v]x is not skew-symmetric")


# --- Rodrigues vectors -------------------------------------------------------------------------


def test_matrix_from_rotvec_matches_the_closed_form():
    """Entries agree with the reference Rodrigues formula to 1e-12 for angles in (0, pi)."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        axis, angle = _random_axis(rng), rng.uniform(1e-3, np.pi - 1e-3)
        R = matrix_from_rotvec(axis * angle)
        np.testing.assert_allclose(R, _rodrigues_reference(axis, angle), atol=1e-12,
                                   err_msg=f"angle {angle:.6f} rad")
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_matrix_from_rotvec_of_zero_is_identity():
    np.testing.assert_array_equal(matrix_from_rotvec(np.zeros(3)), np.eye(3))


def test_matrix_from_rotvec_quarter_turn_about_z():
    np.testing.assert_allclose(matrix_from_rotvec([0, 0, np.pi / 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


def test_rotvec_round_trip_generic_angles():
    """rotvec -> R -> rotvec returns the same vector to 1e-10 rad for angles in [1e-3, pi - 1e-2].

    Measured worst over these 500 draws: 9.9e-13 rad, at the top of the range where ``arccos``
    of the trace loses digits (see the near-pi tests).
    """
    rng = np.random.default_rng(2)
    for _ in range(500):
        r = _random_axis(rng) * rng.uniform(1e-3, np.pi - 1e-2)
        r2 = rotvec_from_matrix(matrix_from_rotvec(r))
        assert np.abs(r2 - r).max() < 1e-10, f"rotvec {r} came back as {r2} (error {np.abs(r2 - r).max():.2e} rad)"


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 2e-6, 1e-5, 1e-4])
def test_rotvec_round_trip_near_zero(angle):
    """Small angles, both sides of the 1e-6 series switch in rotvec_from_matrix and of the 1e-8
    switch in matrix_from_rotvec: the vector comes back to 1e-15 rad absolute (measured <= 2e-21).
    """
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = _random_axis(rng) * angle
        R = matrix_from_rotvec(r)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        r2 = rotvec_from_matrix(R)
        assert np.abs(r2 - r).max() < 1e-15, f"angle {angle} rad: rotvec error {np.abs(r2 - r).max():.2e} rad"


@pytest.mark.parametrize("gap", [0.0, 1e-9, 1e-6, 5e-5, 9.9e-5, 1.01e-4, 1e-3, 1e-2, 3e-2, 0.1])
def test_rotvec_round_trip_near_pi(gap):
    """R -> rotvec -> R to 1e-9 and |rotvec| = pi - gap to 1e-9 for angles near pi.

    An atan2 angle (of |skew part| and trace) and, within 1e-3 of pi, the axis from the
    symmetric part of R reach ~1e-15 here (the former arccos angle lost ~eps / gap^2), so 1e-9
    is a loose float64 bound, not a modelling tolerance.
    """
    rng = np.random.default_rng(5)
    for _ in range(50):
        R = matrix_from_rotvec(_random_axis(rng) * (np.pi - gap))
        r2 = rotvec_from_matrix(R)
        err = np.abs(matrix_from_rotvec(r2) - R).max()
        assert err < 1e-9, f"pi - {gap}: |R(rotvec(R)) - R| = {err:.2e}"
        assert abs(np.linalg.norm(r2) - (np.pi - gap)) < 1e-9


def test_rotvec_at_exactly_pi_is_a_half_turn_about_the_axis():
    """A half turn about x: the returned vector is +-pi x to 1e-6 rad (limit of arccos at -1)."""
    R = np.diag([1.0, -1.0, -1.0])
    r = rotvec_from_matrix(R)
    assert abs(abs(r[0]) - np.pi) < 1e-6 and np.abs(r[1:]).max() < 1e-6, f"got {r} rad"
    np.testing.assert_allclose(matrix_from_rotvec(r), R, atol=1e-6)


# --- the paper's Euler convention --------------------------------------------------------------


def test_euler_paper_is_rz_ry_rx():
    """``R = Rz(phi) Ry(theta) Rx(psi)``: each single-axis case is the textbook matrix."""
    a = 0.3
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(matrix_from_euler_paper(a, 0, 0), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(matrix_from_euler_paper(0, a, 0), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(matrix_from_euler_paper(0, 0, a), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    R = matrix_from_euler_paper(0.1, 0.2, 0.3)
    np.testing.assert_allclose(R, matrix_from_euler_paper(0, 0, 0.3) @ matrix_from_euler_paper(0, 0.2, 0)
                               @ matrix_from_euler_paper(0.1, 0, 0), atol=1e-15)


def test_euler_paper_stereo_matrix_matches_the_printed_one():
    """Sec. 4.1 prints R1 = Euler(1, 1, 1) rad to 4 decimals."""
    printed = [[0.2919, -0.0721, 0.9537], [0.4546, 0.8877, -0.0721], [-0.8415, 0.4546, 0.2919]]
    np.testing.assert_allclose(matrix_from_euler_paper(1.0, 1.0, 1.0), printed, atol=5.1e-5)


def test_euler_paper_round_trip():
    """angles -> R -> angles to 1e-9 rad for |theta| < pi/2 - 1e-3 (away from gimbal lock)."""
    rng = np.random.default_rng(6)
    for _ in range(500):
        ang = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3),
                        rng.uniform(-np.pi, np.pi)])
        back = euler_paper_from_matrix(matrix_from_euler_paper(*ang))
        assert np.abs(back - ang).max() < 1e-9, f"angles {ang} rad came back as {back} rad"


def test_euler_paper_from_matrix_reproduces_any_rotation():
    """R -> angles -> R to 1e-9 for random rotations (the angles are the canonical branch)."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        R = matrix_from_rotvec(_random_axis(rng) * rng.uniform(0, np.pi))
        psi, theta, phi = euler_paper_from_matrix(R)
        assert -np.pi / 2 <= theta <= np.pi / 2
        err = np.abs(matrix_from_euler_paper(psi, theta, phi) - R).max()
        assert err < 1e-9, f"|R(euler(R)) - R| = {err:.2e}"


# --- rotation_angle_deg ------------------------------------------------------------------------


def test_rotation_angle_deg_of_known_rotations():
    """Angle of ``R_a^T R_b`` equals the drawn angle to 1e-9 deg for angles in [1, 179] deg."""
    rng = np.random.default_rng(8)
    for _ in range(200):
        R_a = matrix_from_rotvec(_random_axis(rng) * rng.uniform(0, np.pi))
        angle_deg = rng.uniform(1.0, 179.0)
        R_b = R_a @ matrix_from_rotvec(_random_axis(rng) * np.radians(angle_deg))
        got = rotation_angle_deg(R_a, R_b)
        assert abs(got - angle_deg) < 1e-9, f"expected {angle_deg:.9f} deg, got {got:.9f} deg"
        assert abs(rotation_angle_deg(R_b, R_a) - got) < 1e-9, "rotation_angle_deg is not symmetric"


def test_rotation_angle_deg_small_angles():
    """Equal rotations give 0 (to 1e-12 deg); small angles are resolved to rounding, 1e-14 deg
    absolute: measured 1.2e-15 deg at 1e-10 deg, 2.3e-15 at 1e-8 deg, 1.0e-15 at 1e-5 deg (the
    matrices' own rounding, ~1e-16 rad). ``arccos`` of the trace, used before, had a sqrt(eps)
    floor near 1 (~1.5e-8 rad = 8.5e-7 deg: 1.2e-6 deg for two equal rotations)."""
    rng = np.random.default_rng(9)
    R = matrix_from_rotvec(rng.normal(size=3))
    assert rotation_angle_deg(R, R) < 1e-12
    for angle_deg in (1e-10, 1e-8, 1e-5, 1e-3, 1e-1):
        R_b = R @ matrix_from_rotvec(_random_axis(rng) * np.radians(angle_deg))
        got = rotation_angle_deg(R, R_b)
        assert abs(got - angle_deg) < 1e-14, f"expected {angle_deg} deg, got {got} deg"


def test_cross_matrix_batched_equals_one_at_a_time():
    """(n, 3) vectors give (n, 3, 3) matrices, each equal to the single-vector result, and
    [v]x w = v x w to 1e-12."""
    rng = np.random.default_rng(9)
    v, w = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    K = cross_matrix(v)
    assert K.shape == (7, 3, 3)
    for k in range(7):
        assert np.array_equal(K[k], cross_matrix(v[k]))
    assert np.abs(np.einsum("nij,nj->ni", K, w) - np.cross(v, w)).max() < 1e-12


def test_exp_and_left_jacobian():
    """exp is matrix_from_rotvec (1e-12, also in the small-angle series below 1e-5 rad), and
    J_l is the left Jacobian: exp(d + h) = exp(J_l h) exp(d) to first order, checked by central
    differences (step 1e-6: truncation ~1e-12, rounding ~1e-10)."""
    rng = np.random.default_rng(11)
    d = np.vstack([rng.normal(size=(5, 3)), 1e-7 * rng.normal(size=(2, 3)), np.zeros((1, 3))])
    R, Jl = exp_and_left_jacobian(d)
    for k in range(d.shape[0]):
        assert np.abs(R[k] - matrix_from_rotvec(d[k])).max() < 1e-12
        for j in range(3):
            h = np.zeros(3)
            h[j] = 1e-6
            dR = (matrix_from_rotvec(d[k] + h) - matrix_from_rotvec(d[k] - h)) / 2e-6
            # exp([J_l h]x) R ~ (I + [J_l h]x) R: d R / d h_j = [J_l e_j]x R
            assert np.abs(dR - cross_matrix(Jl[k][:, j]) @ R[k]).max() < 1e-8


def test_exp_and_left_jacobian_of_one_vector_is_the_batched_one():
    """One vector (3,) gives exp_and_left_jacobian's R and J_l to 1e-14 (rounding: measured
    6.7e-16) at generic angles up to ~2 pi, in the series below 1e-5 rad and on both sides of it,
    at 0 and at a half turn."""
    rng = np.random.default_rng(12)
    d = np.vstack([rng.normal(size=(50, 3)) * 2, 1e-6 * rng.normal(size=(10, 3)), 1e-5 * rng.normal(size=(10, 3)),
                   np.zeros((1, 3)), [[np.pi, 0.0, 0.0]]])
    assert (np.linalg.norm(d, axis=1) < 1e-5).sum() >= 12 and (np.linalg.norm(d[60:70], axis=1) > 1e-5).any()
    R, Jl = exp_and_left_jacobian(d)
    for k, v in enumerate(d):
        R1, Jl1 = exp_and_left_jacobian(v)
        assert R1.shape == Jl1.shape == (3, 3)
        assert np.abs(R1 - R[k]).max() < 1e-14 and np.abs(Jl1 - Jl[k]).max() < 1e-14, f"vector {k}: {v}"
