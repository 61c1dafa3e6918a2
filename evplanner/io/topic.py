"""`topic list | echo | hz | pub`: look at a running pipeline's streams from outside, like `ros2 topic`.

Each function opens its own Zenoh client session of the pipeline's router (the project's config:
loopback, no scouting), does its work within a bounded time and closes the session again. On a
secured bus (`EVP_TLS_DIR`, docs/security.md) that session is the `observer` identity of one run
(the run its certificate and user are for; `pub`'s is `client`), and the router's access control
lets it subscribe and ask who is alive under `evp/<run>/` only: every query here stays there, and
`pub` puts only on what `client` owns (the router would drop anything else without a word).

How `topic_list` knows the streams. Zenoh does not propagate publisher declarations (a router's
admin space lists subscribers, queryables and tokens, not publishers), so what is *published* can
only be seen by listening. It therefore merges two sources:
- what arrives on `evp/**` during a short window (key, message count, rate), and
- the stream table of record (`evplanner.streams.STREAMS`, whose index is `schemas/streams.json`),
  for every run whose services are alive (liveliness tokens `evp/<run>/alive/<service>`), with the
  services the dataflow table (`evplanner.dataflow.graph.TABLE`) says publish each stream.
A row's `status` is `active` (messages arrived in the window), `silent` (declared, nothing in the
window: between flights every stream is silent) or `undeclared` (arrived, but not in the table:
a replay under a custom key, a foreign publisher; its type is guessed from the message's tag).

Rules kept here: subscriber callbacks only stamp the arrival time, copy the bytes
(`ZBytes.to_bytes()`) and hand them to a bounded queue without blocking (a full queue drops and
counts); decoding happens in the caller's loop, where a malformed message is reported with its
key and skipped. Every wait has a deadline, and a router that goes away mid-way is an
`InfrastructureError`, never a hang.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple, Union

import msgspec

from evplanner.bus.config import CLIENT_IDENTITY, OBSERVER_IDENTITY, TLS_DIR_ENV, Security, connect_endpoints, open_client
from evplanner.bus.keys import PREFIX, check_run_id
from evplanner.bus.node import alive_runs
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.messages import MESSAGE_TYPES, Array, encode
from evplanner.streams import STREAMS

log = logging.getLogger("evplanner.io.topic")

DEFAULT_RUN = "demo"
"""The run id `evplanner up` uses when EVP_RUN is not set (compose.yaml's `${EVP_RUN:-demo}`)."""
CONNECT_TIMEOUT_S = 3.0
"""A command-line tool gives up on an unreachable router after this long (services wait longer)."""
LIST_WINDOW_S = 2.0
"""How long `topic list` listens by default: several periods of the slowest periodic stream."""
LIVELINESS_TIMEOUT_S = 1.0
QUEUE_CAPACITY = 10_000
"""Samples held between the callback and the loop; beyond it a sample is dropped and counted,
never waited for (a blocked callback would stall the router's link and so the publishers)."""
RATE_MIN_MESSAGES = 5
"""`format_list` shows a rate from this many messages in the window on (below it, the count)."""
ROUTER_CHECK_S = 0.5
"""How often a long wait checks that the router is still there."""

_ANY_MESSAGE = msgspec.msgpack.Decoder(Union[tuple(t for t in MESSAGE_TYPES if t.__struct_config__.tag)])  # noqa: UP007
"""Decodes any tagged message: the type of a key the table does not declare."""
_DECODERS = {t: msgspec.msgpack.Decoder(t) for t in set(STREAMS.values())}
_BAD = (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError)


# -- sessions and keys ----------------------------------------------------------------------------


class _Session:
    """A client session that is always closed (a never-closed session hangs interpreter exit).

    On a secured bus the session is one identity of one run (`observer` for the tools that only
    look, `client` for `topic pub`), and the router's access
    control lets it see that run's keys only: `run` is then that run (the one `run_id` names,
    or the one its certificate and user are for), and every query stays under `evp/<run>/`
    (a cross-run query such as `evp/*/alive/*` is denied, so it would find nothing)."""

    def __init__(self, connect: str | None, run_id: str | None = None, identity: str = OBSERVER_IDENTITY):
        """`identity`: `observer` for the tools that only look, `client` for `pub` (on a secured
        bus; `Security.identity`: `client` where the folder has no `observer`)."""
        self.endpoints = connect_endpoints(connect)
        security = Security.from_env()
        self.identity = security.identity(identity, run_id)
        self.run = _secured_run(security, self.identity, check_run_id(run_id) if run_id else None)
        self.session = open_client(self.endpoints, connect_timeout_s=CONNECT_TIMEOUT_S, identity=self.identity, run_id=self.run or run_id,
                                   security=security)
        self._checked = time.monotonic()

    def __enter__(self) -> "_Session":
        return self

    def __exit__(self, *exc) -> None:
        self.session.close()

    def check_router(self, force: bool = False) -> None:
        """Raise if the router went away (checked at most every `ROUTER_CHECK_S`)."""
        now = time.monotonic()
        if not force and now - self._checked < ROUTER_CHECK_S:
            return
        self._checked = now
        if not self.session.info.routers_zid():
            raise InfrastructureError(f"the Zenoh router at {', '.join(self.endpoints)} went away")

    def alive_runs(self) -> dict[str, set[str]]:
        """Run id -> its services whose liveliness token is up now: of every run, or on a secured
        bus of the session's `run` (the only one it may ask about)."""
        return alive_runs(self.session, self.run or "*", LIVELINESS_TIMEOUT_S)

    def discover_run(self) -> str:
        """The one run alive on this router; several or none is an error that says what to pass."""
        runs = self.alive_runs()
        if len(runs) == 1:
            return next(iter(runs))
        where = ", ".join(self.endpoints)
        if not runs:
            which = f"no service of run {self.run!r} is" if self.run else "no run is"
            raise InfrastructureError(f"{which} alive on the router at {where} (start one with `evplanner up`, or pass --run)")
        raise ConfigError(f"several runs are alive on the router at {where}: {', '.join(sorted(runs))} (pass --run)")


def _secured_run(security: Security, identity: str, run: str | None) -> str | None:
    """The run a secured bus admits a session of `identity` to (the run of its certificate and
    user), checked against `run` if given; None when the bus is not secured (any run)."""
    mine = security.runs_of(identity)
    if mine is None:
        return None
    where = f"{TLS_DIR_ENV}={security.tls_dir}" if security.tls else f"{security.auth_file}"
    if run is not None and run not in mine:
        raise ConfigError(f"run {run!r}: the {identity} credentials ({where}) are for run(s) {', '.join(sorted(mine)) or 'none'}, "
                          f"and a secured router admits no other (`evplanner certs --run {run}` makes credentials for it)")
    if run is None and len(mine) != 1:
        raise ConfigError(f"the {identity} credentials ({where}) are for run(s) {', '.join(sorted(mine)) or 'none'}: pass --run")
    return run or next(iter(mine))


class _Inbox:
    """The subscriber's callback: arrival time and bytes into a bounded queue, nothing else."""

    def __init__(self, keep_payload: bool | Callable[[str], bool] = True, capacity: int = QUEUE_CAPACITY):
        """`keep_payload`: copy the bytes (of every sample, or of those whose key it accepts)."""
        self.q: queue.Queue = queue.Queue(capacity)
        self.keep = keep_payload if callable(keep_payload) else (lambda k, keep=keep_payload: keep)
        self.dropped = 0

    def __call__(self, sample) -> None:
        try:
            k = str(sample.key_expr)
            self.q.put_nowait((time.monotonic(), k, sample.payload.to_bytes() if self.keep(k) else None))
        except queue.Full:
            self.dropped += 1
        except Exception as e:  # never raise into Zenoh's thread
            self.dropped += 1
            log.debug("sample not taken: %s: %s", type(e).__name__, e)

    def get(self, timeout_s: float):
        try:
            return self.q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None


def _key_expr(text: str) -> str:
    import zenoh

    try:
        return str(zenoh.KeyExpr(text))
    except zenoh.ZError as e:
        raise ConfigError(f"bad key {text!r}: {str(e).split(' at /')[0]}") from None


def resolve_key(s: _Session, key: str, run_id: str | None) -> str:
    """`evp/...` as it is; a stream suffix (`sim/state`) under `evp/<run>/`, the run discovered
    when not given. On a secured bus a key outside the session's run is refused (the router
    would deny it, and a subscriber would wait for nothing)."""
    key = key.strip().strip("/")
    if not key:
        raise ConfigError("empty key (e.g. sim/state or evp/<run>/sim/state)")
    if key == PREFIX or key.startswith(PREFIX + "/"):
        full = _key_expr(key)
        if s.run is not None and stream_of(full)[0] != s.run:
            raise ConfigError(f"{full}: a secured router admits {s.identity}.{s.run} to {PREFIX}/{s.run}/** only")
        return full
    run = check_run_id(run_id) if run_id else s.discover_run()
    return _key_expr(f"{PREFIX}/{run}/{key}")


def stream_of(full_key: str) -> tuple[str | None, str]:
    """(run, stream suffix) of `evp/<run>/<suffix>` (run None for a key outside that layout)."""
    parts = full_key.split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX:
        return parts[1], parts[2]
    return None, full_key


def decode_any(full_key: str, payload: bytes):
    """The message on `full_key`: its declared type, or any tagged type for an undeclared key.
    Raises msgspec/ValueError errors on a malformed payload."""
    _, suffix = stream_of(full_key)
    t = STREAMS.get(suffix)
    return _DECODERS[t].decode(payload) if t is not None else _ANY_MESSAGE.decode(payload)


# -- list ----------------------------------------------------------------------------------------


def _publishers() -> dict[str, list[str]]:
    """Stream suffix -> the services the dataflow table says publish it (flight clients such as
    `fly` and `replay` publish too, and are not in the table)."""
    from evplanner.dataflow.graph import TABLE

    out: dict[str, list[str]] = {}
    for svc in TABLE:
        for stream in svc.streams["outputs"]:
            out.setdefault(stream, []).append(svc.name)
    return out


def _rate(stamps: Sequence[float]) -> float | None:
    if len(stamps) < 2 or stamps[-1] <= stamps[0]:
        return None
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


def topic_list(connect: str | None, run_id: str | None = None, timeout_s: float = LIST_WINDOW_S,
               stop: threading.Event | None = None, services: dict[str, set[str]] | None = None) -> list[dict]:
    """Every stream of the run (`run_id`; None: of every run alive on the router), sorted by key.

    Listens on `evp/<run>/**` for `timeout_s` (or until `stop` is set) and merges what arrived
    with the declared stream table (see the module doc). Each row: `key`, `run`, `stream`, `type`
    (schema of record, or guessed from the tag for an undeclared key), `declared`, `status`
    (active / silent / undeclared), `messages` and `rate_hz` (None below two messages) in the
    window, `publishers` (declared) and `alive_publishers` (those with a live token). `services`,
    if given, gets each run's services alive (every token: those that publish no stream too)."""
    if not timeout_s > 0:
        raise ConfigError(f"list window must be > 0 s, got {timeout_s}")
    with _Session(connect, run_id) as s:
        run, secured = (check_run_id(run_id) if run_id else s.run), s.run is not None  # on a secured bus, its one run
        pattern = f"{PREFIX}/{run}/**" if run else f"{PREFIX}/**"
        inbox = _Inbox(keep_payload=lambda k: stream_of(k)[1] not in STREAMS)  # to tell an undeclared stream's type
        sub = s.session.declare_subscriber(pattern, inbox)
        try:
            alive = s.alive_runs()
            stamps: dict[str, list[float]] = {}
            first_payload: dict[str, bytes] = {}
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
                s.check_router()
                _take(stamps, first_payload, inbox.get(min(0.1, deadline - time.monotonic())))
            while (item := inbox.get(0.0)) is not None:  # what was already queued when the window closed
                _take(stamps, first_payload, item)
            for r, names in s.alive_runs().items():  # a run that came up during the window
                alive.setdefault(r, set()).update(names)
        finally:
            sub.undeclare()
    if inbox.dropped:
        log.warning("topic list: %d samples dropped (the listener fell behind); rates are low", inbox.dropped)
    runs = {run} if run else set(alive)
    if services is not None:
        services.update({r: set(v) for r, v in alive.items() if r in runs})
    if run and run not in alive and not stamps:
        others = "" if secured else f" (alive runs: {', '.join(sorted(alive)) or 'none'})"  # a secured session sees its own run only
        raise InfrastructureError(f"run {run!r}: no service alive and nothing published on {pattern}{others}")
    if not run and not alive and not stamps:
        raise InfrastructureError(f"no run is alive and nothing is published on the router at {', '.join(connect_endpoints(connect))}")
    pubs = _publishers()
    keys = {f"{PREFIX}/{r}/{suffix}" for r in runs for suffix in STREAMS} | set(stamps)
    rows = []
    for k in sorted(keys):
        r, suffix = stream_of(k)
        declared = suffix in STREAMS
        seen = stamps.get(k, [])
        if declared:
            type_name = STREAMS[suffix].__name__
        else:
            type_name = _type_name(k, first_payload.get(k))
        publishers = pubs.get(suffix, []) if declared else []
        rows.append({
            "key": k, "run": r, "stream": suffix, "type": type_name, "declared": declared,
            "status": ("active" if seen else "silent") if declared else "undeclared",
            "messages": len(seen), "rate_hz": _rate(seen),
            "publishers": publishers, "alive_publishers": [p for p in publishers if p in alive.get(r, set())],
        })
    return rows


def _take(stamps: dict[str, list[float]], first_payload: dict[str, bytes], item) -> None:
    if item is not None:
        t, k, payload = item
        stamps.setdefault(k, []).append(t)
        if payload is not None:
            first_payload.setdefault(k, payload)


def _type_name(k: str, payload: bytes | None) -> str:
    if payload is None:
        return "?"
    try:
        return type(decode_any(k, payload)).__name__
    except _BAD:
        return "?"


def format_list(rows: list[dict]) -> str:
    """A table like `ros2 topic list -v`: key, type, status, rate in the window (a count below
    `RATE_MIN_MESSAGES`: the rate of a one-off burst means nothing), the live declared publishers."""
    if not rows:
        return "no streams"
    w = max(len("KEY"), *(len(r["key"]) for r in rows))
    t = max(len("TYPE"), *(len(r["type"]) for r in rows))
    lines = [f"{'KEY':<{w}}  {'TYPE':<{t}}  {'STATUS':<10}  {'RATE':>11}  PUBLISHERS (alive)"]
    for r in rows:
        if r["messages"] >= RATE_MIN_MESSAGES and r["rate_hz"] is not None:
            rate = f"{r['rate_hz']:.1f} Hz"
        else:
            rate = f"{r['messages']} msg" if r["messages"] else "-"
        lines.append(f"{r['key']:<{w}}  {r['type']:<{t}}  {r['status']:<10}  {rate:>11}  {','.join(r['alive_publishers']) or '-'}")
    return "\n".join(lines)


def format_services(services: dict[str, set[str]]) -> str:
    """One line per run: its services alive, like `ros2 node list`."""
    return "\n".join(f"run {r}: {len(v)} service{'s' if len(v) != 1 else ''} alive: {', '.join(sorted(v))}"
                     for r, v in sorted(services.items())) or "no service alive"


# -- echo ----------------------------------------------------------------------------------------


def summarise(obj, full_arrays: bool = False):
    """Plain data of a message for JSON: every `Array` as its dtype, shape and size (a 600 KB
    image as one line), or with `full_arrays` its values too."""
    if isinstance(obj, Array):
        out = {"dtype": obj.dtype, "shape": list(obj.shape), "bytes": len(obj.data)}
        if full_arrays:
            out["data"] = obj.numpy().tolist()
        return out
    if isinstance(obj, msgspec.Struct):
        return {f: summarise(getattr(obj, f), full_arrays) for f in obj.__struct_fields__}
    if isinstance(obj, (list, tuple)):
        return [summarise(v, full_arrays) for v in obj]
    if isinstance(obj, dict):
        return {k: summarise(v, full_arrays) for k, v in obj.items()}
    if isinstance(obj, (bytes, bytearray, memoryview)):
        return {"bytes": len(obj)}
    return obj


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_JSON = msgspec.json.Encoder(enc_hook=_json_default)


def format_message(key: str, msg, as_json: bool, full_arrays: bool = False) -> str:
    """`as_json`: one line `{"key", "type", "msg"}` (JSON lines, for scripts); else the message
    indented under a `# key (Type)` line and ended by `---`, like `ros2 topic echo`."""
    body = summarise(msg, full_arrays)
    if as_json:
        return _JSON.encode({"key": key, "type": type(msg).__name__, "msg": body}).decode()
    return f"# {key} ({type(msg).__name__})\n{_pretty(msgspec.json.decode(_JSON.encode(body)))}\n---"


def _pretty(obj, indent: int = 0) -> str:
    """Indented JSON with each list of numbers on one line (a position is one line, not five)."""
    pad = "  " * (indent + 1)
    if isinstance(obj, dict) and obj:
        items = [f"{pad}{_JSON.encode(k).decode()}: {_pretty(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + "  " * indent + "}"
    if isinstance(obj, list) and obj and any(isinstance(v, (dict, list)) for v in obj):
        return "[\n" + ",\n".join(pad + _pretty(v, indent + 1) for v in obj) + "\n" + "  " * indent + "]"
    if isinstance(obj, list):
        return "[" + ", ".join(_JSON.encode(v).decode() for v in obj) + "]"
    return _JSON.encode(obj).decode()


class Echoed(NamedTuple):
    key: str
    msg: object
    """The decoded message (its Struct)."""
    text: str
    """The message formatted (`format_message`)."""


def _report_bad(key: str, error: str) -> None:
    log.warning("skipped a malformed message on %s: %s", key, error)


def topic_echo(connect: str | None, key: str, count: int | None = None, as_json: bool = False, timeout_s: float | None = 10.0,
               run_id: str | None = None, full_arrays: bool = False,
               on_bad: Callable[[str, str], None] = _report_bad) -> Iterator[Echoed]:
    """Yield the messages on `key` (a stream `sim/state` under `run_id`, discovered if None, or
    a full key expression `evp/<run>/...`, wildcards allowed) as they arrive, decoded with the
    stream's type of record: exactly `count` of them (None: until the caller stops).

    `timeout_s`: give up with an InfrastructureError when no message arrived for this long (None:
    wait, but still fail when the router goes away). A malformed message goes to `on_bad(key,
    error)` (default: a warning naming the key) and is skipped: it does not count."""
    if count is not None and count < 1:
        raise ConfigError(f"--count must be >= 1, got {count}")
    if timeout_s is not None and not timeout_s > 0:
        raise ConfigError(f"timeout must be > 0 s, got {timeout_s}")
    with _Session(connect, run_id) as s:
        full = resolve_key(s, key, run_id)
        inbox = _Inbox()
        sub = s.session.declare_subscriber(full, inbox)
        try:
            got, last = 0, time.monotonic()
            while count is None or got < count:
                s.check_router()
                item = inbox.get(0.2)
                if item is None:
                    if timeout_s is not None and time.monotonic() - last > timeout_s:
                        so_far = f"{got} of {count}" if count is not None else f"{got}"
                        raise InfrastructureError(f"no message on {full} for {timeout_s:g} s ({so_far} received)")
                    continue
                last = time.monotonic()
                _, k, payload = item
                try:
                    msg = decode_any(k, payload)
                except _BAD as e:
                    on_bad(k, str(e))
                    continue
                got += 1
                yield Echoed(k, msg, format_message(k, msg, as_json, full_arrays))
        finally:
            sub.undeclare()
    if inbox.dropped:
        log.warning("topic echo: %d samples on %s dropped (the reader fell behind)", inbox.dropped, full)


# -- hz ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HzStats:
    """Receive-rate statistics of one window, as `ros2 topic hz` prints them."""

    key: str
    messages: int
    window_s: float
    """From the first to the last arrival."""
    rate_hz: float | None
    """(messages - 1) / window: 1 / the mean interval (None below two messages)."""
    min_s: float | None
    max_s: float | None
    std_s: float | None
    """Of the intervals between arrivals."""

    def as_dict(self) -> dict:
        return asdict(self)


def hz_stats(stamps_s: Sequence[float], key: str = "") -> HzStats:
    """The statistics of arrival times (seconds, any origin, in order)."""
    n = len(stamps_s)
    if n < 2:
        return HzStats(key, n, 0.0, None, None, None, None)
    gaps = [b - a for a, b in zip(stamps_s, stamps_s[1:])]
    if min(gaps) < 0:
        raise ConfigError("arrival times must be in order")
    span = stamps_s[-1] - stamps_s[0]
    mean = span / len(gaps)
    std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
    return HzStats(key, n, span, (len(gaps) / span) if span > 0 else math.inf, min(gaps), max(gaps), std)


def format_hz(st: HzStats) -> str:
    if st.rate_hz is None:
        return f"{st.key}: {st.messages} message(s), no rate"
    return (f"{st.key}: average rate {st.rate_hz:.3f} Hz\n"
            f"  min: {st.min_s:.6f}s max: {st.max_s:.6f}s std dev: {st.std_s:.6f}s window: {st.messages} messages in {st.window_s:.3f} s")


def topic_hz(connect: str | None, key: str, window_s: float = 5.0, run_id: str | None = None, timeout_s: float = 10.0,
             skip_s: float = 0.0) -> HzStats:
    """The receive rate of `key` (as `topic_echo` names it) over `window_s` seconds, stamped on
    arrival in the callback (the payload is neither copied nor decoded).

    The window opens `skip_s` after the first message: a stream's start can be a burst (a
    realtime publisher whose first tick went out late catches up at full speed), which a reading
    of the steady rate leaves out. Waits at most `timeout_s` for the first message (an
    InfrastructureError if none); a stream that stops mid-window gives the statistics of what came."""
    if not window_s > 0:
        raise ConfigError(f"--window must be > 0 s, got {window_s}")
    if not timeout_s > 0:
        raise ConfigError(f"timeout must be > 0 s, got {timeout_s}")
    if not skip_s >= 0:
        raise ConfigError(f"--skip must be >= 0 s, got {skip_s}")
    with _Session(connect, run_id) as s:
        full = resolve_key(s, key, run_id)
        inbox = _Inbox(keep_payload=False)
        sub = s.session.declare_subscriber(full, inbox)
        try:
            stamps: list[float] = []
            first = None
            opens, deadline = math.inf, time.monotonic() + timeout_s
            while True:
                s.check_router()
                now = time.monotonic()
                if now >= deadline:
                    break
                item = inbox.get(min(0.1, deadline - now))
                if item is None:
                    continue
                if first is None:
                    first = item[0]
                    opens, deadline = first + skip_s, first + skip_s + window_s
                if opens <= item[0] <= deadline:
                    stamps.append(item[0])
            while (item := inbox.get(0.0)) is not None:
                if opens <= item[0] <= deadline:
                    stamps.append(item[0])
        finally:
            sub.undeclare()
    if first is None:
        raise InfrastructureError(f"no message on {full} within {timeout_s:g} s")
    if inbox.dropped:
        log.warning("topic hz: %d samples on %s dropped (the reader fell behind): the rate is low", inbox.dropped, full)
    return hz_stats(stamps, full)


# -- pub -----------------------------------------------------------------------------------------


PUB_WAIT_S = 1.0
"""How long `topic pub` waits for a subscriber to match before it puts (a put nobody matches yet
goes nowhere: the router routes by the subscriptions it knows)."""
PUB_LINGER_S = 0.2
"""How long the session stays open after the put, so the message leaves before the link closes."""
_TYPES_BY_NAME = {t.__name__: t for t in MESSAGE_TYPES if t.__struct_config__.tag}


def message_type(suffix: str, type_name: str | None) -> type:
    """The Struct a message on stream `suffix` must be: the table's (`--type`, if given, must
    agree), or `type_name` for a key the table does not declare."""
    if type_name is not None and type_name not in _TYPES_BY_NAME:
        raise ConfigError(f"unknown message type {type_name!r} (one of {', '.join(sorted(_TYPES_BY_NAME))})")
    declared = STREAMS.get(suffix)
    if declared is None:
        if type_name is None:
            raise ConfigError(f"{suffix!r} is not a stream of the table (schemas/streams.json): pass --type")
        return _TYPES_BY_NAME[type_name]
    if type_name is not None and type_name != declared.__name__:
        raise ConfigError(f"{suffix} carries {declared.__name__}, not {type_name}")
    return declared


def parse_message(text: str, msg_type: type):
    """`text` (a JSON object) as a `msg_type`, validated as the schema of record says; a missing
    `header` is `{"stamp_s": 0, "tick": 0}`. A bad one is a one-line ConfigError naming the field."""
    try:
        obj = msgspec.json.decode(text)
    except msgspec.DecodeError as e:
        raise ConfigError(f"the message is not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"the message must be a JSON object (the fields of {msg_type.__name__}), not {type(obj).__name__}")
    if "header" in msg_type.__struct_fields__:
        obj.setdefault("header", {"stamp_s": 0.0, "tick": 0})
    try:
        return msgspec.json.decode(msgspec.json.encode(obj), type=msg_type)
    except _BAD as e:
        raise ConfigError(f"not a valid {msg_type.__name__}: {e}") from None


def _check_may_put(s: _Session, full: str, suffix: str, owned: Sequence[str] | None) -> None:
    """On a secured bus the router drops, silently, a put its access control denies: refuse it
    here, saying so. `owned`: the streams the `client` identity may put on there."""
    if s.run is None or owned is None:
        return
    run, _ = stream_of(full)
    if run != s.run or suffix not in owned:
        raise ConfigError(f"the secured router's access control lets {CLIENT_IDENTITY}.{s.run} put only on "
                          f"{', '.join(f'{PREFIX}/{s.run}/{o}' for o in owned)}: a put on {full} would be dropped silently")


class Published(NamedTuple):
    key: str
    msg: object
    matched: bool
    """Whether a subscriber matched the key when it was put."""

    def as_dict(self) -> dict:
        return {"key": self.key, "type": type(self.msg).__name__, "matched": self.matched, "msg": summarise(self.msg)}


def topic_pub(connect: str | None, key: str, message_json: str, type_name: str | None = None, run_id: str | None = None,
              wait_s: float = PUB_WAIT_S, client_streams: Sequence[str] | None = None) -> Published:
    """Publish one message on `key` (a stream `ctl/reset` under `run_id`, discovered if None, or
    a full key `evp/<run>/...`), like `ros2 topic pub --once`: `message_json` validated against
    the stream's Struct (`message_type`, `parse_message`) before anything is opened. The header's
    `source` (if empty) is `topic`, its `wall_ns` now. Waits up to `wait_s` for a subscriber.
    `client_streams`: what the `client` identity may put on a secured bus (the router's access
    control, `evplanner.runtime.security`, a layer above this one); any other key is refused."""
    if not wait_s >= 0:
        raise ConfigError(f"--wait must be >= 0 s, got {wait_s}")
    if any(c in key for c in "*$"):
        raise ConfigError(f"bad key {key!r}: publish on one key, not a pattern")
    key = key.strip().strip("/")
    suffix = stream_of(key)[1] if key.startswith(PREFIX + "/") else key
    msg = parse_message(message_json, message_type(suffix, type_name))  # refused before any session
    with _Session(connect, run_id, identity=CLIENT_IDENTITY) as s:
        full = resolve_key(s, key, run_id)
        _check_may_put(s, full, suffix, client_streams)
        if "header" in msg.__struct_fields__:
            h = msg.header
            msg = msgspec.structs.replace(msg, header=msgspec.structs.replace(h, source=h.source or "topic", wall_ns=time.time_ns()))
        publisher = s.session.declare_publisher(full)
        try:
            deadline = time.monotonic() + wait_s
            while not publisher.matching_status.matching and time.monotonic() < deadline:
                s.check_router()
                time.sleep(0.02)
            matched = publisher.matching_status.matching
            publisher.put(encode(msg))
            time.sleep(PUB_LINGER_S)
        finally:
            publisher.undeclare()
    return Published(full, msg, matched)
