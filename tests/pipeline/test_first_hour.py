"""A new user's mistakes, through the command line (issue 19): each is refused before any work
with exit 2 and the words the user needs, and the summary says what happened."""

import json
import shutil

import pytest

from wandcal.cli import main
from wandcal.renders.sample_session import FRAMES_DIR, SAMPLE_DIR


def test_one_camera_frames_folder_is_refused_before_detecting(tmp_path, capsys):
    frames = tmp_path / "frames"
    shutil.copytree(FRAMES_DIR / "cam1", frames / "cam1")
    out = tmp_path / "out"
    assert main(["calibrate", str(frames), "-o", str(out), "--wand", "70,140"]) == 2
    err = capsys.readouterr().err
    assert "only one camera found (cam1)" in err and "two or more cameras" in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (out / "work").exists()  # nothing detected


def test_one_camera_work_folder_is_refused(tmp_path, capsys):
    work = tmp_path / "work"
    work.mkdir()
    (work / "cameras.json").write_text('{"cam0": {"width": 1024, "height": 768}}')
    lines = (SAMPLE_DIR / "observations.csv").read_text().splitlines()
    (work / "observations.csv").write_text("\n".join([lines[0]] + [r for r in lines[1:] if r.startswith("cam0,")]))
    assert main(["calibrate", str(work), "-o", str(tmp_path / "out"), "--wand", "70,140"]) == 2
    err = capsys.readouterr().err
    assert "cameras.json: only one camera found (cam0)" in err, err


@pytest.mark.parametrize("wand,hint", [("0.07,0.14", "--wand 70,140"), ("0.2896", "--wand 289.6")])
def test_a_wand_in_metres_is_refused(tmp_path, capsys, wand, hint):
    assert main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "out"), "--wand", wand]) == 2
    err = capsys.readouterr().err
    assert "millimetres" in err and "metres" in err and hint in err, err
    assert not (tmp_path / "out").exists()


def test_origin_legs_without_origin_is_refused(tmp_path, capsys):
    rc = main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "out"), "--wand", "70,140",
               "--origin-legs", "300,400"])
    err = capsys.readouterr().err
    assert rc == 2 and "--origin-legs is given without --origin" in err, err
    assert not (tmp_path / "out").exists()


def test_summary_names_the_world_frame_the_wand_score_and_the_time(tmp_path, capsys):
    assert main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "out"), "--wand", "70,140"]) == 0
    out = capsys.readouterr().out
    assert "world frame: camera cam0 (its centre the origin" in out, out
    assert "wand score" in out and "100 x std / mean of the reconstructed |AC|" in out, out
    for step in ("input", "synchronize", "start", "bundle"):
        assert f"{step} " in out.split("time: ")[1], out
    # the bundle step's parts (issue 17): auto's model choice is timed apart, in the report and the summary
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    parts = report["timings_s"]["bundle_parts"]
    assert set(parts) == {"wand_poses", "model_choice", "rounds", "uncertainty"}, parts
    assert 0 < parts["model_choice"] and sum(parts.values()) <= report["timings_s"]["bundle"] + 1e-6, parts
    assert f"(model choice {parts['model_choice']:.1f} s)" in out.split("time: ")[1], out
    # Coverage: the report's per-camera figures, and the summary's lines built from them.
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    cams = report["cameras"]
    line = next(x for x in out.splitlines() if x.startswith("image covered by the wand: "))
    for name, cam in cams.items():
        cov = cam["coverage"]
        assert 0 < cov["covered_pct"] < 100 and len(cov["regions"]) == 9, cov
        assert f"{name} {cov['covered_pct']:.0f} %" in line
        missing = [r for r, pct in cov["regions"].items() if pct < 25]
        assert cov["missing"] == missing
        reached = [r for r in cov["regions"] if r not in missing]
        if 0 < len(missing) <= 4:
            assert f"{name} ({', '.join(missing)})" in out
        elif missing:  # most regions missed: the few reached are named instead
            assert f"{name} (everywhere but the {', '.join(reached)})" in out or (not reached and
                                                                                 f"{name} (everywhere)" in out)
    # The uncertainties of report.json, one standard deviation, in the camera table.
    assert "sd_focal_px  sd_rot_deg  sd_pos_mm" in out
    for name, u in report["uncertainties"].items():
        row = next(x for x in out.splitlines() if x.startswith(f"{name} "))
        assert row.split()[-3:] == [f"{u['f_px']:.2f}", f"{u['rotation_deg']:.4f}", f"{u['position_mm']:.2f}"], row


def test_view_without_a_display_suggests_the_web_viewer(tmp_path, capsys, monkeypatch):
    """No X11/Wayland display: exit 2 with the --web command to run instead, not rerun's own
    window-system error; --bind needs --web."""
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("the display check applies on Linux")
    recording = tmp_path / "recording.rrd"
    recording.write_bytes(b"")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(recording)]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and f"wandcal view {recording} --web" in err, err
    assert main(["view", str(recording), "--bind", "0.0.0.0"]) == 2
    assert "--bind is for the web viewer" in capsys.readouterr().err


def test_viewer_command_passes_web_and_bind():
    from wandcal.viz.viewer import has_display, viewer_command

    cmd = viewer_command("r.rrd", web=True, bind="0.0.0.0")
    assert cmd[-4:] == ["--bind", "0.0.0.0", "--web-viewer", "r.rrd"]
    assert viewer_command("r.rrd", web=True)[-4:] == ["--bind", "127.0.0.1", "--web-viewer", "r.rrd"]  # loopback by default
    assert viewer_command("r.rrd")[-1] == "r.rrd" and "--web-viewer" not in viewer_command("r.rrd")
    if sys_linux():
        assert has_display({"DISPLAY": ":0"}) and has_display({"WAYLAND_DISPLAY": "wayland-0"})
        assert not has_display({})


def sys_linux() -> bool:
    import sys

    return sys.platform.startswith("linux")


def test_a_wrong_origin_folder_keeps_the_rig(tmp_path, capsys):
    """--origin naming the wand session instead of its origin/ capture: the calibration stands,
    so rig.json and report.json are written in the reference camera's frame, and the exit is 1
    with what to check; a missing --origin folder is refused before any work (exit 2)."""
    out = tmp_path / "out"
    rc = main(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--origin", str(FRAMES_DIR)])
    err = capsys.readouterr().err
    assert rc == 1 and "the world frame could not be set" in err and "rig was written in the frame of camera cam0" \
        in err and "origin triangle's capture" in err, err
    import json

    rig = json.loads((out / "rig.json").read_text())
    report = json.loads((out / "report.json").read_text())
    assert rig["world"]["frame"] == "camera:cam0" and report["world_frame"] == "camera:cam0"
    assert report["origin"]["origin_dir"] == str(FRAMES_DIR) and report["origin"]["error"]
    rc = main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "o2"), "--wand", "70,140", "--origin",
               str(tmp_path / "nowhere")])
    assert rc == 2 and "no such folder (--origin" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()


def test_swapped_origin_legs_keep_the_rig_and_name_the_legs_to_try(tmp_path, capsys):
    """--origin-legs given swapped: the triangle is found with X and Y exchanged, so Z = X x Y
    points away from every camera. Refused (exit 1) naming the legs to try, the rig kept in the
    reference camera's frame; with --origin-below the flipped frame is what the user asked for."""
    import json

    legs = json.loads((FRAMES_DIR / "ground_truth" / "origin.json").read_text())
    lx, ly = float(legs["leg_x_mm"]), float(legs["leg_y_mm"])
    swapped = f"{ly:g},{lx:g}"
    args = ["calibrate", str(FRAMES_DIR), "--wand", "70,140", "--origin", str(FRAMES_DIR / "origin"),
            "--origin-legs", swapped]
    out = tmp_path / "out"
    rc = main([*args, "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "none of the 3 cameras is on its +Z side" in err and f"give the legs as {lx:g},{ly:g}" in err, err
    assert json.loads((out / "rig.json").read_text())["world"]["frame"] == "camera:cam0"
    rc = main([*args, "-o", str(tmp_path / "below"), "--origin-below"])
    assert rc == 0, capsys.readouterr().err
    rig = json.loads((tmp_path / "below" / "rig.json").read_text())
    assert rig["world"]["frame"] == "origin"
    assert all(c["t"][2] != 0 for c in rig["cameras"])
    rc = main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "o3"), "--wand", "70,140", "--origin-below"])
    assert rc == 2 and "--origin-below) is given without an origin folder" in capsys.readouterr().err
    assert not (tmp_path / "o3").exists()


def test_an_origin_folder_without_cameras_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "origin").mkdir()
    rc = main(["calibrate", str(SAMPLE_DIR), "-o", str(tmp_path / "out"), "--wand", "70,140", "--origin",
               str(tmp_path / "origin")])
    err = capsys.readouterr().err
    assert rc == 2 and "no camera folders or videos" in err and not (tmp_path / "out").exists(), err
