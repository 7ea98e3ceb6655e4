"""The rerun recording of a calibration that failed after its detection: what was found, so that
the viewer can show why (issue 19: "every failure after detection leaves a recording").

There is no rig to draw, so the recording is 2-D: per camera its coverage, the wand markers it
saw and (from frames) the detect stage's layers; the cameras' shared wand samples as a graph and
a table (the view graph the start could not use); the error in words. Entity paths::

    cameras/<cam>/coverage                coverage heat-map, PNG (static)
    cameras/<cam>/observed                A, B, C (a 2-marker wand: A, C) as seen      [frame]
    cameras/<cam>/blobs, not_wand, ...    the detect stage's layers (frames input)     [frame]
    shared                                GraphNodes/GraphEdges: samples both cameras see whole (more
                                          than MAX_PLAIN_EDGES pairs: the strongest links only)
    shared/table                          every pair's count as a markdown table
    summary                               markdown: the error and what was found
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from wandcal.calib.coverage import REGION_NAMES, image_coverage
from wandcal.calib.observations import MARKERS, WandObservations
from wandcal.calib.viewgraph import shared_counts
from wandcal.viz.coverage import camera_sizes, coverage_png
from wandcal.viz.recording import (CAMERA_COLOR, COUNT_NODE_PULL, MARKER_COLORS, MAX_PLAIN_EDGES, OTHER_EDGE_COLOR,
                                   _entity, _evenly, _points2d, _trail, open_recording)

__all__ = ["write_failure_recording"]


def _blueprint(names, trail_2d: int):
    import rerun.blueprint as rrb

    views = [rrb.Spatial2DView(origin=_entity("cameras", n), name=n, time_ranges=_trail(trail_2d)) for n in names]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*views, name="cameras"),
            rrb.Vertical(rrb.TextDocumentView(origin="summary", name="why it failed"),
                         rrb.Horizontal(rrb.GraphView(origin="shared", name="shared wand samples"),
                                        rrb.TextDocumentView(origin="shared/table", name="shared samples table")),
                         row_shares=[1, 1]),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))


ALL_REGIONS = [name for row in REGION_NAMES for name in row]


def _summary(error: str, obs: WandObservations, names, sizes, M: np.ndarray) -> str:
    from wandcal.stages.coverage_plan import where_to_wave

    rows = ["# The calibration failed", "", error, "", "## What was found", "",
            "| camera | wand samples seen whole | image covered | wave more in |", "|---|---:|---:|---|"]
    for n in names:
        if n not in obs.camera_names:
            rows.append(f"| {n} | 0 | - | - |")
            continue
        k = obs.index(n)
        cov = image_coverage(obs.uv[k], *sizes[n]) if n in sizes else None
        wave = "-" if cov is None else where_to_wave({"missing": cov.missing, "regions": ALL_REGIONS}) or \
            "nowhere: every region reached"
        rows.append(f"| {n} | {int(M[k, k])} | {'-' if cov is None else f'{cov.covered_pct:.0f} %'} | {wave} |")
    rows += ["", "A pair of cameras needs 8 or more samples seen whole by both to be calibrated: the "
             "'shared wand samples' view shows which pairs have them."]
    return "\n".join(rows)


def _strongest_links(names, M: np.ndarray) -> set:
    """Index pairs ``(i, j)``, i < j, of a maximum spanning forest of the pairs sharing samples
    (weight ``M_ij``): the strongest links that join the cameras that can be joined."""
    import networkx as nx

    G = nx.Graph()
    G.add_nodes_from(range(len(names)))
    G.add_weighted_edges_from((i, j, int(M[i, j])) for i in range(len(names)) for j in range(i + 1, len(names))
                              if M[i, j] > 0)
    return {tuple(sorted(e)) for e in nx.maximum_spanning_edges(G, weight="weight", data=False)}


def _log_shared(lg, obs: WandObservations, M: np.ndarray) -> int:
    """Cameras on a circle, each pair sharing samples joined through a node with the count; with
    more than :data:`MAX_PLAIN_EDGES` such pairs (66 on 12 cameras: a tangle of labels) only the
    strongest links (:func:`_strongest_links`). Every pair is in ``shared/table``. Returns the
    number of pairs sharing samples."""
    import rerun as rr

    names = list(obs.camera_names)
    angle = 2 * np.pi * np.arange(len(names)) / max(len(names), 1)
    xy = 300.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ids, labels, colors, pos, links = list(names), [f"{n} ({int(M[i, i])})" for i, n in enumerate(names)], \
        [CAMERA_COLOR] * len(names), list(xy), []
    rows = ["| camera | camera | samples seen whole by both |", "|---|---|---:|"]
    pairs = [(i, j) for i in range(len(names)) for j in range(i + 1, len(names)) if M[i, j] > 0]
    drawn = set(pairs) if len(pairs) <= MAX_PLAIN_EDGES else _strongest_links(names, M)
    for i, j in pairs:
        rows.append(f"| {names[i]} | {names[j]} | {int(M[i, j])} |")
        if (i, j) not in drawn:
            continue
        mid = f"{names[i]}|{names[j]}"
        ids.append(mid)
        labels.append(str(int(M[i, j])))
        colors.append(OTHER_EDGE_COLOR)
        half = 0.5 * (xy[i] + xy[j])
        pos.append(half - COUNT_NODE_PULL * half)  # the circle's centre is the origin
        links += [(names[i], mid), (mid, names[j])]
    if not pairs:
        rows.append("| - | - | no pair of cameras saw the wand at the same time |")
    elif len(drawn) < len(pairs):
        rows += ["", f"The graph draws the {len(drawn)} strongest links joining the cameras (a maximum spanning "
                 f"forest) of the {len(pairs)} pairs; this table lists them all."]
    lg.static("shared", rr.GraphNodes(ids, labels=labels, colors=colors, positions=np.array(pos),
                                      radii=[12.0 if i < len(names) else 5.0 for i in range(len(ids))],
                                      show_labels=True))
    if links:
        lg.static("shared", rr.GraphEdges(links, graph_type="undirected"))
    lg.static("shared/table", rr.TextDocument("\n".join(rows), media_type=rr.MediaType.MARKDOWN))
    return len(pairs)


def write_failure_recording(path, *, obs: WandObservations, names, specs, error: str, detection: dict | None = None,
                            sample_of_frame: dict | None = None, max_2d_samples: int = 500, cell_px: int = 32,
                            trail_frames: int = 100, application_id: str = "wandcal") -> dict:
    """Write a rerun recording (``.rrd``, atomically) of what a failed calibration had found.

    Parameters
    ----------
    path : str or Path
        Target ``.rrd``; its folder must exist.
    obs : WandObservations
        The synchronised wand samples.
    names : sequence of str
        Every camera of ``cameras.json``.
    specs : sequence of CameraSpec
        Image sizes.
    error : str
        The failure, in words (drawn as the summary).
    detection, sample_of_frame : dict, optional
        The detect stage's layers per camera and the frame -> sample maps, as for
        :func:`wandcal.viz.recording.write_calibration_recording`.

    Returns
    -------
    dict
        ``path``, ``n_cameras``, ``n_shared_pairs``, ``entities``, ``seconds``.
    """
    import rerun as rr

    from wandcal.viz.detection import log_detection_layers

    t0 = time.perf_counter()
    path = Path(path)
    names = list(names)
    sizes = camera_sizes(specs)
    M = shared_counts(obs)
    seen = obs.seen()
    index = [MARKERS.index(m) for m in obs.marker_names]
    frames = np.asarray(obs.frames).astype(np.int64)
    with open_recording(path, application_id, _blueprint(names, int(trail_frames)),
                        f"wandcal calibration (failed): {path.parent.name}", frames) as lg:
        for n in names:
            base = _entity("cameras", n)
            if n in obs.camera_names:
                k = obs.index(n)
                if n in sizes:
                    png = coverage_png(obs.uv[k], *sizes[n], cell_px=cell_px, legend=False)[0]
                    lg.static(f"{base}/coverage", rr.EncodedImage(contents=png, media_type="image/png", opacity=0.45,
                                                                  draw_order=-10.0))
                picked = _evenly(np.flatnonzero(seen[k]), int(max_2d_samples))
                _points2d(lg, f"{base}/observed", lg.frames[picked], obs.uv[k, picked][:, index],
                          MARKER_COLORS[index], -3.0)
            if detection and n in detection:
                log_detection_layers(lg, detection[n], base, (sample_of_frame or {}).get(n),
                                     max_frames=int(max_2d_samples), wand_layers=False)
        n_pairs = _log_shared(lg, obs, M)
        lg.static("summary", rr.TextDocument(_summary(error, obs, names, sizes, M), media_type=rr.MediaType.MARKDOWN))
    return {"path": str(path), "n_cameras": len(names), "n_shared_pairs": n_pairs, "entities": sorted(lg.entities),
            "seconds": time.perf_counter() - t0}
