"""``wandcal detect --watch``: a frames folder filled while it is followed, the coverage printed
live, the final work files those of a plain ``wandcal detect``; a frame file still being written
retried, then left to the final detection."""

import io
import json
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import pytest

from wandcal.cli import main
from wandcal.renders.sample_session import FRAMES_DIR
from wandcal.stages.detect import DetectConfig
from wandcal.stages import watch as watch_module
from wandcal.stages.coverage_plan import where_to_wave
from wandcal.stages.watch import MAX_TRIES, FolderWatch, TerminalBlock

CAMERAS = ("cam0", "cam1", "cam2")
BATCH, N_BATCHES, GAP_S = 5, 8, 0.25
"""Frames per camera copied at a time, how many times, and the pause between: 40 frames per camera
over 2 s, the truncated frame below included."""


def _frames(cam):
    return sorted(p for p in (FRAMES_DIR / cam).iterdir() if p.suffix == ".png")


def _reader(stream, lines):
    for line in stream:
        lines.append((time.monotonic(), line.rstrip("\n")))


def _counts(block):
    """``{camera: frames}`` of one printed update (its camera lines)."""
    out = {}
    for line in block:
        m = re.match(r"(cam\d+)\s+frames\s+(\d+)\s", line)
        if m:
            out[m.group(1)] = int(m.group(2))
    return out


def _updates(lines):
    """``(arrival time, {camera: frames})`` of each update: a header line ``HH:MM:SS (+t s) N frames in``
    and the camera lines after it."""
    out, block, t = [], None, None
    for when, line in lines + [(None, "")]:
        if block is not None and (not line or when is None):
            out.append((t, _counts(block)))
            block = None
        if re.match(r"\d\d:\d\d:\d\d \(\+[\d.]+ s\) \d+ frames in", line):
            block, t = [], when
        elif block is not None:
            block.append(line)
    return out


def test_watch_reports_within_a_second_and_writes_what_detect_writes(tmp_path):
    live, work = tmp_path / "live", tmp_path / "work"
    live.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "wandcal", "detect", str(live), "-o", str(work), "--watch",
                             "--watch-until", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    reader = threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any(line.startswith("watching") for _, line in lines):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.02)
        for cam in CAMERAS:
            (live / cam).mkdir()
            shutil.copy(FRAMES_DIR / cam / "timestamps.csv", live / cam / "timestamps.csv")
        landed = []  # (time the batch was all in, frames per camera by then)
        for b in range(N_BATCHES):
            for cam in CAMERAS:
                for src in _frames(cam)[b * BATCH:(b + 1) * BATCH]:
                    if b == 2 and cam == "cam1" and src == _frames(cam)[2 * BATCH]:
                        data = src.read_bytes()  # written in two goes: the watch sees it truncated first
                        (live / cam / src.name).write_bytes(data[:len(data) // 2])
                        time.sleep(0.3)
                        with open(live / cam / src.name, "ab") as f:
                            f.write(data[len(data) // 2:])
                    else:
                        shutil.copy(src, live / cam / src.name)
            landed.append((time.monotonic(), {cam: len(list((live / cam).glob("*.png"))) for cam in CAMERAS}))
            time.sleep(GAP_S)
        assert proc.wait(timeout=120) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    updates = _updates(lines)
    assert updates, lines
    # Each batch shows in the first update that counts all of its frames; the design bound is a
    # poll (0.2 s) plus the update interval (0.5 s) plus the detection of the new frames and the
    # identification of all frames so far (measured 10-40 ms here): about 0.75 s at worst.
    latencies = []
    for t_landed, want in landed:
        t_shown = next(t for t, counts in updates if all(counts.get(c, 0) >= n for c, n in want.items()))
        latencies.append(t_shown - t_landed)
    assert max(latencies) < 1.0, latencies
    final = updates[-1][1]
    assert final == {cam: N_BATCHES * BATCH for cam in CAMERAS}, final  # the truncated frame was retried and read
    # the final work files are those of a plain detection of the same folder
    plain = tmp_path / "plain"
    assert main(["detect", str(live), "-o", str(plain)]) == 0
    for name in ("observations.csv", "blobs.csv", "cameras.json"):
        assert (work / name).read_bytes() == (plain / name).read_bytes(), name
    out = "\n".join(line for _, line in lines)
    assert "image covered by the wand: cam0" in out and "wrote " in out


def test_a_frame_that_stays_unreadable_is_left_after_its_tries(tmp_path):
    (tmp_path / "cam0").mkdir()
    good = _frames("cam0")[0]
    shutil.copy(good, tmp_path / "cam0" / good.name)
    broken = tmp_path / "cam0" / "000099.png"
    broken.write_bytes(good.read_bytes()[:100])
    watch = FolderWatch(tmp_path, DetectConfig())
    assert watch.poll() == 1  # the good frame; the truncated one tried
    for _ in range(MAX_TRIES - 1):
        assert watch.poll() == 0
    assert watch.n_given_up == 1 and "000099.png" in watch.done["cam0"]
    assert watch.poll() == 0 and watch.tries[("cam0", "000099.png")] == MAX_TRIES  # no more tries
    broken.write_bytes(good.read_bytes())  # a frame given up on is the final detection's
    assert watch.poll() == 0 and sorted(watch.blobs["cam0"]) == [0]
    assert watch.lines()[0].startswith("cam0  frames     1")


def test_a_frame_completed_between_polls_is_read(tmp_path):
    (tmp_path / "cam0").mkdir()
    data = _frames("cam0")[3].read_bytes()
    path = tmp_path / "cam0" / "000003.png"
    path.write_bytes(data[: len(data) // 3])
    watch = FolderWatch(tmp_path, DetectConfig())
    assert watch.poll() == 0 and watch.tries[("cam0", "000003.png")] == 1
    path.write_bytes(data)
    assert watch.poll() == 1 and sorted(watch.blobs["cam0"]) == [3] and watch.n_given_up == 0


def test_live_blocks_give_the_plain_detection_s_counts(tmp_path, monkeypatch):
    """Frames coming in a few at a time, identified in blocks of 40 frames per camera: the live
    wand frames, coverage and shared frames are the plain detection's (measured equal on the
    sample session with blocks of 30, 40, 60 and 500 frames)."""
    monkeypatch.setattr(watch_module, "BLOCK_FRAMES", 40)
    work = tmp_path / "work"
    assert main(["detect", str(FRAMES_DIR), "-o", str(work)]) == 0
    report = json.loads((work / "detect_report.json").read_text())
    everything = FolderWatch(FRAMES_DIR, DetectConfig())
    everything.poll()
    live = FolderWatch(FRAMES_DIR, DetectConfig())
    live.size = everything.size
    for k in range(0, 160, 7):
        for cam, frames in everything.blobs.items():
            live.blobs.setdefault(cam, {}).update({f: b for f, b in frames.items() if f < k})
        live.lines_cache = None
        lines = live.lines()
    assert live.b_kept is not None and len(live.closed["cam0"]) == 3  # the ratio kept from the first closed block
    for line, (cam, c) in zip(lines, report["cameras"].items()):
        assert line.startswith(f"{cam}  frames {c['n_frames']:>5}  wand {c['n_wand_frames']:>5}  covered "
                               f"{c['coverage']['covered_pct']:3.0f} %  wave more in: {where_to_wave(c['coverage'])}")
    weakest = min(report["pairs"], key=lambda p: p["n_shared_frames"])
    assert f"fewest: {'-'.join(weakest['cameras'])} {weakest['n_shared_frames']}," in lines[3]


def test_a_poll_keeps_to_its_budget_by_frame_across_cameras():
    watch = FolderWatch(FRAMES_DIR, DetectConfig())
    assert watch.poll(budget_s=0.0) == 1  # one frame at least, then out of time
    assert {n: sorted(f) for n, f in watch.blobs.items()} == {"cam0": [0], "cam1": [], "cam2": []}
    watch.poll(budget_s=0.0)
    assert {n: sorted(f) for n, f in watch.blobs.items()} == {"cam0": [0], "cam1": [0], "cam2": []}
    assert watch.poll() == 449 - 2  # the rest (cam1 has 149 frames)


def test_the_final_detection_reuses_the_live_blobs_of_unchanged_files(tmp_path):
    """The blobs found live are not found again for a file whose size and modification time are
    still those it had when read (shown here by a planted blob), and are for a file rewritten since."""
    import numpy as np

    from wandcal.stages.detect import run_detect

    live = tmp_path / "live"
    shutil.copytree(FRAMES_DIR, live)
    watch = FolderWatch(live, DetectConfig())
    assert watch.poll() == 449 and len(watch.known) == 449
    size, mtime, shape, *_ = watch.known[("cam0", "000000.png")]
    planted = np.array([[1.5, 2.5, 3.0, 99.0]])
    known = {**watch.known, ("cam0", "000000.png"): (size, mtime, shape, planted)}
    shutil.copy(FRAMES_DIR / "cam2" / "000040.png", live / "cam2" / "000005.png")  # changed after the watch read it
    run_detect(live, tmp_path / "reused", known=known, progress=False)
    run_detect(live, tmp_path / "plain", progress=False)
    reused = (tmp_path / "reused" / "blobs.csv").read_text().splitlines()
    plain = (tmp_path / "plain" / "blobs.csv").read_text().splitlines()
    assert [r for r in reused if r.startswith("cam0,0,")] == ["cam0,0,0.0,1.5,2.5,3.0,99.0"]  # not decoded again
    assert [r for r in reused if not r.startswith("cam0,0,")] == [r for r in plain if not r.startswith("cam0,0,")]
    stale = sorted(watch.blobs["cam2"][5][:, 0].tolist())  # what the watch saw in the file before it changed
    fresh = sorted(float(r.split(",")[3]) for r in plain if r.startswith("cam2,5,"))
    assert fresh and fresh != stale  # so the rewritten file was decoded again (its rows equal the plain run's)


def test_terminal_block_rewrites_in_place_on_a_tty(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, plain = Tty(), io.StringIO()
    for stream in (tty, plain):
        show = TerminalBlock(stream)
        show(["a", "b"])
        show(["c", "d", "e"])
    assert tty.getvalue() == "a\nb\n\x1b[2F\x1b[Jc\nd\ne\n"
    monkeypatch.setenv("COLUMNS", "11")
    narrow = Tty()
    TerminalBlock(narrow)(["0123456789", "0123456789A"])
    assert narrow.getvalue() == "0123456789\n0123456...\n"
    assert plain.getvalue() == "a\nb\n\nc\nd\ne\n"


@pytest.mark.parametrize("args, words", [(["--watch-until", "2"], "needs watch (--watch)"),
                                         (["--watch", "--watch-until", "0"], "--watch-until"),
                                         (["--watch"], "no such folder")])
def test_bad_watch_options_exit_2(tmp_path, capsys, args, words):
    folder = tmp_path / ("missing" if args == ["--watch"] else "")
    assert main(["detect", str(folder), "-o", str(tmp_path / "w"), *args]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "w").exists()


def test_ctrl_c_ends_the_watch_and_detects_the_frames_present(tmp_path):
    live, work = tmp_path / "live", tmp_path / "work"
    shutil.copytree(FRAMES_DIR, live, ignore=lambda d, names: [n for n in names if n.endswith(".png")
                                                              and int(n[:6]) >= 20])
    # Ctrl-C as a terminal delivers it: SIGINT at its default in the child, even when this test
    # runs where SIGINT is ignored (a background job: Python then installs no KeyboardInterrupt).
    proc = subprocess.Popen([sys.executable, "-m", "wandcal", "detect", str(live), "-o", str(work), "--watch"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines = []
    reader = threading.Thread(target=_reader, args=(proc.stdout, lines), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not _updates(lines) or _updates(lines)[-1][1] != {cam: 20 for cam in CAMERAS}:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    report = json.loads((work / "detect_report.json").read_text())
    assert {n: c["n_frames"] for n, c in report["cameras"].items()} == {cam: 20 for cam in CAMERAS}


def test_watch_with_rerun_records_the_coverage_as_it_grew(tmp_path, capsys):
    from rerun.chunk import RrdReader

    live, work = tmp_path / "live", tmp_path / "work"
    shutil.copytree(FRAMES_DIR, live)
    assert main(["detect", str(live), "-o", str(work), "--watch", "--watch-until", "0.5", "--rerun"]) == 0
    n = int(re.search(r"watch\.rrd: the coverage as it grew, (\d+) updates", capsys.readouterr().out).group(1))
    assert n >= 1  # every frame there at the start: detected in polls of 0.3 s, shown every 0.5 s at most
    rows = {}
    for chunk in RrdReader(work / "watch.rrd").stream().to_chunks():
        if "watch_s" in chunk.timeline_names:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert set(rows) == {"/coverage/cam0", "/coverage/cam1", "/coverage/cam2", "/status"}, rows
    assert rows["/status"] == n and all(1 <= rows[f"/coverage/{c}"] <= n for c in CAMERAS), rows  # a camera from
    # the first update it has wand frames in
    assert (work / "recording.rrd").is_file()  # the detection's own recording as well
