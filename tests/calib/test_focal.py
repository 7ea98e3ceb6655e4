"""wandcal.calib.focal: Hartley's focal lengths (METHOD.md's corrected factorisation) against ground truth
and against Bougnoux's closed form; epipoles at infinity; the exactly degenerate configuration.

F is built from the true cameras in principal-point-centred pixels (``K~ = diag(f, f, 1)``), so
every noise-free check measures only the formula and float64 rounding.
"""

import numpy as np
import pytest

from wandcal.calib.focal import FocalEstimate, axis_gap_px, epipole_rotation, focal_bougnoux, focal_hartley
from wandcal.calib.fundamental import epipoles
from wandcal.calib.rotations import cross_matrix, matrix_from_euler_paper, matrix_from_rotvec
from wandcal.renders.scenes import look_at_pose

# calibrate_pair's default degeneracy threshold for a 1024 x 768 image: 2 % of the diagonal.
GAP_MIN_PX = 0.02 * np.hypot(1024, 768)


def _F(f_i, f_j, R, t):
    """Unit-norm F of ``X_j = R X_i + t`` in principal-point-centred pixels."""
    F = np.diag([1 / f_j, 1 / f_j, 1.0]) @ cross_matrix(t) @ R @ np.diag([1 / f_i, 1 / f_i, 1.0])
    return F / np.linalg.norm(F)


def _rel_focal_err(est: FocalEstimate, f_i, f_j):
    return max(abs(np.sqrt(est.f2_i) / f_i - 1.0), abs(np.sqrt(est.f2_j) / f_j - 1.0))


def _random_configs(seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        R = matrix_from_rotvec(rng.normal(size=3) * 0.7)
        t = rng.normal(size=3) * 500.0
        f_i, f_j = rng.uniform(400, 2000, 2)
        yield f_i, f_j, R, t


def test_epipole_rotation_puts_the_epipole_on_the_x_axis():
    rng = np.random.default_rng(70)
    for _ in range(50):
        e = rng.normal(size=3)
        T = epipole_rotation(e)
        np.testing.assert_allclose(T @ T.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(T) > 0
        Te = T @ e
        assert abs(Te[1]) < 1e-15 and Te[0] > 0 and Te[2] == e[2]
    np.testing.assert_array_equal(epipole_rotation([0.0, 0.0, 1.0]), np.eye(3))


@pytest.mark.parametrize("f_i, f_j", [(800.0, 800.0), (450.0, 1900.0), (1500.0, 620.0)])
def test_hartley_exact_on_the_paper_stereo_geometry(f_i, f_j):
    """Sec. 4.1's relative pose, any focal pair: f_i, f_j to 1e-9 relative (measured <= 1.4e-13).
    Its axes pass 47 mm apart: axis gap 36-109 px at these f, above GAP_MIN_PX."""
    F = _F(f_i, f_j, matrix_from_euler_paper(1.0, 1.0, 1.0), np.array([-700.0, 100.0, 600.0]))
    est = focal_hartley(F)
    assert _rel_focal_err(est, f_i, f_j) < 1e-9, f"got f = ({est.f_i:.9f}, {est.f_j:.9f}) px, want ({f_i}, {f_j})"
    assert est.axis_gap_px > GAP_MIN_PX


def test_hartley_exact_and_agrees_with_bougnoux_on_200_random_configurations():
    """200 seeded configurations (rotations ~0.7 rad, translations ~500 mm, f 400-2000 px).

    Where the pair is not near-degenerate (axis_gap_px >= GAP_MIN_PX = 25.6 px; 194 of 200):
    - Hartley's f equals the truth to 2e-9 relative. Measured here: median 1.0e-13, worst
      2.7e-10, for the pair whose pixel-unit F has singular values (1, 2.3e-5, 0): both formulas
      combine F's small 1/f^2 block with its large entries, so rounding is amplified there. With
      another seed (0) the worst was 1.15e-9 (singular values 1, 1.4e-6), hence 2e-9: a float64
      conditioning bound, not a modelling tolerance.
    - Hartley's and Bougnoux's f^2 agree to 5e-9 relative (measured worst 1.6e-9, same pair;
      2.3e-9 with seed 0).
    """
    n_used, errs, agree = 0, [], []
    for f_i, f_j, R, t in _random_configs(71, 200):
        F = _F(f_i, f_j, R, t)
        est = focal_hartley(F)
        if est.axis_gap_px < GAP_MIN_PX:
            continue
        n_used += 1
        b_i, b_j = focal_bougnoux(F)
        err = _rel_focal_err(est, f_i, f_j)
        errs.append(err)
        agree.append(max(abs(b_i / est.f2_i - 1), abs(b_j / est.f2_j - 1)))
        assert err < 2e-9, f"f = ({est.f_i:.6f}, {est.f_j:.6f}) px, true ({f_i:.6f}, {f_j:.6f}) px"
        assert agree[-1] < 5e-9, f"Hartley f^2 ({est.f2_i:.6e}, {est.f2_j:.6e}) vs Bougnoux ({b_i:.6e}, {b_j:.6e}) px^2"
    assert n_used >= 180, f"only {n_used} of 200 configurations were away from degeneracy"
    assert np.median(errs) < 1e-11, f"median relative focal error {np.median(errs):.2e}"


def _rot_about_baseline_pair():
    """Baseline along camera i's x axis, camera j rotated about that baseline: the baseline is
    parallel to both image planes, so both epipoles are at infinity (e^_3 = 0), while the
    optical axes are skew (non-degenerate)."""
    return matrix_from_rotvec([0.4, 0.0, 0.0]), np.array([500.0, 0.0, 0.0])


def _t_z_zero_pair():
    """``t_z = 0``: camera i's centre lies in camera j's principal plane, so e_j is at infinity
    while e_i is finite."""
    return matrix_from_rotvec([0.3, 0.5, -0.2]), np.array([300.0, -400.0, 0.0])


@pytest.mark.parametrize("make, infinite", [(_rot_about_baseline_pair, (True, True)), (_t_z_zero_pair, (False, True))])
def test_epipole_at_infinity_still_works(make, infinite):
    """An epipole at infinity (e^_3 = 0 to 1e-12) must not break the formula: f to 1e-9
    relative (measured <= 5.4e-14; no division by e^_3)."""
    R, t = make()
    f_i, f_j = 700.0, 1100.0
    F = _F(f_i, f_j, R, t)
    for e, inf in zip(epipoles(F), infinite):
        assert (abs(e[2]) < 1e-12) == inf, f"epipole {e}: expected at infinity = {inf}"
    est = focal_hartley(F)
    assert np.isfinite(est.f2_i) and np.isfinite(est.f2_j)
    assert _rel_focal_err(est, f_i, f_j) < 1e-9, f"got f = ({est.f_i}, {est.f_j}) px, want ({f_i}, {f_j})"
    assert est.axis_gap_px > GAP_MIN_PX


def _aimed_pair(seed):
    """Two cameras aimed at one point: the optical axes meet exactly."""
    rng = np.random.default_rng(seed)
    target = rng.normal(size=3) * 100.0
    c_i, c_j = rng.normal(size=3) * 1000.0, rng.normal(size=3) * 1000.0
    rel = look_at_pose(c_i, target).inverse().then(look_at_pose(c_j, target))
    return rel.R, rel.t


def _translated_pair(seed):
    """Pure translation parallel to the image plane (R = I): the optical axes are parallel,
    hence coplanar, which is the same degeneracy (meeting at infinity)."""
    return np.eye(3), np.array([400.0, -250.0, 0.0])


@pytest.mark.parametrize("make, seed", [(_aimed_pair, 0), (_aimed_pair, 1), (_aimed_pair, 2), (_aimed_pair, 3),
                                        (_translated_pair, 0)])
def test_exactly_degenerate_pair_is_detected_and_unusable(make, seed):
    """Coplanar optical axes: axis_gap_px ~ 0 (< 1e-9 px; measured <= 3e-14 px) and the
    formula is 0/0, so each f^2 is rounding noise: under relative changes of F's entries of
    1e-12, the values are non-finite, <= 0, or scatter by more than 10 %. Measured on 8 such
    changes: f^2 between -1954 and 1552 px^2 for the aimed pairs (true 6.4e5 and 8.1e5), NaN
    or -1e32 for parallel axes. (The exact F's own values once happened to land 2 % from the
    truth with another numpy build, which is why this test no longer looks at them alone; the
    calibration rejects such pairs by their axis gap, wandcal.calib.pairwise.)"""
    R, t = make(seed)
    f_i, f_j = 800.0, 900.0
    F = _F(f_i, f_j, R, t)
    est = focal_hartley(F)
    assert est.axis_gap_px < 1e-9, f"axis gap {est.axis_gap_px:.2e} px for meeting axes"
    assert axis_gap_px(F) == est.axis_gap_px
    rng = np.random.default_rng(seed)
    changed = [focal_hartley(F * (1.0 + 1e-12 * rng.standard_normal((3, 3)))) for _ in range(8)]
    for name, values in (("f_i", [e.f2_i for e in changed]), ("f_j", [e.f2_j for e in changed])):
        v = np.array(values)
        stable = np.isfinite(v).all() and (v > 0).all() and v.max() < 1.1 * v.min()
        assert not stable, f"{name}^2 = {v} px^2: stable on a degenerate pair"


def test_focal_estimate_properties():
    est = FocalEstimate(640000.0, -1.0, 3.0)
    assert est.f_i == 800.0 and np.isnan(est.f_j)


def test_the_other_focal_from_one_known_even_where_hartley_is_degenerate():
    """focal_given_other: exact F of 200 random configurations and of an aimed pair (optical axes
    meeting: Hartley degenerate), one focal given, the other recovered to 1e-6 relative (the
    bounded search stops at 1e-6 in log f; measured worst 4.1e-7), its E's singular values equal
    to 1e-6; either camera may be the known one. Bad arguments raise ValueError."""
    from wandcal.calib.focal import focal_given_other

    cases = list(_random_configs(11, 200))
    aimed_i = look_at_pose(np.array([3000.0, 0.0, 500.0]), np.zeros(3))  # both aimed at the origin
    aimed_j = look_at_pose(np.array([0.0, 3000.0, 500.0]), np.zeros(3))
    j_from_i = aimed_i.inverse().then(aimed_j)
    cases.append((900.0, 1300.0, j_from_i.R, j_from_i.t))
    assert axis_gap_px(_F(900.0, 1300.0, j_from_i.R, j_from_i.t)) < 1e-6 * 900.0
    worst = 0.0
    for f_i, f_j, R, t in cases:
        F = _F(f_i, f_j, R, t)
        g_j, ratio_j = focal_given_other(F, f_i, "i", (200.0, 4000.0))
        g_i, ratio_i = focal_given_other(F, f_j, "j", (200.0, 4000.0))
        worst = max(worst, abs(g_j / f_j - 1.0), abs(g_i / f_i - 1.0))
        assert ratio_i > 1 - 1e-6 and ratio_j > 1 - 1e-6
    assert worst < 1e-6, worst
    with pytest.raises(ValueError, match="known"):
        focal_given_other(F, 900.0, "k", (200.0, 4000.0))
    with pytest.raises(ValueError, match="f_range"):
        focal_given_other(F, 900.0, "i", (4000.0, 200.0))
