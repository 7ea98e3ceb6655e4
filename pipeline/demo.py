"""``wandcal demo``: calibrate the committed sample session and compare with its ground truth."""

from __future__ import annotations

import logging
from pathlib import Path

from calib.evaluate import compare_rigs, rig_in_camera_frame
from pipeline.calibrate import format_calibration_summary, run_calibrate
from pipeline.io import read_rig_json
from sample_renders.sample_session import SAMPLE_DIR

log = logging.getLogger(__name__)


def run_demo(out_dir=None, method: str = "bundle") -> dict:
    """Calibrate ``sample_renders/sample`` into ``out_dir`` (default ``./wandcal-demo``).

    Returns the calibration report with ``ground_truth_errors`` added: per camera focal error
    (%), rotation error (deg) and camera-centre error (mm) against ``ground_truth/rig.json``,
    both rigs expressed in the reference camera's frame.
    """
    out_dir = Path("wandcal-demo" if out_dir is None else out_dir)
    truth, wand = read_rig_json(SAMPLE_DIR / "ground_truth" / "rig.json")
    report = run_calibrate(SAMPLE_DIR, out_dir, wand, method=method)
    est, _ = read_rig_json(out_dir / "rig.json")
    errs = compare_rigs(est, rig_in_camera_frame(truth, report["reference"]))
    report["ground_truth_errors"] = {e.name: {"focal_pct": e.focal_pct, "rotation_deg": e.rotation_deg,
                                              "position_mm": e.position_mm} for e in errs}
    report["out_dir"] = str(out_dir)
    return report


def format_demo_summary(report: dict) -> str:
    """The calibration summary, then the errors against the ground truth."""
    lines = [format_calibration_summary(report), "", "error against the ground truth (sample_renders/sample):",
             f"{'camera':<8}  focal_%  rotation_deg  position_mm"]
    for name, e in report["ground_truth_errors"].items():
        lines.append(f"{name:<8}  {e['focal_pct']:7.3f}  {e['rotation_deg']:12.3f}  {e['position_mm']:11.2f}")
    lines.append(f"wrote {Path(report['out_dir']) / 'rig.json'} and {Path(report['out_dir']) / 'report.json'}")
    return "\n".join(lines)
