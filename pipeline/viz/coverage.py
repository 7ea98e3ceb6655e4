"""Coverage heat-maps: where each camera saw the wand, as counts per cell and as a PNG.

Part of :mod:`wandcal.viz.recording` (re-exported there); no rerun here. The paper notes results are
best when the wand fills the image: ``covered_pct`` says how much of it did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wandcal.calib.coverage import REGION_NAMES, coverage_counts, image_coverage
from wandcal.calib.observations import WandObservations
from wandcal.formats.atomic import write_bytes_atomic

__all__ = ["coverage_counts", "coverage_png", "write_coverage_images", "camera_sizes"]


def coverage_png(uv, width: int, height: int, cell_px: int = 32, camera: str = "", legend: bool = True) -> tuple[bytes, float]:
    """``(png_bytes, covered_pct)``: a heat-map of :func:`wandcal.calib.coverage.coverage_counts`
    with its legend.

    The heat-map is ``width x height`` px: empty cells are black, the others go through OpenCV's
    TURBO colour map on ``log(1 + count)``, scaled to the busiest cell; the 3 x 3 regions of
    :func:`wandcal.calib.coverage.image_coverage` are outlined and the missing ones crossed in
    red. With ``legend`` (the files a user opens), a colour bar (markers per ``cell_px`` cell) is
    drawn at the right and a title band above the image names the camera, the covered
    percentage and the regions the wand never reached; without it (the recording, which lays
    the image on the camera's image plane) the PNG is exactly the camera's size.
    """
    import cv2

    cov = image_coverage(uv, width, height, cell_px)
    counts = coverage_counts(uv, width, height, cell_px)
    level = np.log1p(counts.astype(np.float64))
    top = level.max()
    grey = np.zeros(counts.shape, np.uint8) if top == 0 else np.round(255 * level / top).astype(np.uint8)
    bgr = cv2.applyColorMap(grey, cv2.COLORMAP_TURBO)
    bgr[counts == 0] = 0
    big = cv2.resize(bgr, (bgr.shape[1] * cell_px, bgr.shape[0] * cell_px), interpolation=cv2.INTER_NEAREST)
    big = np.ascontiguousarray(big[:height, :width])
    _draw_regions(big, cov.missing, width, height)
    if legend:
        _draw_colour_bar(big, int(counts.max()), cell_px)
        big = np.concatenate([_title_band(width, height, camera, cov), big], axis=0)
    ok, png = cv2.imencode(".png", big)
    if not ok:
        raise OSError("OpenCV could not encode the coverage image as PNG")
    return png.tobytes(), cov.covered_pct


_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX


def _fitted_scale(text: str, room_px: int, scale: float) -> float:
    """``scale``, shrunk until ``text`` fits in ``room_px`` pixels."""
    import cv2

    while scale > 0.3 and cv2.getTextSize(text, _FONT, scale, 1)[0][0] > room_px:
        scale *= 0.9
    return scale


def _title_band(width: int, height: int, camera: str, cov) -> np.ndarray:
    """Two lines above the heat-map: what was covered, and where to wave next."""
    import cv2

    first = (f"{camera}: " if camera else "") + f"{cov.covered_pct:.0f} % of the image covered"
    second = f"wave more: {', '.join(cov.missing)} (red)" if cov.missing else "every region of the image reached"
    scale = min(_fitted_scale(t, width - 12, max(0.45, width / 1400.0)) for t in (first, second))
    line_h = cv2.getTextSize("Ag", _FONT, scale, 1)[0][1] + 10
    band = np.full((2 * line_h + 8, width, 3), 40, np.uint8)
    thick = max(1, int(round(scale * 1.6)))
    for k, (text, colour) in enumerate(((first, (255, 255, 255)), (second, (120, 120, 255) if cov.missing
                                                                   else (160, 255, 160)))):
        cv2.putText(band, text, (6, (k + 1) * line_h), _FONT, scale, colour, thick, cv2.LINE_AA)
    return band


def _draw_regions(img: np.ndarray, missing, width: int, height: int) -> None:
    """The 3 x 3 regions outlined in grey; the missing ones tinted red and named at their centre
    ("wave more: bottom left" is then found in the image itself, here and in the recording)."""
    import cv2

    for i in range(3):
        for j in range(3):
            if REGION_NAMES[i][j] in missing:
                u0, u1 = int(round(j * width / 3)), int(round((j + 1) * width / 3))
                v0, v1 = int(round(i * height / 3)), int(round((i + 1) * height / 3))
                block = img[v0:v1, u0:u1].astype(np.float64)
                block = 0.7 * block + 0.3 * np.array([0.0, 0.0, 255.0])
                img[v0:v1, u0:u1] = np.round(block).astype(np.uint8)
                _name_region(img, REGION_NAMES[i][j], u0, u1, v0, v1)
    for k in (1, 2):
        u, v = int(round(k * width / 3)), int(round(k * height / 3))
        cv2.line(img, (u, 0), (u, height - 1), (160, 160, 160), 1)
        cv2.line(img, (0, v), (width - 1, v), (160, 160, 160), 1)


def _name_region(img: np.ndarray, name: str, u0: int, u1: int, v0: int, v1: int) -> None:
    """``name`` centred in the region ``[u0, u1) x [v0, v1)``, light red on a dark outline so that
    it reads over the heat-map too; left out where the region is too small for legible text."""
    import cv2

    room = u1 - u0 - 8
    scale = _fitted_scale(name, room, max(0.5, (u1 - u0) / 450.0))
    thick = max(1, int(round(scale * 1.6)))
    (w, h), _ = cv2.getTextSize(name, _FONT, scale, thick)
    if w > room or h + 8 > v1 - v0:
        return
    _outlined_text(img, name, (u0 + (u1 - u0 - w) // 2, v0 + (v1 - v0 + h) // 2), scale, (150, 150, 255), thick)


def _outlined_text(img: np.ndarray, text: str, org, scale: float, colour, thick: int) -> None:
    """``text`` in ``colour`` on a black outline (the text drawn black shifted around it first: a
    thicker black stroke does not outline OpenCV 5's proportional font)."""
    import cv2

    r = max(1, int(round(2 * scale)))
    for du in (-r, 0, r):
        for dv in (-r, 0, r):
            if du or dv:
                cv2.putText(img, text, (org[0] + du, org[1] + dv), _FONT, scale, (0, 0, 0), thick, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, colour, thick, cv2.LINE_AA)


def _draw_colour_bar(img: np.ndarray, top_count: int, cell_px: int) -> None:
    """A vertical TURBO bar near the right edge, labelled 1 and the busiest cell's count."""
    import cv2

    height, width = img.shape[:2]
    label = f"markers per {cell_px} px cell"
    scale = _fitted_scale(label, width // 3, max(0.4, width / 1800.0))
    thick = max(1, int(round(scale * 1.5)))
    (label_w, text_h), _ = cv2.getTextSize(label, _FONT, scale, thick)
    top_w = cv2.getTextSize(str(max(top_count, 1)), _FONT, scale, thick)[0][0]
    bar_w, bar_h = max(8, width // 60), max(20, height // 3)
    u0 = width - bar_w - top_w - 12
    v0 = (height - bar_h) // 2
    if u0 < 0 or v0 - 8 - text_h < 0:  # an image too small for a bar (a camera of tiny frames)
        return
    ramp = np.linspace(255, 0, bar_h).astype(np.uint8).reshape(-1, 1)
    img[v0:v0 + bar_h, u0:u0 + bar_w] = cv2.applyColorMap(np.repeat(ramp, bar_w, axis=1), cv2.COLORMAP_TURBO)
    texts = [(str(max(top_count, 1)), (u0 + bar_w + 4, v0 + text_h)), ("1", (u0 + bar_w + 4, v0 + bar_h)),
             (label, (max(0, width - label_w - 6), v0 - 8))]
    for text, org in texts:  # outlined: legible where the heat-map runs under it
        _outlined_text(img, text, org, scale, (255, 255, 255), thick)


def camera_sizes(specs) -> dict:
    """``{name: (width, height)}`` of camera specs (anything with ``name``, ``width``, ``height``)."""
    sizes = {}
    for s in specs:
        try:
            sizes[s.name] = (int(s.width), int(s.height))
        except AttributeError:
            raise ValueError(f"specs must hold objects with name, width and height, got {type(s).__name__}") from None
    return sizes


def write_coverage_images(out_dir, obs: WandObservations, names, specs, *, cell_px: int = 32) -> dict:
    """Write ``out_dir/coverage_<camera>.png``: where each camera saw the wand (see :func:`coverage_png`).

    Parameters
    ----------
    out_dir : str or Path
        Existing folder.
    obs : WandObservations
        Every marker that was read (rejected views included: this is about the data).
    names : sequence of str
        Cameras to draw; each must be in ``obs`` and ``specs``.
    specs : sequence of wandcal.calib.camera.CameraSpec (or Camera)
        Image sizes.
    cell_px : int
        Heat-map cell side in pixels.

    Returns
    -------
    dict
        ``{camera: {"path": str, "covered_pct": float}}``.

    Raises
    ------
    ValueError
        If ``out_dir`` is not a folder or a camera is missing from ``obs`` or ``specs``.
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ValueError(f"{out_dir}: not a folder")
    sizes = camera_sizes(specs)
    written = {}
    for name in names:
        if name not in sizes:
            raise ValueError(f"camera {name!r} is not in specs (cameras: {', '.join(sizes)})")
        if name not in obs.camera_names:
            raise ValueError(f"camera {name!r} is not in the observations (cameras: {', '.join(obs.camera_names)})")
        png, covered = coverage_png(obs.uv[obs.index(name)], *sizes[name], cell_px=cell_px, camera=name)
        path = out_dir / f"coverage_{name}.png"
        write_bytes_atomic(path, png)
        written[name] = {"path": str(path), "covered_pct": covered}
    return written
