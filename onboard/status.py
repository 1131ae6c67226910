"""Optional status outputs: JSON to MQTT and to a file.

The router always logs a summary line and sends NAMED_VALUE_INT / STATUSTEXT
to the ground stations; these outputs are extras for tools that want JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
from pathlib import Path
from typing import Any

from onboard.router import Router
from twinlift.mqtt_address import BrokerAddress

log = logging.getLogger(__name__)


def status_topic(name: str) -> str:
    """MQTT topic of the retained JSON status of router ``name``."""
    return f"twinlift/onboard/{name}/status"


def event_topic(name: str) -> str:
    """MQTT topic of router ``name``'s events (watchdog trips, link changes)."""
    return f"twinlift/onboard/{name}/event"


class MqttStatus:
    """Publish the router's status every ``interval_s`` and its events at once.

    Reconnects on its own; a missing broker never affects the forwarding.

    Parameters
    ----------
    router
        The router to report on.
    broker
        The broker, its login and TLS (``onboard.config.status_broker``): the TLS
        context is made once, here.
    interval_s
        Period of the status message.
    """

    def __init__(self, router: Router, broker: BrokerAddress, interval_s: float) -> None:
        self.router = router
        self.broker = broker
        self.host = broker.host
        self.port = broker.port
        self._tls = broker.tls.context() if broker.tls is not None else None
        self.interval_s = interval_s
        self._events: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=100)
        router.reporter.add_listener(self._on_event)

    def _on_event(self, event: dict[str, Any]) -> None:
        with contextlib.suppress(asyncio.QueueFull):
            self._events.put_nowait(event)

    async def run(self) -> None:
        """Run until cancelled."""
        import aiomqtt

        name = self.router.config.name
        warned = False
        while True:
            try:
                async with aiomqtt.Client(
                    **self.broker.client_options(self._tls), identifier=f"onboard-{name}"
                ) as client:
                    log.info("status to %s/%s", self.broker.url, status_topic(name))
                    warned = False
                    await self._publish_loop(client)
            except aiomqtt.MqttError as exc:
                if not warned:
                    log.warning(
                        "MQTT status broker %s:%d: %s (retrying)", self.host, self.port, exc
                    )
                    warned = True
                await asyncio.sleep(1.0)

    async def _publish_loop(self, client: Any) -> None:
        name = self.router.config.name
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            timeout = max(0.0, next_t - loop.time())
            try:
                event = await asyncio.wait_for(self._events.get(), timeout)
            except asyncio.TimeoutError:  # not the builtin TimeoutError on Python 3.10
                await client.publish(
                    status_topic(name), self.router.status_json(), qos=0, retain=True
                )
                next_t = loop.time() + self.interval_s
            else:
                await client.publish(event_topic(name), json.dumps(event), qos=1)


async def write_status_file(router: Router, path: Path, interval_s: float) -> None:
    """Rewrite ``path`` atomically with the JSON status every ``interval_s``."""
    while True:
        dump_status(router, path)
        await asyncio.sleep(interval_s)


def dump_status(router: Router, path: Path) -> None:
    """Write the JSON status to ``path`` (write, then rename)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(router.status(), indent=1), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        log.warning("status file %s: %s", path, exc)
