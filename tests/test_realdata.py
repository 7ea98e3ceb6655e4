"""The paper's initialisation on the real MoCapRasp recording (../shared/realdata), skipped when absent.

Two cameras whose optical axes pass ~18 mm apart (METHOD.md): Hartley's linear focal is
degenerate there (a prototype read 250 px for a true ~750 px). The field-of-view search must
still find the rig. Measured (2026-12-13): 2564 matched samples, focal 762 / 762 px (the
authors' K: 720 / 768), reprojection RMS 0.41 px, wand score 1.03 % untrimmed (the authors:
1.7 % untrimmed, without a bundle adjustment).
"""

import csv
from pathlib import Path

import numpy as np
import pytest

from calib.camera import CameraSpec, Wand
from calib.evaluate import evaluate_rig
from calib.observations import WandObservations
from calib.paper import calibrate_paper
from detectors.wand import order_wand_triplet
from pipeline.sync import match_nearest_times

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "mocaprasp_7jun" / "wandcal"
WAND = Wand(55.0, 102.0)


def _ordered_frames(camera: str):
    groups = {}
    with open(REAL / "blobs.csv", newline="") as f:
        for row in csv.DictReader(f):
            if row["camera"] == camera:
                groups.setdefault(int(row["frame"]), []).append((float(row["time_s"]), float(row["u"]), float(row["v"])))
    frames = sorted(k for k, v in groups.items() if len(v) == 3)
    times = np.array([groups[k][0][0] for k in frames])
    uv = np.stack([order_wand_triplet([p[1:] for p in groups[k]], WAND.b_fraction) for k in frames])
    order = np.argsort(times)
    return times[order], uv[order]


@pytest.mark.skipif(not (REAL / "blobs.csv").exists(), reason="../shared/realdata is not present")
def test_paper_method_calibrates_the_nearly_degenerate_real_pair():
    t0, uv0 = _ordered_frames("cam0")
    t1, uv1 = _ordered_frames("cam1")
    i0, i1 = match_nearest_times(t0, t1, tolerance_s=0.005)  # 40 fps: a fifth of the period
    assert 2000 < i0.size < 2900  # 2564 measured
    obs = WandObservations(("cam0", "cam1"), np.arange(i0.size), np.stack([uv0[i0], uv1[i1]]))
    res = calibrate_paper(obs, [CameraSpec("cam0", 960, 720), CameraSpec("cam1", 960, 720)], WAND)
    (pair,) = res.pairs
    assert pair.focal_source == "fov-search" and pair.axis_gap_px < 10.0
    for cam in res.rig.cameras:
        assert 650.0 < cam.intrinsics.f_px < 850.0, f"{cam.name}: f = {cam.intrinsics.f_px:.1f} px"
    ev = evaluate_rig(res.rig, obs)
    assert 0.2 < ev.overall_reproj_rms_px < 0.8, f"reprojection RMS {ev.overall_reproj_rms_px:.3f} px"
    assert 0.5 < ev.wand_score_pct < 1.5, f"wand score {ev.wand_score_pct:.3f} %"
    assert abs(ev.wand_mean_mm - WAND.ac_mm) < 2.0
