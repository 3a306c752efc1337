"""A running Dask cluster as a sweep's executor: ``with dask_executor("tcp://HOST:PORT") as ex: sweep(..., executor=ex)``.

The scheduler must be reachable within ``timeout_s`` (default 5 s), otherwise a ``ConfigError`` says so before
any run starts (nothing is written). Tasks are submitted impure (``pure=False``), so that a retried run is run
again rather than looked up. Workers need this package installed (``pip install 'stage-twin[cluster]'``);
each worker process runs one run at a time (``twin.sim.sweep`` serializes runs per process).
"""
from __future__ import annotations

import contextlib
from concurrent.futures import Executor
from typing import Iterator

from controllers.errors import ConfigError

CONNECT_TIMEOUT_S = 5.0


@contextlib.contextmanager
def dask_executor(address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Executor]:
    """A ``concurrent.futures.Executor`` on the ``dask.distributed`` scheduler at ``address``; closed on exit."""
    if not address.startswith(("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")):
        raise ConfigError(f"--scheduler must be a Dask scheduler address like tcp://HOST:8786, got {address!r}")
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'stage-twin[cluster]'") from None
    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                          f"({type(exc).__name__}); start one with 'dask scheduler' and workers with "
                          "'dask worker ADDRESS --nthreads 1'") from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except TimeoutError:
            raise ConfigError(f"the Dask scheduler at {address} has no workers (waited {timeout_s:g} s); start "
                              "workers with 'dask worker ADDRESS --nthreads 1'") from None
        yield client.get_executor(pure=False)
    finally:
        client.close()
