"""Known camera intrinsics (``K``, distortion) from another calibration: ``--intrinsics-from FILE``.

:func:`read_intrinsics` detects the file's format and reads, per camera, ``K`` and a lens model
with its distortion (:class:`wandcal.calib.camera.Intrinsics`): ``"pinhole"``, OpenCV's ``(k1, k2,
p1, p2, k3)``, or ``"fisheye"``, OpenCV's fisheye ``(k1, k2, k3, k4)``:

=================  ========================================================================
format             how it is recognised, what is read
=================  ========================================================================
``intrinsics.json``  a JSON object of objects ``{"<camera>": {"model": "pinhole", "K", "dist"}}``
                   (written by ``wandcal import``; the work folder's own is read by
                   ``calibrate`` without being asked); ``model`` absent is pinhole.
``rig.json``       a JSON object with ``"format": "wandcal-rig/1"``
                   (:func:`wandcal.formats.json_io.rig_from_dict`): each camera's ``model``,
                   ``K``, ``dist``, ``width`` and ``height``.
anipose            a ``.toml`` file (aniposelib's ``calibration.toml``, as ``wandcal export
                   --format anipose`` writes it): tables with ``name``, ``size``, ``matrix``,
                   ``distortions``; ``fisheye = true`` (aniposelib's flag) is the fisheye
                   model with its 4 ``distortions``.
OpenCV             a ``.yml``/``.yaml``/``.xml`` ``FileStorage`` file as ``wandcal export
                   --format opencv`` writes it: ``camera_<i>_name``, ``camera_<i>_size``,
                   ``camera_<i>_K``, ``camera_<i>_dist``, ``camera_<i>_model`` (absent:
                   pinhole).
camera profile     anything else: an easyWand (or Argus) camera profile, ``cam f width height
                   cx cy AR [k1 k2 t1 t2 k3]`` (:func:`wandcal.formats.easywand.read_camera_profile`),
                   camera number ``k`` being ``camk`` (as ``wandcal import`` names them), in
                   easyWand's pixel convention (top-left; a profile of another origin is
                   imported with ``wandcal import ... --profile --pixel-origin``, which writes
                   ``intrinsics.json``).
=================  ========================================================================

Cameras are matched by name. A file may hold a subset of the session's cameras (the others
are calibrated as without it; :func:`match_intrinsics`), but not a camera the session lacks. An
image size in the file must be the one in ``cameras.json``. A fisheye camera is read here; the
calibrate stage refuses it for now (its bundle adjustment does not fit the fisheye model yet:
issue 16).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wandcal.calib.camera import CAMERA_MODELS, Intrinsics
from wandcal.calib.observations import natural_key
from wandcal.formats.files import check_input_file, read_text

__all__ = ["FORMATS", "KnownIntrinsics", "read_intrinsics", "match_intrinsics", "intrinsics_format"]

FORMATS = ("intrinsics.json", "rig.json", "anipose", "opencv", "camera profile")


@dataclass(frozen=True, eq=False)
class KnownIntrinsics:
    """What a known-intrinsics file gave.

    Attributes
    ----------
    path : Path
    format : str
        One of :data:`FORMATS`.
    cameras : dict camera -> Intrinsics
        In the file's order.
    sizes : dict camera -> (width, height)
        The image sizes the file states (not every format does).
    """

    path: Path
    format: str
    cameras: dict
    sizes: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return list(self.cameras)


def intrinsics_format(path) -> str:
    """The format of a known-intrinsics file (:data:`FORMATS`), by its name and first characters."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return "anipose"
    if suffix in (".yml", ".yaml", ".xml"):
        return "opencv"
    head = read_text(path, "a known-intrinsics file").lstrip()[:64]
    if head.startswith("%YAML") or head.startswith("<?xml"):
        return "opencv"
    if head.startswith("{"):
        from wandcal.formats.json_io import RIG_FORMAT, read_json

        data = read_json(path)
        return "rig.json" if isinstance(data, dict) and data.get("format") == RIG_FORMAT else "intrinsics.json"
    return "camera profile"


def _intrinsics(path: Path, camera: str, K, dist, model="pinhole") -> Intrinsics:
    """Validated intrinsics of one camera (``model`` ``"pinhole"`` with 5 ``dist`` terms or
    ``"fisheye"`` with 4), or a ValueError naming the file and camera."""
    where = f"{path}: camera {camera!r}"
    if not isinstance(model, str) or model not in CAMERA_MODELS:
        raise ValueError(f'{where}: model must be "pinhole" (OpenCV\'s k1, k2, p1, p2, k3) or "fisheye" (OpenCV\'s '
                         f"fisheye k1, k2, k3, k4), got {model!r}")
    try:
        K = np.asarray(K, dtype=np.float64)
        dist = np.asarray(dist, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{where}: K and dist must be arrays of numbers") from None
    if K.shape != (3, 3):
        raise ValueError(f"{where}: K must be 3x3, got shape {K.shape}")
    if model == "pinhole" and dist.shape != (5,):
        raise ValueError(f"{where}: dist must be the 5 terms k1, k2, p1, p2, k3, got {dist.size}")
    if model == "fisheye" and dist.shape != (4,):
        raise ValueError(f"{where}: a fisheye camera's dist must be the 4 terms k1, k2, k3, k4, got {dist.size}")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist))):
        raise ValueError(f"{where}: K and dist must be finite numbers")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{where}: focal lengths must be positive, got fx {K[0, 0]:g}, fy {K[1, 1]:g}")
    try:
        return Intrinsics.from_K(K, dist, model)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _size(path: Path, camera: str, value) -> tuple[int, int]:
    try:
        w, h = (float(x) for x in np.asarray(value, dtype=np.float64).ravel())
    except (TypeError, ValueError):
        raise ValueError(f"{path}: camera {camera!r}: size must be [width, height] in pixels, got {value!r}") from None
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0 and w == int(w) and h == int(h)):
        raise ValueError(f"{path}: camera {camera!r}: size must be two positive whole numbers of pixels, got {value!r}")
    return int(w), int(h)


def _read_intrinsics_json(path: Path) -> KnownIntrinsics:
    from wandcal.formats.json_io import read_json

    data = read_json(path)
    if not isinstance(data, dict) or not data:
        raise ValueError(f'{path}: expected an object {{"<camera>": {{"model": "pinhole", "K": ..., "dist": ...}}}} '
                         "with one camera or more")
    cameras, sizes = {}, {}
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: camera {name!r}: expected an object with K and dist")
        for key in ("K", "dist"):
            if key not in entry:
                raise ValueError(f"{path}: camera {name!r}: missing key {key!r}")
        cameras[name] = _intrinsics(path, name, entry["K"], entry["dist"], entry.get("model", "pinhole"))
        if "width" in entry or "height" in entry:
            sizes[name] = _size(path, name, [entry.get("width"), entry.get("height")])
    return KnownIntrinsics(path, "intrinsics.json", cameras, sizes)


def _read_rig_json(path: Path) -> KnownIntrinsics:
    from wandcal.formats.json_io import read_json, rig_from_dict

    data = read_json(path)
    try:
        rig, _ = rig_from_dict(data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return KnownIntrinsics(path, "rig.json", {c.name: c.intrinsics for c in rig.cameras},
                           {c.name: (c.width, c.height) for c in rig.cameras})


def _read_anipose(path: Path) -> KnownIntrinsics:
    import tomllib

    text = read_text(path, "an anipose calibration.toml")
    try:
        data = tomllib.loads(text)
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ValueError(f"{path}: invalid TOML: {' '.join(str(e).split())}") from None
    tables = [(k, v) for k, v in data.items() if isinstance(v, dict) and k != "metadata"]
    if not tables:
        raise ValueError(f"{path}: no camera tables (expected [cam_0], [cam_1], ... with name, size, matrix, "
                         "distortions)")
    cameras, sizes = {}, {}
    for key, table in tables:
        name = str(table.get("name", key))
        for k in ("matrix", "distortions"):
            if k not in table:
                raise ValueError(f"{path}: [{key}] ({name!r}): missing key {k!r}")
        if name in cameras:
            raise ValueError(f"{path}: [{key}]: camera name {name!r} used twice")
        flag = table.get("fisheye", False)  # aniposelib's FisheyeCamera: true, with 4 distortions
        if not isinstance(flag, bool):
            raise ValueError(f"{path}: [{key}] ({name!r}): fisheye must be true or false, got {flag!r}")
        cameras[name] = _intrinsics(path, name, table["matrix"], table["distortions"], "fisheye" if flag else "pinhole")
        if "size" in table:
            sizes[name] = _size(path, name, table["size"])
    return KnownIntrinsics(path, "anipose", cameras, sizes)


OPENCV_PARSE_TIMEOUT_S = 60.0
"""How long OpenCV's parser may take over one file in its child process (s) before it is taken
for a hang: a camera file is parsed in milliseconds."""


def _read_opencv(path: Path) -> KnownIntrinsics:
    """An OpenCV FileStorage file, parsed by OpenCV in a child process where ``os.fork`` exists:
    OpenCV's YAML parser corrupts its heap (``free(): invalid next size``) on some malformed
    matrices (``rows`` given twice and ``cols`` not at all; found by ``wandcal bench fuzz``), which
    would end the whole run; a parser that dies is then this file's ValueError."""
    check_input_file(path, "an OpenCV FileStorage file")
    entries = _in_child(_opencv_entries, path) if hasattr(os, "fork") else _opencv_entries(path)
    cameras, sizes = {}, {}
    for name, model, K, dist, size in entries:
        cameras[name] = _intrinsics(path, name, K, dist, model)
        if size is not None:
            sizes[name] = _size(path, name, size)
    return KnownIntrinsics(path, "opencv", cameras, sizes)


def _in_child(fn, path: Path):
    """``fn(path)`` run in a forked child; its result or ValueError comes back through a pipe. A
    child that dies (a signal) or runs past :data:`OPENCV_PARSE_TIMEOUT_S` is a ValueError naming
    ``path``."""
    import pickle
    import select
    import signal

    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: nothing of the parent's (atexit, buffered output) may run here
        code = 0
        try:
            os.close(read_fd)
            try:
                reply = ("ok", fn(path))
            except ValueError as e:
                reply = ("error", str(e))
            data = pickle.dumps(reply)
            view = memoryview(data)
            while view:
                view = view[os.write(write_fd, view):]
        except BaseException:  # noqa: BLE001 - the parent reports a child without an answer
            code = 1
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks, deadline, timed_out, done = [], time.monotonic() + OPENCV_PARSE_TIMEOUT_S, False, False
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([read_fd], [], [], left)[0]:
                timed_out = True
                break
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
        done = not timed_out
    finally:  # a child that did not answer (a timeout, or an interrupt here: Ctrl-C) is not waited for
        os.close(read_fd)
        if not done:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    if timed_out:
        raise ValueError(f"{path}: OpenCV's parser did not finish within {OPENCV_PARSE_TIMEOUT_S:g} s")
    if not chunks:
        why = (f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status)
               else f"exit status {os.waitstatus_to_exitcode(status)}")
        raise ValueError(f"{path}: not an OpenCV FileStorage file that OpenCV can parse (its parser died: {why})")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "error":
        raise ValueError(value)
    return value


def _cv_error(e: Exception) -> str:
    """The gist of an OpenCV error (the bindings raise some as a SystemError caused by it)."""
    cause = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
    text = " ".join(str(cause).split())
    return text.rsplit("error: ", 1)[-1][:160]


def _opencv_entries(path: Path) -> list:
    """Per camera of an OpenCV FileStorage file ``(name, model, K, dist, size)`` as plain lists
    (None where absent), in the layout of ``wandcal export --format opencv``."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        raise ValueError(f"{path}: not an OpenCV FileStorage file ({_cv_error(e)})") from None
    try:
        if not fs.isOpened():
            raise ValueError(f"{path}: not an OpenCV FileStorage file")
        return _opencv_nodes(path, fs)
    except (cv2.error, SystemError) as e:  # a node of another type than the layout's (e.g. a string for K)
        raise ValueError(f"{path}: not the layout of wandcal export --format opencv ({_cv_error(e)})") from None
    except UnicodeDecodeError as e:  # a string node that is not UTF-8
        raise ValueError(f"{path}: not UTF-8 text ({e.reason})") from None
    finally:
        fs.release()


def _opencv_nodes(path: Path, fs) -> list:
    n = fs.getNode("n_cameras")
    if n.empty():
        raise ValueError(f"{path}: no n_cameras (expected the layout of wandcal export --format opencv: "
                         "camera_<i>_name, camera_<i>_size, camera_<i>_K, camera_<i>_dist)")
    count = n.real()
    if not (math.isfinite(count) and count >= 0 and count == int(count)):
        raise ValueError(f"{path}: n_cameras must be a whole number of cameras, got {count!r}")
    entries = []
    for i in range(int(count)):
        key = f"camera_{i}"
        nodes = {k: fs.getNode(f"{key}_{k}") for k in ("name", "size", "K", "dist", "model")}
        for k in ("K", "dist"):
            if nodes[k].empty():
                raise ValueError(f"{path}: missing {key}_{k}")
        name = nodes["name"].string() if not nodes["name"].empty() else key
        model = nodes["model"].string() if not nodes["model"].empty() else "pinhole"
        K, dist = (None if m is None else m.tolist() for m in (nodes["K"].mat(), nodes["dist"].mat()))
        size = None
        if not nodes["size"].empty():
            size = [nodes["size"].at(j).real() for j in range(nodes["size"].size())]
        entries.append((name, model, K, dist, size))
    return entries


def _read_profile(path: Path) -> KnownIntrinsics:
    from wandcal.formats.easywand import TOOL, profile_intrinsics, read_camera_profile

    profile = read_camera_profile(path)
    cameras = {f"cam{c.number}": profile_intrinsics(c, TOOL.default_pixel_origin) for c in profile.cameras}
    sizes = {f"cam{c.number}": (c.width, c.height) for c in profile.cameras}
    return KnownIntrinsics(path, "camera profile", cameras, sizes)


_READERS = {"intrinsics.json": _read_intrinsics_json, "rig.json": _read_rig_json, "anipose": _read_anipose,
            "opencv": _read_opencv, "camera profile": _read_profile}


def read_intrinsics(path) -> KnownIntrinsics:
    """Read a known-intrinsics file of any of :data:`FORMATS` (module docstring).

    Raises
    ------
    ValueError
        One line naming the file (and camera): missing, unreadable, no cameras, a camera whose
        ``K`` is not ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` with positive finite focals, a
        distortion other than 5 finite terms (4 for a fisheye camera), a model other than
        pinhole and fisheye.
    """
    path = check_input_file(path, "a known-intrinsics file")
    return _READERS[intrinsics_format(path)](path)


def match_intrinsics(known: KnownIntrinsics, specs) -> dict:
    """The known intrinsics of the session's cameras, ``{camera: Intrinsics}`` in ``specs`` order.

    Cameras of the session the file does not name are left out (calibrated without known
    intrinsics).

    Raises
    ------
    ValueError
        The file names a camera the session lacks, names none of its cameras, or gives an image
        size other than ``cameras.json``'s (naming the camera, the file and both sizes).
    """
    spec_of = {s.name: s for s in specs}
    extra = [n for n in known.cameras if n not in spec_of]
    if extra:
        raise ValueError(f"{known.path}: camera(s) {', '.join(sorted(extra, key=natural_key))} are not in the session "
                         f"(cameras.json has {', '.join(spec_of)}): known intrinsics are matched by camera name")
    for name, (w, h) in known.sizes.items():
        s = spec_of[name]
        if (w, h) != (s.width, s.height):
            raise ValueError(f"camera {name}: {known.path} gives the image size {w}x{h}, cameras.json "
                             f"{s.width}x{s.height}: intrinsics of another image size do not apply")
    if not known.cameras:
        raise ValueError(f"{known.path}: no cameras")
    return {s.name: known.cameras[s.name] for s in specs if s.name in known.cameras}

