"""Why a camera's frames show no blob at all: all black, saturated, or flat (the detect stage's warning).

A camera whose detection found no blob in any frame is looked at again (:func:`diagnose_blank_camera`):
a few of its frames, spread over the session, are read and said to be

* **all black** when no pixel reaches :data:`BLACK_FRACTION` of the full scale (a lens cap, the
  IR illumination off, an exposure far too short);
* **saturated** when at least :data:`SATURATED_SHARE` of the pixels are at the full scale (the
  exposure or gain far too high, a lamp in view: no marker can stand out);
* **flat** when every pixel has one value, neither of those;

or nothing is said (the frames are fine, only no bright spot is in them). The blob detector
itself never finds a blob in a constant frame (a pixel must be strictly above the threshold), so
no such frame gives nonsense blobs; this only tells the user why the camera is empty.
"""

from __future__ import annotations

import numpy as np

from wandcal.detectors.blobs import to_grey
from wandcal.stages.ingest import CameraSource, iter_video_frames, read_frame

__all__ = ["BLACK_FRACTION", "N_LOOKED_AT", "SATURATED_SHARE", "diagnose_blank_camera", "diagnose_frames"]

BLACK_FRACTION = 0.02
"""A frame is black when its brightest pixel is below this share of the full scale (5 DN of 255)."""
SATURATED_SHARE = 0.5
"""A frame is saturated when at least this share of its pixels is at the full scale."""
N_LOOKED_AT = 5
"""Frames read per blank camera, spread evenly over its frames."""


def _full_scale(grey: np.ndarray) -> float | None:
    return {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(grey.dtype)


def diagnose_frames(name: str, images) -> str | None:
    """The warning for camera ``name`` from some of its frames (module docstring), or None.

    Parameters
    ----------
    name : str
    images : sequence of arrays
        Frames as read (grey or colour, 8 or 16 bits; float frames are never diagnosed).
    """
    kinds, highest, share = [], 0.0, 0.0
    for image in images:
        grey = to_grey(image)
        full = _full_scale(grey)
        if full is None:
            return None
        hi, lo = float(grey.max()), float(grey.min())
        at_full = float(np.count_nonzero(grey >= full)) / grey.size
        highest, share = max(highest, hi), max(share, at_full)
        kinds.append("black" if hi < BLACK_FRACTION * full else "saturated" if at_full >= SATURATED_SHARE
                     else "flat" if hi == lo else None)
    if not kinds or kinds.count(kinds[0]) != len(kinds) or kinds[0] is None:
        return None
    k = len(kinds)
    scale = int(_full_scale(to_grey(images[0])))
    if kinds[0] == "black":
        return (f"camera {name!r}: its frames are all black (brightest pixel {highest:.0f} of {scale} in the {k} "
                "frames looked at): no marker can be seen; check the lens cap, the IR illumination and the exposure")
    if kinds[0] == "saturated":
        return (f"camera {name!r}: its frames are saturated ({100 * share:.0f} % of the pixels at {scale} in the "
                f"{k} frames looked at): no marker can stand out; lower the exposure, the gain or the IR illumination")
    return (f"camera {name!r}: its frames are flat (every pixel {highest:.0f} in each of the {k} frames looked at): "
            "no marker can be seen; check the camera's output")


def diagnose_blank_camera(cam: CameraSource, frames: np.ndarray) -> str | None:
    """:func:`diagnose_frames` of up to :data:`N_LOOKED_AT` of camera ``cam``'s readable ``frames``
    (an image camera's, spread evenly; a video's first ones)."""
    images = []
    if cam.kind == "images":
        if frames.size == 0:
            return None
        picks = np.unique(np.linspace(0, frames.size - 1, min(N_LOOKED_AT, frames.size)).round().astype(int))
        for f in frames[picks].tolist():
            image, _ = read_frame(cam.files[int(np.searchsorted(cam.frames, f))])
            if image is not None:
                images.append(image)
    else:
        video = iter_video_frames(cam.path)
        try:
            for _, image in video:
                images.append(image)
                if len(images) == N_LOOKED_AT:
                    break
        finally:
            video.close()
    return diagnose_frames(cam.name, images) if images else None
