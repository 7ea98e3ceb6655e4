"""DLTdv's point-file layout and pixel conventions, shared by easyWand and Argus.

DLTdv (Hedrick 2008) writes digitised points as CSV, one row per frame and two columns per
camera per point, point-major::

    pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,...,pt1_camN_Y,pt2_cam1_X,...,pt2_camN_Y

``NaN`` where a point was not digitised. easyWand reads its wand points (``pt1``, ``pt2``: the
wand's two ends), background points (``cam1_X,cam1_Y,...``: one static point per row) and axis
points in this layout; Argus Clicker writes it too (its points are named after its tracks) and
Argus Wand reads it. The header is optional (easyWand accepts files without one).

Pixel conventions (the files do not say which; hence :data:`PIXEL_ORIGINS`):

``"top-left"``
    DLTdv 8: X right, Y down from the image's top-left corner, MATLAB's 1-based pixels (the
    centre of the top-left pixel is (1, 1)): ``u = X - 1``, ``v = Y - 1``.
``"bottom-left"``
    DLTdv 1-7 and Argus: Y up from the bottom edge (the image shown flipped under MATLAB's
    ``axis xy``, so the centre of the bottom row is Y = 1, of the top row Y = H):
    ``u = X - 1``, ``v = H - Y``. Needs each image's height H.

wandcal's pixels are OpenCV's (DESIGN.md): u right, v down, (0, 0) the centre of the top-left
pixel. A wrong choice of origin mirrors the image, and with it the calibrated rig.

References
----------
.. [1] T. L. Hedrick, "Software techniques for two- and three-dimensional kinematic measurements
   of biological and biomimetic systems", Bioinspiration & Biomimetics 3, 034001 (2008).
.. [2] B. E. Jackson, DLCconverterDLT, README ("the coordinate origin is in the lower left of
   the video" in Argus and DLTdv before 8.0, "upper left" in DLTdv 8),
   https://github.com/backyardbiomech/DLCconverterDLT
.. [3] Argus user guide, Wand module (paired, unpaired and reference points as ``-xypts.csv``),
   https://github.com/backyardbiomech/argus_gui/blob/main/docs/user-guide.md
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.formats.files import check_input_file, csv_reader

__all__ = ["PIXEL_ORIGINS", "WAND_POINT_COUNTS", "PointTable", "PointFileTool", "TOOL", "read_point_table",
           "to_opencv_pixels", "from_opencv_pixels"]

PIXEL_ORIGINS = ("top-left", "bottom-left")
WAND_POINT_COUNTS = (2, 3)
"""Points per row of a wand file: a 2-marker wand's ends (easyWand, Argus), or a 3-marker wand."""

# camera numbers of 1-9 ASCII digits (int() refuses 4300 digits or more)
_COLUMN = re.compile(r"^(?:(?P<point>.+?)_)?cam_?(?P<cam>[0-9]{1,9})_(?P<axis>[xy])$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class PointTable:
    """The points of one DLTdv-layout file, in the file's own pixel convention.

    Attributes
    ----------
    path : Path
    xy : (n_rows, n_points, n_cams, 2) float64
        (X, Y) of point ``p`` in camera ``c`` in row ``r`` (the file's pixels); NaN where the
        file has ``NaN`` or an empty cell.
    point_names : tuple of str
        From the header (``pt1``, or an Argus track name; ``""`` for easyWand's ``cam1_X``
        columns), else ``pt1``, ``pt2``, ...
    has_header : bool
    column_names : tuple of str
        The header's cells, or for a file without one DLTdv's names (``pt1_cam1_X``, ...).
    lines : (n_rows,) int64
        Each row's 1-based line number in the file.
    warnings : tuple of str
        What the reader had to assume (the point count of a file without a header).
    """

    path: Path
    xy: np.ndarray
    point_names: tuple
    has_header: bool
    column_names: tuple
    lines: np.ndarray
    warnings: tuple = ()

    @property
    def n_rows(self) -> int:
        return int(self.xy.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.xy.shape[1])

    @property
    def n_cams(self) -> int:
        return int(self.xy.shape[2])

    def column(self, point: int, cam: int, axis: int = 0) -> int:
        """The 1-based column of (point, camera, X or Y), all 0-based."""
        return (point * self.n_cams + cam) * 2 + axis + 1

    def where(self, row: int, point: int, cam: int, axis: int = 0) -> str:
        """``"<path>: line L, column C (pt1_cam2_X)"`` for a message naming one cell."""
        column = self.column(point, cam, axis)
        return f"{self.path}: line {self.lines[row]}, column {column} ({self.column_names[column - 1]})"


def _parse_header(path: Path, header: list) -> tuple[tuple, int]:
    """Point names and camera count of a DLTdv header, or a ValueError naming the column at fault."""
    parsed = []
    for j, cell in enumerate(header):
        m = _COLUMN.match(cell.strip())
        if m is None:
            raise ValueError(f"{path}: line 1, column {j + 1}: {cell.strip()[:60]!r} is not a DLTdv column name "
                             f"(expected the layout pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,...: point, camera number, "
                             f"X or Y)")
        parsed.append((m["point"] or "", int(m["cam"]), m["axis"].upper()))
    n_first = next((j for j in range(2, len(parsed)) if parsed[j][1] == 1 and parsed[j][2] == "X"
                    or parsed[j][0] != parsed[0][0]), len(parsed))
    n_cams = max(n_first // 2, 1)
    names = []
    for j, (point, cam, axis) in enumerate(parsed):
        p, c, a = j // (2 * n_cams), (j // 2) % n_cams + 1, "XY"[j % 2]
        if p == len(names):
            if point and point in names:
                raise ValueError(f"{path}: line 1, column {j + 1}: point {point!r} appears twice in the header")
            names.append(point)
        expected = f"{names[p] + '_' if names[p] else ''}cam{c}_{a}"
        if (point, cam, axis) != (names[p], c, a):
            raise ValueError(f"{path}: line 1, column {j + 1}: expected {expected}, got {header[j].strip()!r} "
                             f"(DLTdv's layout: per point, cameras 1..{n_cams}, X then Y)")
    if len(parsed) % (2 * n_cams):
        raise ValueError(f"{path}: line 1: {len(parsed)} columns, not a whole number of points of {n_cams} cameras "
                         f"(2 columns per camera per point)")
    return tuple(names), n_cams


def _is_header(row: list) -> bool:
    for cell in row:
        text = cell.strip()
        if text:
            try:
                float(text)
            except ValueError:
                return True
    return False


def _parse_numbers(path: Path, rows: list, lines: list, names: tuple) -> np.ndarray:
    """The rows as a float64 array, NaN for empty cells; ValueError naming the first bad cell."""
    n_fields = len(names)
    for row, line in zip(rows, lines):
        if len(row) != n_fields:
            raise ValueError(f"{path}: line {line}: expected {n_fields} fields, got {len(row)}")
    try:
        values = np.array(rows, dtype=np.float64) if rows else np.zeros((0, n_fields))
    except ValueError:
        values = None
    if values is None or np.isinf(values).any():
        out = np.empty((len(rows), n_fields))
        for i, (row, line) in enumerate(zip(rows, lines)):
            for j, cell in enumerate(row):
                text = cell.strip()
                try:
                    x = float(text) if text else math.nan
                except ValueError:
                    x = math.inf
                if math.isinf(x):
                    raise ValueError(f"{path}: line {line}, column {j + 1} ({names[j]}): not a number: "
                                     f"{cell!r} (a coordinate, or NaN where the point was not digitised)")
                out[i, j] = x
        values = out
    return values


def read_point_table(path, *, n_cams: int | None = None, n_points=None, cams_source: str = "",
                     what: str = "points") -> PointTable:
    """Read a DLTdv-layout point file (module docstring) without converting its pixels.

    Parameters
    ----------
    path : str or Path
        Comma-separated, optional header, one row per frame (or per static point).
    n_cams : int, optional
        The camera count the file must have (another file's, or the camera profile's); by
        default the header's, or for a file without a header the one that makes its column
        count ``2 x n_points x n_cams`` (2 points preferred, with a warning, when 3 fit too).
    n_points : tuple of int, optional
        The point counts allowed (:data:`WAND_POINT_COUNTS` for a wand file); any by default
        (static points: each row holds one point per track).
    cams_source : str
        Where ``n_cams`` comes from, for messages (e.g. ``"the wand points file wandpts.csv"``).
    what : str
        What the file holds, for messages (``"wand points"``, ``"background points"``).

    Returns
    -------
    PointTable

    Raises
    ------
    ValueError
        One line naming the file (and its line and column): missing, a folder, not UTF-8, an
        Argus sparse ``.tsv``, empty, a header that is not DLTdv's, a column count that is not
        ``2 x points x cameras`` for the allowed counts (with what was found), a row of another
        length, a cell that is neither a number nor empty/``NaN``.
    """
    path = check_input_file(path, f"a CSV file of {what}")
    if path.suffix.lower() == ".tsv":
        raise ValueError(f"{path}: an Argus sparse .tsv file; save the {what} as a dense .csv in Argus Clicker")
    with csv_reader(path, skipinitialspace=False) as reader:
        rows, lines = [], []
        for row in reader:
            if any(cell.strip() for cell in row):
                rows.append(row)
                lines.append(reader.line_num)
    if not rows:
        raise ValueError(f"{path}: empty file, expected {what} in DLTdv's layout (pt1_cam1_X,pt1_cam1_Y,...)")
    has_header = _is_header(rows[0])
    warnings = []
    n_fields = len(rows[0])
    if has_header:
        names, header_cams = _parse_header(path, rows[0])
        if n_cams is not None and header_cams != n_cams:
            raise ValueError(f"{path}: the header has {header_cams} camera(s) ({n_fields} columns), but "
                             f"{cams_source or 'the other files'} {'has' if cams_source else 'have'} {n_cams}")
        columns = tuple(cell.strip() for cell in rows[0])
        rows, lines = rows[1:], lines[1:]
        n_cams, found = header_cams, len(names)
        if n_points is not None and found not in n_points:
            raise ValueError(f"{path}: the header has {found} point(s) x {n_cams} camera(s); a {what} file has "
                             f"{' or '.join(map(str, n_points))} points per row (the wand's markers)")
    else:
        n_cams, found = _headerless_layout(path, n_fields, n_cams, n_points, cams_source, what, warnings)
        names = tuple(f"pt{p + 1}" for p in range(found))
        columns = tuple(f"{names[p]}_cam{c + 1}_{a}" for p in range(found) for c in range(n_cams) for a in "XY")
    if not rows:
        raise ValueError(f"{path}: no rows of {what} after the header")
    values = _parse_numbers(path, rows, lines, columns)
    xy = values.reshape(len(rows), found, n_cams, 2)
    return PointTable(path, xy, tuple(names), has_header, columns, np.asarray(lines, np.int64), tuple(warnings))


def _headerless_layout(path, n_fields, n_cams, n_points, cams_source, what, warnings) -> tuple[int, int]:
    """(n_cams, n_points) of a file without a header, from its column count."""
    counts = n_points
    if n_cams is not None:
        if n_fields % (2 * n_cams) == 0 and (counts is None or n_fields // (2 * n_cams) in counts):
            return n_cams, n_fields // (2 * n_cams)
        if counts is None:
            raise ValueError(f"{path}: {n_fields} columns, not a multiple of 2 x {n_cams} cameras "
                             f"({cams_source or 'the other files'}): {what} for another number of cameras?")
        wanted = " or ".join(f"{2 * p * n_cams} ({p} points x 2 x {n_cams} cameras)" for p in counts)
        raise ValueError(f"{path}: {n_fields} columns, expected {wanted} for the {n_cams} cameras of "
                         f"{cams_source or 'the other files'}")
    if counts is None:
        raise ValueError(f"{path}: no header and no camera count to read it with")
    fits = [p for p in counts if n_fields % (2 * p) == 0]
    if not fits:
        wanted = " or ".join(f"a multiple of {2 * p} ({p} points x 2 columns per camera)" for p in counts)
        raise ValueError(f"{path}: {n_fields} columns, expected {wanted}")
    if len(fits) > 1:
        alternatives = ", ".join(f"{p} points x {n_fields // (2 * p)} cameras" for p in fits[1:])
        warnings.append(f"{path}: no header; read its {n_fields} columns as {fits[0]} points x "
                        f"{n_fields // (2 * fits[0])} cameras (not {alternatives}): give --profile to fix the "
                        f"camera count")
    return n_fields // (2 * fits[0]), fits[0]


def _check_origin(origin: str) -> None:
    if origin not in PIXEL_ORIGINS:
        raise ValueError(f"pixel origin must be one of {', '.join(PIXEL_ORIGINS)}, got {origin!r}")


def to_opencv_pixels(xy, origin: str, height=None) -> np.ndarray:
    """DLTdv-convention pixels (..., 2) to wandcal's (OpenCV) pixels (module docstring).

    Parameters
    ----------
    xy : (..., 2) array_like
        (X, Y) in the file's convention, MATLAB's 1-based pixels; NaN stays NaN.
    origin : {"top-left", "bottom-left"}
    height : float or array_like, optional
        The image height in pixels, broadcast against ``xy[..., 1]``; needed for ``"bottom-left"``.

    Returns
    -------
    (..., 2) float64
        ``(X - 1, Y - 1)`` for ``"top-left"``, ``(X - 1, H - Y)`` for ``"bottom-left"``.
    """
    _check_origin(origin)
    xy = np.asarray(xy, dtype=np.float64)
    u = xy[..., 0] - 1.0
    if origin == "top-left":
        v = xy[..., 1] - 1.0
    else:
        if height is None:
            raise ValueError("the bottom-left pixel origin needs the image height")
        v = np.asarray(height, dtype=np.float64) - xy[..., 1]
    return np.stack([u, v], axis=-1)


def from_opencv_pixels(uv, origin: str, height=None) -> np.ndarray:
    """The inverse of :func:`to_opencv_pixels`: OpenCV pixels (..., 2) to DLTdv-convention ones."""
    _check_origin(origin)
    uv = np.asarray(uv, dtype=np.float64)
    x = uv[..., 0] + 1.0
    if origin == "top-left":
        y = uv[..., 1] + 1.0
    else:
        if height is None:
            raise ValueError("the bottom-left pixel origin needs the image height")
        y = np.asarray(height, dtype=np.float64) - uv[..., 1]
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class PointFileTool:
    """A tool whose point files follow DLTdv's layout: its name and default pixel origin.

    easyWand, DLTdv and Argus differ only in these (the readers are shared); each module
    (:mod:`wandcal.formats.easywand`, :mod:`wandcal.formats.argus`, this one) defines its ``TOOL``.
    """

    name: str
    default_pixel_origin: str
    description: str = ""

    def __post_init__(self):
        _check_origin(self.default_pixel_origin)

    def read_wand_points(self, path, n_cams: int | None = None, cams_source: str = "") -> PointTable:
        """A wand points file: 2 points (the ends, markers A and C) or 3 (A, B, C) per row."""
        return read_point_table(path, n_cams=n_cams, n_points=WAND_POINT_COUNTS, cams_source=cams_source,
                                what=f"{self.name} wand points")

    def read_static_points(self, path, n_cams: int, cams_source: str = "", what: str = "background points"
                           ) -> PointTable:
        """A background (or axis) points file: static points, one per row and track."""
        return read_point_table(path, n_cams=n_cams, n_points=None, cams_source=cams_source, what=what)


TOOL = PointFileTool("dltdv", "top-left", "DLTdv 8 xypts.csv (DLTdv 7 and earlier: --pixel-origin bottom-left)")
