"""Every message on the bus: the schema of record. `schemas/` is generated from this module.

Rules (msgspec's): new fields get defaults so old recordings still decode; a field's type never
changes; arrays travel as bytes + dtype + shape and decode without a copy (`Array.numpy()` is a
view on the received buffer). Encoding on the wire and in MCAP: msgpack.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta

from evplanner.config import Clock, FlightConfig, FlightResult
from evplanner.failsafe import Failsafe
from evplanner.scenario import NO_VARIATION, Scenario
from evplanner.world.camera import Box, Intrinsics

SCHEMA_VERSION = 1

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NonNegInt = Annotated[int, Meta(ge=0)]


class Header(msgspec.Struct, kw_only=True, frozen=True):
    """`stamp_s`: sim time the data refers to. `source_stamp_s`: for derived data, the stamp of the
    newest input it came from (so latency = stamp - source_stamp anywhere downstream). `tick`: the
    sim tick the data belongs to (lockstep's unit). `seq` is per publisher and key, set by the node
    runtime; `wall_ns` is the wall clock at publish and never part of a flight's determinism."""

    schema_version: int = SCHEMA_VERSION
    stamp_s: float
    tick: int
    flight: int = 0
    """The flight (the seq of the `Reset` that started it) the data belongs to."""
    seq: NonNegInt = 0
    source: str = ""
    """The publishing service; `seq` counts per (source, key)."""
    source_stamp_s: float | None = None
    wall_ns: int = 0
    source_wall_ns: int = 0
    """Wall clock at which the newest source data (the camera frame) was published: realtime
    end-to-end latency is `wall_ns - source_wall_ns`."""
    recv_wall_ns: int = 0
    """Wall clock at which this node's runtime received the message (set on receipt, 0 on the
    wire and in-process): splits a hop's time from the wait in the receiver's queue."""
    replay_offset_ns: int = 0
    """Set by `evplanner replay`: how far it moved `wall_ns` and `source_wall_ns` from the
    recording's wall clock onto its own (its put time less the recorded `wall_ns`), so that
    every wall stamp a live node differences is on one clock; 0: published live. The recorded
    stamps are `wall_ns - replay_offset_ns`."""


def dtype_to_str(dt: np.dtype) -> str:
    """'<f4' for plain dtypes; 'x:<i2,y:<i2,t:<i8,p:|b1' for structured (flat) ones."""
    if dt.fields is None:
        return dt.str
    return ",".join(f"{name}:{dt.fields[name][0].str}" for name in dt.names)


def dtype_from_str(text: str) -> np.dtype:
    """Inverse of `dtype_to_str`; raises ValueError on anything else (never evaluates input)."""
    try:
        if ":" not in text:
            return np.dtype(text)
        return np.dtype([tuple(field.split(":", 1)) for field in text.split(",")])
    except TypeError as e:
        raise ValueError(f"bad dtype {text!r}: {e}") from None


class Array(msgspec.Struct, frozen=True):
    dtype: str
    shape: list[NonNegInt]
    data: memoryview

    @classmethod
    def of(cls, a: np.ndarray) -> "Array":
        a = np.ascontiguousarray(a)
        return cls(dtype_to_str(a.dtype), list(a.shape), memoryview(a.reshape(-1).view(np.uint8)))

    def numpy(self) -> np.ndarray:
        """A read-only view on the message's buffer (no copy). Raises ValueError if inconsistent."""
        return np.frombuffer(self.data, dtype=dtype_from_str(self.dtype)).reshape(self.shape)


class DroneStateMsg(msgspec.Struct, frozen=True):
    pos_m: Vec3
    quat_xyzw: Quat
    vel_m_s: Vec3
    omega_body_rad_s: Vec3
    rotor_speed_rad_s: list[float]
    rotor_accel_rad_s2: list[float]


class SimState(msgspec.Struct, kw_only=True, frozen=True, tag="sim_state"):
    """Published by the sim every control tick: what a real robot knows, plus ground truth
    (`gate_*`), which only evaluation and the `oracle` planner may read."""

    header: Header
    drone: DroneStateMsg
    gate_y_m: float
    gate_vy_m_s: float
    energy_j: float
    power_w: float
    phase: Literal["hover", "flight", "settle", "done", "failsafe"]


class OdometryReading(msgspec.Struct, frozen=True):
    """The drone's own motion as its sensors measure it (`sensors/odometry.py`: the truth plus
    seeded noise and per-flight biases): what ego-motion compensation may use, never the gate's."""

    gyro_body_rad_s: Vec3
    """Body-frame angular rate."""
    velocity_world_m_s: Vec3
    """World-frame velocity of the centre of mass."""


class CameraFrame(msgspec.Struct, kw_only=True, frozen=True, tag="camera_frame"):
    """Rendered on-board camera. `intensity`: uint8 HxW, I = value / 255, what a camera's 8-bit
    output holds and what the event emulator reads (a float image is read as I itself).
    `depth_m`: metric z-depth (float32 HxW), attached only to the frames the depth sensor
    captures (`FlightConfig.is_depth_frame`). A recording stores neither depth (the depth
    sensor's own frames are on `sensor/depth`) nor, by default, every intensity image: a frame
    without them still carries the pose and the ground-truth box."""

    header: Header
    intensity: Array | None = None
    depth_m: Array | None = None
    intrinsics: Intrinsics
    camera_pos_m: Vec3
    camera_quat_xyzw: Quat
    gate_box: Box | None = None
    gate_fully_in_view: bool = False
    odometry: OdometryReading | None = None
    """The drone's odometry at the frame's time (the event sensor passes it on with its events)."""
    render_s: float = 0.0
    """Wall seconds the render took (the frame's "exposure" stage; not part of determinism)."""


class RotorCommand(msgspec.Struct, kw_only=True, frozen=True, tag="rotor_command"):
    """The controller's output for one tick; it doubles as the controller's lockstep ack.
    `trajectory_seq` names the trajectory it tracked (-1: hovering, none yet)."""

    header: Header
    omega_cmd_rad_s: list[float]
    saturated: bool
    trajectory_seq: int = -1


class Trajectory(msgspec.Struct, kw_only=True, frozen=True, tag="trajectory"):
    """A piecewise quintic in absolute sim time: segment coefficients (segment, power 0..5, xyz)."""

    header: Header
    t0_s: float
    durations_s: list[float]
    coeffs: list[list[list[float]]]
    t_traj_s: float
    t_traj_nominal_s: float
    t_traj_lengthened: bool
    gate_point_m: Vec3
    stop_point_m: Vec3
    max_rotor_thrust_fraction: float
    tracker: str = "oracle"
    perception_started_s: float | None = None
    """When the first reading the committed estimate used became available."""
    detections_used: int = 0
    detection_latency_ms_p50: float | None = None
    detection_latency_ms_p99: float | None = None
    velocity_model: str = "fixed"
    v_pred_m_s: float | None = None
    """The speed the velocity model gave for the perceived depth (t_traj_nominal = depth / v)."""
    velocity_fallback: bool = False
    """The velocity model did not answer (in time): the fixed cruise speed was used."""
    failsafe: Failsafe | None = None
    """Not None: a failsafe landing (`perception_loss`: the planner's), not a flight through the gate."""
    replan: int = 0
    """0: the commit's plan; n: the n-th replan in flight, which replaces the plan from `t0_s` on."""


class Ack(msgspec.Struct, kw_only=True, frozen=True, tag="ack"):
    """A service has finished with tick `header.tick`, or, with `reset_seq` >= 0, has applied that
    reset. `published` gives how many messages it has published on each of its output keys in
    this flight, so a consumer waits until it has that many (counted per flight, so a service
    restarted between flights, or a replay started mid-run, is not left waiting for old ones)."""

    header: Header
    service: str
    reset_seq: int = -1
    published: dict[str, int] = msgspec.field(default_factory=dict)
    error: str = ""
    """Not empty: the service cannot take part in flight `header.flight` (a reset it rejects, a core
    that failed) and says why; the flight client aborts the flight with this reason."""


def refusal(service: str, flight: int, reason: str, tick: int = -1) -> Ack:
    """The `Ack` by which `service` refuses flight `flight` (its reset, or at `tick` >= 0 mid-flight)."""
    return Ack(header=Header(stamp_s=0.0, tick=tick, flight=flight), service=service, reset_seq=flight if tick < 0 else -1, error=reason)


class Reset(msgspec.Struct, kw_only=True, frozen=True, tag="reset"):
    """Start a flight: every service resets its state to `config` (the sim rebuilds the world)."""

    header: Header
    run_id: str
    config: FlightConfig
    clock: Clock = Clock.LOCKSTEP
    loop_services: tuple[str, ...] = ("planner", "controller")
    world: Scenario | None = None
    """The scenario as this run flies it (`config.world`), for whoever draws or scores the flight.
    A reset without one (every recording made before a seed varied the run) flew
    `config.scenario`: its config then gets no variation, so that every service replaying it
    (`replay --through planner`) flies that same world, not the one the default variation would draw."""

    def __post_init__(self):
        if self.world is None:
            msgspec.structs.force_setattr(self, "config", msgspec.structs.replace(self.config, variation=NO_VARIATION))
            msgspec.structs.force_setattr(self, "world", self.config.scenario)

    @property
    def flown(self) -> Scenario:
        return self.world


class StageTimes(msgspec.Struct, kw_only=True, frozen=True):
    """Where a detection's latency went, stage by stage, in seconds. `sensor_s` is the sensor's
    model in sim time: the depth camera's readout delay; for events, the wait from the end of the
    SNN's time step to the camera frame whose emulation delivered its last events. The others are
    wall-clock measurements (0 where a stage did not happen, e.g. hops in the in-process loop):
    sim -> sensor hop, the wait in the sensor's queue, its compute (emulation, depth noise),
    sensor -> tracker hop, the wait before the tracker's compute (its queue, and the lockstep
    barrier), the compute. `render_s` is the camera's: the wall time from the sim's tick to its
frame going out (the render). The tracker -> planner hop is measured where the detection arrives."""

    render_s: float = 0.0
    sensor_s: float = 0.0
    frame_hop_s: float = 0.0
    sensor_queue_s: float = 0.0
    sensor_compute_s: float = 0.0
    sensor_hop_s: float = 0.0
    queue_s: float = 0.0
    compute_s: float = 0.0


class Detection(msgspec.Struct, kw_only=True, frozen=True, tag="detection"):
    """The gate as one tracker saw it. `header.source_stamp_s`: sim time of the newest sensor data
    used (the end of the SNN's time step; the depth frame's capture); `header.stamp_s`: when the
    detection is available (source + sensor readout + compute + bus), so its age is their
    difference. `position_m` (world) needs a depth reading; without one only the box is given."""

    header: Header
    tracker: str
    box: Box | None = None
    centre_px: tuple[float, float] | None = None
    position_m: Vec3 | None = None
    gate_y_m: float | None = None
    confidence: float = 0.0
    compute_time_s: float = 0.0
    stages: StageTimes = StageTimes()
    latency_mode: str = "model"
    """How `stamp_s - source_stamp_s` was charged: `calibrated` (lockstep's default: the sensor
    model plus a wall part drawn from the live calibration with the run's seed), `model` (the
    constant latency model), `measured` (the measured compute: not bit-reproducible), `realtime`
    (the wall clock)."""


def lockstep_part(d: Detection) -> Detection:
    """A detection without what the wall clock and the transport set (compute and stage times,
    seq, source, wall stamps): what a lockstep run must reproduce exactly."""
    h = msgspec.structs.replace(d.header, seq=0, source="", wall_ns=0, source_wall_ns=0, recv_wall_ns=0, replay_offset_ns=0)
    return msgspec.structs.replace(d, header=h, compute_time_s=0.0, stages=StageTimes())


class EventBatch(msgspec.Struct, kw_only=True, frozen=True, tag="event_batch"):
    """Events in (t_start_us, t_end_us]: tonic layout, structured (x int16, y int16, t int64 us,
    p bool), time-sorted. The camera pose is the one of the frame that carried the events (at
    `header.stamp_s`, up to one frame interval after `t_end_us`), for back-projection."""

    header: Header
    t_start_us: int
    t_end_us: int
    width_px: int
    height_px: int
    events: Array
    intrinsics: Intrinsics | None = None
    camera_pos_m: Vec3 | None = None
    camera_quat_xyzw: Quat | None = None
    odometry: OdometryReading | None = None
    """The odometry at the pose's time: the body rates and velocity the tracker compensates with."""
    stages: StageTimes = StageTimes()
    """The stages up to the sensor's output (hop from the sim, queue, emulation)."""


class DepthFrame(msgspec.Struct, kw_only=True, frozen=True, tag="depth_frame"):
    """Z-depth in whole millimetres (uint16 HxW, 0 = no reading: a ROS `16UC1` depth image, what
    RealSense-class sensors put out). A millimetre is below the sensor's noise at every range
    (sigma 1 mm + 2.5 mm/m^2 z^2), so nothing the trackers need is lost, at half float32's size.
    `header.source_stamp_s` is the capture time, `header.stamp_s` the time the frame is available
    (capture + readout delay)."""

    header: Header
    depth_mm: Array
    intrinsics: Intrinsics
    camera_pos_m: Vec3
    camera_quat_xyzw: Quat
    stages: StageTimes = StageTimes()
    """The stages up to the sensor's output (its readout model, hop from the sim, queue, noise)."""


class IntensityFrame(msgspec.Struct, kw_only=True, frozen=True, tag="intensity_frame"):
    """A frame camera's image: 8-bit intensity (uint8 HxW, a ROS `mono8` image) with the sensor's
    read noise. `header.source_stamp_s` is the start of the exposure, `header.stamp_s` the time
    the frame is at the host (exposure + readout later)."""

    header: Header
    image_u8: Array
    intrinsics: Intrinsics
    camera_pos_m: Vec3
    camera_quat_xyzw: Quat
    stages: StageTimes = StageTimes()
    """The stages up to the sensor's output (its exposure and readout model, hop from the sim, queue, noise)."""


class SpeedRequest(msgspec.Struct, kw_only=True, frozen=True, tag="speed_request"):
    """A query to the `pgnn` service: the speed to fly `depth_m` with near-minimum energy."""

    depth_m: float
    model: str = "pgnn"


class SpeedReply(msgspec.Struct, kw_only=True, frozen=True, tag="speed_reply"):
    """The answer: `speed_m_s` and `t_traj_s = depth / speed`, or `error` (bad depth, unknown model).
    `extrapolated`: the depth is outside the training range and the answer is the nearest edge's."""

    depth_m: float
    model: str
    speed_m_s: float | None = None
    t_traj_s: float | None = None
    extrapolated: bool = False
    error: str | None = None


class StatusRequest(msgspec.Struct, kw_only=True, frozen=True, tag="status_request"):
    """A query to a service at `status/<service>` (every node answers it from its loop)."""


class NodeStatus(msgspec.Struct, kw_only=True, frozen=True, tag="node_status"):
    """A service's counters: messages received, dropped (bad or refused) and lost per key, and its
    core's own for the current flight (e.g. the EV tracker's `stale_batches` in realtime)."""

    service: str
    flight: int = -1
    received: dict[str, int] = msgspec.field(default_factory=dict)
    dropped: dict[str, int] = msgspec.field(default_factory=dict)
    counters: dict[str, int] = msgspec.field(default_factory=dict)
    lost: dict[str, int] = msgspec.field(default_factory=dict)
    """Per key: messages missing by their publishers' seq numbers (reliable inputs only)."""
    flight_drops: dict[str, int] = msgspec.field(default_factory=dict)
    """Since flight `flight` started, by kind: `refused` (queue full, oversize), `bad` (did not
    decode, or its core refused the content), `lost` (seq gaps)."""


class Outcome(msgspec.Struct, kw_only=True, frozen=True, tag="outcome"):
    """How flight `header.flight` ended: the sim's judgement (`result`), or, `aborted`, the flight
    client's record of a flight that could not finish (`reason`; `result` is None). `result` was
    required before aborts existed: widening it to optional keeps old recordings readable."""

    header: Header
    run_id: str
    result: FlightResult | None = None
    rtf: float = 0.0
    """Realtime: sim time over wall time for the whole flight (`dataflow.pacing`); lockstep and
    in-process: the same ratio, however fast the flight ran."""
    late_ticks: int = 0
    """Realtime: ticks done later than one physics period after their deadline (lockstep: 0)."""
    max_late_ms: float = 0.0
    """Realtime: the latest tick's lateness (`max_late_at_s`: its sim time); `late_p99_ms` the 99th
    percentile over every tick."""
    max_late_at_s: float = 0.0
    late_p99_ms: float = 0.0
    cpu_steal_pct: float = 0.0
    """Realtime: the share of the machine's CPU time that its hypervisor took (steal, from
    /proc/stat) while the sim flew: on a VM, where a late tick's time went."""
    cpu_wake_latency_us: int = -1
    """Realtime: the CPU wake-up latency the sim held while it flew (`bus.sched.WakeLatency`;
    0: idle CPUs poll), -1 where it could not (no write access to /dev/cpu_dma_latency)."""
    clock: str = Clock.LOCKSTEP
    aborted: bool = False
    reason: str = ""

    @property
    def failsafe(self) -> Failsafe | None:
        """The failsafe that ended the flight (the result's), None for a flight without one or an abort."""
        return None if self.result is None else self.result.failsafe


class RecorderStatus(msgspec.Struct, kw_only=True, frozen=True, tag="recorder_status"):
    """Where the recorder writes: sent when it opens a file and when it records a flight's reset."""

    header: Header
    path: str
    """The file's final name (not the .part it is written to)."""
    flight: int = -1
    """The reset's seq (= the flight id in headers and in the file's `flight/<seq>` metadata), -1 when a file opens."""
    flight_index: int = -1
    """0-based index of that flight within this file (-1 when a file opens)."""


# Key suffixes under `evp/<run>/` and the one type each carries: `evplanner.streams` (its rows).

# Query keys (Zenoh queryables) under `evp/<run>/`: request type, reply type.
QUERIES: dict[str, tuple[type, type]] = {"pgnn/speed": (SpeedRequest, SpeedReply), "status/*": (StatusRequest, NodeStatus)}
"""Query key suffixes (`status/<service>`: every node's counters) and their request/reply types."""

MESSAGE_TYPES: tuple[type, ...] = (
    SimState, CameraFrame, RotorCommand, Trajectory, Ack, Reset, Detection, EventBatch, DepthFrame, IntensityFrame, Outcome, SpeedRequest, SpeedReply,
    StatusRequest, NodeStatus,
    RecorderStatus,
)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder] = {t: msgspec.msgpack.Decoder(t) for t in MESSAGE_TYPES}


def encode(msg) -> bytes:
    return _encoder.encode(msg)


def decode(data: bytes, msg_type: type):
    """Decode and validate; raises msgspec.ValidationError / DecodeError on bad input."""
    return _decoders[msg_type].decode(data)


class _HeaderOnly(msgspec.Struct):
    class _H(msgspec.Struct):
        seq: int = -1
        source: str = ""
        flight: int = 0
        stamp_s: float = 0.0
        wall_ns: int = 0

    header: _H = msgspec.field(default_factory=_H)


_header_decoder = msgspec.msgpack.Decoder(_HeaderOnly)


PeekedHeader = _HeaderOnly._H
"""The header fields `peek` reads; its defaults (seq -1, source "") are a message without a header."""
NO_HEADER = PeekedHeader()


def peek(data: bytes) -> PeekedHeader | None:
    """The header (seq, source, flight, stamp_s, wall_ns) of any message whose header decodes,
    even if the rest does not (a reset that fails validation still gets an answer naming it),
    read without decoding the rest; None for garbage."""
    try:
        return _header_decoder.decode(data).header
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


def json_schema(msg_type: type) -> dict:
    return msgspec.json.schema(msg_type)
