"""``wandcal bench lens``'s rigs (the benchmark itself runs minutes: `wandcal bench lens --quick`)."""

import numpy as np

from wandcal.bench.lens import RADIAL_HFOV_DEG, wide_radial_scene
from wandcal.calib.projection import distort_normalized
from wandcal.renders.preset_wide import wide


def test_wide_radial_rig_is_the_wide_rig_with_radial_lenses_of_99_to_116_degrees():
    """The wide preset's cameras and poses, radial-tangential lenses whose distorted side edge lies
    at half the horizontal field (99-116 deg, to 1e-9), k1 in [-0.29, -0.22]."""
    radial, fish = wide_radial_scene(), wide().scene
    fields = []
    for c, f in zip(radial.rig.cameras, fish.rig.cameras):
        i = c.intrinsics
        assert i.model == "pinhole" and np.array_equal(c.pose.R, f.pose.R) and (c.width, c.height) == (f.width, f.height)
        assert -0.29 <= i.dist[0] <= -0.22 and abs(i.dist[2]) <= 1e-3 and abs(i.dist[3]) <= 1e-3
        lo, hi = 0.0, np.pi / 2  # the half field: the angle whose distorted radius reaches the side edge
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            x = distort_normalized(np.array([np.tan(mid), 0.0]), np.array([*i.dist[:2], 0.0, 0.0, i.dist[4]]))[0]
            lo, hi = (mid, hi) if i.fx * x < 0.5 * c.width else (lo, mid)
        fields.append(np.degrees(2 * lo))
    assert np.allclose(sorted(fields), np.linspace(*RADIAL_HFOV_DEG, len(fields)), atol=1e-9)
