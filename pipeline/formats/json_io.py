"""The work-folder files: ``cameras.json``, ``observations.csv`` and ``rig.json`` (DESIGN.md, Files).

Every reader validates what it reads and raises :class:`ValueError` with a one-line message that
names the file and the camera, key or line at fault. Every writer is atomic
(:mod:`wandcal.formats.atomic`): the target is replaced whole or left as it was.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wandcal.calib.camera import CAMERA_MODELS, Camera, CameraSpec, Intrinsics, Pose, Rig, Wand
from wandcal.calib.observations import natural_key
from wandcal.formats.atomic import atomic_open, write_json_atomic, write_text_atomic
from wandcal.formats.files import read_text
from wandcal.formats.observations_csv import (BOUNDS_MARGIN_PX, OBSERVATION_COLUMNS, read_observations_csv,
                                       write_observations_csv)

__all__ = ["RIG_FORMAT", "OBSERVATION_COLUMNS", "BOUNDS_MARGIN_PX", "atomic_open", "write_text_atomic",
           "write_json_atomic", "natural_key", "read_json", "read_cameras_json", "read_frame_offsets",
           "read_observations_csv",
           "write_observations_csv", "rig_to_dict", "rig_from_dict", "read_rig_json", "wand_to_dict", "wand_from_dict"]

RIG_FORMAT = "wandcal-rig/1"


# --------------------------------------------------------------------------------------------- helpers

def _json_type(value) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number")


def _unique_pairs(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def _reject_constant(name):
    raise ValueError(f"non-finite number {name} is not allowed")


def read_json(path):
    """Parse a JSON file strictly: no duplicate keys, no ``NaN``/``Infinity``.

    Raises
    ------
    ValueError
        One line naming the file: missing, a folder, not UTF-8, or invalid JSON (with its line
        and column).
    """
    path = Path(path)
    text = read_text(path, "a JSON file")
    try:
        return json.loads(text, object_pairs_hook=_unique_pairs, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    except ValueError as e:
        raise ValueError(f"{path}: invalid JSON: {e}") from None
    except RecursionError:  # arrays or objects nested some thousand deep
        raise ValueError(f"{path}: invalid JSON: nested too deeply") from None


# ---------------------------------------------------------------------------------------- cameras.json

def read_cameras_json(path) -> list[CameraSpec]:
    """Read ``cameras.json``: ``{"<camera>": {"width": W, "height": H, ...}, ...}``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of CameraSpec
        In natural order of the names (``cam2`` before ``cam10``). Extra keys are ignored.

    Raises
    ------
    ValueError
        If the file is missing or not valid JSON, is not an object of objects, has no cameras or a
        duplicate name, or a camera's ``width``/``height`` is missing or not a positive integer;
        the message names the file and the camera and key.
    """
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected an object {{"<camera>": {{"width": W, "height": H}}}}, '
                         f"got {_json_type(data)}")
    if not data:
        raise ValueError(f"{path}: no cameras")
    specs = []
    for name, entry in data.items():
        where = f"{path}: camera {name!r}"
        if not name.strip():
            raise ValueError(f"{path}: camera names must be non-empty, got {name!r}")
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected an object with width and height, got {_json_type(entry)}")
        for key in ("width", "height"):
            if key not in entry:
                raise ValueError(f"{where}: missing key {key!r}")
            value = entry[key]
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{where}: {key} must be a positive integer, got {value!r}")
        specs.append(CameraSpec(name, entry["width"], entry["height"]))
    return sorted(specs, key=lambda s: natural_key(s.name))


def read_frame_offsets(path) -> dict | None:
    """The known start offsets of ``cameras.json``: ``{camera: frames}`` when every camera gives
    ``"frame_offset"`` (an integer: the camera's frame ``f`` is the session's ``f + offset``),
    None when none does. ``wandcal import`` writes 0 for every camera: another tool's point
    files number their rows on one clock, and an offset search there would only guess.

    Raises
    ------
    ValueError
        Some cameras give one and others not, or one is not an integer (naming file and camera).
    """
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object of cameras, got {_json_type(data)}")
    given = {name: e["frame_offset"] for name, e in data.items() if isinstance(e, dict) and "frame_offset" in e}
    if not given:
        return None
    missing = [name for name in data if name not in given]
    if missing:
        raise ValueError(f"{path}: frame_offset is given for {', '.join(given)} but not for {', '.join(missing)}: "
                         "give it for every camera (or for none, to have the offsets estimated)")
    for name, value in given.items():
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}: camera {name!r}: frame_offset must be an integer number of frames, got "
                             f"{value!r}")
    return dict(given)


# -------------------------------------------------------------------------------------------- rig.json

def wand_to_dict(wand: Wand) -> dict | None:
    """``rig.json``'s ``wand`` (DESIGN.md): ``{"ab_mm", "bc_mm"}`` for a 3-marker wand,
    ``{"length_mm"}`` for a 2-marker wand, None for a single LED (the key is then absent)."""
    if wand.is_led:
        return None
    if wand.n_markers == 2:
        return {"length_mm": wand.ac_mm}
    return {"ab_mm": wand.ab_mm, "bc_mm": wand.bc_mm}


def wand_from_dict(wand_d) -> Wand:
    """The :class:`Wand` of ``rig.json``'s ``wand`` object (:func:`wand_to_dict`); ValueError
    naming ``wand`` and what is wrong."""
    if not isinstance(wand_d, dict):
        raise ValueError(f"wand must be an object with ab_mm and bc_mm (3-marker wand) or length_mm "
                         f"(2-marker wand), got {_json_type(wand_d)}")
    keys = set(wand_d) & {"ab_mm", "bc_mm", "length_mm"}
    if "length_mm" in keys and keys != {"length_mm"}:
        raise ValueError(f"wand must have ab_mm and bc_mm (3-marker wand) or length_mm (2-marker wand), not both, "
                         f"got keys {', '.join(sorted(keys))}")
    values = (wand_d["length_mm"],) if keys == {"length_mm"} else (_get(wand_d, "ab_mm", "wand"),
                                                                   _get(wand_d, "bc_mm", "wand"))
    try:
        return Wand.two_marker(*values) if len(values) == 1 else Wand(*values)
    except ValueError as e:
        raise ValueError(f"wand: {e}") from None


def rig_to_dict(rig: Rig, wand: Wand) -> dict:
    """The ``rig.json`` object (DESIGN.md) of a calibrated rig and the wand it was scaled with.

    ``R``, ``t`` map world to camera (``X_cam = R X_world + t``, mm); ``K``, ``dist`` follow OpenCV,
    ``model`` (written for every camera) says which lens model ``dist`` belongs to: ``"pinhole"``
    (k1, k2, p1, p2, k3) or ``"fisheye"`` (k1, k2, k3, k4).
    """
    _check_world_frame(rig.world_frame, rig.names)
    cameras = [{"name": c.name, "width": c.width, "height": c.height, "model": c.intrinsics.model,
                "K": c.intrinsics.K.tolist(), "dist": c.intrinsics.dist.tolist(), "R": c.pose.R.tolist(),
                "t": c.pose.t.tolist()}
               for c in rig.cameras]
    out = {"format": RIG_FORMAT, "units": "mm", "world": {"frame": rig.world_frame},
           "wand": wand_to_dict(wand), "cameras": cameras}
    if out["wand"] is None:  # a single LED: DESIGN.md's rig.json has no wand
        del out["wand"]
    return out


def _check_world_frame(frame, names) -> None:
    if frame == "origin":
        return
    if not isinstance(frame, str) or not frame.startswith("camera:"):
        raise ValueError(f'world.frame must be "origin" or "camera:<name>", got {frame!r}')
    if frame[len("camera:"):] not in names:
        raise ValueError(f"world.frame {frame!r} names no camera of the rig (cameras: {', '.join(names)})")


def _all_numbers(value) -> bool:
    if isinstance(value, list):
        return all(_all_numbers(x) for x in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _numbers(value, shape: tuple, where: str) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` if it is nested lists of JSON numbers, else ValueError."""
    want = "x".join(str(n) for n in shape) if len(shape) > 1 else f"length-{shape[0]}"
    got = _json_type(value)
    if isinstance(value, list) and _all_numbers(value):
        try:
            arr = np.array(value, dtype=np.float64)
        except ValueError:  # ragged
            arr, got = None, "a ragged array"
        if arr is not None and arr.shape == shape:
            return arr
        if arr is not None:
            got = f"shape {arr.shape}"
    elif isinstance(value, list):
        got = "an array with non-numbers"
    raise ValueError(f"{where} must be a {want} array of numbers, got {got}")


def _get(d: dict, key: str, where: str = ""):
    if key not in d:
        raise ValueError(f"{where + ': ' if where else ''}missing key {key!r}")
    return d[key]


def _camera_from_dict(entry, i: int) -> Camera:
    if not isinstance(entry, dict):
        raise ValueError(f"cameras[{i}] must be an object, got {_json_type(entry)}")
    name = _get(entry, "name", f"cameras[{i}]")
    if not isinstance(name, str) or not name:
        raise ValueError(f"cameras[{i}].name must be a non-empty string, got {name!r}")
    where = f"cameras[{i}] ({name!r})"
    values = {k: _get(entry, k, where) for k in ("width", "height", "K", "dist", "R", "t")}
    for key in ("width", "height"):
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{where}.{key} must be a positive integer, got {v!r}")
    model = entry.get("model", "pinhole")  # absent: pinhole (DESIGN.md), so every earlier file stays valid
    if not isinstance(model, str) or model not in CAMERA_MODELS:
        raise ValueError(f'{where}.model must be "pinhole" or "fisheye", got {model!r}')
    dist_where = f"{where}.dist" if model == "pinhole" else f"{where}.dist (fisheye k1, k2, k3, k4)"
    arrays = {k: _numbers(values[k], shape, dist_where if k == "dist" else f"{where}.{k}")
              for k, shape in (("K", (3, 3)), ("dist", (CAMERA_MODELS[model],)), ("R", (3, 3)), ("t", (3,)))}
    try:
        intrinsics = Intrinsics.from_K(arrays["K"], arrays["dist"], model)
    except ValueError as e:
        raise ValueError(f"{where}.K: {e}") from None
    try:
        pose = Pose(arrays["R"], arrays["t"])
    except ValueError as e:
        raise ValueError(f"{where}.R/t: {e}") from None
    return Camera(name, values["width"], values["height"], intrinsics, pose)


def rig_from_dict(d) -> tuple[Rig, Wand]:
    """Validate a ``rig.json`` object and build the rig and the wand.

    Returns
    -------
    rig : Rig
    wand : Wand
        :meth:`Wand.led` when the file has no ``wand`` (a rig calibrated with a single LED).

    Raises
    ------
    ValueError
        Naming the key at fault (e.g. ``cameras[2] ('cam3').R``): wrong ``format`` or ``units``,
        missing keys, an unknown ``model``, arrays of the wrong shape (``dist`` 5 numbers for
        ``"pinhole"``, the default, 4 for ``"fisheye"``) or with non-numbers, ``K`` not
        upper-triangular pinhole, ``R`` not a rotation, duplicate camera names, ``world.frame``
        naming no camera.
    """
    if not isinstance(d, dict):
        raise ValueError(f"expected a rig object, got {_json_type(d)}")
    fmt = _get(d, "format")
    if fmt != RIG_FORMAT:
        raise ValueError(f"format must be {RIG_FORMAT!r}, got {fmt!r}")
    units = _get(d, "units")
    if units != "mm":
        raise ValueError(f"units must be 'mm', got {units!r}")
    wand = wand_from_dict(d["wand"]) if "wand" in d else Wand.led()  # no wand: a single LED's rig (DESIGN.md)
    entries = _get(d, "cameras")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"cameras must be a non-empty array, got {_json_type(entries)}")
    cameras = [_camera_from_dict(entry, i) for i, entry in enumerate(entries)]
    names = [c.name for c in cameras]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"duplicate camera name(s) {', '.join(dup)}")
    world = _get(d, "world")
    if not isinstance(world, dict):
        raise ValueError(f"world must be an object with a frame, got {_json_type(world)}")
    frame = _get(world, "frame", "world")
    _check_world_frame(frame, names)
    return Rig(tuple(cameras), frame), wand


def read_rig_json(path) -> tuple[Rig, Wand]:
    """Read and validate ``rig.json`` (see :func:`rig_from_dict`).

    Raises
    ------
    ValueError
        If the file is missing, not valid JSON, or fails :func:`rig_from_dict`; the message names
        the file and the key.
    """
    path = Path(path)
    data = read_json(path)
    try:
        return rig_from_dict(data)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
