"""Known intrinsics read from other calibrations (wandcal.formats.intrinsics): round trips with our
own exports, matching by camera name, and the refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wandcal.calib.camera import Camera, CameraSpec, Intrinsics, Pose, Rig, Wand
from wandcal.formats.export import export_rig
from wandcal.formats.intrinsics import intrinsics_format, match_intrinsics, read_intrinsics
from wandcal.formats.json_io import rig_to_dict

W, H = 1280, 800


def make_rig(seed: int = 0, n_cams: int = 3, names=None) -> Rig:
    rng = np.random.default_rng(seed)
    cams = []
    for k in range(n_cams):
        f = rng.uniform(900, 1500)
        intr = Intrinsics(f, f * rng.uniform(0.99, 1.01), (W - 1) / 2 + rng.uniform(-20, 20),
                          (H - 1) / 2 + rng.uniform(-20, 20),
                          [rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), 1e-3 * rng.normal(), 1e-3 * rng.normal(),
                           0.01 * rng.normal()])
        R = Pose(np.eye(3), np.zeros(3)).R
        cams.append(Camera(names[k] if names else f"cam{k + 1}", W, H, intr, Pose(R, [100.0 * k, 0.0, 3000.0])))
    return Rig(tuple(cams), "origin")


def specs_of(rig: Rig) -> list:
    return [CameraSpec(c.name, c.width, c.height) for c in rig.cameras]


def assert_same_intrinsics(rig: Rig, known: dict, atol: float = 0.0) -> None:
    assert list(known) == rig.names
    for cam in rig.cameras:
        k = known[cam.name]
        np.testing.assert_allclose(k.K, cam.intrinsics.K, rtol=0, atol=atol)
        np.testing.assert_allclose(k.dist, cam.intrinsics.dist, rtol=0, atol=atol)


@pytest.mark.parametrize("fmt, expected", [("anipose", "anipose"), ("opencv", "opencv")])
def test_our_exports_read_back_exactly(tmp_path, fmt, expected):
    # anipose writes repr floats and OpenCV 17 significant digits: both read back bit-exactly
    rig = make_rig(names=["left", "right", "top"])
    out = tmp_path / ("calibration.toml" if fmt == "anipose" else "calibration.yml")
    export_rig(rig, fmt, out)
    known = read_intrinsics(out)
    assert known.format == expected and known.sizes == {n: (W, H) for n in rig.names}
    assert_same_intrinsics(rig, known.cameras)


def test_easywand_profile_export_reads_back(tmp_path):
    # the profile is written with repr floats and AR = fy / fx chosen so that f * AR is fy again,
    # and the principal point goes through the 1-based pixel shift: equal to rounding (1e-9 px)
    rig = make_rig()
    out = tmp_path / "easywand_dltCoefs.csv"
    rig = Rig(tuple(Camera(c.name, c.width, c.height, c.intrinsics, Pose(c.pose.R, [c.pose.t[0], 5.0, 3000.0]))
                    for c in rig.cameras), "origin")
    export_rig(rig, "easywand", out)
    known = read_intrinsics(tmp_path / "easywand_profile.txt")
    assert known.format == "camera profile"
    assert_same_intrinsics(rig, known.cameras, atol=1e-9)


def test_rig_json_and_intrinsics_json(tmp_path):
    rig = make_rig()
    (tmp_path / "rig.json").write_text(json.dumps(rig_to_dict(rig, Wand(70.0, 140.0))))
    known = read_intrinsics(tmp_path / "rig.json")
    assert known.format == "rig.json"
    assert_same_intrinsics(rig, known.cameras)
    data = {c.name: {"model": "pinhole", "K": c.intrinsics.K.tolist(), "dist": c.intrinsics.dist.tolist()}
            for c in rig.cameras}
    (tmp_path / "intrinsics.json").write_text(json.dumps(data))
    known = read_intrinsics(tmp_path / "intrinsics.json")
    assert known.format == "intrinsics.json" and known.sizes == {}
    assert_same_intrinsics(rig, known.cameras)
    assert intrinsics_format(tmp_path / "rig.json") == "rig.json"


def test_a_subset_is_matched_by_name(tmp_path):
    rig = make_rig()
    data = {"cam2": {"model": "pinhole", "K": rig["cam2"].intrinsics.K.tolist(), "dist": [0, 0, 0, 0, 0]}}
    (tmp_path / "intrinsics.json").write_text(json.dumps(data))
    matched = match_intrinsics(read_intrinsics(tmp_path / "intrinsics.json"), specs_of(rig))
    assert list(matched) == ["cam2"]


def test_import_writes_what_calibrate_reads(tmp_path):
    # wandcal import's intrinsics.json: the profile converted to OpenCV pixels, read back the same
    from wandcal.formats.easywand import profile_intrinsics, read_camera_profile

    (tmp_path / "profile.txt").write_text("1 1700 2560 1600 1281.5 800.5 1 -0.1 0.05 0.001 -0.002 0.01\n"
                                          "2 1750 2560 1600 1270 790 1.001 0 0 0 0 0\n")
    direct = read_intrinsics(tmp_path / "profile.txt")
    expect = [profile_intrinsics(c, "top-left") for c in read_camera_profile(tmp_path / "profile.txt").cameras]
    assert direct.names == ["cam1", "cam2"] and direct.sizes == {"cam1": (2560, 1600), "cam2": (2560, 1600)}
    for k, e in zip(direct.cameras.values(), expect):
        np.testing.assert_array_equal(k.K, e.K)
        np.testing.assert_array_equal(k.dist, e.dist)
    assert direct.cameras["cam1"].cx == 1280.5  # 1-based MATLAB pixels to OpenCV's


def _intrinsics_json(tmp_path, entry: dict, name: str = "cam1"):
    path = tmp_path / "intrinsics.json"
    path.write_text(json.dumps({name: entry}))
    return path


GOOD_K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 400.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize("entry, words", [
    ({"model": "kb", "K": GOOD_K, "dist": [0, 0, 0, 0]}, 'model must be "pinhole"'),
    ({"model": "fisheye", "K": GOOD_K, "dist": [0] * 5}, "a fisheye camera's dist must be the 4 terms"),
    ({"K": [[-5.0, 0, 640], [0, 1000, 400], [0, 0, 1]], "dist": [0] * 5}, "focal lengths must be positive"),
    ({"K": GOOD_K, "dist": [0, 0, 0, 0]}, "dist must be the 5 terms"),
    ({"K": GOOD_K[:2], "dist": [0] * 5}, "K must be 3x3"),
    ({"K": [[1000.0, 3.0, 640.0], [0.0, 1000.0, 400.0], [0.0, 0.0, 1.0]], "dist": [0] * 5}, "K must be"),
    ({"dist": [0] * 5}, "missing key 'K'"),
])
def test_bad_intrinsics_are_refused_naming_file_and_camera(tmp_path, entry, words):
    path = _intrinsics_json(tmp_path, entry)
    with pytest.raises(ValueError, match="intrinsics.json: camera 'cam1'") as e:
        read_intrinsics(path)
    assert words in str(e.value)


def test_non_finite_refused(tmp_path):
    path = tmp_path / "intrinsics.json"
    path.write_text('{"cam1": {"K": [[1000, 0, 640], [0, 1000, 400], [0, 0, 1]], "dist": [NaN, 0, 0, 0, 0]}}')
    with pytest.raises(ValueError, match="intrinsics.json"):
        read_intrinsics(path)


def test_fisheye_in_rig_json_is_read(tmp_path):
    """A fisheye camera of rig.json is read as one (the calibrate stage refuses it for now:
    tests/pipeline/test_fisheye_files.py); with 5 dist numbers it is refused, naming it."""
    rig = make_rig()
    d = rig_to_dict(rig, Wand(70.0, 140.0))
    d["cameras"][1]["model"] = "fisheye"
    d["cameras"][1]["dist"] = [0.02, -0.01, 0.001, 0.0]
    (tmp_path / "rig.json").write_text(json.dumps(d))
    known = read_intrinsics(tmp_path / "rig.json")
    assert known.cameras["cam2"].is_fisheye and known.cameras["cam2"].dist.tolist() == [0.02, -0.01, 0.001, 0.0]
    assert not known.cameras["cam1"].is_fisheye
    d["cameras"][1]["dist"] = [0.0] * 5
    (tmp_path / "rig.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"rig.json: cameras\[1\] \('cam2'\)\.dist \(fisheye k1, k2, k3, k4\) must be a "
                                         r"length-4 array"):
        read_intrinsics(tmp_path / "rig.json")


def test_unknown_camera_and_size_mismatch(tmp_path):
    rig = make_rig()
    path = _intrinsics_json(tmp_path, {"K": GOOD_K, "dist": [0] * 5}, name="cam9")
    with pytest.raises(ValueError, match=r"camera\(s\) cam9 are not in the session"):
        match_intrinsics(read_intrinsics(path), specs_of(rig))
    export_rig(rig, "anipose", tmp_path / "calibration.toml")
    small = [CameraSpec(s.name, s.width, s.height if s.name != "cam2" else 720) for s in specs_of(rig)]
    with pytest.raises(ValueError, match=r"camera cam2: .*calibration.toml gives the image size 1280x800, "
                                         r"cameras.json 1280x720"):
        match_intrinsics(read_intrinsics(tmp_path / "calibration.toml"), small)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="nope.txt: file not found"):
        read_intrinsics(tmp_path / "nope.txt")
    (tmp_path / "bad.toml").write_text("[cam_0\nname = 1")
    with pytest.raises(ValueError, match="bad.toml: invalid TOML"):
        read_intrinsics(tmp_path / "bad.toml")
    (tmp_path / "profile.txt").write_text("1 1700 2560\n")
    with pytest.raises(ValueError, match="profile.txt: line 1: expected 7 values"):
        read_intrinsics(tmp_path / "profile.txt")
    (tmp_path / "empty.yml").write_text("%YAML:1.0\n---\nunits: mm\n")
    with pytest.raises(ValueError, match="empty.yml: no n_cameras"):
        read_intrinsics(tmp_path / "empty.yml")


# ------------------------------------------------------------------------------- calibrate with them

from wandcal.api import calibrate  # noqa: E402
from wandcal.cli import main  # noqa: E402
from wandcal.calib.rotations import rotation_angle_deg  # noqa: E402


def write_known(path, rig: Rig, names=None, scale: float = 1.0) -> None:
    """``intrinsics.json`` of ``rig``'s cameras (``names``: a subset), focals times ``scale``."""
    data = {}
    for c in rig.cameras:
        if names is None or c.name in names:
            K = c.intrinsics.K
            K[0, 0] *= scale
            K[1, 1] *= scale
            data[c.name] = {"model": "pinhole", "K": K.tolist(), "dist": c.intrinsics.dist.tolist()}
    path.write_text(json.dumps(data))


@pytest.fixture
def lens_session(tmp_path, scene_factory, session_writer):
    """A work folder of 3 distorted cameras (k1, k2 up to 0.1, pp off centre, fx != fy), 80 wand
    samples with 0.2 px noise, seed 4."""
    scene = scene_factory(seed=4, n_samples=80, noise_px=0.2, distortion=True)
    folder = tmp_path / "work"
    session_writer(folder, scene)
    return folder, scene


def test_fixed_holds_the_known_intrinsics_and_fits_the_poses(tmp_path, lens_session):
    """The true intrinsics given and held: the rig keeps them to the bit, and the poses come out
    within 0.05 deg (measured 0.013-0.017 deg over seeds 4-6 at 0.2 px noise; the same sessions
    without known intrinsics: 3.2-6.4 deg, 80 samples being too few to find the lenses)."""
    folder, scene = lens_session
    write_known(tmp_path / "known.json", scene.rig)
    cal = calibrate(folder, scene.wand, intrinsics="fixed", intrinsics_from=tmp_path / "known.json")
    report = cal.report["intrinsics"]
    assert report["mode"] == "fixed" and report["model"] == "fixed"
    assert report["from"] == str(tmp_path / "known.json") and report["format"] == "intrinsics.json"
    assert all(c == {"known": True, "refined": []} for c in report["cameras"].values())
    truth = {c.name: c for c in scene.rig.cameras}
    ref = truth[cal.report["reference"]].pose
    for cam in cal.rig.cameras:
        np.testing.assert_array_equal(cam.intrinsics.K, truth[cam.name].intrinsics.K)
        np.testing.assert_array_equal(cam.intrinsics.dist, truth[cam.name].intrinsics.dist)
        rel_true = ref.inverse().then(truth[cam.name].pose)
        assert rotation_angle_deg(rel_true.R, cam.pose.R) < 0.05, cam.name


def test_the_work_folders_intrinsics_json_is_read_and_the_prior_is_the_default(lens_session):
    folder, scene = lens_session
    write_known(folder / "intrinsics.json", scene.rig, names={"cam0", "cam2"})
    cal = calibrate(folder, scene.wand)
    report = cal.report["intrinsics"]
    assert report["mode"] == "prior" and report["from"] == str(folder / "intrinsics.json")
    assert report["model"] == cal.report["bundle"]["model"]
    assert {n: c["known"] for n, c in report["cameras"].items()} == {"cam0": True, "cam1": False, "cam2": True}
    assert "prior" in report["cameras"]["cam0"] and "prior" not in report["cameras"]["cam1"]
    assert "f" in report["cameras"]["cam0"]["prior"]  # every model frees f: the prior acted on it
    summary = cal.summary()
    assert "known intrinsics (prior: a start and a prior)" in summary and "none for cam1" in summary


def test_intrinsics_from_overrides_the_work_folders_file(tmp_path, lens_session):
    folder, scene = lens_session
    write_known(folder / "intrinsics.json", scene.rig, scale=1.3)  # wrong focals, not to be used
    write_known(tmp_path / "right.json", scene.rig)
    cal = calibrate(folder, scene.wand, intrinsics="fixed", intrinsics_from=tmp_path / "right.json")
    for cam in cal.rig.cameras:
        assert cam.intrinsics.fx == scene.rig[cam.name].intrinsics.fx


def test_free_starts_from_them_without_a_prior(tmp_path, lens_session):
    folder, scene = lens_session
    write_known(tmp_path / "known.json", scene.rig)
    cal = calibrate(folder, scene.wand, intrinsics="free", intrinsics_from=tmp_path / "known.json")
    report = cal.report["intrinsics"]
    assert report["mode"] == "free" and all("prior" not in c for c in report["cameras"].values())
    assert all(c["refined"][:1] == ["f"] for c in report["cameras"].values())


def test_mode_and_known_values_are_in_the_cache_keys(tmp_path, lens_session):
    folder, scene = lens_session
    write_known(tmp_path / "known.json", scene.rig)
    out = tmp_path / "out"
    first = calibrate(folder, scene.wand, out=out, intrinsics="fixed", intrinsics_from=tmp_path / "known.json")
    assert first.report["stages"]["start"] == "computed"
    again = calibrate(folder, scene.wand, out=out, intrinsics="fixed", intrinsics_from=tmp_path / "known.json")
    assert again.report["stages"]["start"] == "reused" and again.report["stages"]["bundle"] == "reused"
    free = calibrate(folder, scene.wand, out=out, intrinsics="free", intrinsics_from=tmp_path / "known.json")
    assert free.report["stages"]["start"] == "computed"
    write_known(tmp_path / "known.json", scene.rig, scale=1.01)
    other = calibrate(folder, scene.wand, out=out, intrinsics="free", intrinsics_from=tmp_path / "known.json")
    assert other.report["stages"]["start"] == "computed"
    plain = calibrate(folder, scene.wand, out=out)
    assert plain.report["stages"]["start"] == "computed" and "intrinsics" not in plain.report


def cli_error(capsys, argv) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("wandcal: error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("mode", ["fixed", "prior", "free"])
def test_cli_modes_without_known_intrinsics_exit_2(tmp_path, capsys, session, mode):
    folder, _ = session
    err = cli_error(capsys, ["calibrate", str(folder), "-o", str(tmp_path / "out"), "--wand", "70,140",
                             "--intrinsics", mode])
    assert f"--intrinsics {mode} needs known intrinsics" in err
    assert not (tmp_path / "out" / "rig.json").exists()


def test_cli_bad_known_intrinsics_exit_2(tmp_path, capsys, session):
    folder, scene = session
    out = ["-o", str(tmp_path / "out"), "--wand", "70,140"]
    write_known(tmp_path / "part.json", scene.rig, names={"cam1"})
    err = cli_error(capsys, ["calibrate", str(folder), *out, "--intrinsics", "fixed", "--intrinsics-from",
                             str(tmp_path / "part.json")])
    assert "--intrinsics fixed holds every camera's intrinsics" in err and "cam0, cam2" in err
    err = cli_error(capsys, ["calibrate", str(folder), *out, "--intrinsics-from", str(tmp_path / "nope.json")])
    assert "nope.json: file not found" in err
    export_rig(Rig(tuple(Camera(c.name, c.width, c.height + 2, c.intrinsics, c.pose) for c in scene.rig.cameras),
                   "origin"), "anipose", tmp_path / "calibration.toml")
    err = cli_error(capsys, ["calibrate", str(folder), *out, "--intrinsics-from", str(tmp_path / "calibration.toml")])
    assert "camera cam0:" in err and "1024x770, cameras.json 1024x768" in err
    assert not (tmp_path / "out" / "rig.json").exists()
