"""monitor: per flight, each tracker's detection latency (age at availability) and compute time,
logged as one summary line when the flight's outcome arrives, the flight named by its number."""

from __future__ import annotations

from collections import defaultdict

from evplanner.messages import Detection, Outcome, Reset
from evplanner.stats import percentiles


class LatencyMonitor:
    """Flights are numbered 1, 2, ... in the order this monitor sees them start. A flight's id on
    the bus (`Header.flight`: the seq of its `Reset`) counts per flight client, so every `evplanner
    fly --connect` process's first flight is id 0: the id alone does not tell flights apart."""

    def __init__(self):
        self.flight: int | None = None
        """The id (reset seq) of the flight being watched."""
        self.number = 0
        """The flight's number: how many flights this monitor has seen start."""
        self._reset_from: tuple[str, int] | None = None
        self._ended = True
        self.age_ms: dict[str, list[float]] = defaultdict(list)
        self.compute_ms: dict[str, list[float]] = defaultdict(list)

    def handle(self, msg: Reset | Detection | Outcome) -> dict | None:
        """The flight's summary when its outcome comes, else None."""
        match msg:
            case Reset():
                self._start(msg)
            case Detection() if msg.header.flight == self.flight and msg.header.source_stamp_s is not None:
                self.age_ms[msg.tracker].append((msg.header.stamp_s - msg.header.source_stamp_s) * 1e3)
                self.compute_ms[msg.tracker].append(msg.compute_time_s * 1e3)
            case Outcome() if msg.header.flight == self.flight:
                self._ended = True
                return {"flight": self.number, "flight_id": self.flight, "aborted": msg.aborted, "trackers": {
                    t: {"detections": len(a), **percentiles(a, key="age_ms_p{q}"), **percentiles(self.compute_ms[t], (50,), key="compute_ms_p{q}")}
                    for t, a in sorted(self.age_ms.items())}}
        return None

    def _start(self, msg: Reset) -> None:
        """A reset is a new flight unless it is the same client's retry of the one not yet ended
        (a flight client publishes its reset again, seq + 1, until every service acked it)."""
        h = msg.header
        retry = not self._ended and self._reset_from is not None and self._reset_from == (h.source, h.seq - 1)
        if not retry:
            self.number += 1
        self.flight, self._reset_from, self._ended = h.seq, (h.source, h.seq), False
        self.age_ms.clear()
        self.compute_ms.clear()


def summary_line(s: dict) -> str:
    parts = [f"{t} {r['detections']} detections, age p50/p99 {r['age_ms_p50']:.1f}/{r['age_ms_p99']:.1f} ms, compute p50 {r['compute_ms_p50']:.1f} ms"
             for t, r in s["trackers"].items()]
    return f"flight {s['flight']} (id {s['flight_id']}){' (aborted)' if s['aborted'] else ''}: " + ("; ".join(parts) or "no detections")


def spec():
    from evplanner.dataflow.serve import table_spec

    def serve(node, args):
        mon = LatencyMonitor()
        for ev in node:
            if (s := mon.handle(ev.msg)) is not None:
                node.log.info("%s", summary_line(s))

    return table_spec("monitor", serve, __doc__)
