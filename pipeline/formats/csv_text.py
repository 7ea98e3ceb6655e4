"""Numbers of CSV columns as text and back, a column at a time with NumPy: the bytes Python's own
formatting gives and the values ``int`` and ``float`` read, without one Python object per field.

A column's text is a pair ``(chars, used)``: ``chars`` (n, w) uint8, one row per field, and
``used`` (n, w) bool, which of its bytes the field has (in order). :func:`join_rows` lays such
pieces side by side and keeps the bytes used, row after row: a CSV body.

A column at a time is several times faster than ``repr`` or ``'%.6f' %`` of each float
(``wandcal bench scale`` times the read and the write).

Read back (:func:`field_chars`, :func:`parse_ints`, :func:`parse_floats`), each field's bytes are
gathered from the file's as one fixed-size item; a field of an unusual form is left to ``int``
or ``float`` of its text by the caller.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FIXED_LIMIT", "MAX_FLOAT_DIGITS", "bytes_text", "field_chars", "fixed_text", "int_text", "join_rows",
           "parse_floats", "parse_ints"]

FIXED_LIMIT = 2.0 ** 52
"""Largest ``|x| * 10**decimals`` that :func:`fixed_text` rounds itself (below it a double's
spacing is at most 1/2, so the rounding below is exact); larger values are formatted by Python."""


def _digits(a: np.ndarray, width: int, out: np.ndarray | None = None) -> np.ndarray:
    """(n, width) uint8: the ASCII decimal digits of non-negative int64 ``a`` (each below
    ``10**width``), right-aligned, zero-padded; written into ``out`` (a (n, width) uint8 view)
    when given. One ``divmod`` a digit, in int32 when ``10**width`` fits it (faster there)."""
    out = np.empty((a.size, width), np.uint8) if out is None else out
    rest = a.astype(np.int32 if width <= 9 else np.int64)
    columns = np.empty((width, a.size), np.uint8)  # a digit's column, contiguous, then laid out at once
    for j in range(width - 1, -1, -1):
        rest, digit = np.divmod(rest, 10)
        columns[j] = digit
    np.add(columns.T, 48, out=out)
    return out


def _n_digits(a: np.ndarray) -> np.ndarray:
    """Decimal digits of non-negative int64 ``a`` (1 for 0)."""
    n = np.ones(a.shape, np.int64)
    p = 10
    for _ in range(18):
        more = a >= p
        if not more.any():
            break
        n += more
        p *= 10
    return n


def int_text(a) -> tuple:
    """``(chars, used)`` of the int64 column ``a``: the bytes of ``str(int(x))`` of each."""
    a = np.asarray(a, np.int64).ravel()
    neg = a < 0
    mag = np.abs(a)  # |min int64| is not an int64: no frame or sample number comes near it
    if a.size and mag.min() < 0:
        raise ValueError("int_text: |value| must fit an int64")
    nd = _n_digits(mag)
    width = int(nd.max()) if a.size else 1
    chars, used = _int_columns(a.size, width, 0)
    _digits(mag, width, chars[:, 1:])
    used[:, 0] = neg
    np.greater_equal(np.arange(width)[None, :], width - nd[:, None], out=used[:, 1:])
    return chars, used


def _int_columns(n: int, width: int, tail: int) -> tuple:
    """``(chars, used)`` of n rows laid out as a sign, ``width`` integer digits and ``tail``
    more bytes: the sign's byte ``-``, the tail used, the rest for the caller to fill."""
    chars = np.empty((n, 1 + width + tail), np.uint8)
    chars[:, 0] = ord("-")
    used = np.empty((n, 1 + width + tail), bool)
    used[:, 1 + width:] = True
    return chars, used


def fixed_text(x, decimals: int = 6) -> tuple:
    """``(chars, used)`` of the float64 column ``x``: the bytes of ``'%.{decimals}f' % x`` of
    each (correctly rounded, ties to even, ``-`` on a negative value that rounds to 0).

    ``|x| * 10**decimals`` is split into its rounded double ``p`` and the exact remainder ``e``
    (Dekker's two-product, exact for finite ``|x|`` under :data:`FIXED_LIMIT` / ``10**decimals``);
    ``p`` rounded half to even is the correct rounding of the exact product except where ``p``
    lies exactly half-way and ``e`` decides. Larger or non-finite values are formatted by Python
    (the same bytes, slower).
    """
    x = np.asarray(x, np.float64).ravel()
    if not 0 <= decimals <= 11:  # 5**decimals within 26 bits: Dekker's product needs no split of it
        raise ValueError(f"decimals must be in [0, 11], got {decimals}")
    scale = float(10 ** decimals)
    ax = np.abs(x)
    with np.errstate(over="ignore", invalid="ignore"):
        big = ~(ax * scale < FIXED_LIMIT)  # NaN and inf too
    if big.any():
        return bytes_text([(f"%.{decimals}f" % v).encode() for v in x.tolist()])
    p = ax * scale
    c = 134217729.0 * ax  # Veltkamp's split of ax into two halves of <= 26 bits
    hi = c - (c - ax)
    lo = ax - hi
    e = (hi * scale - p) + lo * scale  # p + e == ax * scale exactly
    r = np.round(p)
    d = p - r
    r += (d == 0.5) & (e > 0)
    r -= (d == -0.5) & (e < 0)
    r = r.astype(np.int64)
    whole, frac = np.divmod(r, 10 ** decimals)
    nd = _n_digits(whole)
    width = int(nd.max()) if x.size else 1
    chars, used = _int_columns(x.size, width, 1 + decimals if decimals else 0)
    _digits(whole, width, chars[:, 1:1 + width])
    used[:, 0] = np.signbit(x)
    np.greater_equal(np.arange(width)[None, :], width - nd[:, None], out=used[:, 1:1 + width])
    if decimals:
        chars[:, 1 + width] = ord(".")
        _digits(frac, decimals, chars[:, 2 + width:])
    return chars, used


def bytes_text(items) -> tuple:
    """``(chars, used)`` of a column of ``bytes`` (e.g. a table of names to gather rows from)."""
    items = list(items)
    width = max((len(b) for b in items), default=0)
    chars = np.zeros((len(items), width), np.uint8)
    used = np.zeros((len(items), width), bool)
    for i, b in enumerate(items):
        chars[i, :len(b)] = np.frombuffer(b, np.uint8)
        used[i, :len(b)] = True
    return chars, used


def join_rows(pieces, sep: bytes = b",", end: bytes = b"\n") -> bytes:
    """The rows of ``pieces`` (each a ``(chars, used)`` of n rows) as text: each row's pieces'
    bytes joined by ``sep`` and ended by ``end``."""
    n = pieces[0][0].shape[0]
    chars, used = [], []
    for k, (c, u) in enumerate(pieces):
        if c.shape[0] != n or u.shape != c.shape:
            raise ValueError("join_rows: every piece needs the same number of rows")
        chars.append(c)
        used.append(u)
        glue = end if k == len(pieces) - 1 else sep
        chars.append(np.broadcast_to(np.frombuffer(glue, np.uint8), (n, len(glue))))
        used.append(np.ones((n, len(glue)), bool))
    return np.concatenate(chars, axis=1)[np.concatenate(used, axis=1)].tobytes()


def field_chars(raw: np.ndarray, starts, lengths, width: int) -> np.ndarray:
    """(n, width) uint8: the bytes ``raw[starts[i]:starts[i] + lengths[i]]`` of each field,
    zero-padded (``lengths`` <= ``width``): rows of a sliding window over ``raw`` (padded with
    zeros when a window would run past its end)."""
    starts, lengths = np.asarray(starts, np.int64), np.asarray(lengths, np.int64)
    if starts.size == 0 or width == 0:
        return np.zeros((starts.size, width), np.uint8)
    raw = np.asarray(raw, np.uint8)
    if int(starts.max()) + width > raw.size:
        raw = np.concatenate([raw, np.zeros(width, np.uint8)])
    chars = np.lib.stride_tricks.sliding_window_view(raw, width)[starts]
    chars[np.arange(width) >= lengths[:, None]] = 0
    return chars


_LONG_EXACT = bool(np.finfo(np.longdouble).nmant == 63 and
                   (np.longdouble(2.0 ** 63) + np.longdouble(1.0)) - np.longdouble(2.0 ** 63) == 1)
"""NumPy's long double is x87's 64-bit-mantissa format and computes in it (x86 Linux, macOS on
Intel), which :func:`parse_floats` relies on; elsewhere it reads no field (``float`` does)."""
MAX_FLOAT_DIGITS = 19
"""Most digits of a float field that :func:`parse_floats` reads itself (their integer < 2**64)."""
_POW10_LD = np.cumprod(np.r_[np.longdouble(1.0), np.full(MAX_FLOAT_DIGITS, 10.0, np.longdouble)])  # exact
_POW10_U64 = 10 ** np.arange(MAX_FLOAT_DIGITS + 1, dtype=np.uint64)


def _windows(raw: np.ndarray, ends, n_digits) -> np.ndarray:
    """(n, k) little-endian uint64: the ``8 k`` bytes of ``raw`` just before each of ``ends``
    (zeros before its start), gathered as one fixed-size item each; ``k`` words (1 to 3) hold
    the most of ``n_digits`` (<= 19)."""
    k = max(1, -(-int(np.max(n_digits, initial=1)) // 8))
    padded = np.concatenate([np.zeros(8 * k, np.uint8), raw])
    items = np.ndarray((raw.size + 1,), dtype=f"V{8 * k}", buffer=padded, strides=(1,))
    return items[np.asarray(ends, np.int64)].view("<u8").reshape(-1, k)


_KEEP = np.array([0] + [(2 ** 64 - 1) ^ (2 ** (8 * (8 - k)) - 1) for k in range(1, 9)], np.uint64)
"""A word's mask of its last k bytes (the high ones, little-endian)."""
_ZEROS, _LOW7, _BIAS, _HIGH = (np.uint64(int(b * 8, 16)) for b in ("30", "7f", "76", "80"))


def _digits_value(words: np.ndarray, n_digits) -> tuple:
    """``(value, ok)``: the last ``n_digits`` (<= 19) bytes of each row of (n, k) ``words``
    (:func:`_windows`) read as a decimal integer (uint64), ``ok`` where they are all digits.
    The bytes before them become ``'0'``; then each word is checked and read at once: a byte
    ``b - '0'`` is a digit iff neither it nor ``(b - '0') & 0x7f) + 0x76`` has its high bit (no
    carry between bytes), and 8 digits are combined in three multiply-shift-mask steps with no
    carry crossing a lane (9 * 10 + 9 < 2**8, 99 * 100 + 99 < 2**16, 9999 * 10**4 + 9999 < 2**32)."""
    n_digits = np.asarray(n_digits, np.int64)
    k = words.shape[1]
    keep = _KEEP[np.clip(n_digits[:, None] - 8 * np.arange(k - 1, -1, -1), 0, 8)]
    v = ((words & keep) | (_ZEROS & ~keep)) - _ZEROS  # a byte under '0' borrows, but is itself caught
    ok = ~np.any((v | ((v & _LOW7) + _BIAS)) & _HIGH, axis=1)
    v = (v * np.uint64(10) + (v >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    v = (v * np.uint64(100) + (v >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    v = (v * np.uint64(10000) + (v >> np.uint64(32))) & np.uint64(0xFFFFFFFF)
    value = v[:, 0]
    for j in range(1, k):
        value = value * np.uint64(10 ** 8) + v[:, j]
    return np.where(ok, value, np.uint64(0)), ok


def parse_floats(raw: np.ndarray, starts, ends, dots=None) -> tuple:
    """``(values, ok)`` of the decimal fields ``raw[starts[i]:ends[i]]``: float64 values where
    ``ok``, each ``float(text)`` exactly; the rest (exponents, ``inf``/``nan``, a plus sign, more
    than :data:`MAX_FLOAT_DIGITS` digits, anything else) is for the caller to read with ``float``.
    ``dots``: the sorted positions of ``.`` in ``raw``, when known.

    A plain field ``-?[0-9]*(.[0-9]*)?`` (one digit at least) is the integer ``m`` of its digits
    over ``10**k``, ``k`` the digits after the point. ``m`` (< 2**64) and ``10**k`` (k <= 19) are
    exact in x87's 64-bit mantissa and their quotient ``q`` is rounded once there, to within
    2**-11 of a double's half-spacing ``h`` of the true value; rounding ``q`` to the double ``d``
    is then the correct rounding of ``m / 10**k`` unless ``|q - d|`` comes that close to ``h``
    (a half-way point between doubles may then lie between ``q`` and the true value) or ``d`` is
    a power of two (its spacing differs on either side). Such fields, ``|q - d| >= h (1 - 2**-8)``
    (about 1 in 250 of random doubles' ``repr``), and zeros (their sign), are left to ``float``.
    """
    starts, ends = np.asarray(starts, np.int64), np.asarray(ends, np.int64)
    n, w = starts.size, MAX_FLOAT_DIGITS
    if not _LONG_EXACT or n == 0:
        return np.zeros(n), np.zeros(n, bool)
    raw = np.asarray(raw, np.uint8)
    dots = np.flatnonzero(raw == ord(".")) if dots is None else np.asarray(dots, np.int64)
    j = np.searchsorted(dots, starts)
    dot = dots[np.minimum(j, max(dots.size - 1, 0))] if dots.size else np.zeros(n, np.int64)
    has = (j < dots.size) & (dot < ends)
    dot = np.where(has, dot, ends)
    neg = raw[np.minimum(starts, max(raw.size - 1, 0))] == ord("-")
    n_int = dot - starts - neg
    n_frac = np.where(has, ends - dot - 1, 0)
    ok = (n_int >= 0) & (n_int + n_frac >= 1) & (n_int + n_frac <= w)
    n_int, n_frac = np.where(ok, n_int, 0), np.where(ok, n_frac, 0)
    whole, ok_whole = _digits_value(_windows(raw, dot, n_int), n_int)  # the digits before the point
    frac, ok_frac = _digits_value(_windows(raw, ends, n_frac), n_frac)  # and after it
    ok &= ok_whole & ok_frac
    m = whole * _POW10_U64[n_frac] + frac
    q = m.astype(np.longdouble) / _POW10_LD[n_frac]
    d = q.astype(np.float64)
    slack = np.abs(q - d.astype(np.longdouble)).astype(np.float64)
    ok &= (slack < 0.5 * np.spacing(d) * (1.0 - 2.0 ** -8)) & (np.abs(np.frexp(d)[0]) != 0.5) & (m != 0)
    return np.where(neg, -d, d), ok


def parse_ints(raw: np.ndarray, starts, ends) -> tuple:
    """``(values, ok)`` of the integer fields ``raw[starts[i]:ends[i]]``: int64 values where
    ``ok``, the fields of the plain form ``-?[0-9]{1,18}``, which are ``int(text)`` exactly;
    others (a plus sign, spaces, underscores, more digits) are for the caller to read with
    ``int``."""
    starts, ends = np.asarray(starts, np.int64), np.asarray(ends, np.int64)
    raw = np.asarray(raw, np.uint8)
    if starts.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    neg = raw[np.minimum(starts, max(raw.size - 1, 0))] == ord("-")
    n_digits = ends - starts - neg
    ok = (n_digits >= 1) & (n_digits <= 18)
    n_digits = np.where(ok, n_digits, 0)
    value, ok_digits = _digits_value(_windows(raw, ends, n_digits), n_digits)
    value = value.astype(np.int64)
    return np.where(neg, -value, value), ok & ok_digits
