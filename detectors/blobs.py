"""Bright blobs in one IR frame, with sub-pixel centres.

:func:`detect_blobs` turns a grey or colour image into an ``(n, 4)`` float64 array of blobs,
columns :data:`BLOB_COLUMNS` = ``u, v, area, peak``:

1. **Grey.** A colour image ``(h, w, 3)`` (BGR, as ``cv2.imread`` gives it) is converted to grey
   once, in :func:`to_grey`; every later number (threshold, peak) is in that grey image's DN.
2. **Threshold.** Unless :attr:`BlobConfig.threshold` fixes it, the threshold is
   ``background + k max(sigma, q)`` for an integer image and ``background + max(k sigma,
   f (max - background))`` for a float one, from a sparse sample of the frame (every 8th pixel
   of every 8th row): ``background`` its median, ``sigma`` = (median - 25th percentile) /
   0.6745 (a robust noise level from the lower half, which bright blobs do not reach unless
   they cover half the frame; vignetting adds to it), ``k`` = :attr:`BlobConfig.threshold_sigmas`,
   ``q`` = 1 DN (the quantisation step: a noise-free 8-bit frame still gets a margin over the
   rounding of its background) and ``f`` = :attr:`BlobConfig.min_contrast_fraction` (a
   noise-free float image gets a margin too). A pixel belongs to a blob when it is strictly
   above the threshold, so a constant image (all black, all saturated) has no blobs.
3. **Candidates.** One pass over the frame takes the maximum of every 8 rows (one reduction of
   the frame viewed as ``(h / 8, 8, w)``); thresholding that and reading each 8 bytes as one
   word gives a map of the 8 x 8 pixel blocks holding a pixel above the threshold (1/64 of the
   pixels). Its connected components group the blocks, and only a small region of interest
   around each group is looked at again (a large one holding a blob certainly over
   ``max_area_px``, a lamp, is cut down to the regions around its other blobs by outer
   contours first).
4. **Blobs.** The regions of interest are copied side by side into a mosaic, which is
   thresholded and labelled at once: the 8-connected components of the threshold mask are the
   blobs. ``area`` is the number of their pixels above the threshold, ``peak`` the largest grey
   value among them. Filters: area, peak, blobs touching the image border, and circularity
   (:attr:`BlobConfig.min_circularity`, from the moments of step 5).
5. **Centre.** The blob's mask is grown by :attr:`BlobConfig.grow_px` pixels (a disk), less the
   pixels of other components, so that the faint skirt of the point-spread function below the
   threshold counts; the centre is the centroid of ``grey - local background`` over that grown
   region. The local background is the mean of the pixels within ``grow_px + 2`` px of the
   blob's bounding box (its box) that are farther than ``grow_px`` from it and farther than
   ``grow_px + 1`` from any other thresholded pixel in the box's rows (the frame's background
   if none is left). A handful of whole-mosaic operations and two matrix products give every
   blob's sums at once (:func:`_measure_blobs`). Integer (u, v) are pixel centres (OpenCV
   convention), u = column, v = row.

The intensity-weighted centroid of a blob that is symmetric about its centre is unbiased as long
as the region it is taken over is symmetric too; growing the thresholded mask makes the region's
edge fall where the blob's light is nearly zero, so that the noise-driven, asymmetric edge of the
thresholded mask hardly moves the centre. Measured on renders in ``tests/detectors/test_blobs.py``.

References
----------
.. [1] M. R. Shortis, T. A. Clarke, T. Short, "A comparison of some techniques for the subpixel
   location of discrete target images", Proc. SPIE 2350, 1994 (centroid vs. thresholded and
   squared-weight centroids).
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["BLOB_COLUMNS", "BlobConfig", "auto_threshold", "detect_blobs", "to_grey"]

BLOB_COLUMNS = ("u", "v", "area", "peak")
"""Columns of :func:`detect_blobs`'s array: centre (px), thresholded area (px), peak (grey DN)."""

_BLOCK_SHIFT = 3
"""Candidate pixels are grouped in blocks of ``2 ** _BLOCK_SHIFT`` = 8 pixels a side."""
_BIG_ROI_PX = 4096
"""Regions of interest larger than this (px) are first checked for an over-sized blob (:func:`_split_oversized`)."""
_SAMPLE_STEP = 8
"""The automatic threshold samples every 8th pixel of every 8th row."""


def _number(value, name: str, low: float | None = None, strict: bool = False, allow_none: bool = False):
    if value is None and allow_none:
        return None
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)) \
        and math.isfinite(float(value))
    if ok and low is not None:
        ok = float(value) > low if strict else float(value) >= low
    if not ok:
        what = "a finite number" if low is None else f"a finite number {'>' if strict else '>='} {low:g}"
        raise ValueError(f"{name} = {value!r}: must be {what}{' or None' if allow_none else ''}")
    return float(value)


@dataclass(frozen=True)
class BlobConfig:
    """Settings of :func:`detect_blobs`; every value is in the grey image's units.

    Attributes
    ----------
    threshold : float or None
        Grey level (DN) a pixel must exceed to belong to a blob; ``None`` (default) = automatic
        per frame (module docstring, step 2).
    threshold_sigmas : float
        ``k``: the automatic threshold lies ``k`` robust noise sigmas above the background
        (> 0), default 6. At 6 sigma a 1024 x 768 frame of Gaussian noise has about 0.001 false
        pixels, and a single one is dropped by ``min_area_px``.
    min_contrast_fraction : float
        Floor of the automatic threshold above the background as a fraction of the frame's
        range ``max - background``, in [0, 1), default 0.02 (only matters for a noise-free image).
    min_area_px : float
        Smallest blob kept, in thresholded pixels (>= 1), default 3: drops hot pixels and noise
        specks; a marker of radius 1 px at 100 DN with a 0.7 px PSF has 13 pixels above the
        automatic threshold of a noise-free 8-bit frame (12 DN over a 6 DN background).
    max_area_px : float
        Largest blob kept, in thresholded pixels (>= ``min_area_px``), default 5000 (a disk of
        radius 40 px): larger ones are lamps, windows or near cameras' rings, not markers
        (a marker that near a camera is better left out anyway).
    min_circularity : float
        Smallest circularity kept, in [0, 1], default 0.5. Circularity is
        ``sqrt(lambda_min / lambda_max)`` of the blob's intensity-weighted second moments (the
        eigenvalues of their covariance over the region the centre is taken over, each pixel
        counted as a unit square, which adds 1/12 px^2 to both): 1 for a
        round blob or ring, about ``b / a`` for an ellipse (rounder for a small one, whose PSF
        adds to both axes), 0.45 for two equal touching disks, near 0 for a streak, and 0 when
        ``lambda_max <= 0`` (a grown skirt darker than the local background gives some pixels
        negative weights). Unlike ``4 pi area / perimeter^2`` it stays meaningful for blobs of a
        few pixels.
    min_peak : float
        Smallest peak (largest grey value of the blob, DN) kept, default 0 (no filter beyond the
        threshold).
    grow_px : int
        The thresholded mask is grown by a disk of this radius (px, in [0, 50]) before the
        weighted centroid, default 1. Measured on ci-small / stress renders (40 frames, seed 2):
        centroid RMS 0.013 / 0.047 px with 0, 0.011 / 0.040 with 1, 0.014 / 0.048 with 2 and
        0.018 / 0.058 with 3: one pixel takes in the PSF's skirt, more adds only noise.
    drop_border_blobs : bool
        Drop blobs whose thresholded mask touches the image border (their centre is biased
        towards the inside), default true.
    """

    threshold: float | None = None
    threshold_sigmas: float = 6.0
    min_contrast_fraction: float = 0.02
    min_area_px: float = 3.0
    max_area_px: float = 5000.0
    min_circularity: float = 0.5
    min_peak: float = 0.0
    grow_px: int = 1
    drop_border_blobs: bool = True

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "threshold", _number(self.threshold, "threshold", allow_none=True))
        set_(self, "threshold_sigmas", _number(self.threshold_sigmas, "threshold_sigmas", 0.0, strict=True))
        f = _number(self.min_contrast_fraction, "min_contrast_fraction", 0.0)
        if f >= 1.0:
            raise ValueError(f"min_contrast_fraction = {self.min_contrast_fraction!r}: must be in [0, 1)")
        set_(self, "min_contrast_fraction", f)
        set_(self, "min_area_px", _number(self.min_area_px, "min_area_px", 1.0))
        set_(self, "max_area_px", _number(self.max_area_px, "max_area_px", 1.0))
        if self.max_area_px < self.min_area_px:
            raise ValueError(f"max_area_px = {self.max_area_px!r}: must be >= min_area_px = {self.min_area_px!r}")
        c = _number(self.min_circularity, "min_circularity", 0.0)
        if c > 1.0:
            raise ValueError(f"min_circularity = {self.min_circularity!r}: must be in [0, 1]")
        set_(self, "min_circularity", c)
        set_(self, "min_peak", _number(self.min_peak, "min_peak"))
        g = self.grow_px
        if not isinstance(g, (int, np.integer)) or isinstance(g, (bool, np.bool_)) or g < 0 or g > 50:
            raise ValueError(f"grow_px = {g!r}: must be an integer in [0, 50]")
        set_(self, "grow_px", int(g))
        if not isinstance(self.drop_border_blobs, (bool, np.bool_)):
            raise ValueError(f"drop_border_blobs = {self.drop_border_blobs!r}: must be true or false")  # noqa: TRY004
        set_(self, "drop_border_blobs", bool(self.drop_border_blobs))


_DEFAULT_CONFIG = BlobConfig()


def to_grey(image) -> np.ndarray:
    """Validate an image and return it as a 2-D grey array (uint8, uint16 or float32).

    Parameters
    ----------
    image : (h, w) or (h, w, 1) or (h, w, 3) array_like
        Grey, or colour in BGR order (``cv2.imread``); any integer or float dtype but bool.
        uint8 and uint16 are kept (a view where possible); other integers and floats become
        float32. Colour becomes ``0.299 R + 0.587 G + 0.114 B`` (``cv2.COLOR_BGR2GRAY``).

    Returns
    -------
    (h, w) ndarray

    Raises
    ------
    ValueError
        Wrong number of dimensions or channels, an empty image, a bool or non-numeric dtype, or
        non-finite values; the message gives the shape and dtype received.
    """
    if type(image) is np.ndarray and image.ndim == 2 and image.dtype in (np.uint8, np.uint16) and image.size:
        return image  # the common case, checked in full below
    a = np.asarray(image)
    what = f"shape {a.shape}, dtype {a.dtype}"
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"image must be an integer or float array (not bool), got {what}")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"image must be grey (h, w) or colour (h, w, 3), got {what}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"image is empty: got {what}")
    if a.dtype not in (np.uint8, np.uint16, np.float32):
        a = a.astype(np.float32)
    if a.dtype == np.float32:
        lo, hi = float(a.min()), float(a.max())  # min and max propagate NaN
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"image has non-finite values (NaN or inf): got {what}")
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY)
    return a


def _quartiles_uint8(sample: np.ndarray) -> tuple[float, float]:
    """25th and 50th percentiles of uint8 values, each value spread evenly over [k - 0.5, k + 0.5]
    (the histogram's cumulative counts interpolated linearly)."""
    hist = cv2.calcHist([sample], [0], None, [256], [0, 256])
    cdf = cv2.integral(hist)[1].tolist()  # 257 cumulative counts, from 0
    out = []
    for q in (0.25, 0.5):
        target = q * cdf[-1]
        k = bisect.bisect_right(cdf, target) - 1
        out.append(k - 0.5 + (target - cdf[k]) / (cdf[k + 1] - cdf[k]))
    return out[0], out[1]


def auto_threshold(grey: np.ndarray, config: BlobConfig = _DEFAULT_CONFIG) -> tuple[float, float]:
    """The automatic threshold of a grey frame and its background level (module docstring, step 2).

    Parameters
    ----------
    grey : (h, w) uint8, uint16 or float32
        As returned by :func:`to_grey`.
    config : BlobConfig
        ``threshold_sigmas`` and ``min_contrast_fraction`` are used.

    Returns
    -------
    threshold, background : float
        Grey levels (DN).
    """
    sample = grey[::_SAMPLE_STEP, ::_SAMPLE_STEP]
    if sample.size < 16:
        sample = grey
    if grey.dtype == np.uint8:
        q25, background = _quartiles_uint8(np.ascontiguousarray(sample))
    else:
        q25, background = (float(x) for x in np.percentile(sample, [25.0, 50.0]))
    sigma = max(background - q25, 0.0) / 0.6745  # the lower half only: blobs may fill the upper quarter
    k = config.threshold_sigmas
    if grey.dtype == np.float32:
        margin = max(k * sigma, config.min_contrast_fraction * max(float(grey.max()) - background, 0.0))
    else:
        margin = k * max(sigma, 1.0)
    return background + margin, background


@functools.lru_cache(maxsize=16)
def _disk_kernel(radius: int) -> np.ndarray:
    """A disk structuring element of the given radius (px)."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def detect_blobs(image, config: BlobConfig | None = None) -> np.ndarray:
    """Bright blobs of one frame with sub-pixel centres (module docstring for the method).

    Parameters
    ----------
    image : (h, w) or (h, w, 3) array_like
        Grey or BGR colour frame, uint8, uint16 or float (any integer or float dtype but bool).
    config : BlobConfig, optional
        Threshold and filters; default ``BlobConfig()``.

    Returns
    -------
    (n, 4) float64
        One row per blob, columns :data:`BLOB_COLUMNS`: ``u, v`` the centre (px; OpenCV
        convention, u = column, v = row, integers at pixel centres), ``area`` the number of
        pixels above the threshold, ``peak`` the largest grey value of those (DN). Sorted by
        ``v`` then ``u``. ``(0, 4)`` when there are none.

    Raises
    ------
    ValueError
        Bad image (see :func:`to_grey`) or a config that is not a :class:`BlobConfig`.

    References
    ----------
    .. [1] M. R. Shortis, T. A. Clarke, T. Short, "A comparison of some techniques for the
       subpixel location of discrete target images", Proc. SPIE 2350, 1994.
    """
    if config is None:
        config = _DEFAULT_CONFIG
    elif not isinstance(config, BlobConfig):
        raise ValueError(f"config must be a BlobConfig, got {type(config).__name__}")
    grey = to_grey(image)
    if not grey.flags.c_contiguous:
        grey = np.ascontiguousarray(grey)
    threshold, background = auto_threshold(grey, config)
    if config.threshold is not None:
        threshold = config.threshold
    rois = [r for roi in _candidate_regions(grey, threshold, config.grow_px + 3)
            for r in ((roi,) if (roi[2] - roi[0]) * (roi[3] - roi[1]) <= _BIG_ROI_PX
                      else _split_oversized(grey, threshold, roi, config))]
    if not rois:
        return np.empty((0, 4))
    mosaic, mask, labels, regions, per_roi, blobs, clipped = _label_regions(grey, threshold, rois, config)
    if not blobs:
        return np.empty((0, 4))
    out = _measure_blobs(mosaic, mask, labels, regions, per_roi, blobs, background, config, clipped)
    out.sort(key=lambda row: (row[1], row[0]))
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def _threshold_mask(grey: np.ndarray, threshold: float) -> np.ndarray:
    """uint8 mask, 1 where ``grey > threshold`` and 0 elsewhere."""
    if grey.dtype == np.uint8:
        if threshold >= 255:
            return np.zeros(grey.shape, np.uint8)
        # for integers, grey > t  <=>  grey > floor(t)
        return cv2.threshold(grey, math.floor(threshold), 1, cv2.THRESH_BINARY)[1]
    return (grey > (math.floor(threshold) if grey.dtype == np.uint16 else np.float32(threshold))).view(np.uint8)


def _components(mask: np.ndarray):
    """``cv2.connectedComponentsWithStats`` (8-connected): ``labels`` and ``stats`` as a list of
    ``[left, top, width, height, area]``, row 0 the background; 16-bit labels where they fit
    (three times faster than 32-bit ones)."""
    h, w = mask.shape
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) < 65535 else cv2.CV_32S
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    return labels, stats.tolist()


def _candidate_regions(grey: np.ndarray, threshold: float, margin: int) -> list:
    """Regions of interest ``[(x0, y0, x1, y1), ...]`` (pixels ``[x0, x1) x [y0, y1)``) around the
    pixels above ``threshold`` (module docstring, step 3), ``margin`` px added on each side and
    clipped to the image; empty when no pixel is above the threshold."""
    h, w = grey.shape
    b = 1 << _BLOCK_SHIFT
    hp, wp = -(-h // b) * b, -(-w // b) * b
    if (hp, wp) != (h, w):  # pad with the image's minimum, which is never above a threshold that matters
        low = min(float(grey.min()), threshold)
        grey = cv2.copyMakeBorder(grey, 0, hp - h, 0, wp - w, cv2.BORDER_CONSTANT, value=low)
    rows = np.maximum.reduce(grey.reshape(hp // b, b, wp), axis=1)  # the maximum of every 8 rows
    blocks = (_threshold_mask(rows, threshold).view(np.uint64) != 0).view(np.uint8)
    _, stats = _components(blocks)
    return [(max(x * b - margin, 0), max(y * b - margin, 0), min((x + bw) * b + margin, w),
             min((y + bh) * b + margin, h)) for x, y, bw, bh, _ in stats[1:]]


def _split_oversized(grey: np.ndarray, threshold: float, roi: tuple, config: BlobConfig) -> list:
    """``[roi]``, or for a large region holding a blob that is certainly larger than
    ``max_area_px`` (a lamp, a near camera's ring) the small regions around its other
    components: outer contours are much cheaper than labelling a large region. In those small
    regions the large blob's pixels are a piece touching their edge, never measured but still
    occupied (neither background nor part of a blob's region)."""
    x0, y0, x1, y1 = roi
    if (x1 - x0) * (y1 - y0) <= _BIG_ROI_PX:
        return [roi]
    m = _threshold_mask(grey[y0:y1, x0:x1], threshold)
    if cv2.countNonZero(m) <= config.max_area_px:
        return [roi]
    contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    outer, holes = [], {}
    for k, (_, _, _, parent) in enumerate(hierarchy[0].tolist()):
        if parent < 0:
            outer.append(k)
        else:
            holes.setdefault(parent, []).append(k)
    # pixels of a component >= area inside its outer contour - area inside its holes - number
    # of holes (Pick's theorem; the contours run through pixel centres)
    area = cv2.contourArea
    net = [area(contours[i]) - (sum(area(contours[k]) for k in holes.get(i, ())) + len(holes.get(i, ())))
           for i in outer]
    if not any(a > config.max_area_px for a in net):
        return [roi]
    margin = config.grow_px + 3
    out = []
    for i, a in zip(outer, net):
        if a > config.max_area_px:
            continue
        bx, by, bw, bh = cv2.boundingRect(contours[i])
        out.append((x0 + max(bx - margin, 0), y0 + max(by - margin, 0), x0 + min(bx + bw + margin, x1 - x0),
                    y0 + min(by + bh + margin, y1 - y0)))
    return out


def _label_regions(grey: np.ndarray, threshold: float, rois: list, config: BlobConfig):
    """Step 4 (module docstring): the regions of interest copied side by side into a mosaic,
    ``grow_px + 2`` empty columns apart (so that no dilation reaches the next region),
    thresholded and labelled at once.

    Returns the mosaic, its threshold mask, its labels, each region's first mosaic column,
    width and height, the number of components in each region, the blobs kept, ``[label, a0,
    b0, a1, b1, x0, y0, area, roi]`` (the blob's bounding box grown by ``grow_px + 2`` and
    clipped to its region, ``[a0, a1) x [b0, b1)`` in mosaic pixels, its region's first image
    column and row, its area and its region's index), and whether a blob's grown region would
    reach past its region's edge: the image's, or that of another blob's region in whose margin
    it lies (then it ends there too).

    Each region holds its own blobs whole, at least ``grow_px + 3`` px from its edges (except
    where an edge is the image's), so a component touching another edge of its region is a
    piece of a blob that lies whole in an overlapping region, and a blob lying whole in two
    regions is measured once, in the first.
    """
    h_img, w_img = grey.shape
    gap = config.grow_px + 2
    regions, o, hm = [], 0, 0
    for x0, y0, x1, y1 in rois:
        regions.append((o, x1 - x0, y1 - y0))
        o += x1 - x0 + gap
        hm = max(hm, y1 - y0)
    mosaic = np.zeros((hm, o - gap), grey.dtype)
    for (x0, y0, x1, y1), (o, w, h) in zip(rois, regions):
        mosaic[:h, o:o + w] = grey[y0:y1, x0:x1]
    mask = _threshold_mask(mosaic, threshold)
    if grey.dtype == np.float32 or threshold < 0:  # zero can be above the threshold
        inside = np.zeros(mosaic.shape, np.uint8)
        for o, w, h in regions:
            inside[:h, o:o + w] = 1
        mask &= inside
    labels, stats = _components(mask)
    lefts = [o for o, _, _ in regions]
    lo, hi, pad, grow, drop_border = config.min_area_px, config.max_area_px, gap, config.grow_px, \
        config.drop_border_blobs
    blobs, first, per_roi, clipped, bisect_right = [], {}, [0] * len(rois), False, bisect.bisect_right
    for i, (left, top, cw, ch, area) in enumerate(stats[1:], 1):
        r = bisect_right(lefts, left) - 1
        per_roi[r] += 1
        if not lo <= area <= hi:
            continue
        x0, y0, x1, y1 = rois[r]
        o = lefts[r]
        gx, gy = left - o + x0, top + y0
        if (gx == x0 and x0 > 0) or (gy == y0 and y0 > 0) or (gx + cw == x1 and x1 < w_img) \
                or (gy + ch == y1 and y1 < h_img):
            continue  # a piece of a blob that lies whole in another region
        if drop_border and (gx == 0 or gy == 0 or gx + cw == w_img or gy + ch == h_img):
            continue
        blob = [i, max(left - pad, o), max(top - pad, 0), min(left + cw + pad, o + x1 - x0),
                min(top + ch + pad, y1 - y0), x0, y0, area, r]
        key = (gx, gy, cw, ch, area)
        k = first.get(key)
        if k is None:
            first[key] = len(blobs)
            blobs.append(blob)
        elif r < blobs[k][8]:  # whole in two overlapping regions: measured in the first
            blobs[k] = blob
        else:
            continue
        clipped = clipped or min(gx - x0, gy - y0, x1 - gx - cw, y1 - gy - ch) < grow
    return mosaic, mask, labels, regions, per_roi, blobs, clipped


@functools.lru_cache(maxsize=64)
def _powers(n: int) -> np.ndarray:
    """``(3, n)`` float64: ``1, k, k^2`` for ``k = 0 .. n - 1``."""
    k = np.arange(n, dtype=np.float64)
    return np.stack([np.ones(n), k, k * k])


def _measure_blobs(mosaic: np.ndarray, mask: np.ndarray, labels: np.ndarray, regions: list, per_roi: list,
                   blobs: list, background: float, config: BlobConfig, clipped: bool) -> list:
    """Step 5 (module docstring): rows ``(u, v, area, peak)`` of the ``blobs`` of
    :func:`_label_regions` that pass the peak and circularity filters, in their order.

    In the blob's box, the region is its mask grown by a disk of ``grow_px``, less the pixels
    of other components; the background pixels are those farther than ``grow_px`` from the
    blob and farther than ``grow_px + 1`` from every other component in the box's rows. The
    moments of ``grey - background`` over the region are those of ``grey`` less ``background``
    times those of the region's indicator. ``regions`` gives each region of interest's first
    column, width and height in the mosaic, ``per_roi`` its number of components; ``clipped``,
    whether a region must be cut at its edge (the mosaic's padding and gaps are no pixels).

    Every blob is measured in a band of columns that holds no other blob: a blob alone in its
    region of interest (the common case) in that region's columns, one that shares it in a copy
    of its box's rows of the region appended to the mosaic (moved up to row 0, so that ``y``
    counts from the box's top). So one dilation gives every region, two matrix products the
    sums over each band of ``grey`` and ``1`` over the region times ``1, y, y^2`` (down a
    column) and ``1, x, x^2`` (across the band's columns, from its first), and an integral
    image the sum of ``grey`` over each box. A lone blob's background pixels are the box's
    pixels outside the region; a crowded one's, those outside the region and the others' pixels
    grown by ``grow_px + 1`` (two more integral images, over the copies).
    """
    grow = config.grow_px
    gap = grow + 2
    hm, wm = mosaic.shape
    n = len(blobs)
    extra = w_max = 0
    for b in blobs:
        w = regions[b[8]][1]
        w_max = max(w_max, w)
        if per_roi[b[8]] > 1:
            extra += w + gap
    wx = wm + extra
    weights = np.zeros((3 * n, wx))
    ramp = _powers(w_max)
    if extra:  # copies of the crowded blobs' box rows, appended
        grey = np.zeros((hm, wx), mosaic.dtype)
        own8 = np.zeros((hm, wx), np.uint8)  # each band's blob (the mask, in the regions of lone blobs)
        other = np.zeros((hm, extra), np.uint8)  # the other components' pixels, in the copies
        grey[:, :wm], own8[:, :wm] = mosaic, mask
    else:  # each blob is the only component of its region
        grey, own8 = mosaic, mask
    boxes, o = [], wm + gap  # per blob: its band [s, e), its box in the band, its offset to the image
    for j, (i, a0, b0, a1, b1, x0, y0, area, r) in enumerate(blobs):
        left, w, _ = regions[r]
        if per_roi[r] > 1:
            h = b1 - b0
            grey[:h, o:o + w] = mosaic[b0:b1, left:left + w]
            own = own8[:h, o:o + w]
            np.equal(labels[b0:b1, left:left + w], i, out=own.view(bool))
            np.subtract(mask[b0:b1, left:left + w], own, out=other[:h, o - wm:o - wm + w])
            boxes.append((o, o + w, a0 - left + o, 0, a1 - left + o, h, x0, b0 + y0, area, True))
            s = o
            o += w + gap
        else:
            boxes.append((left, left + w, a0, b0, a1, b1, x0, y0, area, False))
            s = left
        weights[j::n, s:s + w] = ramp[:, :w]
    region = cv2.dilate(own8, _disk_kernel(grow)) if grow else own8.copy()
    if clipped:  # a region ends at its region of interest's edge: the mosaic's padding is no pixel
        inside = np.zeros(grey.shape, np.uint8)
        for left, w, h in regions:
            inside[:h, left:left + w] = 1
        for s, e, _, _, _, h, _, _, _, crowded in boxes:
            if crowded:
                inside[:h, s:e] = 1
        region &= inside
    integer = grey.dtype != np.float32
    sdepth = cv2.CV_32S if grey.dtype == np.uint8 and 255 * grey.size < 2 ** 31 else cv2.CV_64F  # exact sums
    g_sum = cv2.integral(grey, sdepth=sdepth)
    if extra:  # in the copies, the region less the others' pixels, and the pixels that are not background
        copies = region[:, wm:]
        occupied = cv2.dilate(other, _disk_kernel(grow + 1)) | copies
        np.greater(copies, other, out=copies.view(bool))
        n_occ_sum = cv2.integral(occupied)
        g_occ_sum = cv2.integral(grey[:, wm:] * occupied, sdepth=sdepth)
    # sums over each band of grey and 1 over the region, times 1, y, y^2 and 1, x, x^2
    gr = grey * region
    planes = np.empty((2, hm, wx))
    planes[0], planes[1] = gr, region
    g, one = (_powers(hm) @ planes @ weights.T).tolist()  # [plane][y power][x power * n + blob]
    # a band's brightest pixel in the region is one of its blob's own
    col_max = (gr if integer else np.where(region, grey, -np.inf)).max(axis=0).tolist()
    g0, g1, g2 = g
    o0, o1, o2 = one
    lo_c, lo_p = config.min_circularity, config.min_peak
    out = []
    for j, (s, e, a0, b0, a1, b1, dx, dy, area, crowded) in enumerate(boxes):
        peak = max(col_max[s:e])
        if peak < lo_p:
            continue
        g_far = g_sum.item(b1, a1) - g_sum.item(b0, a1) - g_sum.item(b1, a0) + g_sum.item(b0, a0)
        if crowded:
            a0, a1 = a0 - wm, a1 - wm
            n_far = (a1 - a0) * (b1 - b0) - (n_occ_sum.item(b1, a1) - n_occ_sum.item(b0, a1)
                                             - n_occ_sum.item(b1, a0) + n_occ_sum.item(b0, a0))
            g_far -= g_occ_sum.item(b1, a1) - g_occ_sum.item(b0, a1) - g_occ_sum.item(b1, a0) + g_occ_sum.item(b0, a0)
        else:  # the region lies in the box and holds all of the box that is not background
            n_far = (a1 - a0) * (b1 - b0) - int(o0[j])
            g_far -= g0[j]
        bg = g_far / n_far if n_far else background
        m00 = g0[j] - bg * o0[j]
        if not m00 > 0:
            continue
        xc, yc = (g0[n + j] - bg * o0[n + j]) / m00, (g1[j] - bg * o1[j]) / m00
        va = (g0[2 * n + j] - bg * o0[2 * n + j]) / m00 - xc * xc
        vb = (g1[n + j] - bg * o1[n + j]) / m00 - xc * yc
        vc = (g2[j] - bg * o2[j]) / m00 - yc * yc
        # circularity: minor / major axis of the intensity-weighted second moments
        half_diff = math.sqrt(0.25 * (va - vc) ** 2 + vb * vb)
        mean = 0.5 * (va + vc) + 1.0 / 12.0  # each pixel a unit square
        major = mean + half_diff  # 0 or less for a skirt darker than the background: circularity 0
        if (math.sqrt(max(mean - half_diff, 0.0) / major) if major > 0.0 else 0.0) < lo_c:
            continue
        out.append((xc + dx, yc + dy, float(area), float(peak)))
    return out
