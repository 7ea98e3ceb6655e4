"""What the screenshots of issue 19 (docs/screenshots/) showed was hard to read, and its mending:
the view graph of a big rig, the uncovered regions named in the coverage image.

Recordings are read back as in tests/pipeline/test_viz.py.
"""

from __future__ import annotations

from itertools import combinations
from types import SimpleNamespace

import numpy as np
import pytest

from wandcal.calib.coverage import REGION_NAMES, image_coverage
from wandcal.viz import recording as viz
from wandcal.viz.coverage import coverage_png

pytest.importorskip("rerun")

from tests.pipeline.test_viz import _column, _read  # noqa: E402


def _graph_recording(tmp_path, scene):
    """A recording of ``scene``'s true rig whose report joins every pair of cameras, the chosen
    paths a star on cam0; returns ``(nodes, edges, summary)`` of ``view_graph``."""
    names = list(scene.rig.names)
    edges = [{"cameras": [a, b], "n_shared": 40 + i} for i, (a, b) in enumerate(combinations(names, 2))]
    report = {"reference": "cam0", "rejected": [], "cameras": {},
              "graph": {"edges": edges, "paths": {n: [n, "cam0"] for n in names[1:]}}}
    path = tmp_path / "graph.rrd"
    summary = viz.write_calibration_recording(path, obs=scene.obs, names=names, result=SimpleNamespace(costs=()),
                                              rig=scene.rig, wand=scene.wand, report=report, max_2d_samples=5)
    data = _read(path)
    (ids,) = _column(data["/view_graph"], "GraphNodes:node_ids")
    (xy,) = _column(data["/view_graph"], "GraphNodes:positions")
    (links,) = _column(data["/view_graph"], "GraphEdges:edges")
    return dict(zip(ids, np.asarray(xy, np.float64))), links, summary


@pytest.mark.parametrize("n_cams", [6, 8])
def test_view_graph_of_a_big_rig_draws_the_chosen_paths_only(tmp_path, scene_factory, n_cams):
    """6 cameras: 15 pairs, the 10 off the star drawn plain (the limit); 8 cameras: 28 pairs,
    the 21 off the star left out, only the star's 7 drawn (each through its count node)."""
    scene = scene_factory(n_cams=n_cams, n_samples=20)
    nodes, links, summary = _graph_recording(tmp_path, scene)
    n_pairs, n_path = n_cams * (n_cams - 1) // 2, n_cams - 1
    assert summary["n_graph_edges"] == n_pairs and len(nodes) == n_cams + n_path
    n_plain = n_pairs - n_path if n_pairs - n_path <= viz.MAX_PLAIN_EDGES else 0
    assert len(links) == 2 * n_path + n_plain
    assert (n_cams == 6) == (n_plain > 0)


def test_count_nodes_sit_inside_the_ring_of_cameras(tmp_path, scene_factory):
    """A count node lies between its two cameras pulled towards the graph's centre, so that two
    neighbouring cameras' labels are not covered: each is COUNT_NODE_PULL of the way from the
    edge's midpoint to the centre. The recording stores positions as float32: on a layout about
    400 units wide that is 3e-5 a unit, so 1e-4 is the bound (measured: up to 9e-6)."""
    scene = scene_factory(n_cams=5, n_samples=20)
    nodes, _, _ = _graph_recording(tmp_path, scene)
    cams = [n for n in nodes if "|" not in n]
    centre = np.mean([nodes[n] for n in cams], axis=0)
    mids = [n for n in nodes if "|" in n]
    assert len(mids) == 4
    for mid in mids:
        a, b = mid.split("|")
        half = 0.5 * (nodes[a] + nodes[b])
        np.testing.assert_allclose(nodes[mid], half + viz.COUNT_NODE_PULL * (centre - half), rtol=0, atol=1e-4)
        assert np.linalg.norm(nodes[mid] - centre) < np.linalg.norm(half - centre)


TEXT_BGR = (150, 150, 255)


@pytest.mark.parametrize("legend", [True, False])
def test_missing_regions_are_named_in_the_coverage_image(legend):
    """Markers only in the top-left ninth of a 1280 x 1024 image: the eight other regions are
    missing, each gets its name written at its centre in the text colour, the covered one none."""
    import cv2

    rng = np.random.default_rng(0)
    uv = rng.uniform([0.0, 0.0], [1280 / 3 - 1, 1024 / 3 - 1], (400, 2))
    cov = image_coverage(uv, 1280, 1024)
    assert set(cov.missing) == {n for row in REGION_NAMES for n in row} - {"top left"}
    img = cv2.imdecode(np.frombuffer(coverage_png(uv, 1280, 1024, camera="cam4", legend=legend)[0], np.uint8),
                       cv2.IMREAD_COLOR)
    img = img[img.shape[0] - 1024:]  # below the title band
    text = np.all(img == TEXT_BGR, axis=-1)
    for i in range(3):
        for j in range(3):
            block = text[i * 1024 // 3:(i + 1) * 1024 // 3, j * 1280 // 3:(j + 1) * 1280 // 3]
            if (i, j) == (0, 0):
                assert not block.any()
            else:  # the name's glyphs, their rows around the region's middle row (measured:
                # 295 to 1067 pixels exactly in the text colour, 19-26 rows, 2.5-6 px off the middle)
                rows = np.flatnonzero(block.any(axis=1))
                assert block.sum() > 50 and abs(rows.mean() - block.shape[0] / 2) < 30, REGION_NAMES[i][j]


def test_camera_names_sit_off_the_frustum(tmp_path, scene_factory):
    """Each name is drawn behind its camera (z < 0 in the camera's RDF frame, so outside the
    frustum, which lies ahead at 0 < z <= its depth) and above it (y < 0), where no frustum line
    crosses it; the frustum depth scales the offset (given here: 300 mm)."""
    scene = scene_factory(n_cams=3, n_samples=20)
    path = tmp_path / "names.rrd"
    viz.write_calibration_recording(path, obs=scene.obs, names=list(scene.rig.names), result=None, rig=scene.rig,
                                    wand=scene.wand, report={}, frustum_mm=300.0, max_2d_samples=5)
    data = _read(path)
    for cam in scene.rig.names:
        (xyz,) = _column(data[f"/world/{cam}/name"], "Points3D:positions")
        (labels,) = _column(data[f"/world/{cam}/name"], "Points3D:labels")
        assert labels == [cam]
        x, y, z = np.asarray(xyz[0], np.float64)
        assert x == 0 and -300 < y < 0 and -300 < z < 0


def test_summary_says_how_much_each_camera_covered_and_where_to_wave():
    """The recording's summary table carries report.json's coverage: the covered percentage and
    the regions still to reach (in coverage_plan.where_to_wave's words); '-' without coverage."""
    report = {"cameras": {
        "cam0": {"n_frames": 10, "reproj_rms_px": 0.1, "focal_px": 900.0,
                 "coverage": {"covered_pct": 41.6, "missing": ["bottom left", "bottom"],
                              "regions": {n: 0.0 for row in REGION_NAMES for n in row}}},
        "cam1": {"n_frames": 10, "reproj_rms_px": 0.1, "focal_px": 900.0,
                 "coverage": {"covered_pct": 90.0, "missing": [], "regions": {}}},
        "cam2": {"n_frames": 10, "reproj_rms_px": 0.1, "focal_px": 900.0}}}
    text = viz._summary_text(report, [], 10.0, 300.0)
    assert "| image covered | wave more in |" in text
    assert "| cam0 | 10 | 0.100 | 900.0 | 42 % | bottom left, bottom |" in text
    assert "| cam1 | 10 | 0.100 | 900.0 | 90 % | nowhere: every region reached |" in text
    assert "| cam2 | 10 | 0.100 | 900.0 | - | - |" in text
    assert "static distractors" not in text and "static distractors" in viz._summary_text(report, [], 10, 300, True)


def test_strongest_links_are_a_maximum_spanning_forest():
    """Hand-made counts: the forest keeps 1-2 (50), 0-1 (10) and 1-3 (2), not 0-2 (9, which
    would close a loop) or 2-3 (1); two separate pairs stay two links, one per component."""
    from wandcal.viz.failure import _strongest_links

    M = np.zeros((4, 4), np.int64)
    for (i, j), n in {(0, 1): 10, (0, 2): 9, (1, 2): 50, (2, 3): 1, (1, 3): 2}.items():
        M[i, j] = M[j, i] = n
    assert _strongest_links(list("abcd"), M) == {(1, 2), (0, 1), (1, 3)}
    M = np.zeros((4, 4), np.int64)
    M[0, 1] = M[1, 0] = 5
    M[2, 3] = M[3, 2] = 7
    assert _strongest_links(list("abcd"), M) == {(0, 1), (2, 3)}


@pytest.mark.parametrize("n_cams", [5, 8])
def test_failure_recording_of_a_big_rig_draws_its_strongest_links(tmp_path, scene_factory, n_cams):
    """5 cameras: their 10 pairs all drawn; 8 cameras: 28 pairs, a tangle, so only the 7 links of
    the maximum spanning tree are drawn, and the table lists all 28 and says so."""
    from wandcal.viz.failure import write_failure_recording

    scene = scene_factory(n_cams=n_cams, n_samples=30)
    path = tmp_path / "failed.rrd"
    summary = write_failure_recording(path, obs=scene.obs, names=list(scene.rig.names), specs=scene.rig.cameras,
                                      error="test", max_2d_samples=5)
    n_pairs = n_cams * (n_cams - 1) // 2
    assert summary["n_shared_pairs"] == n_pairs  # in this scene every pair shares samples
    data = _read(path)
    (ids,) = _column(data["/shared"], "GraphNodes:node_ids")
    (links,) = _column(data["/shared"], "GraphEdges:edges")
    n_drawn = n_pairs if n_pairs <= viz.MAX_PLAIN_EDGES else n_cams - 1
    assert len(ids) == n_cams + n_drawn and len(links) == 2 * n_drawn
    (table,) = _column(data["/shared/table"], "TextDocument:text")
    assert table[0].count("\n| cam") == n_pairs
    assert ("strongest links" in table[0]) == (n_drawn < n_pairs)
