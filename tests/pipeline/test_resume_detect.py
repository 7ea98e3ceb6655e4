"""Resumable detection (:mod:`wandcal.stages.detect_pieces`, issue 18 item 1): a ``wandcal detect``
killed with SIGKILL at random points resumes with only the missing pieces detected and writes the
same files, byte for byte, as an uninterrupted run; pieces of other settings, damaged or foreign
pieces are never trusted; the folder lock still keeps a second writer out.

The work a resumed run did is counted from its report (``resumed``: the pieces and frames it took
from the interrupted run), never timed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.camera import Wand
from wandcal.cli import main
from wandcal.detectors.blobs import BlobConfig
from wandcal.formats.lock import LOCK_NAME
from wandcal.renders.sample_session import FRAMES_DIR
from .conftest import copy_sample_frames
from wandcal.stages import detect_pieces
from wandcal.stages.detect import DETECT_REPORT, DetectConfig, _ChunkResult, run_detect
from wandcal.stages.detect_pieces import PIECES_DIR, PieceStore

RUN_KEYS = ("elapsed_s", "detect_s", "frames_per_s", "jobs", "scheduler", "resumed")
"""Keys of ``detect_report.json`` that say how the detection was run, not what it found."""
N_PIECES = {1: 9, 2: 30}
"""The committed sample's pieces by ``--jobs``: its 3 cameras' 150 frames (149 in cam1) in tasks of
64 frames (DetectConfig's default) with one job, of 15 with two (:func:`wandcal.stages.detect.task_frames`)."""


def _pieces(work: Path) -> list:
    return sorted(work.glob(f"{PIECES_DIR}/*/*.npz"))


def _same_outputs(a: Path, b: Path) -> None:
    """Every file of the work folders ``a`` and ``b`` alike, byte for byte; the detect report less
    :data:`RUN_KEYS`."""
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    for name in names:
        if name == DETECT_REPORT:
            ra, rb = (json.loads((d / name).read_text()) for d in (a, b))
            for r in (ra, rb):
                for k in RUN_KEYS:
                    r.pop(k, None)
            assert ra == rb
        else:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _n_frames(piece: Path) -> int:
    """The frames a piece holds: readable and unreadable."""
    with np.load(piece) as z:
        return z["frames"].size + len(json.loads(z["entry"].tobytes())["bad"])


def _live_in_group(pgid: int) -> list:
    """The processes of process group ``pgid`` that are alive (not zombies), from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def _cli(*argv) -> list:
    return [sys.executable, "-m", "wandcal", "detect", str(FRAMES_DIR), *argv]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted ``wandcal detect`` of the committed sample (in another process), run in
    ``<tmp>/work`` then moved to ``<tmp>/reference`` (the report names the folder it wrote)."""
    tmp = tmp_path_factory.mktemp("resume")
    subprocess.run(_cli("-o", str(tmp / "work")), check=True, capture_output=True)
    (tmp / "work").rename(tmp / "reference")
    return tmp / "reference"


@pytest.mark.parametrize("seed,jobs", [(1, 1), (2, 1), (3, 2)])
def test_a_killed_detection_resumes_with_only_the_missing_pieces(reference, seed, jobs):
    """Killed once ``k`` pieces (random, seeded) are on disk, then run again with ``--jobs 1``:
    it takes every piece on disk at the kill and detects the rest, one task's frames more at most
    (with ``--jobs 2`` the tasks are 15 frames, and resumed into 64-frame chunks)."""
    work = reference.parent / "work"
    n_frames = 150 + 149 + 150  # cam1 lacks a frame
    n_pieces = N_PIECES[jobs]
    k = int(np.random.default_rng(seed).integers(1, n_pieces - 3))
    proc = subprocess.Popen(_cli("-o", str(work), "--jobs", str(jobs)), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)  # its workers in its group
    try:
        deadline = time.monotonic() + 120
        while len(_pieces(work)) < k and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)  # the detection only: its workers see it gone and end
        proc.wait()
        if jobs > 1 and sys.platform.startswith("linux"):
            deadline = time.monotonic() + 30
            while _live_in_group(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not _live_in_group(proc.pid), "worker processes outlived the killed detection"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # whatever is left of it, should the test fail
    on_disk = _pieces(work)
    assert len(on_disk) >= k, "the run ended before it was killed"
    assert not (work / DETECT_REPORT).exists()
    left = n_frames - sum(_n_frames(p) for p in on_disk)
    out = subprocess.run(_cli("-o", str(work)), check=True, capture_output=True, text=True)
    report = json.loads((work / DETECT_REPORT).read_text())
    assert report["resumed"]["pieces"] == len(on_disk)
    detected = n_frames - report["resumed"]["frames"]
    assert detected == left <= n_frames - k  # every piece on disk taken, none redone
    assert "resumed an interrupted detection: " in out.stdout
    assert not (work / PIECES_DIR).exists()  # removed once the files are written
    assert not list(work.glob(".*.tmp")) and not (work / LOCK_NAME).exists()
    _same_outputs(work, reference)
    print(f"seed {seed} --jobs {jobs}: killed at {len(on_disk)} of {n_pieces} pieces (waited for {k}); "
          f"resumed: {report['resumed']}, detected again {detected} of {n_frames} frames")
    shutil.rmtree(work)


# ------------------------------------------------------------------ in this process, small tasks

CONFIG = DetectConfig(chunk_frames=8)
N_KEPT = 40
"""Frames kept per camera of the committed sample (cam1 lacks frame 36): 5 pieces per camera, 15 in all."""


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """The committed sample's first :data:`N_KEPT` frames per camera."""
    folder = tmp_path_factory.mktemp("small") / "frames"
    copy_sample_frames(folder, N_KEPT)
    return folder


def _detect(frames: Path, work: Path, keep_pieces: bool = False, monkeypatch=None, **kw) -> dict:
    if keep_pieces:  # as if killed just before the end: every piece left on disk
        monkeypatch.setattr(detect_pieces.PieceStore, "clear", lambda self: None)
    try:
        return run_detect(frames, work, config=kw.pop("config", CONFIG), progress=False, **kw)
    finally:
        if keep_pieces:
            monkeypatch.undo()


@pytest.fixture(scope="module")
def small_reference(small) -> Path:
    work = small.parent / "work"
    _detect(small, work)
    return work.rename(small.parent / "reference")


def test_pieces_of_the_same_blobs_are_reused_those_of_other_blob_settings_never(small, small_reference, monkeypatch):
    work = small.parent / "work"
    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)
    assert len(_pieces(work)) == 15
    (work / DETECT_REPORT).unlink()
    report = _detect(small, work)  # every piece reused, no frame detected
    assert report["resumed"] == {"pieces": 15, "frames": 3 * N_KEPT - 1}  # cam1 lacks frame 36
    assert not (work / PIECES_DIR).exists()
    _same_outputs(work, small_reference)

    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)
    assert "resumed" not in _detect(small, work, resume=False)  # told not to: every frame detected again
    assert not (work / PIECES_DIR).exists()

    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)
    other = DetectConfig(blobs=BlobConfig(min_area_px=4.0), chunk_frames=8)
    report = _detect(small, work, config=other)  # another blob setting: another fingerprint
    assert "resumed" not in report
    assert not (work / PIECES_DIR).exists()  # the other fingerprint's pieces removed with its own

    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)
    wand = Wand(70.0, 140.0)  # the wand's ratio does not change a blob: the pieces are reused
    resumed = _detect(small, work, wand=wand)
    assert resumed["resumed"]["pieces"] == 15
    work.rename(small.parent / "resumed_wand")
    _detect(small, work, wand=wand)
    _same_outputs(small.parent / "resumed_wand", work)
    shutil.rmtree(work)
    shutil.rmtree(small.parent / "resumed_wand")


def _flip_last_data_byte(path: Path, member: str) -> None:
    """Change the last byte of ``member``'s data inside the ``.npz`` archive ``path``."""
    raw = bytearray(path.read_bytes())
    info = zipfile.ZipFile(path).getinfo(member)
    n_name, n_extra = struct.unpack("<HH", raw[info.header_offset + 26:info.header_offset + 30])
    raw[info.header_offset + 30 + n_name + n_extra + info.compress_size - 1] ^= 0xFF
    path.write_bytes(bytes(raw))


def test_damaged_or_foreign_pieces_are_detected_again_never_trusted(small, small_reference, monkeypatch, caplog):
    work = small.parent / "work"
    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)
    (work / DETECT_REPORT).unlink()
    pieces = _pieces(work)
    assert len(pieces) == 15
    truncated, flipped, emptied, garbage, entry = damaged = pieces[0], pieces[4], pieces[7], pieces[9], pieces[12]
    intact = sum(_n_frames(p) for p in pieces if p not in damaged)
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    _flip_last_data_byte(flipped, "blobs.npy")  # the archive's CRC no longer matches
    emptied.write_bytes(b"")
    garbage.write_bytes(b"not a piece at all" * 10)
    _flip_last_data_byte(entry, "entry.npy")  # its JSON damaged: the CRC again
    store = PieceStore(work, pieces[0].parent.name)  # and a piece of frames the camera does not have
    store.save(_ChunkResult("cam1", np.array([5000], np.int64), np.array([[480, 640]], np.int64),
                            (np.ones((2, 4)),), ()), "images")
    store.save(_ChunkResult("nocam", np.array([3], np.int64), np.array([[480, 640]], np.int64),
                            (np.ones((2, 4)),), ()), "images")  # and one of a camera not in the session
    with caplog.at_level(logging.WARNING, logger="wandcal.stages.detect_pieces"):
        report = _detect(small, work)
    assert report["resumed"] == {"pieces": 10, "frames": intact}
    warned = caplog.text
    for p in (truncated, flipped, emptied, garbage, entry):
        assert f"{p}: not reused (" in warned
    assert "frames camera 'cam1' does not have" in warned and "camera 'nocam' is not in the session" in warned
    _same_outputs(work, small_reference)
    shutil.rmtree(work)


HOLDER = """
import sys
from wandcal.formats.lock import folder_lock
with folder_lock(sys.argv[1], "detect"):
    print("held", flush=True)
    sys.stdin.readline()
"""


def test_the_lock_still_keeps_a_second_writer_out_of_the_pieces(small, monkeypatch, capsys):
    work = small.parent / "work"
    _detect(small, work, keep_pieces=True, monkeypatch=monkeypatch)  # an interrupted run's pieces
    (work / DETECT_REPORT).unlink()
    before = {p: p.read_bytes() for p in _pieces(work)}
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(work)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert main(["detect", str(small), "-o", str(work)]) == 2
        assert f"is being written by wandcal detect (pid {proc.pid} on " in capsys.readouterr().err
        assert {p: p.read_bytes() for p in _pieces(work)} == before  # neither taken nor removed
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)
    shutil.rmtree(work)


def test_a_video_camera_is_one_piece_resumed_whole(small, tmp_path, monkeypatch):
    cv2 = pytest.importorskip("cv2")
    frames = tmp_path / "frames"
    shutil.copytree(small, frames)
    writer = cv2.VideoWriter(str(frames / "camv.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (640, 480))
    if not writer.isOpened():
        pytest.skip("OpenCV has no MJPG writer here")
    for png in sorted((small / "cam2").glob("*.png"))[:30]:
        writer.write(cv2.cvtColor(cv2.imread(str(png), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR))
    writer.release()
    work = tmp_path / "work"
    _detect(frames, work)
    reference = work.rename(tmp_path / "reference")
    _detect(frames, work, keep_pieces=True, monkeypatch=monkeypatch)
    (work / DETECT_REPORT).unlink()
    video = [p for p in _pieces(work) if p.name == "camv.video.npz"]
    assert len(video) == 1 and _n_frames(video[0]) == 30
    kept = next(p for p in _pieces(work) if p.name.startswith("cam0."))
    for p in _pieces(work):
        if p not in (video[0], kept):
            p.unlink()
    n_kept = _n_frames(kept)
    report = _detect(frames, work)  # the video's frames taken whole, and one chunk of cam0's
    assert report["resumed"] == {"pieces": 2, "frames": 30 + n_kept}
    _same_outputs(work, reference)


def test_calibrate_resumes_its_detection_and_overwrite_does_not(small, small_reference, monkeypatch, capsys):
    """``wandcal calibrate FRAMES`` runs the detect stage into OUT/work: an interrupted one's
    pieces are taken (its summary and report.json say so), ``--overwrite`` detects again."""
    from wandcal.cli import main

    out = small.parent / "cal"
    _detect(small, out / "work", keep_pieces=True, monkeypatch=monkeypatch)
    (out / "work" / DETECT_REPORT).unlink()  # killed before its report: the pieces are all that is left
    capsys.readouterr()
    assert main(["calibrate", str(small), "-o", str(out), "--wand", "70,140"]) == 0
    assert "resumed an interrupted detection" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["detection"]["resumed"]["pieces"] >= 1
    _detect(small, out / "work", keep_pieces=True, monkeypatch=monkeypatch)
    (out / "work" / DETECT_REPORT).unlink()
    assert main(["calibrate", str(small), "-o", str(out), "--wand", "70,140", "--overwrite"]) == 0
    assert "resumed" not in capsys.readouterr().out
    assert "resumed" not in json.loads((out / "report.json").read_text())["detection"]
    shutil.rmtree(out)
