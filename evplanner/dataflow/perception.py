"""The perception nodes' logic: the event sensor and the EV (spiking) tracker, and one image
sensor and one image tracker core that every frame-based camera's row runs (`ImageSensorCore`,
`ImageTrackerCore`: the depth camera's models are here, other cameras' next to their trackers).

Each core takes one message at a time (`handle(stream, msg)`) and returns what it publishes, so
the lockstep services, the realtime services and the in-process flight run the same code. A
message whose content is unusable raises `BadMessage` (the service logs it with its key and drops
it; the core's state is untouched). Seeds: each sensor's noise from its row's sub-stream of the
run's seed (`evplanner.seeds`).

Latency: a detection's `source_stamp_s` is the sim time of its newest sensor data and its
`stamp_s` the time it is available. The sensor's own delay is part of the sensor model in every
mode (the depth camera's readout; for events, the wait for the frame whose emulation delivers
the end of the SNN's time step). On top of it, lockstep charges the live pipeline's wall time
drawn from the latency calibration with the run's seed (`mode="calibrated"`, the default:
`tracking/latency.py`), the constant latency model (`mode="model"`) or the measured compute plus
the model's hops (`mode="measured"`, not reproducible); realtime measures all of it (wall clock
since the camera frame was published). Every detection carries its measured stages (`StageTimes`).
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np

from evplanner.config import Clock, FlightConfig
from evplanner.errors import BadMessage
from evplanner.geometry import quat_to_matrix
from evplanner.events.compensate import ForegroundGate, camera_motion, trimmed_box, warped_coords
from evplanner.events.emulator import EVENT_DTYPE, EventEmulator, batches
from evplanner.messages import Array, CameraFrame, DepthFrame, Detection, EventBatch, Header, StageTimes
from evplanner.dataflow.convert import depth_m_of, depth_mm, intensity_01
from evplanner.seeds import noise_source, rng as seeded
from evplanner.sensors.depth import DepthSensor
from evplanner.streams import STREAM
from evplanner.trackers import SENSOR, TRACKER, Sensor, Tracker, load
from evplanner.tracking.depth import DepthDetection, DepthTracker
from evplanner.tracking.geometry import fit_ring_on_plane, fuse_depth, ring_plane_x
from evplanner.tracking.latency import draw_rng, load_calibration
from evplanner.tracking.params import LatencyMode
from evplanner.world.camera import intrinsics

Out = list[tuple[str, object]]


def _image(a: Array | None, shape: tuple[int, int], what: str) -> np.ndarray:
    if a is None:
        raise BadMessage(f"no {what} image")
    try:
        img = a.numpy()
    except ValueError as e:
        raise BadMessage(f"{what} image: {e}") from None
    if img.dtype.kind not in "fiub":
        raise BadMessage(f"{what} image of dtype {img.dtype}, expected numbers")
    if img.shape != shape:
        raise BadMessage(f"{what} image of shape {img.shape}, camera is {shape}")
    return img


MAX_STAMP_S = 1e6
"""Sim stamps past this (11 days; flights last seconds) are refused: microsecond ints of them overflow nothing."""
MAX_POSITION_M = 1e4
"""A camera further than this from the origin is not this world's: a pose that is refused."""


def _check_pose(msg) -> None:
    """A camera pose the trackers can project with: finite, in the world, a unit quaternion
    (NaN or huge values would otherwise reach the least-squares fits and size arrays)."""
    pos, quat = msg.camera_pos_m, msg.camera_quat_xyzw
    if pos is None or quat is None:
        return
    p, q = np.asarray(pos, dtype=float), np.asarray(quat, dtype=float)
    if not (np.isfinite(p).all() and np.isfinite(q).all()) or np.abs(p).max() > MAX_POSITION_M or np.abs(q).max() > 1.1 or not 0.9 < float(np.linalg.norm(q)) < 1.1:
        raise BadMessage(f"camera pose {tuple(pos)} {tuple(quat)} is not finite, in the world and a unit quaternion")


def _check_stamps(msg) -> None:
    h = msg.header
    stamps = [h.stamp_s] + ([] if h.source_stamp_s is None else [h.source_stamp_s])
    if not all(math.isfinite(t) and 0.0 <= t <= MAX_STAMP_S for t in stamps):
        raise BadMessage(f"stamp {h.stamp_s} / {h.source_stamp_s} s is not a sim time (0..{MAX_STAMP_S:g} s)")


def _derived(msg, stamp_s: float, source_stamp_s: float) -> Header:
    h = msg.header
    return Header(stamp_s=stamp_s, tick=h.tick, flight=h.flight, source_stamp_s=source_stamp_s, source_wall_ns=h.source_wall_ns or h.wall_ns)


def _wall_s(t0_ns: int, t1_ns: int) -> float:
    """Seconds between two wall stamps, 0 where either is missing (in-process, no bus)."""
    return max(0.0, (t1_ns - t0_ns) * 1e-9) if t0_ns and t1_ns else 0.0


def _sensor_stages(msg: CameraFrame, c0_ns: int, sensor_s: float = 0.0) -> StageTimes:
    """A sensor's stages for output made from `msg`, its compute having started at `c0_ns`."""
    h = msg.header
    return StageTimes(
        render_s=msg.render_s, sensor_s=sensor_s, frame_hop_s=_wall_s(h.wall_ns, h.recv_wall_ns), sensor_queue_s=_wall_s(h.recv_wall_ns, c0_ns),
        sensor_compute_s=(time.time_ns() - c0_ns) * 1e-9,
    )


def _tracker_stages(msg, c0_ns: int, compute_s: float, sensor_s: float) -> StageTimes:
    """The stages of a detection from the sensor message that completed its input."""
    h = msg.header
    return msgspec.structs.replace(
        msg.stages, sensor_s=sensor_s, sensor_hop_s=_wall_s(h.wall_ns, h.recv_wall_ns), queue_s=_wall_s(h.recv_wall_ns, c0_ns), compute_s=compute_s,
    )


def _realtime_age_s(msg) -> float:
    h = msg.header
    origin = h.source_wall_ns or h.wall_ns
    return max(0.0, (time.time_ns() - origin) * 1e-9) if origin else 0.0


def measured_wall_s(stages: StageTimes) -> float:
    """`measured` latency: every wall-clock stage this run measured up to the tracker's output
    (the render, the sim -> sensor hop, the sensor's compute, the sensor -> tracker hop, the
    tracker's compute). Not the queue waits: in lockstep they are the barrier's (a node waits
    for the whole tick), not latency a live pipeline would have. In-process flights have no bus,
    so their hops measure 0. The tracker -> planner hop is measured only where the detection
    arrives, after its stamp is set, so it is charged at the model's `bus_hop_ms`."""
    return stages.render_s + stages.frame_hop_s + stages.sensor_compute_s + stages.sensor_hop_s + stages.compute_s


class _Charge:
    """What a detection's age is charged with on top of the sensor's model (`sensor_s`); in
    `calibrated` mode the calibration's wall parts from a start drawn with the run's seed (the
    tracker's own generator; one row per detection: `tracking/latency.py`)."""

    def __init__(self, config: FlightConfig, row: Tracker, clock: Clock):
        latency = config.perception.latency
        self.realtime = clock == Clock.REALTIME
        self.mode = "realtime" if self.realtime else latency.mode
        self.model_s, self.hop_s = latency.tracker_s(row.compute_ms_field), latency.bus_hop_ms * 1e-3
        self.extra_s = getattr(latency, row.extra_ms_field) * 1e-3
        self.draws, self.last_s = None, -math.inf
        if self.mode is LatencyMode.CALIBRATED:
            calibration = load_calibration(latency.calibration)
            if calibration.has(row.mode):
                self.draws = calibration.draws_s(row.mode, draw_rng(config.seed, row.mode))
            else:  # measured before this tracker existed: its constant figures, and its detections say so
                self.mode = LatencyMode.MODEL

    def age_s(self, msg, stages: StageTimes) -> float:
        """From the newest sensor data to the detection at the planner."""
        if self.realtime:  # measured since the frame went out, plus the hop to the planner at the model's figure
            return stages.sensor_s + _realtime_age_s(msg) + self.hop_s + self.extra_s
        if self.mode is LatencyMode.CALIBRATED:
            return stages.sensor_s + next(self.draws) + self.extra_s
        if self.mode is LatencyMode.MEASURED:
            return stages.sensor_s + measured_wall_s(stages) + self.hop_s + self.extra_s
        return stages.sensor_s + self.model_s + self.extra_s

    def available_s(self, msg, stages: StageTimes, source_s: float) -> float:
        """When the detection reaches the planner. Charged from draws (`calibrated`) or
        measurements (`measured`), never before the tracker's previous one: a tracker handles its
        inputs in order, so a detection drawn fast cannot overtake one drawn slow. (`model`
        stamps are in order by construction and are left exactly as they were.)"""
        t = source_s + self.age_s(msg, stages)
        if self.mode in (LatencyMode.CALIBRATED, LatencyMode.MEASURED):
            t = self.last_s = max(t, self.last_s)
        return t


class EventSensorCore:
    def __init__(self, config: FlightConfig, row: Sensor = SENSOR["events"]):
        cam, p = config.camera, config.perception
        self.shape = (cam.height_px, cam.width_px)
        self.emulator = EventEmulator(cam.width_px, cam.height_px, p.events, seeded(config.seed, noise_source(row.kind)))
        self.batch_us = p.event_batch_us
        self.output = row.output

    def handle(self, msg: CameraFrame) -> Out:
        c0_ns = time.time_ns()
        _check_stamps(msg)
        img = intensity_01(_image(msg.intensity, self.shape, "intensity"))
        t_us = int(round(msg.header.stamp_s * 1e6))
        t_prev = self.emulator.last_t_us
        if t_prev is not None and t_us <= t_prev:
            raise BadMessage(f"frame at {t_us} us is not after the previous one ({t_prev} us)")
        events = self.emulator.step(img, t_us)
        if t_prev is None:
            return []  # the first frame only sets the reference levels
        # Stamped with the frame (when this emulation has the events), sourced at the newest event
        # time a real sensor would have delivered them at.
        h, w = self.shape
        stages = _sensor_stages(msg, c0_ns)
        return [
            (self.output, EventBatch(
                header=_derived(msg, msg.header.stamp_s, b * 1e-6), t_start_us=a, t_end_us=b, width_px=w, height_px=h,
                events=Array.of(chunk), intrinsics=msg.intrinsics, camera_pos_m=msg.camera_pos_m, camera_quat_xyzw=msg.camera_quat_xyzw,
                odometry=msg.odometry, stages=stages,
            ))
            for a, b, chunk in batches(events, t_prev, t_us, self.batch_us)
            if chunk.size  # an empty interval says nothing (a noise-free static scene)
        ]


class _DepthSensorModel:
    """The depth camera for `ImageSensorCore`: the sim's depth with the sensor's noise and range
    limits, as whole millimetres, a readout delay after the capture."""

    source, image_field = "depth_m", "depth_mm"

    def __init__(self, config: FlightConfig, rng: np.random.Generator):
        cam = config.camera
        self.sensor = DepthSensor(config.perception.depth, (cam.height_px, cam.width_px), rng)
        self.rate_hz = config.perception.depth.rate_hz

    def measure(self, depth_m: np.ndarray) -> np.ndarray:
        return depth_mm(self.sensor.measure(depth_m))

    def available_at_s(self, capture_s: float) -> float:
        return self.sensor.available_at_s(capture_s)


def depth_sensor_model(config: FlightConfig, rng: np.random.Generator) -> _DepthSensorModel:
    return _DepthSensorModel(config, rng)


class ImageSensorCore:
    """A frame-based camera on the sim's frames. Its row's model (`Sensor.model`) says which image
    of the frame it reads (`source`: `intensity` or `depth_m`), its rate (`rate_hz`), what it
    measures (`measure`), when that is available (`available_at_s`) and the field of the output
    stream's message that holds it (`image_field`)."""

    def __init__(self, config: FlightConfig, row: Sensor):
        cam = config.camera
        self.shape = (cam.height_px, cam.width_px)
        self.model = load(row.model)(config, seeded(config.seed, noise_source(row.kind)))
        self.output, self.output_type, self.what = row.output, STREAM[row.output].type, row.kind
        self.camera_rate_hz = config.frame_rate_hz
        self.next_capture_s = 0.0

    def _captures(self, t: float) -> bool:
        """Every k-th camera frame when the rates divide (perception flights require it); else
        the first frame at or after each of the sensor's periods (a viewer's camera rate, say 40 Hz)."""
        rate_hz = self.model.rate_hz
        if self.camera_rate_hz % rate_hz == 0:
            return round(t * self.camera_rate_hz) % (self.camera_rate_hz // rate_hz) == 0
        if t + 1e-9 < self.next_capture_s:
            return False
        period = 1.0 / rate_hz
        self.next_capture_s = (int((t + 1e-9) / period) + 1) * period
        return True

    def handle(self, msg: CameraFrame) -> Out:
        _check_stamps(msg)
        t = msg.header.stamp_s
        if not self._captures(t):
            return []
        c0_ns = time.time_ns()
        image = self.model.measure(_image(getattr(msg, self.model.source), self.shape, self.what))
        available_s = self.model.available_at_s(t)
        return [(self.output, self.output_type(
            header=_derived(msg, available_s, t), **{self.model.image_field: Array.of(image)}, intrinsics=msg.intrinsics,
            camera_pos_m=msg.camera_pos_m, camera_quat_xyzw=msg.camera_quat_xyzw, stages=_sensor_stages(msg, c0_ns, available_s - t),
        ))]


class _Images:
    """The images a tracker has received (`keep` newest), checked and converted by its model: for
    fusion, only one already available by the time of the data it is fused with may be used (no
    peeking at later frames)."""

    def __init__(self, shape: tuple[int, int], model, keep: int = 8):
        self.shape, self.model, self.keep = shape, model, keep
        self.frames: list[tuple[float, np.ndarray]] = []

    def add(self, msg) -> np.ndarray:
        _check_stamps(msg)
        _check_pose(msg)
        m = self.model
        raw = _image(getattr(msg, m.image_field), self.shape, m.what)
        if raw.dtype != m.dtype:
            raise BadMessage(f"{m.what} image of dtype {raw.dtype}, expected {m.dtype_about}")
        img = m.to_image(raw)
        self.frames = [*self.frames[-(self.keep - 1):], (msg.header.stamp_s, img)]
        return img

    def newest_by(self, t_s: float) -> np.ndarray | None:
        usable = [img for avail, img in self.frames if avail <= t_s + 1e-9]
        return usable[-1] if usable else None


class _DepthTrackerModel:
    """The depth tracker for `ImageTrackerCore` (and the depth images the EV tracker fuses): the
    millimetre image in metres, the ring fit on it."""

    image_field, what, dtype, dtype_about = "depth_mm", "depth", np.dtype(np.uint16), "uint16 millimetres"

    def __init__(self, config: FlightConfig):
        p = config.perception
        self.tracker = DepthTracker(intrinsics(config.camera), p.depth_tracker, config.scenario.gate)
        self.min_pixels = p.depth_tracker.min_pixels

    def to_image(self, mm: np.ndarray) -> np.ndarray:
        return depth_m_of(mm)

    def detect(self, depth_m: np.ndarray, cam_pos_m, cam_quat_xyzw) -> DepthDetection | None:
        return self.tracker.detect(depth_m, cam_pos_m, cam_quat_xyzw)

    def confidence(self, det: DepthDetection) -> float:
        return det.pixels / (det.pixels + self.min_pixels)


def depth_tracker_model(config: FlightConfig) -> _DepthTrackerModel:
    return _DepthTrackerModel(config)


def _check_events(msg: EventBatch, shape: tuple[int, int]) -> np.ndarray:
    _check_stamps(msg)
    _check_pose(msg)
    h, w = shape
    if (msg.height_px, msg.width_px) != shape:
        raise BadMessage(f"event batch for a {msg.width_px}x{msg.height_px} sensor, tracker is {w}x{h}")
    try:
        ev = msg.events.numpy()
    except ValueError as e:
        raise BadMessage(f"events: {e}") from None
    if ev.dtype != EVENT_DTYPE or ev.ndim != 1:
        raise BadMessage(f"events of dtype {ev.dtype} and shape {ev.shape}, expected 1-D {EVENT_DTYPE}")
    k = msg.intrinsics
    if k is not None and not (np.isfinite([k.fx, k.fy, k.cx, k.cy]).all() and k.fx > 0 and k.fy > 0):
        raise BadMessage(f"intrinsics with focal lengths {k.fx}, {k.fy}")
    if msg.t_end_us <= msg.t_start_us:
        raise BadMessage(f"empty interval ({msg.t_start_us}, {msg.t_end_us}] us")
    if ev.size == 0:
        raise BadMessage("empty event batch")
    bad = (ev["x"] < 0) | (ev["x"] >= w) | (ev["y"] < 0) | (ev["y"] >= h)
    if bad.any():
        raise BadMessage(f"{int(bad.sum())} of {ev.size} events outside the {w}x{h} sensor")
    t = ev["t"]
    if (t[0] <= msg.t_start_us) or (t[-1] > msg.t_end_us) or np.any(np.diff(t) < 0):
        raise BadMessage("event times not sorted inside the batch's interval")
    return ev


RING_TRACK_S = 0.2
"""The EV tracker remembers its own detections this long: longer than a depth frame's age."""


class EvTrackerCore:
    """The spiking tracker on the event stream, stepped on fixed `bin_us` time steps; the box's
    centre is back-projected at the ring distance read from the newest available depth frame."""

    def __init__(self, config: FlightConfig, clock: Clock = Clock.LOCKSTEP, row: Tracker = TRACKER["ev"]):
        from evplanner.tracking.snn import SparseSpikingTracker  # torch: only the EV tracker pays for it

        cam, p = config.camera, config.perception
        self.shape = (cam.height_px, cam.width_px)
        self.tracker = SparseSpikingTracker(cam.width_px, cam.height_px, p.snn)
        self.bin_us = p.snn.bin_us
        self.min_events = p.snn.min_events
        self.mode, self.output = row.mode, row.output
        self.charge = _Charge(config, row, clock)
        self.ring_outer_radius_m = config.scenario.gate.outer_diameter_m / 2
        self.gate = config.scenario.gate
        self.window_px: tuple[np.ndarray, np.ndarray] | None = None
        """With compensation: the current window's kept events (warped), for the ring fit."""
        self.depth = _Images(self.shape, _DepthTrackerModel(config))
        self.ego = p.ego_motion
        self.foreground = ForegroundGate(self.depth.model.tracker, p.ego_motion) if p.ego_motion is not None else None
        self.mount_offset_m = cam.mount_offset_m
        self.k = intrinsics(cam).matrix()
        self.motion: tuple[np.ndarray, np.ndarray] | None = None
        """The camera's (rate, velocity) in its frame at the newest batch, from its odometry."""
        self.static_events = 0
        """Events judged the static scene's and left out (not a drop: they were looked at)."""
        self.ring_track: list[tuple[float, float]] = []
        """(time, gate Y) of this tracker's recent fused detections: how far the ring has moved
        since a depth frame saw it (`ForegroundGate.mask`)."""
        self.pending = np.zeros(0, dtype=EVENT_DTYPE)
        self.bin_start_us: int | None = None
        self.max_age_s = getattr(p, row.max_age_ms_field) * 1e-3
        self.late_batches = 0
        self.tracker.step(np.zeros(0, dtype=EVENT_DTYPE))  # torch's first call is slow: not on the first detection
        self.tracker.reset()

    def counters(self) -> dict[str, int]:
        """This flight's drops in the core (the flight's `dropped`, `tracker_ev.stale_batches`)."""
        return {"stale_batches": self.late_batches}

    def handle(self, msg: DepthFrame | EventBatch) -> Out:
        match msg:
            case DepthFrame():
                img = self.depth.add(msg)
                if self.foreground is not None:
                    h = msg.header
                    self.foreground.see(img, msg.camera_pos_m, msg.camera_quat_xyzw, h.source_stamp_s if h.source_stamp_s is not None else h.stamp_s, h.stamp_s)
                return []
            case EventBatch():
                return self._events(msg)

    def _events(self, msg: EventBatch) -> Out:
        ev = _check_events(msg, self.shape)
        if self.charge.realtime and _realtime_age_s(msg) > self.max_age_s:
            self.late_batches += 1
            self.bin_start_us, self.pending = None, self.pending[:0]
            self.tracker.reset()
            return []
        if self.bin_start_us is not None and msg.t_end_us <= self.bin_start_us:
            raise BadMessage(f"batch ending at {msg.t_end_us} us is older than the tracker's time {self.bin_start_us} us")
        if self.foreground is not None:
            ev = self._compensated(msg, ev)
        if self.bin_start_us is None:
            self.bin_start_us = msg.t_start_us
        self.pending = np.concatenate([self.pending, ev[ev["t"] > self.bin_start_us]])
        out: Out = []
        while self.bin_start_us + self.bin_us <= msg.t_end_us:
            b1 = self.bin_start_us + self.bin_us
            cut = int(np.searchsorted(self.pending["t"], b1, side="right"))
            step_events, self.pending = self.pending[:cut], self.pending[cut:]
            c0, c0_ns = time.perf_counter(), time.time_ns()
            box, _ = self.tracker.step(step_events)
            self.window_px = None
            if box is not None and self.foreground is not None:
                win = np.concatenate(self.tracker.recent)
                self.window_px = (win["x"].astype(float), win["y"].astype(float)) if self.motion is None else \
                    warped_coords(self.tracker.recent, b1 * 1e-6, self.k, *self.motion, self.depth.newest_by(b1 * 1e-6))
                box = trimmed_box(*self.window_px, self.tracker.params.trim_fraction, self.shape)
            det = None if box is None else self._detection(msg, box, b1 * 1e-6, c0, c0_ns)
            if det is not None:
                out.append((self.output, det))
            self.bin_start_us = b1
        if not out and self.charge.realtime:  # alive, no gate: the planner's perception-loss timer hears it
            out.append((self.output, _no_gate(msg, self.mode, self.charge, self.bin_start_us * 1e-6)))
        return out

    def _compensated(self, msg: EventBatch, ev: np.ndarray) -> np.ndarray:
        """The batch's events off the static scene (`ForegroundGate`), and the camera's motion
        for the box's warp; a batch without a pose or odometry, or before any depth frame, is
        passed through as it is."""
        self.motion = None
        if msg.camera_pos_m is None or msg.camera_quat_xyzw is None or msg.intrinsics is None:
            return ev
        if msg.odometry is not None:
            o = msg.odometry
            self.motion = camera_motion(o.gyro_body_rad_s, o.velocity_world_m_s, msg.camera_quat_xyzw, self.mount_offset_m)
        t_s = msg.t_end_us * 1e-6
        newest = self.foreground.newest(t_s)
        moved_y_m, known_s = 0.0, None
        track = [(t, y) for t, y in self.ring_track if newest is not None and t >= newest[0] - self.bin_us * 1e-6]
        if len(track) >= 2 and track[0][0] <= newest[0]:
            ts, ys = np.array(track).T
            moved_y_m, known_s = float(ys[-1] - np.interp(newest[0], ts, ys)), float(ts[-1])
        mask = self.foreground.mask(msg.camera_pos_m, msg.camera_quat_xyzw, t_s, moved_y_m, known_s)
        if mask is None:
            return ev
        kept = ev[mask[ev["y"], ev["x"]]]
        self.static_events += ev.size - kept.size
        return kept

    def _fitted(self, msg: EventBatch, t_s: float) -> np.ndarray | None:
        """With compensation: the ring's centre from the window's (warped) events carried to the
        ring's plane, which the newest depth frame's ring points place (`ForegroundGate`: the
        plane does not move), and a circle of the ring's radius fitted
        there (`fit_ring_on_plane`): right for a cut ring and a pitched camera, where the box's
        centre is not. None without a plane or a clean fit (no position: the planner ignores it).
        The plane comes from the newest depth frame available at the detection's time `t_s`."""
        k, g = msg.intrinsics, self.gate
        newest = self.foreground.newest(t_s)
        if newest is None or len(newest[1]) < self.depth.model.min_pixels:
            return None
        plane = ring_plane_x(newest[1], msg.camera_pos_m, g.tube_radius_m)
        return fit_ring_on_plane(*self.window_px, plane, k, msg.camera_pos_m, msg.camera_quat_xyzw, g.major_radius_m,
                                 self.depth.model.tracker.params.max_fit_rms_m, self.ego.min_arc_deg)

    def _too_close(self, position_m, msg: EventBatch) -> bool:
        """The box fusion (the tracker without compensation): the ring is nearer than its own
        diameter fits the image's shorter side (1.6 m here), so the box bounds only an arc and
        the centre read off it is a guess (errors of 1.5 m were seen). No gate: the planner keeps
        its last estimate. (The paper's hovers start at 2 m or more and never come this close.)"""
        k = msg.intrinsics
        z = float((quat_to_matrix(msg.camera_quat_xyzw).T @ (np.asarray(position_m) - np.asarray(msg.camera_pos_m)))[2])
        return 2 * self.ring_outer_radius_m * k.fy > min(self.shape) * max(z, 1e-6)

    def _detection(self, msg: EventBatch, box, t_s: float, c0: float, c0_ns: int) -> Detection | None:
        pos, centre = None, box.centre_px
        depth = self.depth.newest_by(t_s)
        posed = msg.intrinsics is not None and msg.camera_pos_m is not None and msg.camera_quat_xyzw is not None
        if self.window_px is not None and posed:
            p = self._fitted(msg, t_s)
            if p is not None:
                pos = tuple(float(x) for x in p)
                in_cam = quat_to_matrix(msg.camera_quat_xyzw).T @ (p - np.asarray(msg.camera_pos_m))
                centre = msg.intrinsics.project(in_cam[None])[0] if in_cam[2] > 0 else centre
        elif depth is not None and posed:
            fused = fuse_depth(box, depth, msg.intrinsics, msg.camera_pos_m, msg.camera_quat_xyzw, self.ring_outer_radius_m)
            if fused is not None:
                centre, p = fused
                if self._too_close(p, msg):
                    return None
                pos = tuple(float(x) for x in p)
        if pos is not None:
            self.ring_track = [*[(t, y) for t, y in self.ring_track if t > t_s - RING_TRACK_S], (t_s, pos[1])]
        compute_s = time.perf_counter() - c0
        n = sum(r.size for r in self.tracker.recent)
        stages = _tracker_stages(msg, c0_ns, compute_s, sensor_s=msg.header.stamp_s - t_s)
        return Detection(
            header=_derived(msg, self.charge.available_s(msg, stages, t_s), t_s), tracker=self.mode, box=box, centre_px=tuple(float(c) for c in centre),
            position_m=pos, gate_y_m=None if pos is None else pos[1], confidence=n / (n + self.min_events), compute_time_s=compute_s,
            stages=stages, latency_mode=self.charge.mode,
        )


def _no_gate(msg, tracker: str, charge, t_s: float) -> Detection:
    """Realtime: "processed this input, found no gate" (no box), so that a tracker that is alive
    but sees no gate is not taken for a lost one."""
    return Detection(header=_derived(msg, t_s + _realtime_age_s(msg) + charge.hop_s, t_s), tracker=tracker, latency_mode=charge.mode)


class ImageTrackerCore:
    """A gate tracker on one image stream. Its row's model (`Tracker.model`) says which field of
    the message holds the image and its dtype (`image_field`, `dtype`, `to_image`), finds the ring
    (`detect(image, camera position, camera quaternion)`: a box, centre and 3-D position, or None)
    and scores it (`confidence`)."""

    def __init__(self, config: FlightConfig, clock: Clock, row: Tracker):
        k = intrinsics(config.camera)
        self.model = load(row.model)(config)
        self.frames = _Images((k.height_px, k.width_px), self.model, keep=1)
        self.mode, self.output = row.mode, row.output
        self.max_age_s = getattr(config.perception, row.max_age_ms_field) * 1e-3
        self.stale_frames = 0
        self.charge = _Charge(config, row, clock)

    def counters(self) -> dict[str, int]:
        """This flight's drops in the core (the flight's `dropped`, `tracker_<mode>.stale_frames`)."""
        return {"stale_frames": self.stale_frames}

    def handle(self, msg) -> Out:
        c0, c0_ns = time.perf_counter(), time.time_ns()
        if self.charge.realtime and _realtime_age_s(msg) > self.max_age_s:
            self.stale_frames += 1  # realtime: skipped, the tracker stays current (as the EV tracker's batches)
            return []
        img = self.frames.add(msg)
        det = self.model.detect(img, msg.camera_pos_m, msg.camera_quat_xyzw)
        compute_s = time.perf_counter() - c0
        if det is None:
            return [(self.output, _no_gate(msg, self.mode, self.charge, msg.header.source_stamp_s))] if self.charge.realtime else []
        h = msg.header
        stages = _tracker_stages(msg, c0_ns, compute_s, sensor_s=msg.stages.sensor_s)
        return [(self.output, Detection(
            header=_derived(msg, self.charge.available_s(msg, stages, h.source_stamp_s), h.source_stamp_s), tracker=self.mode, box=det.box,
            centre_px=tuple(float(c) for c in det.centre_px), position_m=det.position_m, gate_y_m=det.position_m[1],
            confidence=self.model.confidence(det), compute_time_s=compute_s, stages=stages, latency_mode=self.charge.mode,
        ))]
