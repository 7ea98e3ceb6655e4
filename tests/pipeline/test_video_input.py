"""Video that fights back (issue 16), through ``wandcal detect``: the container's time stamps as
frame times (a variable frame rate), frames repeated by the recorder dropped, time stamps that go
backwards (container or timestamps.csv), a file that is not a video, a truncated one, and a codec
OpenCV lacks: each either used as it should be or refused with exit 2 and a one-line message
naming the file (and frame), nothing written.

The videos are small and made here: MPEG-4 part 2 (OpenCV's 'mp4v' writer) and Matroska files
with MJPEG frames written byte by byte (:func:`write_mkv`), which give every frame its own time
stamp (a variable frame rate, or one that goes backwards) or name a codec no decoder has.
"""

from __future__ import annotations

import csv
import json
import struct

import cv2
import numpy as np
import pytest

from wandcal.cli import main
from wandcal.renders.frames import add_streak

N = 30


def _frame(k, n=N):
    """A 160 x 120 IR-like frame: one LED (radius 3 px) on a circle, noise; and its true place."""
    a = 2 * np.pi * k / n
    u, v = 80.0 + 40.0 * np.cos(a), 60.0 + 30.0 * np.sin(a)
    im = np.zeros((120, 160), np.float32)
    add_streak(im, [[u, v]], [3.0], [200.0], 0.8, 4)
    im += 10.0 + np.random.default_rng(k).normal(0.0, 2.0, im.shape)
    return cv2.cvtColor(np.clip(np.rint(im), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR), (u, v)


def _size(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 127 else b"\x01" + n.to_bytes(7, "big")


def _el(eid: bytes, data: bytes) -> bytes:
    return eid + _size(len(data)) + data


def _uint(eid: bytes, v: int) -> bytes:
    return _el(eid, v.to_bytes(4, "big"))


def write_mkv(path, images, times_ms, codec=b"V_MJPEG"):
    """A Matroska file of ``images`` (JPEG-coded) with the given time stamps (ms, one cluster)."""
    h, w = images[0].shape[:2]
    ebml = _el(b"\x1a\x45\xdf\xa3", _uint(b"\x42\x86", 1) + _uint(b"\x42\xf7", 1) + _uint(b"\x42\xf2", 4)
               + _uint(b"\x42\xf3", 8) + _el(b"\x42\x82", b"matroska") + _uint(b"\x42\x87", 2)
               + _uint(b"\x42\x85", 2))
    info = _el(b"\x15\x49\xa9\x66", _uint(b"\x2a\xd7\xb1", 1000000) + _el(b"\x4d\x80", b"t") + _el(b"\x57\x41", b"t"))
    track = _el(b"\xae", _uint(b"\xd7", 1) + _uint(b"\x73\xc5", 1) + _uint(b"\x83", 1) + _el(b"\x86", codec)
                + _el(b"\xe0", _uint(b"\xb0", w) + _uint(b"\xba", h)))
    blocks = b"".join(_el(b"\xa3", b"\x81" + struct.pack(">h", int(t)) + b"\x80"
                          + cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 98])[1].tobytes())
                      for im, t in zip(images, times_ms))
    body = info + _el(b"\x16\x54\xae\x6b", track) + _el(b"\x1f\x43\xb6\x75", _uint(b"\xe7", 0) + blocks)
    path.write_bytes(ebml + _el(b"\x18\x53\x80\x67", body))


def _mp4(path, images):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, images[0].shape[1::-1])
    if not writer.isOpened():
        pytest.skip("OpenCV has no mp4v writer here")
    for im in images:
        writer.write(im)
    writer.release()


def _detect(frames, work, capsys):
    rc = main(["detect", str(frames), "-o", str(work), "--object", "led"])
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return rc, err


def _observations(work) -> dict:
    with open(work / "observations.csv", newline="") as f:
        return {int(r["frame"]): r for r in csv.DictReader(f)}


def test_container_time_stamps_are_the_frame_times(tmp_path, capsys):
    """A variable frame rate: every frame's time is its container time stamp (ms, exact)."""
    times = np.cumsum(np.r_[0, np.random.default_rng(1).integers(25, 60, N - 1)])
    write_mkv(tmp_path / "f" / "cam0.mkv" if (tmp_path / "f").mkdir() is None else None,
              [_frame(k)[0] for k in range(N)], times)
    rc, err = _detect(tmp_path / "f", tmp_path / "w", capsys)
    assert rc == 0, err
    cam = json.loads((tmp_path / "w" / "detect_report.json").read_text())["cameras"]["cam0"]
    assert cam["time_source"] == "container" and cam["n_frames"] == N
    rows = _observations(tmp_path / "w")
    assert len(rows) >= N - 3
    for k, r in rows.items():
        assert float(r["time_s"]) == pytest.approx(times[k] / 1000.0, abs=1e-9)
        assert np.hypot(float(r["u"]) - _frame(k)[1][0], float(r["v"]) - _frame(k)[1][1]) < 0.3  # JPEG q98


def test_a_timestamps_file_wins_over_the_container(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    write_mkv(tmp_path / "f" / "cam0.mkv", [_frame(k)[0] for k in range(N)], [40 * k for k in range(N)])
    (tmp_path / "f" / "cam0.timestamps.csv").write_text("frame,time_s\n" + "".join(f"{k},{5 + k / 30}\n"
                                                                                 for k in range(N)))
    assert _detect(tmp_path / "f", tmp_path / "w", capsys)[0] == 0
    cam = json.loads((tmp_path / "w" / "detect_report.json").read_text())["cameras"]["cam0"]
    assert cam["time_source"] == "timestamps file"
    assert all(float(r["time_s"]) == pytest.approx(5 + k / 30) for k, r in _observations(tmp_path / "w").items())


def test_repeated_frames_are_dropped_and_counted(tmp_path, capsys, caplog):
    """An MPEG-4 video whose recorder wrote frames 10 and 20 twice: the repeats (decoded 11 and 22)
    are dropped, listed, and not measured; the container's 25 fps times kept for the others."""
    (tmp_path / "f").mkdir()
    images = [_frame(k)[0] for k in range(N)]
    images = images[:11] + [images[10]] + images[11:21] + [images[20]] + images[21:]
    _mp4(tmp_path / "f" / "cam0.mp4", images)
    with caplog.at_level("WARNING", logger="wandcal.stages.detect"):
        rc, err = _detect(tmp_path / "f", tmp_path / "w", capsys)
    assert rc == 0, err
    cam = json.loads((tmp_path / "w" / "detect_report.json").read_text())["cameras"]["cam0"]
    assert cam["n_duplicates"] == 2 and cam["duplicates"] == [11, 22] and cam["n_frames"] == N
    rows = _observations(tmp_path / "w")
    assert 11 not in rows and 22 not in rows and len(rows) >= N - 3
    assert all(float(r["time_s"]) == pytest.approx(k / 25.0) for k, r in rows.items())
    assert "camera 'cam0': 2 frame(s) repeat the frame before them" in caplog.text


def _refused(tmp_path, capsys, *words):
    rc, err = _detect(tmp_path / "f", tmp_path / "w", capsys)
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc == 2 and all(w in lines[-1] for w in words), err
    assert not (tmp_path / "w" / "observations.csv").exists() and not (tmp_path / "w" / "detect_report.json").exists()
    return lines[-1]


def test_container_time_stamps_going_backwards_exit_2(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    times = [40 * k for k in range(N)]
    times[12] = 400  # after 440 ms at frame 11
    write_mkv(tmp_path / "f" / "cam0.mkv", [_frame(k)[0] for k in range(N)], times)
    _refused(tmp_path, capsys, "cam0.mkv", "time stamps go backwards at frame 12", "400.000 ms")


@pytest.mark.parametrize("video", [False, True])
def test_a_timestamps_file_going_backwards_exits_2(tmp_path, capsys, video):
    (tmp_path / "f").mkdir()
    rows = "frame,time_s\n" + "".join(f"{k},{(0.2 if k == 9 else k / 30)}\n" for k in range(N))
    if video:
        write_mkv(tmp_path / "f" / "cam0.mkv", [_frame(k)[0] for k in range(N)], [40 * k for k in range(N)])
        (tmp_path / "f" / "cam0.timestamps.csv").write_text(rows)
    else:
        (tmp_path / "f" / "cam0").mkdir()
        for k in range(N):
            cv2.imwrite(str(tmp_path / "f" / "cam0" / f"{k:04d}.png"), _frame(k)[0])
        (tmp_path / "f" / "cam0" / "timestamps.csv").write_text(rows)
    name = "cam0.timestamps.csv" if video else "timestamps.csv"
    _refused(tmp_path, capsys, name, "frame 9 is at 0.2 s and frame 8 at 0.266667 s", "goes backwards")


def test_not_a_video_exits_2(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "cam0.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 5000, np.uint8).tobytes())
    _refused(tmp_path, capsys, "cam0.mp4", "cannot decode video", "not an MP4/MOV, AVI or Matroska header")


def test_a_truncated_video_exits_2(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    path = tmp_path / "f" / "cam0.mp4"
    _mp4(path, [_frame(k)[0] for k in range(N)])
    path.write_bytes(path.read_bytes()[:2000])  # the header, no frame index: nothing decodes
    _refused(tmp_path, capsys, "cam0.mp4", "cannot decode video", "truncated or damaged")


def test_a_codec_opencv_lacks_exits_2_naming_it(tmp_path, capsys):
    (tmp_path / "f").mkdir()
    write_mkv(tmp_path / "f" / "cam0.mkv", [_frame(k)[0] for k in range(3)], [0, 40, 80], codec=b"V_WANDCAL")
    _refused(tmp_path, capsys, "cam0.mkv", "a Matroska file", "codec 'V_WANDCAL' could not be decoded")


@pytest.mark.parametrize("video", ["mp4", False], ids=["mp4", "png"])
def test_the_renderers_duplicated_frames_are_found(tmp_path, video):
    """ci-small rendered as mp4 or PNG (40 frames, seed 2) with 10 % of the frames repeated by the
    recorder (wandcal.renders.footage): the frames dropped as repeats are exactly the ground truth's
    duplicates.csv (measured: 6 of 6 both ways), numbered as the timestamps files number them."""
    import dataclasses

    from wandcal.render_cmd import run_render
    from wandcal.renders.footage import FootageConfig
    from wandcal.renders.presets import ci_small

    scene = dataclasses.replace(ci_small(), footage=FootageConfig(duplicate_rate=0.1))
    run_render(scene, tmp_path / "s", seed=2, n_frames=40, progress=False, video=video)
    assert main(["detect", str(tmp_path / "s"), "-o", str(tmp_path / "w")]) == 0
    with open(tmp_path / "s" / "ground_truth" / "duplicates.csv", newline="") as f:
        truth = sorted((r["camera"], int(r["frame"])) for r in csv.DictReader(f))
    cams = json.loads((tmp_path / "w" / "detect_report.json").read_text())["cameras"]
    found = sorted((n, f) for n, c in cams.items() for f in c.get("duplicates", []))
    assert len(truth) >= 3 and found == truth
    assert {c.get("time_source") for c in cams.values()} == {"timestamps file" if video else None}


def test_a_video_that_opens_but_decodes_no_frame_names_its_codec(tmp_path, capsys):
    """An MPEG-4 file cut inside its index: OpenCV opens it, decodes no frame, and gives the codec's
    fourcc, which the message names (the cut is searched for: where it falls is FFmpeg's business)."""
    (tmp_path / "f").mkdir()
    whole = tmp_path / "whole.mp4"
    _mp4(whole, [_frame(k)[0] for k in range(N)])
    data, path = whole.read_bytes(), tmp_path / "f" / "cam0.mp4"
    for frac in np.linspace(0.90, 0.99, 19):
        path.write_bytes(data[: int(frac * len(data))])
        cap = cv2.VideoCapture(str(path))
        if cap.isOpened() and not cap.read()[0]:
            fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1")
            cap.release()
            break
        cap.release()
    else:
        pytest.skip("no cut of this file that OpenCV opens without decoding a frame")
    _refused(tmp_path, capsys, "cam0.mp4", "opens but decodes no frame", f"codec {fourcc!r}")
