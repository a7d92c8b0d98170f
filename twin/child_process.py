"""A Python module run as a child process that talks back to its parent over one private connection: the
UR controller emulator's process and the ur_rtde driver's use it.

:func:`start_child` runs ``python -m MODULE ADDRESS`` (a fresh interpreter: it shares no threads, locks or
sockets with the parent and does not re-import the parent's main script, as ``multiprocessing``'s spawn
would) and waits for it to connect back to ``ADDRESS``, a Unix socket that takes only a client with the
random key handed over in the child's environment. :func:`connect_to_parent` is the child's side.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Client, Connection, Listener

__all__ = ["connect_to_parent", "end_child", "start_child"]

logger = logging.getLogger(__name__)

_AUTHKEY_ENV = "TWIN_CHILD_AUTHKEY"


def start_child(
    module: str, *, timeout_s: float = 30.0, env: Mapping[str, str] | None = None
) -> tuple[subprocess.Popen[bytes], Connection]:
    """Start ``module`` as a child and return it with its connection; ``RuntimeError`` (killing the child)
    if it exits or has not connected back within ``timeout_s``."""
    authkey = os.urandom(16)
    listener = Listener(family="AF_UNIX", authkey=authkey)
    child_env = {**os.environ, **dict(env or {}), _AUTHKEY_ENV: authkey.hex()}
    proc = subprocess.Popen([sys.executable, "-m", module, str(listener.address)], env=child_env)
    accepted: list[Connection] = []
    acceptor = threading.Thread(target=lambda: accepted.append(listener.accept()), daemon=True)
    acceptor.start()
    deadline = time.monotonic() + timeout_s
    while acceptor.is_alive() and proc.poll() is None and time.monotonic() < deadline:
        acceptor.join(0.05)
    listener.close()
    if not accepted:
        end_child(proc)
        raise RuntimeError(f"{module}: the child process did not connect back (exit code {proc.returncode})")
    return proc, accepted[0]


def end_child(proc: subprocess.Popen[bytes], *, timeout_s: float = 0.0, what: str = "") -> None:
    """Wait up to ``timeout_s`` for ``proc`` to exit on its own, then kill it (logged, naming ``what``) and
    reap it."""
    if timeout_s > 0.0:
        try:
            proc.wait(timeout=timeout_s)
            return
        except subprocess.TimeoutExpired:
            logger.warning("%s did not exit; killing it", what or "a child process")
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def connect_to_parent() -> Connection:
    """The child's end: connect to the address in ``sys.argv[1]`` with the key from the environment."""
    return Client(sys.argv[1], family="AF_UNIX", authkey=bytes.fromhex(os.environ.pop(_AUTHKEY_ENV)))
