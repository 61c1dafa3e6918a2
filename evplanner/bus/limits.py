"""Size limits of every input: per stream from its row (`evplanner.streams`), and per query key.

A node refuses a payload bigger than its stream's `MAX_PAYLOAD_BYTES` before it copies or decodes
a byte of it (Zenoh's receive callback checks the payload's length), logs the key and the reason
and counts it as dropped, like a malformed message. The limits are ~100x what a default flight
puts on each stream (measured: state 0.5 KB, reset 3.7 KB, a 320x240 frame with depth 390 KB, a
depth image 154 KB, an event batch up to ~0.3 MB) and leave room for cameras up to ~6 MP; a
100 MB payload is refused on every key.

`QUEUE_MAX_BYTES` bounds what a node holds queued per reliable input (and per raw pattern, the
recorder's): a publisher flooding a key faster than its consumer reads it fills that stream's
queue, and what comes on top is dropped and counted (`queue full`), so a flood costs a bounded
amount of memory. A pipeline that keeps up never comes near it (lockstep holds one tick's
messages in flight). `latest` inputs hold one sample per stream whatever the rate (node.py).
"""

from __future__ import annotations

from evplanner.streams import KB, MB, QUEUE_DEFAULT_MAX_BYTES, STREAM_ROWS

MAX_PAYLOAD_BYTES: dict[str, int] = {s.name: s.max_payload_bytes for s in STREAM_ROWS}
"""Per stream (key suffix under `evp/<run>/`): the largest payload a node accepts (its row's)."""

QUERY_MAX_PAYLOAD_BYTES: dict[str, int] = {"pgnn/speed": 4 * KB, "status/*": 4 * KB}
"""Per query key: the largest request a queryable accepts (replies: `REPLY_MAX_PAYLOAD_BYTES`)."""
REPLY_MAX_PAYLOAD_BYTES = 64 * KB

OTHER_MAX_PAYLOAD_BYTES = 32 * MB
"""A raw input's key that names no stream (the recorder records `**`): the largest stream's limit."""
TRANSPORT_MAX_MESSAGE_BYTES = 40 * MB
"""Zenoh's `transport/link/rx/max_message_size` in every session: a bigger message is dropped
while it is reassembled (Zenoh's default is 1 GiB; the node's callback sees a payload only once it
is whole, so a 100 MB put cost the router and each subscriber 100 MB). The receiver holds what it
has reassembled until it passes the cap, so the cap is what such a message can cost: measured, a
64 MB cap let the router grow 63 MB; 40 MB is just above the largest stream's limit."""

QUEUE_MAX_BYTES: dict[str, int] = {s.name: s.queue_max_bytes for s in STREAM_ROWS}
"""Per reliable input: payload bytes queued and not yet read before more are dropped (its row's)."""
RAW_QUEUE_MAX_BYTES = 1024 * MB
"""Per raw pattern: the recorder is niced and may fall seconds behind a realtime flight with
every camera image recorded (~12 MB/s), or far behind `replay --rate 0` of such a recording; it
catches up between flights. What it would drop is lost from the recording, so the cap is only a
backstop against a flood that never ends."""


def max_payload_bytes(stream: str | None) -> int:
    """The limit of a stream (None or an unknown key: `OTHER_MAX_PAYLOAD_BYTES`)."""
    return MAX_PAYLOAD_BYTES.get(stream, OTHER_MAX_PAYLOAD_BYTES) if stream is not None else OTHER_MAX_PAYLOAD_BYTES


def max_query_bytes(query_key: str) -> int:
    """The request limit of a query key (`status/<service>` shares `status/*`'s)."""
    if query_key in QUERY_MAX_PAYLOAD_BYTES:
        return QUERY_MAX_PAYLOAD_BYTES[query_key]
    return QUERY_MAX_PAYLOAD_BYTES.get(query_key.split("/", 1)[0] + "/*", 4 * KB)


def queue_max_bytes(stream: str, raw: bool = False) -> int:
    """How many payload bytes a node keeps queued for one reliable input (or raw pattern)."""
    return RAW_QUEUE_MAX_BYTES if raw else QUEUE_MAX_BYTES.get(stream, QUEUE_DEFAULT_MAX_BYTES)


def oversize(stream: str | None, size: int) -> str | None:
    """Why a payload of `size` bytes on `stream` is refused (None: it is within the limit)."""
    limit = max_payload_bytes(stream)
    if size > limit:
        return f"payload of {size} bytes is over the {limit}-byte limit of {stream or 'this key'}"
    return None
