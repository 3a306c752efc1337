"""A running Dask cluster as a sweep's executor: ``with dask_executor("tcp://HOST:PORT") as ex: sweep(..., executor=ex)``.

The scheduler must be reachable within ``timeout_s`` (default 5 s), otherwise a ``ConfigError`` says so before
any run starts (nothing is written). Something else listening there (an HTTP server, a port that sends bytes)
is refused as well, within the same deadline: a ``tcp://`` address is first probed with a plain socket for
the handshake a Dask scheduler sends as soon as it accepts (``check_scheduler``), because ``distributed``'s own
client waits for ever on a peer that never answers and allocates whatever length a stray first word says. Tasks are submitted impure (``pure=False``), so that a retried run is run
again rather than looked up. Workers need this package installed (``pip install 'stage-twin[cluster]'``);
each worker process runs one run at a time (``twin.sim.sweep`` serializes runs per process).
"""
from __future__ import annotations

import contextlib
import socket
import struct
import time
from concurrent.futures import Executor
from typing import Iterator
from urllib.parse import urlsplit

from controllers.errors import ConfigError

CONNECT_TIMEOUT_S = 5.0
# a scheduler writes its handshake the moment it accepts (66 bytes: compression, python, pickle-protocol)
HANDSHAKE_TIMEOUT_S = 2.0
MAX_HANDSHAKE_BYTES = 1 << 16  # its length word; a stray peer's first 8 bytes say anything up to 2**64
DEFAULT_PORT = 8786
_START = "start one with 'dask scheduler' and workers with 'dask worker ADDRESS --nthreads 1'"


class _NotDask(Exception):
    """The peer accepted the connection but is not a Dask scheduler (the reason is the message)."""


def check_scheduler(address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse ``address`` unless a Dask scheduler answers there, within ``timeout_s`` for connect and handshake
    together: nobody listening is "cannot reach", anything else listening "is not a Dask scheduler". Only a
    ``tcp://`` address is probed (the others are left to ``distributed``)."""
    if not address.startswith("tcp://"):
        return
    try:
        parts = urlsplit(address)
        host, port = parts.hostname, parts.port or DEFAULT_PORT
    except ValueError:  # a port that is not a number or beyond 65535
        host = port = None
    if not host:
        raise ConfigError(f"--scheduler {address}: not a host and port; give tcp://HOST:PORT (1-65535), "
                          f"e.g. tcp://127.0.0.1:{DEFAULT_PORT}")
    deadline = time.monotonic() + timeout_s
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            _read_handshake(sock, min(deadline, time.monotonic() + HANDSHAKE_TIMEOUT_S))
    except _NotDask as exc:
        raise ConfigError(f"--scheduler {address} is not a Dask scheduler ({exc}); give the address "
                          f"'dask scheduler' prints (tcp://HOST:{DEFAULT_PORT} by default)") from None
    except TimeoutError:  # the connect itself (a dropped SYN, a host that is down)
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s (no answer to "
                          f"the connection); {_START}") from None
    except OSError as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                          f"({exc.strerror or type(exc).__name__}); {_START}") from None


def _read_handshake(sock: socket.socket, deadline: float) -> dict:
    """The handshake a scheduler sends first: a u64 length, then that many bytes: a u64 frame count, the frames'
    u64 lengths and the frames, the first a msgpack map with ``pickle-protocol``."""
    try:
        (total,) = struct.unpack("<Q", _recv(sock, 8, deadline))
        if not 16 <= total <= MAX_HANDSHAKE_BYTES:
            raise _NotDask(f"its first message announces {total} bytes, not a handshake of "
                           f"16-{MAX_HANDSHAKE_BYTES} bytes")
        body = _recv(sock, total, deadline)
        (frames,) = struct.unpack_from("<Q", body)
        lengths = struct.unpack_from(f"<{frames}Q", body, 8) if 1 <= frames <= (total - 8) // 8 else ()
        start = 8 + 8 * frames
        import msgpack  # a dependency of distributed
        info = msgpack.unpackb(body[start:start + lengths[0]]) if lengths else None
    except _NotDask:
        raise
    except TimeoutError:
        raise _NotDask(f"it accepted the connection but sent no Dask handshake within "
                       f"{HANDSHAKE_TIMEOUT_S:g} s") from None
    except (OSError, EOFError) as exc:
        raise _NotDask(f"it closed the connection during the handshake ({exc or type(exc).__name__})") from None
    except Exception:  # whatever the bytes make of struct and msgpack
        info = None
    if not isinstance(info, dict) or "pickle-protocol" not in info:
        raise _NotDask("its first message is not Dask's handshake")
    return info


def _recv(sock: socket.socket, n: int, deadline: float) -> bytes:
    data = bytearray()
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise EOFError("closed after %d bytes" % len(data))
        data += chunk
    return bytes(data)


@contextlib.contextmanager
def dask_executor(address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Executor]:
    """A ``concurrent.futures.Executor`` on the ``dask.distributed`` scheduler at ``address``; closed on exit."""
    if not address.startswith(("tcp://", "tls://", "inproc://", "ucx://", "ws://", "wss://")):
        raise ConfigError(f"--scheduler must be a Dask scheduler address like tcp://HOST:8786, got {address!r}")
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed: pip install 'stage-twin[cluster]'") from None
    check_scheduler(address, timeout_s=timeout_s)
    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                          f"({type(exc).__name__}); {_START}") from None
    except Exception as exc:  # anything else a peer's answer makes distributed raise
        raise ConfigError(f"--scheduler {address} is not a Dask scheduler ({type(exc).__name__}: {exc}); give "
                          f"the address 'dask scheduler' prints (tcp://HOST:{DEFAULT_PORT} by default)") from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except TimeoutError:
            raise ConfigError(f"the Dask scheduler at {address} has no workers (waited {timeout_s:g} s); start "
                              "workers with 'dask worker ADDRESS --nthreads 1'") from None
        yield client.get_executor(pure=False)
    finally:
        client.close()
