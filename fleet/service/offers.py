"""Model offers from the service to units, and their acknowledgements, over Zenoh.

`offer_model` puts a ModelOffer (signed registry manifest + the ONNX artifact inline) on
`fleet/v1/units/{serial}/models/offer`. An `OfferDesk` keeps each unit's latest offer and answers queries
on that key, so a unit that was offline when the model was published gets it when it comes back, and it
records each ModelAck a unit puts on `.../models/ack`.
"""

from __future__ import annotations

import base64
import json
import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from fleet.transport import keys
from fleet.transport.chunks import put_reliable, sha256_hex
from fleet.transport.messages import MAX_CHUNK_BYTES, MessageError, ModelAck, ModelOffer, parse_message

log = logging.getLogger(__name__)


def build_offer(serial: str, artifact: bytes, manifest_json: str) -> ModelOffer:
    """Make the offer of `artifact` (ONNX bytes) described by its signed registry manifest (JSON text)."""
    if len(artifact) > MAX_CHUNK_BYTES:
        raise ValueError(f"artifact of {len(artifact)} bytes is over the inline limit of {MAX_CHUNK_BYTES}")
    manifest = json.loads(manifest_json)
    return ModelOffer(serial=serial, name=manifest["name"], version=int(manifest["version"]),
                      sha256=sha256_hex(artifact), size=len(artifact), manifest_json=manifest_json,
                      artifact_b64=base64.b64encode(artifact).decode())


def offer_model(session: zenoh.Session, serial: str, artifact: bytes, manifest_json: str) -> ModelOffer:
    """Put a model offer to unit `serial` and return it (reliable, blocking put)."""
    offer = build_offer(serial, artifact, manifest_json)
    put_reliable(session, keys.model_offer(serial), offer)
    return offer


class OfferDesk:
    """The service's side of model delivery: offers kept per unit, answered on query, acks recorded."""

    def __init__(self, session: zenoh.Session, on_ack: Callable[[ModelAck], None] | None = None) -> None:
        self.session, self.on_ack = session, on_ack
        self._offers: dict[str, ModelOffer] = {}
        self._acks: dict[str, ModelAck] = {}
        self._lock = threading.Lock()
        self._decls: list[Any] = [session.declare_queryable(keys.ALL_MODEL_OFFERS, self._on_query),
                       session.declare_subscriber(keys.ALL_MODEL_ACKS, self._on_ack)]

    def offer(self, serial: str, artifact: bytes, manifest_json: str) -> ModelOffer:
        """Offer a model to `serial` now and keep it as that unit's current offer."""
        offer = build_offer(serial, artifact, manifest_json)
        with self._lock:
            self._offers[serial] = offer
        put_reliable(self.session, keys.model_offer(serial), offer)
        return offer

    def last_ack(self, serial: str) -> ModelAck | None:
        """Return the latest ack unit `serial` sent, if any."""
        with self._lock:
            return self._acks.get(serial)

    def close(self) -> None:
        """Undeclare the queryable and the ack subscriber."""
        for decl in self._decls:
            decl.undeclare()

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            serial = keys.parse_unit_key(str(query.key_expr))
            with self._lock:
                offer = self._offers.get(serial)
            if offer is not None:
                query.reply(keys.model_offer(serial), offer.to_bytes())
        except Exception:
            log.exception("offer query %s failed", query.key_expr)

    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = parse_message(ModelAck, sample.payload.to_bytes())
            if ack.serial != keys.parse_unit_key(str(sample.key_expr)):
                raise MessageError("bad_message", f"ack for unit {ack.serial} put under another unit's key")
        except MessageError as err:
            log.warning("model ack on %s refused: %s", sample.key_expr, err.reason)
            return
        with self._lock:
            self._acks[ack.serial] = ack
        log.info("unit %s: model %s %s (%s)", ack.serial, ack.version,
                 "installed" if ack.installed else "refused", ack.reason)
        if self.on_ack is not None:
            self.on_ack(ack)
