"""MultiCamSelfCal's files (Svoboda et al.): its input folder read, its outputs written.

MultiCamSelfCal (MCSC) calibrates a rig from one LED waved in the dark. Its input folder holds
plain text matrices, numbers separated by white space, one matrix row per line (MATLAB's
``save -ascii``; Octave's ``#`` comment lines are skipped):

``points.dat``
    ``3 N`` rows by ``F`` columns: per camera (in ``Res.dat``'s order) the rows ``x``, ``y``,
    ``1`` of the LED's pixel in each frame (column), ``NaN`` where it was not seen (braid's
    ``braidz-mcsc`` writes ``-1`` in all three rows instead, with ``IdMat`` 0).
``IdMat.dat``
    ``N`` rows by ``F`` columns, 1 where the camera saw the LED in that frame, else 0.
``Res.dat``
    ``N`` rows ``width height`` (pixels).
``camera_order.txt`` (optional)
    The cameras' names, one a line (flydra's and braid's camera ids).
``<basename><k>.rad`` (optional)
    Known intrinsics of camera ``k`` (1-based), ``<basename>`` the configuration's ``Basename``
    (``multicamselfcal.cfg``, ``[Files]``): nine lines ``K11 = v`` ... ``K33 = v`` (row by row),
    then ``kc1 = v`` ... ``kc4 = v``, Bouguet's ``k1 k2 p1 p2`` (OpenCV's first four; MCSC's
    ``undoradial`` appends ``k3 = 0``), each line perhaps ending in ``;``. ``K`` is in
    ``points.dat``'s pixels; with the files MCSC undistorts the points before calibrating, so its
    projection matrices are for undistorted pixels.

Its outputs, read by flydra and braid (pymvg's ``MultiCameraSystem.from_mcsc``), are per camera
``camera<k>.Pmat.cal`` (the 3 x 4 projection matrix ``P``, any scale), ``Res.dat``,
``camera_order.txt`` and ``basename<k>.rad``; :func:`export_mcsc` writes those.

Pixel convention (:data:`MCSC_PIXEL_SHIFT_PX`, the one place it is converted)
    MCSC's files do not say where their pixel origin is. The producers and consumers in use today
    all pass OpenCV pixels through unchanged: strawlab's Python wrapper copies ROS/OpenCV
    camera_info ``K`` into the ``.rad`` files as they are, braid writes its 2-D detections into
    ``points.dat`` as they are, and pymvg/flydra read ``Pmat.cal`` and ``.rad`` as OpenCV
    intrinsics. So the files are read as wandcal's convention (OpenCV: ``(0, 0)`` the centre of
    the top-left pixel, ``u`` right, ``v`` down), shift 0. MCSC's own MATLAB LED finder
    (``getpoint.m``, regionprops centroids) gives MATLAB's 1-based pixels instead: its
    ``points.dat`` reads 1 px right and down of the truth here, which moves each principal point
    by the same pixel and leaves the rest of a calibration unchanged. Not pinned down by any
    document found; ``wandcal import mcsc`` says so in its summary.

References
----------
.. [1] T. Svoboda, D. Martinec, T. Pajdla, "A convenient multi-camera self-calibration for
   virtual environments", PRESENCE 14(4), 407-422 (2005).
.. [2] strawlab/MultiCamSelfCal: ``CommonCfgAndIO/loaddata.m`` and ``read_configuration.m``
   (file names, ``basename%d.rad``, ``camera%d.Pmat.cal``), ``RadialDistortions/readradfile.m``
   (the ``.rad`` layout), ``OutputFunctions/savecalpar.m``, ``python/multicamselfcal``.
.. [3] pymvg ``MultiCameraSystem.from_mcsc``; strand-braid ``braidz-mcsc``. Only the layouts are
   taken, no code.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wandcal.calib.camera import Intrinsics, Rig
from wandcal.formats.files import check_input_file, read_text

__all__ = ["MCSC_PIXEL_SHIFT_PX", "McscFolder", "read_dat_matrix", "read_rad_file", "read_mcsc_folder",
           "opencv_from_mcsc_pixels", "mcsc_from_opencv_pixels", "pixel_map", "pmat_text", "rad_text",
           "export_mcsc", "imported_names", "PMAT_NAME", "RAD_NAME"]

log = logging.getLogger(__name__)

MCSC_PIXEL_SHIFT_PX = 0.0
"""MCSC's pixel minus wandcal's (OpenCV) pixel, on both axes (module docstring): 0, the files
taken as OpenCV pixels; 1.0 would be MATLAB's 1-based pixels."""

PMAT_NAME = "camera{k}.Pmat.cal"
RAD_NAME = "{basename}{k}.rad"
EXPORT_BASENAME = "basename"
"""The ``.rad`` basename of the export: the name pymvg/flydra read and strawlab's wrapper writes."""

_RAD_KEYS = tuple(f"K{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)) + ("kc1", "kc2", "kc3", "kc4")
_RAD_FILE = re.compile(r"^(?P<stem>.*?)(?P<k>[0-9]+)\.rad$")


# ------------------------------------------------------------------------------------ pixel convention

def opencv_from_mcsc_pixels(xy) -> np.ndarray:
    """MCSC pixels (..., 2) as wandcal's (OpenCV) pixels: ``u = x - shift``, ``v = y - shift``."""
    return np.asarray(xy, dtype=np.float64) - MCSC_PIXEL_SHIFT_PX


def mcsc_from_opencv_pixels(uv) -> np.ndarray:
    """The inverse of :func:`opencv_from_mcsc_pixels`."""
    return np.asarray(uv, dtype=np.float64) + MCSC_PIXEL_SHIFT_PX


def pixel_map() -> np.ndarray:
    """The 3 x 3 ``A`` with ``(x, y, 1) = A (u, v, 1)`` (:func:`mcsc_from_opencv_pixels`): MCSC's
    ``K`` is ``A K`` and its ``P`` is ``A K [R | t]``."""
    return np.array([[1.0, 0.0, MCSC_PIXEL_SHIFT_PX], [0.0, 1.0, MCSC_PIXEL_SHIFT_PX], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------------------- reading

def read_dat_matrix(path, what: str, integers: bool = False) -> tuple[np.ndarray, list[int]]:
    """A white-space separated matrix file (MATLAB's ``save -ascii``).

    Blank lines and lines starting with ``#`` or ``%`` are skipped; ``NaN``/``nan`` are numbers.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for the messages (``"points.dat (3 rows per camera x frames)"``).
    integers : bool
        Every value must be a whole number (``Res.dat``, ``IdMat.dat``).

    Returns
    -------
    matrix : (rows, cols) float64
    lines : list of int
        Each row's 1-based line in the file.

    Raises
    ------
    ValueError
        One line naming the file (and line, value): missing, not UTF-8, no rows, a value that is
        not a number (an infinity is not one), rows of different lengths.
    """
    path = check_input_file(path, what)
    text = read_text(path, what)
    rows, lines = [], []
    for line, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped[0] in "#%":
            continue
        tokens = stripped.replace(",", " ").split()
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            values = None
        if values is None or np.isinf(values).any():
            for j, token in enumerate(tokens):
                try:
                    x = float(token)
                except ValueError:
                    x = math.inf
                if math.isinf(x):
                    raise ValueError(f"{path}: line {line}, value {j + 1}: not a number: {token!r}") from None
        if integers:
            bad = np.flatnonzero(~(values == np.round(values)))
            if bad.size:
                raise ValueError(f"{path}: line {line}, value {bad[0] + 1}: must be a whole number, got "
                                 f"{tokens[bad[0]]!r}")
        if rows and values.size != rows[0].size:
            raise ValueError(f"{path}: line {line} has {values.size} values, line {lines[0]} has {rows[0].size} "
                             f"(ragged rows: {what})")
        rows.append(values)
        lines.append(line)
    if not rows:
        raise ValueError(f"{path}: empty (expected {what})")
    return np.stack(rows), lines


def _basename_of_cfg(folder: Path) -> str | None:
    """``[Files] Basename`` of ``folder/multicamselfcal.cfg``, or None."""
    cfg = folder / "multicamselfcal.cfg"
    if not cfg.is_file():
        return None
    try:
        text = cfg.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return None
    m = re.search(r"^\s*Basename\s*:\s*(\S+)\s*$", text, flags=re.MULTILINE)
    return m.group(1) if m else None


def read_rad_file(path) -> tuple[Intrinsics, list[str]]:
    """A MultiCamSelfCal ``.rad`` file (module docstring) as wandcal intrinsics.

    ``K`` is converted like the pixels (:func:`pixel_map`); ``kc1 .. kc4`` are OpenCV's
    ``k1, k2, p1, p2``, ``k3 = 0``. A ``kc5`` line (Bouguet's k3) is ignored with a warning, as
    MCSC's reader ignores it.

    Returns
    -------
    intrinsics : Intrinsics
    warnings : list of str

    Raises
    ------
    ValueError
        One line naming the file (and line): missing, a line other than ``name = number[;]``, a
        name other than K11..K33, kc1..kc5, a name twice or missing, a ``K`` with skew or a third
        row other than ``0 0 1``, a focal length that is not positive.
    """
    path = check_input_file(path, "a MultiCamSelfCal .rad file")
    text = read_text(path, "a MultiCamSelfCal .rad file")
    values, warnings = {}, []
    for line, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped[0] in "#%":
            continue
        m = re.fullmatch(r"(?P<key>[A-Za-z0-9_]+)\s*=\s*(?P<value>[^;]+?)\s*;?", stripped)
        if m is None:
            raise ValueError(f"{path}: line {line}: expected 'NAME = number' (K11 .. K33, kc1 .. kc4), got {raw!r}")
        key = m["key"]
        if key not in _RAD_KEYS + ("kc5",):
            raise ValueError(f"{path}: line {line}: unknown name {key!r} (expected K11 .. K33, kc1 .. kc4)")
        if key in values:
            raise ValueError(f"{path}: line {line}: {key} given twice")
        try:
            x = float(m["value"])
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise ValueError(f"{path}: line {line}: {key} is not a finite number: {m['value']!r}")
        values[key] = x
    missing = [k for k in _RAD_KEYS if k not in values]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)} (a .rad file gives K11 .. K33 and kc1 .. kc4)")
    if values.get("kc5", 0.0) != 0.0:
        warnings.append(f"{path}: kc5 = {values['kc5']:g} ignored (MultiCamSelfCal's model has kc1 .. kc4, k3 = 0)")
    K_file = np.array([[values[f"K{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
    K = np.linalg.solve(pixel_map(), K_file)
    dist = np.array([values["kc1"], values["kc2"], values["kc3"], values["kc4"], 0.0])
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{path}: focal lengths K11, K22 must be positive, got {K_file[0, 0]:g}, {K_file[1, 1]:g}")
    try:
        return Intrinsics.from_K(K, dist), warnings
    except ValueError as e:
        raise ValueError(f"{path}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew K12), got "
                         f"{K_file.tolist()}") from e


def _rad_files(folder: Path, n_cams: int) -> dict:
    """``{camera index (0-based): path}`` of the folder's ``.rad`` files (module docstring).

    The configuration's ``Basename`` names them where ``multicamselfcal.cfg`` gives one and such
    files exist; otherwise every ``.rad`` file must share one ``<basename>`` (several are
    ambiguous). A number outside 1..N is refused.
    """
    found = {}
    for p in sorted(folder.glob("*.rad")):
        m = _RAD_FILE.match(p.name)
        if m is not None and p.is_file():
            found.setdefault(m["stem"], {})[int(m["k"])] = p
    if not found:
        return {}
    basename = _basename_of_cfg(folder)
    if basename is not None and basename in found:
        chosen = found[basename]
    elif len(found) == 1:
        (chosen,) = found.values()
    else:
        stems = ", ".join(repr(s) for s in sorted(found))
        raise ValueError(f"{folder}: .rad files of several basenames ({stems}) and no multicamselfcal.cfg Basename "
                         "naming one of them: keep one camera's set")
    for k, p in chosen.items():
        if not 1 <= k <= n_cams:
            raise ValueError(f"{p}: camera number {k} is not among points.dat's {n_cams} cameras (1..{n_cams})")
    return {k - 1: p for k, p in sorted(chosen.items())}


@dataclass(frozen=True, eq=False)
class McscFolder:
    """A MultiCamSelfCal input folder, read and checked (:func:`read_mcsc_folder`).

    Attributes
    ----------
    folder : Path
    sizes : (n_cams, 2) int64
        ``Res.dat``'s width, height.
    uv : (n_cams, n_frames, 2) float64
        The LED in wandcal's pixels where ``IdMat.dat`` says seen and ``points.dat`` gives finite
        coordinates; NaN elsewhere.
    n_seen_without_point : (n_cams,) int64
        ``IdMat.dat`` 1 but ``points.dat`` NaN (not used).
    n_point_not_seen : (n_cams,) int64
        ``points.dat`` finite but ``IdMat.dat`` 0 (not used; braid's -1 placeholders count here).
    names : tuple of str or None
        ``camera_order.txt``'s names, if the file is there.
    intrinsics : dict camera index -> Intrinsics
        From the ``.rad`` files.
    rad_paths : dict camera index -> Path
    warnings : tuple of str
    """

    folder: Path
    sizes: np.ndarray
    uv: np.ndarray
    n_seen_without_point: np.ndarray
    n_point_not_seen: np.ndarray
    names: tuple | None
    intrinsics: dict
    rad_paths: dict
    warnings: tuple

    @property
    def n_cams(self) -> int:
        return int(self.sizes.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.uv.shape[1])


def _read_camera_order(path: Path, n_cams: int, res_path: Path) -> tuple:
    text = read_text(path, "camera_order.txt (one camera name a line)")
    names = tuple(line.strip() for line in text.splitlines() if line.strip())
    if len(names) != n_cams:
        raise ValueError(f"{path}: {len(names)} camera names, but {res_path} has {n_cams} cameras (one "
                         "'width height' row each): the two must list the same cameras")
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"{path}: camera name(s) {', '.join(twice)} listed twice")
    return names


def read_mcsc_folder(folder) -> McscFolder:
    """Read and check a MultiCamSelfCal input folder (module docstring).

    Raises
    ------
    ValueError
        One line naming the file (and line or camera): ``folder`` not a folder; ``points.dat``,
        ``IdMat.dat`` or ``Res.dat`` missing, empty, not numbers or ragged; ``Res.dat`` rows
        other than two positive whole numbers; ``points.dat`` rows other than 3 per ``Res.dat``
        camera; ``IdMat.dat`` of another shape than (cameras, frames) or values other than 0, 1;
        a third row that is not 1 (or NaN) where ``IdMat.dat`` says seen; a point outside its
        image by more than a pixel (a wrong ``Res.dat`` or pixel convention); ``camera_order.txt``
        listing another number of cameras or a name twice; a bad ``.rad`` file.
    """
    from wandcal.formats.observations_csv import BOUNDS_MARGIN_PX

    folder = Path(folder)
    if not folder.exists():
        raise ValueError(f"{folder}: folder not found (expected MultiCamSelfCal's points.dat, IdMat.dat, Res.dat)")
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder (wandcal import mcsc takes the folder holding points.dat, "
                         "IdMat.dat and Res.dat)")
    warnings = []
    res_path, points_path, id_path = folder / "Res.dat", folder / "points.dat", folder / "IdMat.dat"
    res, res_lines = read_dat_matrix(res_path, "Res.dat (one 'width height' row per camera)", integers=True)
    if res.shape[1] != 2:
        raise ValueError(f"{res_path}: line {res_lines[0]} has {res.shape[1]} values, expected 2 (width height)")
    bad = np.flatnonzero(np.any(res <= 0, axis=1))
    if bad.size:
        raise ValueError(f"{res_path}: line {res_lines[bad[0]]}: width and height must be positive, got "
                         f"{res[bad[0], 0]:g} {res[bad[0], 1]:g}")
    sizes = res.astype(np.int64)
    n_cams = sizes.shape[0]
    order_path = folder / "camera_order.txt"
    names = _read_camera_order(order_path, n_cams, res_path) if order_path.exists() else None

    W, w_lines = read_dat_matrix(points_path, "points.dat (rows x, y, 1 per camera, one column per frame)")
    if W.shape[0] != 3 * n_cams:
        extra = "" if W.shape[0] % 3 == 0 else ", not a multiple of 3"
        raise ValueError(f"{points_path}: {W.shape[0]} rows{extra}; expected 3 per camera (x, y, 1), "
                         f"{3 * n_cams} for the {n_cams} cameras of {res_path}")
    n_frames = W.shape[1]
    ids, id_lines = read_dat_matrix(id_path, "IdMat.dat (one row per camera, 1 = seen, one column per frame)",
                                    integers=True)
    if ids.shape != (n_cams, n_frames):
        raise ValueError(f"{id_path}: {ids.shape[0]} x {ids.shape[1]} values, expected {n_cams} x {n_frames} (the "
                         f"cameras x frames of {points_path})")
    bad = np.argwhere((ids != 0) & (ids != 1))
    if bad.size:
        c, f = (int(i) for i in bad[0])
        raise ValueError(f"{id_path}: line {id_lines[c]}, value {f + 1}: must be 0 or 1, got {ids[c, f]:g}")
    seen = ids == 1
    xy = W.reshape(n_cams, 3, n_frames)
    finite = np.isfinite(xy[:, 0]) & np.isfinite(xy[:, 1])
    used = seen & finite
    with np.errstate(invalid="ignore"):
        bad_w = used & (np.abs(xy[:, 2] - 1.0) > 1e-9)
        bad_w |= seen & ~finite & np.isfinite(xy[:, 2]) & (np.abs(xy[:, 2] - 1.0) > 1e-9)
    if bad_w.any():
        c, f = (int(i) for i in np.argwhere(bad_w)[0])
        raise ValueError(f"{points_path}: line {w_lines[3 * c + 2]}, value {f + 1} (camera cam{c + 1}, frame {f}): "
                         f"the third row must be 1 (or NaN) where IdMat.dat says seen, got {xy[c, 2, f]:g}")
    uv = np.where(used[..., None], opencv_from_mcsc_pixels(np.stack([xy[:, 0], xy[:, 1]], axis=-1)), np.nan)
    lo = -0.5 - BOUNDS_MARGIN_PX
    hi = sizes.astype(np.float64) - 0.5 + BOUNDS_MARGIN_PX
    with np.errstate(invalid="ignore"):
        outside = np.any((uv < lo) | (uv > hi[:, None, :]), axis=-1)
    if outside.any():
        c, f = (int(i) for i in np.argwhere(outside)[0])
        w, h = sizes[c]
        raise ValueError(f"{points_path}: line {w_lines[3 * c]}, value {f + 1} (camera cam{c + 1}, frame {f}): "
                         f"(x, y) = ({xy[c, 0, f]:.6g}, {xy[c, 1, f]:.6g}) lies outside its {w}x{h} image "
                         f"({res_path}) by more than a pixel")
    n_seen_without_point = np.sum(seen & ~finite, axis=1)
    n_point_not_seen = np.sum(~seen & finite, axis=1)

    rad_paths = _rad_files(folder, n_cams)
    intrinsics = {}
    for c, p in rad_paths.items():
        intr, w = read_rad_file(p)
        intrinsics[c] = intr
        warnings.extend(w)
    if rad_paths and len(rad_paths) < n_cams:
        missing = ", ".join(f"cam{c + 1}" for c in range(n_cams) if c not in rad_paths)
        warnings.append(f"{folder}: no .rad file for {missing} (calibrated without known intrinsics)")
    return McscFolder(folder, sizes, uv, n_seen_without_point, n_point_not_seen, names, intrinsics, rad_paths,
                      tuple(warnings))


# ----------------------------------------------------------------------------------------- writing

def _number(x) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite number {x!r} to a MultiCamSelfCal file")
    return repr(x)


def pmat_text(camera) -> str:
    """``camera<k>.Pmat.cal``: ``A K [R | t]`` (:func:`pixel_map`), 3 rows of 4 numbers, space
    separated, ``repr`` precision (reads back bit-exactly); for undistorted pixels."""
    P = pixel_map() @ camera.P
    return "".join(" ".join(_number(x) for x in row) + "\n" for row in P)


def rad_text(camera) -> str:
    """``basename<k>.rad``: ``K11 = v`` .. ``K33 = v`` of ``A K``, a blank line, ``kc1 = v`` ..
    ``kc4 = v`` (k1, k2, p1, p2), a blank line; ``k3`` is not written (:func:`export_mcsc`
    warns)."""
    K = pixel_map() @ camera.intrinsics.K
    lines = [f"K{i + 1}{j + 1} = {_number(K[i, j])}" for i in range(3) for j in range(3)]
    lines.append("")
    lines += [f"kc{i + 1} = {_number(camera.intrinsics.dist[i])}" for i in range(4)]
    return "\n".join(lines) + "\n\n"


def _check_names(names) -> None:
    for name in names:
        if not name or any(ch in name for ch in "\r\n") or name != name.strip():
            raise ValueError(f"camera {name!r}: camera_order.txt holds one name a line, without line breaks or "
                             "leading or trailing spaces")


def imported_names(rig_path, rig: Rig) -> tuple | None:
    """The MultiCamSelfCal names ``wandcal import mcsc`` kept for the rig's cameras, or None.

    Found through ``report.json`` beside ``rig_path``: its ``inputs.cameras`` (the work folder's
    ``cameras.json``) giving every rig camera a ``mcsc_name``. Anything missing or unreadable
    gives None (the rig's own names are written then).
    """
    import json

    try:
        report = json.loads((Path(rig_path).parent / "report.json").read_text(encoding="utf-8"))
        cameras = json.loads(Path(report["inputs"]["cameras"]).read_text(encoding="utf-8"))
        names = tuple(cameras[cam.name]["mcsc_name"] for cam in rig.cameras)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return names if all(isinstance(n, str) and n for n in names) and len(set(names)) == len(names) else None


def export_mcsc(rig: Rig, out_dir, source=None, names=None) -> dict:
    """Write ``rig`` as MultiCamSelfCal's outputs into the folder ``out_dir`` (created if missing).

    Per camera ``k`` (1-based, rig order) ``camera<k>.Pmat.cal`` (:func:`pmat_text`) and
    ``basename<k>.rad`` (:func:`rad_text`); ``Res.dat`` (``width height`` per camera) and
    ``camera_order.txt``: ``names``, else the names an MCSC import kept (:func:`imported_names`
    of ``source``, the rig.json, so that flydra/braid get their camera ids back), else the rig's.
    Every file is computed before any is written, each written atomically. Files
    ``camera<k>.Pmat.cal`` and ``basename<k>.rad`` with ``k`` beyond the rig's cameras (an
    earlier export of a bigger rig) are removed, so that a reader never mixes two.

    Returns
    -------
    dict
        ``path`` (the folder), ``files`` (written), ``format`` ``"mcsc"``, ``n_cameras``,
        ``warnings`` (a k3 the ``.rad`` file cannot hold, with how far dropping it moves the image
        corners; files removed), ``pixel_shift_px``, ``camera_order`` (the names written) and
        ``camera_order_source`` (``"given"``, ``"mcsc import"`` or ``"rig"``).

    Raises
    ------
    ValueError
        ``out_dir`` a file or not creatable, a camera name that cannot be a line of
        ``camera_order.txt``, a non-finite number.
    """
    from wandcal.formats.atomic import write_text_atomic
    from wandcal.formats.export import k3_dropped_px

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, expected the folder to write MultiCamSelfCal's files into")
    order_source = "given" if names is not None else "rig"
    if names is None and source is not None and Path(source).name == "rig.json":
        names = imported_names(source, rig)
        order_source = "rig" if names is None else "mcsc import"
    names = tuple(rig.names) if names is None else tuple(str(n) for n in names)
    try:
        if len(names) != len(rig.cameras):
            raise ValueError(f"{len(names)} camera_order names for {len(rig.cameras)} cameras")
        _check_names(names)
        texts = {}
        for k, cam in enumerate(rig.cameras, start=1):
            texts[out / PMAT_NAME.format(k=k)] = pmat_text(cam)
            texts[out / RAD_NAME.format(basename=EXPORT_BASENAME, k=k)] = rad_text(cam)
        texts[out / "Res.dat"] = "".join(f"{cam.width} {cam.height}\n" for cam in rig.cameras)
        texts[out / "camera_order.txt"] = "".join(f"{name}\n" for name in names)
    except ValueError as e:
        raise ValueError(f"{source if source is not None else out}: {e}") from None
    warnings = []
    for cam in rig.cameras:
        if cam.intrinsics.dist[4] != 0.0:
            warnings.append(f"camera {cam.name!r}: MultiCamSelfCal's .rad holds k1, k2, p1, p2 only, dropped k3 = "
                            f"{float(cam.intrinsics.dist[4]):.6g} (moves image corners by about "
                            f"{k3_dropped_px(cam):.3g} px)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{out}: cannot create the folder: {e.strerror or e}") from None
    for path, text in texts.items():
        try:
            write_text_atomic(path, text)
        except OSError as e:
            raise ValueError(f"{path}: cannot write: {e.strerror or e}") from None
    n = len(rig.cameras)
    for p in sorted(out.iterdir()):
        m = re.fullmatch(r"camera([0-9]+)\.Pmat\.cal|" + re.escape(EXPORT_BASENAME) + r"([0-9]+)\.rad", p.name)
        if m is not None and int(m.group(1) or m.group(2)) > n and p.is_file():
            p.unlink()
            warnings.append(f"{p}: removed (left by an earlier export of more cameras)")
    for message in warnings:
        log.warning("%s: %s", out, message)
    return {"path": str(out), "files": [str(p) for p in texts], "format": "mcsc", "n_cameras": n,
            "warnings": warnings, "pixel_shift_px": MCSC_PIXEL_SHIFT_PX, "camera_order": list(names),
            "camera_order_source": order_source}
