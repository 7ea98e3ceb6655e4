"""Blueprints (``.rbl``) for the screenshots of a calibration recording (make_screenshots.sh).

    python docs/screenshots/blueprints.py OUT/rig.json DIR CAMERA

writes ``DIR/full.rbl`` (the recording's own default layout), ``DIR/world.rbl`` (the 3-D view
alone), ``DIR/graph.rbl`` (the view graph alone), ``DIR/summary.rbl`` (the summary alone) and
``DIR/camera.rbl`` (CAMERA's image alone: its coverage, the uncovered regions named, and the
wand's last 100 frames). Each holds the time cursor at the last
frame (``play_state="following"``): a recording opens playing from frame 0, and a screenshot
taken while it loads would show the plots empty. Opened beside the recording
(``rerun OUT/recording.rrd DIR/world.rbl``), a blueprint of the same application id
(``wandcal``) replaces the default one. Not run by the tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import rerun.blueprint as rrb

from wandcal.formats.json_io import read_rig_json
from wandcal.viz.recording import _blueprint, _trail, camera_entity


def _time_panel():
    return rrb.TimePanel(timeline="frame", state="collapsed", play_state="following")


def main(rig_json: str, out_dir: str, camera: str) -> None:
    rig, _ = read_rig_json(rig_json)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    full = _blueprint(rig, [], 30, 100)
    full.time_panel = _time_panel()
    full.save("wandcal", str(out / "full.rbl"))
    panels = (rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), _time_panel())
    world = rrb.Blueprint(rrb.Spatial3DView(origin="world", name="rig and wand (mm)", time_ranges=_trail(30)),
                          *panels)
    world.save("wandcal", str(out / "world.rbl"))
    graph = rrb.Blueprint(rrb.GraphView(origin="view_graph", name="view graph"), *panels)
    graph.save("wandcal", str(out / "graph.rbl"))
    summary = rrb.Blueprint(rrb.TextDocumentView(origin="summary", name="summary"), *panels)
    summary.save("wandcal", str(out / "summary.rbl"))
    if camera not in rig.names:
        sys.exit(f"camera {camera!r} is not in {rig_json} (cameras: {', '.join(rig.names)})")
    image = rrb.Blueprint(rrb.Spatial2DView(origin=camera_entity(camera, "image"), name=camera,
                                            time_ranges=_trail(100)), *panels)
    image.save("wandcal", str(out / "camera.rbl"))


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: python docs/screenshots/blueprints.py OUT/rig.json DIR CAMERA")
    main(*sys.argv[1:])
