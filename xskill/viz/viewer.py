"""Opening a written recording: the native Rerun viewer, or a browser through Rerun's web viewer
served from this machine only.

Serving goes through the `rerun` CLI rather than `rr.serve_grpc` + `rr.serve_web_viewer`: in
rerun-sdk 0.41 the SDK's gRPC server can be bound to 127.0.0.1 (`GrpcServerSink(bind_ip=...)`) but
its web-viewer server always listens on 0.0.0.0, while the CLI's `--bind` covers both.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

from xskill.engine.runs import RunError

LOCALHOST = "127.0.0.1"


def rerun_executable() -> str:
    beside = Path(sys.executable).with_name("rerun")  # the venv's, even when the venv is not on PATH
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise RunError("the Rerun viewer is not installed (pip install rerun-sdk)")
    return found


def spawn_viewer(recording: Path, settle_s: float = 2.0) -> subprocess.Popen:
    """The native viewer, detached so it outlives this command; fails if it quits at once (no
    display, say). Its own gRPC server listens on 127.0.0.1 too."""
    log = tempfile.TemporaryFile()
    process = subprocess.Popen([rerun_executable(), "--bind", LOCALHOST, str(recording)], start_new_session=True,
                               stdout=subprocess.DEVNULL, stderr=log)
    try:
        process.wait(timeout=settle_s)
    except subprocess.TimeoutExpired:
        return process
    log.seek(0)
    last = (log.read().decode(errors="replace").strip().splitlines() or ["no output"])[-1]
    raise RunError(f"the Rerun viewer quit at once: {last}")


def serve(recording: Path, web_port: int, grpc_port: int) -> subprocess.Popen:
    """The web viewer and the gRPC server holding the recording, both on 127.0.0.1; returns once
    both accept connections."""
    busy = [p for p in (web_port, grpc_port) if listening(p)]
    if busy:
        raise RunError(f"port {busy[0]} is already in use on {LOCALHOST} (choose another with --port)")
    log = tempfile.TemporaryFile()  # not a pipe: a long-running server would fill it and stall
    server = subprocess.Popen([rerun_executable(), "--serve-web", "--bind", LOCALHOST, "--port", str(grpc_port),
                               "--web-viewer-port", str(web_port), str(recording)],
                              stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    deadline = time.monotonic() + 30
    while not (listening(web_port) and listening(grpc_port)):
        if server.poll() is not None:
            log.seek(0)
            raise RunError(f"rerun --serve-web exited: {log.read().decode(errors='replace').strip()[-500:]}")
        if time.monotonic() > deadline:
            stop(server)
            raise RunError(f"rerun --serve-web did not listen on ports {web_port} and {grpc_port} within 30 s")
        time.sleep(0.2)
    return server


def serve_until_stopped(server: subprocess.Popen) -> None:
    """Until Ctrl-C or SIGTERM; the server (in its own session) goes down with this process."""
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # SystemExit, so the finally below runs
    try:
        server.wait()
    except KeyboardInterrupt:
        pass
    finally:
        stop(server)


def stop(server: subprocess.Popen, timeout_s: float = 10) -> None:
    """The whole process group: the venv's `rerun` is a Python wrapper around the real binary,
    which is still closing its ports when the wrapper has exited."""
    try:
        os.killpg(server.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    server.wait(timeout=timeout_s)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(server.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)


def listening(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex((LOCALHOST, port)) == 0


def web_url(web_port: int, grpc_port: int) -> str:
    return f"http://{LOCALHOST}:{web_port}/?url={quote(f'rerun+http://{LOCALHOST}:{grpc_port}/proxy', safe='')}"
