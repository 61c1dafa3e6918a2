"""The dataflow's streams as rows (`evplanner.trackers` has its sensors and trackers): the one
place each stream's type, limits and recording rule live.

Below the bus in the layers, because the bus reads a stream's type and limits (`bus/limits.py`).
`dataflow.graph` builds the nodes and checks the whole table when it is imported (`check_graph`):
a stream that a node reads or puts and that has no row here is refused there.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

from evplanner import messages
from evplanner.trackers import MB, SENSOR_ROWS, TRACKER_ROWS
from evplanner.messages import Ack, CameraFrame, Detection, Outcome, RecorderStatus, Reset, RotorCommand, SimState, Trajectory

KB = 1024
QUEUE_DEFAULT_MAX_BYTES = 8 * MB
"""A reliable input's queue, unless its row says otherwise (about 16 000 states or acks)."""


class Recorded(enum.StrEnum):
    """What the recorder keeps of a stream."""

    ALL = "all"
    THINNED = "thinned"
    """Camera images at the recorder's `--frame-rate` (every one with `--record-frames`); always the pose, intrinsics and box."""


class Stream(NamedTuple):
    """A key suffix under `evp/<run>/` and what travels on it. Every publisher puts reliably, with
    congestion control BLOCK and express (bus/node.py): a drop there would be a gap in the
    recording and a stall in lockstep, so there is no per-stream QoS to choose."""

    name: str
    type: type
    max_payload_bytes: int
    """The largest payload a node accepts (~100x a default flight's; room for ~6 MP cameras)."""
    queue_max_bytes: int = QUEUE_DEFAULT_MAX_BYTES
    """Payload bytes a consumer holds queued and unread before more are dropped and counted."""
    recorded: Recorded = Recorded.ALL


STREAM_ROWS: tuple[Stream, ...] = (
    Stream("sim/state", SimState, 64 * KB),
    Stream("sim/frame", CameraFrame, 32 * MB, 48 * MB, Recorded.THINNED),
    Stream("sim/outcome", Outcome, 1 * MB),
    Stream("control/rotors", RotorCommand, 64 * KB),
    Stream("plan/trajectory", Trajectory, 1 * MB),
    Stream("ctl/reset", Reset, 1 * MB),
    Stream("ctl/ack", Ack, 256 * KB),
    *(Stream(t.output, Detection, 64 * KB) for t in TRACKER_ROWS),
    *(Stream(s.output, getattr(messages, s.message), s.max_payload_bytes, 48 * MB) for s in SENSOR_ROWS),
    Stream("rec/status", RecorderStatus, 64 * KB),
)
STREAM: dict[str, Stream] = {s.name: s for s in STREAM_ROWS}
STREAMS: dict[str, type] = {s.name: s.type for s in STREAM_ROWS}
"""Each key suffix and the one type it carries (`schemas/streams.json` is its index)."""
EXTERNAL_INPUTS = ("ctl/reset",)
"""Put by the flight client (`fly`, a sweep's worker), not by a node of the table."""
