"""MCAP recording: one channel per key, JSON Schemas registered, msgpack payloads, zstd chunks.

The writer is not thread-safe, so exactly one thread (the recorder's loop) owns a `Recorder`.
Chunks are flushed at least every `flush_interval_s`, so a killed recorder loses at most about that
much; `recover()` salvages such a file by reading it sequentially up to the last complete chunk.
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from importlib import metadata as importlib_metadata
from pathlib import Path

import msgspec
from mcap.stream_reader import StreamReader
from mcap.records import Channel as McapChannel, Message as McapMessage, Metadata as McapMetadata, Schema as McapSchema
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from evplanner.errors import EvplannerError
from evplanner.messages import NO_HEADER, decode, json_schema, peek
from evplanner.streams import STREAMS
from evplanner.safepath import atomic_output, check_not_input

PROFILE = "evplanner"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"


def stream_suffix(topic: str) -> str | None:
    """`evp/<run>/sim/state` -> `sim/state` (None for keys outside the known streams)."""
    parts = topic.split("/", 2)
    suffix = parts[2] if len(parts) == 3 else topic
    return suffix if suffix in STREAMS else None


_INSTANCES = itertools.count()


def instance_source(service: str) -> str:
    """A header `source` of its own, `<service>#<host>.<pid>.<n>` (n counts the calls in this
    process), for a publisher that may run twice in one run (up's recorder and `evplanner
    record`, two flight clients): each then counts its `seq` apart, and nobody takes the
    other's for gaps. `service_of` gives the service back."""
    return f"{service}#{platform.node() or 'host'}.{os.getpid()}.{next(_INSTANCES)}"


def service_of(source: str) -> str:
    """The service a header's `source` names (`instance_source`'s without its instance)."""
    return source.partition("#")[0]


def code_revision(abbrev: int = 7) -> str | None:
    """The code's git commit, `-dirty` when the tree has changes (None outside a checkout): what
    a recording or a sweep result says made it."""
    here = Path(__file__).resolve()
    try:
        if subprocess.run(["git", "ls-files", "--error-unmatch", here.name], cwd=here.parent, capture_output=True, timeout=10).returncode:
            return None  # not a file of the repository around it (installed into a venv that sits in another project's, say)
        out = subprocess.run(["git", "describe", "--always", "--dirty", f"--abbrev={abbrev}"], cwd=here.parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def run_metadata(run_id: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    versions = {}
    for pkg in ("evplanner", "numpy", "torch", "snntorch", "pybullet", "eclipse-zenoh", "mcap", "rerun-sdk", "msgspec"):
        try:
            versions[pkg] = importlib_metadata.version(pkg)
        except importlib_metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    rev = code_revision(abbrev=40)
    return {
        "run_id": run_id,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "git_revision": rev or "unknown",
        "versions": json.dumps(versions),
        **(extra or {}),
    }


LOG_TIME_CONVENTION = {
    "log_time": "lockstep: the message's sim time (header.stamp_s, each flight after the one before) plus the recording's start "
                "(epoch_ns); realtime: the recorder's wall clock since the flight's reset, from where the flight was placed "
                "(the recorder's wall clock at arrival is log_time plus the flight's log_to_wall_ns metadata)",
    "publish_time": "the wall clock at the publisher (header.wall_ns; the recorder's where a message has none)",
}
"""What a recording's MCAP times mean (its `clock` metadata record, and docs/architecture.md)."""


class LogClock:
    """MCAP log times on the run's own timeline: in lockstep the sim time, so a 2.8 s flight logs
    2.8 s however long it took to compute and `replay --rate 1` plays it in 2.8 s; in realtime
    the wall clock. A flight's sim time starts at 0, so each flight is placed where the previous
    one's log ended (`bases`); messages before the first reset sit at the start."""

    def __init__(self, epoch_ns: int | None = None):
        self.epoch_ns = time.time_ns() if epoch_ns is None else epoch_ns
        self.lockstep = True
        self.bases: dict[int, float] = {}
        self.end_s = 0.0
        self._flight = -1
        self._wall0_ns = self.epoch_ns

    def reset(self, flight: int, lockstep: bool) -> int:
        """A flight starts: its clock and its place on the timeline; the reset's own log time.
        A reset seq seen again (a client that starts counting anew, a reset published again
        until acknowledged) places the flight again, where the log is now."""
        self.lockstep, self._flight = lockstep, flight
        if self.bases.get(flight) != self.end_s:
            self.bases[flight] = self.end_s
        self._wall0_ns = time.time_ns()
        return self.epoch_ns + int(round(self.bases[flight] * 1e9))

    def log_to_wall_ns(self) -> int | None:
        """In a realtime flight, what to add to a log time for the recorder's wall clock at
        arrival (a log time counts from where the flight was placed, not from the epoch);
        None in lockstep (log times are sim time). Recorded as the flight's `log_to_wall_ns`."""
        if self.lockstep or self._flight not in self.bases:
            return None
        return self._wall0_ns - (self.epoch_ns + int(round(self.bases[self._flight] * 1e9)))

    def log_time_ns(self, payload: bytes) -> int:
        if self.lockstep:
            h = peek(payload)
            at_s = self.bases[h.flight] + max(h.stamp_s, 0.0) if h is not None and h.flight in self.bases else self.end_s
        else:  # the wall clock since the flight's reset, from where the reset was placed
            base = self.bases[self._flight] if self._flight in self.bases else 0.0
            at_s = base + (time.time_ns() - self._wall0_ns) * 1e-9
        self.end_s = max(self.end_s, at_s)
        return self.epoch_ns + int(round(at_s * 1e9))

    def metadata(self) -> dict[str, str]:
        return {**LOG_TIME_CONVENTION, "epoch_ns": str(self.epoch_ns)}


class Recorder:
    """One MCAP file. It is written to `<path>.part` and renamed to `path` by `finish()`, so a file
    under its final name is always complete; a killed writer leaves the `.part`, which `recover()`
    salvages. `size_bytes()` lets the recorder split a recording by size."""

    PART_SUFFIX = ".part"

    def __init__(self, path: str | Path, metadata: dict[str, str], flush_interval_s: float = 0.5, chunk_size: int = 1 << 20):
        self.path = Path(path)
        self.part_path = self.path.with_name(self.path.name + self.PART_SUFFIX)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.part_path, "wb")  # noqa: SIM115 (owned until finish)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="evplanner")
        self._writer.add_metadata("run", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.bytes = 0
        self.gaps: dict[str, list[tuple[int, int]]] = {}
        self._last_seq: dict[tuple[str, str], int] = {}
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._open_chunk = 0
        """Payload bytes in the chunk being built (not yet on disk)."""
        self._chunked_in = self._chunked_out = 0
        """Payload bytes that went into written chunks and the bytes those chunks took on disk."""
        self.finished = False

    def _channel(self, topic: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            suffix = stream_suffix(topic)
            if suffix is None:
                schema_id = self._schema_id("bytes", {"type": "string", "contentEncoding": "base64"})
            else:
                t = STREAMS[suffix]
                schema_id = self._schema_id(t.__name__, json_schema(t))
            ch = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
            self._channels[topic] = ch
        return ch

    def _schema_id(self, name: str, schema: dict) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=SCHEMA_ENCODING, data=json.dumps(schema).encode())
            self._schemas[name] = sid
        return sid

    def write(self, topic: str, payload: bytes, log_time_ns: int | None = None, publish_time_ns: int | None = None) -> None:
        """`log_time_ns` defaults to now, `publish_time_ns` to the header's `wall_ns` (else `log_time_ns`)."""
        now = time.time_ns() if log_time_ns is None else log_time_ns
        h = peek(payload) or NO_HEADER
        seq, source = h.seq, h.source
        if publish_time_ns is None:
            publish_time_ns = h.wall_ns or now
        if seq >= 0:
            last = self._last_seq.get((topic, source))
            if last is not None and seq not in (last, last + 1):  # the same message again (a replay's reset, sent until acknowledged) is no gap
                self.gaps.setdefault(f"{topic} from {source or '?'}", []).append((last, seq))
            self._last_seq[(topic, source)] = seq
        channel = self._channel(topic)
        before = self._file.tell()
        self._writer.add_message(channel_id=channel, log_time=now, data=payload, publish_time=publish_time_ns, sequence=max(seq, 0) & 0xFFFFFFFF)
        self._open_chunk += len(payload)
        self._chunk_written(before)  # the writer closes a chunk by itself once it is full
        self.counts[topic] += 1
        self.bytes += len(payload)
        self.maybe_flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        before = self._file.tell()
        self._writer.flush()
        self._file.flush()
        self._chunk_written(before)
        self._last_flush = time.monotonic()

    def _chunk_written(self, before: int) -> None:
        if self._file.tell() != before:
            self._chunked_in += self._open_chunk
            self._chunked_out += self._file.tell() - before
            self._open_chunk = 0

    def size_bytes(self) -> int:
        """The file's size if it were flushed now: bytes on disk plus the open chunk at the
        compression ratio of the chunks written so far (1 before the first)."""
        ratio = self._chunked_out / self._chunked_in if self._chunked_in else 1.0
        return self._file.tell() + int(self._open_chunk * ratio)

    def passed(self, max_bytes: int) -> bool:
        """Whether the file is past `max_bytes` on disk; flushes the open chunk to find out when
        the estimate says so (which also corrects the estimate's compression ratio)."""
        if self.size_bytes() < max_bytes:
            return False
        self.flush()
        return self._file.tell() >= max_bytes

    def finish(self) -> dict:
        """Write the summary, close the file and give it its final name."""
        if not self.finished:
            self._writer.finish()
            self._file.close()
            self.part_path.replace(self.path)
            self.finished = True
        return self.summary()

    def summary(self) -> dict:
        return {
            "path": str(self.path),
            "messages": sum(self.counts.values()),
            "bytes": self.bytes,
            "streams": dict(sorted(self.counts.items())),
            "gaps": {k: v for k, v in self.gaps.items()},
        }


def sequence_gaps(messages) -> dict[str, list[tuple[int, int]]]:
    """Where a publisher's seq on a key jumps (`"<topic> from <source>"` -> [(last, next)]): the
    recorder's own count, worked out again for a file's messages."""
    last: dict[tuple[str, str], int] = {}
    gaps: dict[str, list[tuple[int, int]]] = {}
    for m in messages:
        h = peek(m.payload) or NO_HEADER
        seq, source = h.seq, h.source
        if seq < 0:
            continue
        prev = last.get((m.topic, source))
        if prev is not None and seq == prev:
            continue  # the same message again (a reset published again until acknowledged)
        if prev is not None and seq != prev + 1:
            gaps.setdefault(f"{m.topic} from {source or '?'}", []).append((prev, seq))
        last[(m.topic, source)] = seq
    return gaps


class RecordedMessage(msgspec.Struct, frozen=True):
    topic: str
    log_time_ns: int
    payload: bytes
    schema_name: str

    def decoded(self):
        suffix = stream_suffix(self.topic)
        if suffix is None:
            raise EvplannerError(f"{self.topic}: not a known stream")
        return decode(self.payload, STREAMS[suffix])


def check_mcap(path: str | Path) -> None:
    """Refuse a file that does not start with the MCAP magic: otherwise it reads as a truncated
    recording, "recovers" to an empty one and converts to nothing."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP0_MAGIC))
    except OSError as e:
        raise EvplannerError(f"{path}: cannot read ({e.strerror})") from None
    if head != MCAP0_MAGIC:
        raise EvplannerError(f"{path}: not an MCAP file")


class Truncation(msgspec.Struct):
    """Where a file read with `tolerate_truncation` ended early: after `messages` complete
    messages, `bytes_read` of its `size_bytes` bytes (the reader's position when it failed)."""

    messages: int = 0
    bytes_read: int = 0
    size_bytes: int = 0
    error: str = ""


def _records(path: str | Path, tolerate_truncation: bool, truncated: list[Truncation] | None = None) -> Iterator:
    check_mcap(path)
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=False)
        n = 0
        try:
            for rec in reader.records:
                n += isinstance(rec, McapMessage)
                yield rec
        except Exception as e:  # a truncated tail: what came before is intact
            if not tolerate_truncation:
                raise EvplannerError(f"{path}: not a complete MCAP file ({type(e).__name__}: {e})") from e
            if truncated is not None:
                truncated.append(Truncation(n, f.tell(), Path(path).stat().st_size, f"{type(e).__name__}: {e}" if str(e) else type(e).__name__))


def read_messages(path: str | Path, tolerate_truncation: bool = False, truncated: list[Truncation] | None = None) -> Iterator[RecordedMessage]:
    """Every message of a recording in file order. With `tolerate_truncation`, a file that ends
    early gives what it holds, and a `Truncation` is appended to `truncated` (when given)."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    for rec in _records(path, tolerate_truncation, truncated):
        if isinstance(rec, McapSchema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, McapChannel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
        elif isinstance(rec, McapMessage):
            topic, sname = channels[rec.channel_id]
            yield RecordedMessage(topic, rec.log_time, bytes(rec.data), sname)


def info(path: str | Path) -> dict:
    """`ros2 bag info` for an MCAP recording: streams with schema, count and payload bytes, the
    file's size, its log-time span (`duration_s`: sim time in lockstep, see `LogClock`), its
    wall-clock span (publish times) and its sim-time span (summed over flights, from `sim/state`
    stamps), metadata. `bytes` is the file on disk (compressed); a stream's `bytes` is
    its payloads before compression."""
    schemas: dict[int, McapSchema] = {}
    channels: dict[int, McapChannel] = {}
    counts: Counter[int] = Counter()
    sizes: Counter[int] = Counter()
    sim_span: dict[int, tuple[float, float]] = {}
    meta: dict[str, dict[str, str]] = {}
    t0 = t1 = w0 = w1 = None
    complete = True
    for rec in _records(path, tolerate_truncation=True):
        if isinstance(rec, McapSchema):
            schemas[rec.id] = rec
        elif isinstance(rec, McapChannel):
            channels[rec.id] = rec
        elif isinstance(rec, McapMessage):
            counts[rec.channel_id] += 1
            sizes[rec.channel_id] += len(rec.data)
            if channels[rec.channel_id].topic.endswith("/sim/state") and (h := peek(rec.data)) is not None:
                lo, hi = sim_span.get(h.flight, (h.stamp_s, h.stamp_s))
                sim_span[h.flight] = (min(lo, h.stamp_s), max(hi, h.stamp_s))
            t0 = rec.log_time if t0 is None else min(t0, rec.log_time)
            t1 = rec.log_time if t1 is None else max(t1, rec.log_time)
            w0 = rec.publish_time if w0 is None else min(w0, rec.publish_time)
            w1 = rec.publish_time if w1 is None else max(w1, rec.publish_time)
        elif isinstance(rec, McapMetadata):
            meta[rec.name] = dict(rec.metadata)
    try:
        for _ in _records(path, tolerate_truncation=False):
            pass
    except EvplannerError:
        complete = False
    streams = {
        ch.topic: {
            "schema": schemas[ch.schema_id].name if ch.schema_id in schemas else "",
            "schema_encoding": schemas[ch.schema_id].encoding if ch.schema_id in schemas else "",
            "message_encoding": ch.message_encoding,
            "messages": counts[cid],
            "bytes": sizes[cid],
        }
        for cid, ch in sorted(channels.items(), key=lambda kv: kv[1].topic)
    }
    return {
        "path": str(path),
        "complete": complete,
        "messages": sum(counts.values()),
        "bytes": Path(path).stat().st_size,
        "payload_bytes": sum(sizes.values()),
        "duration_s": 0.0 if t0 is None else (t1 - t0) / 1e9,
        "wall_duration_s": 0.0 if w0 is None else (w1 - w0) / 1e9,
        "sim_duration_s": sum(hi - lo for lo, hi in sim_span.values()),
        "streams": streams,
        "metadata": meta,
    }


def info_lines(report: dict) -> list[str]:
    """`info`'s report as `evplanner info` prints it: file, duration, size, one line per stream, the metadata records' names."""
    lines = [f"file:      {report['path']}{'' if report['complete'] else '  (INCOMPLETE: run evplanner recover)'}",
             f"duration:  {report['sim_duration_s']:.2f} s sim, {report['wall_duration_s']:.2f} s wall   messages: {report['messages']}   "
             f"size: {report['bytes'] / 1e6:.2f} MB ({report['payload_bytes'] / 1e6:.2f} MB before compression)"]
    lines += [f"  {topic:<45} {st['messages']:>7} {st['bytes'] / 1e6:>9.2f} MB  {st['schema']} ({st['schema_encoding']}, {st['message_encoding']})"
              for topic, st in report["streams"].items()]
    return lines + [f"  metadata: {name}" for name in report["metadata"]]


def decoded_metadata(report: dict) -> dict:
    """`info`'s report with the metadata values that hold JSON (the recorder's summary) as objects,
    not as JSON inside a string."""

    def value(v):
        if isinstance(v, str) and v[:1] in "{[":
            try:
                return json.loads(v)
            except ValueError:
                return v
        return v

    return {**report, "metadata": {name: {k: value(v) for k, v in rec.items()} for name, rec in report["metadata"].items()}}


def recover(broken: str | Path, fixed: str | Path) -> dict:
    """Rewrite every record readable before the truncation point into a complete file."""
    check_mcap(broken)
    check_not_input(fixed, broken)
    n = 0
    with atomic_output(fixed) as tmp, open(tmp, "wb") as out_file:
        w = Writer(out_file, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="evplanner recover")
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        for rec in _records(broken, tolerate_truncation=True):
            if isinstance(rec, McapSchema):
                schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, McapChannel):
                channel_map[rec.id] = w.register_channel(rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0), dict(rec.metadata))
            elif isinstance(rec, McapMessage) and rec.channel_id in channel_map:
                w.add_message(channel_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                n += 1
            elif isinstance(rec, McapMetadata):
                w.add_metadata(rec.name, dict(rec.metadata))
        w.finish()
    return {"path": str(fixed), "messages": n}
