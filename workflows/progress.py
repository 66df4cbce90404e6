"""Progress reporting of the pipeline: a one-line bar on stderr per long stage."""
from __future__ import annotations

import sys
import time
from collections.abc import Sequence

__all__ = ["Progress", "ProgressSeries"]


class Progress:
    """A one-line text progress bar on stderr (silent when ``enabled`` is False).

    Parameters
    ----------
    label : str
        What is counted (left of the bar).
    total : int
        Number of items.
    enabled : bool
        Draw at all.
    stream : file, optional
        Where to draw (default stderr).
    """

    def __init__(self, label, total, enabled=True, stream=None):
        self.label, self.total, self.enabled = label, max(int(total), 1), enabled
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._draw()

    def update(self, n=1, note=""):
        """Advance by ``n`` items."""
        self.done += n
        self._draw(note)

    def finish(self, note=""):
        """Mark every item done."""
        if self.done < self.total:
            self.update(self.total - self.done, note)

    def _draw(self, note=""):
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        el = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label:<18} [{bar}] {self.done}/{self.total} "
                          f"{el:6.1f}s {note:<30}")
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


class ProgressSeries(Sequence):
    """A series that advances a progress bar each time a snapshot is opened.

    The library's table functions stream a series with ``series[k]``; wrapping
    it draws their progress without touching them.

    Parameters
    ----------
    series : sequence of Snapshot
        With ``times``.
    bar : Progress
        Advanced by one per snapshot opened.
    """

    def __init__(self, series, bar):
        self.series, self.bar = series, bar
        self.times = series.times

    def __len__(self):
        return len(self.series)

    def __getitem__(self, k):
        snap = self.series[k]
        self.bar.update(1, f"t={snap.time:.3g} Myr")
        return snap
