"""A small threaded TCP service for the emulators' servers: one listening socket, an accept loop, one
thread per connection, a cap on connections and a check of who connects.

``handler(conn, peer, stop)`` serves one connection until it returns or ``stop`` is set; the service
closes the socket afterwards. Peers outside ``allowed`` (networks; loopback by default, since the
emulators are a bench tool and an open robot port on a lab network is a hazard) and connections over
``max_connections`` are closed at once and counted. A bind failure raises
:class:`~twin.errors.TwinError` with the address and the OS's reason; :attr:`TcpService.failure` says if
the accept loop stopped on its own.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from twin.errors import TwinError, one_line

__all__ = ["LOOPBACK", "TRANSIENT_ACCEPT_ERRNOS", "TcpService", "accept_until"]

logger = logging.getLogger(__name__)

#: the peers a service accepts unless told otherwise
LOOPBACK = ("127.0.0.0/8", "::1/128")
_POLL_S = 0.05
#: accept() failures that pass
TRANSIENT_ACCEPT_ERRNOS = frozenset(
    {errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM, errno.ECONNABORTED, errno.EPROTO, errno.EPERM}
)

Handler = Callable[[socket.socket, tuple[str, int], threading.Event], None]


def accept_until(
    accept: Callable[[], tuple[socket.socket, Any]],
    stop: threading.Event,
    admit: Callable[[socket.socket, tuple[str, int]], None],
    *,
    on_transient: Callable[[OSError], None],
) -> None:
    """Accept connections (``accept``: a listening socket's ``accept``, with a timeout set) and hand each to
    ``admit`` until ``stop`` is set. A transient failure (out of descriptors or buffers, a client gone
    before it was accepted) goes to ``on_transient`` and the loop goes on after a pause; any other error
    is raised."""
    while not stop.is_set():
        try:
            conn, addr = accept()
        except TimeoutError:
            continue
        except OSError as e:
            if stop.is_set():
                return
            if e.errno not in TRANSIENT_ACCEPT_ERRNOS:
                raise
            on_transient(e)
            time.sleep(_POLL_S)
            continue
        admit(conn, (str(addr[0]), int(addr[1])))


class TcpService:
    """Serve ``handler`` on ``host:port`` (port 0: any free one, see :attr:`port`); ``name`` labels the
    logs and errors. Starts at construction; :meth:`close` stops it and drops every connection."""

    def __init__(
        self,
        name: str,
        handler: Handler,
        *,
        host: str,
        port: int,
        max_connections: int = 8,
        allowed: Sequence[str] = LOOPBACK,
    ) -> None:
        self.name = name
        self._handler = handler
        self.max_connections = int(max_connections)
        self._allowed = [ipaddress.ip_network(a, strict=False) for a in allowed]
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._conns: set[socket.socket] = set()
        self._threads: list[threading.Thread] = []
        self.accepted = 0  #: connections served
        self.refused_full = 0  #: connections closed at once: the service was full
        self.refused_peer = 0  #: connections closed at once: a peer outside the allowed networks
        self.accept_errors = 0  #: transient accept() failures
        self.failure: str | None = None
        self._listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
        try:
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((host, port))
            self._listener.listen(16)
            self._listener.settimeout(_POLL_S)
        except OSError as e:
            self._listener.close()
            raise TwinError(f"{name}: cannot listen on {host}:{port}: {e.strerror or e}") from None
        self.host = host
        self.port = int(self._listener.getsockname()[1])
        self._accept_thread = threading.Thread(target=self._accept_loop, name=f"{name}-accept", daemon=True)
        self._accept_thread.start()

    def _peer_allowed(self, peer: str) -> bool:
        try:
            addr = ipaddress.ip_address(peer.split("%")[0])
        except ValueError:
            return False
        return any(addr in net for net in self._allowed)

    def _accept_loop(self) -> None:
        try:
            accept_until(
                lambda: self._listener.accept(),
                self._stop,
                self._admit,
                on_transient=self._count_accept_error,
            )
        except Exception as e:
            self.failure = f"{self.name} on port {self.port} stopped accepting: {one_line(e)}"
            logger.error("%s", self.failure)

    def _count_accept_error(self, e: OSError) -> None:
        self.accept_errors += 1

    def _admit(self, conn: socket.socket, peer: tuple[str, int]) -> None:
        if not self._peer_allowed(peer[0]):
            self.refused_peer += 1
            logger.warning("%s: connection from %s refused (not an allowed peer)", self.name, peer[0][:64])
            conn.close()
            return
        with self._lock:
            if len(self._conns) >= self.max_connections:
                self.refused_full += 1
                conn.close()
                return
            self._conns.add(conn)
            self.accepted += 1
        t = threading.Thread(
            target=self._serve, args=(conn, peer), name=f"{self.name}-{peer[1]}", daemon=True
        )
        self._threads = [th for th in self._threads if th.is_alive()]
        self._threads.append(t)
        t.start()

    def _serve(self, conn: socket.socket, peer: tuple[str, int]) -> None:
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._handler(conn, peer, self._stop)
        except OSError:
            pass
        except Exception:
            logger.exception("%s: serving %s failed; connection closed", self.name, peer)
        finally:
            with self._lock:
                self._conns.discard(conn)
            try:
                conn.close()
            except OSError:
                pass

    def connections(self) -> int:
        with self._lock:
            return len(self._conns)

    def drop_connections(self) -> int:
        """Hang up on every client (they see the connection reset); the number dropped."""
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        return len(conns)

    def health(self) -> dict[str, Any]:
        return {
            "port": self.port,
            "connections": self.connections(),
            "accepted": self.accepted,
            "refused_full": self.refused_full,
            "refused_peer": self.refused_peer,
            "accept_errors": self.accept_errors,
            "failure": self.failure,
        }

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._accept_thread.join(timeout=2.0)
        self._listener.close()
        self.drop_connections()
        for t in self._threads:
            t.join(timeout=2.0)
