"""wandcal.calib.camera: the wand's geometry, intrinsics validation, pose algebra, rig re-framing.

All checks are noise-free algebra; tolerances are float64 rounding on mm-scale values.
"""

import numpy as np
import pytest

from wandcal.calib.camera import Camera, CameraSpec, Intrinsics, Pose, Rig, Wand
from wandcal.calib.projection import project
from wandcal.calib.rotations import matrix_from_rotvec


def _random_pose(rng, t_scale_mm=1000.0):
    return Pose(matrix_from_rotvec(rng.normal(size=3)), rng.normal(size=3) * t_scale_mm)


# --- Wand --------------------------------------------------------------------------------------


def test_wand_lengths_and_b_fraction():
    w = Wand(70.0, 140.0)
    assert w.ac_mm == 210.0
    assert abs(w.b_fraction - 1.0 / 3.0) < 1e-15


def test_wand_markers_geometry():
    """A, B, C are collinear, |AB| = L1, |BC| = L2 to 1e-9 mm, centred on the A->C midpoint,
    along the normalised direction (a non-unit direction must not change the lengths)."""
    rng = np.random.default_rng(20)
    w = Wand(70.0, 140.0)
    for _ in range(100):
        c = rng.uniform(-2000, 2000, 3)
        d = rng.normal(size=3) * rng.uniform(0.1, 10.0)
        A, B, C = w.markers(c, d)
        assert abs(np.linalg.norm(B - A) - 70.0) < 1e-9, f"|AB| = {np.linalg.norm(B - A)} mm"
        assert abs(np.linalg.norm(C - B) - 140.0) < 1e-9, f"|BC| = {np.linalg.norm(C - B)} mm"
        np.testing.assert_allclose(0.5 * (A + C), c, atol=1e-9, err_msg="A->C midpoint (mm)")
        u = d / np.linalg.norm(d)
        np.testing.assert_allclose((C - A) / 210.0, u, atol=1e-12, err_msg="wand direction")
        assert np.linalg.norm(np.cross(B - A, C - A)) < 1e-9, "markers not collinear"


@pytest.mark.parametrize("ab, bc", [(0.0, 140.0), (70.0, -1.0), (np.nan, 140.0), ("x", 140.0), ("70", 140.0),
                                     (70.0, True)])
def test_wand_rejects_non_positive_lengths(ab, bc):
    with pytest.raises(ValueError, match=r"wand \|(AB|BC)\| \(mm\) must be a positive number"):
        Wand(ab, bc)


def test_two_marker_wand_has_its_ends_only():
    """A 2-marker wand: ends A and C |AC| apart (to 1e-9 mm), no B (NaN in the A, B, C layout);
    its markers, their slots and offsets; the 3-marker wand's properties for comparison."""
    w2, w3 = Wand.two_marker(289.6), Wand(70.0, 140.0)
    assert (w2.ab_mm, w2.bc_mm, w2.ac_mm, w2.b_fraction) == (None, None, 289.6, None)
    assert (w2.n_markers, w2.marker_names, w2.marker_index, w2.kind) == (2, ("A", "C"), (0, 2), "wand-2")
    assert (w3.n_markers, w3.marker_names, w3.marker_index, w3.kind) == (3, ("A", "B", "C"), (0, 1, 2), "wand-3")
    np.testing.assert_array_equal(w2.offsets_mm, [-144.8, 144.8])
    np.testing.assert_array_equal(w3.offsets_mm, [-105.0, -35.0, 105.0])
    assert repr(w2) == "Wand.two_marker(289.6)" and repr(w3) == "Wand(70.0, 140.0)"
    rng = np.random.default_rng(21)
    for _ in range(20):
        c, d = rng.uniform(-2000, 2000, 3), rng.normal(size=3) * rng.uniform(0.1, 10.0)
        A, B, C = w2.markers(c, d)
        assert np.all(np.isnan(B)), "a 2-marker wand has no B"
        assert abs(np.linalg.norm(C - A) - 289.6) < 1e-9
        np.testing.assert_allclose(0.5 * (A + C), c, atol=1e-9)
        # the ends are those of the 3-marker wand of the same length, to the bit
        np.testing.assert_array_equal(Wand.two_marker(210.0).markers(c, d)[[0, 2]], w3.markers(c, d)[[0, 2]])
    u = rng.normal(size=(5, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    batch = w3.marker_points(np.zeros((5, 3)), u)
    assert batch.shape == (5, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(batch[:, 2] - batch[:, 0], axis=1), 210.0, atol=1e-12)


def test_wand_fields_round_trip_and_refusals():
    """Every field given (as a cache rebuilds a wand) gives the same wand; a |AC| that is not
    |AB| + |BC|, a lone |AB|, or a missing length are refused in the checks' message style."""
    assert Wand(70.0, 140.0, 210.0).ac_mm == 210.0 and Wand(None, None, 289.6).n_markers == 2
    with pytest.raises(ValueError, match=r"wand \|AC\| \(mm\) must be \|AB\| \+ \|BC\| = 210 on a 3-marker wand, "
                                         r"got 200.0 \(float\)"):
        Wand(70.0, 140.0, 200.0)
    with pytest.raises(ValueError, match=r"wand \|BC\| \(mm\) must be a positive number, got None \(NoneType\)"):
        Wand(70.0, None)
    for bad in (None, 0.0, -3.0, float("nan"), "289.6", True):
        with pytest.raises(ValueError, match=r"wand length \|AC\| \(mm\) must be a positive number, got "):
            Wand.two_marker(bad)


# --- Intrinsics --------------------------------------------------------------------------------


def test_intrinsics_from_focal_centres_the_principal_point():
    intr = Intrinsics.from_focal(800.0, 1024, 768)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (800.0, 800.0, 511.5, 383.5)
    np.testing.assert_array_equal(intr.dist, np.zeros(5))
    np.testing.assert_array_equal(intr.K, [[800, 0, 511.5], [0, 800, 383.5], [0, 0, 1]])
    assert intr.f_px == 800.0


def test_intrinsics_from_K_round_trip_and_dist():
    K = np.array([[812.5, 0.0, 500.25], [0.0, 790.0, 380.75], [0.0, 0.0, 1.0]])
    dist = [0.1, -0.05, 1e-3, -2e-3, 0.01]
    intr = Intrinsics.from_K(K, dist)
    np.testing.assert_array_equal(intr.K, K)
    np.testing.assert_array_equal(intr.dist, dist)
    assert intr.f_px == 0.5 * (812.5 + 790.0)
    assert not intr.dist.flags.writeable, "dist must be frozen"


@pytest.mark.parametrize("K", [
    [[800, 1, 500], [0, 800, 380], [0, 0, 1]],  # skew
    [[800, 0, 500], [0, 800, 380], [0, 0, 2]],  # not normalised
    [[800, 0, 500], [0.5, 800, 380], [0, 0, 1]],
])
def test_intrinsics_from_K_rejects_non_pinhole(K):
    with pytest.raises(ValueError, match=r"K must be \[\[fx,0,cx\],\[0,fy,cy\],\[0,0,1\]\]"):
        Intrinsics.from_K(K)


@pytest.mark.parametrize("kwargs, match", [
    (dict(fx=0.0, fy=800, cx=0, cy=0), "fx must be a positive number"),
    (dict(fx=800, fy=-1.0, cx=0, cy=0), "fy must be a positive number"),
    (dict(fx=800, fy=800, cx=np.inf, cy=0), r"cx must be a finite number, got inf \(float\)"),
    (dict(fx=800, fy=800, cx=0, cy=np.nan), r"cy must be a finite number, got nan \(float\)"),
    (dict(fx=800, fy=800, cx="0", cy=0), r"cx must be a finite number, got '0' \(str\)"),
    (dict(fx=800, fy=800, cx=0, cy=0, dist=np.zeros(4)), r"dist must be an array of shape \(5\), got shape \(4,\)"),
    (dict(fx=800, fy=800, cx=0, cy=0, dist=[np.nan, 0, 0, 0, 0]), "dist must be finite"),
])
def test_intrinsics_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Intrinsics(**kwargs)


# --- Pose --------------------------------------------------------------------------------------


def test_pose_inverse_then_center_apply():
    """inverse, then, center and apply agree with explicit matrix algebra to 1e-9 mm."""
    rng = np.random.default_rng(21)
    for _ in range(100):
        a, b = _random_pose(rng), _random_pose(rng)
        X = rng.uniform(-3000, 3000, (20, 3))
        np.testing.assert_allclose(a.apply(X), X @ a.R.T + a.t, atol=1e-9)
        np.testing.assert_allclose(a.inverse().apply(a.apply(X)), X, atol=1e-9, err_msg="inverse (mm)")
        np.testing.assert_allclose(a.then(b).apply(X), b.apply(a.apply(X)), atol=1e-9, err_msg="then (mm)")
        np.testing.assert_allclose(a.apply(a.center[None]), np.zeros((1, 3)), atol=1e-9,
                                   err_msg="the camera centre must map to the camera origin (mm)")
        np.testing.assert_allclose(a.center, a.inverse().t, atol=1e-9)
        ident = a.then(a.inverse())
        np.testing.assert_allclose(ident.R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(ident.t, 0.0, atol=1e-9)
        np.testing.assert_allclose(a.P, np.hstack([a.R, a.t[:, None]]), atol=0)


def test_pose_is_frozen_and_validated():
    p = Pose.identity()
    assert not p.R.flags.writeable and not p.t.flags.writeable
    with pytest.raises(ValueError, match="R must be a rotation matrix"):
        Pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match=r"t must be an array of shape \(3\)"):
        Pose(np.eye(3), np.zeros(2))


# --- CameraSpec, Camera, Rig -------------------------------------------------------------------


@pytest.mark.parametrize("w, h", [(0, 768), (1024, -1), (1024.0, 768), (True, 768)])
def test_camera_spec_rejects_bad_sizes(w, h):
    with pytest.raises(ValueError, match=r"camera c0: (width|height) must be a positive integer, got"):
        CameraSpec("c0", w, h)


def test_rig_rejects_duplicate_names_and_reports_missing_camera():
    intr = Intrinsics.from_focal(800, 1024, 768)
    cam = Camera("c0", 1024, 768, intr, Pose.identity())
    with pytest.raises(ValueError, match="camera names must be unique"):
        Rig((cam, cam), "camera:c0")
    with pytest.raises(KeyError, match="no camera 'c9' in rig"):
        Rig((cam,), "camera:c0")["c9"]


def test_rig_transformed_keeps_projections_invariant():
    """Re-expressing the rig in a new world frame and the points with it leaves every pixel
    unchanged (to 1e-9 px) and moves each camera centre by the same transform (1e-9 mm)."""
    rng = np.random.default_rng(22)
    cams = []
    for k in range(4):
        intr = Intrinsics(rng.uniform(600, 1200), rng.uniform(600, 1200), 511.5, 383.5,
                          [rng.uniform(-0.2, 0.2), rng.uniform(-0.05, 0.05), 1e-3, -1e-3, 0.0])
        cams.append(Camera(f"c{k}", 1024, 768, intr, _random_pose(rng)))
    rig = Rig(tuple(cams), "camera:c0")
    world_from_new = _random_pose(rng)
    new = rig.transformed(world_from_new, "origin")
    assert new.world_frame == "origin" and new.names == rig.names
    X_new = rng.uniform(-2000, 2000, (50, 3))
    X_old = world_from_new.apply(X_new)
    for old_cam, new_cam in zip(rig.cameras, new.cameras):
        uv_old, z_old = project(X_old, old_cam)
        uv_new, z_new = project(X_new, new_cam)
        np.testing.assert_allclose(uv_new, uv_old, atol=1e-9, err_msg=f"{old_cam.name}: pixels moved (px)")
        np.testing.assert_allclose(z_new, z_old, atol=1e-9, err_msg=f"{old_cam.name}: depth changed (mm)")
        np.testing.assert_allclose(world_from_new.apply(new_cam.pose.center[None])[0], old_cam.pose.center,
                                   atol=1e-9, err_msg=f"{old_cam.name}: centre (mm)")
        assert new_cam.intrinsics is old_cam.intrinsics


def test_led_is_one_marker_without_length():
    led = Wand.led()
    assert (led.n_markers, led.marker_names, led.marker_index, led.kind) == (1, ("A",), (0,), "led")
    assert led.ac_mm is None and led.b_fraction is None and repr(led) == "Wand.led()"
    centers = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    pts = led.marker_points(centers, np.zeros((2, 3)))
    assert pts.shape == (2, 3, 3) and np.array_equal(pts[:, 0], centers) and np.isnan(pts[:, 1:]).all()
    with pytest.raises(ValueError, match="single LED"):
        Wand(None, None, 100.0, is_led=True)
    assert Wand(70.0, 140.0).n_markers == 3 and Wand.two_marker(200.0).kind == "wand-2"
