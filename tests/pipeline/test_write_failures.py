"""Failures to write (issue 18 item 4): a full disk, a folder one may not write to, a folder
removed mid-run — through the CLI, on a second run over a finished OUT (or work) folder.

Each case injects one failure at one file the run writes, then checks what a user sees: exit 2,
one line ``wandcal: error: <the file>: cannot write (<why>)`` and no traceback; the previous
``rig.json``/``report.json`` (``detect_report.json``) byte for byte as they were; no temporary
file left behind.

The injected failures (:func:`_inject`), each at the file named by the case:

- ``full``: its temporary file is a link to ``/dev/full``, so the writer itself (Python's, NumPy's,
  PNG encoding, rerun's) meets a real ENOSPC when it writes (Linux);
- ``denied``: creating its temporary file raises EACCES (tests run as root, where ``chmod`` would
  not refuse anything);
- ``replace``: the rename over the target raises ENOSPC or EACCES;
- ``gone``: the target's folder is removed just before it is written.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from wandcal.cli import main
from wandcal.formats.atomic import WriteError, atomic_path, write_json_files_atomic
from wandcal.renders.sample_session import FRAMES_DIR, SAMPLE_DIR

CAMERAS = ("cam0", "cam1", "cam2")
N_FRAMES = 40
HAS_DEV_FULL = Path("/dev/full").exists()


@contextlib.contextmanager
def _inject(how: str, name: str, err: int = errno.ENOSPC):
    """Make the atomic write of every file called ``name`` fail as ``how`` (module docstring)."""
    real_mkstemp, real_replace = tempfile.mkstemp, os.replace
    hits = []

    def ours(kwargs) -> bool:
        return str(kwargs.get("prefix", "")).startswith(f".{name}.")

    def mkstemp(*args, **kwargs):
        if not ours(kwargs):
            return real_mkstemp(*args, **kwargs)
        hits.append(how)
        folder = Path(kwargs["dir"])
        if how == "denied":
            raise OSError(err, os.strerror(err), str(folder / (kwargs["prefix"] + "x" * 8 + ".tmp")))
        if how == "gone":
            shutil.rmtree(folder)
            return real_mkstemp(*args, **kwargs)
        fd, tmp = real_mkstemp(*args, **kwargs)
        if how == "full":
            os.unlink(tmp)
            os.symlink("/dev/full", tmp)
        return fd, tmp

    def replace(src, dst, *args, **kwargs):
        if how == "replace" and Path(dst).name == name:
            hits.append(how)
            raise OSError(err, os.strerror(err), str(src), None, str(dst))
        return real_replace(src, dst, *args, **kwargs)

    tempfile.mkstemp, os.replace = mkstemp, replace
    try:
        yield hits
    finally:
        tempfile.mkstemp, os.replace = real_mkstemp, real_replace


def _snapshot(folder: Path, names) -> dict:
    return {n: (folder / n).read_bytes() for n in names if (folder / n).exists()}


def _temporaries(folder: Path) -> list:
    return sorted(str(p) for p in folder.rglob("*.tmp"))


def _run(argv, capsys) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return rc, err


# --------------------------------------------------------------------------- calibrate

@pytest.fixture(scope="module")
def finished_out(tmp_path_factory):
    """A finished OUT of ``wandcal calibrate`` on the committed sample's work folder."""
    out = tmp_path_factory.mktemp("finished") / "out"
    assert main(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140"]) == 0
    return out


CALIBRATE_CASES = [
    ("full", "rig.json", errno.ENOSPC),
    ("denied", "rig.json", errno.EACCES),
    ("replace", "report.json", errno.ENOSPC),
    ("full", "report.json", errno.ENOSPC),
    ("full", "work/samples.csv", errno.ENOSPC),
    ("denied", "work/sync.json", errno.EACCES),
    ("gone", "work/samples.csv", errno.ENOENT),
    ("full", "work/bundle.stage.npz", errno.ENOSPC),
    ("replace", "work/start.stage.npz", errno.EACCES),
]


def _message(path: Path, err: int) -> str:
    gone = ": its folder is gone" if err == errno.ENOENT else ""
    return f"wandcal: error: {path}: cannot write ({os.strerror(err)}{gone})"


@pytest.mark.parametrize("how,rel,err", CALIBRATE_CASES, ids=[f"{h}-{Path(r).name}" for h, r, _ in CALIBRATE_CASES])
def test_calibrate_write_failure_is_one_line_and_keeps_the_previous_results(how, rel, err, finished_out, tmp_path,
                                                                          capsys):
    if how == "full" and not HAS_DEV_FULL:
        pytest.skip("needs /dev/full")
    out = tmp_path / "out"
    shutil.copytree(finished_out, out)
    before = _snapshot(out, ("rig.json", "report.json"))
    capsys.readouterr()
    with _inject(how, Path(rel).name, err) as hits:  # another reference camera: every result file would change
        rc, msg = _run(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--reference", "cam1",
                        "--overwrite"], capsys)
    assert hits, f"{rel} was never written: the case tests nothing"
    assert rc == 2 and msg.strip().splitlines() == [_message(out / rel, err)], msg
    assert _snapshot(out, ("rig.json", "report.json")) == before  # both kept, rig.json's failure included
    assert _temporaries(out) == []


def test_calibrate_recording_on_a_full_disk(finished_out, tmp_path, capsys):
    """rerun's own writer meets the full disk: its RuntimeError becomes the one-line exit 2."""
    if not HAS_DEV_FULL:
        pytest.skip("needs /dev/full")
    out = tmp_path / "out"
    shutil.copytree(finished_out, out)
    capsys.readouterr()
    with _inject("full", "recording.rrd") as hits:
        rc, msg = _run(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--rerun"], capsys)
    assert hits and rc == 2 and len(msg.strip().splitlines()) == 1, msg
    assert f"{out / 'recording.rrd'}: cannot write (No space left on device)" in msg
    assert not (out / "recording.rrd").exists() and _temporaries(out) == []


def test_calibrate_into_a_folder_that_cannot_be_locked_or_made(finished_out, tmp_path, monkeypatch, capsys):
    """The output folder's lock file cannot be created (EACCES), or the folder cannot be made (a
    file stands in its path): one line naming the folder, exit 2, the previous results kept."""
    from wandcal.formats.lock import LOCK_NAME

    out = tmp_path / "out"
    shutil.copytree(finished_out, out)
    before = _snapshot(out, ("rig.json", "report.json"))
    real_open = os.open

    def denied(path, *args, **kwargs):
        if Path(path).name == LOCK_NAME:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", denied)
    capsys.readouterr()
    rc, msg = _run(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--reference", "cam1"], capsys)
    monkeypatch.setattr(os, "open", real_open)
    assert rc == 2 and msg.strip().splitlines() == [
        f"wandcal: error: {out}: cannot lock the output folder: {out / LOCK_NAME} cannot be written "
        "(Permission denied)"]
    assert _snapshot(out, ("rig.json", "report.json")) == before and _temporaries(out) == []
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    rc, msg = _run(["calibrate", str(SAMPLE_DIR), "-o", str(blocker / "out"), "--wand", "70,140"], capsys)
    assert rc == 2 and msg.strip().splitlines() == [
        f"wandcal: error: {blocker / 'out'}: cannot be created: {blocker} is not a folder"]


def test_calibrate_failure_on_rig_json_keeps_the_previous_report(finished_out, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(finished_out, out)
    before = _snapshot(out, ("report.json",))
    capsys.readouterr()
    with _inject("replace", "rig.json"):
        rc, _ = _run(["calibrate", str(SAMPLE_DIR), "-o", str(out), "--wand", "70,140", "--reference", "cam1"],
                     capsys)
    assert rc == 2 and _snapshot(out, ("report.json",)) == before


# --------------------------------------------------------------------------- detect

@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """The sample's first ``N_FRAMES`` frames per camera."""
    dst = tmp_path_factory.mktemp("frames") / "frames"
    for cam in CAMERAS:
        (dst / cam).mkdir(parents=True)
        for png in sorted((FRAMES_DIR / cam).glob("*.png"))[:N_FRAMES]:
            shutil.copy(png, dst / cam / png.name)
        shutil.copy(FRAMES_DIR / cam / "timestamps.csv", dst / cam / "timestamps.csv")
    return dst


@pytest.fixture(scope="module")
def finished_work(frames, tmp_path_factory):
    work = tmp_path_factory.mktemp("work") / "work"
    assert main(["detect", str(frames), "-o", str(work)]) == 0
    return work


DETECT_CASES = [
    ("full", "blobs.csv", errno.ENOSPC),
    ("denied", "observations.csv", errno.EACCES),
    ("full", "coverage_cam1.png", errno.ENOSPC),
    ("replace", "cameras.json", errno.ENOSPC),
    ("full", "detect_report.json", errno.ENOSPC),
]


@pytest.mark.parametrize("how,name,err", DETECT_CASES, ids=[f"{h}-{n}" for h, n, _ in DETECT_CASES])
def test_detect_write_failure_is_one_line_and_keeps_the_previous_report(how, name, err, frames, finished_work,
                                                                       tmp_path, capsys):
    if how == "full" and not HAS_DEV_FULL:
        pytest.skip("needs /dev/full")
    work = tmp_path / "work"
    shutil.copytree(finished_work, work)
    before = _snapshot(work, ("detect_report.json",))
    capsys.readouterr()
    with _inject(how, name, err) as hits:  # a known wand ratio: a new detection, every file written again
        rc, msg = _run(["detect", str(frames), "-o", str(work), "--wand", "70,140"], capsys)
    assert hits, f"{name} was never written: the case tests nothing"
    assert rc == 2 and msg.strip().splitlines() == [_message(work / name, err)], msg
    assert _snapshot(work, ("detect_report.json",)) == before
    assert _temporaries(work) == []


# --------------------------------------------------------------------------- the atomic writers themselves

def test_write_error_names_the_target_not_the_temporary(tmp_path):
    path = tmp_path / "gone" / "rig.json"
    with pytest.raises(WriteError) as e:
        with atomic_path(path):
            pass
    assert str(e.value) == f"{path}: cannot write (No such file or directory: its folder is gone)"
    assert e.value.errno == errno.ENOENT and isinstance(e.value, OSError)


def test_other_files_errors_pass_through_unchanged(tmp_path):
    """An OSError of the ``with`` block about another file (a frame it reads) is not relabelled."""
    other = tmp_path / "frame.png"
    with pytest.raises(FileNotFoundError) as e:
        with atomic_path(tmp_path / "blobs.csv"):
            other.read_bytes()
    assert not isinstance(e.value, WriteError) and e.value.filename == str(other)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not HAS_DEV_FULL, reason="needs /dev/full")
def test_json_files_written_together_are_all_kept_when_one_fails(tmp_path):
    (tmp_path / "report.json").write_text("old report\n")
    (tmp_path / "rig.json").write_text("old rig\n")
    with _inject("full", "rig.json"), pytest.raises(WriteError, match="rig.json: cannot write"):
        write_json_files_atomic({tmp_path / "report.json": {"a": 1}, tmp_path / "rig.json": {"b": 2}})
    assert (tmp_path / "report.json").read_text() == "old report\n"
    assert (tmp_path / "rig.json").read_text() == "old rig\n"
    assert _temporaries(tmp_path) == []
    write_json_files_atomic({tmp_path / "report.json": {"a": 1}, tmp_path / "rig.json": {"b": 2}})
    assert (tmp_path / "report.json").read_text() == '{\n  "a": 1\n}\n' and (tmp_path / "rig.json").exists()


@pytest.mark.skipif(not HAS_DEV_FULL, reason="needs /dev/full")
def test_watch_recording_on_a_full_disk(tmp_path):
    """``detect --watch --rerun`` writes its recording in place as it grows: rerun's RuntimeError
    on a full disk is the one-line WriteError naming the file."""
    import numpy as np

    from wandcal.viz.watch import WatchRecording

    path = tmp_path / "watch.rrd"
    path.symlink_to("/dev/full")
    uv = np.random.default_rng(0).uniform(0, 400, (50, 3, 2))
    with pytest.raises(WriteError) as e:
        rec = WatchRecording(path)
        for k in range(3):
            rec.log(float(k), {"cam0": (None, None, uv)}, {"cam0": (640, 480)}, ["line"])
        rec.close()
    assert str(e.value) == f"{path}: cannot write (No space left on device)"
