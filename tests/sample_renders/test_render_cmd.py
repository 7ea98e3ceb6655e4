"""``run_render``: the folder layout of DESIGN.md, determinism, output-folder safety, progress."""

import hashlib
import time

import cv2
import numpy as np
import pytest

from wandcal.formats.json_io import read_json, read_rig_json
from wandcal.render_cmd import format_render_summary, frame_file_name, run_render


def _digest(folder) -> dict:
    """sha256 of every file under ``folder`` by relative path."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmd") / "ci"
    calls = []
    report = run_render("ci-small", out, seed=3, n_frames=6, progress=lambda done, total: calls.append((done, total)))
    return out, report, calls


def test_layout_is_the_design_frames_folder(small):
    """DIR/<camera>/<frame>.png (8-bit grey, 640x480, zero-padded frame numbers) for every camera
    and frame not dropped, with DIR/<camera>/timestamps.csv; DIR/origin/<camera>/ with the origin
    capture's 10 frames; and ground_truth/ with rig.json, observations.csv, trajectory.csv,
    camera_frames.csv, origin.json, faults.json, cameras.json and a complete render_config.json."""
    out, report, _ = small
    gt = out / "ground_truth"
    assert sorted(p.name for p in gt.iterdir()) == ["camera_frames.csv", "cameras.json", "faults.json",
                                                    "observations.csv", "origin.json", "render_config.json",
                                                    "rig.json", "trajectory.csv"]
    rig, _ = read_rig_json(gt / "rig.json")
    assert rig.names == ["cam0", "cam1", "cam2", "cam3"] and rig.world_frame == "origin"
    assert sorted(p.name for p in out.iterdir()) == rig.names + ["ground_truth", "origin"]
    assert sorted(p.name for p in (out / "origin").iterdir()) == rig.names
    faults = read_json(gt / "faults.json")
    for name in rig.names:
        expected = [frame_file_name(f, 6) for f in range(6) if f not in faults["cameras"][name]["dropped_frames"]]
        assert sorted(p.name for p in (out / name).iterdir()) == expected + ["timestamps.csv"]
        assert sorted(p.name for p in (out / "origin" / name).iterdir()) == [frame_file_name(f, 10) for f in range(10)]
        image = cv2.imread(str(out / name / expected[0]), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint8 and image.shape == (480, 640)
    assert frame_file_name(123, 300) == "000123.png" and frame_file_name(5, 2_000_000) == "0000005.png"
    config = read_json(gt / "render_config.json")
    assert config["complete"] is True and config["seed"] == 3 and config["n_frames"] == 6
    assert read_json(gt / "cameras.json") == {n: {"width": 640, "height": 480} for n in rig.names}
    assert report["n_frames"] == 6 and report["n_images"] == sum(c["n_images"] for c in report["cameras"].values())
    assert "ci-small: 4 cameras x 6 frames, seed 3, 3-marker wand (70 + 140 mm)," in format_render_summary(report)
    assert report["object"] == "wand-3"


def test_progress_callback_counts_every_image(small):
    _, report, calls = small
    total = report["n_images"] + report["n_origin_images"]
    assert report["n_origin_images"] == 4 * 10
    assert calls == [(i + 1, total) for i in range(total)]


def test_same_seed_same_bytes_other_seed_other_frames(small, tmp_path):
    """Rendering again with the same seed gives byte-identical files (every PNG and ground-truth
    file); another seed changes the frames and the trajectory."""
    out, _, _ = small
    again = tmp_path / "again"
    run_render("ci-small", again, seed=3, n_frames=6, progress=False)
    assert _digest(again) == _digest(out)
    other = tmp_path / "other"
    run_render("ci-small", other, seed=4, n_frames=6, progress=False)
    a, b = _digest(out), _digest(other)
    assert a["ground_truth/trajectory.csv"] != b["ground_truth/trajectory.csv"]
    assert a["ground_truth/rig.json"] == b["ground_truth/rig.json"], "the preset's rig does not depend on the seed"
    assert a.get("cam0/000000.png") != b.get("cam0/000000.png")


def test_rerender_replaces_a_previous_render(tmp_path):
    """A folder holding a previous render is reused: its old frames go, so a shorter render
    leaves no stale frame behind; files that are not frames are kept."""
    out = tmp_path / "r"
    run_render("ci-small", out, seed=1, n_frames=8, progress=False)
    (out / "notes.txt").write_text("mine")
    run_render("ci-small", out, seed=1, n_frames=3, progress=False)
    frames = sorted(p.name for p in (out / "cam0").iterdir() if p.suffix == ".png")
    assert frames and all(name in ("000000.png", "000001.png", "000002.png") for name in frames)
    assert (out / "cam0" / "timestamps.csv").read_text().count("\n") == len(frames) + 1
    assert (out / "notes.txt").read_text() == "mine"


def test_refuses_a_folder_that_is_not_a_render(tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.png").write_bytes(b"x")
    with pytest.raises(ValueError, match="photos: folder is not empty and holds no previous render"):
        run_render("ci-small", out, seed=0, n_frames=2, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["holiday.png"]


@pytest.mark.parametrize("kwargs, message", [
    ({"seed": -1}, "seed must be an integer >= 0, got -1"),
    ({"seed": 1.5}, "seed must be an integer >= 0, got 1.5"),
    ({"n_frames": 0}, r"n_frames \(--frames\) must be an integer >= 1, got 0"),
])
def test_bad_arguments(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        run_render("ci-small", tmp_path / "x", **{"seed": 0, **kwargs}, progress=False)
    assert not (tmp_path / "x").exists()


def test_small_render_is_quick(tmp_path):
    """A guard against a pathological slow-down, not a benchmark: 4 cameras x 20 frames render in
    well under 10 s (``wandcal render ci-small -o DIR --frames 20`` prints the time it took)."""
    t0 = time.perf_counter()
    run_render("ci-small", tmp_path / "q", seed=0, n_frames=20, progress=False)
    assert time.perf_counter() - t0 < 10.0
