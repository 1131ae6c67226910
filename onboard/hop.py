"""The router's end of the signed WiFi hop: what it signs, what it lets in, what it counts.

:class:`SignedHop` is the one place where the router's network side meets
MAVLink 2 signing (:mod:`onboard.signing`):

* every frame the router sends to the network side is signed (once, whatever
  the number of network endpoints), with the router's link id and its own
  gap-free sequence per sender;
* every frame that arrives from the network side is verified before anything
  else looks at it (the watchdog, the counters, the flight controller); the
  unsigned, the badly signed and the replayed are dropped and counted apart,
  and the last one rejected is remembered (source, reason, when) for the status.
  The network's own duplicates and reordered frames are dropped too (a signed
  stream's timestamps only move forward) and counted as ``duplicate`` and
  ``late``, apart from the attacks.

With ``--insecure`` the hop signs and checks nothing, and says so: in the status,
in every summary line and, through the router, as STATUSTEXT.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from onboard.framing import Frame
from onboard.signing import (
    FrameSigner,
    SignatureVerifier,
    SigningClock,
    Verdict,
    key_fingerprint,
)

__all__ = ["INSECURE_TEXT", "SignedHop"]

#: What the router says, loudly, when it runs with ``--insecure``.
INSECURE_TEXT = "MAVLink signing OFF (--insecure): anyone on the network can command the vehicle"

_REJECTED = tuple(v for v in Verdict if v is not Verdict.OK)


class SignedHop:
    """Signing and verification on the router's network side.

    Parameters
    ----------
    key
        The 32-byte secret; ``None``: insecure (nothing signed, nothing checked).
    link_id
        The link id of the router's signatures.
    clock
        Monotonic clock in seconds (the router's).
    wall_clock
        Unix time in seconds, read once to start the signing clock.
    sign_local_link_id
        With a value, :meth:`to_local` signs too, with this link id (the flight
        controller holds the key and refuses unsigned frames).

    Attributes
    ----------
    rejected : Counter
        Frames dropped, by reason (``unsigned``, ``bad_signature``, ``replayed``,
        ``duplicate``, ``late``).
    accepted : int
        Frames whose signature checked out.
    """

    def __init__(
        self,
        key: bytes | None,
        link_id: int,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        sign_local_link_id: int | None = None,
    ) -> None:
        self.enabled = key is not None
        self.link_id = link_id
        self.fingerprint = key_fingerprint(key) if key is not None else ""
        self.rejected: Counter[str] = Counter({v.value: 0 for v in _REJECTED})
        self.accepted = 0
        self.last_rejected: dict[str, Any] | None = None
        self._clock = clock
        self._t0 = clock()
        self._signer: FrameSigner | None = None
        self._verifier: SignatureVerifier | None = None
        self._local_signer: FrameSigner | None = None
        if key is not None:
            signing_clock = SigningClock(clock, wall_clock())
            self._signer = FrameSigner(key, link_id, signing_clock)
            self._verifier = SignatureVerifier(key, signing_clock)
            if sign_local_link_id is not None:
                self._local_signer = FrameSigner(
                    key, sign_local_link_id, signing_clock, resequence=False
                )

    # -- the forwarding path ---------------------------------------------------------

    def to_network(self, frames: list[bytes]) -> bytes:
        """One datagram for the network side: ``frames`` signed (or as they are, insecure)."""
        signer = self._signer
        if signer is None:
            return frames[0] if len(frames) == 1 else b"".join(frames)
        return signer.sign_all(frames)

    def to_local(self, frames: list[bytes]) -> bytes:
        """What goes to the local side: the original bytes, or re-signed with ``sign_local``."""
        signer = self._local_signer
        if signer is None:
            return frames[0] if len(frames) == 1 else b"".join(frames)
        return signer.sign_all(frames)

    def admit(self, frame: Frame) -> bool:
        """Whether a frame from the network side may go on; counts the ones that may not."""
        verifier = self._verifier
        if verifier is None:
            return True
        verdict = verifier.verify(frame.raw)
        if verdict is Verdict.OK:
            self.accepted += 1
            return True
        self.rejected[verdict.value] += 1
        if verdict is Verdict.DUPLICATE or verdict is Verdict.LATE:
            return False  # the network's doing, not worth remembering as a rejection
        self.last_rejected = {
            "t": round(self._clock() - self._t0, 3),  # seconds since start, as events
            "source": f"{frame.sysid}/{frame.compid}",
            "msgid": frame.msgid,
            "reason": verdict.value,
        }
        return False

    # -- reporting ---------------------------------------------------------------------

    @property
    def rejected_total(self) -> int:
        """Frames refused as unsigned, badly signed or replayed (the network's duplicates
        and late frames apart)."""
        r = self.rejected
        return r["unsigned"] + r["bad_signature"] + r["replayed"]

    def summary(self) -> str:
        """One part of the log line."""
        if not self.enabled:
            return "signing OFF (insecure)"
        r = self.rejected
        return (
            f"signing on (key {self.fingerprint}): {self.rejected_total} rejected "
            f"({r['unsigned']} unsigned, {r['bad_signature']} bad, {r['replayed']} replayed), "
            f"{r['duplicate']} duplicate, {r['late']} late"
        )

    def status(self) -> dict[str, Any]:
        """JSON-ready snapshot (the ``signing`` part of the router status)."""
        streams = self._verifier.streams if self._verifier is not None else {}
        return {
            "enabled": self.enabled,
            "insecure": not self.enabled,
            "key_fingerprint": self.fingerprint or None,
            "link_id": self.link_id if self.enabled else None,
            "sign_local": self._local_signer is not None,
            "accepted": self.accepted,
            "signed": self._signer.signed if self._signer is not None else 0,
            "rejected": self.rejected_total,
            "rejected_by_reason": dict(self.rejected),
            "last_rejected": self.last_rejected,
            "streams": [f"{link}/{sysid}/{compid}" for (link, sysid, compid) in sorted(streams)],
        }
