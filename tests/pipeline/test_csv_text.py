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


def test_parse_ints_is_int():
    """parse_ints reads the plain fields -?[0-9]{1,18} as int does (up to 18 digits, leading
    zeros, -0) and leaves every other form to int."""
    from wandcal.formats.csv_text import parse_ints

    rng = np.random.default_rng(7)
    plain = [str(v) for v in rng.integers(-10**18 + 1, 10**18, 2000).tolist()]
    plain += ["0", "-0", "007", "9" * 18, "-" + "9" * 18]
    other = ["", "-", "+5", "5_0", " 5", "5 ", "1" * 19, "12a", "1.0", "--1", "\u0665"]
    raw, starts, ends = _fields(plain + other)
    value, ok = parse_ints(raw, starts, ends)
    assert ok[:len(plain)].all() and not ok[len(plain):].any()
    assert value[:len(plain)].tolist() == [int(t) for t in plain]


def _fields(strs) -> tuple:
    data = ",".join(strs).encode()
    raw = np.frombuffer(data, np.uint8)
    commas = np.flatnonzero(raw == ord(","))
    return raw, np.r_[0, commas + 1], np.r_[commas, raw.size]


def test_parse_floats_is_float_bit_for_bit():
    """Every field parse_floats reads is float(text) to the bit: repr of uniform pixels, of
    random doubles of every exponent, '%.6f' / '%.12f' / '%.19f' texts, 17-digit texts of doubles
    and 19-digit texts of the half-way points between neighbouring doubles (the double rounding
    its long-double quotient must not fall for: it must leave nearly all of those to float,
    measured 98.8 %, asserted > 95 %); the fields it leaves to float are otherwise only the rare
    ones it cannot be sure of (measured: 0.2 % of the pixels' repr; asserted < 1 %) and the
    non-plain forms, and a plain field's sign, leading zeros and missing digits before or after
    the point are read right."""
    from wandcal.formats.csv_text import _LONG_EXACT, parse_floats

    rng = np.random.default_rng(6)
    px = rng.uniform(-1, 4000, 100000)
    anything = np.frombuffer(rng.bytes(8 * 20000), np.float64)
    near = rng.uniform(1, 2000, 20000)
    halfway = np.longdouble(near) + np.longdouble(np.spacing(near)) / 2
    strs = ([repr(v) for v in px.tolist()] + [repr(v) for v in anything.tolist()]
            + ["%.6f" % v for v in px[:20000].tolist()] + ["%.12f" % v for v in px[:20000].tolist()]
            + ["%.19f" % v for v in rng.uniform(0, 1, 20000).tolist()] + ["%.17g" % v for v in near.tolist()]
            + [np.format_float_positional(h, precision=19, unique=False, fractional=False) for h in halfway]
            + [str(v) for v in rng.integers(0, 10**6, 2000).tolist()])
    plain = ["5.", "-.5", ".25", "-7", "00012.5000", "1234567890.123456789", "-0.000123", "3"]
    other = ["", ".", "-", "--1", "+1", "1e5", "nan", "inf", "1_0", " 1", "1.5 ", "1.2.3", "12-3",
             "0.1234567890123456789", "18446744073709551616"]
    raw, starts, ends = _fields(strs + plain + other)
    value, ok = parse_floats(raw, starts, ends)
    if not _LONG_EXACT:
        assert not ok.any()
        pytest.skip("no x87 long double: every field is left to float")
    for text, v, o in zip(strs + plain + other, value.tolist(), ok.tolist()):
        if o:
            assert np.float64(v).tobytes() == np.float64(float(text)).tobytes(), text
    assert 1 - ok[:100000].mean() < 0.01
    i0 = 100000 + 20000 + 4 * 20000  # the half-way points' texts (after the pixels, anything, four 20000s)
    assert ok[i0:i0 + 20000].mean() < 0.05
    left = [t for t, o in zip(plain, ok[len(strs):len(strs) + len(plain)]) if not o]
    assert left == ["-.5", ".25"]  # powers of two, whose spacing differs either side: float reads them
    assert not ok[len(strs) + len(plain):].any()
