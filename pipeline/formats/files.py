"""The checks every reader makes of the file it is given, with one message style."""

from __future__ import annotations

import contextlib
import csv
from pathlib import Path

__all__ = ["check_input_file", "csv_reader", "read_text", "frame_number", "MAX_FRAME"]

MAX_FRAME = 2 ** 63 - 1
"""The largest frame number a file may give (frame numbers are int64 arrays)."""


def check_input_file(path, expected: str) -> Path:
    """``path`` as a Path if it names an existing file, else ValueError ``"<path>: file not
    found"`` or ``"<path>: is a folder, expected <expected>"``."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: file not found")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, expected {expected}")
    return path


def read_text(path, expected: str) -> str:
    """The UTF-8 text (a BOM dropped) of the file :func:`check_input_file` accepts; ValueError
    ``"<path>: not UTF-8 text (...)"`` otherwise."""
    path = check_input_file(path, expected)
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None


@contextlib.contextmanager
def csv_reader(path, skipinitialspace: bool = True):
    """A :func:`csv.reader` over the UTF-8 text (a BOM dropped) of ``path``; a file that is not
    UTF-8 or not well-formed CSV is a ValueError ``"<path>: not UTF-8 text (...)"`` or
    ``"<path>: line N: malformed CSV (...)"``. The errors the caller raises pass through."""
    reader = None
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f, skipinitialspace=skipinitialspace)
            yield reader
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except csv.Error as e:
        raise ValueError(f"{path}: line {0 if reader is None else reader.line_num}: malformed CSV ({e})") from None


def frame_number(where: str, text: str) -> int:
    """A frame-number field: an integer within +-:data:`MAX_FRAME`; else ValueError
    ``"<where>: frame must be an integer ..., got '<text>'"`` (``where`` names the file and line)."""
    try:
        frame = int(text)
    except ValueError:
        frame = None
    if frame is None or abs(frame) > MAX_FRAME:
        raise ValueError(f"{where}: frame must be an integer{'' if frame is None else ' of at most 19 digits'}, "
                         f"got {text[:40]!r}")
    return frame
