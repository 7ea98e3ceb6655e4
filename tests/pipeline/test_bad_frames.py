"""The frames-level bad-input matrix (issue 18 item 5), through the CLI.

Each case starts from a trimmed copy of the committed frames sample (3 cameras x 80 frames, with
``timestamps.csv``), breaks one thing, and runs ``wandcal detect`` (or ``calibrate`` where the
outcome is the calibration's). Each ends in one of two ways a user can act on: exit 2 with a
message naming the file, camera or folder at fault and nothing written; or the run goes on and
the report names and counts what was set aside. Never a traceback.
"""

from __future__ import annotations

import json
import os
import shutil

import cv2
import numpy as np
import pytest

from wandcal.cli import main
from wandcal.renders.sample_session import FRAMES_DIR

N_FRAMES = 80
CAMERAS = ("cam0", "cam1", "cam2")


@pytest.fixture
def frames(tmp_path):
    """A writable copy of the sample's first ``N_FRAMES`` frames per camera (no origin, no truth)."""
    dst = tmp_path / "frames"
    for cam in CAMERAS:
        (dst / cam).mkdir(parents=True)
        for png in sorted((FRAMES_DIR / cam).glob("*.png"))[:N_FRAMES]:
            shutil.copy(png, dst / cam / png.name)
        shutil.copy(FRAMES_DIR / cam / "timestamps.csv", dst / cam / "timestamps.csv")
    return dst


def _detect(frames, work, capsys, *extra) -> tuple[int, str, dict | None]:
    rc = main(["detect", str(frames), "-o", str(work), *extra])
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    path = work / "detect_report.json"
    return rc, err, json.loads(path.read_text()) if path.exists() else None


def _calibrate(frames, out, capsys, *extra) -> tuple[int, str, dict | None]:
    rc = main(["calibrate", str(frames), "-o", str(out), "--wand", "70,140", *extra])
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    path = out / "report.json"
    return rc, err, json.loads(path.read_text()) if path.exists() else None


def _pngs(folder):
    return sorted(folder.glob("*.png"))


def _rewrite(folder, fn):
    for png in _pngs(folder):
        cv2.imwrite(str(png), fn(cv2.imread(str(png), cv2.IMREAD_UNCHANGED)))


def _timestamps(folder, rows, header="frame,time_s"):
    (folder / "timestamps.csv").write_text(header + "\n" + "".join(r + "\n" for r in rows))


def _times(folder) -> dict:
    lines = (folder / "timestamps.csv").read_text().split()[1:]
    return {int(a): b for a, b in (x.split(",") for x in lines)}


# --------------------------------------------------------------------------- one camera set aside, the rest run

def test_mixed_resolutions_leave_the_camera_out_naming_a_file(frames, tmp_path, capsys):
    img = cv2.imread(str(frames / "cam1" / "000010.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(frames / "cam1" / "000010.png"), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)))
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and set(rep["cameras"]) == {"cam0", "cam2"}
    assert "mixed resolutions" in rep["problems"]["cam1"] and "000010.png" in rep["problems"]["cam1"]


@pytest.mark.parametrize("level", [0, 255], ids=["all black", "all saturated"])
def test_a_camera_without_any_blob_is_left_out_of_the_calibration(frames, tmp_path, capsys, level):
    _rewrite(frames / "cam2", lambda im: np.full_like(im, level))
    rc, err, rep = _calibrate(frames, tmp_path / "out", capsys)
    assert rc == 0, err
    assert rep["detection"]["cameras"]["cam2"]["n_blobs"] == 0
    assert set(rep["cameras"]) == {"cam0", "cam1"}
    assert [x["camera"] for x in rep["left_out"]] == ["cam2"] and "no frame" in rep["left_out"][0]["reason"]


def test_duplicate_frame_numbers_name_both_files(frames, tmp_path, capsys):
    shutil.copy(frames / "cam0" / "000005.png", frames / "cam0" / "5.png")
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and "cam0" not in rep["cameras"]
    assert "000005.png and 5.png both have frame number 5" in rep["problems"]["cam0"]


def test_an_empty_camera_folder_is_named(frames, tmp_path, capsys):
    (frames / "cam3").mkdir()
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and "holds no frames" in rep["problems"]["cam3"] and len(rep["cameras"]) == 3


@pytest.mark.parametrize("case, rows, header, words", [
    ("NaN", lambda t: [f"{k},{'nan' if k == 7 else v}" for k, v in t.items()], "frame,time_s",
     "line 9: time_s must be a finite number"),
    ("equal times", lambda t: [f"{k},{t[29] if k == 30 else v}" for k, v in t.items()], "frame,time_s",
     "time_s must increase with the frame number, but frame 30"),
    ("missing row", lambda t: [f"{k},{v}" for k, v in t.items() if k != 33], "frame,time_s", "no time for frame 33"),
    ("wrong header", lambda t: [f"{k},{v}" for k, v in t.items()], "f,t", "line 1: expected the columns frame,time_s"),
    ("not a number", lambda t: [f"{k},{'12:00' if k == 2 else v}" for k, v in t.items()], "frame,time_s",
     "line 4: time_s must be a finite number"),
    ("duplicate row", lambda t: [f"{k},{v}" for k, v in t.items()] + ["4,99"], "frame,time_s",
     "frame 4 listed twice"),
])
def test_a_bad_timestamps_file_leaves_its_camera_out_naming_file_and_line(frames, tmp_path, capsys, case, rows,
                                                                         header, words):
    _timestamps(frames / "cam0", rows(_times(frames / "cam0")), header)
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and set(rep["cameras"]) == {"cam1", "cam2"}, case
    assert "cam0/timestamps.csv" in rep["problems"]["cam0"] and words in rep["problems"]["cam0"], rep["problems"]


def test_timestamps_going_backwards_exit_2_naming_file_and_frame(frames, tmp_path, capsys):
    """A clock that runs backwards is not a camera to leave out but input to fix (issue 16)."""
    times = _times(frames / "cam0")
    _timestamps(frames / "cam0", [f"{k},{times[3] if k == 30 else v}" for k, v in times.items()])
    rc, err, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 2 and rep is None
    assert "cam0/timestamps.csv" in err and "but frame 30" in err and "goes backwards" in err


def test_timestamps_with_extra_columns_and_rows_are_used(frames, tmp_path, capsys):
    times = _times(frames / "cam0")
    last = max(times)
    rows = [f"{k},{v},note" for k, v in times.items()] + [f"{last + j},{float(times[last]) + j},x" for j in (1, 2)]
    _timestamps(frames / "cam0", rows, "frame,time_s,comment")
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and not rep["problems"] and len(rep["cameras"]) == 3
    obs = (tmp_path / "w" / "observations.csv").read_text().splitlines()
    header = obs[0].split(",")
    got = {int(r[header.index("frame")]): r[header.index("time_s")] for r in (x.split(",") for x in obs[1:])
           if r[0] == "cam0"}
    assert got and all(float(got[f]) == float(times[f]) for f in got)


def test_a_damaged_video_exits_2_naming_it(frames, tmp_path, capsys):
    """Issue 16: a video OpenCV cannot decode stops the run (it was one camera left out)."""
    (frames / "cam3.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    rc, err, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 2 and rep is None
    assert "cannot decode video" in err and "cam3.mp4" in err


def test_a_video_shorter_than_its_container_says_uses_the_frames_decoded(frames, tmp_path, capsys, caplog):
    path = frames / "cam3.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (640, 480))
    if not writer.isOpened():
        pytest.skip("OpenCV has no MJPG writer here")
    for png in _pngs(frames / "cam2")[:60]:
        writer.write(cv2.cvtColor(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR))
    writer.release()
    data = path.read_bytes()
    path.write_bytes(data[: int(0.6 * len(data))])  # the header still says 60 frames
    claimed = cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FRAME_COUNT)
    with caplog.at_level("WARNING", logger="wandcal.stages.ingest"):
        rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    n = rep["cameras"]["cam3"]["n_frames"]
    assert rc == 0 and 10 < n < 60 and claimed == 60
    assert f"the container says 60 frames, {n} could be decoded" in caplog.text


# --------------------------------------------------------------------------- handled, counted

def test_a_png_truncated_mid_session_is_skipped_and_counted(frames, tmp_path, capsys):
    png = frames / "cam0" / "000050.png"
    png.write_bytes(png.read_bytes()[: png.stat().st_size // 2])
    (frames / "cam0" / "000051.png").write_bytes(b"")
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    cam = rep["cameras"]["cam0"]
    assert rc == 0 and cam["n_unreadable"] == 2 and cam["n_frames"] == N_FRAMES - 2
    reasons = {u["frame"]: u["reason"] for u in cam["unreadable"]}
    assert reasons == {50: "not a readable image", 51: "zero-byte file"}


def test_a_16_bit_camera_beside_8_bit_ones_detects_the_same_wand(frames, tmp_path, capsys):
    _, _, before = _detect(frames, tmp_path / "w8", capsys)
    _rewrite(frames / "cam1", lambda im: im.astype(np.uint16) * 257)
    rc, _, rep = _detect(frames, tmp_path / "w16", capsys)
    assert rc == 0 and not rep["problems"]
    assert rep["cameras"]["cam1"]["n_wand_frames"] == before["cameras"]["cam1"]["n_wand_frames"] > 0


def test_grey_and_colour_frames_mixed_in_one_camera(frames, tmp_path, capsys):
    _, _, before = _detect(frames, tmp_path / "w0", capsys)
    for png in _pngs(frames / "cam0")[::3]:
        cv2.imwrite(str(png), cv2.cvtColor(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR))
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and rep["cameras"]["cam0"]["n_wand_frames"] == before["cameras"]["cam0"]["n_wand_frames"]


def test_gaps_in_frame_numbers(frames, tmp_path, capsys):
    for k in range(20, 40):
        (frames / "cam1" / f"{k:06d}.png").unlink(missing_ok=True)
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and rep["cameras"]["cam1"]["n_frames"] == len(_pngs(frames / "cam1")) < N_FRAMES - 15


def test_files_that_are_not_frames_are_ignored(frames, tmp_path, capsys, caplog):
    (frames / "cam0" / "notes.txt").write_text("x")
    shutil.copy(frames / "cam0" / "000001.png", frames / "cam0" / "frame.png")  # no frame number
    os.symlink(frames / "cam0", frames / "cam0" / "loop")  # a symlink loop into itself
    os.symlink(frames / "camx", frames / "camx")  # a dangling self-loop as a camera
    with caplog.at_level("WARNING", logger="wandcal.stages.ingest"):
        rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and set(rep["cameras"]) == set(CAMERAS) and rep["cameras"]["cam0"]["n_frames"] == N_FRAMES
    assert "ignored 3 file(s) that are not frames" in caplog.text
    assert all(name in caplog.text for name in ("notes.txt", "frame.png", "loop"))


def test_tiny_frames_give_no_blobs_not_a_crash(frames, tmp_path, capsys):
    _rewrite(frames / "cam2", lambda im: np.zeros((1, 1), np.uint8))
    rc, _, rep = _detect(frames, tmp_path / "w", capsys)
    assert rc == 0 and rep["cameras"]["cam2"]["n_blobs"] == 0


def test_names_with_spaces_and_non_ascii_survive(frames, tmp_path, capsys):
    (frames / "cam0").rename(frames / "cäm 0")
    rc, err, rep = _calibrate(frames, tmp_path / "out dir é", capsys)
    assert rc == 0, err
    assert "cäm 0" in rep["cameras"]
    rig = json.loads((tmp_path / "out dir é" / "rig.json").read_text(encoding="utf-8"))
    assert "cäm 0" in [c["name"] for c in rig["cameras"]]


def test_a_camera_named_like_a_work_file_folder_is_a_camera(frames, tmp_path, capsys):
    (frames / "cam2").rename(frames / "work")
    rc, err, rep = _calibrate(frames, tmp_path / "out", capsys)
    assert rc == 0 and "work" in rep["cameras"], err


# --------------------------------------------------------------------------- refused: exit 2, nothing written

def test_no_camera_at_all(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "readme.txt").write_text("x")
    rc, err, _ = _detect(tmp_path / "f", tmp_path / "w", capsys)
    assert rc == 2 and "no camera folders or videos" in err and not (tmp_path / "w").exists()


def test_no_usable_camera(frames, tmp_path, capsys):
    for cam in CAMERAS:
        shutil.copy(frames / cam / "000005.png", frames / cam / "5.png")
    rc, err, _ = _detect(frames, tmp_path / "w", capsys)
    assert rc == 2 and "no usable camera" in err and all(c in err for c in CAMERAS)
    assert not (tmp_path / "w" / "observations.csv").exists()


def test_output_that_is_a_file(frames, tmp_path, capsys):
    (tmp_path / "w").write_text("keep me")
    rc, err, _ = _detect(frames, tmp_path / "w", capsys)
    assert rc == 2 and str(tmp_path / "w") in err and (tmp_path / "w").read_text() == "keep me"


def test_an_origin_folder_without_cameras_is_refused(frames, tmp_path, capsys):
    (tmp_path / "origin").mkdir()
    rc, err, _ = _calibrate(frames, tmp_path / "out", capsys, "--origin", str(tmp_path / "origin"))
    assert rc == 2 and str(tmp_path / "origin") in err and "no camera" in err
