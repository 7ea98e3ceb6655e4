"""The same inputs and settings give the same files, byte for byte: ``wandcal calibrate`` and
``wandcal detect`` run again, with ``--jobs 1`` and ``--jobs 2``, and on a local Dask cluster.

Every clock reading of ``report.json`` is under its ``timings_s``, which is the only key left out
of the comparison. ``detect_report.json`` is compared without its timings (``elapsed_s``,
``detect_s``, ``frames_per_s``) and without ``jobs`` and ``scheduler``, which record how the
detection was run, not what it found. The reports name the folders they wrote, so every run
writes into the same path (the run before it moved away).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from wandcal.cli import main
from wandcal.formats.lock import LOCK_NAME
from wandcal.renders.sample_session import FRAMES_DIR
from .conftest import copy_sample_frames

N_FRAMES = 60
"""Frames kept per camera of the committed sample (150): enough to calibrate, and fast."""
DETECT_RUN_KEYS = ("elapsed_s", "detect_s", "frames_per_s", "jobs", "scheduler")


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    """The committed frames sample cut to its first :data:`N_FRAMES` frames per camera (with their
    time stamps), and its origin triangle's capture."""
    folder = tmp_path_factory.mktemp("det") / "frames"
    copy_sample_frames(folder, N_FRAMES, timestamps=True)
    shutil.copytree(FRAMES_DIR / "origin", folder.parent / "origin")
    return folder


def _run(argv: list, out: Path, keep: Path, process: bool = False) -> Path:
    """Run ``wandcal`` writing ``out`` (in this process, or with ``process`` in another one, whose
    string hashes differ: a set of camera names iterates in another order there), then move
    ``out`` to ``keep``."""
    if process:
        env = {**os.environ, "PYTHONHASHSEED": "1" if os.environ.get("PYTHONHASHSEED") != "1" else "2"}
        subprocess.run([sys.executable, "-m", "wandcal", *argv], env=env, check=True, capture_output=True)
    else:
        assert main(argv) == 0
    assert not (out / LOCK_NAME).exists() and not (out / "work" / LOCK_NAME).exists()
    out.rename(keep)
    return keep


def _calibrate(frames: Path, keep: Path, *options, process: bool = False) -> Path:
    out = frames.parent / "out"
    return _run(["calibrate", str(frames), "-o", str(out), "--wand", "70,140", "--origin",
                 str(frames.parent / "origin"), "--origin-legs", "400,300", *options], out, keep, process)


def _detect(frames: Path, keep: Path, *options, process: bool = False) -> Path:
    out = frames.parent / "work"
    return _run(["detect", str(frames), "-o", str(out), *options], out, keep, process)


def _files(folder: Path) -> list:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def _without(path: Path, keys, under: str | None = None) -> str:
    """The JSON file's text as written, less ``keys`` (of the ``under`` object, or the top level)."""
    text = path.read_text(encoding="utf-8")
    data = json.loads(text)
    assert json.dumps(data, indent=2) == text.rstrip("\n")  # written as json.dumps gives it: key order included
    holder = data if under is None else data[under]
    for k in keys:
        holder.pop(k)
    return json.dumps(data, indent=2)


def _assert_same(a: Path, b: Path) -> None:
    """Every file of ``a`` and ``b`` byte for byte, the reports less their timings."""
    assert _files(a) == _files(b)
    for name in _files(a):
        if name == "report.json":
            assert _without(a / name, ["timings_s"]) == _without(b / name, ["timings_s"]), name
        elif name.endswith("detect_report.json"):
            assert _without(a / name, DETECT_RUN_KEYS) == _without(b / name, DETECT_RUN_KEYS), name
        else:
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.fixture(scope="module")
def first(frames) -> Path:
    return _calibrate(frames, frames.parent / "first")


def test_calibration_files_are_the_same_run_again_in_another_process(frames, first):
    again = _calibrate(frames, frames.parent / "again", process=True)
    assert {"rig.json", "report.json", "work/blobs.csv", "work/observations.csv", "work/cameras.json",
            "work/detect_report.json", "work/samples.csv", "work/sync.json"} <= set(_files(first))
    report = json.loads((first / "report.json").read_text())
    assert set(report["timings_s"]) >= {"input", "synchronize", "start", "bundle", "world_frame", "detection"}
    assert "origin" in report and "error" not in report["origin"]  # the world frame's step ran too
    _assert_same(first, again)


def test_calibration_files_are_the_same_with_two_jobs(frames, first):
    _assert_same(first, _calibrate(frames, frames.parent / "jobs2", "--jobs", "2"))


def test_calibration_files_are_the_same_on_a_dask_cluster(frames, first):
    pytest.importorskip("dask.distributed")
    _assert_same(first, _calibrate(frames, frames.parent / "dask", "--scheduler", "local:2"))


def test_a_rerun_reusing_the_work_folder_gives_the_same_rig_and_report(frames, first):
    """Only ``stages`` (and the detection's ``reused``) say that the steps were reused."""
    out = frames.parent / "out"
    shutil.copytree(first, out)
    assert main(["calibrate", str(frames), "-o", str(out), "--wand", "70,140", "--origin",
                 str(frames.parent / "origin"), "--origin-legs", "400,300"]) == 0
    assert (out / "rig.json").read_bytes() == (first / "rig.json").read_bytes()
    a, b = (json.loads((d / "report.json").read_text()) for d in (first, out))
    assert b["stages"] == {"detect": "reused", "start": "reused", "bundle": "reused"}
    for r in (a, b):
        del r["timings_s"], r["stages"], r["detection"]["reused"]
    assert a == b
    shutil.rmtree(out)


def test_detection_files_are_the_same_run_again_in_another_process_and_with_two_jobs(frames):
    one = _detect(frames, frames.parent / "detect1")
    assert {"blobs.csv", "observations.csv", "cameras.json", "detect_report.json"} <= set(_files(one))
    _assert_same(one, _detect(frames, frames.parent / "detect1b", process=True))
    _assert_same(one, _detect(frames, frames.parent / "detect2", "--jobs", "2"))
