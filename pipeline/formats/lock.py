"""One writer per folder: an exclusive lock on an output folder while a run writes it.

``with folder_lock(out, "calibrate"):`` holds ``OUT/.wandcal.lock`` for the block. A second run
on the same folder at the same time is refused at once (:class:`FolderBusyError`, a ValueError:
exit 2 through the command line) with a message naming the first run: its process id, host and
since when. The lock file is removed when the block ends, whether it returns, raises or is
interrupted (Ctrl-C).

Design (why it holds up):

* The file is created with ``O_CREAT | O_EXCL`` and holds, as JSON, the writer's pid, host and
  start time (what the refusal says), and the writer keeps an exclusive ``fcntl.flock`` on it
  for as long as it runs. The kernel drops a flock when its process dies, however it dies
  (``kill -9`` included), so a lock file left by a crashed run is recognised as stale by its
  free flock, without trusting process ids (which are reused). A left-over file is never
  deleted by the next run, only taken over in place (rewritten while flocked): deleting a file
  another process may be about to lock is what makes lock files racy.
* The writer removes the file at the end *while still holding* its flock; a run that was
  waiting on that file then finds, after locking it, that the path no longer names the file it
  holds (another inode, or none) and starts over. So exactly one run holds the lock at a time.
* A lock of another host (a work folder on a shared disk) is taken over only once it is older
  than :data:`STALE_OTHER_HOST_S`: whether a network file system passes flocks between machines
  cannot be told from here. Where ``fcntl`` is missing (Windows), a lock of this host is stale
  when its process is gone.
* A folder already locked by this process (calibrate's own detect stage writing ``OUT/work``)
  is locked again without waiting (a nested ``folder_lock`` of the same folder is a no-op), and a
  folder inside a folder another process holds is refused as well, so ``wandcal detect -o
  OUT/work`` cannot write under a running ``wandcal calibrate -o OUT``.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import time
from pathlib import Path

from wandcal.formats.atomic import _host_tag, _process_alive

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["LOCK_NAME", "STALE_OTHER_HOST_S", "FolderBusyError", "folder_lock", "read_lock"]

log = logging.getLogger(__name__)

LOCK_NAME = ".wandcal.lock"
STALE_OTHER_HOST_S = 24 * 3600.0
"""A lock written on another machine is stale once it is this old (s): longer than any run."""
_FRESH_EMPTY_S = 5.0
"""A lock file without its content yet, younger than this (s), is being created: held."""
_ATTEMPTS, _RETRY_S = 50, 0.01
"""Looks at a lock file in flux (just created, not yet filled, or removed) before refusing: 0.5 s at most."""

_held: dict = {}
"""Folders this process holds: resolved path -> [fd, depth of nesting]."""


class FolderBusyError(ValueError):
    """Another run is writing the folder (the message names it: pid, host, since when)."""


def read_lock(folder) -> dict | None:
    """The content of ``folder``'s lock file (``pid``, ``host``, ``since``, ...), or None when
    there is none or it cannot be read."""
    try:
        return _parse((Path(folder) / LOCK_NAME).read_bytes())
    except OSError:
        return None


def _parse(data: bytes) -> dict | None:
    try:
        info = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _since_words(info: dict) -> str:
    t = info.get("since_epoch")
    if not isinstance(t, (int, float)):
        return "since an unknown time"
    when = datetime.datetime.fromtimestamp(t, datetime.timezone.utc)
    today = datetime.datetime.now(datetime.timezone.utc).date()
    return f"since {when:%H:%M:%S} UTC" if when.date() == today else f"since {when:%Y-%m-%d %H:%M:%S} UTC"


def _busy(folder: Path, info: dict | None) -> FolderBusyError:
    if info is None:
        who = "another wandcal run (its lock file is being written)"
    else:
        what = info.get("command")
        who = (f"wandcal{' ' + what if isinstance(what, str) and what else ''} (pid {info.get('pid')} on "
               f"{info.get('host')}, {_since_words(info)})")
    return FolderBusyError(f"{folder} is being written by {who}; wait for it to finish, or use another output "
                           "folder (-o)")


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the open file ``fd`` (it may have been removed or replaced)."""
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _flock(fd: int) -> bool:
    """An exclusive flock on ``fd`` without waiting: True if taken (always True without fcntl)."""
    if fcntl is None:  # pragma: no cover - Windows
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:  # a file system without flock: the file's content alone decides
        return True
    return True


def _flock_new(fd: int) -> bool:
    """:func:`_flock` of a lock file this run has just created: another run looking at it holds it
    for a moment (it finds it empty and fresh, and lets go), so try again for a while."""
    for _ in range(_ATTEMPTS):
        if _flock(fd):
            return True
        time.sleep(_RETRY_S)
    return False


def _stale(info: dict | None, age_s: float, host: str) -> tuple[bool, str]:
    """Whether a lock file nobody flocks is stale, and why (for the warning)."""
    if info is None:
        return age_s > _FRESH_EMPTY_S, "an unreadable lock file"
    pid, its_host = info.get("pid"), info.get("host")
    if its_host != host:
        return age_s > STALE_OTHER_HOST_S, f"pid {pid} on {its_host}, {age_s / 3600:.0f} h old"
    if fcntl is not None:  # nobody holds its flock: its process is gone, whatever runs under that pid now
        return True, f"pid {pid} on {its_host}, no longer running"
    alive = isinstance(pid, int) and _process_alive(pid)  # pragma: no cover - Windows
    return not alive, f"pid {pid} on {its_host}, no longer running"  # pragma: no cover


def _held_above(folder: Path) -> None:
    """Refuse ``folder`` when a folder above it is locked by another process."""
    for parent in folder.parents:
        if str(parent) in _held:
            return  # this process's own (calibrate's OUT above its work folder)
        path = parent / LOCK_NAME
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            continue
        try:
            if fcntl is not None and _flock_shared(fd):
                continue  # nobody holds it: a stale file, not ours to remove
            info = _parse(os.read(fd, 1 << 16))
            if fcntl is None and not (info and info.get("host") == _host_tag() and isinstance(info.get("pid"), int)
                                      and _process_alive(info["pid"])):  # pragma: no cover - Windows
                continue
            raise _busy(parent, info)
        finally:
            os.close(fd)


def _flock_shared(fd: int) -> bool:
    """Whether a shared flock on ``fd`` can be taken now (then released): nobody holds it exclusively."""
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:
        return True
    fcntl.flock(fd, fcntl.LOCK_UN)
    return True


def _acquire(folder: Path, command: str) -> int:
    """Take ``folder``'s lock; the open, flocked lock file's descriptor."""
    path, host = folder / LOCK_NAME, _host_tag()
    info = None
    for _ in range(_ATTEMPTS):  # another run may remove, create or take over the file between two steps: again
        created = True
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileNotFoundError:  # the folder went: a run refused meanwhile removed it, empty, as it found it
            folder.mkdir(parents=True, exist_ok=True)
            continue
        except FileExistsError:
            created = False
            try:
                fd = os.open(path, os.O_RDWR)
            except FileNotFoundError:
                continue
        try:
            if not (_flock_new(fd) if created else _flock(fd)):
                info = _parse(os.read(fd, 1 << 16))
                if info is None and not created:  # its writer is between creating and filling it: look again
                    os.close(fd)
                    time.sleep(_RETRY_S)
                    continue
                raise _busy(folder, info)
            if not _same_file(fd, path):
                os.close(fd)
                continue
            if not created:
                info = _parse(os.read(fd, 1 << 16))
                age = time.time() - os.fstat(fd).st_mtime
                stale, why = _stale(info, age, host)
                if not stale:
                    if info is None:  # its writer is between creating and filling it: look again
                        os.close(fd)
                        time.sleep(_RETRY_S)
                        continue
                    raise _busy(folder, info)
                log.warning("%s: taking over a stale lock (%s)", folder, why)
            now = time.time()
            record = {"pid": os.getpid(), "host": host, "command": command,
                      "since": datetime.datetime.fromtimestamp(now, datetime.timezone.utc).isoformat(
                          timespec="seconds"), "since_epoch": now}
            os.lseek(fd, 0, os.SEEK_SET)
            os.ftruncate(fd, 0)
            os.write(fd, (json.dumps(record) + "\n").encode())
            return fd
        except BaseException:
            with contextlib.suppress(OSError):
                os.close(fd)
            raise
    raise _busy(folder, read_lock(folder) or info)


def _release(folder: Path, fd: int) -> None:
    path = folder / LOCK_NAME
    try:
        if _same_file(fd, path):
            os.unlink(path)  # while still flocked: see the module's notes
    except OSError as e:  # pragma: no cover - the folder was removed meanwhile
        log.warning("%s: could not remove the lock file (%s)", path, e.strerror or e)
    finally:
        os.close(fd)


@contextlib.contextmanager
def folder_lock(folder, command: str = ""):
    """Hold ``folder``'s exclusive lock (``folder/.wandcal.lock``) for the block; the folder is
    created if needed.

    Parameters
    ----------
    folder : str or Path
    command : str
        What holds it (``"calibrate"``, ``"detect"``), named to a run that is refused.

    Raises
    ------
    FolderBusyError
        Another live run holds the folder, or a folder above it; the message names it.
    ValueError
        The folder cannot be created or its lock file written (names the folder and why).
    """
    folder = Path(folder).absolute()
    key = str(folder)
    if key in _held:  # this process already writes it: nested, nothing to take
        _held[key][1] += 1
        try:
            yield folder
        finally:
            _held[key][1] -= 1
        return
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # removed again if left empty
    try:
        try:
            for attempt in range(5):  # another run may remove an empty parent it made between mkdir's steps
                try:
                    folder.mkdir(parents=True, exist_ok=True)
                    break
                except FileExistsError:
                    if attempt == 4:
                        raise
        except OSError as e:
            raise ValueError(f"{folder}: cannot create the output folder ({e.strerror or e})") from None
        _held_above(folder)
        try:
            fd = _acquire(folder, command)
        except FolderBusyError:
            raise
        except OSError as e:
            raise ValueError(f"{folder}: cannot lock the output folder: {folder / LOCK_NAME} cannot be written "
                             f"({e.strerror or e})") from None
        _held[key] = [fd, 1]
        try:
            yield folder
        finally:
            del _held[key]
            _release(folder, fd)
    finally:
        for p in made:  # a run refused before writing anything leaves no empty folder behind
            try:
                p.rmdir()
            except OSError:
                break
