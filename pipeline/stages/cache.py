"""Stage results cached in the work folder, keyed by what made them.

``wandcal calibrate`` keeps each expensive stage's result in ``OUT/work`` (beside the detect
stage's files) with a fingerprint of its inputs, its settings and the code that computed it. A
re-run after a crash, a kill or a changed option loads every stage whose fingerprint still
matches and recomputes only from the first one that changed; ``--overwrite`` recomputes
everything. Files are written atomically (:mod:`wandcal.formats.atomic`): an interrupted run
leaves either the previous file or the new one.

A cache file, ``<stage>.stage.npz``, is a NumPy archive read with ``allow_pickle=False``. Its
member ``entry`` holds UTF-8 JSON, ``{"format", "stage", "fingerprint", "value"}``; the members
``a0``, ``a1``, ... hold the arrays the value refers to (:func:`encode_value`). Reading one runs
no code from the file: the value is rebuilt from plain data, and a dataclass only when its
qualified name is in :data:`VALUE_TYPES`, through its constructor so that its checks run. A file
that cannot be read (truncated by a full disk, a type not in the list, made by another version)
is ignored and recomputed, never an error. The ``<stage>.stage.pkl`` pickles of earlier versions
are never read; saving a stage deletes its one.

The fingerprint (:func:`fingerprint`) holds the installed version and a hash of the state of the
package's sources (:func:`code_fingerprint`: each file's status, and its bytes where it changed
lately), because an editable install keeps its version while its code changes: a result is
reused only by the code that made it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import importlib.machinery
import importlib.util
import io
import json
import logging
import math
import os
import struct
import time
from pathlib import Path

import numpy as np

from wandcal.formats.atomic import remove_stale_temporaries, write_bytes_atomic

__all__ = ["CACHE_FORMAT", "VALUE_TYPES", "SOURCE_PACKAGES", "StageCache", "fingerprint", "code_fingerprint",
           "hash_sources", "source_roots", "encode_value", "decode_value"]

log = logging.getLogger(__name__)

CACHE_FORMAT = "wandcal-stage/2"

VALUE_TYPES = frozenset({
    "wandcal.calib.camera.Intrinsics", "wandcal.calib.camera.Pose", "wandcal.calib.camera.Camera",
    "wandcal.calib.camera.Rig", "wandcal.calib.paper.PaperCalibration", "wandcal.calib.paper.PairCalibration",
    "wandcal.calib.paper.ViewGraphSummary", "wandcal.calib.bundle.BundleResult",
})
"""Qualified names of the dataclasses a cached value may hold; any other type is refused when
saving (``TypeError``) and makes a file unreadable when loading."""

SOURCE_PACKAGES = ("wandcal", "wandcal.calib", "wandcal.detectors")
"""The packages whose sources :func:`code_fingerprint` hashes: every one a stage's result comes
from (``wandcal.renders`` only makes synthetic inputs, which are fingerprinted as data)."""

SOURCE_SUFFIXES = (".py", ".c", *importlib.machinery.EXTENSION_SUFFIXES)
"""Files hashed by :func:`hash_sources`: Python and C sources and the compiled extensions."""

ARRAY_KINDS = "biufcUS"
"""NumPy dtype kinds a cached array may have (no objects, no structured records)."""

_ENTRY = "entry"


# ------------------------------------------------------------------------------------ fingerprints

def _version() -> str:
    """The installed wandcal version: ``wandcal.__version__``, which the package read from its
    metadata when it was imported (``"0+unknown"`` for sources without an install)."""
    from wandcal import __version__

    return __version__


def source_roots() -> list[Path]:
    """The folders of :data:`SOURCE_PACKAGES` as imported (editable or installed), found without
    importing a package that is not imported yet (``wandcal.detectors`` for a calibration)."""
    roots = []
    for name in SOURCE_PACKAGES:
        spec = importlib.util.find_spec(name)
        paths = None if spec is None else spec.submodule_search_locations
        roots.extend(Path(p) for p in (importlib.import_module(name).__path__ if paths is None else paths))
    return roots


RACY_SECONDS = 3.0
"""A source file whose modification or status-change time lies within this many seconds of the
hash (or after it) counts by its bytes as well as its status (:func:`hash_sources`): file system
clocks tick coarsely (ext4 a few milliseconds, FAT 2 s), so two writes of the same size within one
tick can leave the same status, and a file that changed this recently might change again unseen.
The same unchanged file therefore hashes one way until this long after its last change and
another way after: a stage cached by a run that close to an edit, a checkout or an install is
computed again by the next run (once)."""


STATUS_SEES_WRITES = os.name == "posix"
"""Whether every write to a file moves its status-change time (``st_ctime``: POSIX). Windows's
``st_ctime`` is the creation time and a file's modification time can be set back, so there every
file counts by its bytes (:func:`hash_sources`)."""


def hash_sources(roots, now_ns: int | None = None) -> str:
    """SHA-256 (hex) of the state of every file under ``roots`` whose name ends in
    :data:`SOURCE_SUFFIXES`.

    Each file counts by its root's position in ``roots``, its path below the root, and its status
    (``os.stat``: size, inode, modification and status-change times in ns), as git's index tells an
    unchanged file from its status; a file that changed within :data:`RACY_SECONDS` of ``now_ns``
    (default: the clock now) by its bytes too. On a local POSIX file system any write to a file
    sets its status-change time, which no program can set back, so every change of a file's bytes
    changes the hash; so may a change of its status alone (``touch``, a reinstall of the same
    code): the stage caches are then recomputed, never reused wrongly. File systems that do not
    keep that promise can hide a change that keeps a file's size: those that report a change time
    equal to the modification time (sshfs) or none (vfat, exFAT), and an NFS client's cached
    attributes (up to its ``acregmax``, about a minute, after an edit on another host); after
    editing wandcal's sources on such a file system, ``--overwrite`` recomputes every stage.
    Without :data:`STATUS_SEES_WRITES` every file counts by its bytes. The status costs one
    ``stat`` a file where the bytes cost reading and hashing all of them (README: the
    calibration's timings). ``__pycache__`` and hidden folders are skipped, symbolic links to
    folders are not followed, and a file reached twice (a sub-package inside its parent's folder
    given as a second root; the same device and inode, and the same real path) counts once. A
    folder's files come in name order, then its sub-folders, each in name order (the order of a
    sorted ``os.walk``).
    """
    racy_after = (time.time_ns() if now_ns is None else int(now_ns)) - int(RACY_SECONDS * 1e9)
    h = hashlib.sha256()
    seen, seen_real = {}, set()  # (device, inode) -> the first path with them; real paths compared
    for k, root in enumerate(Path(r) for r in roots):
        folders = [(os.fspath(root), "")]  # (folder, its path below the root), the next one last
        while folders:
            folder, below = folders.pop()
            try:
                entries = sorted(os.scandir(folder), key=lambda e: e.name)
            except OSError:  # vanished, or not a folder
                continue
            subfolders = []
            for entry in entries:
                name = entry.name
                try:
                    is_dir = entry.is_dir()
                except OSError:
                    is_dir = False
                if is_dir:
                    if name != "__pycache__" and not name.startswith(".") and not entry.is_symlink():
                        subfolders.append((entry.path, f"{below}{name}/"))
                    continue
                if not name.endswith(SOURCE_SUFFIXES):
                    continue
                try:
                    st = entry.stat()  # a symbolic link's target's
                except OSError:  # vanished while listed: the name counts alone
                    h.update(f"{k}:{below}{name}:gone\0".encode())
                    continue
                if _reached_before(entry.path, (st.st_dev, st.st_ino) if st.st_ino else None, seen, seen_real):
                    continue
                h.update(f"{k}:{below}{name}:{st.st_size}:{st.st_ino}:{st.st_mtime_ns}:{st.st_ctime_ns}".encode())
                if not STATUS_SEES_WRITES or max(st.st_mtime_ns, st.st_ctime_ns) > racy_after:
                    data = _read_bytes(entry.path)
                    h.update(f":bytes {len(data)}\0".encode())
                    h.update(data)
                else:
                    h.update(b"\0")
            folders.extend(reversed(subfolders))
    return h.hexdigest()


def _reached_before(path: str, ident, seen: dict, seen_real: set) -> bool:
    """Whether the file at ``path`` was hashed already (recording it if not): its ``(device,
    inode)`` ``ident`` not seen, it is new; seen (or None: Windows's listing has no inodes), its
    real path decides, so that a file system that gives two files one inode number (some FUSE and
    9p mounts) cannot hide the second."""
    if ident is not None and ident not in seen:
        seen[ident] = path
        return False
    real = os.path.realpath(path)
    if real in seen_real or (ident is not None and os.path.realpath(seen[ident]) == real):
        return True
    seen_real.add(real)
    return False


def _read_bytes(path: str) -> bytes:
    """The bytes of file ``path`` (through ``os.read``, without a file object); empty when it
    cannot be read (vanished since its status was read)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return b""
    try:
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)
    except OSError:
        return b""
    finally:
        os.close(fd)


@functools.cache
def code_fingerprint() -> str:
    """:func:`hash_sources` of :func:`source_roots`, computed once per process (its first caller:
    the first stage fingerprint)."""
    return hash_sources(source_roots())


def _canonical(part):
    """A JSON-ready, order-stable form of one fingerprint part."""
    if dataclasses.is_dataclass(part) and not isinstance(part, type):
        return {"__dataclass__": type(part).__name__, **{k: _canonical(v) for k, v in dataclasses.asdict(part).items()}}
    if isinstance(part, dict):
        return {str(k): _canonical(v) for k, v in sorted(part.items(), key=lambda kv: str(kv[0]))}
    if isinstance(part, (list, tuple)):
        return [_canonical(v) for v in part]
    if isinstance(part, np.ndarray):
        arr = np.ascontiguousarray(part)
        return {"dtype": str(arr.dtype), "shape": list(arr.shape), "sha256": hashlib.sha256(arr.tobytes()).hexdigest()}
    if isinstance(part, (np.integer, np.floating)):
        return part.item()
    if isinstance(part, float):
        return repr(part)  # NaN and inf too, exactly
    if part is None or isinstance(part, (str, int, bool)):
        return part
    if isinstance(part, Path):
        return str(part)
    raise TypeError(f"cannot fingerprint a {type(part).__name__}")


def fingerprint(*parts) -> str:
    """SHA-256 (hex) of ``parts`` (arrays by content, dataclasses by field, floats exactly), the
    installed wandcal version and :func:`code_fingerprint`: a result is reused only by the code
    that made it."""
    text = json.dumps([_version(), code_fingerprint(), *[_canonical(p) for p in parts]], sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------------------ value codec

def _qualified_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _check_array(arr: np.ndarray, what: str) -> None:
    if arr.dtype.kind not in ARRAY_KINDS or arr.dtype.fields is not None:
        raise TypeError(f"{what}: cannot cache an array of dtype {arr.dtype} (kinds {ARRAY_KINDS} only)")


def encode_value(value) -> tuple[object, dict[str, np.ndarray]]:
    """``(structure, arrays)``: ``value`` as strict JSON data and the arrays it refers to.

    ``None``, bools, ints, strings and finite floats are themselves; a list is a JSON array.
    Everything else is an object whose key ``"$"`` names what it is:

    - ``{"$": "tuple", "items": [...]}``; ``{"$": "dict", "items": {...}}`` (string keys, in
      their order);
    - ``{"$": "float", "bits": "<16 hex digits>"}``: NaN or an infinity, bit for bit;
    - ``{"$": "ndarray", "key", "dtype", "shape", "writeable"}``: the array ``arrays[key]``;
      ``{"$": "scalar", "key", "dtype"}``: a NumPy scalar, kept as a 0-d array;
    - ``{"$": "dataclass", "type", "fields": {...}}``: one of :data:`VALUE_TYPES`, every field.

    Raises
    ------
    TypeError
        ``value`` holds anything else (a set, an object array, a dict with a key that is not a
        string, a dataclass not in :data:`VALUE_TYPES`, a subclass of a built-in type); the
        message names it and where it is.
    """
    arrays: dict[str, np.ndarray] = {}

    def array_ref(arr: np.ndarray) -> str:
        key = f"a{len(arrays)}"
        arrays[key] = arr
        return key

    def enc(v, where: str):
        t = type(v)
        if v is None or t in (bool, int, str):
            return v
        if t is float:
            return v if math.isfinite(v) else {"$": "float", "bits": struct.pack(">d", v).hex()}
        if t is list:
            return [enc(x, f"{where}[{i}]") for i, x in enumerate(v)]
        if t is tuple:
            return {"$": "tuple", "items": [enc(x, f"{where}[{i}]") for i, x in enumerate(v)]}
        if t is dict:
            bad = [k for k in v if type(k) is not str]
            if bad:
                raise TypeError(f"{where}: cannot cache a dict key {bad[0]!r} ({type(bad[0]).__name__}; strings only)")
            return {"$": "dict", "items": {k: enc(x, f"{where}[{k!r}]") for k, x in v.items()}}
        if t is np.ndarray:
            _check_array(v, where)
            return {"$": "ndarray", "key": array_ref(v), "dtype": v.dtype.str, "shape": list(v.shape),
                    "writeable": bool(v.flags.writeable)}
        if isinstance(v, np.generic) and t is v.dtype.type:
            arr = np.asarray(v)
            _check_array(arr, where)
            return {"$": "scalar", "key": array_ref(arr), "dtype": arr.dtype.str}
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            name = _qualified_name(t)
            if name not in VALUE_TYPES:
                raise TypeError(f"{where}: cannot cache a {name} (not in wandcal.stages.cache.VALUE_TYPES)")
            return {"$": "dataclass", "type": name,
                    "fields": {f.name: enc(getattr(v, f.name), f"{where}.{f.name}") for f in dataclasses.fields(v)}}
        raise TypeError(f"{where}: cannot cache a {_qualified_name(t)}")

    return enc(value, "value"), arrays


def _value_type(name) -> type:
    """The dataclass of :data:`VALUE_TYPES` named ``name``; ValueError for any other name."""
    if not isinstance(name, str) or name not in VALUE_TYPES:
        raise ValueError(f"type {name!r} is not one a stage value may hold")
    module, _, attr = name.rpartition(".")
    cls = getattr(importlib.import_module(module), attr, None)
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls) and _qualified_name(cls) == name):
        raise ValueError(f"type {name!r} is not a dataclass of this version")
    return cls


def decode_value(structure, arrays) -> object:
    """The value :func:`encode_value` encoded as ``structure`` with ``arrays`` (a mapping).

    Raises
    ------
    ValueError
        ``structure`` is not what :func:`encode_value` writes: an unknown tag, a type not in
        :data:`VALUE_TYPES`, fields other than the dataclass's, an array missing or not of the
        recorded dtype and shape, a dataclass whose constructor refuses the fields.
    """

    def array(node: dict, scalar: bool) -> np.ndarray:
        key = node.get("key")
        if not isinstance(key, str) or key == _ENTRY or key not in arrays:
            raise ValueError(f"array {key!r} is not in the file")
        arr = arrays[key]
        if not isinstance(arr, np.ndarray) or arr.dtype.kind not in ARRAY_KINDS or arr.dtype.fields is not None \
                or arr.dtype.str != node.get("dtype") or (scalar and arr.ndim != 0) \
                or (not scalar and list(arr.shape) != node.get("shape")):
            raise ValueError(f"array {key!r} is not the {node.get('dtype')} {node.get('shape')} recorded")
        return arr

    def dec(node):
        if node is None or type(node) in (bool, int, float, str):
            return node
        if type(node) is list:
            return [dec(x) for x in node]
        if type(node) is not dict:
            raise ValueError(f"unexpected {type(node).__name__} in a stage value")
        tag = node.get("$")
        items = node.get("items")
        if tag == "tuple" and type(items) is list:
            return tuple(dec(x) for x in items)
        if tag == "dict" and type(items) is dict:
            return {k: dec(x) for k, x in items.items()}
        if tag == "float":
            bits = node.get("bits")
            if not (isinstance(bits, str) and len(bits) == 16):
                raise ValueError(f"float bits {bits!r}")
            x = struct.unpack(">d", bytes.fromhex(bits))[0]
            if math.isfinite(x):
                raise ValueError(f"float bits {bits!r} encode a finite number")
            return x
        if tag == "ndarray":
            arr = array(node, scalar=False)
            arr.setflags(write=node.get("writeable") is True)
            return arr
        if tag == "scalar":
            return array(node, scalar=True)[()]
        if tag == "dataclass":
            cls = _value_type(node.get("type"))
            fields = node.get("fields")
            names = [f.name for f in dataclasses.fields(cls)]
            if type(fields) is not dict or sorted(fields) != sorted(names) \
                    or not all(f.init for f in dataclasses.fields(cls)):
                raise ValueError(f"{node.get('type')}: fields {sorted(fields) if type(fields) is dict else fields!r} "
                                 f"are not {sorted(names)}")
            try:
                return cls(**{k: dec(fields[k]) for k in names})
            except (TypeError, ValueError) as e:
                raise ValueError(f"{node.get('type')}: {e}") from None
        raise ValueError(f"unknown tag {tag!r} in a stage value")

    return dec(structure)


def _reject_constant(name: str):
    raise ValueError(f"non-standard JSON constant {name}")


def _read_entry(path: Path) -> dict:
    """The entry of a cache file with its value decoded; ValueError (or OSError) if unreadable."""
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError("not an .npz archive")
    with z:
        arrays = {k: z[k] for k in z.files}
    raw = arrays.pop(_ENTRY, None)
    if not (isinstance(raw, np.ndarray) and raw.dtype == np.uint8 and raw.ndim == 1):
        raise ValueError(f"no {_ENTRY!r} member")
    entry = json.loads(raw.tobytes().decode("utf-8"), parse_constant=_reject_constant)
    if not (type(entry) is dict and set(entry) == {"format", "stage", "fingerprint", "value"}):
        raise ValueError("not a stage entry")
    if entry["format"] != CACHE_FORMAT:
        return entry  # another version's file: not decoded, its fingerprint cannot match
    return {**entry, "value": decode_value(entry["value"], arrays)}


# ------------------------------------------------------------------------------------ the cache

class StageCache:
    """The cached stage results of one work folder.

    Constructing one deletes the temporary files that killed writers left in the folder
    (:func:`wandcal.formats.atomic.remove_stale_temporaries`).

    Parameters
    ----------
    folder : str or Path
        The work folder (created on the first :meth:`save`).
    enabled : bool
        False: :meth:`load` finds nothing (``--overwrite``); :meth:`save` still writes, so the
        next run can resume.
    """

    def __init__(self, folder, enabled: bool = True):
        self.folder, self.enabled = Path(folder), bool(enabled)
        self.status: dict[str, str] = {}
        remove_stale_temporaries(self.folder)

    def path(self, stage: str) -> Path:
        return self.folder / f"{stage}.stage.npz"

    def load(self, stage: str, key: str):
        """The value saved for ``stage`` with fingerprint ``key``, or None (recorded in :attr:`status`)."""
        path = self.path(stage)
        if not self.enabled or not path.is_file():
            return None
        try:
            entry = _read_entry(path)
        except Exception as e:  # a damaged or foreign file: recompute, never fail
            log.warning("%s: unreadable stage cache (%s: %s): recomputing %s", path, type(e).__name__, e, stage)
            return None
        if not (entry["format"] == CACHE_FORMAT and entry["stage"] == stage and entry["fingerprint"] == key):
            log.info("%s: made from other inputs, settings or code: recomputing %s", path, stage)
            return None
        self.status[stage] = "reused"
        log.info("%s: reused (same inputs, settings and code)", stage)
        return entry["value"]

    def save(self, stage: str, key: str, value) -> None:
        """Write ``value`` for ``stage`` atomically (the folder is created if needed), without
        fsync (:func:`wandcal.formats.atomic.atomic_path`'s ``sync``): :meth:`load` checks the
        file (the archive's checksums, the entry's fields) and a file a power failure left empty
        or short is recomputed, never read.

        A value that :func:`encode_value` cannot hold is not cached (a warning says why; the
        stage is then recomputed by the next run), any earlier file of the stage is removed.
        """
        self.status[stage] = "computed"
        path = self.path(stage)
        try:
            structure, arrays = encode_value(value)
        except TypeError as e:
            log.warning("%s: not cached (%s): the next run recomputes it", stage, e)
            path.unlink(missing_ok=True)
            return
        entry = {"format": CACHE_FORMAT, "stage": stage, "fingerprint": key, "value": structure}
        text = json.dumps(entry, allow_nan=False, ensure_ascii=False, separators=(",", ":"))
        buf = io.BytesIO()
        np.savez(buf, **{_ENTRY: np.frombuffer(text.encode("utf-8"), np.uint8)}, **arrays)
        self.folder.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, buf.getvalue(), sync=False)  # checked when read
        self.folder.joinpath(f"{stage}.stage.pkl").unlink(missing_ok=True)  # an earlier version's pickle

    def get_or_compute(self, stage: str, key: str, compute):
        """:meth:`load`, else ``compute()`` then :meth:`save`."""
        value = self.load(stage, key)
        if value is None:
            value = compute()
            self.save(stage, key, value)
        return value
