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
   ``q`` the quantisation step (1 DN for 8 bits; for 16 bits the greatest common divisor of
   the sampled levels, e.g. 16 for 12-bit data shifted left by 4: a noise-free frame still gets
   a margin over the rounding of its background) and ``f`` = :attr:`BlobConfig.min_contrast_fraction` (a
   noise-free float image gets a margin too). A pixel belongs to a blob when it is strictly
   above the threshold, so a constant image (all black, all saturated) has no blobs.
3. **Candidates.** One pass over the frame takes the maximum of every 8 rows and compares it
   with the threshold: the 8 x 8 pixel blocks holding a pixel above it (a few dozen in an IR
   frame). Only those blocks are looked at again.
4. **Blobs.** The 8-connected components of the pixels above the threshold, labelled inside
   those blocks (union-find in raster order, neighbours looked up across block edges; no pixel
   outside them is above the threshold), are the blobs: ``area`` is the number of their
   pixels, ``peak`` the largest grey value among them. Filters: area, peak, blobs touching the
   image border, and circularity (:attr:`BlobConfig.min_circularity`, from the moments of
   step 5).
5. **Centre.** The blob's mask is grown by :attr:`BlobConfig.grow_px` pixels (a disk), less the
   pixels of other components, so that the faint skirt of the point-spread function below the
   threshold counts; the centre is the centroid of ``grey - local background`` over that grown
   region. The local background is the mean of the pixels of the blob's box (its bounding box
   grown by ``grow_px + 2``, clipped to the image) that are farther than ``grow_px`` from it
   and farther than ``grow_px + 1`` from every other component (the frame's background if none
   is left). For integer images every sum is exact. Integer (u, v) are pixel centres (OpenCV
   convention), u = column, v = row.

Steps 3 to 5 run in a compiled kernel, ``detectors/_blobs_native.c`` (one call per frame, the
GIL released; built by ``setup.py`` when the package is installed), a small part of the cost of
decoding the frame. :func:`_detect_reference` is the same method in numpy and OpenCV
(:func:`_label_reference`: the blocks by numpy reductions, each group of blocks labelled by
``cv2.connectedComponentsWithStats``; each blob measured on its box): the kernel's test oracle
(``tests/detectors/test_blobs_native.py``: the same blobs to the last bit for integer images)
and the fallback where no C compiler was at hand at install time, several times slower. Both
costs per frame, and the decode's, are measured by ``wandcal bench detect``.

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

from wandcal.calib.checks import check_bool, check_instance, check_int, check_number, check_positive

try:  # the compiled kernel (setup.py); without it, the numpy implementation of the same method
    from wandcal.detectors import _blobs_native as _native
except ImportError:  # pragma: no cover - depends on the build
    _native = None

__all__ = ["BLOB_COLUMNS", "NATIVE", "BlobConfig", "auto_threshold", "detect_blobs", "to_grey"]

BLOB_COLUMNS = ("u", "v", "area", "peak")
"""Columns of :func:`detect_blobs`'s array: centre (px), thresholded area (px), peak (grey DN)."""

NATIVE = _native is not None
"""Whether :func:`detect_blobs` runs the compiled kernel (else its slower numpy reference: ``wandcal bench detect``)."""

_SAMPLE_STEP = 8
"""The automatic threshold samples every 8th pixel of every 8th row."""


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
        set_(self, "threshold", check_number(self.threshold, "threshold", allow_none=True))
        set_(self, "threshold_sigmas", check_positive(self.threshold_sigmas, "threshold_sigmas"))
        set_(self, "min_contrast_fraction", check_number(self.min_contrast_fraction, "min_contrast_fraction", ge=0,
                                                         lt=1))
        set_(self, "min_area_px", check_number(self.min_area_px, "min_area_px", ge=1))
        set_(self, "max_area_px", check_number(self.max_area_px, "max_area_px", ge=self.min_area_px,
                                               what=f"a number >= min_area_px ({self.min_area_px:g})"))
        set_(self, "min_circularity", check_number(self.min_circularity, "min_circularity", ge=0, le=1))
        set_(self, "min_peak", check_number(self.min_peak, "min_peak"))
        set_(self, "grow_px", check_int(self.grow_px, "grow_px", ge=0, le=50))
        set_(self, "drop_border_blobs", check_bool(self.drop_border_blobs, "drop_border_blobs"))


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
        raise ValueError(f"image must not be empty, got {what}")
    if a.dtype not in (np.uint8, np.uint16, np.float32):
        a = a.astype(np.float32)
    if a.dtype == np.float32:
        lo, hi = float(a.min()), float(a.max())  # min and max propagate NaN
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"image must be finite (no NaN or inf), got {what}")
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2GRAY)
    return a


def _threshold_sample(grey: np.ndarray) -> np.ndarray:
    """The pixels the automatic threshold looks at: every 8th of every 8th row, or all of a frame
    too small for 16 of them."""
    sample = grey[::_SAMPLE_STEP, ::_SAMPLE_STEP]
    return grey if sample.size < 16 else sample


def _quartiles_uint8(sample: np.ndarray) -> tuple[float, float]:
    """25th and 50th percentiles of uint8 values, each value spread evenly over [k - 0.5, k + 0.5]
    (the histogram's cumulative counts interpolated linearly); ``_blobs_native.quartiles_u8``
    computes the same from the whole frame (sampling it itself)."""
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
    if grey.dtype == np.uint8 and _native is not None:
        q25, background = _native.quartiles_u8(np.ascontiguousarray(grey), *grey.shape)
    elif grey.dtype == np.uint8:
        q25, background = _quartiles_uint8(np.ascontiguousarray(_threshold_sample(grey)))
    else:
        sample = _threshold_sample(grey)
        q25, background = (float(x) for x in np.percentile(sample, [25.0, 50.0]))
    sigma = max(background - q25, 0.0) / 0.6745  # the lower half only: blobs may fill the upper quarter
    k = config.threshold_sigmas
    if grey.dtype == np.float32:
        margin = max(k * sigma, config.min_contrast_fraction * max(float(grey.max()) - background, 0.0))
    elif grey.dtype == np.uint8:
        margin = k * max(sigma, 1.0)
    else:
        margin = k * max(sigma, _quantisation_step(sample))
    return background + margin, background


def _quantisation_step(sample: np.ndarray) -> float:
    """The grey step of a 16-bit frame's values: their greatest common divisor (1 for a sensor
    that uses every level; 16 for 12-bit data shifted into 16 bits; 257 for 8-bit data scaled to
    16), so that the threshold's floor is one step of the data, not one DN of the container."""
    step = int(np.gcd.reduce(sample.ravel().astype(np.int64))) if sample.size else 0
    return float(max(step, 1))


@functools.lru_cache(maxsize=16)
def _disk_kernel(radius: int) -> np.ndarray:
    """A disk structuring element of the given radius (px): ``cv2.MORPH_ELLIPSE``, a plus sign
    for radius 1."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


@functools.lru_cache(maxsize=16)
def _disk_offsets(radius: int) -> bytes:
    """The ``(dy, dx)`` offsets of :func:`_disk_kernel`'s pixels from its centre, int32 pairs."""
    return (np.argwhere(_disk_kernel(radius)) - radius).astype(np.int32).tobytes()


_DEPTHS = {np.dtype(np.uint8): 0, np.dtype(np.uint16): 1, np.dtype(np.float32): 2}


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
        ``v``, then ``u``, area and peak. ``(0, 4)`` when there are none.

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
    else:
        check_instance(config, BlobConfig, "config")
    grey = to_grey(image)
    if not grey.flags.c_contiguous:
        grey = np.ascontiguousarray(grey)
    if _native is None:
        return _detect_reference(grey, config)
    level, background = _threshold_level(grey, config)
    g = config.grow_px
    rows = _native.detect(grey, grey.shape[0], grey.shape[1], _DEPTHS[grey.dtype], level, g, _disk_offsets(g),
                          _disk_offsets(g + 1), config.min_area_px, config.max_area_px, config.min_peak,
                          config.min_circularity, config.drop_border_blobs, background)
    return np.ndarray((len(rows) // 32, 4), np.float64, rows)  # one array object over the kernel's bytes


def _threshold_level(grey: np.ndarray, config: BlobConfig) -> tuple[float, float]:
    """``level, background``: a pixel is above the threshold when ``grey > level`` (the floor of
    the threshold for an integer image, the threshold rounded to float32 for a float one, so that
    the comparison is the image type's own); the frame's background (DN)."""
    threshold, background = auto_threshold(grey, config)
    if config.threshold is not None:
        threshold = config.threshold
    return (float(math.floor(threshold)) if grey.dtype != np.float32 else float(np.float32(threshold))), background


def _label_reference(grey: np.ndarray, level: float) -> tuple[np.ndarray, list]:
    """The 8-connected components of the pixels above ``level``: an int32 label image (0 where
    none) and per component ``[left, top, width, height, area]`` (label ``k`` in row ``k - 1``).

    Steps 3 and 4 in numpy and OpenCV: the 8 x 8 blocks holding a pixel above the level (row
    and column maxima), their 8-connected groups, and each group's pixels
    labelled within its bounding box, the other groups' blocks masked out (a component lies in
    one group: its pixels' blocks touch). Labelling only those boxes costs a fraction of
    labelling the whole frame (``wandcal bench detect``).
    """
    h, w = grey.shape
    b = 8
    hf, wf = h - h % b, w - w % b  # whole blocks, then the frame's last rows and columns
    rows = np.maximum.reduce(grey[:hf].reshape(hf // b, b, w), axis=1)  # (np.maximum.reduceat is slower)
    if h > hf:
        rows = np.vstack([rows, grey[hf:].max(axis=0, keepdims=True)])
    above = rows > level  # (h / 8, w): any of each 8 rows above
    blocks = above[:, :wf].reshape(above.shape[0], wf // b, b).any(axis=2)
    if w > wf:
        blocks = np.hstack([blocks, above[:, wf:].any(axis=1, keepdims=True)])
    _, groups, group_stats, _ = cv2.connectedComponentsWithStats(blocks.view(np.uint8), connectivity=8)
    labels, stats = np.zeros((h, w), np.int32), []
    for g, (bx, by, bw, bh, _) in enumerate(group_stats.tolist()[1:], 1):
        x0, y0, x1, y1 = bx * b, by * b, min((bx + bw) * b, w), min((by + bh) * b, h)
        mask = grey[y0:y1, x0:x1] > level
        box = groups[by:by + bh, bx:bx + bw]
        others = (box != g) & (box != 0)
        if others.any():  # other groups' blocks in this group's box
            mask &= ~np.repeat(np.repeat(others, b, axis=0), b, axis=1)[:y1 - y0, :x1 - x0]
        _, local, local_stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8,
                                                                    ltype=cv2.CV_32S)
        np.copyto(labels[y0:y1, x0:x1], local + len(stats), where=local > 0)
        stats += [(x + x0, y + y0, cw, ch, area) for x, y, cw, ch, area in local_stats.tolist()[1:]]
    return labels, stats


def _detect_reference(grey: np.ndarray, config: BlobConfig = _DEFAULT_CONFIG) -> np.ndarray:
    """:func:`detect_blobs` of a C-contiguous grey frame (:func:`to_grey`), steps 3 to 5 of the
    module docstring in numpy and OpenCV: the reference of the compiled kernel
    (``detectors/_blobs_native.c``) and the fallback where it is not built. For integer images
    every sum is exact, so that the two implementations agree to the last bit.
    """
    level, background = _threshold_level(grey, config)
    h, w = grey.shape
    labels, stats = _label_reference(grey, level)
    g = config.grow_px
    near_own_kernel, near_other_kernel = _disk_kernel(g), _disk_kernel(g + 1)
    pad, ext = g + 2, g + 1
    out = []
    for j, (x, y, cw, ch, area) in enumerate(stats, 1):
        if not config.min_area_px <= area <= config.max_area_px:
            continue
        if config.drop_border_blobs and (x == 0 or y == 0 or x + cw == w or y + ch == h):
            continue
        peak = float(grey[y:y + ch, x:x + cw][labels[y:y + ch, x:x + cw] == j].max())
        if peak < config.min_peak:
            continue
        # the box: the blob's bounding box grown by grow_px + 2; the window: the box grown by grow_px + 1
        bx0, by0, bx1, by1 = max(x - pad, 0), max(y - pad, 0), min(x + cw + pad, w), min(y + ch + pad, h)
        ex0, ey0, ex1, ey1 = max(bx0 - ext, 0), max(by0 - ext, 0), min(bx1 + ext, w), min(by1 + ext, h)
        window = labels[ey0:ey1, ex0:ex1]
        own = (window == j).view(np.uint8)
        other = ((window != 0) & (window != j)).view(np.uint8)
        box = (slice(by0 - ey0, by1 - ey0), slice(bx0 - ex0, bx1 - ex0))
        near_own = cv2.dilate(own, near_own_kernel)[box].view(bool)
        region = near_own & ~other[box].view(bool)
        far = ~(near_own | cv2.dilate(other, near_other_kernel)[box].view(bool))
        values = grey[by0:by1, bx0:bx1].astype(np.float64)
        ys, xs = np.nonzero(region)
        v, xd, yd = values[ys, xs], xs.astype(np.float64), ys.astype(np.float64)
        g0, gx, gy = v.sum(), (v * xd).sum(), (v * yd).sum()
        gxx, gxy, gyy = (v * xd * xd).sum(), (v * xd * yd).sum(), (v * yd * yd).sum()
        o0, ox, oy = float(len(v)), xd.sum(), yd.sum()
        oxx, oxy, oyy = (xd * xd).sum(), (xd * yd).sum(), (yd * yd).sum()
        n_far = float(np.count_nonzero(far))
        bg = float(values[far].sum()) / n_far if n_far > 0 else background
        m00 = g0 - bg * o0
        if not m00 > 0:
            continue
        xc, yc = (gx - bg * ox) / m00, (gy - bg * oy) / m00
        va = (gxx - bg * oxx) / m00 - xc * xc
        vb = (gxy - bg * oxy) / m00 - xc * yc
        vc = (gyy - bg * oyy) / m00 - yc * yc
        # circularity: minor / major axis of the intensity-weighted second moments
        half_diff = math.sqrt(0.25 * (va - vc) * (va - vc) + vb * vb)
        mean = 0.5 * (va + vc) + 1.0 / 12.0  # each pixel a unit square
        major = mean + half_diff  # 0 or less for a skirt darker than the background: circularity 0
        if (math.sqrt(max(mean - half_diff, 0.0) / major) if major > 0.0 else 0.0) < config.min_circularity:
            continue
        out.append((float(xc + bx0), float(yc + by0), float(area), peak))
    out.sort(key=lambda row: (row[1], row[0], row[2], row[3]))  # concentric blobs share v and u
    return np.array(out, dtype=np.float64).reshape(-1, 4)
