"""The detect stage's summary for the terminal: one line per camera (frames, unreadable frames,
blobs, static blobs, wand frames; a 2-marker wand's labelling counts), the cameras left out, the
warnings of cameras without any blob (all black, saturated: :mod:`wandcal.stages.detect_checks`),
the repeated frames dropped,
the coverage, and a line when an interrupted detection was resumed (:mod:`wandcal.stages.detect_pieces`).
"""

from __future__ import annotations

__all__ = ["format_detect_summary", "format_ends_counts", "resumed_words"]


def format_ends_counts(ends: dict) -> str:
    """One camera's 2-marker labelling counts (segments, flipped, left out, ambiguous views), as table cells."""
    return (f"{ends['n_segments']:>10}{ends['n_flipped']:>9}{ends['n_unlabelled_segments']:>10}"
            f"{ends['n_ambiguous_views']:>11}")


def resumed_words(resumed: dict) -> str:
    """The summary line of a detection resumed from an interrupted run's pieces (detect_report.json
    ``resumed``), for the detect and the calibrate summaries."""
    return (f"resumed an interrupted detection: {resumed['frames']} frames taken from its {resumed['pieces']} "
            "saved pieces, the others detected")


def format_detect_summary(report: dict) -> str:
    """A short table: per camera frames, unreadable frames, blobs, static blobs, wand frames."""
    ends = report.get("ends")
    if ends:
        wand = f"2-marker wand, ends labelled by {ends['method']}"
    elif report.get("object") == "led":
        wand = "single LED (" + ("inferred: no wand in the frames, one blob in most; give --wand for a wand)"
                                 if report.get("object_source") == "inferred" else "--object led)")
    else:
        wand = f"wand |AB|/|AC| = {report['b_fraction']:.4f} ({report['b_fraction_source']})"
    found = "LED" if report.get("object") == "led" else "wand"
    lines = [f"{len(report['cameras'])} cameras, {report['elapsed_s']:.1f} s ({report['frames_per_s']:.0f} "
             f"frames/s, {report['jobs']} job(s)); {wand}",
             f"{'camera':<12}{'frames':>8}{'unreadable':>12}{'blobs':>9}{'static':>8}{found:>8}"
             + (f"{'segments':>10}{'flipped':>9}{'left out':>10}{'ambiguous':>11}" if ends else "")]
    if report.get("resumed"):
        lines.insert(1, resumed_words(report["resumed"]))
    for n, c in report["cameras"].items():
        lines.append(f"{n:<12}{c['n_frames']:>8}{c['n_unreadable']:>12}{c['n_blobs']:>9}{c.get('n_static', 0):>8}"
                     f"{c.get('n_wand_frames', 0):>8}" + (format_ends_counts(c["ends"]) if ends and "ends" in c else ""))
    for n, why in report["problems"].items():
        lines.append(f"left out {n}: {why}")
    lines.extend(c["warning"] for c in report["cameras"].values() if c.get("warning"))
    lines.extend(f"camera {n!r}: {c['n_duplicates']} frame(s) repeating the frame before them dropped (e.g. frame "
                 f"{c['duplicates'][0]})" for n, c in report["cameras"].items() if c.get("n_duplicates"))
    from wandcal.stages.coverage_plan import coverage_words, pair_words

    lines.extend(coverage_words(report["cameras"], "coverage in detect_report.json and coverage_<camera>.png",
                                "the LED" if report.get("object") == "led" else "the wand"))
    lines.extend(pair_words(report.get("pairs") or []))
    return "\n".join(lines)
