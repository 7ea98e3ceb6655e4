"""The ``wandcal`` command line: argument parsing only; every subcommand calls a ``run_<stage>``.

Exit codes (DESIGN.md): 0 success; 2 bad input (one line ``wandcal: error: <message>`` on stderr,
no traceback); 1 valid data too weak to calibrate (:class:`wandcal.calib.CalibrationError`).
"""

from __future__ import annotations

import os

# One BLAS thread unless the user says otherwise, set before numpy loads its BLAS: the bundle
# adjustment's and the start's dense blocks are small, and threads fighting over 2 cores (or
# over the detection's worker processes) cost more than they bring (wandcal bench scale --quick,
# README Performance).
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from wandcal.calib.camera import Wand  # noqa: E402
from wandcal.calib.checks import check_positive  # noqa: E402
from wandcal.calib.errors import CalibrationError  # noqa: E402

__all__ = ["main", "build_parser", "parse_wand"]

def _two_lengths(text: str, usage: str) -> tuple:
    """``"X,Y"`` -> two finite positive floats, else ValueError ``usage`` + what was given."""
    try:
        values = tuple(float(p) for p in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) != 2 or not all(math.isfinite(x) and x > 0 for x in values):
        raise ValueError(f"{usage}, got {text!r}")
    return values


def parse_wand(text: str) -> Wand:
    """``--wand AB,BC`` (mm, a 3-marker wand) or ``--wand L`` (mm, a 2-marker wand) -> :class:`Wand`
    (:func:`wandcal.api.parse_wand`); ValueError naming ``--wand`` unless ``text`` is one or two
    finite positive numbers separated by a comma."""
    from wandcal.api import parse_wand as parse

    return parse(text, name="--wand")


def _calibration_object(args, required: bool) -> Wand | None:
    """``--wand AB,BC|L`` or ``--object led`` -> :class:`Wand` (:meth:`Wand.led` for the LED);
    both given, or neither where one is ``required``: ValueError saying which to give."""
    if args.object == "led":
        if args.wand is not None:
            raise ValueError("--object led (a single LED) and --wand describe two calibration objects: give one")
        return Wand.led()
    if args.wand is None:
        if required:
            raise ValueError("say what was waved: --wand AB,BC (a 3-marker wand, mm, e.g. --wand 70,140), --wand L "
                             "(a 2-marker wand's length, mm) or --object led (a single LED, no metric scale)")
        return None
    return parse_wand(args.wand)


def _add_object(parser) -> None:
    parser.add_argument("--object", choices=["wand", "led"], default="wand",
                        help="what was waved: wand (default; its markers given by --wand) or led, a single bright "
                             "point (one moving blob per frame): the rig is then known up to scale only")


def _add_wand_ends(parser) -> None:
    parser.add_argument("--wand-ends", metavar="small,large", default=None,
                        help="a 2-marker wand whose balls differ in size: label its ends by blob area, small,large "
                        "meaning A is the smaller ball (or large,small); by default the ends are labelled by "
                        "epipolar votes across the cameras")


def _cmd_calibrate(args) -> int:
    from wandcal.api import calibrate
    from wandcal.calib.paper import PaperConfig

    wand = _calibration_object(args, required=True)
    changes = {k: check_positive(getattr(args, k), f"--{k}") for k in ("rho1", "rho2") if getattr(args, k) is not None}
    diameter = 0.0 if args.marker_diameter is None else check_positive(args.marker_diameter, "--marker-diameter")
    if diameter and args.method == "paper":
        logging.getLogger(__name__).warning("--marker-diameter is for the bundle adjustment: --method paper treats "
                                            "the markers as points")
    cal = calibrate(args.input, wand, out=args.out, method=args.method, intrinsics=args.intrinsics,
                    intrinsics_from=args.intrinsics_from,
                    reference=args.reference, origin=args.origin, origin_legs_mm=_origin_legs(args),
                    origin_below=args.origin_below,
                    marker_diameter_mm=diameter, jobs=args.jobs, scheduler=args.scheduler, rerun=args.rerun,
                    overwrite=args.overwrite, paper_config=dataclasses.replace(PaperConfig(), **changes),
                    wand_ends=args.wand_ends, scale=args.scale)
    print(cal.summary())
    out = Path(args.out)
    print(f"wrote {out / 'rig.json'} and {out / 'report.json'}")
    if "recording" in cal.report:
        print(f"wrote {cal.report['recording']['path']} and coverage_<camera>.png (open it with: wandcal view "
              f"{cal.report['recording']['path']})")
    return 0


def _cmd_view(args) -> int:
    from wandcal.viz.viewer import run_view

    return run_view(args.file, web=args.web, bind=args.bind)


def _origin_legs(args) -> tuple:
    """``--origin-legs`` (default 400,300), refused without ``--origin``: it would do nothing."""
    legs = _legs("400,300" if args.origin_legs is None else args.origin_legs)
    if args.origin_legs is not None and args.origin is None:
        raise ValueError("--origin-legs is given without --origin DIR (the origin triangle's frames): it would be "
                         "ignored")
    return legs


def _legs(text: str) -> tuple:
    """``--origin-legs X,Y``: the origin triangle's leg lengths in mm."""
    return _two_lengths(text, "--origin-legs must be two positive lengths |OX|,|OY| in mm (e.g. 400,300)")


def _cmd_detect(args) -> int:
    from wandcal.api import detect
    from wandcal.stages.detect import format_detect_summary

    wand = _calibration_object(args, required=False)
    report = detect(args.frames, args.out, wand=wand, jobs=args.jobs, rerun=args.rerun, scheduler=args.scheduler,
                    wand_ends=args.wand_ends, watch=args.watch, watch_until=args.watch_until)
    print(format_detect_summary(report))
    print(f"wrote {Path(args.out) / 'observations.csv'}, blobs.csv, cameras.json, coverage_<camera>.png and "
          "detect_report.json")
    if args.rerun:
        print(f"wrote {report['recording']['path']} (open it with: wandcal view {report['recording']['path']})")
    if report.get("watch_recording"):
        print(f"wrote {report['watch_recording']['path']}: the coverage as it grew, "
              f"{report['watch_recording']['n_updates']} updates")
    return 0


def _cmd_bench(args) -> int:
    from wandcal.bench import tables as bench

    if args.seeds is not None and args.seeds <= 0:
        raise ValueError(f"--seeds must be a positive integer, got {args.seeds}")
    if args.repeat is not None and args.repeat <= 0:
        raise ValueError(f"--repeat must be a positive integer, got {args.repeat}")
    report = bench.run_bench(args.kind, seeds=args.seeds, quick=args.quick, cases=args.cases, seed=args.seed,
                             sizes=args.sizes, memory=args.memory, peers=args.peers, repeat=args.repeat)
    print(bench.format_bench_table(report))
    return 0


def _cmd_render(args) -> int:
    from wandcal.render_cmd import format_render_summary, run_render

    sync = {k: v for k, v in (("max_offset_frames", args.sync_offset), ("jitter_ms", args.jitter_ms),
                              ("clock_ppm", args.clock_ppm)) if v is not None}
    report = run_render(args.scene, args.out, seed=args.seed, n_frames=args.frames, progress=True, video=args.video,
                        sync=sync)
    print(format_render_summary(report))
    return 0


def _cmd_demo(args) -> int:
    from wandcal.demo import format_demo_summary, run_demo

    print(format_demo_summary(run_demo(out_dir=args.out)))
    return 0


def _cmd_export(args) -> int:
    from wandcal.api import export

    report = export(args.rig, args.format, args.out)
    files = report.get("files") or [report["path"]]
    print(f"wrote {', '.join(files)} ({report['format']}, {report['n_cameras']} cameras)")
    return 0


def _image_size(text: str) -> tuple:
    """``--image-size W,H``: every camera's image size in pixels."""
    try:
        values = tuple(int(part) for part in str(text).split(","))
    except ValueError:
        values = ()
    if len(values) != 2 or min(values) <= 0:
        raise ValueError(f"--image-size must be the width and height in pixels, W,H (e.g. 2560,1600), got {text!r}")
    return values


def _cmd_import(args) -> int:
    from wandcal.stages.imports import ImportConfig, format_import_summary, run_import

    config = ImportConfig(background=args.background, axis=args.axis, profile=args.profile,
                          image_size=None if args.image_size is None else _image_size(args.image_size),
                          pixel_origin=args.pixel_origin)
    print(format_import_summary(run_import(args.kind, args.wandpoints, args.out, config)))
    return 0


def _add_detection_workers(parser) -> None:
    """``--jobs`` and ``--scheduler``: where the detect stage runs (detect, and calibrate from frames)."""
    parser.add_argument("--jobs", type=int, default=1, metavar="N", help="detection worker processes (default 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="detect on a Dask distributed cluster "
                        "(tcp://host:8786; local or local:N for a local one; needs pip install 'wandcal[dask]', and "
                        "every worker must see the frames at the same path)")


def build_parser() -> argparse.ArgumentParser:
    """The ``wandcal`` argument parser with its subcommands."""
    parser = argparse.ArgumentParser(prog="wandcal", description="Calibrate a multi-camera rig from a waved "
                                     "wand (three collinear markers, or two): raw frames or point files in, "
                                     "rig.json and report.json out.", epilog="Start with: wandcal demo")
    from wandcal import __version__

    parser.add_argument("--version", action="version", version=f"wandcal {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=0, help="more log messages (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    cal = sub.add_parser("calibrate", parents=[common], help="calibrate a rig from a frames folder or a work folder",
                         description="Calibrate from a frames folder (detected into OUT_DIR/work first) or from "
                         "INPUT/cameras.json and INPUT/observations.csv; write OUT_DIR/rig.json and "
                         "OUT_DIR/report.json.")
    cal.add_argument("input", metavar="INPUT", help="frames folder (one sub-folder or video per camera), or a work "
                     "folder with cameras.json and observations.csv or blobs.csv")
    cal.add_argument("-o", "--out", metavar="OUT_DIR", required=True, help="output folder")
    cal.add_argument("--wand", metavar="AB,BC|L", help="the wand: a 3-marker wand's spacings "
                     "|AB|,|BC| in mm (e.g. 70,140), or a 2-marker wand's length L in mm (e.g. 289.6; its ends are "
                     "markers A and C: from frames or blobs.csv, labelled alike in every camera by epipolar "
                     "votes, or by size with --wand-ends); or --object led")
    _add_object(cal)
    cal.add_argument("--scale", metavar="A,B=MM|RIG.json", help="a single LED (--object led) fixes no scale: the "
                     "distance in mm between the centres of cameras A and B sets it (e.g. cam1,cam3=2450), or the "
                     "rig.json of a wand calibration of the same cameras (their distances); without it (or --origin) "
                     "the rig is up to scale")
    _add_wand_ends(cal)
    cal.add_argument("--method", choices=["bundle", "paper"], default="bundle",
                     help="bundle (default): the paper's method refined by a global bundle adjustment; "
                          "paper: Fu, Quan and Cai's method alone")
    cal.add_argument("--intrinsics", choices=["auto", "f", "f+pp", "f+pp+k2", "full", "fisheye", "fixed", "prior",
                                              "free"],
                     default="auto", help="camera model of the bundle adjustment (auto: chosen by held-out error; "
                     "fisheye: OpenCV's fisheye lens model for every camera, f, pp and k1..k4); "
                     "with known intrinsics (--intrinsics-from, or the work folder's intrinsics.json): fixed (held), "
                     "prior (the default: they start the fit and act as a prior, the model chosen as auto does; a "
                     "model name: that model with the prior) or free (they only start the fit)")
    cal.add_argument("--intrinsics-from", metavar="FILE", help="known K and distortion per camera, matched by name "
                     "(a subset is fine): an easyWand camera profile (cam1..camN), an anipose calibration.toml, an "
                     "OpenCV FileStorage yml (wandcal export --format opencv), a rig.json or an intrinsics.json; "
                     "overrides the work folder's intrinsics.json")
    cal.add_argument("--marker-diameter", type=float, metavar="MM",
                     help="diameter of the wand's spherical markers in mm: the bundle adjustment then fits the "
                          "centres of the spheres' images, which lie up to (radius/depth)^2 farther out than the "
                          "images of their centres (default: markers as points)")
    cal.add_argument("--reference", metavar="NAME", help="camera whose frame is the world frame")
    cal.add_argument("--origin", metavar="DIR", help="frames of the origin triangle (one sub-folder or video per "
                     "camera): express the rig with X, Y along its legs and Z = X x Y")
    cal.add_argument("--origin-legs", metavar="X,Y", help="the triangle's leg lengths |OX|,|OY| "
                     "in mm (default 400,300)")
    cal.add_argument("--origin-below", action="store_true", help="the cameras look at the origin triangle from "
                     "below: accept Z pointing away from every camera (otherwise refused as swapped legs or a "
                     "mirrored triangle)")
    _add_detection_workers(cal)
    cal.add_argument("--rho1", type=float, metavar="X", help="weight rho1 of the paper's cost (6)")
    cal.add_argument("--rho2", type=float, metavar="Y", help="weight rho2 of the paper's cost (6)")
    cal.add_argument("--rerun", action="store_true", help="also write OUT_DIR/recording.rrd (a rerun recording "
                     "of every step) and OUT_DIR/coverage_<camera>.png")
    cal.add_argument("--overwrite", action="store_true", help="recompute every stage (by default the detection, "
                     "the paper's start and the bundle adjustment are reused from OUT_DIR/work when their inputs and "
                     "settings are unchanged)")
    cal.set_defaults(handler=_cmd_calibrate)

    view = sub.add_parser("view", parents=[common], help="open a recording in the rerun viewer",
                          description="Open FILE (e.g. OUT_DIR/recording.rrd) in the rerun viewer.")
    view.add_argument("file", metavar="FILE", help="a .rrd recording")
    view.add_argument("--web", action="store_true", help="serve the web viewer instead (no display needed)")
    view.add_argument("--bind", metavar="ADDR", help="with --web: the address the viewer's servers listen on "
                      "(default 127.0.0.1, this machine only; e.g. 0.0.0.0 to reach it from another machine)")
    view.set_defaults(handler=_cmd_view)

    det = sub.add_parser("detect", parents=[common], help="find the wand in every frame of a frames folder",
                         description="Detect blobs and the wand in FRAMES_DIR/<camera>/<frame>.png (or one video "
                         "per camera); write WORK_DIR/blobs.csv, observations.csv, cameras.json and "
                         "detect_report.json.")
    det.add_argument("frames", metavar="FRAMES_DIR", help="one sub-folder (or video) per camera")
    det.add_argument("-o", "--out", metavar="WORK_DIR", required=True, help="work folder to write")
    det.add_argument("--wand", metavar="AB,BC|L", help="marker spacings |AB|,|BC| in mm (default: the ratio is "
                     "estimated from the frames), or a 2-marker wand's length L in mm (its ends labelled alike in "
                     "every camera)")
    _add_object(det)
    _add_wand_ends(det)
    _add_detection_workers(det)
    det.add_argument("--rerun", action="store_true", help="also write WORK_DIR/recording.rrd: blobs, the chosen "
                     "A, B, C, blobs that are not the wand, static distractors and a few raw frames per camera")
    det.add_argument("--watch", action="store_true", help="follow FRAMES_DIR while it is being written: detect each "
                     "new frame as it lands and print each camera's coverage (frames, wand frames, image covered, "
                     "regions to wave in) live; Ctrl-C stops, then the frames present are detected as usual")
    det.add_argument("--watch-until", type=float, metavar="SECONDS", help="with --watch: stop after SECONDS without "
                     "a new frame (for scripts)")
    det.set_defaults(handler=_cmd_detect)

    render = sub.add_parser("render", parents=[common], help="render a procedural wand session with ground truth",
                            description="Render a synthetic session (IR frames of a waved wand, the origin "
                            "triangle's capture and the ground truth in DIR/ground_truth/) from a preset or a "
                            "scene file.")
    render.add_argument("scene", metavar="PRESET|SCENE.toml",
                        help="ci-small, paper6, studio12, stress, ci-small-2m, studio12-2m (a 2-marker wand), "
                             "ci-small-led, studio12-led (a single LED), wide (fisheye lenses) or a TOML file")
    render.add_argument("-o", "--out", metavar="DIR", required=True, help="session folder to write")
    render.add_argument("--seed", type=int, default=0, help="random seed (the session is deterministic for it)")
    render.add_argument("--frames", type=int, metavar="N", help="number of frames (default: the preset's)")
    render.add_argument("--video", nargs="?", const="ffv1", choices=("ffv1", "mp4"), help="write each camera as one "
                        "video with DIR/<camera>.timestamps.csv instead of PNG folders: ffv1 (the default) a lossless "
                        "DIR/<camera>.avi, mp4 a lossy DIR/<camera>.mp4 (H.264 where OpenCV can write it, else "
                        "MPEG-4 Part 2; the codec used is in the summary)")
    render.add_argument("--sync-offset", type=int, metavar="N", help="unsynchronised cameras: each camera starts up "
                        "to N frames before or after the session clock (sync.max_offset_frames; true offsets in "
                        "DIR/ground_truth/faults.json)")
    render.add_argument("--jitter-ms", type=float, metavar="MS", help="per-frame time-stamp jitter, standard "
                        "deviation in ms (sync.jitter_ms)")
    render.add_argument("--clock-ppm", type=float, metavar="PPM", help="largest camera clock-rate error in parts per "
                        "million (sync.clock_ppm)")
    render.set_defaults(handler=_cmd_render)

    bench = sub.add_parser("bench", parents=[common], help="benchmarks, printed as tables",
                           description="paper: the paper's simulations beside its numbers; detect: blob "
                           "detection against OpenCV and scikit-image; scale: calibration time and memory for 2 to "
                           "48 cameras; e2e: rendered sessions calibrated from their frames; fuzz: every input "
                           "file's reader under random corruption; lens: the auto camera model on wide radial "
                           "and fisheye rigs beside the true lens family.")
    bench.add_argument("kind", choices=["paper", "scale", "detect", "e2e", "fuzz", "lens"], help="which benchmark")
    bench.add_argument("--seeds", type=int, metavar="N", help="number of random scenes")
    bench.add_argument("--quick", action="store_true", help="a smaller, faster run")
    bench.add_argument("--cases", type=int, metavar="N", help="fuzz: corrupted files per reader (default 1000)")
    bench.add_argument("--seed", type=int, metavar="S",
                       help="fuzz: the random seed (default 0); e2e: the renders' (default 11)")
    bench.add_argument("--sizes", metavar="CAMSxSAMPLES,...", help="scale: these rings only, e.g. 24x5000,48x20000")
    bench.add_argument("--repeat", type=int, metavar="N", help="scale: run each size N times and print the medians "
                       "(default 1)")
    bench.add_argument("--memory", action="store_true",
                       help="detect: the detect stage's peak memory on 10k, 30k and 100k frames of one camera instead")
    bench.add_argument("--peers", action="store_true", help="scale: aniposelib's bundle adjustment on the same "
                       "observations beside ours (pip install 'wandcal[bench]')")
    bench.set_defaults(handler=_cmd_bench)

    demo = sub.add_parser("demo", parents=[common], help="calibrate the committed sample session",
                          description="Detect and calibrate the committed 3-camera sample (frames and origin "
                          "triangle) into OUT_DIR (default ./wandcal-demo) and print the errors against its ground "
                          "truth.")
    demo.add_argument("-o", "--out", metavar="OUT_DIR", help="output folder (default ./wandcal-demo)")
    demo.set_defaults(handler=_cmd_demo)

    export = sub.add_parser("export", parents=[common],
                            help="write a rig.json for anipose, OpenCV, Pose2Sim, DLTdv, easyWand or Argus",
                            description="Convert RIG_JSON (e.g. OUT_DIR/rig.json) into another tool's calibration "
                            "file, by default next to it: calibration.toml (anipose, mm), calibration.yml (OpenCV "
                            "FileStorage, mm), Calib.toml (Pose2Sim, metres), or 11 DLT coefficients per camera "
                            "for undistorted pixels with a camera profile holding the distortion beside them: "
                            "dltCoefs.csv + dltCoefs_profile.txt (DLTdv 8, top-left 1-based pixels), "
                            "easywand_dltCoefs.csv + easywand_profile.txt (easyWand, top-left) or "
                            "argus-dlt-coefficients.csv + argus-clicker-profile.txt (Argus, bottom-left origin).")
    export.add_argument("rig", metavar="RIG_JSON", help="a rig.json written by wandcal calibrate")
    export.add_argument("--format", required=True, metavar="anipose|opencv|pose2sim|dlt|easywand|argus|mcsc",
                        help="the file format to write (mcsc: MultiCamSelfCal's camera<k>.Pmat.cal, basename<k>.rad, "
                        "Res.dat, camera_order.txt in a folder, for flydra/braid)")
    export.add_argument("-o", "--out", metavar="FILE", help="output file, for mcsc a folder (default: next to "
                        "RIG_JSON, mcsc: RIG_JSON's folder/mcsc)")
    export.set_defaults(handler=_cmd_export)

    from wandcal.stages.imports import IMPORT_KINDS

    imp = sub.add_parser("import", parents=[common], help="import easyWand, DLTdv, Argus or MultiCamSelfCal point "
                         "files into a work folder",
                         description="Convert another tool's wand points (DLTdv's column layout: pt1_cam1_X,pt1_cam1_Y,"
                         "...), background and axis points and camera profile into WORK_DIR (cameras.json, "
                         "observations.csv, points.csv, axis.csv, intrinsics.json) in wandcal's pixel convention, "
                         "cameras named cam1..camN in the files' column order.")
    imp.add_argument("kind", choices=IMPORT_KINDS, help="the tool that wrote the files")
    imp.add_argument("wandpoints", metavar="WANDPOINTS.csv|MCSC_DIR", help="wand points: 2 points per row (the wand's "
                     "ends, markers A and C) or 3 (A, B, C), one row per frame; for mcsc the MultiCamSelfCal folder "
                     "(points.dat, IdMat.dat, Res.dat, optionally camera_order.txt and .rad files: one LED, marker A)")
    imp.add_argument("-o", "--out", metavar="WORK_DIR", required=True, help="work folder to write")
    imp.add_argument("--background", metavar="FILE", help="background points (static, one per row) -> points.csv")
    imp.add_argument("--axis", metavar="FILE", help="easyWand axis points (Argus reference points) -> axis.csv")
    imp.add_argument("--profile", metavar="FILE", help="camera profile, one row per camera: cam f width height cx cy "
                     "AR [k1 k2 t1 t2 k3] -> image sizes and intrinsics.json")
    imp.add_argument("--image-size", metavar="W,H", help="every camera's image size in pixels (without --profile)")
    imp.add_argument("--pixel-origin", choices=["top-left", "bottom-left"], help="the files' pixel origin, MATLAB's "
                     "1-based pixels: top-left (DLTdv 8; the default for easywand and dltdv) or bottom-left, y up "
                     "(DLTdv 1-7, Argus: its default; needs the image height)")
    imp.set_defaults(handler=_cmd_import)
    return parser


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def main(argv=None) -> int:
    """Run ``wandcal`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2), message already printed
        return e.code if isinstance(e.code, int) else 0
    logging.basicConfig(level=max(logging.DEBUG, logging.WARNING - 10 * args.verbose), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.handler(args)
    except CalibrationError as e:
        print(f"wandcal: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as e:
        print(f"wandcal: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wandcal: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
