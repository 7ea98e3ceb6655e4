"""The renderer through OpenCV's fisheye lens: sphere images, the valid field, the scene TOML."""

import numpy as np
import pytest

from wandcal.calib.camera import Camera, Intrinsics, Pose
from wandcal.calib.projection import distort_normalized, project
from wandcal.renders.frames import add_blob
from wandcal.renders.optics import fold_radius, is_warped, sphere_images, valid_field_radius
from wandcal.renders.presets import render_scene_from_toml

FISHEYE = np.array([0.05, -0.005, 0.001, -0.0005])
F_PX = 380.0


def _fisheye_camera(dist=FISHEYE) -> Camera:
    return Camera("fe", 1280, 800, Intrinsics(F_PX, F_PX, 639.5, 399.5, dist, "fisheye"), Pose.identity())


def _sphere_at(a_deg: float, d_mm: float, azimuth: float = 0.3) -> np.ndarray:
    a = np.radians(a_deg)
    return d_mm * np.array([np.sin(a) * np.cos(azimuth), np.sin(a) * np.sin(azimuth), np.cos(a)])


def _true_centroid_px(cam: Camera, S: np.ndarray, R: float, n: int = 1200) -> np.ndarray:
    """Centroid (px) of the fisheye image of the exact sphere image, by dense sampling: points
    uniform in the perspective ellipse of the undistorted normalised plane (a pinhole camera of
    the same K), mapped through the fisheye, weighted by |det J|."""
    intr = cam.intrinsics
    ideal = Camera("i", cam.width, cam.height, Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy), Pose.identity())
    c0, Q0, *_ = sphere_images(ideal, S, R)
    p0 = (c0 - [intr.cx, intr.cy]) / intr.fx
    w, V = np.linalg.eigh(Q0 * intr.fx**2)
    g = np.linspace(-1.0, 1.0, n)
    x, y = np.meshgrid(g, g)
    inside = x**2 + y**2 <= 1.0
    pts = p0 + (V @ np.stack([x[inside] / np.sqrt(w[0]), y[inside] / np.sqrt(w[1])])).T
    e = 1e-7

    def lens(p):
        return distort_normalized(p, intr.dist, "fisheye")

    jx = (lens(pts + [e, 0]) - lens(pts - [e, 0])) / (2 * e)
    jy = (lens(pts + [0, e]) - lens(pts - [0, e])) / (2 * e)
    det = np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0])
    return (lens(pts) * det[:, None]).sum(axis=0) / det.sum() * intr.fx + [intr.cx, intr.cy]


@pytest.mark.parametrize("a_deg,d_mm", [(30.0, 1500.0), (75.0, 1500.0), (84.0, 800.0)])
def test_fisheye_marker_centroid_near_the_image_edge(a_deg, d_mm):
    """A 20 mm sphere 30-84 deg off axis (u = 832-1216 px of 1280; 84 deg is 64 px from the right
    edge) rendered through the fisheye (float, 8 x 8 sub-pixels, PSF 0.7 px): its centroid is
    within 0.002 px of the brute-force centroid of the lens image of the exact sphere image
    (measured 2.5e-4 - 4.7e-4 px; the pinhole path's normalised-plane expansion was 0.039 px off
    at 84 deg) and within 0.005 px of the projected centre, the ground truth (measured 0.0009 -
    0.0026 px: near-equidistant lenses image a sphere almost symmetrically about its centre's
    projection). The blob's reference point is that projection (1e-9 px)."""
    cam = _fisheye_camera()
    S = _sphere_at(a_deg, d_mm)
    c, Q, L, W, semi, ok = sphere_images(cam, S, 10.0)
    assert ok
    gt = project(S[None], cam)[0][0]
    np.testing.assert_allclose(c, gt, atol=1e-9)
    image = np.zeros((cam.height, cam.width), np.float32)
    add_blob(image, c[0], c[1], semi[0] * 1.02, 100.0, 0.7, 8, shape=Q, warp=(L, W))
    assert image[:, -1].max() == 0.0  # the whole blob inside the image
    y, x = np.mgrid[0:cam.height, 0:cam.width]
    got = np.array([(image * x).sum(), (image * y).sum()]) / image.sum()
    want = _true_centroid_px(cam, S, 10.0)
    assert np.hypot(*(got - want)) < 0.002, f"rendered {got}, lens image centroid {want}"
    assert np.hypot(*(got - gt)) < 0.005, f"rendered {got}, ground truth {gt}"


def test_fisheye_sphere_image_boundary_is_the_tangent_cone():
    """The boundary of the drawn blob (the inverse map's ellipse) back-projects through the
    fisheye to rays at the cone's half-angle asin(R / d) from the sphere's centre, to 2e-4 of the
    half-angle (measured 4.5e-5, 5.7e-5, 9.5e-5 at 10, 60, 84 deg off axis: the neglected
    third-order term and the iteration's 1e-7 px)."""
    from wandcal.calib.projection import normalize_pixels

    cam = _fisheye_camera()
    for a_deg in (10.0, 60.0, 84.0):
        S = _sphere_at(a_deg, 800.0, azimuth=1.1)
        c, Q, L, W, semi, ok = sphere_images(cam, S, 10.0)
        # boundary points d solve (L d + W[d, d])^T Q (L d + W[d, d]) = 1 along rays from c
        t = np.linspace(0.0, 2.0 * np.pi, 36, endpoint=False)
        dirs = np.stack([np.cos(t), np.sin(t)], axis=1)
        rho = np.full(36, semi[1])
        for _ in range(50):  # secant-free fixed point on the radius along each ray
            d = dirs * rho[:, None]
            e = d @ L.T + np.einsum("ijk,nj,nk->ni", W, d, d)
            rho = rho / np.sqrt(np.einsum("ni,ij,nj->n", e, Q, e))
        xy = normalize_pixels(c + dirs * rho[:, None], cam.intrinsics)
        rays = np.column_stack([xy, np.ones(36)])
        ang = np.arccos(rays @ (S / np.linalg.norm(S)) / np.linalg.norm(rays, axis=1))
        alpha = np.arcsin(10.0 / 800.0)
        assert np.abs(ang / alpha - 1.0).max() < 2e-4, a_deg


def test_fisheye_valid_field_and_fold():
    """A fisheye lens is always warped (atan(r) is not the identity); its valid field is 1.25 x the
    farthest corner's angle off axis, capped at 88 deg; a lens whose theta_d(theta) turns back
    (k1 = -0.2: 1 - 0.6 theta^2 = 0 at 1.29 rad) folds there; a corner beyond the lens's field
    gives the fold radius."""
    cam = _fisheye_camera()
    assert is_warped(cam.intrinsics) and is_warped(_fisheye_camera(np.zeros(4)).intrinsics)
    # its corners lie beyond the lens's field (the mid-left edge is 88.7 deg off axis): the cap
    assert valid_field_radius(cam) == pytest.approx(np.tan(np.radians(88.0)), rel=1e-12)
    narrow = Camera("n", 640, 480, Intrinsics(900.0, 900.0, 319.5, 239.5, np.zeros(4), "fisheye"), Pose.identity())
    corner = np.hypot(320.0, 240.0) / 900.0  # theta_d = theta without distortion
    assert valid_field_radius(narrow) == pytest.approx(np.tan(1.25 * corner), rel=1e-9)
    folded = _fisheye_camera(np.array([-0.2, 0.0, 0.0, 0.0]))
    assert fold_radius(folded.intrinsics) == pytest.approx(np.tan(np.sqrt(1.0 / 0.6)), rel=1e-9)
    assert valid_field_radius(folded) == pytest.approx(np.tan(np.sqrt(1.0 / 0.6)), rel=1e-9)


_TOML = """
name = "fe"
[[cameras]]
name = "c0"
width = 640
height = 480
focal_px = 300.0
model = "fisheye"
dist = [0.04, -0.01, 0.002, -0.001]
position_mm = [2000.0, 0.0, 1000.0]
look_at_mm = [0.0, 0.0, 1000.0]
[[cameras]]
name = "c1"
width = 640
height = 480
focal_px = 600.0
position_mm = [0.0, 2000.0, 1000.0]
look_at_mm = [0.0, 0.0, 1000.0]
[volume]
min_mm = [-300.0, -300.0, 700.0]
max_mm = [300.0, 300.0, 1300.0]
"""


def test_scene_toml_fisheye_camera():
    """model = "fisheye" takes 4 dist terms; the default model keeps 5; bad values are named."""
    rs = render_scene_from_toml(_TOML, "fe.toml")
    c0, c1 = rs.cameras
    assert c0.intrinsics.model == "fisheye" and c0.intrinsics.dist.tolist() == [0.04, -0.01, 0.002, -0.001]
    assert c1.intrinsics.model == "pinhole" and c1.intrinsics.dist.shape == (5,)
    with pytest.raises(ValueError, match=r"fe.toml: cameras\[0\].dist must be"):
        render_scene_from_toml(_TOML.replace("-0.001]", "-0.001, 0.0]"), "fe.toml")
    with pytest.raises(ValueError, match=r"fe.toml: cameras\[0\].model must be one of 'pinhole', 'fisheye', "
                                         r"got 'kb8'"):
        render_scene_from_toml(_TOML.replace('"fisheye"', '"kb8"'), "fe.toml")


def test_observation_sessions_of_the_fisheye_wide_rig():
    """generate_observations on the wide preset's fisheye rig (observation-level sessions, e.g. at
    sigma 0.5 px): every kept sample is seen whole by two cameras or more, each exact observation
    is the fisheye projection of its marker (1e-9 px) inside the image, and every camera has some
    more than 65 deg off axis (measured: 75-88 deg at the most, per camera)."""
    from wandcal.calib.projection import normalize_pixels
    from wandcal.renders.observations import generate_observations
    from wandcal.renders.presets import wide

    scene = wide().scene
    sess = generate_observations(scene, 300, 0.5, np.random.default_rng(8))
    uv = sess.obs_exact.uv
    assert (np.isfinite(uv[..., 0]).all(axis=2).sum(axis=0) >= 2).all()
    off_axis = []
    for k, cam in enumerate(scene.rig.cameras):
        seen = np.isfinite(uv[k, :, 0, 0])
        want, _ = project(sess.markers_mm[seen], cam)
        np.testing.assert_allclose(uv[k, seen], want, rtol=0, atol=1e-9)
        pts = uv[k, seen].reshape(-1, 2)
        assert (pts > -0.5).all() and (pts[:, 0] < cam.width - 0.5).all() and (pts[:, 1] < cam.height - 0.5).all()
        off_axis.append(np.degrees(np.arctan(np.linalg.norm(normalize_pixels(pts, cam.intrinsics), axis=1))).max())
    assert min(off_axis) > 65.0
