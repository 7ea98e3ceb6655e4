"""What the detect stage saw, for rerun: blobs, the wand chosen among them, what was set aside.

``wandcal detect FRAMES -o WORK --rerun`` writes ``WORK/recording.rrd`` with
:func:`write_detection_recording`; ``wandcal calibrate FRAMES --rerun`` adds the same layers to
each camera's image in its calibration recording (:func:`log_detection_layers`, called by
:mod:`wandcal.viz.recording`). Everything is read back from the work folder (``blobs.csv``,
``detect_report.json``, ``cameras.json``), so a reused detection shows exactly what was reused.
The chosen A, B, C, confidences and skip reasons come from the detect stage's
``wand_tracks.npz`` (:func:`wandcal.stages.detect.write_wand_tracks`); a work folder without it is not
reused by the detect stage, so it is detected again.

Entity paths of the detection recording (pixels are OpenCV ``(u, v)``)::

    cameras/<cam>                      a 2-D space per camera: the image outline (static)
    cameras/<cam>/frame                a subsample of the raw frames (image folders only)   [frame]
    cameras/<cam>/blobs                every blob, radius from its area, grey              [frame]
    cameras/<cam>/static               learned static distractors (static)
    cameras/<cam>/wand                 the chosen A, B, C in fixed colours                 [frame]
    cameras/<cam>/wand/line            the A-B-C line                                      [frame]
    cameras/<cam>/not_wand             blobs of a frame that are not its wand              [frame]
    plots/blobs_per_frame/<cam>        blobs per frame                                     [frame]
    plots/confidence/<cam>             the identification's confidence per wand frame      [frame]
    summary                            markdown: per camera frames, blobs, wand frames, skip reasons

The ``frame`` timeline is each camera's own frame number. In the calibration recording the same
layers sit under ``world/<cam>/image/`` (``frame``, ``blobs``, ``static``, ``not_wand``) on the
calibration's sample timeline, where each camera frame is placed at the sample it belongs to.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from wandcal.stages.ingest import IMAGE_SUFFIXES

__all__ = ["DetectionLayers", "detection_layers", "log_detection_layers", "write_detection_recording"]

log = logging.getLogger(__name__)

BLOB_COLOR = (200, 200, 200, 255)
NOT_WAND_COLOR = (255, 0, 255, 255)
STATIC_COLOR = (0, 200, 255, 255)


@dataclasses.dataclass(frozen=True)
class DetectionLayers:
    """One camera's detection, ready to draw.

    Attributes
    ----------
    camera : str
    width, height : int
        Image size (px).
    frames : (n,) int64
        Camera frame numbers of ``blobs.csv``.
    blobs : tuple of (k_i, >= 2) float64
        Each frame's blobs (``u, v`` first, then ``area`` when known).
    wand_index : (n, 3) int64
        Row of A, B, C in that frame's blobs; -1 where no wand was identified.
    confidence : (n,) float64
    reasons : tuple of str
        ``""`` for a wand frame, else why the frame was skipped.
    static : (m, 3) float64
        Learned static distractors (``u, v, radius_px``).
    image_files : dict frame -> Path
        Raw frames that can be shown (image folders only; empty for videos or without the folder).
    """

    camera: str
    width: int
    height: int
    frames: np.ndarray
    blobs: tuple
    wand_index: np.ndarray
    confidence: np.ndarray
    reasons: tuple
    static: np.ndarray
    image_files: dict

    @property
    def found(self) -> np.ndarray:
        return self.wand_index[:, 0] >= 0


def _image_files(frames_dir) -> dict:
    """``{camera: {frame: image path}}`` of a frames folder's image cameras ({} if unknown)."""
    if frames_dir is None or not Path(frames_dir).is_dir():
        return {}
    from wandcal.stages.ingest import discover_session

    try:
        session = discover_session(frames_dir)
    except ValueError as e:
        log.info("raw frames not shown: %s", e)
        return {}
    return {c.name: {int(f): Path(p) for f, p in zip(c.frames, c.files) if Path(p).suffix.lower() in IMAGE_SUFFIXES}
            for c in session.cameras if c.kind == "images"}


def detection_layers(work_dir, frames_dir=None) -> dict:
    """``{camera: DetectionLayers}`` of a detect stage's work folder.

    Parameters
    ----------
    work_dir : str or Path
        Holds ``cameras.json``, ``blobs.csv`` and ``detect_report.json`` (:func:`wandcal.stages.detect.run_detect`).
    frames_dir : str or Path, optional
        The frames folder detected (default: the one named in ``detect_report.json``, when it
        still exists): its images are shown.

    Raises
    ------
    ValueError
        A missing or unreadable file (named).
    """
    from wandcal.formats.blobs_csv import read_blobs_csv
    from wandcal.stages.detect import DETECT_REPORT, WAND_TRACKS, read_wand_tracks
    from wandcal.formats.json_io import read_cameras_json, read_json

    work = Path(work_dir)
    specs = read_cameras_json(work / "cameras.json")
    report = read_json(work / DETECT_REPORT)
    if not isinstance(report, dict) or "fingerprint" not in report:
        raise ValueError(f"{work / DETECT_REPORT}: not a detect report (no fingerprint)")
    blob_frames = read_blobs_csv(work / "blobs.csv", specs)
    files = _image_files(frames_dir if frames_dir is not None else report.get("frames_dir"))
    saved = read_wand_tracks(work / WAND_TRACKS, str(report.get("fingerprint")))
    if saved is None:
        raise ValueError(f"{work / WAND_TRACKS}: missing, unreadable or from another detection: run wandcal detect "
                         "again")
    out = {}
    for spec in specs:
        bf = blob_frames[spec.name]
        if spec.name not in saved or not np.array_equal(saved[spec.name][0], bf.frames):
            raise ValueError(f"{work / WAND_TRACKS}: camera {spec.name!r} does not match blobs.csv: run wandcal "
                             "detect again")
        _, indices, confidence, reasons, static = saved[spec.name]
        out[spec.name] = DetectionLayers(spec.name, spec.width, spec.height, bf.frames, bf.blobs, indices,
                                         confidence, reasons, static, files.get(spec.name, {}))
    return out


def _radii(blobs: np.ndarray) -> np.ndarray:
    if blobs.shape[1] >= 3:
        return np.maximum(np.sqrt(np.maximum(blobs[:, 2], 0.0) / np.pi), 1.0).astype(np.float32)
    return np.full(blobs.shape[0], 2.0, np.float32)


def _log_points(lg, path: str, times: np.ndarray, per_frame: list, colors, radii=None, draw_order: float = 0.0) -> int:
    """Points2D with a varying number of points per time (``per_frame``: (k_i, 2) arrays)."""
    import rerun as rr

    keep = [i for i, p in enumerate(per_frame) if len(p)]
    if not keep:
        return 0
    pts = np.concatenate([per_frame[i][:, :2] for i in keep])
    counts = np.array([len(per_frame[i]) for i in keep])
    col = np.asarray(colors, np.uint8)
    col = np.tile(col.reshape(1, 4), (pts.shape[0], 1)) if col.ndim == 1 else col
    rad = np.full(pts.shape[0], -2.0, np.float32) if radii is None else np.asarray(radii, np.float32)
    lg.columns(path, "frame", times[keep], rr.Points2D.columns(positions=pts, colors=col, radii=rad).partition(counts))
    lg.static(path, rr.Points2D.from_fields(draw_order=draw_order))
    return int(pts.shape[0])


def log_detection_layers(lg, layer: DetectionLayers, base: str, sample_of_frame=None, *, max_frames: int = 500,
                         max_images: int = 20, wand_layers: bool = True) -> dict:
    """Log one camera's detection under entity ``base`` on the ``frame`` timeline.

    Parameters
    ----------
    lg : wandcal.viz.recording._Log
    layer : DetectionLayers
    base : str
        Entity of the camera's 2-D space (``cameras/<cam>`` or ``world/<cam>/image``).
    sample_of_frame : callable, optional
        Maps camera frame numbers (n,) to times on the ``frame`` timeline (-1: not shown);
        default: the frame numbers themselves.
    max_frames, max_images : int
        Frames drawn (evenly spread) and raw images shown, at most.
    wand_layers : bool
        Also draw the chosen A, B, C (the calibration recording draws them as ``observed``).

    Returns
    -------
    dict
        ``n_frames`` drawn, ``n_images``, ``n_blobs``, ``n_not_wand`` points logged.
    """
    import rerun as rr

    from wandcal.viz.recording import MARKER_COLORS, _evenly

    times = layer.frames if sample_of_frame is None else np.asarray(sample_of_frame(layer.frames), np.int64)
    shown = np.flatnonzero(times >= 0)
    picked = _evenly(shown, max_frames)
    t = times[picked]
    blobs = [np.asarray(layer.blobs[i], np.float64).reshape(-1, max(2, np.shape(layer.blobs[i])[-1]))
             for i in picked]
    n_blobs = _log_points(lg, f"{base}/blobs", t, blobs, BLOB_COLOR,
                          np.concatenate([_radii(b) for b in blobs]) if blobs else None, draw_order=10.0)
    others, wands = [], []
    for i, b in zip(picked, blobs):
        idx = layer.wand_index[i]
        mask = np.ones(b.shape[0], bool)
        if idx[0] >= 0:
            mask[idx] = False
            wands.append(b[idx, :2])
        else:
            wands.append(np.zeros((0, 2)))
        others.append(b[mask, :2])
    n_not = _log_points(lg, f"{base}/not_wand", t, others, NOT_WAND_COLOR, None, draw_order=20.0)
    if wand_layers:
        has = [k for k, w in enumerate(wands) if len(w)]
        if has:
            cols = np.tile(MARKER_COLORS, (len(has), 1))
            lg.columns(f"{base}/wand", "frame", t[has],
                       rr.Points2D.columns(positions=np.concatenate([wands[k] for k in has]), colors=cols,
                                           radii=np.full(3 * len(has), -3.0, np.float32)).partition(np.full(len(has), 3)))
            lg.static(f"{base}/wand", rr.Points2D.from_fields(draw_order=30.0))
            lg.columns(f"{base}/wand/line", "frame", t[has],
                       rr.LineStrips2D.columns(strips=[wands[k] for k in has], colors=np.tile(MARKER_COLORS[1], (len(has), 1)),
                                               radii=np.full(len(has), -1.0, np.float32)))
    if layer.static.shape[0]:
        # No per-point label: a dozen "static" labels over a small camera view hid the image
        # (issue 19's screenshot); the colour is in the summary, the entity path on hover.
        lg.static(f"{base}/static", rr.Points2D(layer.static[:, :2], radii=layer.static[:, 2].astype(np.float32),
                                                colors=[STATIC_COLOR]))
    n_images = 0
    with_image = [i for i in picked if int(layer.frames[i]) in layer.image_files]
    for i in _evenly(np.asarray(with_image, np.int64), max_images):
        path = layer.image_files[int(layer.frames[i])]
        lg.rec.set_time("frame", sequence=int(times[i]))
        lg.rec.log(f"{base}/frame", rr.EncodedImage(path=path, draw_order=-20.0))
        n_images += 1
    if n_images:
        lg.entities.add(f"{base}/frame")
        lg.rec.reset_time()
    return {"n_frames": int(picked.size), "n_images": n_images, "n_blobs": n_blobs, "n_not_wand": n_not}


def _summary(layers: dict, work: Path) -> str:
    lines = [f"# wandcal detection: {work}", "", "| camera | frames | blobs | wand frames | static | skipped |",
             "|---|---:|---:|---:|---:|---|"]
    for name, la in layers.items():
        reasons = {}
        for r in la.reasons:
            if r:
                reasons[r] = reasons.get(r, 0) + 1
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])) or "-"
        lines.append(f"| {name} | {la.frames.size} | {sum(len(b) for b in la.blobs)} | {int(la.found.sum())} | "
                     f"{la.static.shape[0]} | {skipped} |")
    lines += ["", "Colours: A red, B amber, C blue; every blob grey (radius from its area); blobs that are not "
              "the wand magenta; static distractors cyan. Timeline `frame`: each camera's own frame number."]
    return "\n".join(lines)


def write_detection_recording(path, work_dir, frames_dir=None, *, max_frames: int = 500, max_images: int = 20,
                              application_id: str = "wandcal") -> dict:
    """Write a rerun recording of a detect stage's work folder (see the module docstring).

    The file is written under a temporary name and renamed over ``path`` when complete.

    Returns
    -------
    dict
        ``path``, ``cameras`` (per camera what :func:`log_detection_layers` returned),
        ``entities`` (sorted), ``seconds``.

    Raises
    ------
    ValueError
        Missing or unreadable work files (named), or ``path``'s folder missing.
    """
    import rerun as rr
    import rerun.blueprint as rrb

    from wandcal.viz.recording import _entity, open_recording

    t0 = time.perf_counter()
    path, work = Path(path), Path(work_dir)
    if not path.parent.is_dir():
        raise ValueError(f"{path}: folder {path.parent} does not exist")
    layers = detection_layers(work, frames_dir)
    views = [rrb.Spatial2DView(origin=_entity("cameras", n), name=n) for n in layers]
    blueprint = rrb.Blueprint(rrb.Horizontal(
        rrb.Grid(*views, name="cameras"),
        rrb.Vertical(rrb.TimeSeriesView(origin="plots/blobs_per_frame", name="blobs per frame"),
                     rrb.TimeSeriesView(origin="plots/confidence", name="wand confidence"),
                     rrb.TextDocumentView(origin="summary", name="summary")),
        column_shares=[3, 1]), rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"))
    drawn = {}
    with open_recording(path, application_id, blueprint, f"wandcal detection: {work.name}") as lg:
        for name, la in layers.items():
            base = _entity("cameras", name)
            lg.static(base, rr.Boxes2D(mins=[[0.0, 0.0]], sizes=[[la.width, la.height]], colors=[(90, 90, 90)]))
            drawn[name] = log_detection_layers(lg, la, base, max_frames=max_frames, max_images=max_images)
            if la.frames.size:
                p = _entity("plots", "blobs_per_frame", name)
                lg.columns(p, "frame", la.frames, rr.Scalars.columns(scalars=[len(b) for b in la.blobs]))
                lg.static(p, rr.SeriesLines(names=f"{name} blobs"))
            if la.found.any():
                p = _entity("plots", "confidence", name)
                lg.columns(p, "frame", la.frames[la.found], rr.Scalars.columns(scalars=la.confidence[la.found]))
                lg.static(p, rr.SeriesPoints(names=f"{name} confidence", marker_sizes=2.0))
        lg.static("summary", rr.TextDocument(_summary(layers, work), media_type=rr.MediaType.MARKDOWN))
    seconds = time.perf_counter() - t0
    log.info("wrote %s (%d cameras) in %.2f s", path, len(layers), seconds)
    return {"path": str(path), "cameras": drawn, "entities": sorted(lg.entities), "seconds": seconds}
