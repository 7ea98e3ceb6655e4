"""``check_*``: convert, validate and return an argument, with one rule set and one message style.

Every check returns the value converted (a Python ``float``, ``int``, ``bool``, ``str``, or a
float64 array) or raises :class:`ValueError` reading::

    <name> must be <what>, got <value> (<type>)

e.g. ``threshold_px must be a positive number, got '3' (str)``. The name comes first, as the
caller gives it (prefixed with where the value came from when that helps:
``scene.toml: imaging.psf_sigma_px``), then the rule, then what was received; arrays are described
by their shape instead of their values.

The rules, the same everywhere:

- A number is a Python ``int`` or ``float`` or a NumPy integer or floating scalar, and finite.
  ``bool`` (``True`` is not 1) and strings (``"3"`` is not 3) are refused, as are NaN and
  infinities.
- An integer is a Python ``int`` or a NumPy integer scalar: ``3.0`` is refused where an integer
  is asked for, and so is ``True``.
- A flag is ``True`` or ``False`` (or ``numpy.bool_``), not 0 or 1.
- An array of numbers has an integer or floating dtype; bool, string and other object entries
  are refused.

References
----------
pytransform3d, ``rotations/_matrix.py`` (``check_*`` helpers that convert, validate and return);
SciPy ``optimize.least_squares`` (every argument validated up front, the message naming it).
"""

from __future__ import annotations

import math
import re

import numpy as np

__all__ = ["check_array", "check_bool", "check_choice", "check_frame_numbers", "check_instance", "check_int",
           "check_interval", "check_number", "check_point_rows", "check_positive", "check_string", "check_wand_markers",
           "describe"]

_REPR_MAX = 80


def describe(value) -> str:
    """``"<repr> (<type>)"``: what a check received, as its message prints it.

    Arrays print as their shape and dtype; a ``repr`` is put on one line and cut to 80 characters.
    """
    if isinstance(value, np.ndarray) and value.ndim > 0:
        return f"an array of shape {value.shape}, dtype {value.dtype}"
    text = re.sub(r"\n\s*", " ", repr(value))  # one line (a str's repr has no line break)
    if len(text) > _REPR_MAX:
        text = text[:_REPR_MAX - 3] + "..."
    return f"{text} ({type(value).__name__})"


def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _finite(x) -> bool:
    """Whether a real number (:func:`_is_real`) is finite; a Python int beyond a float's range is
    not (``np.isfinite`` raises TypeError for one beyond int64)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, (float, np.floating)) else str(x)


def _bounds_text(gt, ge, lt, le) -> str:
    """``"in (0, 1]"``, ``"> 1"``, ``">= 0"``, ... or ``""`` without bounds."""
    low = f"({_fmt(gt)}" if gt is not None else f"[{_fmt(ge)}" if ge is not None else None
    high = f"{_fmt(lt)})" if lt is not None else f"{_fmt(le)}]" if le is not None else None
    if low is not None and high is not None:
        return f"in {low}, {high}"
    if low is not None:
        return f"> {_fmt(gt)}" if gt is not None else f">= {_fmt(ge)}"
    if high is not None:
        return f"< {_fmt(lt)}" if lt is not None else f"<= {_fmt(le)}"
    return ""


def _within(x, gt, ge, lt, le) -> bool:
    return ((gt is None or x > gt) and (ge is None or x >= ge) and (lt is None or x < lt)
            and (le is None or x <= le))


def _refuse(name: str, what: str, value, allow_none: bool = False):
    raise ValueError(f"{name} must be {'None or ' if allow_none else ''}{what}, got {describe(value)}")


def check_number(value, name: str, *, gt=None, ge=None, lt=None, le=None, allow_none: bool = False,
                 what: str | None = None) -> float | None:
    """Return ``value`` as a finite ``float`` within the given bounds.

    Parameters
    ----------
    value
        A Python ``int``/``float`` or a NumPy integer/floating scalar (not ``bool``, not a string).
    name : str
        The argument's name, first in the message.
    gt, ge, lt, le : number, optional
        Bounds: ``value > gt``, ``>= ge``, ``< lt``, ``<= le``.
    allow_none : bool
        Accept (and return) ``None`` too.
    what : str, optional
        The rule as the message states it, when the bounds alone do not say it well (e.g.
        ``"a number >= min_area_px (3)"``); default from the bounds (``"a number in (0, 1]"``).

    Raises
    ------
    ValueError
        ``"<name> must be <what>, got <value> (<type>)"``.
    """
    if value is None and allow_none:
        return None
    bounds = _bounds_text(gt, ge, lt, le)
    what = what or (f"a number {bounds}" if bounds else "a finite number")
    if not _is_real(value) or not _finite(value) or not _within(value, gt, ge, lt, le):
        _refuse(name, what, value, allow_none)
    return float(value)


def check_positive(value, name: str) -> float:
    """Return ``value`` as a finite ``float > 0`` (:func:`check_number` with ``gt=0``)."""
    return check_number(value, name, gt=0, what="a positive number")


def check_int(value, name: str, *, ge=None, le=None, allow_none: bool = False,
              what: str | None = None) -> int | None:
    """Return ``value`` as an ``int`` within ``[ge, le]``.

    ``value`` must be a Python ``int`` or a NumPy integer scalar (not ``bool``, not ``3.0``, not
    ``"3"``); ``allow_none`` accepts ``None`` too. The message reads ``"<name> must be an integer
    >= 1, got 0 (int)"``.
    """
    if value is None and allow_none:
        return None
    bounds = _bounds_text(None, ge, None, le)
    what = what or (f"an integer {bounds}" if bounds else "an integer")
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) \
            or not _within(value, None, ge, None, le):
        _refuse(name, what, value, allow_none)
    return int(value)


def check_bool(value, name: str) -> bool:
    """Return ``value`` as a ``bool``: it must be ``True`` or ``False`` (or ``numpy.bool_``), not 0 or 1."""
    if not isinstance(value, (bool, np.bool_)):
        _refuse(name, "True or False", value)
    return bool(value)


def check_choice(value, name: str, choices) -> str:
    """Return ``value`` if it is one of ``choices`` (strings), else raise naming them all."""
    if not isinstance(value, str) or value not in choices:
        _refuse(name, f"one of {', '.join(map(str, choices))}", value)
    return value


def check_string(value, name: str) -> str:
    """Return ``value`` if it is a ``str`` with a character other than white space."""
    if not isinstance(value, str) or not value.strip():
        _refuse(name, "a non-empty string", value)
    return value


def check_instance(value, cls, name: str, what: str | None = None):
    """Return ``value`` if it is an instance of ``cls`` (a type or a tuple of types).

    ``what`` names the expected type in the message (default: ``"a <cls name>"``, ``"an"`` before a
    vowel).
    """
    if not isinstance(value, cls):
        names = " or ".join(c.__name__ for c in (cls if isinstance(cls, tuple) else (cls,)))
        _refuse(name, what or f"{'an' if names[0] in 'AEIOUaeiou' else 'a'} {names}", value)
    return value


def check_wand_markers(wand, marker_names, name: str = "wand", where: str = "the observations"):
    """Return ``wand`` if its markers (``wand.marker_names``) are ``marker_names``, the markers
    ``where`` holds: a 3-marker wand for A, B, C, a 2-marker wand for A and C alone.

    The message says which wand the data show: ``"wand must be a 2-marker wand, as the
    observations show (markers A and C, no B), got Wand(70.0, 140.0) (Wand)"``.
    """
    shown = tuple(marker_names)
    if tuple(wand.marker_names) != shown:
        if shown == ("A",):
            _refuse(name, f"a single LED (--object led), as {where} show (marker A only)", wand)
        markers = "markers A, B, C" if "B" in shown else "markers A and C, no B"
        _refuse(name, f"a {len(shown)}-marker wand, as {where} show ({markers})", wand)
    return wand


def check_interval(value, name: str, *, gt=None, ge=None, lt=None, le=None, strict: bool = False) -> tuple:
    """Return ``(low, high)`` floats from a two-number sequence with ``low <= high`` (``<`` if
    ``strict``), both within the bounds (as :func:`check_number`'s).

    The message reads ``"<name> must be two numbers [low, high] with 0 < low <= high, got ..."``.
    """
    below = f"{_fmt(gt)} < " if gt is not None else f"{_fmt(ge)} <= " if ge is not None else ""
    above = f" < {_fmt(lt)}" if lt is not None else f" <= {_fmt(le)}" if le is not None else ""
    what = f"two numbers [low, high] with {below}low {'<' if strict else '<='} high{above}"
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2 \
            or not all(_is_real(x) and _finite(x) for x in value):
        _refuse(name, what, value)
    lo, hi = float(value[0]), float(value[1])
    if (lo >= hi if strict else lo > hi) or not _within(lo, gt, ge, lt, le) or not _within(hi, gt, ge, lt, le):
        _refuse(name, what, value)
    return lo, hi


def _has_non_number(value) -> bool:
    """Whether a (nested) list or tuple holds a bool, a string or ``None``."""
    if isinstance(value, (list, tuple)):
        return any(_has_non_number(x) for x in value)
    return isinstance(value, (bool, np.bool_, str, bytes)) or value is None


def _float_array(value, name: str, what: str) -> np.ndarray:
    """``value`` as a float64 array if its entries are numbers, else ``"<name> must be <what>"``."""
    try:
        raw = value if isinstance(value, np.ndarray) else np.asarray(value)
    except ValueError:  # a ragged sequence
        _refuse(name, what, value)
    if raw.dtype.kind == "O":
        ok = not _has_non_number(raw.tolist())
    else:
        ok = raw.dtype.kind in "iuf" and (isinstance(value, np.ndarray) or not _has_non_number(value))
    if not ok:
        _refuse(name, what, value)
    try:
        return raw.astype(np.float64, copy=False)
    except (TypeError, ValueError):
        _refuse(name, what, value)


def check_array(value, shape: tuple, name: str, *, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape`` (``-1``: any size along that axis).

    Parameters
    ----------
    value : array_like
        Integer or floating entries; a bool, string or object array (or a list holding a bool, a
        string or None) is refused.
    shape : tuple of int
    name : str
    finite : bool
        Refuse NaN and infinite entries (default).

    Returns
    -------
    ndarray
        float64; ``value`` itself when it already is a float64 array.

    Raises
    ------
    ValueError
        ``"<name> must be an array of shape (n, 2), got shape (5, 3)"``, ``"<name> must be an
        array of numbers of shape (n, 2), got ..."`` or ``"<name> must be finite, got 2 NaN/inf
        entries of 10"``.
    """
    want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"
    arr = _float_array(value, name, f"an array of numbers of shape {want}")
    if arr.ndim != len(shape) or not all(s == -1 or s == n for s, n in zip(shape, arr.shape)):
        raise ValueError(f"{name} must be an array of shape {want}, got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {np.count_nonzero(~np.isfinite(arr))} NaN/inf entries "
                         f"of {arr.size}")
    return arr


def check_point_rows(value, name: str, min_columns: int = 2) -> np.ndarray:
    """Return ``value`` as an ``(n, >= min_columns)`` float64 array whose first two columns
    (``u, v``, px) are finite, e.g. one frame's blobs; an empty one becomes ``(0, min_columns)``
    (or ``(0, k)`` for an empty ``(0, k)`` array with ``k > min_columns``).

    Raises
    ------
    ValueError
        ``"<name> must be an array of shape (n, >= 2) with u, v first, got shape (5,)"`` or
        ``"<name> must have finite u, v, got 1 NaN/inf entries of 10"``.
    """
    what = f"an array of shape (n, >= {min_columns}) with u, v first"
    a = _float_array(value, name, what)
    if a.size == 0:
        return np.empty((0, max(min_columns, a.shape[1] if a.ndim == 2 else 0)))
    if a.ndim != 2 or a.shape[1] < min_columns:
        raise ValueError(f"{name} must be {what}, got shape {a.shape}")
    uv = a[:, :2]
    if not np.all(np.isfinite(uv)):
        raise ValueError(f"{name} must have finite u, v, got {np.count_nonzero(~np.isfinite(uv))} NaN/inf entries "
                         f"of {uv.size}")
    return a


def check_frame_numbers(value, name: str) -> np.ndarray:
    """Return ``value`` as a 1-D int64 array of strictly increasing integers (frame numbers).

    Raises
    ------
    ValueError
        ``"<name> must be a 1-D array of integer frame numbers, got shape (3, 2), dtype float64"``
        or ``"<name> must be strictly increasing, got 7 then 7 at index 3"``.
    """
    fr = np.asarray(value)
    if fr.ndim != 1 or (fr.size and (not np.issubdtype(fr.dtype, np.integer) or fr.dtype == np.bool_)):
        raise ValueError(f"{name} must be a 1-D array of integer frame numbers, got shape {fr.shape}, dtype {fr.dtype}")
    fr = fr.astype(np.int64)
    step = np.diff(fr)
    if np.any(step <= 0):
        i = int(np.flatnonzero(step <= 0)[0])
        raise ValueError(f"{name} must be strictly increasing, got {fr[i]} then {fr[i + 1]} at index {i}")
    return fr
