"""The bundle problem re-based at a new state without laying the observations out again."""

import dataclasses

import numpy as np

from wandcal.calib.bundle_problem import build_problem, pack, rebased, residuals, state_from_x
from wandcal.renders.scenes import ring_aimed

from .conftest import true_state_problem


def test_rebased_is_build_problem_at_the_new_state():
    scene = ring_aimed(n_cams=4, radius_mm=1500.0, height_mm=750.0)
    sess, p = true_state_problem(scene)
    rng = np.random.default_rng(3)
    x = pack(p) + 1e-3 * rng.normal(size=p.n_params)  # rotation, direction and intrinsic updates
    new = state_from_x(p, x)
    got = rebased(p, new)
    want = build_problem(new, "full", 0, sess.obs.seen(), sess.obs.uv, scene.wand,
                         image_centers=np.tile([511.5, 383.5], (4, 1)), prior_weight=0.01)
    for field in dataclasses.fields(want):
        a, b = getattr(got, field.name), getattr(want, field.name)
        if isinstance(b, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=field.name)
        elif field.name != "state":
            assert a == b, field.name
    assert got.state is new
    # the same residuals at the new base (updates zero) as the freshly built problem's, exactly
    np.testing.assert_array_equal(residuals(got, pack(got)), residuals(want, pack(want)))
