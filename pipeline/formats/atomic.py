"""Atomic file writes: a temporary file in the target's folder, fsync, then :func:`os.replace`.

If anything fails the temporary file is removed and the target keeps its previous content (or
stays absent), so a reader never sees a half-written file. A writer that is killed cannot remove
its temporary file; the file's name says which process wrote it, so that
:func:`remove_stale_temporaries` can delete it once that process is gone.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "atomic_open", "write_bytes_atomic", "write_text_atomic", "write_json_atomic",
           "write_json_files_atomic", "remove_stale_temporaries", "STALE_UNOWNED_AGE_S", "WriteError"]

STALE_UNOWNED_AGE_S = 3600.0
"""A temporary file whose name gives no writer (made by an earlier version) is stale once it has
not been modified for this long (s)."""

_RANDOM = r"[a-z0-9_]{8}"  # tempfile.mkstemp's random part
_OWNED = re.compile(rf"^\.(?P<name>.+)\.(?P<pid>[0-9]+)@(?P<host>[A-Za-z0-9-]+)\.{_RANDOM}\.tmp$")
_UNOWNED = re.compile(rf"^\.(?P<name>.+)\.{_RANDOM}\.tmp$")


def _host_tag() -> str:
    """This machine's name reduced to letters, digits and dashes (a file-name part)."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:40] or "host"


def _temp_prefix(path: Path) -> str:
    """``.<name>.<pid>@<host>.``: the temporary file names the process writing it and the
    machine that process runs on, since a process id says nothing about another machine's
    processes (a work folder on a shared disk)."""
    return f".{path.name}.{os.getpid()}@{_host_tag()}."


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine exists (True where that cannot be told)."""
    if os.name == "nt":  # os.kill would terminate the process there
        return True
    if pid <= 0:
        return True  # os.kill(0, ...) asks about the process group, not a writer: leave such a name alone
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OverflowError:
        return False  # beyond any process id
    except OSError:  # PermissionError: it exists, owned by another user
        return True
    return True


def remove_stale_temporaries(folder, *, max_unowned_age_s: float = STALE_UNOWNED_AGE_S) -> list[Path]:
    """Delete the temporary files of :func:`atomic_path` in ``folder`` whose writer is gone.

    A file named ``.<name>.<pid>@<host>.<random>.tmp`` goes when ``host`` is this machine and
    process ``pid`` no longer exists; one of another machine stays. A file of an earlier version,
    ``.<name>.<random>.tmp``, goes when it has not been modified for ``max_unowned_age_s``.
    Only ``folder`` itself is looked at, not its sub-folders.

    Parameters
    ----------
    folder : str or Path
        A folder that atomic writes go to; a missing one holds nothing.
    max_unowned_age_s : float
        Age (s, by modification time) after which a file that names no writer is stale.

    Returns
    -------
    list of Path
        The files deleted, in name order.
    """
    folder = Path(folder)
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:  # missing, not a folder, not readable: nothing to clean
        return []
    host, now, removed = _host_tag(), time.time(), []
    for entry in entries:
        if not entry.name.endswith(".tmp") or not entry.is_file(follow_symlinks=False):
            continue
        if (m := _OWNED.match(entry.name)) is not None:
            stale = m["host"] == host and not _process_alive(int(m["pid"]))
        elif _UNOWNED.match(entry.name) is not None:
            try:
                stale = now - entry.stat(follow_symlinks=False).st_mtime > max_unowned_age_s
            except OSError:
                continue
        else:
            continue
        if stale:
            with contextlib.suppress(OSError):  # gone already, or not ours to delete: a cleanup never fails a run
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


class WriteError(OSError):
    """A file that could not be written: ``"<path>: cannot write (<why>)"``, naming the target
    (not the temporary file, which is gone), with the ``errno`` of the failure (ENOSPC, EACCES,
    ENOENT for a folder removed meanwhile, ...)."""

    def __str__(self) -> str:
        why = self.strerror or "an error"
        if self.errno == errno.ENOENT:
            why += ": its folder is gone"
        return f"{self.filename}: cannot write ({why})"


def _write_error(path: Path, e: OSError, tmp=None) -> OSError:
    """``e`` as a :class:`WriteError` naming ``path`` when it came from writing ``path``'s
    temporary file ``tmp``: it names no file (a write, flush or fsync: ENOSPC, EIO) or ``tmp``
    (creating or renaming it); ``e`` itself otherwise (an error of the ``with`` block about
    another file, e.g. a frame it was reading). ``tmp`` None: ``e`` came from creating it."""
    if isinstance(e, WriteError) or e.errno is None:
        return e
    if tmp is not None and e.filename is not None and str(e.filename) != str(tmp):
        return e
    return WriteError(e.errno, e.strerror or str(e), str(path))


@contextlib.contextmanager
def atomic_path(path, *, sync: bool = True):
    """A temporary path whose file replaces ``path`` only if the ``with`` block succeeds.

    For writers that want a file name rather than a file object (e.g. a recording's ``save``).

    Parameters
    ----------
    path : str or Path
        Target file; its folder must exist.
    sync : bool
        False: no fsync (a few ms a file), for files whose reader checks them and makes them
        again when damaged (the detection's pieces, :mod:`wandcal.stages.detect_pieces`): after
        a power failure such a file may be empty or short, though never a mix of two versions.

    Yields
    ------
    Path
        An empty file in the target's folder, named ``.<name>.<pid>@<host>.<random>.tmp``
        (:func:`remove_stale_temporaries`), to write to.

    Notes
    -----
    On success the temporary file is fsync'ed and renamed over ``path`` (atomic on POSIX and
    Windows), then the folder is fsync'ed where the platform allows. On any exception the
    temporary file is removed, ``path`` keeps its previous content (or stays absent) and the
    exception propagates. The new file keeps the previous file's permissions, else ``0o644``.
    A failure to write (creating, writing, fsync'ing or renaming the temporary file: a full disk,
    a folder one may not write to or one removed meanwhile) is raised as :class:`WriteError`,
    whose one-line message names ``path``.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_prefix(path), suffix=".tmp")
    except OSError as e:  # a full disk, a folder one may not write to, or one removed meanwhile
        raise _write_error(path, e) from None
    os.close(fd)
    try:
        yield Path(tmp)
        if sync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        mode = (path.stat().st_mode & 0o7777) if path.exists() else 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and (err := _write_error(path, e, tmp)) is not e:
            raise err from None
        raise
    if sync:
        _fsync_folder(path.parent)


@contextlib.contextmanager
def atomic_open(path, *, encoding: str = "utf-8", newline: str | None = None):
    """Open a text file whose content replaces ``path`` only if the ``with`` block succeeds
    (:func:`atomic_path`).

    Parameters
    ----------
    path : str or Path
        Target file; its folder must exist.
    encoding, newline
        As for :func:`open`.

    Yields
    ------
    file
        A writable text file in the target's folder.
    """
    with atomic_path(path) as tmp, open(tmp, "w", encoding=encoding, newline=newline) as f:
        yield f
        f.flush()


def write_bytes_atomic(path, data: bytes, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`, and its ``sync``)."""
    with atomic_path(path, sync=sync) as tmp:
        tmp.write_bytes(data)


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path, text: str, *, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, encoding=encoding) as f:
        f.write(text)


def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"object of type {type(value).__name__} is not JSON serialisable")


def write_json_files_atomic(objects: dict, *, indent: int = 2) -> None:
    """Write JSON files that belong together (``rig.json`` and ``report.json``) so that a failure
    to write one (a full disk, a folder one may not write to) leaves every one as it was.

    Every file is serialised into its temporary file (:func:`write_json_atomic`'s rules) before
    any is renamed over its target; the renames come last, one after the other, and the previous
    targets are hard-linked aside first, so that a failing rename puts back those already
    replaced (where the file system has no hard links, only a failing rename can leave some
    replaced). The backups are named as temporary files (:func:`remove_stale_temporaries`).

    Parameters
    ----------
    objects : dict path -> object
        The files to write and what to write in each.
    """
    backups = {}  # the previous targets, hard-linked aside: a failing rename puts back those already replaced
    try:
        with contextlib.ExitStack() as stack:
            for path, obj in objects.items():
                f = stack.enter_context(atomic_open(path))
                json.dump(obj, f, indent=indent, allow_nan=False, default=_json_default)
                f.write("\n")
            for path in map(Path, objects):  # everything serialised: keep the old files before any rename
                if path.exists():
                    backup = Path(tempfile.mktemp(dir=path.parent, prefix=_temp_prefix(path), suffix=".tmp"))
                    try:
                        os.link(path, backup)
                    except OSError:  # no hard links here (or no room for one): no rollback for this file
                        continue
                    backups[path] = backup
    except BaseException:
        for path, backup in backups.items():
            with contextlib.suppress(OSError):
                if not os.path.samefile(path, backup):  # replaced already: the previous file back
                    os.replace(backup, path)
        raise
    finally:
        for backup in backups.values():
            with contextlib.suppress(OSError):
                os.unlink(backup)


def write_json_atomic(path, obj, *, indent: int = 2) -> None:
    """Serialise ``obj`` as strict JSON into ``path`` atomically (see :func:`atomic_open`).

    NumPy scalars and arrays are converted to numbers and lists; NaN and infinities are refused
    (``allow_nan=False``), so the file is always valid JSON.

    Raises
    ------
    TypeError, ValueError
        If ``obj`` cannot be serialised; ``path`` is then left as it was.
    """
    with atomic_open(path) as f:
        json.dump(obj, f, indent=indent, allow_nan=False, default=_json_default)
        f.write("\n")
