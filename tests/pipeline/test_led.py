"""A single LED calibrated through the CLI (issue 20): ``wandcal calibrate FRAMES --object led``.

The session is ci-small-led rendered (120 frames, seed 2): four unsynchronised cameras (start
offsets up to +-20 frames, clocks up to 50 ppm apart, 0.3 ms jitter), static distractors, the
origin triangle's capture. The rig is compared with the render's truth in the reference camera's
frame at the best scale (up to scale), with ``--scale`` (metric), and in the origin triangle's
frame with ``--origin`` (its legs set the scale).
"""

import json
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import Pose
from wandcal.calib.evaluate import compare_rigs, rig_in_camera_frame
from wandcal.calib.scale import scale_to, scaled_rig
from wandcal.cli import main
from wandcal.formats.json_io import read_rig_json


@pytest.fixture(scope="module")
def led_session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("led") / "session"
    assert main(["render", "ci-small-led", "-o", str(folder), "--frames", "120", "--seed", "2"]) == 0
    return folder


@pytest.fixture(scope="module")
def led_calibrated(led_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("led_out") / "out"
    assert main(["calibrate", str(led_session), "-o", str(out), "--object", "led"]) == 0
    return out


def _worst(errors):
    return (max(e.focal_pct for e in errors), max(e.rotation_deg for e in errors),
            max(e.position_mm for e in errors))


def test_led_from_frames_up_to_scale(led_session, led_calibrated, capsys):
    rig, wand = read_rig_json(led_calibrated / "rig.json")
    assert wand.is_led and "wand" not in json.loads((led_calibrated / "rig.json").read_text())
    report = json.loads((led_calibrated / "report.json").read_text())
    assert report["object"] == "led" and report["scale"]["source"] == "none"
    assert report["wand_score_pct"] is None
    # the true model is f; freeing pp would lower the held-out sigma 8 % (the clocks' drift,
    # absorbed) while spreading the rotation sigmas 50-fold: auto keeps f (LED_MAX_SPREAD_GROWTH)
    assert report["bundle"]["model"] == "f"
    truth, _ = read_rig_json(led_session / "ground_truth" / "rig.json")
    t = rig_in_camera_frame(truth, report["reference"])
    f, rot, pos = _worst(compare_rigs(scaled_rig(rig, scale_to(rig, t)), t))
    # measured 0.071 % / 0.028 deg / 2.0 mm (the same session from its ground-truth observations
    # at the cameras' own clocks: 2.0 mm on 300 frames); a model that unpins the poses: 21 mm
    assert 0.01 < f < 0.3 and 0.005 < rot < 0.1 and 0.5 < pos < 6.0
    assert sorted(report["cameras"]) == sorted(truth.names)


def test_led_with_scale_is_metric(led_session, led_calibrated, tmp_path):
    truth, _ = read_rig_json(led_session / "ground_truth" / "rig.json")
    d = float(np.linalg.norm(truth["cam0"].pose.center - truth["cam2"].pose.center))
    out = tmp_path / "scaled"
    assert main(["calibrate", str(led_session), "-o", str(out), "--object", "led", "--scale", f"cam0,cam2={d:.3f}"]) == 0
    rig, _ = read_rig_json(out / "rig.json")
    report = json.loads((out / "report.json").read_text())
    assert report["scale"]["source"] == "cameras" and report["scale"]["cameras"] == ["cam0", "cam2"]
    assert abs(np.linalg.norm(rig["cam0"].pose.center - rig["cam2"].pose.center) - d) < 1e-3
    f, rot, pos = _worst(compare_rigs(rig, rig_in_camera_frame(truth, report["reference"])))
    assert 0.5 < pos < 8.0  # measured 2.30 mm: the up-to-scale errors plus the scale of one baseline
    unscaled = json.loads((led_calibrated / "report.json").read_text())["uncertainties"]
    factor = report["scale"]["factor"]
    name = next(n for n, u in unscaled.items() if u["position_mm"] > 0)
    assert abs(report["uncertainties"][name]["position_mm"] - factor * unscaled[name]["position_mm"]) < 1e-6 * (
        1 + factor * unscaled[name]["position_mm"])


def test_led_with_origin_takes_its_scale_from_the_legs(led_session, tmp_path, capsys):
    out = tmp_path / "origin"
    assert main(["calibrate", str(led_session), "-o", str(out), "--object", "led",
                 "--origin", str(led_session / "origin")]) == 0
    assert "scale from the origin triangle's legs" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["scale"]["source"] == "origin" and report["world_frame"] == "origin"
    rig, _ = read_rig_json(out / "rig.json")
    truth, _ = read_rig_json(led_session / "ground_truth" / "rig.json")
    tri = json.loads((led_session / "ground_truth" / "origin.json").read_text())["world_from_triangle"]
    truth = truth.transformed(Pose(np.array(tri["R"], float), np.array(tri["t_mm"], float)), "origin")
    f, rot, pos = _worst(compare_rigs(rig, truth))
    assert rot < 0.2 and 0.3 < pos < 8.0  # measured 0.017 deg, 1.64 mm (1.57 mm on 300 frames of seed 0)


@pytest.mark.parametrize("args, words", [
    (["--object", "led", "--method", "paper"], "--method paper"),
    (["--wand", "70,140", "--scale", "cam0,cam1=1000"], "--scale is for a single LED"),
    (["--object", "led", "--scale", "cam0,cam9=1000"], "cam9"),
    (["--object", "led", "--scale", "cam0=1000"], "--scale must be A,B=MM"),
    (["--object", "led", "--wand", "70,140"], "give one"),
    ([], "--object led"),
])
def test_led_bad_arguments_exit_2(led_session, tmp_path, capsys, args, words):
    out = tmp_path / "bad"
    assert main(["calibrate", str(led_session), "-o", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not (out / "rig.json").exists()


def test_wand_observations_with_object_led_refused(tmp_path, capsys):
    sample = Path(__file__).resolve().parents[2] / "sample_renders" / "sample"
    assert main(["calibrate", str(sample), "-o", str(tmp_path / "o"), "--object", "led"]) == 2
    err = capsys.readouterr().err
    assert "3-marker wand" in err and "Wand.led()" in err


def test_led_scaled_by_a_metric_rig_of_the_same_cameras(led_session, tmp_path, capsys):
    """--scale RIG.json: a wand calibration of the same cameras (here the render's truth, in its
    own world frame) gives the scale through the median ratio of the camera distances."""
    truth_path = led_session / "ground_truth" / "rig.json"
    out = tmp_path / "rigscaled"
    assert main(["calibrate", str(led_session), "-o", str(out), "--object", "led", "--scale", str(truth_path)]) == 0
    assert "camera distances, agreeing within" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["scale"]["source"] == "rig" and report["scale"]["n_pairs"] == 6
    assert report["scale"]["spread_pct"] < 0.5  # measured 0.03 %
    rig, _ = read_rig_json(out / "rig.json")
    truth, _ = read_rig_json(truth_path)
    f, rot, pos = _worst(compare_rigs(rig, rig_in_camera_frame(truth, report["reference"])))
    assert 0.5 < pos < 8.0  # the distances' median ratio: as the up-to-scale errors (2.0 mm)
    assert main(["calibrate", str(led_session), "-o", str(tmp_path / "x"), "--object", "led", "--scale",
                 str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
