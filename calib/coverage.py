"""Image coverage: where in each image the wand was seen, and which parts it never reached.

The paper (sec. 4) and every calibration tool's manual say the same: a camera is calibrated
best where the wand filled its image, and its distortion is only known where markers were seen.
:func:`coverage_counts` counts markers per square cell; :func:`image_coverage` summarises the
counts over the image's nine regions (a 3 x 3 grid: corners, edges, centre), so that a user can
be told where to wave next ("wave more in the bottom left of cam4").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wandcal.calib.checks import check_int, check_number

__all__ = ["REGION_NAMES", "ImageCoverage", "coverage_counts", "image_coverage"]

REGION_NAMES = (("top left", "top", "top right"),
                ("left", "centre", "right"),
                ("bottom left", "bottom", "bottom right"))
"""Names of the 3 x 3 regions, row by row (v down, u right: the image as it is shown)."""


def coverage_counts(uv, width: int, height: int, cell_px: int = 32) -> np.ndarray:
    """Where markers were seen in an image: counts per ``cell_px`` square cell.

    Parameters
    ----------
    uv : (..., 2) float64
        Marker pixels (OpenCV convention); NaN rows are ignored, and so are points outside
        ``[-0.5, width - 0.5) x [-0.5, height - 0.5)``.
    width, height : int
        Image size in pixels.
    cell_px : int
        Cell side in pixels.

    Returns
    -------
    (ceil(height / cell_px), ceil(width / cell_px)) int64
        Row = v cell, column = u cell.
    """
    cell_px = check_int(cell_px, "cell_px", ge=1)
    width, height = check_int(width, "width", ge=1), check_int(height, "height", ge=1)
    rows, cols = -(-height // cell_px), -(-width // cell_px)
    u, v = _inside(uv, width, height)
    col = np.floor((u + 0.5) / cell_px).astype(np.int64)
    row = np.floor((v + 0.5) / cell_px).astype(np.int64)
    return np.bincount(row * cols + col, minlength=rows * cols).astype(np.int64).reshape(rows, cols)


def _inside(uv, width: int, height: int) -> tuple:
    """``(u, v)``: the 1-D pixel columns of the (..., 2) points ``uv`` that lie in
    ``[-0.5, width - 0.5) x [-0.5, height - 0.5)`` (NaN and infinite ones do not), a column at
    a time (faster than selecting rows of the (n, 2) points)."""
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    u, v = p[:, 0], p[:, 1]
    keep = (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)  # False for NaN
    return u[keep], v[keep]


@dataclass(frozen=True, eq=False)
class ImageCoverage:
    """How much of one image the wand covered.

    Attributes
    ----------
    covered_pct : float
        Percentage of cells holding at least one marker.
    region_pct : (3, 3) float64
        Per region of :data:`REGION_NAMES`, the percentage of its parts holding a marker
        (:func:`image_coverage`).
    missing : tuple of str
        Regions whose ``region_pct`` is below the threshold :func:`image_coverage` was given,
        in :data:`REGION_NAMES` order: where to wave next.
    cell_px : int
        Cell side the percentages were counted with.
    """

    covered_pct: float
    region_pct: np.ndarray
    missing: tuple
    cell_px: int

    def to_dict(self) -> dict:
        """JSON-ready: ``covered_pct``, ``regions`` (name -> percentage), ``missing``, ``cell_px``."""
        regions = {REGION_NAMES[i][j]: round(float(self.region_pct[i, j]), 1) for i in range(3) for j in range(3)}
        return {"covered_pct": round(float(self.covered_pct), 1), "regions": regions, "missing": list(self.missing),
                "cell_px": int(self.cell_px)}


def image_coverage(uv, width: int, height: int, cell_px: int = 32, min_region_pct: float = 25.0,
                   region_split: int = 4) -> ImageCoverage:
    """Coverage of one image by the markers ``uv`` (see :func:`coverage_counts`), by region.

    ``covered_pct`` counts ``cell_px`` cells. The regions are judged on a grid independent of the
    image's size: each of the nine regions is split into ``region_split x region_split`` parts,
    and ``region_pct`` is the percentage of its parts holding a marker. A region is *missing*
    when that is below ``min_region_pct``: with the defaults, when the wand reached fewer than 4
    of its 16 parts (a corner it only grazed, whose distortion is then extrapolated).
    """
    min_region_pct = check_number(min_region_pct, "min_region_pct", ge=0, le=100)
    region_split = check_int(region_split, "region_split", ge=1)
    counts = coverage_counts(uv, width, height, cell_px)
    n = 3 * region_split
    u, v = _inside(uv, width, height)
    col = np.minimum(((u + 0.5) * n / width).astype(np.int64), n - 1)
    row = np.minimum(((v + 0.5) * n / height).astype(np.int64), n - 1)
    parts = np.zeros((n, n), bool)
    parts[row, col] = True
    pct = 100.0 * parts.reshape(3, region_split, 3, region_split).mean(axis=(1, 3))
    missing = tuple(REGION_NAMES[i][j] for i in range(3) for j in range(3) if pct[i, j] < min_region_pct)
    pct.setflags(write=False)
    return ImageCoverage(float(100.0 * np.count_nonzero(counts) / counts.size), pct, missing, cell_px)
