"""The live coverage of ``wandcal detect --watch --rerun``, as a rerun recording written while the
folder fills (:mod:`wandcal.stages.watch`).

Entity paths (timeline ``watch_s``: seconds since the watch began)::

    coverage/<cam>     the camera's coverage image so far (:func:`wandcal.viz.coverage.coverage_png`,
                       titled: camera, covered %, regions to wave in, tinted red)
    status             the terminal's lines of that update (markdown)

The file is written as the watch goes (each update flushed), so a viewer opened on it, or on the
final file, shows how the coverage grew.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

__all__ = ["WatchRecording"]


@contextlib.contextmanager
def _writing(path: Path):
    """rerun's failure to write ``path`` (a RuntimeError: a full disk, a folder removed meanwhile)
    as the one-line :class:`wandcal.formats.atomic.WriteError` naming it."""
    from wandcal.viz.recording import _rerun_write_error

    try:
        yield
    except RuntimeError as e:
        if (err := _rerun_write_error(path, e)) is not None:
            raise err from None
        raise


class WatchRecording:
    """A recording stream saved to ``path``; :meth:`log` one update, :meth:`close` at the end.

    Raises
    ------
    ValueError
        ``path``'s folder does not exist.
    """

    def __init__(self, path, application_id: str = "wandcal"):
        import rerun as rr

        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: folder {self.path.parent} does not exist")
        self.rec = rr.RecordingStream(application_id, make_default=False)
        with _writing(self.path):
            self.rec.save(str(self.path))
            self.rec.send_recording_name("wandcal detect --watch: coverage")
        self.n_updates = 0

    def log(self, t_s: float, tracks: dict, sizes: dict, lines) -> None:
        """One update at ``t_s``: per camera of ``tracks`` (camera -> ``(frames, time_s, uv)``) its
        coverage image (image size from ``sizes``: camera -> (width, height)), and ``lines``."""
        import rerun as rr

        from wandcal.viz.coverage import coverage_png
        from wandcal.viz.recording import _entity

        with _writing(self.path):
            self.rec.set_time("watch_s", duration=float(t_s))
            for n, t in tracks.items():
                png, _ = coverage_png(np.asarray(t[2], np.float64).reshape(-1, 2), *sizes[n], camera=n)
                self.rec.log(_entity("coverage", n), rr.EncodedImage(contents=png, media_type="image/png"))
            self.rec.log("status", rr.TextDocument("\n".join(f"    {line}" for line in lines),
                                                   media_type=rr.MediaType.MARKDOWN))
            self.rec.flush()
        self.n_updates += 1

    def close(self) -> None:
        with _writing(self.path):
            self.rec.flush()
            self.rec.disconnect()
