"""Progress lines on stderr for long work (runs, sweeps, the report); stdout stays for results."""
from __future__ import annotations

import sys
import time


class Progress:
    """Prints 'label [########------------]  40% (3.1 s)' to stderr at most every ``interval_s`` s, and at the end."""

    def __init__(self, label: str, *, enabled: bool = True, interval_s: float = 2.0) -> None:
        self.label, self.enabled, self.interval_s = label, enabled, interval_s
        self.start = time.monotonic()
        self.last = 0.0

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if fraction >= 1.0 or now - self.last >= self.interval_s:
            self.last = now
            filled = int(round(20 * min(max(fraction, 0.0), 1.0)))
            print(f"{self.label} [{'#' * filled}{'-' * (20 - filled)}] {100 * fraction:3.0f}% "
                  f"({now - self.start:.1f} s)", file=sys.stderr, flush=True)
