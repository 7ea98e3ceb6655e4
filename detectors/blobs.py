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
3. **Candidates.** One pass over the frame takes the maximum of every 8 rows; thresholding that
   and reading each 8 bytes as one word gives a map of the 8 x 8 pixel blocks holding a pixel
   above the threshold (1/64 of the pixels). The outer contours of that map group the blocks,
   and only a small region of interest around each group is looked at again.
4. **Blobs.** In each region of interest the 8-connected components of the threshold mask are
   the blobs. ``area`` is the number of their pixels above the threshold, ``peak`` the largest
   grey value among them. Filters: area, peak, blobs touching the image border, and
   circularity (:attr:`BlobConfig.min_circularity`, from the moments of step 5).
5. **Centre.** The blob's mask is grown by :attr:`BlobConfig.grow_px` pixels (a disk), so that
   the faint skirt of the point-spread function below the threshold counts; the centre is the
   centroid of ``grey - local background`` over that grown region. The local background is the
   mean of the pixels within ``grow_px + 2`` px of the blob's bounding box that are farther than
   ``grow_px`` from it, or farther than ``grow_px + 1`` from any thresholded pixel when another
   blob is that near (the frame's background if none is left). Integer (u, v) are pixel
   centres (OpenCV convention), u = column, v = row.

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
"""Regions of interest larger than this (px) are first checked for a single over-sized blob."""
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
        adds to both axes), 0.45 for two equal touching disks, near 0 for a streak. Unlike
        ``4 pi area / perimeter^2`` it stays meaningful for blobs of a few pixels.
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
            raise ValueError(f"drop_border_blobs = {self.drop_border_blobs!r}: must be true or false")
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


_EDGES_UINT8 = np.arange(257, dtype=np.float64) - 0.5
_QUARTILES = np.array([0.25, 0.5, 0.75])


def _quartiles_uint8(sample: np.ndarray) -> np.ndarray:
    """25th, 50th, 75th percentiles of uint8 values, each value spread evenly over [k - 0.5, k + 0.5]."""
    hist = cv2.calcHist([sample], [0], None, [256], [0, 256]).ravel()
    cdf = np.concatenate([[0.0], np.cumsum(hist, dtype=np.float64)])
    return np.interp(_QUARTILES * cdf[-1], cdf, _EDGES_UINT8)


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
        q25, background = (float(x) for x in _quartiles_uint8(np.ascontiguousarray(sample))[:2])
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
    threshold, background = auto_threshold(grey, config)
    if config.threshold is not None:
        threshold = config.threshold
    rows, seen = [], set()
    for roi in _candidate_regions(grey, threshold, config.grow_px + 3):
        rows += _roi_blobs(grey, threshold, roi, background, config, seen)
    if not rows:
        return np.empty((0, 4))
    out = np.array(rows, dtype=np.float64)
    return out[np.lexsort((out[:, 0], out[:, 1]))]


def _threshold_mask(grey: np.ndarray, threshold: float) -> np.ndarray:
    """uint8 mask, 1 where ``grey > threshold`` and 0 elsewhere."""
    if grey.dtype == np.uint8:
        if threshold >= 255:
            return np.zeros(grey.shape, np.uint8)
        # for integers, grey > t  <=>  grey > floor(t)
        return cv2.threshold(grey, math.floor(threshold), 1, cv2.THRESH_BINARY)[1]
    return (grey > (math.floor(threshold) if grey.dtype == np.uint16 else np.float32(threshold))).view(np.uint8)


def _components(mask: np.ndarray):
    """``cv2.connectedComponentsWithStats`` (8-connected), with 16-bit labels where they fit
    (three times faster than 32-bit ones here)."""
    h, w = mask.shape
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) < 65535 else cv2.CV_32S
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    return n, labels, stats


def _candidate_regions(grey: np.ndarray, threshold: float, margin: int) -> list:
    """Regions of interest ``[x0, y0, x1, y1]`` (pixels ``[x0, x1) x [y0, y1)``) around the
    pixels above ``threshold`` (module docstring, step 3), ``margin`` px added on each side and
    clipped to the image; empty when no pixel is above the threshold."""
    h, w = grey.shape
    b = 1 << _BLOCK_SHIFT
    hp, wp = -(-h // b) * b, -(-w // b) * b
    if (hp, wp) != (h, w):  # pad with the image's minimum, which is never above a threshold that matters
        low = min(float(grey.min()), threshold)
        grey = cv2.copyMakeBorder(grey, 0, hp - h, 0, wp - w, cv2.BORDER_CONSTANT, value=low)
    rows = np.ascontiguousarray(grey).reshape(hp // b, b, wp).max(axis=1)
    blocks = (_threshold_mask(rows, threshold).view(np.uint64) != 0).view(np.uint8)
    contours, _ = cv2.findContours(blocks, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        bx, by, bw, bh = cv2.boundingRect(c)
        out.append((max(bx * b - margin, 0), max(by * b - margin, 0), min((bx + bw) * b + margin, w),
                    min((by + bh) * b + margin, h)))
    return out


def _roi_blobs(grey: np.ndarray, threshold: float, roi: tuple, background: float, config: BlobConfig,
               seen: set) -> list:
    """Rows ``(u, v, area, peak)`` of the blobs of one region of interest ``(x0, y0, x1, y1)``.

    A large region holding more thresholded pixels than ``max_area_px`` is first cleared of the
    blobs that are certainly too large (a lamp, a near camera's ring: outer contours are much
    cheaper than the connected components' statistics of a large region); whatever is left is
    measured in small regions around each remaining blob, the cleared pixels still counting as
    occupied (neither background nor part of a blob's grown region).
    """
    x0, y0, x1, y1 = roi
    m = _threshold_mask(grey[y0:y1, x0:x1], threshold)
    if not (m.size > _BIG_ROI_PX and cv2.countNonZero(m) > config.max_area_px):
        return _measure_blobs(grey, m, None, x0, y0, background, config, seen)
    contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    parent = hierarchy[0, :, 3]
    outer = np.flatnonzero(parent < 0)
    # pixels of a component >= area inside its outer contour - area inside its holes - number
    # of holes (Pick's theorem; the contours run through pixel centres)
    net = np.array([cv2.contourArea(contours[i]) for i in outer])
    for j, i in enumerate(outer):
        holes = np.flatnonzero(parent == i)
        net[j] -= sum(cv2.contourArea(contours[k]) for k in holes) + len(holes)
    too_big = net > config.max_area_px
    if not too_big.any():
        return _measure_blobs(grey, m, None, x0, y0, background, config, seen)
    components = m.copy()
    cv2.drawContours(components, [contours[i] for i in outer[too_big]], -1, 0, thickness=cv2.FILLED)
    margin = config.grow_px + 3
    out = []
    for i in outer[~too_big]:
        bx, by, bw, bh = cv2.boundingRect(contours[i])
        a0, b0 = max(bx - margin, 0), max(by - margin, 0)
        a1, b1 = min(bx + bw + margin, x1 - x0), min(by + bh + margin, y1 - y0)
        out += _measure_blobs(grey, components[b0:b1, a0:a1], m[b0:b1, a0:a1], x0 + a0, y0 + b0, background,
                              config, seen)
    return out


def _measure_blobs(grey: np.ndarray, components: np.ndarray, occupied: np.ndarray | None, x0: int, y0: int,
                   background: float, config: BlobConfig, seen: set) -> list:
    """Rows ``(u, v, area, peak)`` of the blobs (8-connected components of ``components``) of one
    crop whose top-left pixel is ``(x0, y0)`` in the image; ``occupied`` marks every thresholded
    pixel of the crop when some were cleared from ``components`` (None: the same).

    The crop holds its blobs whole, at least ``grow_px + 3`` px from its edges (except where an
    edge is the image's). A component touching another edge is part of a neighbouring region's
    blob and is measured there; a neighbour's blob lying whole in the crop is measured once
    (``seen`` holds the image bounding box and area of every blob measured so far).
    """
    h_img, w_img = grey.shape
    hc, wc = components.shape
    x1, y1 = x0 + wc, y0 + hc
    n, labels, stats = _components(components)
    crowded = n > 2 or occupied is not None
    if occupied is None:
        occupied = components
    grow_kernel, bg_kernel = _disk_kernel(config.grow_px), _disk_kernel(config.grow_px + 1)
    pad = config.grow_px + 2
    out = []
    for i, (left, top, cw, ch, area) in enumerate(stats.tolist()):
        if i == 0 or not config.min_area_px <= area <= config.max_area_px:
            continue
        gx, gy = left + x0, top + y0
        if (left == 0 and x0 > 0) or (top == 0 and y0 > 0) or (gx + cw == x1 and x1 < w_img) \
                or (gy + ch == y1 and y1 < h_img):
            continue  # a piece of a neighbouring region's blob
        if config.drop_border_blobs and (gx == 0 or gy == 0 or gx + cw == w_img or gy + ch == h_img):
            continue
        key = (gx, gy, cw, ch, area)
        if key in seen:
            continue
        seen.add(key)
        a0, b0 = max(left - pad, 0), max(top - pad, 0)
        a1, b1 = min(left + cw + pad, wc), min(top + ch + pad, hc)
        crop = grey[y0 + b0:y0 + b1, x0 + a0:x0 + a1]
        if crowded:
            sub_labels = labels[b0:b1, a0:a1]
            comp = (sub_labels == i).view(np.uint8)
        else:
            comp = components[b0:b1, a0:a1]
        peak = cv2.minMaxLoc(crop, mask=comp)[1]
        if peak < config.min_peak:
            continue
        region = cv2.dilate(comp, grow_kernel)
        if crowded:  # other blobs' pixels stay out of this one's region and of its background
            occ = occupied[b0:b1, a0:a1]
            region[(occ > 0) & (sub_labels != i)] = 0
            far = cv2.compare(cv2.dilate(occ, bg_kernel), 0, cv2.CMP_EQ)
            n_far = cv2.countNonZero(far)
            local_bg = cv2.mean(crop, mask=far)[0] if n_far else background
        else:
            n_far = crop.size - cv2.countNonZero(region)
            local_bg = (cv2.sumElems(crop)[0] - cv2.mean(crop, mask=region)[0] * (crop.size - n_far)) / n_far \
                if n_far else background
        weights = crop.astype(np.float32)
        weights -= np.float32(local_bg)
        weights *= region
        mo = cv2.moments(weights)
        m00 = mo["m00"]
        if not m00 > 0:
            continue
        # circularity: minor / major axis of the intensity-weighted second moments
        va, vb, vc = mo["mu20"] / m00, mo["mu11"] / m00, mo["mu02"] / m00
        half_diff = math.sqrt(0.25 * (va - vc) ** 2 + vb * vb)
        mean = 0.5 * (va + vc) + 1.0 / 12.0  # each pixel a unit square
        if math.sqrt(max(mean - half_diff, 0.0) / (mean + half_diff)) < config.min_circularity:
            continue
        out.append((mo["m10"] / m00 + x0 + a0, mo["m01"] / m00 + y0 + b0, float(area), float(peak)))
    return out
