"""A 2-marker wand from frames and blobs: label-free offsets, the ends labelled alike across cameras
(wandcal.sync.ends, wandcal.stages.ends), through blobs.csv, rendered frames and the CLI, and the
real 2-ball recording (skipped when ../shared/realdata/openlpt_2ball is absent).

Synthetic sessions are ci-small's planned wand (A and C of its 3-marker wand, B left out) seen by
its four cameras, each camera's own frames a window of the session ``offsets`` frames apart,
built into blobs by tests/detectors/test_two_marker.py's ``blob_frames``.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib.errors import CalibrationError
from wandcal.cli import main
from wandcal.detectors.ordering import BlobFrames, order_blob_frames
from wandcal.stages.ends import run_ends
from wandcal.sync.epipolar import end_distances
from wandcal.sync.offsets import estimate_offsets

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "detectors"))
from test_two_marker import _plan, blob_frames  # noqa: E402

OPENLPT = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "openlpt_2ball" / "wand_points.csv"


def _session(offsets=(0, 30, -30, 17), n_own=300, margin=50, seed=3, areas=(30.0, 30.0), plan_seed=0):
    """``({camera: BlobFrames}, {camera: true uv of its own frames})``."""
    obs = _plan(n_own + 2 * margin + 2 * max(abs(o) for o in offsets), plan_seed)
    rng = np.random.default_rng(seed)
    blob, truth = {}, {}
    for k, name in enumerate(obs.camera_names):
        uv = obs.uv[k, np.arange(n_own) + margin + max(abs(o) for o in offsets) + offsets[k]]
        blob[name] = BlobFrames(name, np.arange(n_own), np.full(n_own, np.nan), tuple(blob_frames(uv, rng, areas=areas)))
        truth[name] = uv
    return blob, truth


def _a_is_true_a(tracks, truth) -> dict:
    """Per camera, (n,) bool over its labelled views: A is the true A."""
    out = {}
    for n, t in tracks.items():
        gt = truth[n][t.frames]
        out[n] = np.linalg.norm(t.uv[:, 0] - gt[:, 0], axis=1) < np.linalg.norm(t.uv[:, 0] - gt[:, 2], axis=1)
    return out


def test_offsets_found_label_free():
    """Ends labelled at random per stretch of ~40 frames (ci-small, offsets 0, +50, -50, +37,
    0.2 px noise): the label-free search finds every offset (each reliable pair's confidence
    >= 0.6, measured 0.69-0.85, with 80 % or more of its pairs consistent, measured 86-96 %;
    cam1 is placed through cam3); the labelled search places no camera (the swapped frames
    break its single geometry)."""
    obs = _plan(400)
    true = [0, 50, -50, 37]
    rng = np.random.default_rng(3)
    names, slots, uvs = [], [], []
    for k, n in enumerate(obs.camera_names):
        uv = obs.uv[k, np.arange(300) + 50 + true[k]].copy()
        uv[:, 1] = np.nan
        uv += rng.normal(0, 0.2, uv.shape)
        seg = np.cumsum(rng.random(300) < 1 / 40)
        flip = (rng.random(seg.max() + 1) < 0.5)[seg]
        uv[flip] = uv[flip][:, ::-1]
        names.append(n), slots.append(np.arange(300)), uvs.append(uv)
    ref, cams, pairs = estimate_offsets(names, slots, uvs, label_free=True)
    got = {c.camera: c.offset_frames for c in cams}
    want = {n: true[k] - true[names.index(ref)] for k, n in enumerate(names)}
    assert got == want and all(c.applied for c in cams), (got, want)
    for p in pairs:
        if p.reliable:
            assert p.confidence >= 0.6 and p.score >= 0.8 * p.n_matched, p
    _, plain, _ = estimate_offsets(names, slots, uvs)
    assert not any(c.applied for c in plain if c.status != "reference")


def test_end_distances_of_exact_pairs():
    """Noise-free ends of two ci-small cameras, camera 1's labels swapped in every other frame:
    fitted to their midpoints, then to the labelling that fits (fit_end_labels' first refit), the
    right pairing's Sampson distance is under 1e-6 px (measured 4e-13) and the wrong one's over
    1 px in 97 % of the frames or more (measured 98.4 %: the wand along an epipolar line is the rest)."""
    from wandcal.sync.epipolar import fit_end_labels

    obs = _plan(300)
    a = obs.uv[0][None].copy()
    b = obs.uv[1][None].copy()
    a[..., 1, :] = b[..., 1, :] = np.nan
    swap = np.arange(300) % 2 == 1
    b[0, swap] = b[0, swap][:, ::-1]
    same, swapped = fit_end_labels(a, b, 2.0)
    ok = np.isfinite(same[0])
    right = np.where(swap, swapped[0], same[0])[ok]
    wrong = np.where(swap, same[0], swapped[0])[ok]
    assert ok.sum() > 150 and right.max() < 1e-6, right.max()
    assert np.mean(wrong > 1.0) > 0.97
    s0, w0 = end_distances(a, b, 2.0)
    assert s0.shape == (1, 300) and np.all(np.isinf(s0[0, ~ok]))


def test_ends_labelled_alike_by_epipolar_votes():
    """Four cameras 0, +30, -30, +17 frames apart, static and spurious blobs: after run_ends A is
    the same end in every camera on 100 % of the labelled views (>= 99.9 % required), at least
    85 % of each camera's wand frames are labelled (measured 100 %), and each camera reports its
    segments, flips and left-out segments."""
    blob, truth = _session()
    ordering = order_blob_frames(blob, None, two_marker=True)
    result, report = run_ends(ordering)
    assert report["method"] == "epipolar votes"
    got = {n: c["offset_frames"] for n, c in report["offsets"].items()}
    assert {n: d - got["cam0"] for n, d in got.items()} == {"cam0": 0, "cam1": 30, "cam2": -30, "cam3": 17}
    is_a = _a_is_true_a(result.tracks, truth)
    pooled = np.concatenate(list(is_a.values()))
    share = max(pooled.mean(), 1 - pooled.mean())
    assert share >= 0.999, share
    for n in blob:
        ends = result.stats[n]["ends"]
        assert result.stats[n]["n_wand_frames"] == result.tracks[n].frames.size
        assert result.tracks[n].frames.size >= 0.85 * ordering.tracks[n].frames.size
        assert ends["n_segments"] == ordering.wand_tracks[n].n_segments
        assert 0 <= ends["n_flipped"] <= ends["n_segments"] and ends["n_unlabelled_segments"] == len(ends["unlabelled"])
        assert np.all(np.isnan(result.tracks[n].uv[:, 1]))
    json.dumps(report), json.dumps(result.stats)


def test_ends_labelled_by_size():
    """Ends of 30 and 55 px^2: --wand-ends small,large makes A the small end in every labelled view
    of every camera, large,small the large one; no offsets are needed."""
    blob, truth = _session(areas=(30.0, 55.0))
    ordering = order_blob_frames(blob, None, two_marker=True)
    small, report = run_ends(ordering, ("small", "large"))
    assert report["method"] == "blob size (A is the small end)"
    assert all(v.all() for v in _a_is_true_a(small.tracks, truth).values())
    large, _ = run_ends(ordering, "large,small")
    assert not any(v.any() for v in _a_is_true_a(large.tracks, truth).values())
    same_size = order_blob_frames(_session()[0], None, two_marker=True)
    with pytest.raises(CalibrationError, match="cannot be labelled by size"):
        run_ends(same_size, ("small", "large"))
    with pytest.raises(ValueError, match="wand_ends must be small,large"):
        run_ends(ordering, ("big", "small"))


def test_unrelated_cameras_cannot_be_labelled():
    """Each camera showing a different session (no shared geometry): CalibrationError saying the
    ends cannot be labelled consistently across cameras."""
    blob = {}
    for k in range(3):
        b, _ = _session(seed=k, plan_seed=10 + k)
        one = b[f"cam{k}"]
        blob[one.camera] = one
    with pytest.raises(CalibrationError, match="cannot be labelled consistently across cameras"):
        run_ends(order_blob_frames(blob, None, two_marker=True))


@pytest.fixture(scope="module")
def rendered_2m(tmp_path_factory):
    """ci-small-2m rendered (120 frames, seed 2; unsynchronised cameras, distractors)."""
    folder = tmp_path_factory.mktemp("ci2m") / "session"
    assert main(["render", "ci-small-2m", "-o", str(folder), "--frames", "120", "--seed", "2"]) == 0
    return folder


def test_rendered_two_marker_session_from_frames(rendered_2m, tmp_path, capsys):
    """``wandcal calibrate FRAMES --wand 200`` on ci-small-2m: exit 0; the detected ends are named
    alike on >= 99.9 % of the views against ground_truth/observations.csv (measured 480/480); the
    wand score is under 0.2 % (measured 0.015 %); report.json's detection gives each camera's
    segments, flips and left-out segments and the summary lists them."""
    from wandcal.bench.e2e import end_labelling

    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["calibrate", str(rendered_2m), "-o", str(out), "--wand", "200"]) == 0
    captured = capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    swapped, n_views, n_consistent = end_labelling(out / "work" / "observations.csv",
                                                   rendered_2m / "ground_truth" / "observations.csv")
    assert n_views > 200 and n_consistent >= 0.999 * n_views, (n_consistent, n_views)
    assert report["object"] == "wand-2" and report["wand_score_pct"] < 0.2, report["wand_score_pct"]
    for n, c in report["detection"]["cameras"].items():
        assert {"n_segments", "n_flipped", "n_ambiguous_views", "n_unlabelled_segments"} <= set(c["ends"]), n
    assert "wand ends labelled by epipolar votes: cam0 " in captured.out and "flipped" in captured.out
    detect = json.loads((out / "work" / "detect_report.json").read_text())
    assert detect["ends"]["method"] == "epipolar votes" and detect["b_fraction"] is None
    assert "B" not in {r.split(",")[2] for r in (out / "work" / "observations.csv").read_text().splitlines()[1:]}


def test_rendered_two_marker_frames_refused_with_the_wrong_wand(rendered_2m, tmp_path, capsys):
    """The 2-marker frames with ``--wand 70,140``: exit 2, the message saying the frames show a
    2-marker wand and to give --wand L; with ``--wand-ends small,large`` on ends of one size:
    exit 1 (valid data, ends not told apart by size), saying to leave --wand-ends out."""
    out = tmp_path / "out"
    assert main(["calibrate", str(rendered_2m), "-o", str(out), "--wand", "70,140"]) == 2
    err = capsys.readouterr().err
    assert "a 2-marker wand; give --wand L" in err and "\n" not in err.strip(), err
    assert not (out / "rig.json").exists() and not (out / "work" / "observations.csv").exists()
    assert main(["detect", str(rendered_2m), "-o", str(tmp_path / "w"), "--wand", "200", "--wand-ends",
                 "small,large"]) == 1
    err = capsys.readouterr().err
    assert "cannot be labelled by size" in err and "leave --wand-ends out" in err, err


def _openlpt_blobs(folder: Path, last_frame: int) -> dict:
    """The recording's Raw circles of frames <= last_frame as blobs.csv (area pi r^2) with its
    cameras.json; returns ``{(camera, frame): (small xy, large xy)}`` of the GUI's accepted balls."""
    folder.mkdir(parents=True, exist_ok=True)
    balls = {}
    with open(OPENLPT, newline="") as f, open(folder / "blobs.csv", "w") as out:
        out.write("camera,frame,time_s,u,v,area,peak\n")
        for r in csv.DictReader(f):
            frame = int(r["Frame"])
            if frame > last_frame:
                continue
            cam, xy = f"cam{r['Camera']}", (float(r["X"]), float(r["Y"]))
            if r["Status"] == "Raw":
                out.write(f"{cam},{frame},,{xy[0]},{xy[1]},{math.pi * float(r['Radius']) ** 2},{r['Metric']}\n")
            else:
                balls.setdefault((cam, frame), {})[r["Status"]] = np.array(xy)
    (folder / "cameras.json").write_text(json.dumps({f"cam{k}": {"width": 1280, "height": 800} for k in range(4)}))
    return {k: (v["Filtered_Small"], v["Filtered_Large"]) for k, v in balls.items() if len(v) == 2}


@pytest.mark.skipif(not OPENLPT.is_file(), reason="../shared/realdata/openlpt_2ball is not here")
def test_real_two_ball_recording(tmp_path):
    """The real 2-ball recording (4 synchronised cameras, frames 0-1499; balls of ~36 and ~48 px
    radius, a fast wand): through run_identify, --wand-ends small,large names the small ball A on
    the views the recording's own detector accepted (>= 99.5 % required, measured 100 % of
    1411); by epipolar votes, the cameras agree at each instant on >= 99.8 % of the views
    (measured 100 % of 1363; over the whole recording 99.0 % of them name the small ball alike:
    groups of segments no instant links are oriented each on its own)."""
    from wandcal.calib.camera import Wand
    from wandcal.formats.json_io import read_cameras_json
    from wandcal.stages.identify import run_identify

    balls = _openlpt_blobs(tmp_path, 1499)
    specs = read_cameras_json(tmp_path / "cameras.json")
    wand = Wand.two_marker(10.0)

    def small_is_a(result):
        out = {}
        for n, t in result.tracks.items():
            for f, uv in zip(t.frames.tolist(), t.uv):
                if (n, f) in balls:
                    s, g = balls[n, f]
                    out[n, f] = np.linalg.norm(uv[0] - s) + np.linalg.norm(uv[2] - g) < \
                        np.linalg.norm(uv[0] - g) + np.linalg.norm(uv[2] - s)
        return out

    by_size = small_is_a(run_identify(tmp_path / "blobs.csv", specs, wand, wand_ends=("small", "large")))
    assert len(by_size) > 800 and np.mean(list(by_size.values())) >= 0.995, (len(by_size),
                                                                          np.mean(list(by_size.values())))
    by_votes = small_is_a(run_identify(tmp_path / "blobs.csv", specs, wand))
    instants = {}
    for (n, f), v in by_votes.items():
        instants.setdefault(f, []).append(v)
    multi = [v for v in instants.values() if len(v) >= 2]
    minority = sum(min(sum(v), len(v) - sum(v)) for v in multi)
    n_views = sum(len(v) for v in multi)
    assert n_views > 800 and minority <= 0.002 * n_views, (minority, n_views)


@pytest.mark.skipif(not OPENLPT.is_file(), reason="../shared/realdata/openlpt_2ball is not here")
def test_real_two_ball_recording_calibrates(tmp_path):
    """The real 2-ball recording calibrates from its own labelled balls (small = A, large = C,
    every 8th frame: 177 samples in all 4 synchronised cameras; --wand 10, the length unverified
    but only the scale rests on it). Its lenses are long (focal ~22,000-27,000 px, a field of
    view of ~3 deg): before the pairwise start searched beyond 30-120 deg every pair fell to cost
    (6)'s trivial solution and the bundle adjustment kept 18 of 1476 samples (RMS 125 px, wand
    score 177 %). Measured here (54 s): RMS 0.742 px, wand score 0.239 %, focals 25,149, 26,695, 25,222 and
    25,299 px, all 177 samples used (the whole recording: 0.730 px, 0.207 %); on the way pair
    cam0-cam1 ran off to a focal of 2.6e6 px and was dropped (paper.FOCAL_AGREEMENT). Bands:
    RMS 0.5-1 px, wand score 0.1-0.5 %, focals 20,000-30,000 px, every sample used."""
    balls = _openlpt_blobs(tmp_path / "raw", 4999)
    work = tmp_path / "work"
    work.mkdir()
    frames = sorted({f for (_, f) in balls if f % 8 == 0 and all((f"cam{k}", f) in balls for k in range(4))})
    with open(work / "observations.csv", "w") as out:
        out.write("camera,frame,marker,u,v\n")
        for f in frames:
            for k in range(4):
                small, large = balls[f"cam{k}", f]
                out.write(f"cam{k},{f},A,{small[0]},{small[1]}\ncam{k},{f},C,{large[0]},{large[1]}\n")
    (work / "cameras.json").write_text(json.dumps({f"cam{k}": {"width": 1280, "height": 800, "frame_offset": 0}
                                                  for k in range(4)}))
    assert main(["calibrate", str(work), "-o", str(tmp_path / "out"), "--wand", "10"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["n_samples"] == len(frames) == report["bundle"]["n_samples_used"], len(frames)
    assert 0.5 < report["reproj_rms_px"] < 1.0, report["reproj_rms_px"]
    assert 0.1 < report["wand_score_pct"] < 0.5, report["wand_score_pct"]
    focals = [c["focal_px"] for c in report["cameras"].values()]
    assert all(20000 < f < 30000 for f in focals), focals
