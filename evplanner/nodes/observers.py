"""Loops of the services that only watch: the MCAP recorder and the Rerun viewer."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from evplanner.bus.node import Node
from evplanner.messages import STREAMS, decode
from evplanner.recording import Recorder, run_metadata, stream_suffix


def unused_path(path: str) -> str:
    """`path`, or `stem.N.mcap` for the first N that does not exist yet (a recording is never overwritten)."""
    p = Path(path)
    n = 1
    while p.exists():
        p = Path(path).with_suffix(f".{n}{Path(path).suffix}")
        n += 1
    return str(p)


def serve_recorder(node: Node, output: str, flush_interval_s: float = 0.5) -> dict:
    """Write every message of the run to `output` until stopped, then drain and finish the file."""
    output = unused_path(output)
    rec = Recorder(output, run_metadata(node.run_id), flush_interval_s=flush_interval_s)
    node.log.info("recording %s to %s", node.prefix, output)

    def write(ev) -> None:
        suffix = stream_suffix(ev.key)
        if suffix is not None:
            try:
                msg = decode(ev.msg, STREAMS[suffix])
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
                node.dropped[ev.key] += 1
                node.log.warning("dropped a bad message on %s: %s", ev.key, e)
                return
        rec.write(ev.key, ev.msg)
        if suffix == "ctl/reset":
            meta = {"config": msgspec.json.encode(msg.config).decode(), "clock": msg.clock, "seed": str(msg.config.seed)}
            rec.add_metadata(f"flight/{msg.header.seq}", meta)

    try:
        while not node.stopping:
            ev = node.recv(0.2)
            if ev is None:
                rec.maybe_flush()
            else:
                write(ev)
        for ev in node.drain():
            write(ev)
    finally:
        summary = {**rec.summary(), "rejected": dict(node.dropped)}
        rec.add_metadata("recorder_summary", {"summary": json.dumps(summary)})
        rec.finish()
        gaps = sum(len(v) for v in summary["gaps"].values())
        node.log.info("recorded %d messages on %d streams to %s; sequence gaps: %d", summary["messages"], len(summary["streams"]), output, gaps)
        for topic, n in summary["streams"].items():
            node.log.info("  %-40s %7d", topic, n)
    return summary


def serve_viewer(node: Node, save: str | None = None, grpc_url: str | None = None) -> None:
    """Mirror the run into Rerun: to a .rrd file (`save`) and/or a live viewer (`grpc_url`)."""
    from evplanner.viewer import RerunMirror, new_recording

    rec = new_recording(node.run_id)
    if save:
        rec.save(save)
    if grpc_url:
        rec.connect_grpc(grpc_url)
    mirror = RerunMirror(rec)
    try:
        for ev in node:
            mirror.on_message(ev.msg)
        for ev in node.drain():
            mirror.on_message(ev.msg)
    finally:
        rec.flush()
        rec.disconnect()
