"""Progress reporting for long stages: a one-line bar on a terminal, else a log line every 10 %."""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["Progress"]

log = logging.getLogger(__name__)


class Progress:
    """Progress of ``total`` items (frames, images).

    Parameters
    ----------
    total : int
    enabled : bool or callable
        ``True``: a bar on stderr when it is a terminal, else a log line every 10 %; a callable
        is called as ``enabled(done, total)`` after every step; ``False``: silent.
    label : str
        Shown before the bar, e.g. ``"detect"``.
    unit : str
        What is counted, for the rate (default ``"frames"``).
    """

    def __init__(self, total: int, enabled, label: str, unit: str = "frames"):
        self.total, self.label, self.unit, self.done = max(int(total), 1), label, unit, 0
        self.callback = enabled if callable(enabled) else None
        self.enabled = bool(enabled)
        self.tty = self.enabled and self.callback is None and sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.next_log = 0.1

    def step(self, n: int = 1) -> None:
        """Count ``n`` more items done."""
        self.done = min(self.done + int(n), self.total)
        if self.callback is not None:
            self.callback(self.done, self.total)
        elif self.tty:
            frac = self.done / self.total
            bar = "#" * int(30 * frac)
            rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} ({rate:.0f} {self.unit}/s)")
            if self.done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif self.enabled and self.done / self.total >= self.next_log:
            log.info("%s: %d/%d %s", self.label, self.done, self.total, self.unit)
            while self.next_log <= self.done / self.total:
                self.next_log += 0.1
