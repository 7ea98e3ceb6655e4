"""OpenCV's fisheye model in wandcal.calib.projection (and the pinhole model's inverse over a wide
image): against cv2.fisheye, round trips over whole images, and the refusal where no inverse exists."""

import cv2
import numpy as np
import pytest

from wandcal.calib.camera import Intrinsics, Pose
from wandcal.calib.projection import (
    distort_normalized,
    fisheye_inverse_limit,
    normalize_pixels,
    project_points,
    undistort_normalized,
)
from wandcal.calib.rotations import matrix_from_rotvec

W, H = 1280, 800

# A 170 degree-class fisheye (diagonal; ~150 degrees horizontal) on 1280 x 800: the corners are at
# theta = 85.3 degrees, theta_d = 1.59 rad (beyond the pi / 2 that cv2.fisheye.undistortPoints clamps to).
FISHEYE = Intrinsics(475.0, 475.5, (W - 1) / 2 + 3.0, (H - 1) / 2 - 2.0, [0.05, -0.01, 0.002, -0.0005], "fisheye")
# A 110 degree (horizontal; 119 diagonal) pinhole lens with strong barrel distortion; k2 = 0.2 |k1| as the
# renderer's presets take it (with k1 = -0.25 alone the model folds before 110 degrees: r (1 + k1 r^2)
# peaks at r = 1.15, 98 degrees), small tangential terms.
WIDE_PINHOLE = Intrinsics(642.0, 642.0, (W - 1) / 2 + 1.5, (H - 1) / 2 - 1.0, [-0.25, 0.05, 0.001, -0.0008, 0.0])


def _image_grid(n_u=161, n_v=101) -> np.ndarray:
    """Pixels covering the whole image, its outer edges (-0.5, W - 0.5) and corners included."""
    u, v = np.meshgrid(np.linspace(-0.5, W - 0.5, n_u), np.linspace(-0.5, H - 0.5, n_v))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def _random_fisheye(rng) -> np.ndarray:
    return np.array([rng.uniform(-0.05, 0.1), rng.uniform(-0.03, 0.03), rng.uniform(-0.005, 0.005),
                     rng.uniform(-0.001, 0.001)])


def test_intrinsics_model_and_dist_length():
    assert Intrinsics(800, 800, 1, 2).model == "pinhole"
    assert Intrinsics(800, 800, 1, 2).dist.shape == (5,)
    fe = Intrinsics(800, 800, 1, 2, model="fisheye")
    assert fe.is_fisheye and fe.dist.shape == (4,) and not np.any(fe.dist)
    assert Intrinsics.from_K(fe.K, [0.1, 0, 0, 0], "fisheye").dist.tolist() == [0.1, 0, 0, 0]
    with pytest.raises(ValueError, match=r"fisheye dist \(k1, k2, k3, k4\) must be an array of shape \(4\), got "
                                         r"shape \(5,\)"):
        Intrinsics(800, 800, 1, 2, np.zeros(5), "fisheye")
    with pytest.raises(ValueError, match=r"model must be one of pinhole, fisheye, got 'kb'"):
        Intrinsics(800, 800, 1, 2, model="kb")


def test_fisheye_projection_matches_opencv():
    """Pixels equal cv2.fisheye.projectPoints to 1e-9 px over 30 seeded
    random cameras and fisheye coefficients, 200 points each up to 80 degrees off the axis (measured
    worst 7e-13 px)."""
    rng = np.random.default_rng(160)
    for trial in range(30):
        k = _random_fisheye(rng)
        intr = Intrinsics(rng.uniform(300, 900), rng.uniform(300, 900), rng.uniform(600, 680), rng.uniform(360, 440),
                          k, "fisheye")
        rvec = rng.normal(size=3)
        pose = Pose(matrix_from_rotvec(rvec), rng.uniform(-100, 100, 3))
        theta, phi = rng.uniform(0, np.radians(80), 200), rng.uniform(-np.pi, np.pi, 200)
        rays = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        Xc = rays * rng.uniform(200, 5000, (200, 1))
        X = (Xc - pose.t) @ pose.R  # world points whose camera coordinates are Xc
        uv, depth = project_points(X, intr, pose)
        assert np.all(depth > 0)
        ref, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), rvec, pose.t, intr.K, k)
        err = np.abs(uv - ref[:, 0]).max()
        assert err < 1e-9, f"trial {trial}: |uv - cv2.fisheye| = {err:.2e} px"


def test_fisheye_undistortion_matches_opencv():
    """Undistorted normalised points equal cv2.fisheye.undistortPoints (run to convergence: 100
    Newton steps, eps 1e-15) to 1e-9 px once scaled by the focal length (measured worst 2e-11 px),
    on 30 seeded random cameras, pixels of rays up to 80 degrees off the axis (nearer 90 degrees
    tan(theta) amplifies any difference without bound) with theta_d < pi / 2 (OpenCV clamps theta_d
    to pi / 2, and its unguarded Newton steps can fail to converge near 90 degrees: it then answers
    -1e6)."""
    rng = np.random.default_rng(161)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    for trial in range(30):
        k = _random_fisheye(rng)
        f = rng.uniform(300, 900)
        intr = Intrinsics(f, f * rng.uniform(0.99, 1.01), rng.uniform(600, 680), rng.uniform(360, 440), k, "fisheye")
        theta = rng.uniform(0, np.radians(80), 400)
        theta_d = theta * (1 + theta ** 2 * (k[0] + theta ** 2 * (k[1] + theta ** 2 * (k[2] + theta ** 2 * k[3]))))
        theta_d = theta_d[theta_d < np.pi / 2]
        assert theta_d.size > 100
        phi = rng.uniform(-np.pi, np.pi, theta_d.size)
        uv = np.column_stack([intr.fx * theta_d * np.cos(phi) + intr.cx, intr.fy * theta_d * np.sin(phi) + intr.cy])
        xy = normalize_pixels(uv, intr)
        ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), intr.K, k, criteria=criteria)[:, 0]
        err = f * np.abs(xy - ref).max()
        assert err < 1e-9, f"trial {trial}: f |xy - cv2.fisheye| = {err:.2e} px"


@pytest.mark.parametrize("intr", [FISHEYE, WIDE_PINHOLE], ids=["fisheye", "wide-pinhole"])
def test_round_trip_over_the_whole_image(intr):
    """pixel -> normalize_pixels -> project_points is the pixel again to 1e-9 px on a 161 x 101 grid
    over the whole 1280 x 800 image, corners included (measured worst: fisheye 4.6e-13 px, wide
    pinhole 6.2e-12 px; before Newton refined the pinhole's fixed-point iteration it was 3e-6 px)."""
    uv = _image_grid()
    xy = normalize_pixels(uv, intr)
    assert np.all(np.isfinite(xy))
    back, depth = project_points(np.column_stack([xy, np.ones(len(xy))]) * 1000.0, intr, Pose.identity())
    err = np.abs(back - uv).max()
    assert err < 1e-9, f"{intr.model}: round trip {err:.2e} px"
    theta = np.degrees(np.arctan(np.hypot(xy[:, 0], xy[:, 1])))
    assert theta.max() > (85.0 if intr.is_fisheye else 59.0)  # the lens is as wide as described (half-diagonal)


@pytest.mark.parametrize("intr", [FISHEYE, WIDE_PINHOLE], ids=["fisheye", "wide-pinhole"])
def test_round_trip_from_normalised_points(intr):
    """distort then undistort is the identity to 1e-12 in normalised units (1e-9 px at 1000 px)
    for seeded random points out to the image's corners."""
    rng = np.random.default_rng(162)
    xy_corner = normalize_pixels(np.array([[-0.5, -0.5]]), intr)[0]
    r = np.hypot(*xy_corner) * np.sqrt(rng.uniform(0, 1, 2000))
    phi = rng.uniform(-np.pi, np.pi, 2000)
    xy = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    back = undistort_normalized(distort_normalized(xy, intr.dist, intr.model), intr.dist, model=intr.model)
    # the bound is relative to r (tan theta is steep near 90 degrees): 1e-12 of (1 + r^2)
    assert np.all(np.abs(back - xy) <= 1e-12 * (1.0 + r[:, None] ** 2))


def test_fisheye_on_axis_and_nan():
    k = FISHEYE.dist
    assert np.array_equal(distort_normalized(np.zeros((1, 2)), k, "fisheye"), np.zeros((1, 2)))
    assert np.array_equal(undistort_normalized(np.zeros((1, 2)), k, model="fisheye"), np.zeros((1, 2)))
    out = normalize_pixels(np.array([[np.nan, 3.0], [FISHEYE.cx, FISHEYE.cy]]), FISHEYE)
    assert np.all(np.isnan(out[0])) and np.allclose(out[1], 0.0)
    assert normalize_pixels(np.array([100.0, 200.0]), FISHEYE).shape == (2,)


def test_fisheye_inverse_limit():
    """theta_max is the first root of d theta_d / d theta, or pi / 2 where there is none below it."""
    assert fisheye_inverse_limit(np.zeros(4)) == (np.pi / 2, np.pi / 2)
    # k1 = -0.2 alone: 1 - 0.6 theta^2 = 0 at theta = sqrt(1 / 0.6) = 1.29 rad
    theta_max, theta_d_max = fisheye_inverse_limit([-0.2, 0, 0, 0])
    assert theta_max == pytest.approx(np.sqrt(1 / 0.6), rel=1e-12)
    assert theta_d_max == pytest.approx(theta_max * (1 - 0.2 * theta_max ** 2), rel=1e-12)
    assert fisheye_inverse_limit(FISHEYE.dist)[0] == np.pi / 2  # monotonic to 90 degrees


def test_fisheye_refuses_where_no_inverse_exists():
    """A fisheye whose theta_d folds back (k1 = -0.2: it peaks at theta = 1.29 rad, 74 degrees) has no
    undistorted point beyond the peak's radius: NaN there, never a guess; just inside it the
    inverse is exact; and every pixel past the pi / 2 radius of a monotonic lens is NaN too."""
    k = np.array([-0.2, 0.0, 0.0, 0.0])
    theta_max, theta_d_max = fisheye_inverse_limit(k)
    inside = np.array([[theta_d_max * (1 - 1e-6), 0.0], [0.0, 0.5 * theta_d_max]])
    xy = undistort_normalized(inside, k, model="fisheye")
    assert np.all(np.isfinite(xy))
    assert np.all(np.arctan(np.hypot(xy[:, 0], xy[:, 1])) < theta_max)
    assert np.abs(distort_normalized(xy, k, "fisheye") - inside).max() < 1e-12
    outside = np.array([[theta_d_max, 0.0], [0.0, theta_d_max * 1.01], [3.0, 4.0]])
    assert np.all(np.isnan(undistort_normalized(outside, k, model="fisheye")))
    # a monotonic lens: theta_d(pi / 2) = 1.687 for FISHEYE's k; a larger radius is behind the image plane
    _, limit = fisheye_inverse_limit(FISHEYE.dist)
    uv = np.array([[FISHEYE.cx + FISHEYE.fx * limit * 1.0001, FISHEYE.cy]])
    assert np.all(np.isnan(normalize_pixels(uv, FISHEYE)))


def test_unknown_model_is_refused_by_the_functions():
    with pytest.raises(ValueError, match="model must be one of pinhole, fisheye, got 'kb'"):
        distort_normalized(np.zeros((1, 2)), np.zeros(4), "kb")
    with pytest.raises(ValueError, match="fisheye dist must be the 4 terms"):
        undistort_normalized(np.zeros((1, 2)), np.zeros(5), model="fisheye")


def test_pinhole_refinement_keeps_converged_points_bit_for_bit():
    """Mild distortion, where 20 fixed-point iterations already converge: the Newton refinement
    leaves the result exactly as before (existing runs keep their numbers)."""
    rng = np.random.default_rng(163)
    dist = np.array([-0.08, 0.016, 0.0005, -0.0003, 0.0])
    xy_d = rng.uniform(-0.4, 0.4, (500, 2))
    k1, k2, p1, p2, k3 = dist
    xy = xy_d.copy()
    for _ in range(20):  # the fixed-point iteration alone, as undistort_normalized had it
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        xy = np.stack([(xy_d[:, 0] - dx) / radial, (xy_d[:, 1] - dy) / radial], axis=-1)
    assert np.array_equal(undistort_normalized(xy_d, dist), xy)


def _look_at(center, target) -> Pose:
    """World to camera for a camera at ``center`` whose optical axis (z) points at ``target``, y down."""
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return Pose(R, -R @ np.asarray(center, float))


def test_the_start_takes_known_fisheye_cameras():
    """calibrate_pair with both cameras' fisheye intrinsics known undistorts through
    normalize_pixels, which dispatches on the model: 569 noise-free wand samples seen up to 75
    degrees off the axes (a tenth of the markers beyond 50) give the relative pose exactly (R to
    1e-9, t to 1e-9 relative; measured 5e-16 and 1e-15) -- the start needs nothing else for a
    fisheye camera."""
    from wandcal.calib.camera import CameraSpec, Wand
    from wandcal.calib.pairwise import calibrate_pair

    wand = Wand(70.0, 140.0)
    target = np.array([0.0, 0.0, 800.0])
    poses = [_look_at(np.array([-500.0, -900.0, 1200.0]), target), _look_at(np.array([600.0, -850.0, 1000.0]), target)]
    rng = np.random.default_rng(164)
    centres = rng.uniform([-1200, -500, 100], [1200, 1200, 1500], (600, 3))
    d = rng.normal(size=(600, 3))
    markers = wand.marker_points(centres, d / np.linalg.norm(d, axis=1, keepdims=True))  # (n, 3, 3)
    uv, ok = [], np.ones(600, dtype=bool)
    for pose in poses:
        p, depth = project_points(markers, FISHEYE, pose)
        Xc = pose.apply(markers.reshape(-1, 3)).reshape(markers.shape)
        theta = np.degrees(np.arctan2(np.hypot(Xc[..., 0], Xc[..., 1]), Xc[..., 2]))
        inside = (p[..., 0] > 0) & (p[..., 0] < W - 1) & (p[..., 1] > 0) & (p[..., 1] < H - 1)
        ok &= np.all((depth > 0) & (theta < 75.0) & inside, axis=1)
        uv.append(p)
    assert ok.sum() > 150
    spec = CameraSpec("cam1", W, H), CameraSpec("cam2", W, H)
    res = calibrate_pair(uv[0][ok], uv[1][ok], spec[0], spec[1], wand, rng=np.random.default_rng(0),
                         known_i=FISHEYE, known_j=FISHEYE)
    truth = poses[0].inverse().then(poses[1])
    assert res.focal_source == "known"
    assert np.abs(res.j_from_i.R - truth.R).max() < 1e-9
    assert np.linalg.norm(res.j_from_i.t - truth.t) < 1e-9 * np.linalg.norm(truth.t)
