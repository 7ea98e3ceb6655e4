"""Spherical markers behind fisheye lenses: the bundle adjustment predicts the image of the sphere's
centre (calib.bundle_problem ``marker_radius_mm``), the pinhole cameras of the same rig the centre of
the sphere's perspective ellipse.

A pinhole camera images a sphere as the ellipse cut by its tangent cone, centred ``rho^2 / Z^2``
farther out than the centre's image; under a fisheye lens's angle mapping the cone's image is
centred on the centre's image up to second order in the sphere's angular radius (below 0.01 px
for the ``wide`` preset's 24 mm markers), and the renderer draws it so
(:func:`wandcal.renders.optics.sphere_images`). Measured on the wide preset (seed 11, 600 frames
from mp4, --intrinsics fisheye, --marker-diameter 24): the pinhole offset on the fisheye cameras
(0.1-0.2 px at 60-70 deg off axis) put the worst camera 2.08 mm off, the centre's image 0.99 mm.
"""

import numpy as np

from wandcal.bench.bundle import fisheye_ring
from wandcal.calib.bundle_problem import pack, reprojection_errors

from .conftest import true_state_problem


def test_fisheye_cameras_predict_the_sphere_centres_image_and_pinholes_the_ellipse_centre():
    """Two fisheye and two pinhole cameras, 40 mm spheres: the fisheye cameras' predictions are
    those of the markers as points (to 1e-9 px; measured 1.3e-13 px, 0.36 px before fisheye cameras
    were told apart), the pinhole cameras' are not (shifted 0.010-0.45 px, median 0.067 px; the
    largest bounded below at 1e-3 px)."""
    scene = fisheye_ring(which=(0, 2))
    _, points = true_state_problem(scene)
    _, spheres = true_state_problem(scene, marker_radius_mm=40.0)
    shift = (reprojection_errors(spheres, pack(spheres)) - reprojection_errors(points, pack(points)))
    shift = np.linalg.norm(shift, axis=-1)
    fisheye = np.isin(points.obs_cam, [0, 2])
    assert np.abs(shift[fisheye]).max() < 1e-9
    assert shift[~fisheye].max() > 1e-3
