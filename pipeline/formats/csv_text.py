"""Numbers of CSV columns as text, a column at a time with NumPy: the bytes Python's own
formatting gives, without one Python object per field.

A column's text is a pair ``(chars, used)``: ``chars`` (n, w) uint8, one row per field, and
``used`` (n, w) bool, which of its bytes the field has (in order). :func:`join_rows` lays such
pieces side by side and keeps the bytes used, row after row: a CSV body.

Measured on 5.76 million floats (48 cameras x 20,000 samples x 3 markers, u and v; 2 loaded
cores, CPU time): ``repr`` of each 3.9 s, ``'%.6f' %`` of each 2.7 s, :func:`fixed_text` and
:func:`join_rows` ~0.4 s.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FIXED_LIMIT", "bytes_text", "fixed_text", "int_text", "join_rows"]

FIXED_LIMIT = 2.0 ** 52
"""Largest ``|x| * 10**decimals`` that :func:`fixed_text` rounds itself (below it a double's
spacing is at most 1/2, so the rounding below is exact); larger values are formatted by Python."""


def _digits(a: np.ndarray, width: int) -> np.ndarray:
    """(n, width) uint8: the ASCII decimal digits of non-negative int64 ``a``, right-aligned,
    zero-padded."""
    out = np.empty((a.size, width), np.uint8)
    rest = a.copy()
    for j in range(width - 1, -1, -1):
        out[:, j] = rest % 10 + 48
        rest //= 10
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
    chars = np.concatenate([np.full((a.size, 1), ord("-"), np.uint8), _digits(mag, width)], axis=1)
    used = np.concatenate([neg[:, None], np.arange(width)[None, :] >= width - nd[:, None]], axis=1)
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
    ints, int_used = int_text(whole)
    ints[:, 0] = ord("-")
    int_used[:, 0] = np.signbit(x)
    if decimals == 0:
        return ints, int_used
    n = x.size
    chars = np.concatenate([ints, np.full((n, 1), ord("."), np.uint8), _digits(frac, decimals)], axis=1)
    return chars, np.concatenate([int_used, np.ones((n, 1 + decimals), bool)], axis=1)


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

