"""Rerun recordings of a calibration, coverage heat-maps, and the viewer launcher.

:mod:`wandcal.viz` is the one package of wandcal that imports rerun, and only inside functions:
``calib``, ``detectors``, ``wandcal.stages.calibrate`` and ``wandcal.cli`` import without it
(tests/test_layout.py checks the first two, tests/pipeline/test_viz.py the others).

Entity paths of :func:`write_calibration_recording` (3-D in mm, in the rig's world frame; camera
frames are RDF: x right, y down, z forward; pixels are OpenCV ``(u, v)``)::

    world                                 ViewCoordinates of the world frame (static)
    world/axes                            world x, y, z as red, green, blue arrows (static)
    world/origin                          the origin triangle O, X, Y, when given (static)
    world/<cam>                           Transform3D, camera to world (``cam2world``; static); a camera
                                          named axes, origin, wand or volume is ``world/<name> (camera)``
    world/<cam>/image                     Pinhole K, width, height, RDF (static)
    world/<cam>/field                     a fisheye camera's field: its image border's rays, a bowl
                                          frustum_mm deep, and the corners' rays (static; its
                                          Pinhole frustum shows the image plane only)
    world/<cam>/name                      the camera's name, just above and behind its centre (static)
    world/<cam>/image/coverage            coverage heat-map, PNG (static)
    world/<cam>/image/observed            A, B, C (a 2-marker wand: A, C) as seen [frame]
    world/<cam>/image/reprojected         the triangulated wand reprojected       [frame]
    world/<cam>/image/residual            reprojected - observed, x residual_scale [frame]
                                          (default: the median arrow ~10 px long)
    world/<cam>/image/rejected            markers the bundle adjustment left out  [frame]
    world/wand                            A-B-C (A-C) line strip, by residual     [frame]
    world/wand/markers                    the markers, fixed colours              [frame]
    world/volume                          every triangulated marker (static point cloud)
    world/volume/box                      their bounding box (static)
    left_out/<cam>/coverage, observed     cameras of cameras.json left out of the rig
    plots/bundle_cost                     bundle-adjustment cost                  [iteration]
    plots/reproj_px/<cam>                 per-sample RMS marker error of a camera [frame]
    plots/wand_length/ac_mm, nominal_mm   reconstructed and nominal |AC|          [frame]
    view_graph                            GraphNodes/GraphEdges: cameras, shared-frame counts
    view_graph/table                      the same as a markdown table
    summary                               markdown: per-camera RMS, wand score, conventions

Bulk data go through ``send_columns``; the default blueprint is saved with the recording. The
coverage heat-maps live in :mod:`wandcal.viz.coverage` (no rerun there) and are re-exported here.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import time
from pathlib import Path

import numpy as np

from wandcal.calib.camera import Rig, Wand
from wandcal.calib.observations import WandObservations
from wandcal.formats.atomic import WriteError, atomic_path
from wandcal.viz.coverage import camera_sizes, coverage_counts, coverage_png, write_coverage_images

__all__ = ["MARKER_COLORS", "write_calibration_recording", "write_coverage_images", "coverage_counts",
           "coverage_png"]

log = logging.getLogger(__name__)

MARKER_COLORS = np.array([[230, 57, 70, 255], [255, 183, 3, 255], [58, 134, 255, 255]], dtype=np.uint8)
"""RGBA of markers A (red), B (amber) and C (blue), everywhere."""
ORIGIN_COLORS = np.array([[255, 255, 255, 255], [255, 0, 0, 255], [0, 255, 0, 255]], dtype=np.uint8)
"""RGBA of the origin triangle's O (white), X (red, like the x axis) and Y (green, like y)."""
REPROJECTED_COLOR = (255, 255, 255, 255)
RESIDUAL_COLOR = (255, 0, 255, 255)
REJECTED_COLOR = (130, 130, 130, 255)
VOLUME_COLOR = (160, 160, 160, 90)
REFERENCE_COLOR = (255, 200, 0, 255)
CAMERA_COLOR = (58, 134, 255, 255)
NAME_COLOR = (130, 185, 255, 255)
"""The frustums' name labels: a lighter blue than :data:`CAMERA_COLOR`, legible on the label's dark box."""
NAME_OFFSET = (0.0, -0.25, -0.15)
"""Where a camera's name is drawn, in its own frame (RDF), in frustum depths: above (-y) and
behind (-z) the centre, off the frustum's lines, which crossed a label at the centre."""
LEFT_OUT_COLOR = (130, 130, 130, 255)
PATH_EDGE_COLOR = (255, 120, 0, 255)
OTHER_EDGE_COLOR = (150, 150, 150, 255)
MAX_VOLUME_POINTS = 30000
RESERVED_NAMES = ("axes", "origin", "wand", "volume")
MAX_PLAIN_EDGES = 15
"""The view graph draws the edges off the chosen paths while there are at most this many (every
pair of 6 cameras); a 12-camera rig's 66 made a tangle in which the paths were lost
(``view_graph/table`` lists every edge)."""
COUNT_NODE_PULL = 0.3
"""A chosen path's count node sits between its cameras, moved this fraction of the way to the
graph's centre: at the very midpoint of two neighbouring cameras it covered their labels."""


# --------------------------------------------------------------------------- helpers (no rerun)

def _ramp(values, vmax: float) -> np.ndarray:
    """(n, 4) uint8 RGBA: green at 0, yellow at ``vmax / 2``, red at ``vmax`` and above; NaN grey."""
    v = np.asarray(values, dtype=np.float64)
    x = np.clip(v / vmax, 0.0, 1.0) if vmax > 0 else np.zeros_like(v)
    red = np.clip(2.0 * x, 0.0, 1.0)
    green = np.clip(2.0 * (1.0 - x), 0.0, 1.0)
    out = np.stack([255 * red, 220 * green, np.full_like(x, 40.0), np.full_like(x, 255.0)], axis=-1)
    out[~np.isfinite(v)] = REJECTED_COLOR
    return np.round(out).astype(np.uint8)


# --------------------------------------------------------------------------- what the recording shows

def _as_solved(obs: WandObservations, rejected) -> tuple[WandObservations, np.ndarray]:
    """``obs`` as the bundle adjustment solved it, from its ``rejected`` records
    (:func:`wandcal.calib.rejections.without_rejected`): the swapped views with A and C exchanged, and
    ``(n_cams, n_samples, 3)`` bool, the markers that did not count (the whole view once fewer
    than two of its markers count, as the bundle adjustment keeps it no longer). Records of
    cameras or frames not in ``obs`` are passed over."""
    from wandcal.calib.rejections import without_rejected

    frames = {int(f) for f in obs.frames}
    rejected = [r for r in rejected if r.get("camera") in obs.camera_names and int(r["frame"]) in frames]
    repaired = without_rejected(obs, [r for r in rejected if r.get("reason") == "swapped"])
    seen = np.isfinite(repaired.uv[..., 0])
    out = seen & ~np.isfinite(without_rejected(obs, rejected).uv[..., 0])
    out |= (np.sum(seen & ~out, axis=2) < 2)[..., None] & out.any(axis=2, keepdims=True)
    return repaired, out


def _geometry(obs: WandObservations, rig: Rig, result, rejected: np.ndarray) -> dict:
    """Wand points, reprojections and residuals of ``rig`` on ``obs`` (the ``rejected`` markers,
    (n_cams, n_samples, 3) bool, masked), each over the wand's m markers (``obs.marker_names``:
    A, B, C or A, C): ``points`` (n, m, 3), ``uv`` (n_cams, n, m, 2), ``colors`` (m, 4)."""
    from wandcal.calib.evaluate import triangulate_samples
    from wandcal.calib.observations import MARKERS
    from wandcal.calib.projection import project

    index = [MARKERS.index(m) for m in obs.marker_names]
    order = [obs.index(c.name) for c in rig.cameras]
    seen = obs.seen()
    points = getattr(result, "wand_points", None)
    if points is None or np.shape(points) != (obs.n_samples, 3, 3):
        uv = np.where(rejected[..., None], np.nan, obs.uv)
        points = triangulate_samples(rig, WandObservations(obs.camera_names, obs.frames, uv, obs.marker_names))
    points = np.asarray(points, dtype=np.float64)[:, index]
    uv_obs, rej = obs.uv[:, :, index], rejected[:, :, index]
    used = np.all(np.isfinite(points), axis=(1, 2))
    n, m = obs.n_samples, len(index)
    reproj = np.full((len(order), n, m, 2), np.nan)
    err = np.full((len(order), n, m), np.nan)
    for j, (k, cam) in enumerate(zip(order, rig.cameras)):
        valid = seen[k] & used & ~rej[k].all(axis=1)
        if valid.any():
            reproj[j, valid], _ = project(points[valid], cam)
            err[j, valid] = np.where(rej[k, valid], np.nan, np.linalg.norm(reproj[j, valid] - uv_obs[k, valid], axis=-1))
    with np.errstate(invalid="ignore"), _quiet():
        sample_rms = np.sqrt(np.nanmean(err.transpose(1, 0, 2).reshape(n, -1) ** 2, axis=1))
        view_rms = np.sqrt(np.nanmean(err ** 2, axis=2))
    ac = np.linalg.norm(points[:, -1] - points[:, 0], axis=1)
    return {"points": points, "used": used, "order": order, "reproj": reproj, "sample_rms_px": sample_rms,
            "view_rms_px": view_rms, "ac_mm": ac, "rejected": rej, "seen": seen, "uv": uv_obs,
            "colors": MARKER_COLORS[index], "markers": tuple(obs.marker_names)}


@contextlib.contextmanager
def _quiet():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _evenly(index: np.ndarray, n_max: int) -> np.ndarray:
    """At most ``n_max`` entries of ``index``, evenly spread, first and last included."""
    if index.size <= n_max:
        return index
    return index[np.unique(np.round(np.linspace(0, index.size - 1, n_max)).astype(np.int64))]


def _scene_scale_mm(rig: Rig, points: np.ndarray) -> float:
    """Median camera-to-volume distance (mm); the frustum and axis sizes follow it."""
    centers = np.array([c.pose.center for c in rig.cameras])
    finite = points[np.all(np.isfinite(points), axis=(1, 2))].reshape(-1, 3)
    if finite.size:
        d = np.linalg.norm(centers - finite.mean(axis=0), axis=1)
    else:
        d = np.linalg.norm(centers - centers.mean(axis=0), axis=1)
    scale = float(np.median(d)) if d.size else 0.0
    return scale if np.isfinite(scale) and scale > 0 else 1000.0


def _entity(*parts: str) -> str:
    import rerun as rr

    return "/".join(rr.escape_entity_path_part(p) for p in parts)


def camera_entity(name: str, *parts: str) -> str:
    """``world/<cam>/...``: a camera's entity. A camera named like one of the world's own entities
    (:data:`RESERVED_NAMES`) goes to ``world/<name> (camera)`` instead, so that nothing clashes."""
    part = f"{name} (camera)" if name in RESERVED_NAMES else name
    return _entity("world", part, *parts)


# --------------------------------------------------------------------------- logging

@contextlib.contextmanager
def open_recording(path, application_id: str, blueprint, name: str, frames=None):
    """A :class:`_Log` on a new recording stream saved to ``path`` (atomically: a temporary file
    renamed over ``path`` when the block succeeds; on any error nothing is left)."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, make_default=False)
    try:
        with atomic_path(path) as tmp:
            rec.save(str(tmp), default_blueprint=blueprint)
            rec.send_recording_name(name)
            yield _Log(rec, np.zeros(0, np.int64) if frames is None else frames)
            rec.flush()
            rec.disconnect()
    except BaseException as e:
        with contextlib.suppress(Exception):
            rec.disconnect()
        if isinstance(e, RuntimeError) and (err := _rerun_write_error(path, e)) is not None:
            raise err from None
        raise


_OS_ERROR = re.compile(r"\(os error (\d+)\)")


def _rerun_write_error(path, e: RuntimeError):
    """rerun's failure to write a recording (a RuntimeError such as ``Failed to encode LogMsg:
    Failed to write: No space left on device (os error 28)``) as the :class:`WriteError` of
    ``path``; None for another RuntimeError."""
    m = _OS_ERROR.search(str(e))
    if m is None:
        return None
    code = int(m[1])
    return WriteError(code, os.strerror(code), str(path))


class _Log:
    """A recording stream and the entities sent through it (for the returned summary)."""

    def __init__(self, rec, frames: np.ndarray):
        self.rec, self.frames, self.entities = rec, frames, set()

    def static(self, path: str, *archetypes) -> None:
        for a in archetypes:
            self.rec.log(path, a, static=True)
        self.entities.add(path)

    def columns(self, path: str, timeline: str, times, columns) -> None:
        import rerun as rr

        self.rec.send_columns(path, indexes=[rr.TimeColumn(timeline, sequence=np.asarray(times, np.int64))],
                              columns=columns)
        self.entities.add(path)


def auto_residual_scale(residuals_px, target_px: float = 10.0) -> float:
    """A magnification that draws the median residual about ``target_px`` long: a 1-2-5 step
    between 1 and 100,000 (0.01 px residuals of a clean rig would be invisible at 10x)."""
    r = np.linalg.norm(np.asarray(residuals_px, dtype=np.float64).reshape(-1, 2), axis=1)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size == 0:
        return 1.0
    want = target_px / float(np.median(r))
    steps = np.array([1.0, 2.0, 5.0])[None] * 10.0 ** np.arange(0, 6)[:, None]
    steps = steps.ravel()[:16]  # 1 ... 100,000
    return float(steps[np.argmin(np.abs(np.log(steps / want)))])


def _log_world(lg: _Log, rig: Rig, scale_mm: float, axis_mm, origin_triangle) -> None:
    import rerun as rr

    xyz = rr.ViewCoordinates.RDF if rig.world_frame.startswith("camera:") else rr.ViewCoordinates.RIGHT_HAND_Z_UP
    lg.static("world", xyz)
    length = 0.2 * scale_mm if axis_mm is None else float(axis_mm)
    lg.static("world/axes", rr.Arrows3D(vectors=length * np.eye(3), origins=np.zeros((3, 3)),
                                        colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)], labels=["x", "y", "z"]))
    if origin_triangle is not None:
        tri = np.asarray(origin_triangle, dtype=np.float64)
        if tri.shape != (3, 3) or not np.all(np.isfinite(tri)):
            raise ValueError(f"origin_triangle must be three finite 3-D points (3, 3) in mm, got shape {tri.shape}")
        lg.static("world/origin", rr.LineStrips3D([np.vstack([tri, tri[:1]])], colors=[(255, 255, 255)]),
                  rr.Points3D(tri, colors=ORIGIN_COLORS, labels=["O", "X", "Y"], radii=-6.0))


def fisheye_field_strips(cam, depth_mm: float, per_side: int = 16) -> list:
    """Line strips (camera frame, mm) of a camera's field: the rays of its image border at
    ``depth_mm`` along each (one strip, broken where a pixel has no ray) and one strip from the
    centre out along each corner's ray. A rerun Pinhole draws the pinhole's field, which for a
    fisheye lens is far narrower than the lens's (a 170 deg lens of focal f: atan(w / 2f))."""
    from wandcal.calib.projection import image_border_px, pixel_rays

    border = depth_mm * pixel_rays(image_border_px(cam.width, cam.height, per_side), cam.intrinsics)
    strips, run = [], []
    for p in list(border) + [np.full(3, np.nan)]:  # a strip is a run of two or more points with rays
        if np.all(np.isfinite(p)):
            run.append(p)
            continue
        if len(run) > 1:
            strips.append(np.array(run))
        run = []
    for k in range(4):
        corner = border[k * per_side]
        if np.all(np.isfinite(corner)):
            strips.append(np.array([np.zeros(3), corner]))
    return strips


def _log_cameras(lg: _Log, rig: Rig, frustum_mm: float, coverage: dict) -> None:
    import rerun as rr

    for cam in rig.cameras:
        base = camera_entity(cam.name)
        cam2world = cam.pose.inverse()  # X_world = R^T X_cam - R^T t
        lg.static(base, rr.Transform3D(translation=cam2world.t, mat3x3=cam2world.R))
        lg.static(f"{base}/image", rr.Pinhole(image_from_camera=cam.intrinsics.K, width=cam.width, height=cam.height,
                                              camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=frustum_mm))
        lg.static(f"{base}/image/coverage", rr.EncodedImage(contents=coverage[cam.name], media_type="image/png",
                                                            opacity=0.45, draw_order=-10.0))
        if cam.intrinsics.model == "fisheye":
            lg.static(f"{base}/field", rr.LineStrips3D(fisheye_field_strips(cam, frustum_mm), colors=[CAMERA_COLOR]))
        lg.static(f"{base}/name", rr.Points3D(frustum_mm * np.array([NAME_OFFSET]), labels=[cam.name], radii=-4.0,
                                              colors=[NAME_COLOR], show_labels=True))


def _points2d(lg: _Log, path: str, frames, uv: np.ndarray, colors, radius_px: float) -> None:
    """``uv`` (n, m, 2) as one row of m points per frame; ``radius_px`` < 0 is in UI points."""
    import rerun as rr

    n, m = uv.shape[:2]
    if n == 0:
        return
    colors = np.broadcast_to(np.asarray(colors, np.uint8).reshape(-1, 4), (m, 4))
    cols = rr.Points2D.columns(positions=uv.reshape(-1, 2), colors=np.tile(colors, (n, 1)),
                               radii=np.full(m * n, radius_px, np.float32)).partition(np.full(n, m))
    lg.columns(path, "frame", frames, cols)


def _log_images(lg: _Log, obs: WandObservations, rig: Rig, geo: dict, max_2d: int, residual_scale: float) -> dict:
    """The 2-D layers of every rig camera; returns ``{camera: n samples drawn}``."""
    import rerun as rr

    frames, drawn, uv = lg.frames, {}, geo["uv"]
    m = uv.shape[2]
    for j, (k, cam) in enumerate(zip(geo["order"], rig.cameras)):
        base = camera_entity(cam.name, "image")
        picked = _evenly(np.flatnonzero(geo["seen"][k]), max_2d)
        drawn[cam.name] = int(picked.size)
        _points2d(lg, f"{base}/observed", frames[picked], uv[k, picked], geo["colors"], -3.0)
        good = picked[np.all(np.isfinite(geo["reproj"][j, picked]), axis=(1, 2))]
        _points2d(lg, f"{base}/reprojected", frames[good], geo["reproj"][j, good], REPROJECTED_COLOR, -1.5)
        if good.size:
            vec = residual_scale * (geo["reproj"][j, good] - uv[k, good])
            cols = rr.Arrows2D.columns(origins=uv[k, good].reshape(-1, 2), vectors=vec.reshape(-1, 2),
                                       colors=np.tile(RESIDUAL_COLOR, (m * good.size, 1)).astype(np.uint8),
                                       radii=np.full(m * good.size, -0.75, np.float32)).partition(np.full(good.size, m))
            lg.columns(f"{base}/residual", "frame", frames[good], cols)
        out = geo["rejected"][k]
        rejected = _evenly(np.flatnonzero(out.any(axis=1) & geo["seen"][k]), max_2d)
        _points2d(lg, f"{base}/rejected", frames[rejected],
                  np.where(out[rejected, :, None], uv[k, rejected], np.nan), REJECTED_COLOR, -5.0)
    return drawn


def _log_left_out(lg: _Log, obs: WandObservations, left_out, coverage: dict, max_2d: int) -> None:
    """Coverage and observed markers of cameras that are not in the rig (a 2-D space each)."""
    import rerun as rr

    from wandcal.calib.observations import MARKERS

    seen = obs.seen()
    index = [MARKERS.index(m) for m in obs.marker_names]
    for name in left_out:
        base = _entity("left_out", name)
        lg.static(f"{base}/coverage", rr.EncodedImage(contents=coverage[name], media_type="image/png", opacity=0.45,
                                                      draw_order=-10.0))
        k = obs.index(name)
        picked = _evenly(np.flatnonzero(seen[k]), max_2d)
        _points2d(lg, f"{base}/observed", lg.frames[picked], obs.uv[k, picked][:, index], MARKER_COLORS[index], -3.0)


def _log_detection(lg: _Log, detection: dict, rig: Rig, left_out: list, sample_of_frame: dict, max_2d: int) -> dict:
    """The detect stage's layers in each camera's image (rig cameras and those left out)."""
    from wandcal.viz.detection import log_detection_layers

    out = {}
    for name, layer in detection.items():
        if name in rig.names:
            base = camera_entity(name, "image")
        elif name in left_out:
            base = _entity("left_out", name)
        else:
            continue
        out[name] = log_detection_layers(lg, layer, base, sample_of_frame.get(name), max_frames=max_2d,
                                         wand_layers=False)
    return out


def _log_wand(lg: _Log, geo: dict, wand: Wand, residual_max_px) -> int:
    import rerun as rr

    used = np.flatnonzero(geo["used"])
    if used.size == 0:
        return 0
    pts, rms = geo["points"][used], geo["sample_rms_px"][used]
    finite = rms[np.isfinite(rms)]
    vmax = residual_max_px if residual_max_px is not None else (
        float(np.percentile(finite, 99)) if finite.size else 1.0)
    t = lg.frames[used]
    lg.columns("world/wand", "frame", t, rr.LineStrips3D.columns(strips=pts, colors=_ramp(rms, max(vmax, 1e-9)),
                                                                 radii=np.full(used.size, 3.0, np.float32)))
    m = pts.shape[1]
    lg.columns("world/wand/markers", "frame", t,
               rr.Points3D.columns(positions=pts.reshape(-1, 3), colors=np.tile(geo["colors"], (used.size, 1)),
                                   radii=np.full(m * used.size, 6.0, np.float32)).partition(np.full(used.size, m)))
    cloud = pts.reshape(-1, 3)
    cloud = cloud[:: max(1, -(-cloud.shape[0] // MAX_VOLUME_POINTS))]
    lo, hi = pts.reshape(-1, 3).min(axis=0), pts.reshape(-1, 3).max(axis=0)
    lg.static("world/volume", rr.Points3D(cloud, colors=[VOLUME_COLOR], radii=2.0))
    lg.static("world/volume/box", rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[(200, 200, 200)],
                                             labels=[f"{(hi - lo)[0]:.0f} x {(hi - lo)[1]:.0f} x "
                                                     f"{(hi - lo)[2]:.0f} mm"]))
    lg.columns("plots/wand_length/ac_mm", "frame", t, rr.Scalars.columns(scalars=geo["ac_mm"][used]))
    lg.static("plots/wand_length/ac_mm", rr.SeriesPoints(names="|AC| reconstructed (mm)", marker_sizes=2.0))
    ends = lg.frames[[used[0], used[-1]]]
    lg.columns("plots/wand_length/nominal_mm", "frame", ends, rr.Scalars.columns(scalars=[wand.ac_mm, wand.ac_mm]))
    lg.static("plots/wand_length/nominal_mm", rr.SeriesLines(names="|AC| nominal (mm)"))
    return int(used.size)


def _log_series(lg: _Log, rig: Rig, geo: dict, costs) -> int:
    import rerun as rr

    for j, cam in enumerate(rig.cameras):
        rms = geo["view_rms_px"][j]
        ok = np.flatnonzero(np.isfinite(rms))
        if ok.size:
            path = _entity("plots", "reproj_px", cam.name)
            lg.columns(path, "frame", lg.frames[ok], rr.Scalars.columns(scalars=rms[ok]))
            lg.static(path, rr.SeriesPoints(names=f"{cam.name} RMS of {', '.join(geo['markers'])} (px)",
                                            marker_sizes=2.0))
    costs = np.asarray(costs, dtype=np.float64)
    if costs.size:
        lg.columns("plots/bundle_cost", "iteration", np.arange(costs.size), rr.Scalars.columns(scalars=costs))
        lg.static("plots/bundle_cost", rr.SeriesLines(names="bundle cost"))
    return int(costs.size)


def _log_graph(lg: _Log, names, report: dict, rig: Rig) -> int:
    """Cameras as nodes; the edges of the chosen paths through a small node carrying their
    shared-frame count, the other edges plain while there are at most :data:`MAX_PLAIN_EDGES`
    of them (every count is in ``view_graph/table``)."""
    import rerun as rr

    graph = report.get("graph", {})
    edges = [(e["cameras"][0], e["cameras"][1], int(e["n_shared"])) for e in graph.get("edges", [])]
    on_path = set()
    for path in graph.get("paths", {}).values():
        on_path.update(frozenset(p) for p in zip(path[:-1], path[1:]))
    reference = report.get("reference")
    centers = {c.name: c.pose.center for c in rig.cameras}
    plane = [0, 2] if rig.world_frame.startswith("camera:") else [0, 1]  # seen from above
    placed = np.array([centers[n][plane] for n in centers]) if centers else np.zeros((0, 2))
    spread = float(np.ptp(placed, axis=0).max()) if placed.shape[0] > 1 else 1.0
    pos = {n: 400.0 * centers[n][plane] / max(spread, 1e-9) for n in centers}
    for i, n in enumerate(n for n in names if n not in pos):  # left out: a row below
        pos[n] = np.array([100.0 * i, 500.0])
    cams = list(names)
    ids, labels, colors, xy = [], [], [], []
    for n in cams:
        ids.append(n)
        labels.append(n + (" (reference)" if n == reference else ""))
        colors.append(REFERENCE_COLOR if n == reference else CAMERA_COLOR if n in centers else LEFT_OUT_COLOR)
        xy.append(pos.get(n, np.zeros(2)))
    links = []
    plain = sum(frozenset((a, b)) not in on_path for a, b, _ in edges) <= MAX_PLAIN_EDGES
    centre = np.mean([pos[n] for n in centers], axis=0) if centers else np.zeros(2)
    for a, b, count in edges:
        if frozenset((a, b)) not in on_path:  # drawn plain: a label on every edge of a big rig is a tangle
            if plain:
                links.append((a, b))
            continue
        mid = f"{a}|{b}"
        ids.append(mid)
        labels.append(f"{count}")
        colors.append(PATH_EDGE_COLOR)
        half = 0.5 * (pos.get(a, np.zeros(2)) + pos.get(b, np.zeros(2)))
        xy.append(half + COUNT_NODE_PULL * (centre - half))
        links += [(a, mid), (mid, b)]
    radii = [12.0 if i < len(cams) else 5.0 for i in range(len(ids))]
    lg.static("view_graph", rr.GraphNodes(ids, labels=labels, colors=colors, positions=np.array(xy), radii=radii,
                                          show_labels=True))
    if links:
        lg.static("view_graph", rr.GraphEdges(links, graph_type="undirected"))
    rows = ["| camera | camera | shared frames | on a chosen path |", "|---|---|---:|:---:|"]
    rows += [f"| {a} | {b} | {n} | {'yes' if frozenset((a, b)) in on_path else ''} |" for a, b, n in edges]
    rows += ["", "Chosen paths (camera -> ... -> reference):", ""]
    rows += [f"- {' -> '.join(p)}" for p in graph.get("paths", {}).values()]
    rows += [f"- left out: {n}" for n in graph.get("left_out", [])]
    lg.static("view_graph/table", rr.TextDocument("\n".join(rows), media_type=rr.MediaType.MARKDOWN))
    return len(edges)


def _summary_text(report: dict, costs, residual_scale: float, frustum_mm: float, detection: bool = False) -> str:
    from wandcal.stages.coverage_plan import where_to_wave

    def fmt(x, spec):
        return "-" if x is None else format(x, spec)

    lines = [f"# wandcal calibration ({report.get('method', '?')}, reference {report.get('reference', '?')})", "",
             f"overall reprojection RMS **{fmt(report.get('reproj_rms_px'), '.3f')} px**, wand score "
             f"**{fmt(report.get('wand_score_pct'), '.3f')} %** (mean |AC| {fmt(report.get('wand_mean_mm'), '.2f')} mm), "
             f"{report.get('n_samples', '?')} samples, {len(report.get('rejected', []))} views rejected", "",
             "| camera | frames | RMS px | focal px | image covered | wave more in |", "|---|---:|---:|---:|---:|---|"]
    for name, c in report.get("cameras", {}).items():
        cov = c.get("coverage")
        covered = "-" if cov is None else f"{fmt(cov.get('covered_pct'), '.0f')} %"
        wave = "-" if cov is None else where_to_wave(cov) or "nowhere: every region reached"
        lines.append(f"| {name} | {c.get('n_frames')} | {fmt(c.get('reproj_rms_px'), '.3f')} | "
                     f"{fmt(c.get('focal_px'), '.1f')} | {covered} | {wave} |")
    for item in report.get("left_out", []):
        lines.append(f"\nleft out **{item['camera']}**: {item['reason']}")
    if len(costs):
        lines += ["", f"bundle cost {costs[0]:.6g} -> {costs[-1]:.6g} over {len(costs)} iterations (plotted on "
                  "the `iteration` timeline)"]
    lines += ["", "Conventions: millimetres, world frame " + str(report.get("world_frame", "?")) +
              "; cameras RDF (x right, y down, z forward); frustums drawn "
              f"{frustum_mm:.0f} mm deep. Markers A red, B amber, C blue; reprojections white; residual "
              f"arrows magenta, drawn {residual_scale:g}x their length; rejected views grey. The wand line "
              "is green (small residual) to red (the 99th percentile and above)."]
    if detection:
        lines[-1] += (" From the frames: every blob grey, blobs that are not the wand magenta, static "
                      "distractors (reflections the detection set aside) cyan.")
    return "\n".join(lines)


def _trail(n_frames: int):
    """The last ``n_frames`` frames up to the time cursor, on the ``frame`` timeline."""
    import rerun.blueprint as rrb

    return rrb.VisibleTimeRange("frame", start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(n_frames)),
                                end=rrb.TimeRangeBoundary.cursor_relative())


def _blueprint(rig: Rig, left_out: list, trail_3d: int, trail_2d: int):
    import rerun.blueprint as rrb

    views2d = [rrb.Spatial2DView(origin=camera_entity(c.name, "image"), name=c.name, time_ranges=_trail(trail_2d))
               for c in rig.cameras]
    views2d += [rrb.Spatial2DView(origin=_entity("left_out", n), name=f"{n} (left out)", time_ranges=_trail(trail_2d))
                for n in left_out]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="rig and wand (mm)", time_ranges=_trail(trail_3d)),
                rrb.Tabs(rrb.TimeSeriesView(origin="plots/reproj_px", name="reprojection error (px)"),
                         rrb.TimeSeriesView(origin="plots/wand_length", name="wand |AC| (mm)"),
                         rrb.TimeSeriesView(origin="plots/bundle_cost", name="bundle cost (timeline: iteration)")),
                row_shares=[3, 2]),
            rrb.Vertical(
                rrb.Grid(*views2d, name="cameras"),
                rrb.Horizontal(rrb.GraphView(origin="view_graph", name="view graph"),
                               rrb.Tabs(rrb.TextDocumentView(origin="summary", name="summary"),
                                        rrb.TextDocumentView(origin="view_graph/table", name="view graph table"))),
                row_shares=[3, 2]),
            column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"))


def write_calibration_recording(path, *, obs: WandObservations, names, result, rig: Rig, wand: Wand,
                                report: dict, max_2d_samples: int = 500, origin_triangle=None,
                                frustum_mm: float | None = None, axis_mm: float | None = None,
                                residual_scale: float | None = None, residual_max_px: float | None = None,
                                cell_px: int = 32, specs=None, coverage=None, trail_frames: tuple = (30, 100),
                                detection: dict | None = None, sample_of_frame: dict | None = None,
                                application_id: str = "wandcal") -> dict:
    """Write a rerun recording (``.rrd``, with its default blueprint) of a calibration.

    See the module docstring for the entity paths. The file is written to a temporary name in
    ``path``'s folder and renamed over ``path`` once complete, so ``path`` is never half-written.
    Uses its own :class:`rerun.RecordingStream`, never the global one.

    Parameters
    ----------
    path : str or Path
        Target ``.rrd``; its folder must exist.
    obs : WandObservations
        Every observation read (rejected views are drawn grey, not reprojected).
    names : sequence of str
        Every camera of ``cameras.json``; those missing from ``rig`` go under ``left_out/``.
    result : wandcal.calib.bundle.BundleResult or wandcal.calib.paper.PaperCalibration
        ``costs`` (bundle cost per iteration) and ``wand_points`` (n_samples, 3, 3) mm are used
        when present; otherwise the wand is triangulated from ``rig``.
    rig : wandcal.calib.camera.Rig
        The calibrated rig (poses world to camera, mm).
    wand : Wand
    report : dict
        :func:`wandcal.stages.report.build_report` output: ``graph``, ``reference``, ``cameras``,
        ``rejected`` and the overall figures.
    max_2d_samples : int
        Samples drawn per camera in the 2-D views (evenly spread), >= 1.
    origin_triangle : (3, 3) array_like, optional
        World points (mm) of the origin triangle's markers, drawn at ``world/origin``.
    frustum_mm, axis_mm : float, optional
        Frustum depth and world-axis length; default 15 % and 20 % of the median camera distance.
    residual_scale : float, optional
        Residual arrows are drawn this many times their length; default
        :func:`auto_residual_scale` (the median arrow about 10 px long).
    residual_max_px : float, optional
        Residual at which the wand line is fully red (default: 99th percentile of the samples).
    cell_px : int
        Coverage heat-map cell in pixels.
    specs : sequence of CameraSpec, optional
        Image sizes of the cameras left out of ``rig`` (their coverage is skipped without it).
    coverage : dict, optional
        ``{camera: PNG path or bytes}`` of heat-maps already made, each the camera's image size
        (:func:`coverage_png` with ``legend=False``); the others are made so.
    trail_frames : (int, int)
        Frames up to the time cursor that the default blueprint's 3-D and 2-D views show.
    detection : dict, optional
        ``{camera: wandcal.viz.detection.DetectionLayers}`` of a detect stage: each camera's blobs,
        static distractors, blobs that are not the wand and a few raw frames are added to its image
        (:func:`wandcal.viz.detection.log_detection_layers`).
    sample_of_frame : dict, optional
        ``{camera: callable}`` mapping that camera's frame numbers to the ``frame`` timeline (the
        samples of ``obs``; -1 where a frame is in no sample). Default: frame numbers are sample
        numbers (cameras matched by frame number).
    application_id : str

    Returns
    -------
    dict
        ``path``, ``n_cameras`` (frustums), ``n_samples`` (3-D wand samples on the ``frame``
        timeline), ``n_2d_samples`` (``{camera: n}``), ``n_cost_iterations``, ``n_graph_edges``,
        ``left_out``, ``entities`` (sorted paths logged), ``seconds``.

    Raises
    ------
    ValueError
        Bad arguments: a rig camera missing from ``obs``, ``path``'s folder missing.
    """
    import rerun as rr

    t0 = time.perf_counter()
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"{path}: folder {path.parent} does not exist")
    if not isinstance(obs, WandObservations):
        raise ValueError(f"obs must be a wandcal.calib.observations.WandObservations, got {type(obs).__name__}")
    if not isinstance(rig, Rig):
        raise ValueError(f"rig must be a wandcal.calib.camera.Rig, got {type(rig).__name__}")
    if isinstance(max_2d_samples, bool) or not isinstance(max_2d_samples, (int, np.integer)) or max_2d_samples < 1:
        raise ValueError(f"max_2d_samples must be a positive integer, got {max_2d_samples!r}")
    missing = [n for n in rig.names if n not in obs.camera_names]
    if missing:
        raise ValueError(f"rig cameras {', '.join(missing)} are not in the observations")

    obs, rejected = _as_solved(obs, report.get("rejected", []))
    geo = _geometry(obs, rig, result, rejected)
    scale = _scene_scale_mm(rig, geo["points"])
    frustum_mm = 0.15 * scale if frustum_mm is None else float(frustum_mm)
    sizes = {c.name: (c.width, c.height) for c in rig.cameras}
    if specs is not None:
        sizes = {**camera_sizes(specs), **sizes}
    made = {} if coverage is None else dict(coverage)
    coverage = {}
    for n in dict.fromkeys(list(rig.names) + list(names)):
        if n in made:
            coverage[n] = made[n] if isinstance(made[n], bytes) else Path(made[n]).read_bytes()
        elif n in sizes and n in obs.camera_names:
            coverage[n] = coverage_png(obs.uv[obs.index(n)], *sizes[n], cell_px=cell_px, legend=False)[0]
    left_out = [n for n in names if n not in rig.names and n in coverage]

    with open_recording(path, application_id, _blueprint(rig, left_out, *trail_frames),
                        f"wandcal calibration: {path.parent.name}", np.asarray(obs.frames).astype(np.int64)) as lg:
        _log_world(lg, rig, scale, axis_mm, origin_triangle)
        _log_cameras(lg, rig, frustum_mm, coverage)
        if residual_scale is None:
            residual_scale = auto_residual_scale(geo["reproj"] - geo["uv"][geo["order"]])
        n_2d = _log_images(lg, obs, rig, geo, int(max_2d_samples), float(residual_scale))
        _log_left_out(lg, obs, left_out, coverage, int(max_2d_samples))
        n_detect = _log_detection(lg, detection or {}, rig, left_out, sample_of_frame or {}, int(max_2d_samples))
        n_samples = _log_wand(lg, geo, wand, residual_max_px)
        raw = getattr(result, "costs", None)
        costs = [] if raw is None else [np.nan if c is None else float(c) for c in raw]
        n_costs = _log_series(lg, rig, geo, costs)
        n_edges = _log_graph(lg, names, report, rig)
        lg.static("summary", rr.TextDocument(_summary_text(report, costs, residual_scale, frustum_mm, bool(n_detect)),
                                             media_type=rr.MediaType.MARKDOWN))
    seconds = time.perf_counter() - t0
    log.info("wrote %s (%d cameras, %d wand samples) in %.2f s", path, len(rig.cameras), n_samples, seconds)
    return {"path": str(path), "n_cameras": len(rig.cameras), "n_samples": n_samples, "n_2d_samples": n_2d,
            "n_cost_iterations": n_costs, "n_graph_edges": n_edges, "left_out": left_out, "detection": n_detect,
            "residual_scale": float(residual_scale),
            "entities": sorted(lg.entities), "seconds": seconds}
