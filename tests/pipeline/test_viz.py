"""The rerun recording of a calibration, the coverage heat-maps and ``wandcal view``.

Recordings are read back with rerun's own reader (``rerun.chunk.RrdReader``) and checked for
entity paths and row counts; ``rerun rrd verify`` is run on them when the executable is there.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from wandcal.calib.camera import Rig
from wandcal.calib.observations import WandObservations
from wandcal.viz import recording as viz
from wandcal.viz import viewer
from wandcal.stages.calibrate import CalibrateConfig, run_calibrate
from wandcal.cli import main
from wandcal.formats.json_io import read_rig_json
from wandcal.renders.sample_session import SAMPLE_DIR

pytest.importorskip("rerun")


def _read(path) -> dict:
    """``{entity: {"static": rows, "<timeline>": rows, "chunks": [...]}}`` of an .rrd's recording."""
    from rerun.chunk import RrdReader

    out = defaultdict(lambda: defaultdict(int))
    for chunk in RrdReader(path).stream().to_chunks():
        e = out[chunk.entity_path]
        if chunk.is_static:
            e["static"] += chunk.num_rows
        for t in chunk.timeline_names:
            e[t] += chunk.num_rows
        e.setdefault("chunks", []).append(chunk)
    return out


def _column(entity: dict, name: str) -> list:
    """Every value of column ``name`` (e.g. ``"Transform3D:translation"``) of an entity's chunks."""
    values = []
    for chunk in entity["chunks"]:
        batch = chunk.to_record_batch()
        if name in batch.schema.names:
            values += batch.column(name).to_pylist()
    return values


def _rerun_exe():
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """``(out_dir, report)`` of ``run_calibrate(..., rerun=True)`` on the committed sample (3 cameras, 150 samples)."""
    _, wand = read_rig_json(SAMPLE_DIR / "ground_truth" / "rig.json")
    out = tmp_path_factory.mktemp("calibrated")
    report = run_calibrate(SAMPLE_DIR, out, CalibrateConfig(wand, rerun=True)).report
    return out, report


# --------------------------------------------------------------------------- import without rerun

def test_core_imports_without_rerun():
    """With rerun made unimportable, the core and the CLI import (and so does viz: it imports rerun lazily)."""
    code = ("import sys; sys.modules['rerun'] = None\n"
            "import wandcal.calib, wandcal.detectors, wandcal.stages.calibrate, wandcal.cli, wandcal.viz.recording\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr
    code = ("import sys, wandcal.calib, wandcal.detectors, wandcal.stages.calibrate, wandcal.cli, wandcal.viz.recording\n"
            "assert 'rerun' not in sys.modules, 'rerun was imported'\nprint('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


# --------------------------------------------------------------------------- the recording of a real calibration

def test_calibrate_with_rerun_writes_recording_and_coverage(calibrated):
    out, report = calibrated
    names = sorted(report["cameras"])
    assert sorted(os.listdir(out)) == sorted(["recording.rrd", "report.json", "rig.json", "work"]
                                             + [f"coverage_{n}.png" for n in names])
    rec = report["recording"]
    assert rec["path"] == str(out / "recording.rrd")
    assert rec["n_cameras"] == 3 and rec["n_samples"] == report["n_samples"] == 150
    assert rec["n_cost_iterations"] == len(report["bundle"]["costs"]) > 1
    assert "recording" not in json.loads((out / "report.json").read_text())
    for name in names:
        assert 0 < rec["coverage"][name]["covered_pct"] <= 100


def test_recording_entities_and_counts(calibrated):
    out, report = calibrated
    data = _read(out / "recording.rrd")
    rec = report["recording"]
    assert set(rec["entities"]) == {e.lstrip("/") for e in data if not e.startswith("/__")}
    rig, _ = read_rig_json(out / "rig.json")
    for cam in rig.cameras:
        base = f"/world/{cam.name}"
        assert data[base]["static"] == 1 and data[f"{base}/image"]["static"] == 1
        assert data[f"{base}/image/coverage"]["static"] == 1
        n_frames = report["cameras"][cam.name]["n_frames"]
        for layer in ("observed", "reprojected", "residual"):
            assert data[f"{base}/image/{layer}"]["frame"] == min(500, n_frames) == rec["n_2d_samples"][cam.name]
        assert data[f"/plots/reproj_px/{cam.name}"]["frame"] == n_frames
        # camera-to-world: the logged translation is the camera centre -R^T t (mm), not t
        (translation,) = _column(data[base], "Transform3D:translation")
        np.testing.assert_allclose(translation[0], cam.pose.center, atol=1e-2)  # one instance per row
        (R,) = _column(data[base], "Transform3D:mat3x3")
        np.testing.assert_allclose(np.reshape(R[0], (3, 3)).T, cam.pose.R.T, atol=1e-6)  # column-major
        (K,) = _column(data[f"{base}/image"], "Pinhole:image_from_camera")
        np.testing.assert_allclose(np.reshape(K[0], (3, 3)).T, cam.intrinsics.K, rtol=1e-6)  # stored column-major
    assert "/world/origin" not in data and "/world/cam0/image/rejected" not in data
    for entity in ("/world/wand", "/world/wand/markers", "/plots/wand_length/ac_mm"):
        assert data[entity]["frame"] == report["n_samples"], entity
    assert data["/plots/bundle_cost"]["iteration"] == len(report["bundle"]["costs"])
    assert data["/world"]["static"] == 1 and data["/world/axes"]["static"] == 1
    assert data["/world/volume"]["static"] == 1 and data["/world/volume/box"]["static"] == 1
    edges = report["graph"]["edges"]
    on_path = {frozenset(p) for path in report["graph"]["paths"].values() for p in zip(path[:-1], path[1:])}
    n_path = sum(frozenset(e["cameras"]) in on_path for e in edges)
    assert 0 < n_path < len(edges)  # both kinds are drawn in this scene
    nodes = _column(data["/view_graph"], "GraphNodes:node_ids")
    assert len(nodes) == 1 and len(nodes[0]) == 3 + n_path  # a count node on the chosen paths' edges only
    assert len(_column(data["/view_graph"], "GraphEdges:edges")[0]) == 2 * n_path + (len(edges) - n_path)
    assert rec["n_graph_edges"] == len(edges)
    for cam in rig.cameras:  # every frustum is named
        (labels,) = _column(data[f"/world/{cam.name}/name"], "Points3D:labels")
        assert labels == [cam.name]
    markers = _column(data["/world/wand/markers"], "Points3D:positions")
    assert len(markers) == 150 and all(len(m) == 3 for m in markers)


def test_recording_has_a_default_blueprint(calibrated):
    from rerun.chunk import RrdReader

    out, _ = calibrated
    reader = RrdReader(out / "recording.rrd")
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    views = set()
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            kind = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
            views.add((kind, batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]))
    assert {("3D", "world"), ("Graph", "view_graph"), ("TimeSeries", "plots/reproj_px"),
            ("TimeSeries", "plots/wand_length"), ("TimeSeries", "plots/bundle_cost"), ("TextDocument", "summary")} <= views
    assert {("2D", f"world/cam{k}/image") for k in range(3)} <= views


def test_rrd_verify_passes(calibrated):
    exe = _rerun_exe()
    if exe is None:
        pytest.skip("no rerun executable (rerun-sdk's CLI) beside Python or on PATH")
    out, _ = calibrated
    res = subprocess.run([exe, "rrd", "verify", str(out / "recording.rrd")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


# --------------------------------------------------------------------------- direct calls

def _direct(tmp_path, scene, **kwargs):
    """A recording of ``scene``'s true rig without its last camera, one view rejected, no costs."""
    rig = Rig(scene.rig.cameras[:2], "origin")
    names = list(scene.rig.names)
    frame = int(scene.obs.frames[np.flatnonzero(scene.obs.seen()[0])[0]])
    report = {"reference": "cam0", "rejected": [{"camera": "cam0", "frame": frame, "reason": "observation"}],
              "graph": {"edges": [{"cameras": ["cam0", "cam1"], "n_shared": 40}], "paths": {"cam1": ["cam1", "cam0"]},
                        "left_out": ["cam2"]},
              "cameras": {}}
    path = tmp_path / "direct.rrd"
    summary = viz.write_calibration_recording(path, obs=scene.obs, names=names, result=SimpleNamespace(costs=()),
                                              rig=rig, wand=scene.wand, report=report, specs=scene.specs, **kwargs)
    return path, summary, rig


def test_direct_recording_subsample_rejected_and_left_out(tmp_path, scene):
    """60 samples, max 20 drawn per camera; a rejected view is drawn grey and not reprojected."""
    tri = scene.wand.markers(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    path, summary, rig = _direct(tmp_path, scene, max_2d_samples=20, origin_triangle=tri)
    data = _read(path)
    seen = scene.obs.seen()
    for k in range(2):
        assert data[f"/world/cam{k}/image/observed"]["frame"] == min(20, seen[k].sum()) == summary["n_2d_samples"][f"cam{k}"]
    assert data["/world/cam0/image/rejected"]["frame"] == 1
    assert data["/world/cam0/image/reprojected"]["frame"] == summary["n_2d_samples"]["cam0"] - 1  # the first is rejected
    assert summary["left_out"] == ["cam2"] and data["/left_out/cam2/observed"]["frame"] == min(20, seen[2].sum())
    assert data["/left_out/cam2/coverage"]["static"] == 1 and "/world/cam2" not in data
    both = seen[0] & seen[1]
    both[np.flatnonzero(seen[0])[0]] = False  # the rejected view leaves its sample one rig camera at most
    assert summary["n_samples"] == data["/world/wand"]["frame"] == both.sum()
    assert summary["n_cost_iterations"] == 0 and "/plots/bundle_cost" not in data
    assert data["/world/origin"]["static"] == 2  # line strip and marker points


def test_rejections_by_reason(scene):
    """A "marker" record leaves out that marker only (the whole view once fewer than two are
    left); "observation" the whole view; a "swapped" view is kept, with A and C exchanged as the
    bundle adjustment solved it, and a later "marker" record on it names the marker in that
    repaired order; records of unknown cameras are passed over."""
    obs = scene.obs
    whole = np.argwhere(np.all(np.isfinite(obs.uv[..., 0]), axis=2))  # (camera, sample) of views with A, B, C
    (k0, s0), (k1, s1), (k2, s2), (k3, s3), (k4, s4) = [tuple(v) for v in whole[:5]]
    name, frame = obs.camera_names, obs.frames
    records = [{"camera": name[k0], "frame": int(frame[s0]), "reason": "marker", "marker": "B"},
               {"camera": name[k1], "frame": int(frame[s1]), "reason": "observation"},
               {"camera": name[k2], "frame": int(frame[s2]), "reason": "swapped"},
               {"camera": name[k3], "frame": int(frame[s3]), "reason": "marker", "marker": "A"},
               {"camera": name[k3], "frame": int(frame[s3]), "reason": "marker", "marker": "C"},
               {"camera": name[k4], "frame": int(frame[s4]), "reason": "swapped"},
               {"camera": name[k4], "frame": int(frame[s4]), "reason": "marker", "marker": "A"},
               {"camera": "nobody", "frame": 0, "reason": "observation"}]
    solved, out = viz._as_solved(obs, records)
    assert out[k0, s0].tolist() == [False, True, False]
    assert out[k1, s1].all() and out[k3, s3].all()  # one marker left is no view
    assert not out[k2, s2].any() and out[k4, s4].tolist() == [True, False, False]
    assert out.any(axis=2).sum() == 4
    for k, s in ((k2, s2), (k4, s4)):
        np.testing.assert_array_equal(solved.uv[k, s], obs.uv[k, s, ::-1])
    others = np.ones(obs.uv.shape[:2], dtype=bool)
    others[k2, s2] = others[k4, s4] = False
    np.testing.assert_array_equal(solved.uv[others], obs.uv[others])


def test_a_rejected_marker_is_drawn_alone(tmp_path, scene):
    """The recording draws only the left-out marker grey, not the whole view (its other two
    markers still count in the bundle adjustment)."""
    frame = int(scene.obs.frames[np.flatnonzero(scene.obs.seen()[0])[0]])
    rig = Rig(scene.rig.cameras[:2], "origin")
    report = {"reference": "cam0", "rejected": [{"camera": "cam0", "frame": frame, "reason": "marker", "marker": "B"}],
              "graph": {"edges": [], "paths": {}, "left_out": ["cam2"]}, "cameras": {}}
    path = tmp_path / "marker.rrd"
    summary = viz.write_calibration_recording(path, obs=scene.obs, names=list(scene.rig.names),
                                              result=SimpleNamespace(costs=()), rig=rig, wand=scene.wand,
                                              report=report, specs=scene.specs, max_2d_samples=20)
    data = _read(path)
    drawn = np.array(_column(data["/world/cam0/image/rejected"], "Points2D:positions"), dtype=float).reshape(-1, 3, 2)
    assert drawn.shape[0] == 1 and np.isnan(drawn[0, [0, 2]]).all() and np.isfinite(drawn[0, 1]).all()
    assert data["/world/cam0/image/observed"]["frame"] == summary["n_2d_samples"]["cam0"]


def test_failed_recording_leaves_nothing(tmp_path, scene):
    with pytest.raises(ValueError, match="origin_triangle"):
        _direct(tmp_path, scene, origin_triangle=np.zeros((2, 3)))
    assert os.listdir(tmp_path) == []


def test_camera_named_like_an_entity_gets_its_own_path(tmp_path, scene):
    """A camera called "wand" must not collide with world/wand (the wand line strip)."""
    obs = WandObservations(("wand", "cam1", "cam2"), scene.obs.frames, scene.obs.uv)
    cams = [dataclasses.replace(scene.rig.cameras[0], name="wand")] + list(scene.rig.cameras[1:])
    summary = viz.write_calibration_recording(tmp_path / "x.rrd", obs=obs, names=list(obs.camera_names), result=None,
                                              rig=Rig(cams, "origin"), wand=scene.wand, report={})
    data = _read(tmp_path / "x.rrd")
    own = [e for e in data if e.startswith("/world/wand") and "camera" in e]
    assert own and any(data[e]["static"] for e in own)  # the frustum (Transform3D, Pinhole) under its own path
    assert data["/world/wand"]["frame"] == summary["n_samples"] > 0  # the wand line strip is still the wand


# --------------------------------------------------------------------------- coverage

def test_write_coverage_images(tmp_path, scene):
    import cv2

    written = viz.write_coverage_images(tmp_path, scene.obs, ["cam0", "cam2"], scene.specs)
    assert sorted(os.listdir(tmp_path)) == ["coverage_cam0.png", "coverage_cam2.png"]
    for name, item in written.items():
        img = cv2.imread(item["path"])
        band = img.shape[0] - 768  # the title band above the camera-sized heat-map
        assert img.shape[1:] == (1024, 3) and 20 < band < 200 and np.all(img[band // 2, -5] == 40)
        assert 0 < item["covered_pct"] < 100
        # Without the legend (the recording's image plane): exactly the camera's size, the
        # top-left corner (not reached) black but for the red tint of a missing region.
        bare = cv2.imdecode(np.frombuffer(viz.coverage_png(scene.obs.uv[scene.obs.index(name)], 1024, 768,
                                                           legend=False)[0], np.uint8), cv2.IMREAD_COLOR)
        assert bare.shape == (768, 1024, 3) and bare[0, 0, :2].max() == 0
        assert np.array_equal(bare[300:400, 300:400], img[band + 300:band + 400, 300:400])
    with pytest.raises(ValueError, match="cam9"):
        viz.write_coverage_images(tmp_path, scene.obs, ["cam9"], scene.specs)


# --------------------------------------------------------------------------- wandcal view

def test_view_missing_file_exits_2(tmp_path, capsys):
    missing = tmp_path / "nope.rrd"
    assert main(["view", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wandcal: error:") and str(missing) in err and len(err.strip().splitlines()) == 1


def test_view_runs_the_bundled_viewer(tmp_path, monkeypatch):
    path = tmp_path / "r.rrd"
    path.write_bytes(b"")
    calls = []
    monkeypatch.setattr(viewer.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    monkeypatch.setenv("DISPLAY", ":0")  # the native viewer needs a display (tests/pipeline/test_first_hour.py)
    assert main(["view", str(path), "--web"]) == 0 and main(["view", str(path)]) == 0
    assert calls[0][-2:] == ["--web-viewer", str(path)] and calls[1][-1] == str(path) and "--web-viewer" not in calls[1]
    assert Path(calls[1][0]).name.startswith("rerun") or calls[1][1:3] == ["-m", "rerun"]


def test_view_web_serves_this_machine_only_unless_bind(tmp_path, monkeypatch, capsys):
    """issue 18 item 7: rerun's servers listen on 0.0.0.0 by default; ``--web`` binds the loopback
    unless ``--bind`` says otherwise, and prints the address to open."""
    path = tmp_path / "r.rrd"
    path.write_bytes(b"")
    calls = []
    monkeypatch.setattr(viewer.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert main(["view", str(path), "--web"]) == 0
    assert calls[0][-4:] == ["--bind", "127.0.0.1", "--web-viewer", str(path)]
    url = "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    assert f"open {url} in a browser" in capsys.readouterr().out
    assert main(["view", str(path), "--web", "--bind", "0.0.0.0"]) == 0
    assert calls[1][-4:] == ["--bind", "0.0.0.0", "--web-viewer", str(path)]
    out = capsys.readouterr().out
    assert f"http://{socket.gethostname()}:9090/" in out and "127.0.0.1" not in out
    assert viewer.web_viewer_url("::1").startswith("http://[::1]:9090/?url=rerun%2Bhttp%3A%2F%2F%5B%3A%3A1%5D%3A9876")


def test_paper_method_recording(tmp_path):
    """``--method paper`` has no bundle costs and no wand points: the wand is triangulated from the rig."""
    _, wand = read_rig_json(SAMPLE_DIR / "ground_truth" / "rig.json")
    report = run_calibrate(SAMPLE_DIR, tmp_path, CalibrateConfig(wand, method="paper", rerun=True)).report
    data = _read(tmp_path / "recording.rrd")
    assert report["recording"]["n_cost_iterations"] == 0 and "/plots/bundle_cost" not in data
    assert data["/world/wand"]["frame"] == report["recording"]["n_samples"] == report["n_samples"]


def test_cli_calibrate_rerun_flag(session, tmp_path, capsys):
    work, _ = session
    out = tmp_path / "out"
    assert main(["calibrate", str(work), "-o", str(out), "--wand", "70,140", "--method", "paper", "--rerun"]) == 0
    assert f"wrote {out / 'recording.rrd'}" in capsys.readouterr().out
    assert (out / "recording.rrd").is_file() and (out / "coverage_cam0.png").is_file()
    assert not [n for n in os.listdir(out) if n.endswith(".tmp")]


def test_auto_residual_scale_draws_the_median_arrow_about_10_px():
    from wandcal.viz.recording import auto_residual_scale

    rng = np.random.default_rng(3)
    # median arrow of a 2-D Gaussian: 1.18 sigma; 10 px / that, to the nearest 1-2-5 step (in log)
    for sigma, want in ((0.01, 1000.0), (0.5, 20.0), (3.0, 2.0), (40.0, 1.0), (1e-7, 100000.0)):
        res = rng.normal(0.0, sigma, (400, 3, 2))
        res[::7] = np.nan  # unseen markers
        scale = auto_residual_scale(res)
        median = np.nanmedian(np.linalg.norm(res, axis=-1))
        assert scale == want, (sigma, scale)
        if 1.0 < scale < 100000.0:  # within the 1-2-5 steps, the arrow is within a factor 1.6 of 10 px
            assert 10 / 1.6 < scale * median < 10 * 1.6
    assert auto_residual_scale(np.full((3, 2), np.nan)) == 1.0


def test_a_calibration_failing_after_detection_leaves_a_recording_of_what_was_found(tmp_path, capsys):
    """Three cameras that never see the wand at the same time (cam0 frames 0-49, cam1 50-99, cam2
    100-149): the start fails (exit 1); with --rerun the message names a recording holding each
    camera's markers, coverage and detect layers, the shared-sample counts and the error."""
    from wandcal.renders.sample_session import FRAMES_DIR

    frames = tmp_path / "frames"
    for k, cam in enumerate(("cam0", "cam1", "cam2")):
        (frames / cam).mkdir(parents=True)
        for png in sorted((FRAMES_DIR / cam).glob("*.png")):
            if 50 * k <= int(png.stem) < 50 * (k + 1):
                shutil.copy(png, frames / cam / png.name)
    out = tmp_path / "out"
    rc = main(["calibrate", str(frames), "-o", str(out), "--wand", "70,140"])
    err = capsys.readouterr().err
    assert rc == 1 and "no pair of cameras shares 8 or more wand samples" in err and "recording" not in err
    assert not (out / "recording.rrd").exists()
    rc = main(["calibrate", str(frames), "-o", str(out), "--wand", "70,140", "--rerun"])
    err = capsys.readouterr().err
    path = out / "recording.rrd"
    assert rc == 1 and f"what was found is drawn in {path}: wandcal view {path}" in err, err
    assert not (out / "rig.json").exists() and not (out / "report.json").exists()
    data = _read(path)
    for cam in ("cam0", "cam1", "cam2"):
        assert data[f"/cameras/{cam}/coverage"]["static"] == 1
        assert data[f"/cameras/{cam}/observed"]["frame"] > 20, cam
    (summary,) = _column(data["/summary"], "TextDocument:text")
    assert "no pair of cameras shares 8 or more wand samples" in summary[0] and "| cam1 |" in summary[0]
    rows = (out / "work" / "observations.csv").read_text().splitlines()[1:]
    for cam in ("cam0", "cam1", "cam2"):  # the frames each saw whole, as the detect stage wrote them
        markers = {}
        for r in rows:
            c, f, m = r.split(",")[:3]
            if c == cam:
                markers.setdefault(f, set()).add(m)
        n = sum(ms == {"A", "B", "C"} for ms in markers.values())
        assert n > 20 and f"| {cam} | {n} |" in summary[0], summary[0]
    (table,) = _column(data["/shared/table"], "TextDocument:text")
    assert "no pair of cameras saw the wand at the same time" in table[0]
    assert data["/cameras/cam0/blobs"]["frame"] > 0


def test_a_fisheye_camera_gets_its_field_drawn_by_its_lens(tmp_path, scene):
    """A fisheye camera's recording carries ``world/<cam>/field``: its border's rays at the frustum
    depth, reaching the lens's corner angle (the scene's image at f 520 px with small k: 67 deg),
    and its four corner rays from the centre; a pinhole camera has no field entity."""
    import dataclasses

    from wandcal.calib.camera import Intrinsics
    from wandcal.calib.projection import image_border_px, pixel_rays

    cam = scene.rig.cameras[1]
    fish = Intrinsics(520.0, 521.0, cam.width / 2, cam.height / 2, np.array([0.05, -0.01, 0.002, -0.0005]), "fisheye")
    fisheye_cam = dataclasses.replace(cam, intrinsics=fish)
    scene = dataclasses.replace(scene, rig=Rig((scene.rig.cameras[0], fisheye_cam, scene.rig.cameras[2]),
                                               scene.rig.world_frame))
    path, _, rig = _direct(tmp_path, scene, frustum_mm=300.0)
    data = _read(path)
    assert "/world/cam0/field" not in data and data["/world/cam1/field"]["static"] == 1
    strips = [np.array(s) for s in _column(data["/world/cam1/field"], "LineStrips3D:strips")[0]]
    points = np.vstack(strips)
    points = points[np.linalg.norm(points, axis=1) > 0]  # the corner strips start at the centre
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 300.0, rtol=1e-6)
    widest = np.degrees(np.arccos(points[:, 2] / 300.0)).max()
    corner = np.degrees(np.arccos(pixel_rays(image_border_px(cam.width, cam.height), fish)[:, 2])).max()
    assert widest == pytest.approx(corner, abs=0.01)
    assert len(strips) == 5 and all(np.array_equal(s[0], np.zeros(3)) for s in strips[1:])


def test_a_fisheye_field_whose_corners_have_no_ray_is_drawn_in_pieces():
    """A 1280 x 800 fisheye of focal 400 px with k1 0.05: its corners lie past the model's
    inverse (no ray), so the border breaks into strips of two or more finite points at depth 300
    mm, and only corners with a ray get a spoke from the centre (here none)."""
    from wandcal.calib.camera import Camera, Intrinsics, Pose
    from wandcal.calib.projection import image_border_px, pixel_rays

    intr = Intrinsics(400.0, 401.0, 641.0, 398.0, np.array([0.05, -0.01, 0.002, -0.0005]), "fisheye")
    cam = Camera("c", 1280, 800, intr, Pose.identity())
    rays = pixel_rays(image_border_px(1280, 800, 16), intr)
    assert np.isnan(rays[[0, 16, 32, 48]]).all() and np.isfinite(rays).all(axis=1).sum() > 8
    strips = viz.fisheye_field_strips(cam, 300.0)
    assert len(strips) >= 4 and all(len(s) >= 2 and np.isfinite(s).all() for s in strips)
    assert not any(np.array_equal(s[0], np.zeros(3)) for s in strips)  # no corner spoke
    np.testing.assert_allclose(np.linalg.norm(np.vstack(strips), axis=1), 300.0, rtol=1e-9)
