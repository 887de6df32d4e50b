"""Live view in Foxglove: ``twmr run --foxglove`` streams the run log's channels over a
WebSocket on localhost only, with the foxglove-sdk (``pip install foxglove-sdk``).

The channels and their JSON Schemas are the log's own (``docs/LOG_FORMAT.md``): ``/sensor`` and
``/control`` every tick, ``/events`` as they happen, ``/setpoint`` per live setpoint given and
``/gains`` per live gain update (applied or refused, with the reason).
Open Foxglove, "Open connection",
``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import json
import time
from typing import Any

from . import _core

#: The address the server binds: never anything but the loopback interface.
HOST = "127.0.0.1"


class FoxgloveStream:
    """A Foxglove WebSocket server carrying the run log's ``/sensor``, ``/control``,
    ``/events``, ``/setpoint`` and ``/gains`` channels.

    Parameters
    ----------
    port : int
        TCP port on 127.0.0.1 (0 picks a free one; see :attr:`port`).

    Raises
    ------
    RuntimeError
        When foxglove-sdk is not installed, or the port cannot be bound.
    """

    def __init__(self, port: int = 8765) -> None:
        try:
            import foxglove
        except ImportError as e:
            raise RuntimeError(
                "--foxglove needs the foxglove-sdk package: pip install foxglove-sdk"
            ) from e
        self._fg = foxglove
        self._ctx = foxglove.Context()
        schemas = {topic: (name, schema) for topic, name, schema in _core.log_channel_schemas()}
        self._channels: dict[str, Any] = {}
        for topic in ("/sensor", "/control", "/events", "/setpoint", "/gains"):
            name, schema = schemas[topic]
            self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=schema.encode()),
                message_encoding="json",
                context=self._ctx,
            )
        try:
            self._server: Any = foxglove.start_server(
                name="twmr", host=HOST, port=port, context=self._ctx
            )
        except Exception as e:  # the SDK raises its own error types
            raise RuntimeError(f"--foxglove: cannot listen on {HOST}:{port}: {e}") from e
        self.port = int(self._server.port)
        self._order = ("/sensor", "/control", "/setpoint", "/gains")

    def publish(self, session: Any) -> int:
        """Send the rows the session kept since the last call; returns how many."""
        rows = session.take_live()
        for ch, t, text in rows:
            self._channels[self._order[ch]].log(text.encode(), log_time=t)
        return len(rows)

    def event(self, level: int, text: str) -> None:
        """Send one event as a ``foxglove.Log`` message."""
        now = time.time_ns()
        msg = {
            "timestamp": {"sec": now // 1_000_000_000, "nsec": now % 1_000_000_000},
            "level": level,
            "message": text,
            "name": "twmr",
            "file": "",
            "line": 0,
        }
        self._channels["/events"].log(json.dumps(msg).encode(), log_time=now)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self._server = self._server, None
        if server is not None:
            server.stop()
