"""A single LED from frames and blobs (issue 20): ``wandcal detect --object led`` and the LED
inferred without it, against the render's ground truth; through blobs.csv; the cache kept apart
from a wand's; the wrong calibration object refused; the LED's tracks synchronised; a 3-marker
wand's session unaffected.

The session is ci-small-led rendered (120 frames, seed 2): four unsynchronised cameras (start
offsets up to +-20 frames, clock errors up to 50 ppm, 0.3 ms jitter), static distractors, the
other cameras' rings, spurious blobs, occlusions.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import CameraSpec, Wand
from wandcal.cli import main

SAMPLE_FRAMES = Path(__file__).resolve().parents[2] / "sample_renders" / "sample_frames"


@pytest.fixture(scope="module")
def rendered_led(tmp_path_factory):
    folder = tmp_path_factory.mktemp("led") / "session"
    assert main(["render", "ci-small-led", "-o", str(folder), "--frames", "120", "--seed", "2"]) == 0
    return folder


@pytest.fixture(scope="module")
def detected_led(rendered_led, tmp_path_factory):
    work = tmp_path_factory.mktemp("led_work") / "work"
    assert main(["detect", str(rendered_led), "-o", str(work), "--object", "led"]) == 0
    return work


def _a_rows(path) -> dict:
    """``{camera: {frame: (u, v)}}`` of an observations.csv's marker A rows, and the markers seen."""
    out = defaultdict(dict)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out[r["camera"]][int(r["frame"])] = (float(r["u"]), float(r["v"]), r["marker"])
    return out


def _specs(work) -> list:
    cams = json.loads((Path(work) / "cameras.json").read_text())
    return [CameraSpec(n, c["width"], c["height"]) for n, c in cams.items()]


def test_led_frames_found_where_the_ground_truth_sees_the_led(rendered_led, detected_led):
    """``wandcal detect --object led`` against ground_truth/observations.csv (projections of the
    LED where it is fully in view): in every camera at least 97 % of the ground truth's frames
    are found (measured 100 %; 98.5-100 % on 300 frames of seed 0), each within 0.3 px of the
    true projection (measured max 0.081 px: the rendered blobs' centroid noise), and at most 2
    frames per camera are found where the ground truth has none (measured 0-1), each within 8 px
    of the image border (a LED partly outside the image, which the ground truth leaves out; its
    centroid is biased). Marker A rows only; the report counts every skipped frame by reason and
    says the object."""
    truth = _a_rows(rendered_led / "ground_truth" / "observations.csv")
    got = _a_rows(detected_led / "observations.csv")
    report = json.loads((detected_led / "detect_report.json").read_text())
    assert report["object"] == "led" and report["object_source"] == "given" and report["b_fraction"] is None
    assert {m for cam in got.values() for (_, _, m) in cam.values()} == {"A"}
    specs = {s.name: s for s in _specs(detected_led)}
    for cam, gt in truth.items():
        mine = got[cam]
        both = sorted(set(gt) & set(mine))
        assert len(both) >= 0.97 * len(gt), (cam, len(both), len(gt))
        err = [np.hypot(mine[f][0] - gt[f][0], mine[f][1] - gt[f][1]) for f in both]
        assert max(err) < 0.3, (cam, max(err))
        extra = sorted(set(mine) - set(gt))
        assert len(extra) <= 2, (cam, extra)
        w, h = specs[cam].width, specs[cam].height
        for f in extra:
            u, v, _ = mine[f]
            assert min(u, v, w - 1 - u, h - 1 - v) < 8.0, (cam, f, u, v)
        c = report["cameras"][cam]
        assert c["n_wand_frames"] == len(mine)
        assert sum(c["skipped"].values()) == c["n_frames"] - c["n_wand_frames"]
        assert set(c["skipped"]) <= {"no blobs", "ambiguous", "jump", "short track"}
        assert c["n_static"] >= 1  # the render's static distractors (and rings) set aside
    for name in ("blobs.csv", "cameras.json", "wand_tracks.npz", "coverage_cam0.png"):
        assert (detected_led / name).is_file(), name


def test_led_inferred_without_object(rendered_led, detected_led, tmp_path, capsys):
    """No --wand nor --object: no wand's ratio can be estimated and the frames show one blob, so
    the LED is inferred, said in the summary and the report, and the observations are those of
    ``--object led``, byte for byte."""
    work = tmp_path / "w"
    capsys.readouterr()
    assert main(["detect", str(rendered_led), "-o", str(work)]) == 0
    out = capsys.readouterr().out
    assert "single LED (inferred" in out and "static     LED" in out
    report = json.loads((work / "detect_report.json").read_text())
    assert report["object"] == "led" and report["object_source"] == "inferred"
    assert (work / "observations.csv").read_bytes() == (detected_led / "observations.csv").read_bytes()


def test_led_from_blobs_csv(detected_led):
    """blobs.csv through the identify stage with a single LED gives the detection's tracks."""
    from wandcal.stages.identify import run_identify

    result = run_identify(detected_led / "blobs.csv", _specs(detected_led), Wand.led())
    got = _a_rows(detected_led / "observations.csv")
    assert result.led == "given"
    for cam, t in result.tracks.items():
        assert t.frames.tolist() == sorted(got[cam])
        assert np.array_equal(t.uv[:, 0], np.array([got[cam][f][:2] for f in t.frames.tolist()]))
        assert np.all(np.isnan(t.uv[:, 1:]))


def test_led_detection_not_reused_from_another_object(rendered_led, tmp_path):
    """The fingerprint holds the calibration object: a LED detection reuses its own work folder
    but not one made without --object (nor the reverse); the 3-marker wand's fingerprint
    has no object entry (existing caches stay valid)."""
    from wandcal.stages.detect import DetectConfig, run_detect, session_fingerprint
    from wandcal.stages.ingest import discover_session

    work = tmp_path / "w"
    first = run_detect(rendered_led, work, wand=Wand.led(), progress=False)
    assert run_detect(rendered_led, work, wand=Wand.led(), progress=False, reuse=True)["reused"]
    other = run_detect(rendered_led, work, wand=None, progress=False, reuse=True)
    assert not other["reused"] and other["object_source"] == "inferred"
    again = run_detect(rendered_led, work, wand=Wand.led(), progress=False, reuse=True)
    assert not again["reused"] and again["fingerprint"] == first["fingerprint"]
    session, config = discover_session(rendered_led), DetectConfig()
    prints = {session_fingerprint(session, config, None), session_fingerprint(session, config, None, "led"),
              session_fingerprint(session, config, None, ("two-marker", None)),
              session_fingerprint(session, config, 70 / 210)}
    assert len(prints) == 4


def test_wrong_object_refused(rendered_led, tmp_path, capsys):
    """A wand given for the LED's frames, and --object led for a 3-marker wand's frames (the
    committed sample): exit 2, one line saying what the frames show and what to give, nothing
    written."""
    for args, words in (([str(rendered_led), "--wand", "70,140"], "a single LED; give --object led"),
                        ([str(rendered_led), "--wand", "200"], "a single LED; give --object led"),
                        ([str(SAMPLE_FRAMES), "--object", "led"], "a 3-marker wand; give --wand AB,BC")):
        out = tmp_path / f"w{len(words)}{args[-1].replace(',', '')}"
        capsys.readouterr()
        assert main(["detect", *args[:1], "-o", str(out), *args[1:]]) == 2
        err = capsys.readouterr().err
        assert words in err and "\n" not in err.strip(), err
        assert not (out / "observations.csv").exists() and not (out / "detect_report.json").exists()


def test_led_tracks_synchronised(rendered_led, detected_led):
    """The detected LED's tracks through run_synchronize: every camera's start offset is the
    render's (exactly; pair confidences measured 0.59-0.83), and the samples are marker A only
    (the calibration's contract: ``SyncResult.obs`` with B and C NaN)."""
    from wandcal.formats.observations_csv import read_observations_csv
    from wandcal.stages.synchronize import run_synchronize

    tracks = read_observations_csv(detected_led / "observations.csv", _specs(detected_led))
    result = run_synchronize(tracks)
    clocks = json.loads((rendered_led / "ground_truth" / "faults.json").read_text())["cameras"]
    ref = result.report["reference"]
    for cam, c in result.report["cameras"].items():
        want = clocks[cam]["clock"]["start_offset_frames"] - clocks[ref]["clock"]["start_offset_frames"]
        assert c["offset_frames"] == want and c["applied"], (cam, c, want)
    assert result.obs.marker_names == ("A",) and np.all(np.isnan(result.obs.uv[:, :, 1:]))
    assert result.obs.seen().sum() >= 0.95 * sum(t.frames.size for t in tracks.values())


def test_three_marker_session_unaffected(tmp_path):
    """The committed 3-marker sample without --wand: the ratio is estimated as before, nothing
    says LED (the inference is asked only where no ratio can be estimated)."""
    work = tmp_path / "w"
    assert main(["detect", str(SAMPLE_FRAMES), "-o", str(work)]) == 0
    report = json.loads((work / "detect_report.json").read_text())
    assert "object" not in report and report["b_fraction_source"] == "estimated"
    rows = (work / "observations.csv").read_text().splitlines()[1:]
    assert {r.split(",")[2] for r in rows} == {"A", "B", "C"}


@pytest.mark.parametrize("given", [True, False])
def test_led_watched_live(rendered_led, detected_led, monkeypatch, given):
    """``wandcal detect --watch`` of the LED's frames (given with --object led, or inferred from
    the first frames), frames coming in a few at a time, identified in blocks of 40 frames per
    camera: every camera's live LED frames are the plain detection's within 2 (a track cut at a
    block's start; measured equal), also after the first block closed."""
    import wandcal.stages.watch as watch_module
    from wandcal.stages.detect import DetectConfig
    from wandcal.stages.watch import FolderWatch

    monkeypatch.setattr(watch_module, "BLOCK_FRAMES", 40)
    report = json.loads((detected_led / "detect_report.json").read_text())
    everything = FolderWatch(rendered_led, DetectConfig())
    everything.poll()
    live = FolderWatch(rendered_led, DetectConfig(), led=given)
    live.size = everything.size
    for k in range(0, 130, 9):
        for cam, frames in everything.blobs.items():
            live.blobs.setdefault(cam, {}).update({f: b for f, b in frames.items() if f < k})
        live.lines_cache = None
        live.lines()
    _, n_led, why = live.identify()
    assert live.led and not why and len(live.closed["cam0"]) == 2
    for cam, c in report["cameras"].items():
        assert abs(n_led[cam] - c["n_wand_frames"]) <= 2, (cam, n_led[cam], c["n_wand_frames"])
