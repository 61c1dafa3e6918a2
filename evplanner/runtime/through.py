"""`evplanner replay REC --through SERVICE`: a recording through live copies of services.

On a private router, with a recorder: the recording's inputs go to live services (the recorded
outputs of those services are left out), and their new outputs are diffed against the recorded
ones. Runtime-level (it starts a pipeline); the replay itself is `io.replay.replay`.
"""

from __future__ import annotations

import time
from pathlib import Path

from evplanner.bus.node import Node
from evplanner.dataflow.graph import ROLES, SERVICES
from evplanner.errors import ConfigError
from evplanner.io.observers import unused_path
from evplanner.io.recording import info, read_messages, sequence_gaps, stream_suffix
from evplanner.io.replay import publisher_of, replay
from evplanner.messages import lockstep_part
from evplanner.runtime.pipeline import Pipeline
from evplanner.safepath import check_output

THROUGH_IDLE_S = 5.0
"""`replay --through` stops waiting for the live services' outputs after this long without one."""


def replay_through(path: str | Path, through: list[str], out: str | Path | None = None, rate: float = 0.0, progress: bool = False,
                   timeout_s: float = 300.0, force: bool = False) -> dict:
    """Replay a recording through live copies of `through` (e.g. `tracker_ev`) on a private
    router, record everything to `out` (the replayed streams and the new outputs), and compare
    the new outputs with the recorded ones, flight by flight: one command for "run today's
    tracker on yesterday's data". The recorded outputs and acks of those services are not
    replayed (the live ones publish them), so the output has no second publisher of a stream,
    and its sequence gaps are only those the input already had. A lockstep recording is played
    at the pace of the live services' tick acks, as its own flight was (`replay(pace_by=)`); the
    planner (with a `pgnn` service for its velocity model) and the controller replay exactly
    only so, and a realtime recording is refused for them. `difference`: a line naming the
    first difference, "" when identical."""

    unknown = [n for n in through if n not in ROLES]
    if not through or unknown:
        raise ConfigError(f"--through {', '.join(unknown) or '(none)'}: not a dataflow service (choose from {', '.join(ROLES)})")
    src = Path(path)
    out = Path(out) if out else Path(unused_path(str(src.with_name(f"{src.stem}.through-{'+'.join(through)}.mcap"))))
    check_output(out, src, force=force)  # the overwrite rule: never the input, an existing file only with --force
    msgs = [m for m in read_messages(src, tolerate_truncation=True) if stream_suffix(m.topic) is not None]
    lockstep = _check_replayable(src, msgs, through)
    meta = info(src)["metadata"]
    run_id = meta.get("run", {}).get("run_id") or "replay"
    produced = sorted({s for n in through for s in SERVICES[n].streams["outputs"] if s != "ctl/ack"})
    ended = _outcome_ticks(msgs)
    recorded = {s: [d for m in msgs if stream_suffix(m.topic) == s and publisher_of(m) in through and not _after_outcome(d := m.decoded(), ended)]
                for s in produced}
    live: dict[str, list] = {s: [] for s in produced}
    with Pipeline(run_id=run_id, record_path=str(out), record_frames=True, only=tuple(through), pgnn="planner" in through and _learned(msgs),
                  record_force=force) as p:
        with Node("replay", run_id, inputs=produced, connect=[p.endpoint]) as capture:
            # The recorder may be seconds behind a replay at rate 0 on a loaded machine: stopping it
            # then would lose the tail, so the replay waits for it too.
            report = replay(src, run_id, [p.endpoint], rate, skip_publishers=(*through, "recorder"), await_reset_acks=tuple(through),
                            drain=("recorder",), progress=progress, pace_by=tuple(through) if lockstep else ())
            deadline = time.monotonic() + timeout_s
            idle_since = time.monotonic()
            while sum(map(len, live.values())) < sum(map(len, recorded.values())) and time.monotonic() < deadline:
                ev = capture.recv(0.2)
                if ev is not None:
                    if not _after_outcome(ev.msg, ended):
                        live[stream_suffix(ev.key)].append(ev.msg)
                    idle_since = time.monotonic()
                elif time.monotonic() - idle_since > THROUGH_IDLE_S:
                    break
    gaps_in, gaps_out = sequence_gaps(msgs), sequence_gaps(read_messages(out))
    unexpected = {k: v for k, v in gaps_out.items() if len(v) > len(gaps_in.get(k, []))}
    streams, differences = {}, []
    for s in produced:
        a, b = (sorted((lockstep_view(d) for d in xs), key=_order) for xs in (recorded[s], live[s]))
        first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), None)
        streams[s] = {"recorded": len(a), "live": len(b), "identical": len(a) == len(b) and first is None,
                      "first_difference": first if first is not None else (min(len(a), len(b)) if len(a) != len(b) else None)}
        if not streams[s]["identical"]:
            differences.append(_difference(s, a, b, streams[s]["first_difference"]))
    return {"recording": str(src), "output": str(out), "through": list(through), "run_id": run_id, "replayed": report["messages"],
            "played_s": report["played_s"], "streams": streams, "identical": all(v["identical"] for v in streams.values()),
            "gaps_in_input": sum(map(len, gaps_in.values())), "unexpected_gaps": sum(len(v) - len(gaps_in.get(k, [])) for k, v in unexpected.items()),
            "difference": "; ".join(differences), "warnings": report["warnings"]}


def summary_lines(report: dict) -> list[str]:
    """`replay_through`'s report for a person: per stream, live vs recorded counts and where they
    first differ; then the new recording and its unexpected sequence gaps."""
    lines = []
    for s, d in report["streams"].items():
        verdict = "identical" if d["identical"] else f"differ from #{d['first_difference']}"
        lines.append(f"{s}: {d['live']} live vs {d['recorded']} recorded, {verdict}")
    return lines + [f"recorded to {report['output']}; unexpected sequence gaps: {report['unexpected_gaps']} (the input had {report['gaps_in_input']})"]


def _outcome_ticks(msgs) -> dict[int, int]:
    """Each flight's last tick: its outcome's."""
    return {(h := m.decoded().header).flight: h.tick for m in msgs if stream_suffix(m.topic) == "sim/outcome"}


def _after_outcome(msg, ended: dict[int, int]) -> bool:
    """An output for the tick of the flight's outcome or later reaches no one (the sim has ended
    the flight), and whether a node gets to it before the next reset is a race in any live run
    (the controller's command for the last state): not compared."""
    h = msg.header
    return h.flight in ended and h.tick >= ended[h.flight]


def _learned(msgs) -> bool:
    """Whether a flight flew a learned velocity model (the planner then asks a `pgnn` service)."""
    from evplanner.config import Learned

    return any(isinstance(m.decoded().config.speed_model, Learned) for m in msgs if stream_suffix(m.topic) == "ctl/reset")


CLOCK_DEPENDENT = ("planner", "controller")
"""Services whose outputs depend on when each input arrived in a realtime run: they read only the
newest `sim/state` (and the planner's perception-loss failsafe runs on it)."""


def _check_replayable(src: Path, msgs, through) -> bool:
    """Whether the recording is lockstep (then the replay is paced by the live services' tick
    acks, as the recorded barrier was); refuses, up front, what cannot replay exactly."""
    from evplanner.config import Clock

    clocks = {m.decoded().clock for m in msgs if stream_suffix(m.topic) == "ctl/reset"}
    if not clocks:
        raise ConfigError(f"{src}: no flight (no ctl/reset) to replay through {', '.join(through)}")
    bad = [n for n in through if n in CLOCK_DEPENDENT]
    if Clock.REALTIME in clocks and bad:
        raise ConfigError(f"--through {', '.join(bad)}: {src.name} holds a realtime flight, whose {' and '.join(bad)} output depends on "
                          "when each state arrived (only the newest is read): it cannot be replayed exactly; record a lockstep flight")
    return clocks == {Clock.LOCKSTEP}


def _difference(stream: str, recorded: list, live: list, first: int) -> str:
    """One line: how many of each, and the fields in which the first differing pair differs."""
    import msgspec

    what = f"{stream}: {len(live)} live vs {len(recorded)} recorded"
    if first >= min(len(recorded), len(live)):
        return f"{what} (the first {first} identical)"
    a, b = msgspec.structs.asdict(recorded[first]), msgspec.structs.asdict(live[first])
    fields = [k for k in a if a[k] != b.get(k)]
    if "header" in fields:
        ha, hb = msgspec.structs.asdict(a["header"]), msgspec.structs.asdict(b["header"])
        fields = [f"header.{k}" for k in ha if ha[k] != hb.get(k)] + [f for f in fields if f != "header"]
    return f"{what}, #{first} differs in {', '.join(fields)}"


def lockstep_view(msg):
    """A message without what the wall clock and the transport set (seq, source, wall stamps,
    stage and compute times): what a lockstep replay must reproduce, for any output type."""
    import msgspec

    from evplanner.messages import Detection, StageTimes

    if isinstance(msg, Detection):
        return lockstep_part(msg)
    h = msgspec.structs.replace(msg.header, seq=0, source="", wall_ns=0, source_wall_ns=0, recv_wall_ns=0, replay_offset_ns=0)
    fields = {"header": h}
    for name, blank in (("stages", StageTimes()), ("compute_time_s", 0.0), ("render_s", 0.0)):
        if hasattr(msg, name):
            fields[name] = blank
    return msgspec.structs.replace(msg, **fields)


def _order(msg) -> tuple:
    h = msg.header
    return (h.flight, h.tick, h.stamp_s, h.source_stamp_s or 0.0)
