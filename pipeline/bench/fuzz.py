"""``wandcal bench fuzz``: every reader of an input file under seeded random corruption (issue 18 item 6).

Each reader (:data:`TARGETS`) starts from a small valid file of its format, and each case
corrupts it at the byte level (:func:`fuzz_input`: flipped, replaced, inserted, deleted or
duplicated bytes, truncation, swapped or repeated lines, numbers turned into NaN, infinities,
huge or odd ones, other encodings and line endings, odd characters) before the reader reads it.
A reader may accept the file or refuse it with a :class:`ValueError` (the CLI's exit 2) whose
message names the file; anything else is a failure: another exception, a message without the
file's name, or a case that runs past :data:`HANG_S` (a hang). A crash of the interpreter
ends the run; ``-vv`` logs every case before it runs, so the last one logged is the culprit.

Case ``k`` of reader ``r`` under seed ``s`` is drawn from ``np.random.default_rng([s, r, k])``
alone, so any case is reproduced by itself: :func:`run_case` (``name``, ``seed``, ``case``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import signal
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["TARGETS", "FuzzTarget", "FuzzResult", "HANG_S", "target_names", "fuzz_input", "run_case",
           "fuzz_target", "run_bench_fuzz"]

log = logging.getLogger(__name__)

HANG_S = 10.0
"""A case that runs longer than this (s) is a hang: every reader reads its small file in
milliseconds (the slowest case of ``wandcal bench fuzz`` is printed)."""

_CAMERAS = (("cam0", 640, 480), ("cam1", 640, 480), ("cam2", 800, 600))


def _specs():
    from wandcal.calib.camera import CameraSpec

    return [CameraSpec(n, w, h) for n, w, h in _CAMERAS]


def _rig():
    """A small 3-camera rig with distortion (the readers' seeds are written from it)."""
    from wandcal.calib.camera import Camera, Intrinsics, Rig
    from wandcal.renders.scenes import look_at_pose

    cams = []
    for k, (name, w, h) in enumerate(_CAMERAS):
        angle = 0.7 * k
        center = [2500.0 * math.cos(angle), 2500.0 * math.sin(angle), 1500.0]
        intr = Intrinsics(600.0 + 20 * k, 601.0 + 20 * k, (w - 1) / 2 + 3, (h - 1) / 2 - 2,
                          np.array([-0.1, 0.02, 1e-4, -2e-4, 0.001]))
        cams.append(Camera(name, w, h, intr, look_at_pose(center, [0.0, 0.0, 900.0])))
    return Rig(tuple(cams), "camera:cam0")


# ------------------------------------------------------------------------------------ valid seeds

def _seed_cameras_json() -> bytes:
    return json.dumps({n: {"width": w, "height": h, "frame_offset": k} for k, (n, w, h) in enumerate(_CAMERAS)},
                      indent=2).encode()


def _rows(rng, n_frames: int):
    for f in range(n_frames):
        for name, w, h in _CAMERAS:
            yield name, 3 * f + 1, rng.uniform(10, w - 10), rng.uniform(10, h - 10), 0.01 * f + 0.001


def _seed_observations(with_time: bool) -> Callable[[], bytes]:
    def make() -> bytes:
        rng = np.random.default_rng(1)
        lines = ["camera,frame,marker,u,v" + (",time_s" if with_time else "")]
        for name, frame, u, v, t in _rows(rng, 3):
            for k, m in enumerate("ABC"):
                lines.append(f"{name},{frame},{m},{u + 7 * k!r},{v - 5 * k!r}" + (f",{t!r}" if with_time else ""))
        return ("\n".join(lines) + "\n").encode()
    return make


def _seed_blobs() -> bytes:
    rng = np.random.default_rng(2)
    lines = ["camera,frame,time_s,u,v,area,peak"]
    for name, frame, u, v, t in _rows(rng, 3):
        for k in range(3):
            lines.append(f"{name},{frame},{t!r},{u + 9 * k!r},{v + 4 * k!r},{12.5 + k},{200 + k}")
    return ("\n".join(lines) + "\n").encode()


def _seed_timestamps() -> bytes:
    return ("frame,time_s\n" + "".join(f"{f},{0.0166667 * f + 0.5!r}\n" for f in range(12))).encode()


_SCENE_TOML = """name = "fuzz-rig"
world_frame = "origin"
n_frames = 30
fps = 60.0
marker_diameter_mm = 14.0

[wand]
ab_mm = 70.0
bc_mm = 140.0

[volume]
min_mm = [-500.0, -500.0, 300.0]
max_mm = [500.0, 500.0, 1300.0]

[[cameras]]
name = "cam0"
width = 640
height = 480
focal_px = 600.0
cx_px = 320.0
dist = [-0.1, 0.01, 0.0, 0.0, 0.0]
position_mm = [2500.0, 0.0, 1500.0]
look_at_mm = [0.0, 0.0, 800.0]
up = [0.0, 0.0, 1.0]

[[cameras]]
name = "cam1"
width = 640
height = 480
fx_px = 610.0
fy_px = 611.0
R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
t_mm = [0.0, 0.0, 2500.0]

[sync]
max_offset_frames = 3
jitter_ms = 0.5

[origin]
leg_x_mm = 400.0
leg_y_mm = 300.0
n_frames = 2
"""

_PRESET_TOML = """preset = "ci-small"
n_frames = 20

[wand]
length_mm = 200.0
end_diameters_mm = [14.0, 24.0]

[faults]
n_distractors = 2

[background]
n_points = 5
"""


def _seed_points() -> bytes:
    rng = np.random.default_rng(3)
    lines = ["camera,point,u,v"]
    for p in range(4):
        for name, w, h in _CAMERAS:
            lines.append(f"{name},{p},{rng.uniform(0, w - 1)!r},{rng.uniform(0, h - 1)!r}")
    return ("\n".join(lines) + "\n").encode()


def _seed_intrinsics_json() -> bytes:
    rig = _rig()
    return json.dumps({c.name: {"model": "pinhole", "K": c.intrinsics.K.tolist(), "dist": c.intrinsics.dist.tolist(),
                                "width": c.width, "height": c.height} for c in rig.cameras}, indent=2).encode()


def _seed_rig_json() -> bytes:
    from wandcal.calib.camera import Wand
    from wandcal.formats.json_io import rig_to_dict

    return (json.dumps(rig_to_dict(_rig(), Wand(70.0, 140.0)), indent=2) + "\n").encode()


def _seed_anipose() -> bytes:
    from wandcal.formats.export import anipose_toml

    return anipose_toml(_rig()).encode()


def _seed_opencv() -> bytes:
    from wandcal.formats.export import opencv_yaml

    return opencv_yaml(_rig()).encode()


def _seed_profile() -> bytes:
    from wandcal.formats.export import camera_profile_text

    return camera_profile_text(_rig()).encode()


def _dltdv_text(rng, n_rows: int, n_points: int, header: bool, names=None) -> bytes:
    names = names or [f"pt{p + 1}" for p in range(n_points)]
    cols = [f"{names[p]}_cam{c + 1}_{a}" for p in range(n_points) for c in range(len(_CAMERAS)) for a in "XY"]
    lines = [",".join(cols)] if header else []
    for r in range(n_rows):
        cells = []
        for p in range(n_points):
            for c, (_, w, h) in enumerate(_CAMERAS):
                if (r + p + c) % 5 == 4:
                    cells += ["NaN", "NaN"]
                else:
                    cells += [f"{rng.uniform(1, w):.4f}", f"{rng.uniform(1, h):.4f}"]
        lines.append(",".join(cells))
    return ("\n".join(lines) + "\n").encode()


def _seed_easywand_wand() -> bytes:
    return _dltdv_text(np.random.default_rng(4), 6, 2, header=True)


def _seed_easywand_headerless() -> bytes:
    return _dltdv_text(np.random.default_rng(5), 6, 2, header=False)


def _seed_dltdv_wand() -> bytes:
    return _dltdv_text(np.random.default_rng(6), 6, 3, header=True)


def _seed_argus_wand() -> bytes:
    return _dltdv_text(np.random.default_rng(7), 6, 2, header=True, names=["wand end 1", "wand end 2"])


def _seed_background() -> bytes:
    rng = np.random.default_rng(8)
    cols = [f"cam{c + 1}_{a}" for c in range(len(_CAMERAS)) for a in "XY"]
    rows = [",".join(f"{rng.uniform(1, 400):.3f}" for _ in cols) for _ in range(5)]
    return (",".join(cols) + "\n" + "\n".join(rows) + "\n").encode()


# ---------------------------------------------------------------------------------------- readers

def _read_cameras_json(path):
    from wandcal.formats.json_io import read_cameras_json, read_frame_offsets

    return read_cameras_json(path), read_frame_offsets(path)


def _read_observations(path):
    from wandcal.formats.observations_csv import read_observations_csv

    return read_observations_csv(path, _specs())


def _read_blobs(path):
    from wandcal.formats.blobs_csv import read_blobs_csv

    return read_blobs_csv(path, _specs(), with_area=True)


def _read_timestamps(path):
    from wandcal.stages.ingest import read_timestamps_csv

    return read_timestamps_csv(path)


def _read_scene(path):
    from wandcal.render_cmd import load_render_scene

    return load_render_scene(path)


def _read_points(path):
    from wandcal.formats.points_csv import read_points_csv

    return read_points_csv(path, _specs())


def _read_intrinsics(path, specs=None):
    from wandcal.formats.intrinsics import match_intrinsics, read_intrinsics

    return match_intrinsics(read_intrinsics(path), _specs() if specs is None else specs)


def _read_profile_intrinsics(path):
    """A camera profile as known intrinsics: its cameras are cam1..camN (``wandcal import``'s names)."""
    from wandcal.calib.camera import CameraSpec

    return _read_intrinsics(path, [CameraSpec(f"cam{k + 1}", w, h) for k, (_, w, h) in enumerate(_CAMERAS)])


def _read_rig_json(path):
    from wandcal.formats.json_io import read_rig_json

    return read_rig_json(path)


def _read_wand(tool_module: str, n_cams: int | None = None):
    def read(path):
        import importlib

        tool = importlib.import_module(f"wandcal.formats.{tool_module}").TOOL
        return tool.read_wand_points(path, n_cams=n_cams, cams_source="the camera profile" if n_cams else "")
    return read


def _read_background(path):
    from wandcal.formats.dltdv import TOOL

    return TOOL.read_static_points(path, n_cams=len(_CAMERAS), cams_source="the wand points file")


def _read_profile(path):
    from wandcal.formats.easywand import read_camera_profile

    return read_camera_profile(path)


@dataclasses.dataclass(frozen=True)
class FuzzTarget:
    """One reader under test: its name, the file name its input is written as (the suffix picks
    the intrinsics format), a valid seed file and the reading function."""

    name: str
    file_name: str
    seed: Callable[[], bytes]
    read: Callable[[Path], object]


TARGETS = (
    FuzzTarget("cameras.json", "cameras.json", _seed_cameras_json, _read_cameras_json),
    FuzzTarget("observations.csv", "observations.csv", _seed_observations(False), _read_observations),
    FuzzTarget("observations.csv+time_s", "observations.csv", _seed_observations(True), _read_observations),
    FuzzTarget("blobs.csv", "blobs.csv", _seed_blobs, _read_blobs),
    FuzzTarget("timestamps.csv", "timestamps.csv", _seed_timestamps, _read_timestamps),
    FuzzTarget("scene.toml", "scene.toml", lambda: _SCENE_TOML.encode(), _read_scene),
    FuzzTarget("scene.toml (preset)", "scene.toml", lambda: _PRESET_TOML.encode(), _read_scene),
    FuzzTarget("points.csv", "points.csv", _seed_points, _read_points),
    FuzzTarget("intrinsics.json", "intrinsics.json", _seed_intrinsics_json, _read_intrinsics),
    FuzzTarget("rig.json", "rig.json", _seed_rig_json, _read_rig_json),
    FuzzTarget("rig.json (intrinsics)", "rig.json", _seed_rig_json, _read_intrinsics),
    FuzzTarget("OpenCV yml", "calibration.yml", _seed_opencv, _read_intrinsics),
    FuzzTarget("anipose toml", "calibration.toml", _seed_anipose, _read_intrinsics),
    FuzzTarget("easyWand profile", "profile.txt", _seed_profile, _read_profile),
    FuzzTarget("easyWand profile (intrinsics)", "profile.txt", _seed_profile, _read_profile_intrinsics),
    FuzzTarget("easyWand wand points", "wandpts.csv", _seed_easywand_wand, _read_wand("easywand")),
    FuzzTarget("easyWand, no header", "wandpts.csv", _seed_easywand_headerless, _read_wand("easywand", 3)),
    FuzzTarget("DLTdv wand points", "xypts.csv", _seed_dltdv_wand, _read_wand("dltdv")),
    FuzzTarget("Argus wand points", "wand-xypts.csv", _seed_argus_wand, _read_wand("argus")),
    FuzzTarget("background points", "background.csv", _seed_background, _read_background),
)


def target_names() -> list[str]:
    return [t.name for t in TARGETS]


def _target(name: str) -> tuple[int, FuzzTarget]:
    for i, t in enumerate(TARGETS):
        if t.name == name:
            return i, t
    raise ValueError(f"unknown fuzz target {name!r} (targets: {', '.join(target_names())})")


# -------------------------------------------------------------------------------------- mutations

_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_ODD_NUMBERS = (b"nan", b"NaN", b"-nan", b"inf", b"-inf", b"Infinity", b"1e309", b"-1e309", b"1e308", b"1e-320",
                b"0", b"-0", b"-1", b"0.0", b"99999999999999999999999", b"9" * 5000, b"", b" ", b"0x10", b"1_000",
                "\u0663\u0664".encode(), b"1e", b"--1", b"+5", b"1.5.2", b"true", b"null", b"[]", b"{}", b'""')
_ODD_BYTES = (b"\x00", b"\xff", b"\xfe", b'"', b"'", b",", b";", b"\n", b"\r", b"\t", b"[", b"]", b"{", b"}", b"=",
              b"#", b"%", b"\\", b"\xc3", b"\xe2\x80\xa8", b"\xc2\x85", b"\x0b", b"\x0c", b"\x1c", b"\xef\xbb\xbf",
              "\u00e9".encode(), "\u200b".encode(), b"\x1b[2J")


def _mutate(data: bytes, rng) -> tuple[bytes, str]:
    """One random corruption of ``data`` and what it was."""
    n = len(data)
    kind = int(rng.integers(14))
    pos = int(rng.integers(n + 1)) if n else 0
    if kind == 0 and n:  # flip bits
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(n))
            b[i] ^= 1 << int(rng.integers(8))
        return bytes(b), "flipped bits"
    if kind == 1 and n:  # replace a byte
        new = _ODD_BYTES[int(rng.integers(len(_ODD_BYTES)))] if rng.random() < 0.6 else bytes([int(rng.integers(256))])
        i = int(rng.integers(n))
        return data[:i] + new + data[i + 1:], f"byte {i} -> {new!r}"
    if kind == 2:  # insert random bytes
        chunk = bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
        return data[:pos] + chunk + data[pos:], f"inserted {chunk!r} at {pos}"
    if kind == 3 and n:  # delete a range
        j = min(n, pos + int(rng.integers(1, 40)))
        return data[:pos] + data[j:], f"deleted bytes {pos}:{j}"
    if kind == 4:  # truncate
        return data[:pos], f"truncated at {pos}"
    if kind == 5 and n:  # duplicate a range
        j = min(n, pos + int(rng.integers(1, 80)))
        return data[:j] + data[pos:j] + data[j:], f"duplicated bytes {pos}:{j}"
    lines = data.split(b"\n")
    if kind == 6 and len(lines) > 1:  # swap two lines
        i, j = (int(x) for x in rng.integers(len(lines), size=2))
        lines[i], lines[j] = lines[j], lines[i]
        return b"\n".join(lines), f"swapped lines {i + 1} and {j + 1}"
    if kind == 7 and lines:  # repeat a line, a few or many times
        i, times = int(rng.integers(len(lines))), int(rng.choice([1, 2, 50, 500]))
        return b"\n".join(lines[:i] + [lines[i]] * (times + 1) + lines[i + 1:]), f"line {i + 1} repeated {times}x"
    if kind == 8 and len(lines) > 1:  # delete a line
        i = int(rng.integers(len(lines)))
        return b"\n".join(lines[:i] + lines[i + 1:]), f"deleted line {i + 1}"
    numbers = list(_NUMBER.finditer(data))
    if kind in (9, 10) and numbers:  # a number made odd
        m = numbers[int(rng.integers(len(numbers)))]
        new = _ODD_NUMBERS[int(rng.integers(len(_ODD_NUMBERS)))]
        return data[:m.start()] + new + data[m.end():], f"number {m.group()!r} at {m.start()} -> {new[:20]!r}"
    if kind == 11:  # another encoding or line ending
        how = int(rng.integers(5))
        text = data.decode("utf-8", "replace")
        if how == 0:
            return text.encode("utf-16"), "encoded as UTF-16"
        if how == 1:
            return (text[:pos] + "\u00e9\u00fc" + text[pos:]).encode("latin-1", "replace"), "latin-1 with accents"
        if how == 2:
            return data.replace(b"\n", b"\r\n"), "CRLF line endings"
        if how == 3:
            return data.replace(b"\n", b"\r"), "CR line endings"
        return b"\xef\xbb\xbf" + data, "UTF-8 BOM"
    if kind == 12:  # an odd character inserted
        new = _ODD_BYTES[int(rng.integers(len(_ODD_BYTES)))]
        return data[:pos] + new + data[pos:], f"inserted {new!r} at {pos}"
    # kind 13 (and the cases above that did not apply): a line emptied or a field cut
    if lines:
        i = int(rng.integers(len(lines)))
        cut = lines[i][:int(rng.integers(len(lines[i]) + 1))]
        return b"\n".join(lines[:i] + [cut] + lines[i + 1:]), f"line {i + 1} cut to {len(cut)} bytes"
    return data + b"\n", "appended a newline"


def fuzz_input(name: str, seed: int, case: int) -> tuple[bytes, str]:
    """The corrupted input of case ``case`` of target ``name`` under ``seed``, and how it was
    corrupted (1-3 mutations of the target's valid file)."""
    index, target = _target(name)
    rng = np.random.default_rng([int(seed), index, int(case)])
    data, steps = target.seed(), []
    for _ in range(int(rng.integers(1, 4))):
        data, what = _mutate(data, rng)
        steps.append(what)
    return data, "; ".join(steps)


# ---------------------------------------------------------------------------------------- running

class _Hang(BaseException):
    """Raised by the alarm of a case that runs past :data:`HANG_S` (not an Exception: a reader's
    ``except Exception`` cannot swallow it)."""


def _with_alarm(fn, limit_s: float):
    """``fn()`` under a real-time alarm of ``limit_s`` (main thread on POSIX; else no limit)."""
    use = hasattr(signal, "setitimer") and limit_s > 0
    if use:
        try:
            old = signal.signal(signal.SIGALRM, _raise_hang)
        except ValueError:  # not the main thread
            use = False
    if not use:
        return fn()
    signal.setitimer(signal.ITIMER_REAL, limit_s)
    try:
        return fn()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _raise_hang(signum, frame):
    raise _Hang()


@dataclasses.dataclass(frozen=True)
class CaseOutcome:
    """What one case gave: ``"accepted"``, ``"refused"`` or ``"failed"``, the error (type and
    message) where there is one, how long it took (s) and the first warning it raised, if any."""

    name: str
    seed: int
    case: int
    outcome: str
    error: str
    mutation: str
    seconds: float
    warning: str = ""

    def reproduce(self) -> str:
        return (f"python -c \"from wandcal.bench.fuzz import run_case; run_case({self.name!r}, {self.seed}, "
                f"{self.case})\"")

    def describe(self) -> str:
        if self.case < 0:
            return f"{self.name}: {self.error}"
        return (f"{self.name} seed {self.seed} case {self.case} ({self.mutation}): {self.error}; reproduce: "
                f"{self.reproduce()}")


def _one(target: FuzzTarget, path: Path, seed: int, case: int, hang_s: float) -> CaseOutcome:
    data, mutation = fuzz_input(target.name, seed, case)
    path.write_bytes(data)
    log.debug("fuzz %s seed %d case %d: %s", target.name, seed, case, mutation)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        outcome = _outcome(target, path, seed, case, hang_s, mutation)
    if caught:  # e.g. numpy's overflow warnings: printed to a user above the one-line error
        w = caught[0]
        outcome = dataclasses.replace(outcome, warning=f"{w.category.__name__}: {w.message} "
                                                       f"({Path(w.filename).name}:{w.lineno})")
    return outcome


def _outcome(target: FuzzTarget, path: Path, seed: int, case: int, hang_s: float, mutation: str) -> CaseOutcome:
    start = time.perf_counter()
    try:
        _with_alarm(lambda: target.read(path), hang_s)
    except ValueError as e:
        seconds = time.perf_counter() - start
        message = str(e)
        if path.name not in message:
            return CaseOutcome(target.name, seed, case, "failed", f"ValueError without the file's name: {message!r}",
                               mutation, seconds)
        if "\n" in message.strip():
            return CaseOutcome(target.name, seed, case, "failed", f"ValueError of several lines: {message!r}",
                               mutation, seconds)
        return CaseOutcome(target.name, seed, case, "refused", message, mutation, seconds)
    except _Hang:
        return CaseOutcome(target.name, seed, case, "failed", f"hang: still running after {hang_s:g} s", mutation,
                           time.perf_counter() - start)
    except Exception as e:  # noqa: BLE001 - what the fuzzing is looking for
        return CaseOutcome(target.name, seed, case, "failed", f"{type(e).__name__}: {' '.join(str(e).split())[:200]}",
                           mutation, time.perf_counter() - start)
    return CaseOutcome(target.name, seed, case, "accepted", "", mutation, time.perf_counter() - start)


def run_case(name: str, seed: int, case: int, folder=None) -> CaseOutcome:
    """Run one case (to reproduce a failure): write its input into ``folder`` (a temporary one by
    default), read it, print and return the outcome; with a failure, the reader is called once
    more without the guard, so that its traceback shows."""
    _, target = _target(name)
    with tempfile.TemporaryDirectory(prefix="wandcal-fuzz-") as tmp:
        path = Path(folder or tmp) / target.file_name
        outcome = _one(target, path, seed, case, HANG_S)
        print(f"{outcome.outcome}: {outcome.describe()}")
        if outcome.outcome == "failed" and not outcome.error.startswith("hang"):
            target.read(path)
    return outcome


@dataclasses.dataclass(frozen=True)
class FuzzResult:
    """The cases of one target: counts, failures and the slowest case."""

    name: str
    seed: int
    n_cases: int
    accepted: int
    refused: int
    failures: tuple
    slowest: CaseOutcome | None
    warned: tuple = ()

    def failure_types(self) -> str:
        counts = Counter(f.error.split(":", 1)[0] for f in self.failures)
        return ", ".join(f"{k} x{v}" for k, v in sorted(counts.items())) or "-"


def fuzz_target(name: str, seed: int = 0, cases: int = 100, hang_s: float = HANG_S) -> FuzzResult:
    """Run ``cases`` cases of target ``name`` (:data:`TARGETS`) under ``seed``."""
    _, target = _target(name)
    accepted = refused = 0
    failures, warned, slowest = [], [], None
    with tempfile.TemporaryDirectory(prefix="wandcal-fuzz-") as tmp:
        path = Path(tmp) / target.file_name
        path.write_bytes(target.seed())
        try:  # the valid file first: it must be accepted (and the reader's imports are then done)
            target.read(path)
        except Exception as e:  # noqa: BLE001
            failures.append(CaseOutcome(name, int(seed), -1, "failed", f"the valid seed file is refused: "
                                        f"{type(e).__name__}: {e}", "none", 0.0))
        for case in range(int(cases)):
            outcome = _one(target, path, seed, case, hang_s)
            accepted += outcome.outcome == "accepted"
            refused += outcome.outcome == "refused"
            if outcome.outcome == "failed":
                failures.append(outcome)
            if outcome.warning:
                warned.append(outcome)
            if slowest is None or outcome.seconds > slowest.seconds:
                slowest = outcome
    return FuzzResult(name, int(seed), int(cases), accepted, refused, tuple(failures), slowest, tuple(warned))


def run_bench_fuzz(cases: int | None = None, seed: int | None = None, quick: bool = False) -> dict:
    """``wandcal bench fuzz``: every target, ``cases`` cases each (default 1000; ``quick``: 100),
    one table row per target, then every failure with the call that reproduces it."""
    from wandcal.bench.tables import machine_description

    cases = (100 if quick else 1000) if cases is None else int(cases)
    seed = 0 if seed is None else int(seed)
    if cases <= 0:
        raise ValueError(f"--cases must be a positive integer, got {cases}")
    rows, notes, start = [], [], time.perf_counter()
    for target in TARGETS:
        r = fuzz_target(target.name, seed, cases)
        slow = r.slowest
        rows.append([r.name, r.n_cases, r.accepted, r.refused, len(r.failures), r.failure_types(), len(r.warned),
                     1e3 * slow.seconds if slow else math.nan, slow.case if slow else "-"])
        notes += [f.describe() for f in r.failures[:5]]
        if len(r.failures) > 5:
            notes.append(f"{r.name}: {len(r.failures) - 5} more failures")
        for text in sorted({w.warning for w in r.warned})[:3]:
            first = next(w for w in r.warned if w.warning == text)
            notes.append(f"{r.name}: warned {text} (seed {first.seed} case {first.case}: {first.reproduce()})")
    notes.insert(0, f"seed {seed}, {cases} cases per reader, {time.perf_counter() - start:.1f} s in all; a failure is "
                 f"an exception other than ValueError, a ValueError whose message does not name the file or spans "
                 f"lines, or a case past {HANG_S:g} s")
    table = {"title": "Readers under random corruption (accepted or refused with a ValueError naming the file)",
             "columns": ["reader", "cases", "accepted", "refused", "failures", "failure types", "warned",
                         "slowest_ms", "slowest case"],
             "rows": rows, "notes": notes}
    return {"title": "wandcal bench fuzz", "machine": machine_description(), "tables": [table]}
