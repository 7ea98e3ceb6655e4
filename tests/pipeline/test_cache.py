"""wandcal.stages.cache: stage values saved without pickle and read back exactly, fingerprints
that follow the code, crafted cache files that cannot run code.

The real values are the start (paper) and bundle results of the committed observations sample
(3 cameras, 150 samples), with a few views blanked and one marker moved so that the bundle
result has unused samples (NaN wand points) and a rejection.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import pickle
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from wandcal.calib import paper
from wandcal.calib.bundle import BundleConfig, bundle_adjust
from wandcal.calib.camera import CameraSpec, Wand
from wandcal.calib.evaluate import evaluate_rig
from wandcal.calib.observations import WandObservations
from wandcal.formats import atomic
from wandcal.formats.json_io import rig_to_dict
from wandcal.renders.sample_session import SAMPLE_DIR
from wandcal.stages import cache as cache_module
from wandcal.stages.cache import (StageCache, code_fingerprint, decode_value, encode_value, fingerprint,
                                  hash_sources, source_roots)

WAND = Wand(70.0, 140.0)


def _sample():
    """``(obs, specs)`` of the sample, read here so that the test needs no reader of the pipeline:
    hardware-synchronised, so a sample is a frame. Sample 5 keeps cam0's view alone (unused by
    the bundle adjustment: NaN wand points); cam2's marker B of sample 10 is moved by 40 px."""
    cams = json.loads((SAMPLE_DIR / "cameras.json").read_text())
    specs = [CameraSpec(n, d["width"], d["height"]) for n, d in cams.items()]
    with open(SAMPLE_DIR / "observations.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    names = tuple(cams)
    frames = np.array(sorted({int(r["frame"]) for r in rows}))
    column = {int(fr): i for i, fr in enumerate(frames)}
    uv = np.full((len(names), frames.size, 3, 2), np.nan)
    for r in rows:
        uv[names.index(r["camera"]), column[int(r["frame"])], "ABC".index(r["marker"])] = float(r["u"]), float(r["v"])
    uv[1:, 5] = np.nan
    uv[2, 10, 1] += 40.0
    return WandObservations(names, frames, uv), specs


@pytest.fixture(scope="module")
def results():
    obs, specs = _sample()
    start = paper.calibrate_paper(obs, specs, WAND)
    fit = bundle_adjust(obs, start.rig, WAND, BundleConfig(), reference=start.reference)
    return obs, start, fit


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def assert_identical(a, b, where="value"):
    """``a`` and ``b`` are the same value: same types all the way down, arrays of the same dtype,
    shape, bytes (NaN positions and signed zeros included) and writeability, floats bit for bit,
    dicts with the same keys in the same order."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_identical(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), f"{where}: values differ"
        if a.dtype.kind == "f":
            assert np.array_equal(a, b, equal_nan=True) and np.array_equal(np.isnan(a), np.isnan(b)), where
        assert a.flags.writeable == b.flags.writeable, f"{where}: writeable {a.flags.writeable} != {b.flags.writeable}"
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, float):
        assert _bits(a) == _bits(b), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: {len(a)} items != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            assert_identical(a[k], b[k], f"{where}[{k!r}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _round_trip(tmp_path, stage, value):
    cache = StageCache(tmp_path / "work")
    cache.save(stage, "k", value)
    loaded = StageCache(tmp_path / "work").load(stage, "k")
    assert loaded is not None, f"{stage}: not read back"
    return loaded


# --------------------------------------------------------------------------------------------- codec

def test_every_kind_of_value_round_trips_exactly(tmp_path):
    frozen = np.arange(6.0).reshape(2, 3)
    frozen.setflags(write=False)
    value = {
        "none": None, "bools": [True, False], "ints": [0, -7, 2**70], "text": "cam\u00e9ra \"1\"",
        "floats": (0.1, -0.0, 1e-310, float("nan"), float("inf"), float("-inf"),
                   struct.unpack("<d", struct.pack("<Q", 0xFFF8_0000_0000_0001))[0]),
        "scalars": [np.float64(0.1), np.float32(np.nan), np.int64(-3), np.int32(7), np.uint8(255), np.bool_(True),
                    np.str_("c1")],
        "arrays": [np.array([[np.nan, -0.0], [np.inf, 1.5]]), np.arange(5, dtype=np.int32), np.zeros((0, 3, 2)),
                   np.array(2.5), np.array([True, False]), np.array(["cam0", "cam10"]), frozen,
                   np.asfortranarray(np.arange(6.0).reshape(2, 3)), np.arange(10.0)[::3],
                   np.array([1 + 2j], np.complex128), np.arange(3, dtype=">f8")],
        "nested": ((), [], {}, ((1,), [(2, [3])]), {"$": "not a tag", "items": [1]}),
    }
    loaded = _round_trip(tmp_path, "any", value)
    assert_identical(value, loaded)


def test_real_start_bundle_and_clocks_values_round_trip_exactly(tmp_path, results):
    obs, start, fit = results
    assert np.isnan(fit.wand_points).any() and fit.rejected, "the sample should exercise NaN and rejections"
    for stage, value in (("start", start), ("bundle", fit)):
        loaded = _round_trip(tmp_path, stage, value)
        assert_identical(value, loaded, stage)
        assert json.dumps(rig_to_dict(loaded.rig, WAND)) == json.dumps(rig_to_dict(value.rig, WAND))
        assert evaluate_rig(loaded.rig, obs) == evaluate_rig(value.rig, obs)
    clock = {"partner": "cam0", "shift_s": 2.3e-4, "rate_ppm": 0.0, "centre_s": 1.5, "estimate_shift_s": None,
             "estimate_rate_ppm": None, "median_px_before": 0.31, "median_px_best": float("nan"),
             "improvement": None, "n_pairs": 120, "applied": True, "status": "applied"}
    checks = [{"camera": "cam2", "shift_ms": 0.23, "sigma_px_with": float(fit.sigma_px),
               "sigma_px_without": float(fit.sigma_px) * 1.01, "undone": False, "clock": clock}]
    clocks = (("cam2",), fit, checks)
    assert_identical(clocks, _round_trip(tmp_path, "clocks", clocks), "clocks")


def test_decoded_dataclasses_are_validated(results):
    """A dataclass is rebuilt through its constructor: a crafted rotation that is not one is refused."""
    _, start, _ = results
    structure, arrays = encode_value(start.rig.cameras[0].pose)
    arrays = {**arrays, structure["fields"]["R"]["key"]: 2 * np.eye(3)}
    with pytest.raises(ValueError, match="rotation"):
        decode_value(structure, arrays)


@pytest.mark.parametrize("value, match", [
    ({1: "a"}, "dict key 1"),
    ({"s": {1, 2}}, r"value\['s'\]: cannot cache a builtins.set"),
    (np.array([object()]), "dtype object"),
    (BundleConfig(), "wandcal.calib.bundle.BundleConfig"),
    ([np.ma.array([1.0])], "MaskedArray"),
])
def test_values_it_cannot_hold_are_refused_by_name(value, match):
    with pytest.raises(TypeError, match=match):
        encode_value(value)


def test_a_value_it_cannot_hold_is_computed_not_cached(tmp_path):
    cache = StageCache(tmp_path / "w")
    assert cache.get_or_compute("s", "k", lambda: {"s": {1}}) == {"s": {1}}
    assert cache.status == {"s": "computed"} and not cache.path("s").exists()


def test_cache_file_is_json_and_arrays(tmp_path):
    cache = StageCache(tmp_path / "w")
    cache.save("start", "k1", (np.arange(3.0), 1.5))
    path = tmp_path / "w" / "start.stage.npz"
    assert cache.path("start") == path and sorted(p.name for p in (tmp_path / "w").iterdir()) == [path.name]
    with np.load(path, allow_pickle=False) as z:
        entry = json.loads(z["entry"].tobytes().decode("utf-8"))
        assert entry == {"format": cache_module.CACHE_FORMAT, "stage": "start", "fingerprint": "k1",
                         "value": {"$": "tuple", "items": [{"$": "ndarray", "key": "a0", "dtype": "<f8", "shape": [3],
                                                            "writeable": True}, 1.5]}}
        np.testing.assert_array_equal(z["a0"], np.arange(3.0))


def test_old_pickle_is_never_read_and_is_deleted_on_save(tmp_path):
    work = tmp_path / "w"
    work.mkdir()
    (work / "start.stage.pkl").write_bytes(pickle.dumps({"format": "wandcal-stage/1", "stage": "start",
                                                         "fingerprint": "k", "value": 1}))
    cache = StageCache(work)
    assert cache.load("start", "k") is None
    cache.save("start", "k", 2)
    assert not (work / "start.stage.pkl").exists() and StageCache(work).load("start", "k") == 2


def test_constructing_a_cache_removes_dead_writers_temporaries(tmp_path):
    """The stage cache's folder is the work folder: a run that was killed while writing one of its
    files leaves a temporary file that the next run's cache removes; a live writer's stays."""
    work = tmp_path / "w"
    work.mkdir()
    exited = subprocess.Popen([sys.executable, "-c", "pass"])
    exited.wait()
    host = atomic._host_tag()
    killed, live = (work / f".start.stage.npz.{exited.pid}@{host}.abcdefgh.tmp",
                    work / f".start.stage.npz.{os.getpid()}@{host}.abcdefgh.tmp")
    for p in (killed, live):
        p.write_bytes(b"half")
    StageCache(work, enabled=False)
    assert not killed.exists() and live.exists()
    StageCache(tmp_path / "absent")
    assert not (tmp_path / "absent").exists()


@pytest.mark.parametrize("damage", ["truncated", "empty", "flipped byte"])
def test_damaged_file_is_recomputed(tmp_path, damage):
    """Cache files are written without fsync: what a power failure can leave (an empty or short
    file) and a flipped byte inside an array (the archive's checksum) are recomputed, never read."""
    cache = StageCache(tmp_path / "w")
    cache.save("start", "k", {"x": np.arange(1000.0)})
    data = bytearray(cache.path("start").read_bytes())
    assert StageCache(tmp_path / "w").load("start", "k")["x"].tolist() == list(range(1000))  # intact: read
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "empty":
        data = b""
    else:
        at = bytes(data).index(np.float64(500.0).tobytes())  # inside the array's stored bytes
        data[at + 7] ^= 0x01
    cache.path("start").write_bytes(bytes(data))
    again = StageCache(tmp_path / "w")
    assert again.get_or_compute("start", "k", lambda: "recomputed") == "recomputed"
    assert again.status == {"start": "computed"}


# ------------------------------------------------------------------------------------ crafted files

class _Payload:
    """Unpickling this creates ``marker`` (what a malicious cache file would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _npz_with_entry(path, entry: dict, **arrays) -> None:
    raw = np.frombuffer(json.dumps(entry).encode(), np.uint8)
    with open(path, "wb") as f:
        np.savez(f, entry=raw, **arrays)


def test_crafted_files_run_no_code_and_the_stage_is_recomputed(tmp_path):
    """A pickle with a ``__reduce__`` payload in place of the cache file, one inside the archive
    (an object array member, or the entry itself pickled) and JSON naming ``os.system``,
    ``builtins.eval`` or a wandcal class outside the list: none creates the marker file, every one
    is recomputed by the start stage on the sample."""
    obs, specs = _sample()
    work, marker = tmp_path / "work", tmp_path / "marker"
    work.mkdir()
    key = fingerprint("start", obs.camera_names, obs.frames, obs.uv, specs, WAND, None, paper.PaperConfig())
    path = StageCache(work).path("start")
    payload = pickle.dumps({"format": cache_module.CACHE_FORMAT, "stage": "start", "fingerprint": key,
                            "value": _Payload(marker)})
    objects = np.empty(1, object)
    objects[0] = _Payload(marker)
    entry = {"format": cache_module.CACHE_FORMAT, "stage": "start", "fingerprint": key}

    def write_pickle():
        path.write_bytes(payload)

    def write_object_member():
        _npz_with_entry(path, {**entry, "value": {"$": "ndarray", "key": "a0", "dtype": "|O", "shape": [1],
                                                  "writeable": True}}, a0=objects)

    def write_pickled_entry():
        with open(path, "wb") as f:
            np.savez(f, entry=objects)

    def write_type(name):
        def write():
            _npz_with_entry(path, {**entry, "value": {"$": "dataclass", "type": name,
                                                      "fields": {"command": f"touch {marker}"}}})
        return write

    writers = [write_pickle, write_object_member, write_pickled_entry, write_type("os.system"),
               write_type("builtins.eval"), write_type("wandcal.stages.cache.StageCache"),
               write_type("wandcal.calib.bundle.BundleConfig")]
    fresh = paper.calibrate_paper(obs, specs, WAND)
    for write in writers:
        write()
        assert StageCache(work).load("start", key) is None, write
        cache = StageCache(work)
        result = cache.get_or_compute("start", key, lambda: paper.calibrate_paper(obs, specs, WAND))
        assert cache.status == {"start": "computed"}, write
        assert json.dumps(rig_to_dict(result.rig, WAND)) == json.dumps(rig_to_dict(fresh.rig, WAND))
        assert not marker.exists(), f"{write}: the crafted file ran code"
    assert StageCache(work).load("start", key) is not None  # the recomputed value was saved


# ------------------------------------------------------------------------------------ fingerprints

def _fake_package(root):
    (root / "sub").mkdir(parents=True)
    (root / "stage.py").write_text("def run():\n    return 1\n")
    (root / "sub" / "kernel.c").write_text("int f(void) { return 1; }\n")
    (root / "README.md").write_text("not code\n")
    (root / "__pycache__").mkdir()
    (root / "__pycache__" / "stage.cpython-311.py").write_text("ignored\n")


def test_source_hash_follows_the_code_only(tmp_path, monkeypatch):
    monkeypatch.setattr(cache_module, "RACY_SECONDS", 1e9)  # every file by its bytes: no clock in the test
    root = tmp_path / "pkg"
    _fake_package(root)
    before = hash_sources([root])
    assert hash_sources([root]) == before  # an unchanged tree
    (root / "README.md").write_text("still not code\n")
    (root / "__pycache__" / "stage.cpython-311.py").write_text("still ignored\n")
    assert hash_sources([root]) == before
    for change in (lambda: (root / "stage.py").write_text("def run():\n    return 2\n"),
                   lambda: (root / "sub" / "kernel.c").write_text("int f(void) { return 2; }\n"),
                   lambda: (root / "sub" / "new.py").write_text(""),
                   lambda: (root / "sub" / "new.py").rename(root / "new.py")):
        change()
        after = hash_sources([root])
        assert after != before
        before = after


def test_two_files_under_one_inode_number_both_count(tmp_path):
    """A file system that gives two files one (device, inode) (some FUSE and 9p mounts): the
    second still counts, decided by its real path; the same file reached again does not."""
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("1\n")
    b.write_text("2\n")
    seen, seen_real = {}, set()
    reached = cache_module._reached_before
    assert not reached(str(a), (1, 7), seen, seen_real)
    assert not reached(str(b), (1, 7), seen, seen_real)  # one inode number, another file
    assert reached(str(tmp_path / "." / "b.py"), (1, 7), seen, seen_real)  # b again
    assert reached(str(a), (1, 7), seen, seen_real)  # a again
    assert not reached(str(a), None, {}, set()) and reached(str(a), None, {}, {os.path.realpath(a)})  # no inodes


def test_editing_a_stage_source_invalidates_its_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(cache_module, "RACY_SECONDS", 1e9)  # every file by its bytes: no clock in the test
    root = tmp_path / "pkg"
    _fake_package(root)
    monkeypatch.setattr(cache_module, "source_roots", lambda: [root])
    code_fingerprint.cache_clear()
    try:
        key = fingerprint("start", np.arange(3.0))
        cache = StageCache(tmp_path / "w")
        cache.save("start", key, "made by run() returning 1")
        code_fingerprint.cache_clear()
        assert fingerprint("start", np.arange(3.0)) == key  # nothing edited
        (root / "stage.py").write_text("def run():\n    return 2\n")
        code_fingerprint.cache_clear()
        edited = fingerprint("start", np.arange(3.0))
        assert edited != key
        assert StageCache(tmp_path / "w").get_or_compute("start", edited, lambda: "made by run() returning 2") \
            == "made by run() returning 2"
    finally:
        code_fingerprint.cache_clear()


def test_code_fingerprint_hashes_the_installed_packages_once(monkeypatch):
    roots = source_roots()
    files = {p.relative_to(r).as_posix() for r in roots for p in r.rglob("*") if p.is_file()}
    for name in ("stages/cache.py", "stages/detect.py", "paper.py", "bundle.py", "blobs.py", "_blobs_native.c"):
        assert name in files, name
    calls = []
    monkeypatch.setattr(cache_module, "hash_sources", lambda r: calls.append(list(r)) or "h")
    code_fingerprint.cache_clear()
    try:
        assert code_fingerprint() == code_fingerprint() == "h" and calls == [roots]
    finally:
        code_fingerprint.cache_clear()


def _read_log(monkeypatch):
    """The paths whose bytes hash_sources reads from now on."""
    read, real = [], cache_module._read_bytes
    monkeypatch.setattr(cache_module, "_read_bytes", lambda path: read.append(Path(path).name) or real(path))
    return read


def test_source_hash_reads_only_the_files_that_changed_lately(tmp_path, monkeypatch):
    """Files whose status is older than RACY_SECONDS count by their status alone (no bytes read);
    the status follows every write (a new inode, another size, another time) and a status change
    alone (touch) changes the hash too; files changed within RACY_SECONDS are read."""
    start = time.time_ns()
    root = tmp_path / "pkg"
    _fake_package(root)
    read = _read_log(monkeypatch)
    later = start + 10**11  # 100 s on: every file's status is older than RACY_SECONDS
    before = hash_sources([root], now_ns=later)
    assert read == [] and hash_sources([root], now_ns=later) == before
    (root / "stage.py.new").write_text("def run():\n    return 2\n")  # an editor's save: a new inode
    os.replace(root / "stage.py.new", root / "stage.py")
    replaced = hash_sources([root], now_ns=later)
    assert read == [] and replaced != before
    (root / "sub" / "kernel.c").write_text("int f(void) { return 22; }\n")  # in place, another size
    grown = hash_sources([root], now_ns=later)
    assert read == [] and grown != replaced
    st = (root / "stage.py").stat()
    os.utime(root / "stage.py", ns=(st.st_atime_ns, st.st_mtime_ns - 10**9))  # status alone
    assert hash_sources([root], now_ns=later) != grown
    hash_sources([root], now_ns=start)  # every file was written or touched since then
    assert sorted(read) == ["kernel.c", "stage.py"]


def test_source_hash_reads_every_file_where_the_status_misses_writes(tmp_path, monkeypatch):
    """Without STATUS_SEES_WRITES (Windows) every file counts by its bytes: a rewrite of the same
    size whose modification time is set back still changes the hash."""
    root = tmp_path / "pkg"
    _fake_package(root)
    monkeypatch.setattr(cache_module, "STATUS_SEES_WRITES", False)
    read = _read_log(monkeypatch)
    later = time.time_ns() + 10**11
    before = hash_sources([root], now_ns=later)
    assert sorted(read) == ["kernel.c", "stage.py"]
    path = root / "stage.py"
    st = path.stat()
    path.write_text("def run():\n    return 2\n")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert hash_sources([root], now_ns=later) != before


def test_a_file_under_two_roots_counts_once(tmp_path):
    """A root inside another (a sub-package in its parent's folder): its files' second appearance
    adds nothing, so the hash is that of the outer root alone."""
    root = tmp_path / "pkg"
    _fake_package(root)
    now = time.time_ns()
    for later in (now, now + 10**11):  # by their bytes and by their status
        alone = hash_sources([root], now_ns=later)
        assert hash_sources([root, root / "sub"], now_ns=later) == alone
        assert hash_sources([root / "sub", root], now_ns=later) != alone  # sub's files count as root 0's


def test_editing_the_code_detects_again(tmp_path, monkeypatch):
    """The detect stage's fingerprint (:func:`wandcal.stages.detect.session_fingerprint`) follows
    the code as well: the committed frames session with the same settings, before and after an
    edit."""
    from wandcal.renders.sample_session import FRAMES_DIR
    from wandcal.stages.detect import DetectConfig, session_fingerprint
    from wandcal.stages.ingest import discover_session

    root = tmp_path / "pkg"
    _fake_package(root)
    monkeypatch.setattr(cache_module, "source_roots", lambda: [root])
    monkeypatch.setattr(cache_module, "RACY_SECONDS", 1e9)  # every file by its bytes: no clock in the test
    session = discover_session(FRAMES_DIR)
    try:
        code_fingerprint.cache_clear()
        before = session_fingerprint(session, DetectConfig(), WAND.b_fraction)
        code_fingerprint.cache_clear()
        assert session_fingerprint(session, DetectConfig(), WAND.b_fraction) == before
        (root / "sub" / "kernel.c").write_text("int f(void) { return 2; }\n")
        code_fingerprint.cache_clear()
        assert session_fingerprint(session, DetectConfig(), WAND.b_fraction) != before
    finally:
        code_fingerprint.cache_clear()
