"""wandcal.formats.json_io: cameras.json, observations.csv and rig.json readers/writers, atomic writes."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from wandcal.calib.camera import Wand
from wandcal.calib.observations import WandObservations
from wandcal.sync.match import synchronize
from wandcal.formats.json_io import (atomic_open, natural_key, read_cameras_json, read_observations_csv, read_rig_json,
                         rig_from_dict, rig_to_dict, write_json_atomic, write_observations_csv,
                         write_text_atomic)

HEADER = "camera,frame,marker,u,v"


def _read(path, specs):
    """``observations.csv`` read and matched in time as the calibrate stage does."""
    return synchronize(read_observations_csv(path, specs)).obs


def _write(path, text):
    path.write_text(text)
    return path


def _specs(tmp_path, cameras=None):
    cameras = cameras or {"cam0": {"width": 640, "height": 480}, "cam1": {"width": 640, "height": 480}}
    return read_cameras_json(_write(tmp_path / "cameras.json", json.dumps(cameras)))


# ------------------------------------------------------------------------------------------ cameras.json

def test_cameras_json_natural_order_and_extra_keys(tmp_path):
    cams = {n: {"width": 100 + i, "height": 50, "model": "x"} for i, n in enumerate(["cam10", "cam2", "b", "cam1"])}
    specs = read_cameras_json(_write(tmp_path / "cameras.json", json.dumps(cams)))
    assert [s.name for s in specs] == ["b", "cam1", "cam2", "cam10"]
    assert [(s.width, s.height) for s in specs] == [(102, 50), (103, 50), (101, 50), (100, 50)]


def test_natural_key_orders_numbers_numerically():
    assert sorted(["c10", "c2", "c1", "c02", "a"], key=natural_key) == ["a", "c1", "c02", "c2", "c10"]


@pytest.mark.parametrize("text, expected", [
    (None, ["not found"]),
    ("{not json", ["invalid JSON", "line 1"]),
    ("[1, 2]", ["expected an object"]),
    ("{}", ["no cameras"]),
    ('{"cam0": 5}', ["'cam0'", "expected an object"]),
    ('{"cam0": {"width": 0, "height": 480}}', ["'cam0'", "width", "0"]),
    ('{"cam0": {"width": 640, "height": -1}}', ["'cam0'", "height", "-1"]),
    ('{"cam0": {"width": 640.5, "height": 480}}', ["'cam0'", "width", "640.5"]),
    ('{"cam0": {"width": "640", "height": 480}}', ["'cam0'", "width", "'640'"]),
    ('{"cam0": {"width": true, "height": 480}}', ["'cam0'", "width", "True"]),
    ('{"cam0": {"width": 640}}', ["'cam0'", "missing key 'height'"]),
    ('{"cam0": {"width": 640, "height": 480}, "cam0": {"width": 1, "height": 1}}', ["duplicate key 'cam0'"]),
    ('{"cam0": {"width": NaN, "height": 480}}', ["NaN"]),
], ids=["missing", "malformed", "array", "empty", "entry-not-object", "width-zero", "height-negative",
        "width-float", "width-string", "width-bool", "missing-height", "duplicate-camera", "nan"])
def test_cameras_json_bad_input(tmp_path, text, expected):
    path = tmp_path / "cameras.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError) as info:
        read_cameras_json(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg
    for part in expected:
        assert part in msg


# ------------------------------------------------------------------------------------- observations.csv

def test_observations_round_trip_exact(tmp_path, scene_factory):
    scene = scene_factory(seed=3, n_cams=3, n_samples=40, noise_px=0.3, distortion=True)
    uv = scene.obs.uv.copy()
    uv[1, 5, 1] = np.nan  # one marker missing: the other two of that camera frame stay
    uv[2, 7] = np.nan  # a whole camera frame missing
    obs = type(scene.obs)(scene.obs.camera_names, scene.obs.frames, uv)
    path = tmp_path / "observations.csv"
    write_observations_csv(path, obs)
    back = _read(path, scene.specs)
    assert back.camera_names == obs.camera_names
    np.testing.assert_array_equal(back.frames, obs.frames)
    assert back.frames.dtype == np.int64
    np.testing.assert_array_equal(np.isnan(back.uv), np.isnan(obs.uv))
    np.testing.assert_array_equal(back.uv[np.isfinite(back.uv)], obs.uv[np.isfinite(obs.uv)])  # exact
    assert np.isnan(back.uv[1, 5, 1]).all() and np.isfinite(back.uv[1, 5, [0, 2]]).all()
    assert os.listdir(tmp_path) == ["observations.csv"]  # no temporary file left behind


def test_observations_union_of_frames_columns_any_order(tmp_path):
    specs = _specs(tmp_path)
    text = ("u, v ,marker,camera,frame,time_s,area\n"
            "10,20,A,cam1,7,,3\n"
            "\n"
            "11,21,B,cam1,7,,3\n"
            "12,22,C,cam0,3,,3\n")
    obs = _read(_write(tmp_path / "observations.csv", text), specs)
    assert obs.camera_names == ("cam0", "cam1")
    np.testing.assert_array_equal(obs.frames, [3, 7])
    np.testing.assert_array_equal(obs.uv[1, 1, 0], [10, 20])
    np.testing.assert_array_equal(obs.uv[1, 1, 1], [11, 21])
    assert np.isnan(obs.uv[1, 1, 2]).all() and np.isnan(obs.uv[1, 0]).all()
    np.testing.assert_array_equal(obs.uv[0, 0, 2], [12, 22])
    assert obs.seen().sum() == 0


def test_observations_time_s_matches_cameras_by_time(tmp_path):
    """With a time_s column, frames are matched by time, not by frame number: cam1 started 5
    frames later, so its frame 0 is cam0's frame 5 (times 0.25 s); a dropped frame 6 in cam1
    leaves a gap instead of shifting the pairing. cam1's markers are interpolated to cam0's
    instants (:mod:`wandcal.sync.subframe`), 0.7 ms before each of its frames: u moves 1 px per
    50 ms frame, so it reads 0.014 px less than in the frame."""
    specs = _specs(tmp_path)
    rows = ["camera,frame,marker,u,v,time_s"]
    for f in range(10):
        rows += [f"cam0,{f},{m},{10 + f},{20 + k},{f * 0.05:.4f}" for k, m in enumerate("ABC")]
    for f in (0, 1, 3, 4):
        rows += [f"cam1,{f},{m},{30 + f},{40 + k},{0.25 + f * 0.05 + 0.0007:.4f}" for k, m in enumerate("ABC")]
    obs = _read(_write(tmp_path / "observations.csv", "\n".join(rows) + "\n"), specs)
    np.testing.assert_array_equal(obs.frames, np.arange(10))
    both = np.flatnonzero(obs.seen().all(axis=0))
    np.testing.assert_array_equal(both, [5, 6, 8, 9])
    np.testing.assert_allclose(obs.uv[1, both, 0, 0], np.array([30, 31, 33, 34]) - 0.014, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(obs.uv[0, both, 0, 0], [15, 16, 18, 19])


def test_observations_time_s_must_be_all_or_nothing(tmp_path):
    specs = _specs(tmp_path)
    text = "camera,frame,marker,u,v,time_s\ncam0,1,A,1,1,0.5\ncam0,1,B,2,2,\n"
    with pytest.raises(ValueError, match=r"line 3: empty time_s"):
        read_observations_csv(_write(tmp_path / "observations.csv", text), specs)
    text = "camera,frame,marker,u,v,time_s\ncam0,1,A,1,1,0.5\ncam0,1,B,2,2,0.6\n"
    with pytest.raises(ValueError, match=r"camera 'cam0' frame 1 has two different time_s"):
        read_observations_csv(_write(tmp_path / "observations.csv", text), specs)
    text = "camera,frame,marker,u,v,time_s\ncam0,1,A,1,1,abc\n"
    with pytest.raises(ValueError, match=r"line 2: time_s must be a finite number"):
        read_observations_csv(_write(tmp_path / "observations.csv", text), specs)


def test_observations_time_s_round_trip(tmp_path):
    """write_observations_csv(time_s=...) then read: the same cameras matched by time. cam1's
    frames come 1 ms after cam0's (a hundredth of the 0.1 s period): they are interpolated to
    cam0's instants (:mod:`wandcal.sync.subframe`), 0.06 px back along their 6 px per frame."""
    specs = _specs(tmp_path)
    uv = np.full((2, 4, 3, 2), np.nan)
    uv[0, :3] = np.arange(18.0).reshape(3, 3, 2) + 1
    uv[1, 1:] = np.arange(18.0).reshape(3, 3, 2) + 2
    t = np.array([[0.0, 0.1, 0.2, np.nan], [np.nan, 0.001, 0.101, 0.201]])
    obs = WandObservations(("cam0", "cam1"), np.arange(4), uv)
    write_observations_csv(tmp_path / "observations.csv", obs, time_s=t)
    back = _read(tmp_path / "observations.csv", specs)
    assert back.uv.shape == (2, 3, 3, 2)
    np.testing.assert_array_equal(back.uv[0], uv[0, :3])
    np.testing.assert_allclose(back.uv[1], uv[1, 1:] - 0.06, rtol=0, atol=1e-9)


def test_observations_camera_without_rows_is_kept(tmp_path):
    specs = _specs(tmp_path, {"cam0": {"width": 64, "height": 48}, "cam1": {"width": 64, "height": 48},
                              "cam2": {"width": 64, "height": 48}})
    text = HEADER + "\ncam0,1,A,1,1\ncam0,1,B,2,2\ncam0,1,C,3,3\n"
    obs = _read(_write(tmp_path / "observations.csv", text), specs)
    assert obs.camera_names == ("cam0", "cam1", "cam2")
    assert obs.seen().tolist() == [[True], [False], [False]]


ROWS = ["cam0,1,A,10,20", "cam0,1,B,11,21", "cam0,1,C,12,22", "cam1,1,A,13,23"]


def _csv(*edits, header=HEADER, extra=()):
    """The rows above with ``(index, field, value)`` edits applied, plus ``extra`` raw lines."""
    rows = [r.split(",") for r in ROWS]
    for i, field, value in edits:
        rows[i][field] = value
    return "\n".join([header] + [",".join(r) for r in rows] + list(extra)) + "\n"


@pytest.mark.parametrize("text, expected", [
    (_csv(header="camera,frame,marker,u"), ["line 1", "missing column", "v"]),
    ("", ["empty file"]),
    (HEADER + "\n", ["no observation rows"]),
    (_csv(header="camera,frame,marker,u,u,v"), ["line 1", "duplicate column", "u"]),
    (_csv((2, 3, "abc")), ["line 4", "u must be a finite number", "'abc'"]),
    (_csv((1, 3, "")), ["line 3", "u must be", "''"]),
    (_csv((2, 4, "nan")), ["line 4", "v must be a finite number", "'nan'"]),
    (_csv((0, 4, "inf")), ["line 2", "v must be", "'inf'"]),
    (_csv((3, 0, "camX")), ["line 5", "unknown camera", "'camX'", "cam0, cam1"]),
    (_csv((3, 2, "D")), ["line 5", "marker", "'D'"]),
    (_csv((1, 1, "1.5")), ["line 3", "frame must be an integer", "'1.5'"]),
    (_csv((1, 1, "x")), ["line 3", "frame", "'x'"]),
    (_csv(extra=["cam0,1,B,30,30"]), ["line 6", "duplicate row", "'cam0'", "frame 1", "marker B", "line 3"]),
    (_csv(extra=["cam0,2,A,1"]), ["line 6", "expected 5 fields, got 4"]),
    (_csv((0, 3, "700")), ["line 2", "outside the 640x480 image of camera 'cam0'"]),
    (_csv((0, 4, "-1.5")), ["line 2", "outside"]),
    (_csv(extra=["", "cam0,1,A,5,5"]), ["line 7", "duplicate row", "line 2"]),
], ids=["missing-column", "empty-file", "header-only", "duplicate-column", "u-non-numeric", "u-empty", "v-nan",
        "v-inf", "unknown-camera", "marker-D", "frame-float", "frame-text", "duplicate-row", "short-row",
        "u-outside-image", "v-negative", "line-numbers-count-blank-lines"])
def test_observations_bad_input(tmp_path, text, expected):
    specs = _specs(tmp_path)
    path = _write(tmp_path / "observations.csv", text)
    with pytest.raises(ValueError) as info:
        read_observations_csv(path, specs)
    msg = str(info.value)
    assert msg.startswith(f"{path}:") and "\n" not in msg
    for part in expected:
        assert part in msg, f"{part!r} not in {msg!r}"


def test_observations_read_a_column_at_a_time_or_row_by_row_alike(tmp_path):
    """A plain file (CRLF line ends too) is converted a column at a time; spaces after commas,
    quoted fields or blank lines send it to the row-by-row reader instead. Every variant
    of the same rows (with and without a time_s column) reads to identical tracks, and the two
    parsers return equal columns on the plain file."""
    from wandcal.formats.observations_csv import _parse_columns, _parse_rows

    specs = _specs(tmp_path)
    cams, markers = {"cam0": 0, "cam1": 1}, {"A": 0, "B": 1, "C": 2}
    rows = ["cam0,1,A,10.25,20", "cam0,1,B,11,21.5", "cam1,1,A,13,23", "cam0,3,C,1e2,2.5e1", "cam1,2,B,7,8"]
    for header, times in (("camera,frame,marker,u,v", [""] * 5), ("camera,frame,marker,u,v,time_s",
                                                                 [",0.1", ",0.1", ",0.1", ",0.3", ",0.2"])):
        plain = "\n".join([header] + [r + t for r, t in zip(rows, times)]) + "\n"
        path = _write(tmp_path / "plain.csv", plain)
        fast, slow = _parse_columns(path, cams, markers), _parse_rows(path, cams, markers)
        assert fast is not None and all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(fast, slow))
        want = read_observations_csv(path, specs)
        variants = [plain.replace(",", ", "), plain.replace("\n", "\r\n"), plain.replace("cam1,", '"cam1",'),
                    plain.replace("\n", "\n\n"), plain.rstrip("\n")]
        for k, text in enumerate(variants):
            path = _write(tmp_path / f"variant{k}.csv", text)
            assert (_parse_columns(path, cams, markers) is None) == (k in (0, 2, 3)), k
            got = read_observations_csv(path, specs)
            for name in want:
                for a, b in zip(got[name], want[name]):
                    assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True), (k, name)


def test_observations_odd_fields_read_as_row_by_row(tmp_path, monkeypatch):
    """Fields that the column reader leaves to int and float (a frame with a plus sign, leading
    zeros or a trailing space, floats in exponent form, with a plus sign, underscores, non-ASCII
    digits, too many digits, a zero's sign, a power of two) give the row-by-row reader's
    values, in chunks of one line and of all; a carriage-return file too."""
    from wandcal.formats import observations_csv as oc

    cams, markers = {"cam0": 0, "c\u00e9": 1}, {"A": 0, "B": 1, "C": 2}
    rows = ["cam0,+1,A,1e2,2.5E1", "cam0,007,B,+3.5,1_000.25", "c\u00e9,2 ,A,\u0661\u0662.5,0.1234567890123456789012",
            "cam0,2,C,-0.0,0", "c\u00e9,-3,B,0.5,.25", "c\u00e9,9,C,12345678901234567890.5,7.", "cam0,10,A,12.5 ,-1.5"]
    for end in ("\n", "\r"):
        path = tmp_path / "o.csv"
        path.write_bytes(end.join(["camera,frame,marker,u,v"] + rows).encode() + end.encode())
        slow = oc._parse_rows(path, cams, markers)
        for chunk in (1, 10_000):
            monkeypatch.setattr(oc, "PARSE_CHUNK_LINES", chunk)
            fast = oc._parse_columns(path, cams, markers)
            assert fast is not None
            for a, b in zip(fast, slow):
                assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), chunk


def test_observations_read_alike_without_x87_long_double(tmp_path, monkeypatch):
    """Where NumPy's long double is not x87's (parse_floats then reads no field), every float
    goes to float of its text: the same columns as the row-by-row reader."""
    from wandcal.formats import csv_text
    from wandcal.formats import observations_csv as oc

    monkeypatch.setattr(csv_text, "_LONG_EXACT", False)
    cams, markers = {"cam0": 0, "cam1": 1}, {"A": 0, "B": 1, "C": 2}
    rng = np.random.default_rng(8)
    rows = [f"cam{k % 2},{k // 6},{'ABC'[k % 3]},{rng.uniform(0, 640)!r},{rng.uniform(0, 480)!r}" for k in range(60)]
    path = tmp_path / "o.csv"
    path.write_text("\n".join(["camera,frame,marker,u,v"] + rows) + "\n", encoding="utf-8")
    assert not csv_text.parse_floats(np.frombuffer(b"1.5", np.uint8), [0], [3])[1].any()
    fast, slow = oc._parse_columns(path, cams, markers), oc._parse_rows(path, cams, markers)
    assert fast is not None
    for a, b in zip(fast, slow):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()


def test_observations_converted_in_chunks_alike(tmp_path, monkeypatch):
    """The column-at-a-time reader converts PARSE_CHUNK_LINES lines at a time (its memory): chunks of
    1, 2 and 3 lines, and one for all, give the row-by-row reader's columns, with a camera name of
    multi-byte UTF-8 characters (the chunks are cut at byte offsets) and a time_s column."""
    from wandcal.formats import observations_csv as oc

    cams, markers = {"kamera_ä": 0, "cam1": 1}, {"A": 0, "B": 1, "C": 2}
    rows = ["kamera_ä,1,A,10.25,20,0.1", "kamera_ä,1,B,11,21.5,0.1", "cam1,1,A,13,23,0.1", "kamera_ä,3,C,1e2,2.5e1,0.3",
            "cam1,2,B,7,8,0.2", "cam1,2,C,7.5,8.5,0.2", "kamera_ä,4,A,0.125,0.5,0.4"]
    path = tmp_path / "o.csv"
    path.write_text("\n".join(["camera,frame,marker,u,v,time_s"] + rows) + "\n", encoding="utf-8")
    slow = oc._parse_rows(path, cams, markers)
    for chunk in (1, 2, 3, 10_000):
        monkeypatch.setattr(oc, "PARSE_CHUNK_LINES", chunk)
        fast = oc._parse_columns(path, cams, markers)
        assert fast is not None and all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(fast, slow)), chunk


def test_samples_csv_bytes_are_the_csv_modules(tmp_path):
    """write_samples_csv joins its rows a column at a time: the bytes are those of the csv
    module's writer of the same rows with every pixel as '%.6f' (quoting the names it quotes),
    and negative and integral pixels and a large sample number come out alike; an empty session
    writes the header alone."""
    import csv
    import io

    from wandcal.formats.observations_csv import write_samples_csv

    rng = np.random.default_rng(3)
    uv = rng.uniform(-1, 640, (3, 7, 3, 2))
    uv[rng.random((3, 7, 3)) < 0.3] = np.nan
    uv[0, 0, 0] = (-0.0000004, 2.0)  # rounds to -0.000000, as '%.6f' writes it
    frames = np.arange(10, 17)
    frames[-1] = 10**12
    for names in (("cam0", " cam 1", "c\u00e9"), ("cam0", "a,b", 'say "x"')):
        obs = WandObservations(names, frames, uv)
        write_samples_csv(tmp_path / "samples.csv", obs)
        want = io.StringIO()
        writer = csv.writer(want, lineterminator="\n")
        writer.writerow(["sample", "camera", "marker", "u", "v"])
        for s in range(7):
            for c in range(3):
                for m in range(3):
                    if np.all(np.isfinite(uv[c, s, m])):
                        writer.writerow([int(frames[s]), names[c], "ABC"[m], "%.6f" % uv[c, s, m, 0],
                                         "%.6f" % uv[c, s, m, 1]])
        assert (tmp_path / "samples.csv").read_bytes() == want.getvalue().encode()
    write_samples_csv(tmp_path / "empty.csv", WandObservations(("cam0",), np.zeros(0, np.int64), np.zeros((1, 0, 3, 2))))
    assert (tmp_path / "empty.csv").read_text() == "sample,camera,marker,u,v\n"


def test_observations_missing_file(tmp_path):
    with pytest.raises(ValueError, match="observations.csv: file not found"):
        read_observations_csv(tmp_path / "observations.csv", _specs(tmp_path))


def test_observations_edge_pixels_accepted(tmp_path):
    """The outer edges of the image (-0.5 and w - 0.5) plus the 0.5 px margin are inside."""
    specs = _specs(tmp_path)
    text = HEADER + "\ncam0,1,A,-1.0,-1.0\ncam0,1,B,640.0,480.0\n"
    obs = _read(_write(tmp_path / "observations.csv", text), specs)
    np.testing.assert_array_equal(obs.uv[0, 0, 1], [640.0, 480.0])


def test_write_observations_refuses_fractional_frames(tmp_path, scene):
    obs = type(scene.obs)(scene.obs.camera_names, scene.obs.frames + 0.5, scene.obs.uv)
    with pytest.raises(ValueError, match="integer"):
        write_observations_csv(tmp_path / "observations.csv", obs)
    assert not (tmp_path / "observations.csv").exists()


# -------------------------------------------------------------------------------------------- rig.json

def _assert_rigs_equal(a, b, tol=1e-12):
    assert a.names == b.names and a.world_frame == b.world_frame
    for ca, cb in zip(a.cameras, b.cameras):
        assert (ca.width, ca.height) == (cb.width, cb.height)
        for x, y in ((ca.intrinsics.K, cb.intrinsics.K), (ca.intrinsics.dist, cb.intrinsics.dist),
                     (ca.pose.R, cb.pose.R), (ca.pose.t, cb.pose.t)):
            np.testing.assert_allclose(x, y, rtol=0, atol=tol * max(1.0, np.abs(x).max()))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rig_json_round_trip(tmp_path, scene_factory, seed):
    rig = scene_factory(seed=seed, n_cams=4, distortion=True).rig
    ref = rig["cam1"]
    rig = rig.transformed(ref.pose.inverse(), "camera:cam1")
    wand = Wand(70.5, 139.25)
    d = rig_to_dict(rig, wand)
    assert d["format"] == "wandcal-rig/1" and d["units"] == "mm" and d["world"] == {"frame": "camera:cam1"}
    assert d["wand"] == {"ab_mm": 70.5, "bc_mm": 139.25}
    assert set(d["cameras"][0]) == {"name", "width", "height", "model", "K", "dist", "R", "t"}
    path = tmp_path / "rig.json"
    write_json_atomic(path, d)
    back, wand_back = read_rig_json(path)
    _assert_rigs_equal(rig, back)
    assert (wand_back.ab_mm, wand_back.bc_mm) == (70.5, 139.25)
    assert rig_to_dict(back, wand_back) == d


def _rig_dict(scene):
    return json.loads(json.dumps(rig_to_dict(scene.rig, scene.wand)))


def _edit(d, path, value):
    *keys, last = path
    for k in keys:
        d = d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value


@pytest.mark.parametrize("path, value, expected", [
    (("format",), "other/2", "format must be 'wandcal-rig/1'"),
    (("units",), "m", "units must be 'mm'"),
    (("wand", "ab_mm"), 0, "wand"),
    (("wand", "bc_mm"), KeyError, "wand: missing key 'bc_mm'"),
    (("world", "frame"), "camera:nope", "world.frame 'camera:nope' names no camera"),
    (("world", "frame"), "lab", "world.frame must be"),
    (("cameras",), [], "cameras must be a non-empty array"),
    (("cameras", 1, "K"), [[1, 0], [0, 1]], "cameras[1] ('cam1').K must be a 3x3 array"),
    (("cameras", 1, "K"), [[1, 0, 0], [0, 1]], "cameras[1] ('cam1').K must be a 3x3 array of numbers, got a ragged"),
    (("cameras", 1, "K"), "eye", "cameras[1] ('cam1').K must be a 3x3 array of numbers, got a string"),
    (("cameras", 1, "K"), [[1000, 5, 500], [0, 1000, 400], [0, 0, 1]], "cameras[1] ('cam1').K"),
    (("cameras", 0, "dist"), [0, 0, 0, 0],
     "cameras[0] ('cam0').dist must be a length-5 array of numbers, got shape (4,)"),
    (("cameras", 2, "R"), [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "cameras[2] ('cam2').R/t: R must be a rotation matrix"),
    (("cameras", 2, "t"), [0, "1", 2],
     "cameras[2] ('cam2').t must be a length-3 array of numbers, got an array with non-numbers"),
    (("cameras", 0, "width"), 0, "cameras[0] ('cam0').width must be a positive integer"),
    (("cameras", 0, "R"), KeyError, "cameras[0] ('cam0'): missing key 'R'"),
    (("cameras", 1, "name"), "cam0", "duplicate camera name(s) cam0"),
])
def test_rig_json_bad_input(tmp_path, scene, path, value, expected):
    d = _rig_dict(scene)
    _edit(d, path, value)
    with pytest.raises(ValueError) as info:
        rig_from_dict(d)
    assert expected in str(info.value)
    file = tmp_path / "rig.json"
    file.write_text(json.dumps(d))
    with pytest.raises(ValueError) as info:
        read_rig_json(file)
    assert str(info.value).startswith(f"{file}: ") and expected in str(info.value)


def test_rig_json_missing_and_malformed(tmp_path):
    with pytest.raises(ValueError, match="rig.json: file not found"):
        read_rig_json(tmp_path / "rig.json")
    with pytest.raises(ValueError, match="rig.json: invalid JSON at line 2"):
        read_rig_json(_write(tmp_path / "rig.json", '{"format":\n  }'))


# --------------------------------------------------------------------------------------- atomic writes

def test_write_json_atomic_failure_keeps_previous_file(tmp_path):
    path = tmp_path / "report.json"
    write_json_atomic(path, {"a": 1, "b": [1.5, 2.5]})
    before = path.read_text()
    big = {"rows": [list(range(100))] * 200, "bad": object()}  # fails after most of it is written
    with pytest.raises(TypeError, match="not JSON serialisable"):
        write_json_atomic(path, big)
    assert path.read_text() == before
    assert json.loads(before) == {"a": 1, "b": [1.5, 2.5]}
    assert os.listdir(tmp_path) == ["report.json"]


def test_write_json_atomic_refuses_nan_and_leaves_nothing(tmp_path):
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "x.json", {"rms": float("nan")})
    assert os.listdir(tmp_path) == []


def test_write_json_atomic_numpy_values(tmp_path):
    write_json_atomic(tmp_path / "x.json", {"n": np.int64(3), "f": np.float32(0.5), "a": np.eye(2)})
    assert json.loads((tmp_path / "x.json").read_text()) == {"n": 3, "f": 0.5, "a": [[1, 0], [0, 1]]}


def test_atomic_open_exception_inside_block(tmp_path):
    path = tmp_path / "out.txt"
    write_text_atomic(path, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(path) as f:
            f.write("new partial")
            raise RuntimeError("boom")
    assert path.read_text() == "old\n" and os.listdir(tmp_path) == ["out.txt"]


def test_atomic_write_permissions(tmp_path):
    path = tmp_path / "a.txt"
    write_text_atomic(path, "x")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    os.chmod(path, 0o600)
    write_text_atomic(path, "y")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and path.read_text() == "y"


def test_observations_reader_only_reads(tmp_path):
    """read_observations_csv returns each camera's rows as they are (its own frame numbers, its
    times or None), one track per camera of cameras.json; matching in time is not its work."""
    specs = _specs(tmp_path)
    text = HEADER + "\ncam1,7,A,10,20\ncam1,7,C,12,22\ncam1,9,B,1,2\n"
    tracks = read_observations_csv(_write(tmp_path / "observations.csv", text), specs)
    assert list(tracks) == ["cam0", "cam1"]
    assert tracks["cam0"].frames.size == 0 and tracks["cam0"].time_s is None
    frames, time_s, uv = tracks["cam1"]
    np.testing.assert_array_equal(frames, [7, 9])
    assert time_s is None and uv.shape == (2, 3, 2)
    np.testing.assert_array_equal(uv[0, [0, 2]], [[10, 20], [12, 22]])
    assert np.isnan(uv[0, 1]).all() and np.isnan(uv[1, [0, 2]]).all()
def test_led_rig_has_no_wand_and_reads_back_as_led():
    import numpy as np

    from wandcal.calib.camera import Camera, Intrinsics, Pose, Rig, Wand
    from wandcal.formats.json_io import rig_from_dict, rig_to_dict

    cams = tuple(Camera(f"cam{k}", 640, 480, Intrinsics.from_focal(500.0, 640, 480),
                        Pose(np.eye(3), np.array([100.0 * k, 0.0, 0.0]))) for k in range(2))
    d = rig_to_dict(Rig(cams, "camera:cam0"), Wand.led())
    assert "wand" not in d
    rig, wand = rig_from_dict(d)
    assert wand.is_led and list(rig.names) == ["cam0", "cam1"]
