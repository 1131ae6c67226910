"""Who may do what on the ground station's broker: the MQTT identities and their ACL.

Defined once, here. ``deploy/groundstation/acl`` is :func:`render_acl` for the
two vehicles ``q1`` and ``q2`` (a test keeps the file and this module equal),
and ``groundstation sim`` runs its loopback broker with the same rules
(``Broker(users=..., acl=render_acl(identities(routers=...)))``).

=========================  ====================================  =======================
identity                   may publish                           may receive
=========================  ====================================  =======================
``twinlift-swing``         ``PREFIX/sample``, ``PREFIX/status``  nothing
                           (its last will is on ``status``)
``twinlift-router-NAME``   ``twinlift/onboard/NAME/status``,     nothing
                           ``twinlift/onboard/NAME/event``
``twinlift-groundstation`` nothing                               all of the above
=========================  ====================================  =======================

Anonymous clients are refused by the broker (``allow_anonymous false``), and
anything not granted is denied: mosquitto drops a refused publish silently
(MQTT 3.1.1 has no way to say no), so a subscriber is what tells.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from swing_sensor.payload import DEFAULT_PREFIX, topics

__all__ = [
    "GROUNDSTATION_USER",
    "SENSOR_USER",
    "Identity",
    "identities",
    "make_passwords",
    "render_acl",
    "router_topics",
    "router_user",
]

SENSOR_USER = "twinlift-swing"
GROUNDSTATION_USER = "twinlift-groundstation"
#: The vehicles' router names in the shipped configuration (``onboard/deploy/onboard.toml``).
DEPLOYED_ROUTERS = ("q1", "q2")


def router_user(name: str) -> str:
    """The MQTT user of router ``name`` (``[router] name`` in its config)."""
    return f"twinlift-router-{name}"


def router_topics(name: str) -> tuple[str, str]:
    """The status and event topics of router ``name`` (as ``onboard.status`` publishes them)."""
    return f"twinlift/onboard/{name}/status", f"twinlift/onboard/{name}/event"


@dataclass(frozen=True, slots=True)
class Identity:
    """One MQTT user and its grants.

    Attributes
    ----------
    username : str
    role : str
        What it is (a comment in the ACL file).
    write, read : tuple of str
        Topics it may publish to, and receive from.
    """

    username: str
    role: str
    write: tuple[str, ...] = ()
    read: tuple[str, ...] = ()


def identities(
    prefix: str = DEFAULT_PREFIX, routers: Sequence[str] = DEPLOYED_ROUTERS
) -> tuple[Identity, ...]:
    """The sensor, one identity per router, and the ground station (see the module table)."""
    sensor_topics = topics(prefix)
    router_grants = [(name, router_topics(name)) for name in routers]
    return (
        Identity(SENSOR_USER, "the swing sensor on the cargo Pi", write=sensor_topics),
        *(
            Identity(router_user(name), f"the onboard router {name}", write=grants)
            for name, grants in router_grants
        ),
        Identity(
            GROUNDSTATION_USER,
            "the ground station (and swing-sensor monitor): subscribes only",
            read=sensor_topics + tuple(t for _, grants in router_grants for t in grants),
        ),
    )


def render_acl(idents: Iterable[Identity]) -> str:
    """The mosquitto ``acl_file`` text granting exactly what ``idents`` say."""
    lines = [
        "# TwinLift: who may publish and subscribe on the ground station's broker.",
        "# Generated from swing_sensor/acl.py (a test keeps this file equal to it).",
        "# Anything not granted here is denied; anonymous clients are refused",
        "# (allow_anonymous false). A denied publish is dropped without an error.",
    ]
    for ident in idents:
        lines += ["", f"# {ident.role}", f"user {ident.username}"]
        lines += [f"topic write {t}" for t in ident.write]
        lines += [f"topic read {t}" for t in ident.read]
    return "\n".join(lines) + "\n"


def make_passwords(
    directory: str | os.PathLike[str], usernames: Iterable[str]
) -> tuple[dict[str, str], dict[str, Path]]:
    """Random passwords for ``usernames``, each also written to ``DIRECTORY/USER.password``.

    For a loopback broker (``groundstation sim``, tests): give the first
    mapping to :class:`~swing_sensor.broker.Broker` and each client its file
    (mode 0600), never the password itself on a command line.

    Returns
    -------
    passwords : dict of str to str
        Username -> password.
    files : dict of str to Path
        Username -> its password file.
    """
    out = Path(directory)
    passwords: dict[str, str] = {}
    files: dict[str, Path] = {}
    for user in usernames:
        password = secrets.token_urlsafe(24)
        path = out / f"{user}.password"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(password + "\n")
        os.chmod(path, 0o600)  # also when the file existed with another mode
        passwords[user], files[user] = password, path
    return passwords, files
