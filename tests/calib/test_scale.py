"""calib.scale: a rig's scale from a known camera distance (noise-free: exact to 1e-12)."""

import numpy as np
import pytest

from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig
from wandcal.calib.errors import CalibrationError
from wandcal.calib.projection import project
from wandcal.calib.rotations import matrix_from_rotvec
from wandcal.calib.scale import camera_distance_scale, scaled_rig


def _rig(seed=0):
    rng = np.random.default_rng(seed)
    cams = tuple(Camera(f"cam{k}", 640, 480, Intrinsics.from_focal(600.0, 640, 480),
                        Pose(matrix_from_rotvec(rng.normal(0, 0.2, 3)), rng.normal(0, 500, 3))) for k in range(3))
    return Rig(cams, "camera:cam0")


def test_scaled_rig_keeps_every_projection_of_the_scaled_world():
    rig = _rig()
    X = np.random.default_rng(1).normal(0, 300, (20, 3)) + [0, 0, 2000]
    big = scaled_rig(rig, 2.5)
    for a, b in zip(rig.cameras, big.cameras):
        np.testing.assert_allclose(project(2.5 * X, b)[0], project(X, a)[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.pose.center, 2.5 * a.pose.center, rtol=1e-12)
    assert big.world_frame == rig.world_frame


def test_camera_distance_scale_gives_the_distance():
    rig = _rig()
    s = camera_distance_scale(rig, "cam1", "cam2", 1234.5)
    big = scaled_rig(rig, s)
    d = np.linalg.norm(big.cameras[1].pose.center - big.cameras[2].pose.center)
    assert abs(d - 1234.5) < 1e-9


def test_camera_distance_scale_refuses_bad_input():
    rig = _rig()
    with pytest.raises(ValueError, match="cam9"):
        camera_distance_scale(rig, "cam1", "cam9", 100.0)
    with pytest.raises(ValueError, match="two different cameras"):
        camera_distance_scale(rig, "cam1", "cam1", 100.0)
    with pytest.raises(ValueError, match="distance"):
        camera_distance_scale(rig, "cam1", "cam2", -1.0)
    same = Rig((rig.cameras[0], Camera("cam1", 640, 480, rig.cameras[0].intrinsics, rig.cameras[0].pose)),
               "camera:cam0")
    with pytest.raises(CalibrationError, match="same centre"):
        camera_distance_scale(same, "cam0", "cam1", 100.0)


def test_scale_to_recovers_a_known_factor():
    from wandcal.calib.scale import scale_to

    rig = _rig(3)
    assert abs(scale_to(scaled_rig(rig, 0.37), rig) - 1 / 0.37) < 1e-12
    other = Rig(rig.cameras[:2], "camera:cam0")
    assert abs(scale_to(other, rig) - 1.0) < 1e-12
    with pytest.raises(ValueError, match="no camera"):
        scale_to(rig, other)


def test_rig_distance_scale_from_a_metric_rig_in_another_frame():
    from wandcal.calib.scale import rig_distance_scale

    rig = _rig(4)
    moved = scaled_rig(rig, 3.0).transformed(Pose(matrix_from_rotvec([0.3, -0.2, 0.1]), np.array([10.0, 20.0, 30.0])),
                                             "camera:cam0")
    factor, n_pairs, spread = rig_distance_scale(rig, moved)
    assert abs(factor - 3.0) < 1e-9 and n_pairs == 3 and spread < 1e-9
    with pytest.raises(ValueError, match="two are needed"):
        rig_distance_scale(rig, Rig(rig.cameras[:1], "camera:cam0"))
