"""A flight over Foxglove's WebSocket protocol: live from the log writer, or replayed from a log.

:class:`FoxgloveServer` is the Foxglove SDK's WebSocket server (subprotocol
``foxglove.sdk.v1``; open ``ws://127.0.0.1:PORT`` in Foxglove) behind the
:class:`~groundstation.flightlog.sink.LiveTap` seam: the flight recorder hands it
every message it writes, TwinLift's JSON channels with their jsonschemas and the
Foxglove channels of :mod:`~groundstation.flightlog.scene`, from its writer
thread (never from the control tick). Each server has its own SDK context, so
several can run in one process (tests) and nothing logs to the SDK's global one.

:func:`serve_log` plays a recorded flight to such a server at its recorded pace,
over and over until stopped; a log written before the Foxglove channels existed
gets them derived on the fly.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove

from groundstation.flightlog import scene as fscene
from groundstation.flightlog import schema as logschema
from groundstation.flightlog.errors import LogReadError

__all__ = ["DEFAULT_PORT", "FoxgloveServer", "LoggedFlight", "load_flight", "serve_log"]

#: Foxglove's usual WebSocket port.
DEFAULT_PORT = 8765


class FoxgloveServer:
    """The Foxglove SDK's WebSocket server, fed channel by channel (a ``LiveTap``).

    Parameters
    ----------
    port
        TCP port (0: any free one; :attr:`port` says which).
    host
        Address to listen on (default: this machine only).
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1") -> None:
        self._context = foxglove.Context()
        self._server = foxglove.start_server(
            name="TwinLift", host=host, port=port, context=self._context
        )
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()
        self.published = 0

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection -> Foxglove WebSocket)."""
        return f"ws://127.0.0.1:{self.port}"

    def advertise(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
    ) -> None:
        """Advertise ``topic`` to every client (once; again later is a no-op)."""
        with self._lock:
            if topic in self._channels:
                return
            schema = foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding=message_encoding, context=self._context
            )

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Send one message to the clients subscribed to ``topic`` (unknown topics: dropped)."""
        channel = self._channels.get(topic)
        if channel is not None:
            channel.log(data, log_time=log_time_ns)
            self.published += 1

    def close(self) -> None:
        """Stop the server (idempotent)."""
        with self._lock:
            for channel in self._channels.values():
                channel.close()
            self._channels.clear()
        self._server.stop()

    def __enter__(self) -> FoxgloveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class LoggedFlight:
    """Everything of a log a server needs: channels (topic -> schema) and messages in time order."""

    channels: dict[str, tuple[str, str, bytes, str]]
    messages: list[tuple[int, str, bytes]]
    derived: bool


def load_flight(path: str | Path) -> LoggedFlight:
    """The channels and messages of a log (truncated logs: as far as they go).

    A log without Foxglove channels (older than them) gets them derived here.

    Raises
    ------
    LogReadError
        If the file cannot be read as MCAP at all.
    """
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    messages: list[tuple[int, str, bytes]] = []
    mission_toml: str | None = None
    try:
        with open(path, "rb") as f:
            try:
                for record in StreamReader(f).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Metadata) and record.name == logschema.METADATA_NAME:
                        mission_toml = record.metadata.get("mission_toml")
                    elif isinstance(record, Message) and record.channel_id in channels:
                        topic = channels[record.channel_id].topic
                        messages.append((record.log_time, topic, record.data))
            except Exception:  # a truncated log: keep what was read
                if not channels:
                    raise
    except Exception as exc:
        raise LogReadError(f"cannot read {path} as MCAP: {exc}") from exc
    out: dict[str, tuple[str, str, bytes, str]] = {}
    for ch in channels.values():
        sc = schemas.get(ch.schema_id)
        if sc is not None:
            out[ch.topic] = (sc.name, sc.encoding, bytes(sc.data), ch.message_encoding)
    messages.sort(key=lambda m: m[0])
    derived = False
    if fscene.SCENE_TOPIC not in out:
        derived = True
        for dc in fscene.DERIVED:
            s = dc.schema
            out[dc.topic] = (s.name, s.encoding, bytes(s.data), s.encoding)
        builder = fscene.SceneBuilder(
            cargo_estimate=fscene.cargo_estimate_from_mission(mission_toml)
        )
        extra = [d for t, topic, data in messages for d in builder.feed(topic, t, data)]
        messages = sorted(messages + [(t, topic, data) for topic, t, data in extra])
    return LoggedFlight(out, messages, derived)


def serve_log(
    flight: LoggedFlight,
    server: FoxgloveServer,
    *,
    speed: float = 1.0,
    loops: int | None = None,
    stop: Callable[[], bool] = lambda: False,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Play ``flight`` to ``server`` at ``speed`` x its pace, ``loops`` times (None: until
    ``stop()``); returns the number of messages published. ``sleep`` and ``clock`` pace it
    (tests give a fake pair)."""
    for topic, (name, encoding, data, message_encoding) in flight.channels.items():
        server.advertise(topic, name, encoding, data, message_encoding)
    sent = 0
    done = 0
    while (loops is None or done < loops) and not stop():
        if not flight.messages:
            sleep(0.1)
            continue
        t_first = flight.messages[0][0]
        start = clock()
        for t, topic, data in flight.messages:
            if stop():
                return sent
            due = start + (t - t_first) * 1e-9 / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            server.publish(topic, t, data)
            sent += 1
        done += 1
    return sent
