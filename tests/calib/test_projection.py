"""wandcal.calib.projection against OpenCV's projectPoints and its own inverse."""

import cv2
import numpy as np
import pytest

from wandcal.calib.camera import Camera, Intrinsics, Pose
from wandcal.calib.projection import (
    distort_normalized,
    in_image,
    normalize_pixels,
    project,
    project_points,
    undistort_normalized,
)
from wandcal.calib.rotations import matrix_from_rotvec


def _random_dist(rng, scale=1.0):
    return scale * np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1), rng.uniform(-0.01, 0.01),
                             rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05)])


def _random_camera(rng, dist):
    intr = Intrinsics(rng.uniform(400, 2000), rng.uniform(400, 2000), rng.uniform(450, 570),
                      rng.uniform(330, 430), dist)
    rvec = rng.normal(size=3)
    t = rng.uniform(-500, 500, 3) + [0.0, 0.0, 2500.0]
    return intr, Pose(matrix_from_rotvec(rvec), t), rvec


def test_project_points_matches_opencv_with_random_distortion():
    """Pixels equal cv2.projectPoints to 1e-9 px (measured worst 7e-13 px) over 50 random
    cameras (f 400-2000 px, random k1, k2, p1, p2, k3) and 100 points each within ~0.35 of the
    optical axis in normalised units; the points are in front of the camera by construction."""
    rng = np.random.default_rng(30)
    for trial in range(50):
        intr, pose, rvec = _random_camera(rng, _random_dist(rng))
        X = rng.uniform(-500, 500, (100, 3))
        uv, depth = project_points(X, intr, pose)
        assert np.all(depth > 0)
        ref, _ = cv2.projectPoints(X, rvec, pose.t, intr.K, intr.dist)
        err = np.abs(uv - ref[:, 0]).max()
        assert err < 1e-9, f"trial {trial}: |uv - cv2| = {err:.2e} px"


def test_project_returns_depth_and_keeps_leading_shape():
    rng = np.random.default_rng(31)
    intr, pose, _ = _random_camera(rng, np.zeros(5))
    X = rng.uniform(-500, 500, (7, 3, 3))
    uv, depth = project_points(X, intr, pose)
    assert uv.shape == (7, 3, 2) and depth.shape == (7, 3)
    np.testing.assert_allclose(depth, pose.apply(X.reshape(-1, 3))[:, 2].reshape(7, 3), atol=1e-9)
    cam = Camera("c", 1024, 768, intr, pose)
    np.testing.assert_array_equal(project(X, cam)[0], uv)


def test_project_without_distortion_is_K_R_t():
    """No distortion: ``s (u, v, 1) = K (R X + t)`` to 1e-9 px."""
    rng = np.random.default_rng(32)
    intr, pose, _ = _random_camera(rng, np.zeros(5))
    X = rng.uniform(-500, 500, (100, 3))
    h = (intr.K @ pose.P @ np.column_stack([X, np.ones(100)]).T).T
    np.testing.assert_allclose(project_points(X, intr, pose)[0], h[:, :2] / h[:, 2:], atol=1e-9)


def test_points_behind_the_camera_have_negative_depth():
    intr = Intrinsics.from_focal(800, 1024, 768)
    _, depth = project_points([[0.0, 0.0, -100.0], [0.0, 0.0, 100.0]], intr, Pose.identity())
    np.testing.assert_array_equal(depth < 0, [True, False])


def test_distort_undistort_round_trip():
    """undistort(distort(xy)) == xy to 1e-9 (normalised units, i.e. < 2e-6 px at f = 2000 px)
    for half the random distortion above and |x|, |y| <= 0.35; measured worst ~1e-16 after the
    default 20 fixed-point iterations. normalize_pixels inverts project_points to the same bound."""
    rng = np.random.default_rng(33)
    for trial in range(50):
        dist = _random_dist(rng, scale=0.5)
        xy = rng.uniform(-0.35, 0.35, (200, 2))
        back = undistort_normalized(distort_normalized(xy, dist), dist)
        err = np.abs(back - xy).max()
        assert err < 1e-9, f"trial {trial}, dist {dist}: round-trip error {err:.2e} (normalised)"
        intr, pose, _ = _random_camera(rng, dist)
        X = rng.uniform(-500, 500, (100, 3))
        uv, depth = project_points(X, intr, pose)
        Xc = pose.apply(X)
        np.testing.assert_allclose(normalize_pixels(uv, intr), Xc[:, :2] / Xc[:, 2:], atol=1e-9,
                                   err_msg=f"trial {trial}: normalize_pixels(project) (normalised)")


def test_undistort_without_distortion_is_identity_copy():
    xy = np.array([[0.1, -0.2]])
    out = undistort_normalized(xy, np.zeros(5))
    np.testing.assert_array_equal(out, xy)
    assert out is not xy


def test_distort_matches_opencv_on_normalised_points():
    """distort_normalized equals cv2.projectPoints with K = I, R = I, t = 0 to 1e-12."""
    rng = np.random.default_rng(34)
    dist = _random_dist(rng)
    xy = rng.uniform(-0.5, 0.5, (100, 2))
    ref, _ = cv2.projectPoints(np.column_stack([xy, np.ones(100)]), np.zeros(3), np.zeros(3), np.eye(3), dist)
    np.testing.assert_allclose(distort_normalized(xy, dist), ref[:, 0], atol=1e-12)


@pytest.mark.parametrize("uv, inside", [
    ((-0.5, -0.5), True),  # outer edge of the top-left pixel
    ((-0.5001, 0.0), False),
    ((1023.5, 767.5), True),  # outer edge of the bottom-right pixel
    ((1023.5001, 100.0), False),
    ((100.0, 767.5001), False),
    ((511.5, 383.5), True),
    ((np.nan, 10.0), False),
])
def test_in_image_pixel_edges(uv, inside):
    """OpenCV pixel convention: the image covers [-0.5, w - 0.5] x [-0.5, h - 0.5]."""
    assert bool(in_image(np.array(uv), 1024, 768)) is inside


def test_in_image_margin():
    uv = np.array([[9.4, 100.0], [9.6, 100.0], [1013.4, 100.0], [1013.6, 100.0]])
    np.testing.assert_array_equal(in_image(uv, 1024, 768, margin_px=10.0), [False, True, True, False])


@pytest.mark.parametrize("model, dist", [("pinhole", np.array([-0.25, 0.08, 0.001, -0.002, -0.01])),
                                         ("fisheye", np.array([0.05, -0.01, 0.002, -0.0005]))])
def test_pixel_rays_are_unit_rays_that_project_back_to_their_pixels(model, dist):
    """pixel_rays round trip: the image border's and 200 random pixels' rays are unit vectors
    and project back onto the pixels to 1e-9 px (measured ~1e-12; the fisheye inverse's Newton
    steps stop at 1e-14 rad). A 1280 x 800 fisheye of focal 520 px: its corners' rays lie 78 deg
    off axis (measured 77.8-78.2), far past the pinhole's atan(corner / f) = 55 deg."""
    from wandcal.calib.projection import image_border_px, pixel_rays

    intr = Intrinsics(520.0, 521.0, 641.0, 398.0, dist, model) if model == "fisheye" else \
        Intrinsics(900.0, 905.0, 641.0, 398.0, dist)
    rng = np.random.default_rng(4)
    uv = np.vstack([image_border_px(1280, 800, 16), rng.uniform([0, 0], [1279, 799], (200, 2))])
    rays = pixel_rays(uv, intr)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    back, depth = project_points(rays, intr, Pose(np.eye(3), np.zeros(3)))
    assert np.all(depth > 0)
    assert np.abs(back - uv).max() < 1e-9
    if model == "fisheye":
        corners = np.degrees(np.arccos(rays[[0, 16, 32, 48], 2]))
        assert np.all((corners > 77.0) & (corners < 79.0)), corners


def test_image_border_goes_round_the_pixel_area():
    from wandcal.calib.projection import image_border_px

    b = image_border_px(64, 48, 4)
    assert b.shape == (17, 2)
    np.testing.assert_array_equal(b[[0, 4, 8, 12, 16]], [[-0.5, -0.5], [63.5, -0.5], [63.5, 47.5], [-0.5, 47.5],
                                                           [-0.5, -0.5]])
    on_edge = np.isclose(b[:, 0], -0.5) | np.isclose(b[:, 0], 63.5) | np.isclose(b[:, 1], -0.5) | np.isclose(b[:, 1], 47.5)
    assert on_edge.all()
