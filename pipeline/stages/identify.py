"""The identify stage of a user's ``blobs.csv``: unordered blobs in; each camera's wand markers out.

``run_identify`` reads ``blobs.csv`` (:func:`wandcal.formats.blobs_csv.read_blobs_csv`) and
identifies the wand in every camera frame (:func:`wandcal.detectors.ordering.order_blob_frames`,
the code the detect stage runs on the blobs it finds): a 3-marker wand's A, B, C (B's division
ratio tells A from C), a 2-marker wand's ends, tracked per camera and then labelled alike in
every camera (:func:`wandcal.stages.ends.run_ends`: by epipolar votes, or by blob size with
``wand_ends``), or a single LED (:meth:`Wand.led`, marker A, tracked per camera). It writes nothing.
"""

from __future__ import annotations

from wandcal.calib.camera import Wand
from wandcal.detectors.ordering import OrderingResult, order_blob_frames
from wandcal.formats.blobs_csv import read_blobs_csv

__all__ = ["check_identifiable", "identify_blob_frames", "run_identify"]


def check_identifiable(wand: Wand, where, wand_ends=None) -> tuple:
    """``(wand, wand_ends)`` checked for the identification: ``wand_ends`` (``("small", "large")``
    or ``("large", "small")``, :func:`wandcal.stages.ends.check_wand_ends`) only with a 2-marker wand.

    Raises
    ------
    ValueError
        ``"<where>: --wand-ends ..."``: a bad ``wand_ends``, or one given with a 3-marker wand.
    """
    from wandcal.stages.ends import check_wand_ends

    wand_ends = check_wand_ends(wand_ends, "--wand-ends")
    if wand_ends is not None and (wand is None or wand.n_markers != 2):
        raise ValueError(f"{where}: --wand-ends labels a 2-marker wand's ends by size: give it with --wand L (one "
                         "length); a 3-marker wand's B tells its ends apart")
    return wand, wand_ends


def identify_blob_frames(blob_frames: dict, wand: Wand | None, config=None, wand_ends=None) -> tuple:
    """``(OrderingResult, ends report or None)``: :func:`wandcal.detectors.ordering.order_blob_frames`
    of ``{camera: BlobFrames}``, with a 2-marker wand followed by :func:`wandcal.stages.ends.run_ends`."""
    if wand is not None and wand.n_markers == 2:
        from wandcal.stages.ends import run_ends

        return run_ends(order_blob_frames(blob_frames, None, config, two_marker=True), wand_ends)
    if wand is not None and wand.is_led:
        return order_blob_frames(blob_frames, None, config, led=True), None
    return order_blob_frames(blob_frames, None if wand is None else wand.b_fraction, config), None


def run_identify(blobs_path, specs, wand: Wand, config=None, wand_ends=None) -> OrderingResult:
    """The wand's markers in every camera frame of ``blobs_path`` (cameras of ``specs``).

    Parameters
    ----------
    blobs_path : str or Path
        ``blobs.csv``.
    specs : sequence of CameraSpec
        The cameras of ``cameras.json``.
    wand : Wand
        A 3-marker wand's ``b_fraction`` decides which end is A (checked against what the
        frames show); a 2-marker wand's ends are labelled by :func:`wandcal.stages.ends.run_ends`;
        a single LED (:meth:`Wand.led`) is its one blob per frame, tracked.
    config : wandcal.detectors.wand.WandConfig, optional
    wand_ends : ("small", "large") or ("large", "small"), optional
        A 2-marker wand's ends labelled by blob area (A the smaller or the larger).

    Returns
    -------
    OrderingResult
        With a 2-marker wand each camera's counts hold ``ends`` (:mod:`wandcal.stages.ends`).

    Raises
    ------
    ValueError
        A bad ``blobs.csv`` row (the message names the file and line), a ``wand`` whose ratio
        the frames contradict (:func:`wandcal.detectors.ordering.choose_b_fraction`), a wand of
        the other kind than the frames show, a bad ``wand_ends``.
    wandcal.calib.CalibrationError
        A 2-marker wand whose ends cannot be labelled consistently.
    """
    wand, wand_ends = check_identifiable(wand, blobs_path, wand_ends)
    two_marker = wand is not None and wand.n_markers == 2
    return identify_blob_frames(read_blobs_csv(blobs_path, specs, with_area=two_marker), wand, config, wand_ends)[0]
