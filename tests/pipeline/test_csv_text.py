"""wandcal.formats.csv_text: the bytes of Python's own number formatting, a column at a time."""

import numpy as np
import pytest

from wandcal.formats.csv_text import bytes_text, fixed_text, int_text, join_rows


def _lines(pieces) -> list:
    return join_rows(pieces).decode().split("\n")[:-1]


@pytest.mark.parametrize("decimals", [0, 3, 6, 11])
def test_fixed_text_is_percent_f(decimals):
    """Every value's text is '%.Nf' % value: uniform pixels, signs, values that round to zero,
    and the doubles nearest the half-way points n + 1/2 at 10**-decimals, where the product with
    10**decimals rounds exactly onto the half-way point and only its exact remainder decides
    (tens of thousands of them here); a value too large for the integer path is formatted by
    Python."""
    rng = np.random.default_rng(4)
    step = 10.0 ** -decimals
    half = (rng.integers(0, 10**8, 20000) + 0.5) * step
    x = np.concatenate([rng.uniform(-2, 4000, 20000), half, np.nextafter(half, 0), np.nextafter(half, np.inf), -half,
                        [0.0, -0.0, 0.4 * step, -0.4 * step, 0.5, 1.5, 2.5, 1e-300, 123456.0]])
    got = _lines([fixed_text(x, decimals)])
    assert got == [f"%.{decimals}f" % v for v in x.tolist()]
    on_half = np.abs(x * 10.0**decimals - np.floor(x * 10.0**decimals) - 0.5) == 0
    assert on_half.sum() > 1000  # the hard case is exercised
    big = np.array([3.0, 1e300, -7.25])
    assert _lines([fixed_text(big, decimals)]) == [f"%.{decimals}f" % v for v in big.tolist()]
    with pytest.raises(ValueError, match="decimals"):
        fixed_text(x, 12)


def test_int_text_and_join_rows():
    """int_text is str(int); join_rows joins pieces with the separator, gathered rows of a
    bytes table included, and an empty column gives no bytes."""
    a = np.array([0, -1, 9, 10, -99, 100, 2**62, -(2**62)] + list(range(-1000, 1000, 37)))
    assert _lines([int_text(a)]) == [str(v) for v in a.tolist()]
    table = bytes_text([b"cam0,A", b"c\xc3\xa9,B", b"x"])
    k = np.array([2, 0, 1, 1])
    rows = _lines([int_text(a[:4]), (table[0][k], table[1][k]), fixed_text(np.array([0.5, -2.0, 3.25, 1e-7]))])
    assert rows == ["0,x,0.500000", "-1,cam0,A,-2.000000", "9,c\u00e9,B,3.250000", "10,c\u00e9,B,0.000000"]
    assert join_rows([int_text(np.zeros(0, np.int64))]) == b""
    with pytest.raises(ValueError, match="int64"):
        int_text(np.array([np.iinfo(np.int64).min]))
