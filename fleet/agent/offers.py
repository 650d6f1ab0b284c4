"""The unit's side of model delivery: take a ModelOffer, hand it to the installer, put a ModelAck.

The installer is any callable `install(artifact: bytes, manifest_json: str) -> int` returning the version
now active (e.g. `fleet.agent.installer.ModelInstaller.install(...).version`); it raises to refuse, and an
exception's `code` / `reason` attributes, when present, go into the ack. An offer whose bytes do not match
its own sha256 or size is refused before the installer sees it.
"""

from __future__ import annotations

import base64
import binascii
import logging
import threading
from collections.abc import Callable

import zenoh

from fleet.transport import keys
from fleet.transport.chunks import put_reliable, sha256_hex
from fleet.transport.messages import MessageError, ModelAck, ModelOffer, parse_message

log = logging.getLogger(__name__)
Install = Callable[[bytes, str], int]


class OfferRefused(ValueError):
    """An offer refused before installation: `code` says why."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code, self.reason = code, reason


def offered_artifact(offer: ModelOffer) -> bytes:
    """Decode an offer's inline artifact and check its size and sha256; raise OfferRefused if they differ."""
    if offer.artifact_b64 is None:
        raise OfferRefused("no_artifact", "the offer carries no inline artifact")
    try:
        artifact = base64.b64decode(offer.artifact_b64, validate=True)
    except binascii.Error as err:
        raise OfferRefused("bad_artifact", f"artifact is not base64: {err}") from err
    if len(artifact) != offer.size or sha256_hex(artifact) != offer.sha256:
        raise OfferRefused("checksum", f"artifact ({len(artifact)} bytes, sha256 {sha256_hex(artifact)[:12]}) "
                           f"does not match the offer ({offer.size} bytes, {offer.sha256[:12]})")
    return artifact


class OfferListener:
    """Receives model offers for one unit, installs them one at a time and acknowledges each."""

    def __init__(self, session: zenoh.Session, serial: str, install: Install,
                 on_ack: Callable[[ModelAck], None] | None = None) -> None:
        self.session, self.serial, self.install, self.on_ack = session, serial, install, on_ack
        self._lock = threading.Lock()
        self._closed = False
        self.acks: list[ModelAck] = []
        self._sub = session.declare_subscriber(keys.model_offer(serial), self._on_sample)

    def fetch(self, timeout_s: float = 2.0) -> ModelAck | None:
        """Ask the service for this unit's current offer (after a restart or reconnection) and handle it."""
        for reply in self.session.get(keys.model_offer(self.serial), timeout=timeout_s):
            if reply.ok is not None:
                return self.handle(reply.ok.payload.to_bytes())
        return None

    def close(self) -> None:
        """Stop listening for offers, after the offer being installed (if any) is acknowledged."""
        self._sub.undeclare()
        with self._lock:  # an offer already handed to the callback finishes first; later ones are dropped
            self._closed = True

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.handle(sample.payload.to_bytes())
        except Exception:
            log.exception("unit %s: handling a model offer failed", self.serial)

    def handle(self, payload: bytes) -> ModelAck | None:
        """Install one offer payload and put the ack; None when the payload is not an offer for this unit."""
        try:
            offer = parse_message(ModelOffer, payload)
        except MessageError as err:
            log.warning("unit %s: model offer refused: %s", self.serial, err.reason)
            return None
        if offer.serial != self.serial:
            return None
        with self._lock:
            if self._closed:
                return None
            ack = self._install(offer)
            self.acks.append(ack)
            put_reliable(self.session, keys.model_ack(self.serial), ack)
        if self.on_ack is not None:
            self.on_ack(ack)
        return ack

    def _install(self, offer: ModelOffer) -> ModelAck:
        try:
            active = self.install(offered_artifact(offer), offer.manifest_json)
        except Exception as err:  # every refusal is acknowledged with its reason; the old model stays
            code = getattr(err, "code", type(err).__name__)
            reason = getattr(err, "reason", str(err))
            return ModelAck(serial=self.serial, version=offer.version, sha256=offer.sha256, installed=False,
                            reason=f"{code}: {reason}")
        return ModelAck(serial=self.serial, version=offer.version, sha256=offer.sha256, installed=True,
                        reason="installed", active_version=active)
