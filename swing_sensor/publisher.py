"""The fast path of the samples: QoS-0 PUBLISH packets straight onto aiomqtt's socket.

aiomqtt 2.x only offers an awaited ``publish``; even paho's own publish, under
aiomqtt, costs three event-loop iterations per message (a thread-safe callback
to register the socket for writing, the write, the unregistering). At 100 Hz
that was about 3 % of a core here, more than half of the service's budget. So
while paho has nothing queued (the normal case) :class:`SamplePublisher` sends
the PUBLISH packet on its socket at once; otherwise it goes through paho's
queue, which keeps the byte stream in order. Everything else (connection,
will, status, keepalive, disconnection) stays aiomqtt's.

Over TLS paho's socket is an ``ssl.SSLSocket``: ``send`` encrypts and writes a
whole record or raises ``SSLWantWriteError``/``SSLWantReadError``. OpenSSL
then expects the same bytes again, which is what handing the message to paho
does (it builds the identical packet and retries it when the socket is
writable).
"""

from __future__ import annotations

import ssl
from typing import TYPE_CHECKING

from swing_sensor.errors import SwingSensorError
from swing_sensor.payload import SwingSample, encode_sample

if TYPE_CHECKING:
    import aiomqtt

__all__ = [
    "MAX_BEHIND",
    "MQTT_ERR_CONN_LOST",
    "MQTT_ERR_NO_CONN",
    "SamplePublisher",
    "publish_packet",
]

#: paho's ``MQTT_ERR_NO_CONN`` and ``MQTT_ERR_CONN_LOST``.
MQTT_ERR_NO_CONN = 4
MQTT_ERR_CONN_LOST = 7
#: Samples handed to the client while its previous output is still unwritten
#: before new ones are dropped (100 ms at 100 Hz): fresh data, not a backlog.
MAX_BEHIND = 10


def publish_packet(topic: bytes, payload: bytes) -> bytes:
    """An MQTT 3.1.1 PUBLISH packet, QoS 0, not retained, not a duplicate."""
    body = len(topic).to_bytes(2, "big") + topic + payload
    n = len(body)
    length = bytearray()
    while True:
        n, digit = divmod(n, 128)
        length.append(digit | (0x80 if n else 0))
        if not n:
            break
    return b"\x30" + bytes(length) + body


class SamplePublisher:
    """QoS-0 samples onto one aiomqtt connection without the per-message overhead.

    Parameters
    ----------
    client
        A connected ``aiomqtt.Client`` (its paho client is used underneath).
    topic
        The sample topic.

    Raises
    ------
    SwingSensorError
        If this aiomqtt has no paho client to publish through.
    """

    def __init__(self, client: aiomqtt.Client, topic: str) -> None:
        paho = getattr(client, "_client", None)  # aiomqtt 2.x keeps paho here
        if paho is None or not hasattr(paho, "want_write") or not hasattr(paho, "socket"):
            raise SwingSensorError("unsupported aiomqtt version: no paho client to publish through")
        self._paho = paho
        self._topic = topic
        self._topic_bytes = topic.encode()
        #: Samples offered in a row while paho still had output queued.
        self.behind = 0

    def offer(self, sample: SwingSample) -> int | None:
        """Publish ``sample`` unless the socket has fallen behind.

        Returns
        -------
        int or None
            0: sent; ``None``: dropped, more than :data:`MAX_BEHIND` samples in a
            row found paho's output still queued; otherwise the MQTT error code
            (the connection is lost).
        """
        if self.backed_up():
            self.behind += 1
            if self.behind > MAX_BEHIND:
                return None
        else:
            self.behind = 0
        return self.publish(encode_sample(sample))

    def publish(self, payload: bytes) -> int:
        """Send one message; returns an MQTT error code (0: success)."""
        sock = self._paho.socket()
        if sock is None:
            return MQTT_ERR_NO_CONN
        if not self._paho.want_write():
            packet = publish_packet(self._topic_bytes, payload)
            try:
                sent = sock.send(packet)
            except (BlockingIOError, ssl.SSLWantWriteError, ssl.SSLWantReadError):
                sent = 0  # paho takes it (the same bytes) and writes it when it can
            except OSError:
                return MQTT_ERR_CONN_LOST
            if sent == len(packet):
                return 0
            if sent:
                # Half a packet is on the wire and cannot be taken back (the
                # send buffer is full: a stalled broker). Start afresh.
                return MQTT_ERR_CONN_LOST
        return int(self._paho.publish(self._topic, payload, 0).rc)

    def backed_up(self) -> bool:
        """Whether paho still has output queued (the socket is not keeping up)."""
        return bool(self._paho.want_write())
