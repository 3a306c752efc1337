"""Opening a saved recording (.rrd): the native Rerun viewer, or Rerun's web viewer served on 127.0.0.1.

``serve_web`` runs the ``rerun`` binary as ``--serve-web`` bound to loopback: a gRPC proxy (the recording, or
whatever is streamed to it with ``--connect --url``) and the web viewer's page; ``web_viewer_url`` is the address
a browser opens (``renderer=webgl``: Rerun 0.41's WebGPU path fails in software-rendered browsers).
Through the proxy the viewer follows the recording to its last sample.
"""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path
from typing import TextIO

from controllers.errors import ConfigError, not_a_file
from twin.viz.streaming import free_loopback_port, rerun_binary

START_TIMEOUT_S = 30.0
RRD_MAGIC = b"RRF"  # the first bytes of every RRD stream Rerun writes ("RRF2" in 0.41; the digit is its version)


def check_recording(path: str | Path) -> Path:
    """The recording's path, or a ConfigError naming what is wrong with it: missing, not a file, or a file that
    does not start as an RRD recording does (the viewer would exit on it before it listens)."""
    p = Path(path)
    hint = "give a .rrd file written with --save FILE.rrd"
    if not p.is_file():
        raise ConfigError(f"{not_a_file(p, 'recording')} ({hint})")
    with p.open("rb") as fh:
        head = fh.read(len(RRD_MAGIC))
    if head != RRD_MAGIC:
        start = f"starts with {head.decode('latin-1')!r}" if head else "is empty"
        raise ConfigError(f"{p} is not a Rerun recording: an .rrd file starts with {RRD_MAGIC.decode()!r}, this one "
                          f"{start} ({hint})")
    return p


def _check_port(name: str, port: int | None) -> None:
    if port is not None and not 1 <= port <= 65535:
        raise ConfigError(f"{name} must be a TCP port in 1..65535, got {port}")


def proxy_url(grpc_port: int) -> str:
    """Where viewers read and ``--connect --url`` streams (the gRPC proxy of ``rerun --serve-web``)."""
    return f"rerun+http://127.0.0.1:{grpc_port}/proxy"


def web_viewer_url(web_port: int, grpc_port: int) -> str:
    """The page a browser opens: the web viewer reading the gRPC proxy."""
    return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(proxy_url(grpc_port), safe='')}&renderer=webgl"


def _wait_listening(proc: subprocess.Popen, ports: tuple[int, ...]) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    pending = list(ports)
    while pending and time.monotonic() < deadline:
        if proc.poll() is not None:
            taken = [port for port in pending if _listened(port)]  # by another process: ours has exited
            raise ConfigError(f"the rerun web viewer exited with status {proc.returncode} before listening on "
                              f"127.0.0.1:{pending[0]}" + (f"; port {taken[0]} is in use, choose another with "
                                                           "--web-port/--grpc-port" if taken else ""))
        if _listened(pending[0]):
            pending.pop(0)
            continue
        time.sleep(0.1)
    if pending:
        proc.kill()
        raise RuntimeError(f"the rerun web viewer did not listen on 127.0.0.1:{pending[0]} within "
                           f"{START_TIMEOUT_S:g} s")


def _listened(port: int) -> bool:
    """Whether something accepts connections on 127.0.0.1:``port``."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def serve_web(path: str | Path | None = None, *, grpc_port: int | None = None,
              web_port: int | None = None) -> tuple[subprocess.Popen, str, str]:
    """Start ``rerun --serve-web`` on 127.0.0.1 (with ``path`` loaded, or empty, waiting for a stream);
    returns the process, the viewer's URL and the gRPC proxy's URL."""
    _check_port("--grpc-port", grpc_port)
    _check_port("--web-port", web_port)
    grpc_port = grpc_port or free_loopback_port()
    web_port = web_port or free_loopback_port()
    cmd = [rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
           "--web-viewer-port", str(web_port)]
    if path is not None:
        cmd.append(str(check_recording(path)))
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_listening(proc, (grpc_port, web_port))
    return proc, web_viewer_url(web_port, grpc_port), proxy_url(grpc_port)


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def view(path: str | Path, *, web: bool = False, grpc_port: int | None = None, web_port: int | None = None,
         out: TextIO = sys.stdout) -> None:
    """Open ``path`` in the native viewer (returns when it is closed), or serve it to a browser: prints the
    URL on ``out`` and serves until interrupted (Ctrl-C or SIGTERM), then stops the server."""
    path = check_recording(path)
    if not web:
        status = subprocess.run([rerun_binary(), str(path)]).returncode
        if status != 0:
            raise ConfigError(f"the native Rerun viewer exited with status {status} (no display? "
                              f"`twin view {path} --web` serves it to a browser)")
        return
    proc, url, _ = serve_web(path, grpc_port=grpc_port, web_port=web_port)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        print(url, file=out, flush=True)
        print(f"serving {path} to the web viewer on 127.0.0.1 (pid {proc.pid}); open the URL above, "
              f"Ctrl-C stops it", file=sys.stderr, flush=True)
        proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
