"""Footage that fights back (wandcal.renders.footage): fused markers, irregular frame timing,
duplicated frames, 16-bit and saturated frames, mp4 video; and the fisheye ``wide`` preset."""

import csv
import dataclasses
import json

import cv2
import numpy as np
import pytest

from wandcal.calib.projection import normalize_pixels
from wandcal.render_cmd import run_render
from wandcal.renders.footage import FootageConfig
from wandcal.renders.frames import ImagingConfig, expose
from wandcal.renders.presets import ci_small, render_scene_from_toml, wide
from wandcal.renders.render import plan_session, render_frame


def _footage_scene(**kw):
    return dataclasses.replace(ci_small(), footage=FootageConfig(**kw))


def test_pointing_fuses_the_markers_and_the_truth_never_observes_them():
    """ci-small, 120 frames, the wand pointed at a camera 0.5 times a second (2 events, seed 3): at
    each event's middle the wand lies along the line of sight to its camera (to 1e-9 rad), that
    camera's frames there have fused markers, and no fused marker is observed (fused is a subset
    of merged)."""
    rs = _footage_scene(fused_rate_hz=0.5)
    plan = plan_session(rs, 120, np.random.default_rng(3))
    pointing = plan.trajectory.motion.pointing
    assert pointing.times_s.size == 2
    for tc, name, target in zip(pointing.times_s, pointing.cameras, pointing.targets_mm):
        a, _, c = plan.trajectory.markers_at(np.array([tc]))[0]
        sight = target - 0.5 * (a + c)
        cosine = abs(np.dot(c - a, sight)) / (np.linalg.norm(c - a) * np.linalg.norm(sight))
        assert np.arccos(min(cosine, 1.0)) < 1e-6  # arccos near 1 loses half the digits: 1e-12 in the cosine
        cp = plan.cameras[plan.camera_names.index(name)]
        near = int(round(tc * rs.fps))
        assert cp.fused[near - 1:near + 2].any(axis=1).all(), (name, near)
    for cp in plan.cameras:
        assert not (cp.fused & cp.observed).any()
        assert not (cp.fused & ~cp.merged).any()
    obs = plan.observations().uv
    for k, cp in enumerate(plan.cameras):
        assert np.isnan(obs[k][cp.fused]).all()


def test_irregular_frame_intervals():
    """interval_jitter 0.3 at 30 Hz: every interval of every camera's time stamps is in
    [0.7, 1.3] / fps, the true times follow the time model, and the session counts as
    unsynchronised."""
    rs = _footage_scene(interval_jitter=0.3)
    plan = plan_session(rs, 200, np.random.default_rng(1))
    assert not plan.synchronised
    for cp in plan.cameras:
        step = np.diff(cp.clock.local_s) * rs.fps
        assert step.min() >= 0.7 - 1e-12 and step.max() <= 1.3 + 1e-12
        assert step.std() > 0.1  # irregular, not a constant rate (uniform +-0.3: std 0.17)
        np.testing.assert_allclose(cp.clock.local_s, np.arange(200) / rs.fps + cp.clock.jitter_s, atol=1e-12)
        np.testing.assert_array_equal(cp.clock.time_s, cp.clock.local_s)  # no offset, no rate error


def test_duplicated_frames_repeat_their_source_byte_for_byte():
    """duplicate_rate 0.1: a duplicated frame's image is its source's, bytes equal; its truth (time,
    pixels, visibility) is the source's; its own time stamp is later than the frame before."""
    rs = _footage_scene(duplicate_rate=0.1)
    plan = plan_session(rs, 60, np.random.default_rng(2))
    cp = plan.cameras[0]
    dups = np.flatnonzero(cp.duplicate_of >= 0)
    assert dups.size >= 2
    for j in dups[:2].tolist():
        src = int(cp.duplicate_of[j])
        assert src < j and cp.duplicate_of[src] == -1 and not cp.dropped[j]
        np.testing.assert_array_equal(render_frame(plan, 0, j), render_frame(plan, 0, src))
        assert cp.time_s[j] == cp.time_s[src] and cp.clock.local_s[j] > cp.clock.local_s[j - 1]
        np.testing.assert_array_equal(cp.observed[j], cp.observed[src])
        np.testing.assert_array_equal(np.nan_to_num(cp.uv[j]), np.nan_to_num(cp.uv[src]))


def test_16_bit_and_saturated_exposure():
    """Noise-free, a 16-bit frame is the 8-bit frame's signal 256 times finer: |I16 / 256 - I8| <= 0.5
    + 1/512 DN below 255 DN (between 255 and 256 the 8-bit frame is clipped already); a signal
    over 256 DN saturates both (255 and 65535)."""
    im = ImagingConfig(read_noise_dn=0.0, shot_dn_per_electron=0.0)
    signal = np.linspace(0.0, 300.0, 4001, dtype=np.float32).reshape(1, -1)
    i8, i16 = expose(signal, im, None), expose(signal, im, None, bit_depth=16)
    assert i8.dtype == np.uint8 and i16.dtype == np.uint16
    below = signal < 255.0
    assert np.abs(i16 / 256.0 - i8)[below].max() <= 0.5 + 1 / 512
    assert (i8[signal > 256] == 255).all() and (i16[signal > 256] == 65535).all()


_TOML = """
preset = "ci-small"
[imaging]
marker_dn = 700.0
[footage]
fused_rate_hz = 0.5
duplicate_rate = 0.2
bit_depth = 16
"""


def test_render_writes_footage_truth_and_16_bit_saturated_pngs(tmp_path):
    """A scene file's [footage]: 16-bit PNGs whose markers saturate (marker_dn 700: flat tops at
    65535), fused.csv and duplicates.csv listing what the plan says, the footage in
    render_config.json and faults.json; 16-bit frames are refused as video."""
    scene = tmp_path / "fight.toml"
    scene.write_text(_TOML)
    out = tmp_path / "s"
    report = run_render(scene, out, seed=4, n_frames=12, progress=False)
    img = cv2.imread(str(out / "cam0" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.max() == 65535
    gt = out / "ground_truth"
    config = json.loads((gt / "render_config.json").read_text())
    assert config["footage"]["bit_depth"] == 16 and json.loads((gt / "faults.json").read_text())["footage"]
    rs = render_scene_from_toml(_TOML, "fight.toml")
    plan = plan_session(rs, 12, np.random.default_rng(4))
    with open(gt / "fused.csv", newline="") as f:
        fused = {(r["camera"], int(r["frame"])) for r in csv.DictReader(f)}
    want = {(cp.camera.name, j) for cp in plan.cameras for j in np.flatnonzero(cp.fused.any(axis=1) & ~cp.dropped)}
    assert fused == want and report["n_fused"] == len(want) > 0
    with open(gt / "duplicates.csv", newline="") as f:
        dups = [(r["camera"], int(r["frame"]), int(r["source_frame"])) for r in csv.DictReader(f)]
    assert len(dups) == report["n_duplicated"] > 0
    cam, j, src = dups[0]
    a, b = (cv2.imread(str(out / cam / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED) for k in (j, src))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="bit_depth = 16 cannot be written as video"):
        run_render(scene, tmp_path / "v", n_frames=2, progress=False, video="mp4")


def test_render_mp4_video(tmp_path):
    """--video mp4: one <camera>.mp4 per camera (H.264 or MPEG-4 Part 2, as recorded) that OpenCV
    decodes to as many frames as the time stamps list, each close to the PNG render's frame (mean
    absolute difference under 3 DN: lossy)."""
    out, png = tmp_path / "v", tmp_path / "p"
    report = run_render("ci-small", out, seed=1, n_frames=8, progress=False, video="mp4")
    run_render("ci-small", png, seed=1, n_frames=8, progress=False)
    assert report["video_codec"] in ("avc1", "H264", "mp4v") and report["video"] == "mp4"
    assert json.loads((out / "ground_truth" / "render_config.json").read_text())["video_codec"] == report["video_codec"]
    with open(out / "cam0.timestamps.csv", newline="") as f:
        frames = [int(r["frame"]) for r in csv.DictReader(f)]
    cap = cv2.VideoCapture(str(out / "cam0.mp4"))
    decoded = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        decoded.append(image[..., 0])
    cap.release()
    assert len(decoded) == len(frames)
    for j, image in zip(frames, decoded):
        ref = cv2.imread(str(png / "cam0" / f"{j:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.abs(image.astype(int) - ref).mean() < 3.0


def test_scene_toml_footage_is_checked():
    with pytest.raises(ValueError, match=r"x.toml: footage.bit_depth must be 8 or 16, got 12"):
        render_scene_from_toml('preset = "ci-small"\n[footage]\nbit_depth = 12\n', "x.toml")
    with pytest.raises(ValueError, match=r"x.toml: footage.interval_jitter must be"):
        render_scene_from_toml('preset = "ci-small"\n[footage]\ninterval_jitter = 1.0\n', "x.toml")


def test_wide_preset_is_a_fisheye_rig_seen_into_the_periphery():
    """wide: 8 fisheye cameras, 1280 x 800, horizontal fields 140-170 deg (the side edges' angle
    off axis, by the inverse model), k1 in [0.02, 0.08]; over its first 150 frames (seed 0) every
    camera observes markers more than 45 deg off axis (measured over 600 frames: 90th percentiles
    55-79 deg) and the pointing fuses markers."""
    rs = wide()
    assert len(rs.cameras) == 8
    hfov = []
    for cam in rs.cameras:
        intr = cam.intrinsics
        assert intr.model == "fisheye" and (cam.width, cam.height) == (1280, 800)
        assert 0.02 <= intr.dist[0] <= 0.08 and abs(intr.dist[1]) <= 0.01
        edges = normalize_pixels(np.array([[-0.5, intr.cy], [cam.width - 0.5, intr.cy]]), intr)
        hfov.append(np.degrees(np.arctan(np.abs(edges[:, 0]))).sum())
    assert 139.0 < min(hfov) and max(hfov) < 171.0  # principal points up to 8 px off centre
    plan = plan_session(rs, 150, np.random.default_rng(0))
    for cp in plan.cameras:
        xy = normalize_pixels(cp.uv[cp.observed], cp.camera.intrinsics)
        assert np.degrees(np.arctan(np.linalg.norm(xy, axis=1))).max() > 45.0, cp.camera.name
    assert sum(int(cp.fused.any(axis=1).sum()) for cp in plan.cameras) > 0


@pytest.mark.parametrize("seed", [5, 11])
def test_pointing_never_turns_the_wand_end_for_end(seed):
    """The wide preset, 600 frames (seeds 5 and 11): the wand's direction turns at most 30 deg
    from one frame to the next (measured 12.7 and 13.7 deg; the waving alone reaches ~11 deg).
    With the line of sight's sign chosen frame by frame it turned 72 and 174 deg in one frame
    where the wave crossed the line of sight during a pointing, so a camera's frames came out
    with A and C exchanged against the wand's motion."""
    plan = plan_session(wide(), 600, np.random.default_rng(seed))
    d = plan.trajectory.motion.direction_at(plan.trajectory.times_s)
    turn = np.degrees(np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=1), -1.0, 1.0)))
    assert turn.max() < 30.0, (turn.max(), int(np.argmax(turn)) + 1)
