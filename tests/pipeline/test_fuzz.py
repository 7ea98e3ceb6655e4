"""Every reader of an input file under seeded random corruption (issue 18 item 6).

:mod:`wandcal.bench.fuzz` draws each case from ``(seed, reader, case)`` alone; a reader must
accept the corrupted file or refuse it with a one-line ValueError naming the file (the CLI's
exit 2) — never another exception, and never a case past :data:`wandcal.bench.fuzz.HANG_S`.
A failure prints the seed and case number and the call that reproduces it
(``run_case(name, seed, case)``). ``wandcal bench fuzz --cases N --seed S`` runs more.

The case counts (2,860 in all) keep the file at 5 s of CPU (measured: 19 s wall on 2 cores shared
at a load of 6-7); the OpenCV reader forks a child process per file (its parser corrupts its heap
on some malformed matrices), so it runs fewer cases.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from wandcal.bench import fuzz
from wandcal.cli import main

SEED = 2026
CASES = {"OpenCV yml": 60, "scene.toml (preset)": 100}
DEFAULT_CASES = 150


@pytest.mark.parametrize("name", fuzz.target_names())
def test_reader_accepts_or_refuses_with_a_clear_error(name):
    result = fuzz.fuzz_target(name, seed=SEED, cases=CASES.get(name, DEFAULT_CASES))
    assert not result.failures, "\n".join(f.describe() for f in result.failures[:10])
    assert result.accepted + result.refused == result.n_cases
    assert result.refused > 0  # the corruption reaches the checks: a harness that only rewrote the seed fails here


def test_cases_are_reproducible_one_by_one():
    data, what = fuzz.fuzz_input("observations.csv", 7, 11)
    assert fuzz.fuzz_input("observations.csv", 7, 11) == (data, what)
    others = (fuzz.fuzz_input("observations.csv", 7, 12)[0], fuzz.fuzz_input("observations.csv", 8, 11)[0])
    assert data not in others
    outcome = fuzz.run_case("observations.csv", 7, 11)
    assert outcome.case == 11 and outcome.seed == 7 and "run_case('observations.csv', 7, 11)" in outcome.reproduce()


def test_a_failure_names_seed_case_and_how_to_reproduce(monkeypatch):
    """A reader that raises anything but ValueError is reported with its seed and case."""
    target = fuzz.TARGETS[0]
    def read(path):
        if path.read_bytes() != target.seed():
            raise KeyError("boom")
        return target.read(path)

    monkeypatch.setattr(fuzz, "TARGETS", (fuzz.FuzzTarget(target.name, target.file_name, target.seed, read),))
    result = fuzz.fuzz_target(target.name, seed=0, cases=5)
    assert [f.case for f in result.failures] == [0, 1, 2, 3, 4]
    assert all(f.error == "KeyError: 'boom'" for f in result.failures)
    text = result.failures[0].describe()
    assert f"seed 0 case {result.failures[0].case}" in text and "run_case(" in text


def test_hang_is_a_failure(monkeypatch):
    target = fuzz.TARGETS[0]

    def slow(path):
        if path.read_bytes() != target.seed():
            while True:
                np.sqrt(2.0)
        return target.read(path)

    monkeypatch.setattr(fuzz, "TARGETS", (fuzz.FuzzTarget(target.name, target.file_name, target.seed, slow),))
    result = fuzz.fuzz_target(target.name, seed=0, cases=2, hang_s=0.2)
    assert [f.case for f in result.failures] == [0, 1] and result.failures[0].error.startswith("hang")


def test_warnings_are_counted_not_failed(monkeypatch):
    """A warning (numpy's overflow, printed above a user's one-line error) is counted per reader."""
    import warnings

    target = fuzz.TARGETS[0]

    def read(path):
        if path.read_bytes() != target.seed():  # the valid file is read outside the cases, unguarded
            warnings.warn("overflow encountered", RuntimeWarning)
        return target.read(path)

    monkeypatch.setattr(fuzz, "TARGETS", (fuzz.FuzzTarget(target.name, target.file_name, target.seed, read),))
    result = fuzz.fuzz_target(target.name, seed=0, cases=3)
    assert not result.failures and len(result.warned) == 3
    assert result.warned[0].warning.startswith("RuntimeWarning: overflow encountered (test_fuzz.py:")


def test_bench_fuzz_prints_a_row_per_reader(capsys):
    assert main(["bench", "fuzz", "--cases", "3", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "seed 5, 3 cases per reader" in out
    for name in fuzz.target_names():
        assert name in out
    assert main(["bench", "fuzz", "--cases", "0"]) == 2


# --------------------------------------------------------------------------- what the fuzzing found, case by case

def _refused(read, path, *fragments):
    with pytest.raises(ValueError) as e:
        read(path)
    message = str(e.value)
    assert str(path) in message and len(message.splitlines()) == 1, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_opencv_parser_that_dies_is_a_value_error(tmp_path):
    """OpenCV's YAML parser corrupted its heap on some malformed matrices (``free(): invalid next
    size``, found by seed 1); it runs in a child process, and a child that dies is a refusal."""
    from wandcal.formats import intrinsics

    path = tmp_path / "calibration.yml"
    path.write_text("%YAML:1.0\n")
    # SIGKILL, not abort(): pytest's faulthandler would print the child's stack
    _refused(lambda p: intrinsics._in_child(lambda q: os.kill(os.getpid(), signal.SIGKILL), p), path,
             "its parser died: signal 9")
    assert intrinsics._in_child(lambda q: [("cam0", q.name)], path) == [("cam0", "calibration.yml")]


def test_opencv_errors_of_the_bindings_are_refusals(tmp_path):
    """cv2.FileStorage raised SystemError (an exception set) on a bad indentation, cv2.error on a
    matrix whose data are not numbers (seed 0, cases 2 and 7)."""
    from wandcal.formats.intrinsics import read_intrinsics

    path = tmp_path / "calibration.yml"
    path.write_text("%YAML:1.0\n---\nn_cameras: 1\n  camera_0_K: 3\n camera_0_dist: [\n")
    _refused(read_intrinsics, path, "not an OpenCV FileStorage file")
    path.write_text('%YAML:1.0\n---\nn_cameras: 1\ncamera_0_K: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n'
                    '   data: [ "a", "b" ]\ncamera_0_dist: [ 0, 0, 0, 0, 0 ]\n')
    _refused(read_intrinsics, path)
    path.write_text("%YAML:1.0\n---\nn_cameras: .nan\n")
    _refused(read_intrinsics, path, "n_cameras must be a whole number")


def test_toml_integers_beyond_4300_digits(tmp_path):
    """tomllib raises a plain ValueError (not TOMLDecodeError) for them: it named no file."""
    from wandcal.formats.intrinsics import read_intrinsics
    from wandcal.render_cmd import load_render_scene

    huge = "9" * 5000
    path = tmp_path / "calibration.toml"
    path.write_text(f"[cam_0]\nname = \"cam0\"\nsize = [{huge}, 480]\n")
    _refused(read_intrinsics, path, "invalid TOML")
    path = tmp_path / "scene.toml"
    path.write_text(f'preset = "ci-small"\nn_frames = {huge}\n')
    _refused(load_render_scene, path, "invalid TOML")


def test_numbers_beyond_int64_and_float(tmp_path):
    """check_number raised TypeError for an int beyond int64 (np.isfinite); a size of inf raised
    OverflowError (int(inf)); a frame beyond int64 OverflowError (np.asarray(frames, int64))."""
    from wandcal.calib.camera import CameraSpec
    from wandcal.formats.blobs_csv import read_blobs_csv
    from wandcal.formats.intrinsics import read_intrinsics
    from wandcal.formats.observations_csv import read_observations_csv
    from wandcal.render_cmd import load_render_scene
    from wandcal.stages.ingest import read_timestamps_csv

    scene = tmp_path / "scene.toml"
    scene.write_text('preset = "ci-small"\n[wand]\nab_mm = 99999999999999999999\nbc_mm = 140.0\n')
    assert load_render_scene(scene).scene.wand.ab_mm == 1e20  # a finite number, taken as it is
    scene.write_text(f'preset = "ci-small"\n[wand]\nab_mm = {"9" * 400}\nbc_mm = 140.0\n')
    _refused(load_render_scene, scene, "wand.ab_mm must be a positive number")
    toml = tmp_path / "calibration.toml"
    toml.write_text("[cam_0]\nname = \"cam0\"\nsize = [inf, 480]\nmatrix = [[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], "
                    "[0.0, 0.0, 1.0]]\ndistortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n")
    _refused(read_intrinsics, toml, "size must be two positive whole numbers")
    specs = [CameraSpec("cam0", 640, 480)]
    big = "99999999999999999999"
    obs = tmp_path / "observations.csv"
    obs.write_text(f"camera,frame,marker,u,v\ncam0,1,A,10,10\ncam0,{big},B,20,20\n")
    _refused(lambda p: read_observations_csv(p, specs), obs, "line 3: frame must be an integer of at most 19 digits")
    blobs = tmp_path / "blobs.csv"
    blobs.write_text(f"camera,frame,time_s,u,v\ncam0,{big},,10,10\n")
    _refused(lambda p: read_blobs_csv(p, specs), blobs, "line 2: frame must be an integer of at most 19 digits")
    stamps = tmp_path / "timestamps.csv"
    stamps.write_text(f"frame,time_s\n1,0.5\n-{big},0.6\n")
    _refused(read_timestamps_csv, stamps, "line 3: frame must be an integer of at most 19 digits")


def test_digit_runs_beyond_4300_digits(tmp_path):
    """natural_key (points.csv's ids, camera names) and DLTdv headers called int() on any run of
    digits: 4300 or more raised a ValueError that named no file."""
    from wandcal.calib.camera import CameraSpec
    from wandcal.calib.observations import natural_key
    from wandcal.formats.dltdv import TOOL
    from wandcal.formats.points_csv import read_points_csv

    names = ["cam10", "cam2", "cam02", "cam" + "9" * 5000, "cam1"]
    assert sorted(names, key=natural_key) == ["cam1", "cam02", "cam2", "cam10", "cam" + "9" * 5000]
    points = tmp_path / "points.csv"
    points.write_text(f"camera,point,u,v\ncam0,{'7' * 5000},10,10\ncam0,2,20,20\n")
    assert read_points_csv(points, [CameraSpec("cam0", 640, 480)]).point_ids == ("2", "7" * 5000)
    wand = tmp_path / "wandpts.csv"
    wand.write_text(f"pt1_cam1_X,pt1_cam1_Y,pt2_cam{'1' * 5000}_X,pt2_cam1_Y\n1,2,3,4\n")
    message = _refused(TOOL.read_wand_points, wand, "is not a DLTdv column name")
    assert len(message) < 400


def test_rig_json_whose_cameras_are_not_a_list(tmp_path):
    """As known intrinsics, ``"cameras": 5`` raised TypeError (enumerate(5)) before the rig's checks."""
    from wandcal.formats.intrinsics import read_intrinsics

    path = tmp_path / "rig.json"
    path.write_text('{"format": "wandcal-rig/1", "units": "mm", "cameras": 5}')
    _refused(read_intrinsics, path, "cameras must be a non-empty array")


def test_found_by_seed_7(tmp_path):
    """Seed 7 (2,000 cases per reader): a scene camera whose up overflows (1e308) gave a
    ValueError about R without the file; JSON arrays nested 500 deep a RecursionError; an OpenCV
    string that is not UTF-8 a UnicodeDecodeError without the file; a profile whose f x AR
    overflows a ValueError about fy without the file."""
    from wandcal.formats.easywand import read_camera_profile
    from wandcal.formats.intrinsics import read_intrinsics
    from wandcal.formats.json_io import read_cameras_json
    from wandcal.render_cmd import load_render_scene

    scene = tmp_path / "scene.toml"
    scene.write_text(fuzz._SCENE_TOML.replace("up = [0.0, 0.0, 1.0]", "up = [0.0, 0.0, 1e308]"))  # case 1631
    _refused(load_render_scene, scene, "cameras[0]: position_mm, look_at_mm and up give no camera pose")
    cameras = tmp_path / "cameras.json"
    cameras.write_text("[" * 5000 + "]" * 5000)
    _refused(read_cameras_json, cameras, "nested too deeply")
    yml = tmp_path / "calibration.yml"
    yml.write_bytes(b'%YAML:1.0\n---\nn_cameras: 1\ncamera_0_name: "\xa0\xa1"\n'
                    b"camera_0_K: [ 600., 0., 320., 0., 600., 240., 0., 0., 1. ]\n"
                    b"camera_0_dist: [ 0., 0., 0., 0., 0. ]\n")
    _refused(read_intrinsics, yml, "not UTF-8 text")
    profile = tmp_path / "profile.txt"
    profile.write_text("1 640 640 480 320 240 1e308\n")
    _refused(read_camera_profile, profile, "line 1: f x AR (the focal length fy) must be a finite number")
