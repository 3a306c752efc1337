"""SIGTERM handled as Ctrl-C (the CLI's ``main``): a study's pool workers stopped, ``KeyboardInterrupt`` in the
main thread, so that what finished is kept exactly as on Ctrl-C; the exit status is then 143 (128 + SIGTERM).

Light on purpose (no numpy, no MuJoCo): every command imports it. The workers also die with their parent
on their own (``twin.sim.sweep._worker_init``), for a parent killed by a signal it cannot handle.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from typing import Any, Iterator


class SigtermState:
    """Whether SIGTERM came (the exit status is then 143, 128 + SIGTERM, rather than Ctrl-C's 130)."""

    received = False


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[SigtermState]:
    """Within: SIGTERM stops this process's pool workers (each takes SIGTERM's default action) and raises
    ``KeyboardInterrupt`` in the main thread, as Ctrl-C does, once (a second SIGTERM does not interrupt the
    clean-up). Outside the main thread: nothing is installed."""
    state = SigtermState()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def on_sigterm(signum: int, frame: Any) -> None:
        if state.received:
            return
        state.received = True
        for child in multiprocessing.active_children():  # the pools' workers (not the rerun server: Popen)
            with contextlib.suppress(OSError):
                child.terminate()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield state
    finally:
        signal.signal(signal.SIGTERM, previous)
