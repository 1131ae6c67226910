"""The emulated stack trusts no sender either: keys, broker users, ACL and TLS for ``sim``.

``groundstation sim`` runs what a field deployment runs, on loopback:

* **MAVLink signing** on both hops: one key file per vehicle in the stack's working
  directory (``onboard.keys.generate_key_file``, mode 0600); each vehicle router
  gets ``--key`` of its vehicle, and the derived mission's ``[links] keys`` names the
  same files for the ground routers the flight app starts. ``--insecure`` runs every
  router without signing instead (shown in the live view and the log).
* **The broker** as ``deploy/groundstation`` configures it, when mosquitto is
  installed: a password per identity (``swing_sensor.acl``: the swing sensor, the
  ground station, the vehicles' routers), the ACL, TLS with a throwaway CA. Each
  client gets its password *file*, never the password on a command line. The
  embedded amqtt broker (no mosquitto) can only be anonymous plain MQTT: that is
  said loudly, and the flight app shows the swing link as insecure.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swing_sensor.broker import Broker

__all__ = ["StackSecurity"]

#: The emulated routers' names (the ACL has an identity for each).
ROUTER_NAMES = ("router1", "router2")


class StackSecurity:
    """Keys and broker credentials of one emulated stack (see the module docstring).

    Parameters
    ----------
    workdir
        The stack's working directory (keys and password files go there).
    insecure
        No MAVLink signing (``--insecure``).
    """

    def __init__(self, workdir: Path, *, insecure: bool = False) -> None:
        self.workdir = Path(workdir)
        self.insecure = insecure
        self.keys: list[Path] = []
        self.broker: Broker | None = None
        self.secure_broker = False
        self._password_files: dict[str, Path] = {}

    # -- MAVLink ---------------------------------------------------------------------------

    def make_keys(self) -> list[Path]:
        """One signing key file per vehicle (none with ``insecure``)."""
        from onboard.keys import generate_key_file

        if self.insecure:
            return []
        keydir = self.workdir / "keys"
        keydir.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.keys = []
        for i in (1, 2):
            path = keydir / f"q{i}.key"
            generate_key_file(path, force=True)
            self.keys.append(path)
        return self.keys

    def router_signing(self, index: int) -> list[str]:
        """The vehicle router's signing options: ``--key`` of its vehicle, or ``--insecure``."""
        if self.insecure:
            return ["--insecure"]
        return ["--key", str(self.keys[index])]

    # -- MQTT ------------------------------------------------------------------------------

    def start_broker(self) -> Broker:
        """The broker: mosquitto with users, the ACL and TLS; else the anonymous amqtt."""
        from swing_sensor.acl import identities, make_passwords, render_acl
        from swing_sensor.broker import Broker

        probe = Broker("auto")
        if probe.kind != "mosquitto":
            print(
                "groundstation sim: mosquitto is not installed: the embedded amqtt broker is "
                "anonymous plain MQTT (INSECURE: anyone on this machine can feed the swing "
                "angle); apt install mosquitto for users, the ACL and TLS",
                file=sys.stderr,
                flush=True,
            )
            self.broker = probe.start()
            return self.broker
        idents = identities(routers=ROUTER_NAMES)
        secrets_dir = self.workdir / "mqtt"
        secrets_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        passwords, files = make_passwords(secrets_dir, [i.username for i in idents])
        self._password_files = files
        self.broker = Broker("mosquitto", users=passwords, acl=render_acl(idents), tls=True).start()
        self.secure_broker = True
        return self.broker

    def _broker(self) -> Broker:
        if self.broker is None:
            raise RuntimeError("start the broker first")
        return self.broker

    def password_file(self, user: str) -> Path:
        """The password file made for ``user`` (a secure broker only)."""
        return self._password_files[user]

    def sensor_options(self) -> list[str]:
        """``swing-sensor run``'s credential options (user, password file, CA)."""
        from swing_sensor.acl import SENSOR_USER

        return self._client_options(SENSOR_USER)

    def _client_options(self, user: str) -> list[str]:
        broker = self._broker()
        if not self.secure_broker:
            return []
        return [
            "--username",
            user,
            "--password-file",
            str(self._password_files[user]),
            "--ca-file",
            str(broker.ca_file),
        ]

    def links(self) -> dict[str, Any]:
        """The derived mission's ``[links]`` entries: keys or insecure, the broker's login."""
        from swing_sensor.acl import GROUNDSTATION_USER

        broker = self._broker()
        out: dict[str, Any] = {"mqtt": broker.url}
        if self.insecure:
            out["insecure"] = True
        else:
            out["keys"] = [str(k) for k in self.keys]
        if self.secure_broker:
            out["mqtt_username"] = GROUNDSTATION_USER
            out["mqtt_password_file"] = str(self._password_files[GROUNDSTATION_USER])
            out["mqtt_ca_file"] = str(broker.ca_file)
        return out

    def describe(self) -> str:
        """One line for ``sim``'s start message."""
        signing = "MAVLink signing OFF (--insecure)" if self.insecure else "MAVLink signed"
        broker = self._broker()
        mqtt = (
            f"{broker.kind} {broker.url} with users, ACL and TLS"
            if self.secure_broker
            else f"{broker.kind} {broker.url} ANONYMOUS, NO TLS"
        )
        return f"{signing}; broker {mqtt}"
