"""monitor: per flight, each tracker's detection latency (age at availability) and compute time,
logged as one summary line when the flight's outcome arrives."""

from __future__ import annotations

from collections import defaultdict

from evplanner.messages import Detection, Outcome, Reset
from evplanner.stats import percentiles


class LatencyMonitor:
    def __init__(self):
        self.flight: int | None = None
        self.age_ms: dict[str, list[float]] = defaultdict(list)
        self.compute_ms: dict[str, list[float]] = defaultdict(list)

    def handle(self, msg: Reset | Detection | Outcome) -> dict | None:
        """The flight's summary when its outcome comes, else None."""
        match msg:
            case Reset():
                self.flight = msg.header.seq
                self.age_ms.clear()
                self.compute_ms.clear()
            case Detection() if msg.header.flight == self.flight and msg.header.source_stamp_s is not None:
                self.age_ms[msg.tracker].append((msg.header.stamp_s - msg.header.source_stamp_s) * 1e3)
                self.compute_ms[msg.tracker].append(msg.compute_time_s * 1e3)
            case Outcome() if msg.header.flight == self.flight:
                return {"flight": self.flight, "aborted": msg.aborted, "trackers": {
                    t: {"detections": len(a), **percentiles(a, key="age_ms_p{q}"), **percentiles(self.compute_ms[t], (50,), key="compute_ms_p{q}")}
                    for t, a in sorted(self.age_ms.items())}}
        return None


def summary_line(s: dict) -> str:
    parts = [f"{t} {r['detections']} detections, age p50/p99 {r['age_ms_p50']:.1f}/{r['age_ms_p99']:.1f} ms, compute p50 {r['compute_ms_p50']:.1f} ms"
             for t, r in s["trackers"].items()]
    return f"flight {s['flight']}{' (aborted)' if s['aborted'] else ''}: " + ("; ".join(parts) or "no detections")


def spec():
    from evplanner.dataflow.serve import table_spec

    def serve(node, args):
        mon = LatencyMonitor()
        for ev in node:
            if (s := mon.handle(ev.msg)) is not None:
                node.log.info("%s", summary_line(s))

    return table_spec("monitor", serve, __doc__)
