"""Progress bars of the long commands (campaign, montecarlo, calibrate), through tqdm.

The bars go to stderr, so that a command's stdout stays its report, and are off when stderr is
not a terminal (CI, a log file, a pipe: no carriage-return noise) or when the command's progress
is off. A bar is advanced from the host (``bar(1)`` after each drop) or from inside a compiled
program through ``jax.debug.callback`` (the campaign's per-drop ticks call the same ``bar``).
"""

from __future__ import annotations

import sys
import threading

from tqdm.auto import tqdm

__all__ = ["Progress"]


class Progress:
    """A tqdm bar on stderr that is called like a counter: ``bar(k)`` advances it by ``k``.

    Args:
        total: the number of steps (drops).
        what: the bar's description (``"drops filtered and smoothed"``).
        enabled: False: no bar at all (a quiet run); None: only when stderr is a terminal.
    """

    def __init__(self, total: int, what: str, enabled: bool | None = None):
        self.total, self.what, self.n = int(total), what, 0
        show = sys.stderr.isatty() if enabled is None else bool(enabled)
        self.visible = show
        self._lock = threading.Lock()  # device callbacks may arrive from XLA's threads
        self._bar = tqdm(
            total=self.total,
            desc=f"  {what}",
            unit="drop",
            file=sys.stderr,
            disable=not show,
            leave=True,
            dynamic_ncols=True,
        )

    def __call__(self, k: int = 1) -> None:
        with self._lock:
            self.n += k
            self._bar.update(k)
            if self.n >= self.total:
                self._bar.close()

    def close(self) -> None:
        """End the bar (also done when it reaches ``total``)."""
        with self._lock:
            self._bar.close()
