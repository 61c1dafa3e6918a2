"""An in-memory port for the lockstep objects: for unit tests of the ordering rules only (the
integration tests run on real Zenoh). It stamps headers as `bus.Node.publish` does and keeps
what was published, in order, for a test to deliver in whatever order it likes."""

from __future__ import annotations

import logging
from collections import Counter

import msgspec

from evplanner.messages import refusal


class MemoryPort:
    def __init__(self, service: str, outputs: list[str]):
        self.service = service
        self.outputs = [*outputs, *([] if "ctl/ack" in outputs else ["ctl/ack"])]
        self.log = logging.getLogger(f"evplanner.memory.{service}")
        self.dropped: Counter[str] = Counter()
        self.last_seq: dict[str, int] = {}
        self.sent: list[tuple[str, object]] = []
        """(stream, message) in publication order."""

    def publish(self, stream: str, msg) -> int:
        seq = self.last_seq.get(stream, -1) + 1
        self.last_seq[stream] = seq
        self.sent.append((stream, msgspec.structs.replace(msg, header=msgspec.structs.replace(msg.header, seq=seq, source=self.service))))
        return seq

    def reject(self, reset_seq: int, reason: str, tick: int = -1) -> None:
        self.publish("ctl/ack", refusal(self.service, reset_seq, reason, tick))

    def take_sent(self) -> list[tuple[str, object]]:
        out, self.sent = self.sent, []
        return out
