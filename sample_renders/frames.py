"""IR frame synthesis: blobs (disks, rings or ellipses blurred by a Gaussian PSF), background,
vignetting, sensor noise, gain, saturation and 8-bit quantisation.

A blob of radius ``r`` (px) centred at ``(u, v)`` (OpenCV pixel convention: integer coordinates
at pixel centres) is the indicator of the disk ``|x - (u, v)| <= r`` (minus an inner disk for a
ring; or of an ellipse about ``(u, v)``, the image of a marker sphere), convolved with an
isotropic Gaussian PSF of standard deviation ``sigma`` and integrated over each pixel's area.
The integral is computed on a ``supersample x supersample`` grid of sub-pixel centres per pixel:
the shape's coverage of each sub-pixel is a linear ramp across one sub-pixel at the edge, the
PSF is a discrete Gaussian on the sub-pixel grid (zero outside the patch, which extends
``r + 4 sigma + 1`` px from the centre), and each pixel is the mean of its sub-pixels. Everything
in that chain is symmetric about ``(u, v)``, so the intensity-weighted centroid of a noise-free
disk or ellipse is ``(u, v)`` up to the sub-pixel sampling (measured in
``tests/sample_renders/test_render_centroid.py``); a lens-warped ellipse is not symmetric, and
its centroid is that of the warped shape. A motion-blurred marker (:func:`add_streak`) is the sum of
the coverages of its sub-exposures on one patch, blurred by the PSF once.

Sensor model (DN = digital number, 8-bit): the expected signal ``S`` at unit gain is
background + blobs; the output is ``gain * (S + sqrt(k S) N1) + read N2`` (``k`` DN per
electron: shot noise; ``read``: read noise, DN), drawn as one normal per pixel
(:func:`standard_normal_fast`), clipped to [0, 255] (saturation) and rounded.

Vignetting multiplies the background by ``1 - falloff (rho / rho_corner)^2`` about the principal
point and each blob by that factor at its centre (no gradient across a blob, so it does not move
the blob's centroid).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from wandcal.renders.fields import convert_fields

__all__ = ["ImagingConfig", "add_blob", "add_streak", "vignetting_map", "vignetting_at", "expose", "blob_extent_px",
           "standard_normal_fast"]

PSF_SUPPORT_SIGMAS = 4.0
"""The rendered patch extends this many PSF sigmas (plus one pixel) beyond a blob's radius."""


@dataclass(frozen=True)
class ImagingConfig:
    """Optics and sensor of every camera of a scene.

    Attributes
    ----------
    marker_dn : float
        Surface brightness of a wand marker at the reference distance (DN at unit gain, before
        the PSF and vignetting), default 220.
    brightness_falloff : float
        A marker at distance ``d`` has brightness ``marker_dn (d_ref / d) ** brightness_falloff``
        (2 = the ring light's inverse square law), default 2. ``d_ref`` is the camera's median
        distance to the part of the capture volume it sees (as if its exposure were set for it).
    psf_sigma_px : float
        Standard deviation of the Gaussian PSF (px, >= 0), default 0.7.
    supersample : int
        Sub-pixels per pixel side for the area integral (>= 1), default 4.
    background_dn : float
        Background level (DN at unit gain), default 6.
    read_noise_dn : float
        Read noise standard deviation (DN), default 1.0; 0 with ``shot_dn_per_electron = 0``
        renders noise-free frames.
    shot_dn_per_electron : float
        Shot noise: a signal of ``S`` DN has variance ``shot_dn_per_electron * S`` DN^2 (at unit
        gain), default 0.05.
    gain : float
        Analogue gain (> 0) applied to signal and shot noise, default 1.
    vignetting : float
        Fractional fall-off at the image corners, in [0, 1), default 0.25.
    exact_sphere_images : bool
        Draw each marker as the sphere's image: a perspective ellipse whose centre lies outside
        the projection of the sphere's centre, bent by the lens distortion
        (:mod:`wandcal.renders.optics`), default true. False centres the ellipse on that projection
        (the ground truth) and maps it linearly, so that centroids are unbiased by construction.
    exposure_ms : float
        Exposure time (ms, >= 0), default 0: no motion blur. Otherwise a marker is integrated
        along its path during the exposure, centred on the frame's time
        (:mod:`wandcal.renders.render`).
    blur_step_px : float
        Largest image distance (px, > 0) between two sub-exposures of a blurred marker, default
        1 (with a PSF of 0.7 px or more the sum of sub-exposures is then a smooth streak).
    """

    marker_dn: float = 220.0
    brightness_falloff: float = 2.0
    psf_sigma_px: float = 0.7
    supersample: int = 4
    background_dn: float = 6.0
    read_noise_dn: float = 1.0
    shot_dn_per_electron: float = 0.05
    gain: float = 1.0
    vignetting: float = 0.25
    exact_sphere_images: bool = True
    exposure_ms: float = 0.0
    blur_step_px: float = 1.0

    def __post_init__(self):
        convert_fields(self, {"marker_dn": "positive", "brightness_falloff": "nonnegative",
                            "psf_sigma_px": "nonnegative", "supersample": "positive_count",
                            "background_dn": "nonnegative", "read_noise_dn": "nonnegative",
                            "shot_dn_per_electron": "nonnegative", "gain": "positive",
                            "vignetting": "fraction", "exact_sphere_images": "bool",
                            "exposure_ms": "nonnegative", "blur_step_px": "positive"})

    @property
    def noise_free(self) -> bool:
        return self.read_noise_dn == 0 and self.shot_dn_per_electron == 0


def blob_extent_px(radius_px, psf_sigma_px: float):
    """Radius (px) beyond which a blob's light is negligible: ``r + 3 sigma`` (< 0.2 % of its level)."""
    return np.asarray(radius_px, dtype=np.float64) + 3.0 * psf_sigma_px


def _subpixel_offsets(ss: int) -> np.ndarray:
    return (np.arange(ss) + 0.5) / ss - 0.5


def add_blob(image: np.ndarray, u: float, v: float, radius_px: float, level_dn: float, psf_sigma_px: float,
             supersample: int, inner_radius_px: float = 0.0, shape=None, warp=None) -> None:
    """Add one blurred disk, ring or ellipse to a float32 image in place.

    Parameters
    ----------
    image : (h, w) float32
        Modified in place; parts of the blob outside it are dropped.
    u, v : float
        Centre (px, OpenCV convention).
    radius_px : float
        Outer radius (px, > 0); for an ellipse, at least its largest semi-axis (sets the patch).
    level_dn : float
        Intensity inside the disk before the PSF (DN).
    psf_sigma_px : float
        Gaussian PSF standard deviation (px, >= 0).
    supersample : int
        Sub-pixels per pixel side.
    inner_radius_px : float
        Inner radius of a ring (px); 0 for a disk.
    shape : (2, 2) array_like, optional
        Symmetric positive-definite ``Q`` (px^-2): draw the ellipse ``e^T Q e <= 1`` instead of
        the disk, ``e = d`` the offset from ``(u, v)`` in (u, v) order (or ``warp`` of it). Its
        edge is ramped across about one sub-pixel along each ray from the centre, which keeps the
        point symmetry of an unwarped ellipse.
    warp : ((2, 2), (2, 2, 2)) array_like, optional
        ``(L, W)``: the ellipse lives in coordinates ``e = L d + W[d, d]`` (a lens's local
        inverse map, :class:`wandcal.renders.optics.SphereImages`).
    """
    add_streak(image, [[u, v]], [radius_px], [level_dn], psf_sigma_px, supersample, inner_radius_px,
               None if shape is None else [shape], None if warp is None else ([warp[0]], [warp[1]]))


def _coverage(dx: np.ndarray, dy: np.ndarray, radius_px: float, ss: int, inner_radius_px: float, shape,
              warp) -> np.ndarray:
    """(len(dy), len(dx)) float32 coverage of sub-pixels at offsets ``dx``, ``dy`` from a shape's centre."""
    rho = np.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2)
    if shape is None:
        cov = np.clip((radius_px - rho) * ss + 0.5, 0.0, 1.0)
    else:
        q = np.asarray(shape, dtype=np.float32)
        ex, ey = np.broadcast_to(dx[None, :], rho.shape), np.broadcast_to(dy[:, None], rho.shape)
        if warp is not None:
            L, W = (np.asarray(a, dtype=np.float32) for a in warp)
            xx, xy, yy = ex * ex, ex * ey, ey * ey
            warped = [L[i, 0] * ex + L[i, 1] * ey + W[i, 0, 0] * xx + (W[i, 0, 1] + W[i, 1, 0]) * xy + W[i, 1, 1] * yy
                      for i in (0, 1)]
            ex, ey = warped
        sq = np.sqrt(np.maximum(q[0, 0] * ex * ex + 2.0 * q[0, 1] * ex * ey + q[1, 1] * ey * ey, 0.0))
        # distance to the boundary along the ray from the centre: rho / sqrt(q) - rho
        with np.errstate(divide="ignore", invalid="ignore"):
            edge = np.where(sq > 0, rho * (1.0 - sq) / sq, np.float32(radius_px))
        cov = np.clip(edge * ss + 0.5, 0.0, 1.0)
    if inner_radius_px > 0:
        cov -= np.clip((inner_radius_px - rho) * ss + 0.5, 0.0, 1.0)
    return cov


def add_streak(image: np.ndarray, uv, radius_px, level_dn, psf_sigma_px: float, supersample: int,
               inner_radius_px: float = 0.0, shapes=None, warps=None) -> None:
    """Add the sum of ``S`` sub-exposures of a blob (a motion-blurred marker) to a float32 image.

    Each sub-exposure ``s`` is the shape of :func:`add_blob` at ``uv[s]`` with level
    ``level_dn[s]``; their coverages are summed on one sub-pixel patch, which is then blurred by
    the PSF once and integrated over the pixels (the PSF is linear, so this is the sum of ``S``
    calls of :func:`add_blob`, faster).

    Parameters
    ----------
    image : (h, w) float32
        Modified in place.
    uv : (S, 2) array_like
        Centres of the sub-exposures (px).
    radius_px, level_dn : (S,) array_like
        Outer radius (px, > 0) and intensity (DN; the exposure's share: a marker of level ``l``
        blurred over ``S`` sub-exposures has ``l / S`` each).
    psf_sigma_px : float
    supersample : int
    inner_radius_px : float
        Inner radius of a ring (px), the same for every sub-exposure; 0 for disks.
    shapes : (S, 2, 2) array_like, optional
        Ellipses ``Q`` (see :func:`add_blob`).
    warps : ((S, 2, 2), (S, 2, 2, 2)) array_like, optional
        Lens maps ``(L, W)`` per sub-exposure.
    """
    h, w = image.shape
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    radius = np.asarray(radius_px, dtype=np.float64).reshape(-1)
    level = np.asarray(level_dn, dtype=np.float64).reshape(-1)
    keep = radius > 0
    if not keep.any():
        return
    psf_ext = PSF_SUPPORT_SIGMAS * psf_sigma_px + 1.0
    ext = radius + psf_ext
    i0 = int(np.floor(np.min(uv[keep, 0] - ext[keep])))
    i1 = int(np.ceil(np.max(uv[keep, 0] + ext[keep])))
    j0 = int(np.floor(np.min(uv[keep, 1] - ext[keep])))
    j1 = int(np.ceil(np.max(uv[keep, 1] + ext[keep])))
    if i1 < 0 or j1 < 0 or i0 >= w or j0 >= h:
        return
    ss = int(supersample)
    off = _subpixel_offsets(ss)
    gx = (np.arange(i0, i1 + 1, dtype=np.float64)[:, None] + off).ravel()
    gy = (np.arange(j0, j1 + 1, dtype=np.float64)[:, None] + off).ravel()
    cov = np.zeros((gy.size, gx.size), dtype=np.float32)
    for s in np.flatnonzero(keep):
        u, v = uv[s]
        # this sub-exposure's own window, in whole pixels of the patch
        a0, a1 = int(np.floor(u - ext[s])) - i0, int(np.ceil(u + ext[s])) - i0
        b0, b1 = int(np.floor(v - ext[s])) - j0, int(np.ceil(v + ext[s])) - j0
        dx = (gx[a0 * ss:(a1 + 1) * ss] - u).astype(np.float32)
        dy = (gy[b0 * ss:(b1 + 1) * ss] - v).astype(np.float32)
        shape = None if shapes is None else shapes[s]
        warp = None if warps is None else (warps[0][s], warps[1][s])
        c = _coverage(dx, dy, radius[s], ss, inner_radius_px, shape, warp)
        if level.size > 1 or level[s] != 1.0:
            c *= np.float32(level[s])
        cov[b0 * ss:(b1 + 1) * ss, a0 * ss:(a1 + 1) * ss] += c
    if psf_sigma_px > 0:
        sig = psf_sigma_px * ss
        k = 2 * int(np.ceil(PSF_SUPPORT_SIGMAS * sig)) + 1
        cov = cv2.GaussianBlur(cov, (k, k), sig, sigmaY=sig, borderType=cv2.BORDER_CONSTANT)
    ny, nx = j1 - j0 + 1, i1 - i0 + 1
    patch = cov.reshape(ny, ss, nx, ss).mean(axis=(1, 3))
    a0, b0 = max(i0, 0), max(j0, 0)
    a1, b1 = min(i1, w - 1), min(j1, h - 1)
    image[b0:b1 + 1, a0:a1 + 1] += patch[b0 - j0:b1 - j0 + 1, a0 - i0:a1 - i0 + 1]


def vignetting_at(uv, width: int, height: int, cx: float, cy: float, falloff: float) -> np.ndarray:
    """Vignetting factor ``1 - falloff (rho / rho_corner)^2`` at pixels ``uv`` (..., 2).

    ``rho`` is the distance to the principal point ``(cx, cy)`` and ``rho_corner`` the distance
    from it to the farthest image corner, so the factor is ``1 - falloff`` there.
    """
    uv = np.asarray(uv, dtype=np.float64)
    corners = np.array([[-0.5, -0.5], [width - 0.5, -0.5], [-0.5, height - 0.5], [width - 0.5, height - 0.5]])
    rho_c2 = np.max(np.sum((corners - [cx, cy]) ** 2, axis=1))
    rho2 = (uv[..., 0] - cx) ** 2 + (uv[..., 1] - cy) ** 2
    return 1.0 - falloff * rho2 / rho_c2


def vignetting_map(width: int, height: int, cx: float, cy: float, falloff: float) -> np.ndarray:
    """(height, width) float32 map of :func:`vignetting_at` at every pixel centre."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return vignetting_at(np.stack([u, v], axis=-1), width, height, cx, cy, falloff).astype(np.float32)


def expose(signal_dn: np.ndarray, imaging: ImagingConfig, rng: np.random.Generator | None,
           bit_depth: int = 8) -> np.ndarray:
    """Sensor read-out of an expected signal: gain, shot and read noise, saturation, 8 (or 16) bits.

    Parameters
    ----------
    signal_dn : (h, w) float32
        Expected signal at unit gain (DN); not modified.
    imaging : ImagingConfig
        Gain and noise levels.
    rng : numpy.random.Generator or None
        Source of the noise; may be ``None`` when ``imaging.noise_free``.
    bit_depth : int
        8 (default) or 16: the same clipped signal times 256, rounded to 16 bits (saturating at
        the same light, 256 times finer steps).

    Returns
    -------
    (h, w) uint8 (or uint16)
        ``round(clip(gain * (S + sqrt(k S) N1) + read N2, 0, 255))`` (16 bits: ``round(256 clip(...,
        0, 65535 / 256))``).
    """
    out = signal_dn * np.float32(imaging.gain)
    if not imaging.noise_free:
        if rng is None:
            raise ValueError("expose: rng is required unless the imaging config is noise-free")
        sd = out * np.float32(imaging.gain * imaging.shot_dn_per_electron)
        sd += np.float32(imaging.read_noise_dn**2)
        np.sqrt(sd, out=sd)
        sd *= standard_normal_fast(rng, out.shape)
        out += sd
    if bit_depth == 16:
        out *= np.float32(256.0)
        np.clip(out, 0.0, 65535.0, out=out)
        out += np.float32(0.5)
        return out.astype(np.uint16)
    np.clip(out, 0.0, 255.0, out=out)
    out += np.float32(0.5)
    return out.astype(np.uint8)


@functools.lru_cache(maxsize=1)
def _normal_table() -> np.ndarray:
    """The 65536 standard normal quantiles at ``(i + 0.5) / 65536``, float32 (built on first use)."""
    from scipy.special import ndtri

    table = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)
    table.setflags(write=False)
    return table


def standard_normal_fast(rng: np.random.Generator, shape: tuple) -> np.ndarray:
    """float32 standard normals by inverse-CDF lookup of 16-bit uniform integers.

    Faster than ``rng.standard_normal`` (the frame noise dominates the render time):
    the 65536 table entries are the normal quantiles at ``(i + 0.5) / 65536``, so the tails are
    cut at +-4.3 sigma. The bytes are read little-endian: identical draws on every platform.
    """
    n = int(np.prod(shape))
    idx = np.frombuffer(rng.bytes(2 * n), dtype="<u2")
    return np.take(_normal_table(), idx).reshape(shape)
