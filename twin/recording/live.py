"""Live view in Foxglove: a runner sink that streams every tick over the Foxglove WebSocket protocol with
the foxglove-sdk (``pip install 'gentle-grasp[foxglove]'``; imported here, lazily), beside the viser
dashboard. The channels are a recording's, with the same schemas (the project's and Foxglove's own types:
:mod:`twin.recording.foxglove`), so the layout in docs/foxglove_layout.json works live as on a file.
The robot descriptions are sent at the first tick and again whenever a client subscribes to them (a
client that joins late gets no earlier message), so the 3D panels draw the robot for any viewer.
Connect Foxglove to ``ws://HOST:PORT``. The server authenticates nobody, so it listens on loopback
only; reach it from elsewhere through an SSH tunnel.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any, cast

from twin.errors import TwinError, brief
from twin.offthread import OffThread
from twin.recording.foxglove import ROBOT_DESCRIPTIONS
from twin.recording.writer import TickEncoder, channel_spec, robot_description_message
from twin.resources import urdf_path
from twin.validate import is_loopback_host

if TYPE_CHECKING:
    from foxglove.websocket import ServerListener

__all__ = ["FoxgloveLive"]

log = logging.getLogger(__name__)


class _Subscriptions:
    """The server's listener: a client subscribing to a robot description asks for that description to be
    sent again (the SDK keeps no message for a client that joins late; the next tick's sender does it)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._due = set(ROBOT_DESCRIPTIONS)

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic in ROBOT_DESCRIPTIONS:
            with self._lock:
                self._due.add(channel.topic)

    def take_due(self) -> set[str]:
        """The descriptions to send now (each once, however many subscriptions asked)."""
        with self._lock:
            due, self._due = self._due, set()
        return due


class FoxgloveLive:
    """Serve the run on ``host:port`` (port 0: any free one, see :attr:`port`); call with each Snapshot."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 8765, name: str = "gentle-grasp") -> None:
        if not is_loopback_host(host):
            # the Foxglove server authenticates nobody (the dashboard asks for a token off loopback)
            raise TwinError(f"--foxglove serves on loopback only (no authentication), not on {brief(host)}")
        try:
            import foxglove
        except ImportError as e:
            raise TwinError(
                f"--foxglove needs the foxglove-sdk ({e}); pip install 'gentle-grasp[foxglove]'"
            ) from None
        self._foxglove = foxglove
        self._subscriptions = _Subscriptions()
        try:
            listener = cast("ServerListener", self._subscriptions)  # the protocol's callbacks we use
            self._server = foxglove.start_server(name=name, host=host, port=port, server_listener=listener)
        except Exception as e:  # the SDK raises its own error types (address in use, ...)
            raise TwinError(f"--foxglove: cannot serve on {host}:{port}: {e}") from None
        self._channels: dict[str, Any] = {}
        # every message whole (a client may join at any tick), encoded and sent off the control thread
        self._encoder = TickEncoder("protobuf", dedup=False)
        self._thread = OffThread("foxglove live", max_pending=30)
        self.messages_sent = 0
        self.ticks_dropped = 0
        self.errors = 0
        # the URDFs, for the 3D panels' robot model: sent at the first tick and whenever a client subscribes
        self._descriptions = {t: robot_description_message(urdf_path(n).read_bytes())
                              for t, n in ROBOT_DESCRIPTIONS.items()}  # fmt: skip
        for topic in self._descriptions:
            self._channel(topic)

    @property
    def port(self) -> int:
        return int(self._server.port)

    def _channel(self, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            spec = channel_spec(topic, self._encoder.encoding)
            schema = self._foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                           data=spec.schema_data)  # fmt: skip
            ch = self._channels[topic] = self._foxglove.Channel(
                topic, message_encoding=spec.message_encoding, schema=schema
            )
        return ch

    def __call__(self, snap: Any) -> None:
        if not self._thread.submit(self._send, snap):  # a client slower than the loop: skip a tick
            self.ticks_dropped += 1

    def _send(self, snap: Any) -> None:
        t_ns = max(0, round(float(snap.time_s) * 1e9))
        try:
            for topic in self._subscriptions.take_due():
                self._channel(topic).log(self._descriptions[topic], log_time=t_ns)
                self.messages_sent += 1
            for topic, data in self._encoder.encode(snap, t_ns):  # the messages a recording holds
                self._channel(topic).log(data, log_time=t_ns)
                self.messages_sent += 1
        except Exception:  # the live view must never stop the loop
            self.errors += 1
            if self.errors == 1:
                log.exception("foxglove: a tick could not be sent (further failures are only counted)")

    def close(self) -> None:
        self._thread.close(timeout_s=5.0)
        self._server.stop()
