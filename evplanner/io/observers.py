"""Loops of the services that only watch: the MCAP recorder and the Rerun viewer."""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import msgspec

from evplanner.bus import key
from evplanner.bus.node import Node
from evplanner.config import Clock
from evplanner.errors import ConfigError
from evplanner.messages import CameraFrame, Header, RecorderStatus, decode, encode
from evplanner.streams import STREAM_ROWS, STREAMS, Recorded
from evplanner.io.recording import LogClock, Recorder, instance_source, run_metadata, stream_suffix

_THINNED = {s.name for s in STREAM_ROWS if s.recorded is Recorded.THINNED}
"""Streams whose images the recorder keeps at its `--frame-rate` (`FrameThinning`)."""

SPLITS = ("none", "flight")
FRAME_IMAGE_RATE_HZ = 10.0
"""The rate the recorder keeps camera intensity images at by default (`--frame-rate`): enough to
look at in a viewer; `--record-frames` keeps every one (what replaying the event sensor needs)."""


class FrameThinning:
    """What of a `sim/frame` a recording keeps. Always the pose, intrinsics and ground-truth box
    (every frame: scoring needs them); the intensity image at `image_rate_hz` (None: every one,
    0: none); never the true depth (the depth sensor's frames are recorded on `sensor/depth`:
    one depth image per capture, not two)."""

    def __init__(self, image_rate_hz: float | None = FRAME_IMAGE_RATE_HZ):
        if image_rate_hz is not None and not image_rate_hz >= 0:
            raise ConfigError(f"--frame-rate must be >= 0, got {image_rate_hz}")
        self.image_rate_hz = image_rate_hz
        self._last_bin: dict[int, int] = {}

    def _image_due(self, h: Header) -> bool:
        if self.image_rate_hz is None:
            return True
        if self.image_rate_hz == 0:
            return False
        b = int(h.stamp_s * self.image_rate_hz + 1e-9)
        if self._last_bin.get(h.flight) == b:
            return False
        self._last_bin[h.flight] = b
        return True

    def __call__(self, msg: CameraFrame, payload: bytes) -> bytes:
        keep = msg.intensity is not None and self._image_due(msg.header)
        if msg.depth_m is None and (keep or msg.intensity is None):
            return payload
        return encode(msgspec.structs.replace(msg, depth_m=None, intensity=msg.intensity if keep else None))


def _taken(p: Path) -> bool:
    return p.exists() or p.with_name(p.name + Recorder.PART_SUFFIX).exists()


def unused_path(path: str) -> str:
    """`path`, or `stem.N.mcap` for the first N whose name and `.part` are both free: a recording
    is never overwritten, not even a killed recorder's salvageable `.part`."""
    p = Path(path)
    n = 1
    while _taken(p):
        p = Path(path).with_suffix(f".{n}{Path(path).suffix}")
        n += 1
    return str(p)


def split_paths(output: str) -> Iterator[str]:
    """The files of a split recording: `<stem>_<n><suffix>`, n = 0, 1, 2, ... (`ros2 bag record`'s
    `<name>_<n>.mcap`; `stem.N` stays `unused_path`'s "another recording"). Numbering continues
    after the highest n already in the folder (file or `.part`), so a restarted recorder overwrites
    nothing and its files sort after the old ones."""
    p = Path(output)
    pattern = re.compile(re.escape(p.stem) + r"_(\d+)" + re.escape(p.suffix) + "(" + re.escape(Recorder.PART_SUFFIX) + ")?$")
    found = [int(m.group(1)) for f in (p.parent.iterdir() if p.parent.is_dir() else ()) if (m := pattern.match(f.name))]
    n = max(found, default=-1) + 1
    while True:
        candidate = p.with_name(f"{p.stem}_{n}{p.suffix}")
        if not _taken(candidate):
            yield str(candidate)
        n += 1


class _Recording:
    """The recorder's files: the open one, when to start the next, and what to tell the bus."""

    def __init__(self, node: Node, output: str, flush_interval_s: float, split: str, max_bytes: int, thinning: FrameThinning, overwrite: bool = False):
        self.node, self.flush_interval_s, self.split, self.max_bytes = node, flush_interval_s, split, max_bytes
        self.thinning = thinning
        self._names = split_paths(output) if split != "none" or max_bytes else iter([output if overwrite else unused_path(output)])
        self.rec: Recorder | None = None
        self.flights = 0
        """Resets recorded in the open file."""
        self.files: list[dict] = []
        self._dropped_at_open: Counter[str] = Counter()
        self.clock = LogClock()
        """One timeline across split files."""

    def open(self, reason: str) -> None:
        path = next(self._names)
        extra = {"file_index": str(len(self.files)), "split": self.split, "max_size_bytes": str(self.max_bytes), "opened_because": reason}
        self.rec = Recorder(path, run_metadata(self.node.run_id, extra), flush_interval_s=self.flush_interval_s)
        self.rec.add_metadata("clock", self.clock.metadata())
        self.flights = 0
        self._dropped_at_open = Counter(self.node.dropped)
        self.node.log.info("recording %s/** to %s", self.node.prefix, path)
        self._status(RecorderStatus(header=Header(stamp_s=0.0, tick=0), path=path))

    def close(self, last: bool = False) -> None:
        rec, self.rec = self.rec, None
        if rec is None:
            return
        summary = {**rec.summary(), "rejected": dict(Counter(self.node.dropped) - self._dropped_at_open)}
        rec.add_metadata("recorder_summary", {"summary": json.dumps(summary)})
        rec.finish()
        self.files.append(summary)
        gaps = sum(len(v) for v in summary["gaps"].values())
        self.node.log.info("recorded %d messages on %d streams to %s; sequence gaps: %d", summary["messages"], len(summary["streams"]), rec.path, gaps)
        if last:
            for topic, n in summary["streams"].items():
                self.node.log.info("  %-40s %7d", topic, n)

    def _status(self, msg: RecorderStatus) -> None:
        """Publish a status and file it in the open file, the one it names: its echo from the bus
        could arrive after the next split and land in the next file (`write` skips the echo)."""
        if "rec/status" in self.node.outputs:
            _, data = self.node.publish_bytes("rec/status", msg)
            if self.rec is not None:
                self.rec.write(key(self.node.run_id, "rec/status"), data, log_time_ns=self.clock.log_time_ns(data))

    def write(self, ev) -> None:
        suffix = stream_suffix(ev.key)
        msg = None
        if suffix is not None:
            try:
                msg = decode(ev.msg, STREAMS[suffix])
            except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
                self.node.dropped[ev.key] += 1
                self.node.log.warning("dropped a bad message on %s: %s", ev.key, e)
                return
        if suffix == "rec/status" and msg.header.source == self.node.source:
            return  # our own status, filed when it was published
        if self.max_bytes and self.rec.passed(self.max_bytes):
            self.close()
            self.open("max_size")
        if suffix == "ctl/reset" and self.split == "flight" and self.flights:
            self.close()
            self.open("flight")
        payload = self.thinning(msg, ev.msg) if suffix in _THINNED else ev.msg
        if suffix == "ctl/reset":
            log_ns = self.clock.reset(msg.header.seq, msg.clock == Clock.LOCKSTEP)
        else:
            log_ns = self.clock.log_time_ns(payload)
        self.rec.write(ev.key, payload, log_time_ns=log_ns)
        if suffix == "ctl/reset":
            seq = msg.header.seq
            meta = {"config": msgspec.json.encode(msg.config).decode(), "clock": msg.clock, "seed": str(msg.config.seed), **latency_metadata(msg.config, msg.clock)}
            if (offset_ns := self.clock.log_to_wall_ns()) is not None:
                meta["log_to_wall_ns"] = str(offset_ns)
            self.rec.add_metadata(f"flight/{seq}", meta)
            h = Header(stamp_s=msg.header.stamp_s, tick=msg.header.tick, flight=seq)
            self._status(RecorderStatus(header=h, path=str(self.rec.path), flight=seq, flight_index=self.flights))
            self.flights += 1


def latency_metadata(config, clock: str) -> dict[str, str]:
    """How the flight's detection ages were charged: `latency_mode` (`realtime`: the wall clock;
    else the lockstep mode) and, for `calibrated`, the calibration's path and SHA-256."""
    from evplanner.tracking.latency import charged_mode, load_calibration

    if clock == Clock.REALTIME:
        return {"latency_mode": "realtime"}
    lat = config.perception.latency
    if lat.mode != "calibrated":
        return {"latency_mode": lat.mode}
    try:
        ref = load_calibration(lat.calibration).ref()
        if charged_mode(lat.mode, lat.calibration, config.tracker) != lat.mode:
            return {"latency_mode": "model"}  # the calibration has no rows of the flown tracker
    except ConfigError as e:  # the recorder records what it is sent; the flight itself refuses it
        return {"latency_mode": lat.mode, "latency_calibration": lat.calibration, "latency_calibration_error": str(e)}
    return {"latency_mode": lat.mode, "latency_calibration": ref["path"], "latency_calibration_sha256": ref["sha256"]}


def serve_recorder(
    node: Node, output: str, flush_interval_s: float = 0.5, split: str = "none", max_size_mb: float | None = None,
    frame_image_rate_hz: float | None = FRAME_IMAGE_RATE_HZ, overwrite: bool = False,
) -> dict:
    """Write every message of the run until stopped, then drain and finish the file(s).

    `split="flight"` starts a new file at each `ctl/reset` once the open file holds a flight (a
    file holds one flight and what came before it); `max_size_mb` (MB = 10^6 bytes) starts one
    before the message that finds the file past that size. Split files are named by
    `split_paths`, an unsplit one by `unused_path` (`output` itself with `overwrite`: the
    caller checked the overwrite rule, `--force`). Each is written as `<name>.part` and renamed
    when finished. Each file opened and each reset recorded is announced on `rec/status`
    (`RecorderStatus`, with the final name), so a flight client can say where its flight went.
    Camera frames are thinned by `FrameThinning(frame_image_rate_hz)`. Returns the summary of
    every file written."""
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r} (choose from {', '.join(SPLITS)})")
    if max_size_mb is not None and not max_size_mb > 0:
        raise ConfigError(f"--max-size must be positive, got {max_size_mb}")
    node.source = instance_source(node.service)  # up's recorder and `evplanner record` may record one run side by side
    recording = _Recording(node, output, flush_interval_s, split, int(max_size_mb * 1e6) if max_size_mb else 0, FrameThinning(frame_image_rate_hz), overwrite)
    try:
        recording.open("start")
        while not node.stopping:
            ev = node.recv(0.2)
            if ev is None:
                recording.rec.maybe_flush()
            else:
                recording.write(ev)
        for ev in node.drain():
            recording.write(ev)
    finally:
        recording.close(last=True)
    return {"files": recording.files}


LIVE_VIEW_RATE_HZ = 30.0
"""The live viewer's rate for states, images and event overlays (`--rate`)."""


def serve_viewer(node: Node, save: str | None = None, grpc_url: str | None = None, rate_hz: float | None = LIVE_VIEW_RATE_HZ) -> None:
    """Mirror the run into Rerun: to a .rrd file (`save`) and/or a live viewer (`grpc_url`),
    both with the layout (`viewer.blueprint`); file-only, rows are gathered into fewer chunks."""
    from evplanner.io.viewer import RerunMirror, new_recording, open_sinks

    rec = new_recording(node.run_id, live=bool(grpc_url))
    open_sinks(rec, save=save, grpc_url=grpc_url)
    mirror = RerunMirror(rec, rate_hz=rate_hz or None)
    try:
        for ev in node:
            mirror.on_message(ev.msg)
        for ev in node.drain():
            mirror.on_message(ev.msg)
    finally:
        rec.flush()
        rec.disconnect()
