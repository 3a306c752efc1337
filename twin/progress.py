"""Progress lines on stderr for long work (runs, sweeps, the report); stdout stays for results."""
from __future__ import annotations

import sys
import time


class Progress:
    """Prints 'label [########------------]  40% (3.1 s)' to stderr at most every ``interval_s`` s, and at the end.

    Studies of many runs report through ``runs``: 'label 40/1000 runs, 52.3 runs/min, ETA 18.4 min, 0 failed'.
    """

    def __init__(self, label: str, *, enabled: bool = True, interval_s: float = 2.0) -> None:
        self.label, self.enabled, self.interval_s = label, enabled, interval_s
        self.start = time.monotonic()
        self.last = 0.0

    def __call__(self, fraction: float) -> None:
        if not self._due(fraction >= 1.0):
            return
        filled = int(round(20 * min(max(fraction, 0.0), 1.0)))
        self._print(f"[{'#' * filled}{'-' * (20 - filled)}] {100 * fraction:3.0f}% "
                    f"({time.monotonic() - self.start:.1f} s)")

    def runs(self, done: int, total: int, failed: int) -> None:
        """Completed runs of a study: count, rate since the start, the remaining time at that rate, failures."""
        if not self._due(done >= total):
            return
        elapsed = time.monotonic() - self.start
        per_minute = 60.0 * done / elapsed if elapsed > 0 else float("inf")
        eta = (total - done) / per_minute if per_minute > 0 else float("inf")
        eta_text = f"{eta * 60:.0f} s" if eta < 1 else f"{eta:.1f} min"
        self._print(f"{done}/{total} runs, {per_minute:.1f} runs/min, ETA {eta_text}, {failed} failed "
                    f"({elapsed:.1f} s)")

    def _due(self, last: bool) -> bool:
        now = time.monotonic()
        if not self.enabled or not (last or now - self.last >= self.interval_s):
            return False
        self.last = now
        return True

    def _print(self, text: str) -> None:
        print(f"{self.label} {text}", file=sys.stderr, flush=True)
