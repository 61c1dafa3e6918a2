"""`evplanner export --foxglove`: a recording rewritten in Foxglove's well-known schemas, so that
Foxglove opens it with images, 3-D and plots (it cannot decode our msgpack channels).

The schemas and their protobuf encoding come from the `foxglove-sdk` package (never written by
hand here); scalars go out as JSON channels (JSON Schema from msgspec Structs) for the Plot panel.

Times: every exported message keeps the log time of the source message it came from, so the
timeline is the recording's. The `timestamp` fields carry the time the data refers to (a frame's
render, a depth image's capture, the camera frame a detection's box belongs to) as sim time placed
on that timeline: per flight, `offset + stamp_s`, the offset being log time - stamp of the flight's
first sim message (state or frame). In lockstep, where the recorder logs at sim time, that is the
log time itself; in realtime it is the sim clock started at the recorder's wall clock. An image and
the annotations of its frame always carry the same timestamp.

Frames: `world` (z up, metres), `drone` (body, from `sim/state`), `camera` (OpenCV optical: x right,
y down, z forward, from `sim/frame`), `ring` (the gate's centre; the ring entity is locked to it).
Pixel coordinates in annotations have their origin at the top-left corner of the image (Foxglove's
convention), so a pixel-index box [u_min, u_max] outlines [u_min, u_max + 1].
"""

from __future__ import annotations

import bisect
import math
import re
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
from foxglove import Channel, Context, open_mcap
from foxglove import channels as fch
from foxglove import messages as fm

from evplanner.dataflow.convert import path_from_msg
from evplanner.errors import BadMessage
from evplanner.io.recording import check_mcap, read_messages, stream_suffix
from evplanner.messages import CameraFrame, DepthFrame, Detection, EventBatch, IntensityFrame, Outcome, Reset, RotorCommand, SimState, Trajectory
from evplanner.safepath import atomic_output, check_output
from evplanner.trackers import ORACLE, ORACLE_COLOUR_RGB, TRACKER, TRACKER_ROWS
from evplanner.world.camera import Box, Intrinsics
from evplanner.world.gate import GateParams

TOPICS = {
    "image": "/camera/image",
    "depth": "/camera/depth",
    "frame_camera": "/camera/frame_camera",
    "calibration": "/camera/calibration",
    "tf": "/tf",
    "truth_box": "/camera/annotations/truth",
    "events": "/camera/annotations/events",
    "ring": "/scene/ring",
    "drone": "/scene/drone",
    "planned_path": "/scene/planned_path",
    "flown_path": "/scene/flown_path",
    "state": "/plot/state",
    "rotors": "/plot/rotors",
    "events_plot": "/plot/events",
    "trajectory": "/plot/trajectory",
    "outcome": "/outcome",
    "log": "/log",
}
"""Fixed topic names (not the run's keys), so that one Foxglove layout fits every export.
Per tracker: `/camera/annotations/<tracker>` (boxes), `/scene/detection/<tracker>` (the 3-D
position) and `/plot/detection/<tracker>`: one topic per tracker keeps each in log-time order."""

FLOWN_PATH_EVERY = 12
"""A flown-path update every this many states (20 Hz at the 240 Hz control rate)."""
DETECTION_LIFETIME_S = 0.25
FRAME_SNAP_S = 5e-4
"""A detection's frame is the recorded camera frame within this of the time it names."""

_TRACKER_RGB = {t.mode: t.colour_rgb for t in TRACKER_ROWS} | {ORACLE: ORACLE_COLOUR_RGB}
_TRUTH_RGB, _RING_RGB, _FLOWN_RGB, _PLANNED_RGB = (0, 255, 0), (200, 60, 20), (30, 120, 250), (250, 200, 30)
_DRONE_SIZE_M = (0.38, 0.42, 0.06)
_SAFE_NAME = re.compile(r"^[a-z0-9_]{1,32}$")


# The JSON channels' payloads: one Struct each, so the JSON Schema and the encoding come from one place.


class StatePlot(msgspec.Struct, kw_only=True):
    stamp_s: float
    flight: int
    phase: str
    energy_j: float
    power_w: float
    rotor_speed_rad_s: list[float]
    speed_m_s: float
    drone_x_m: float
    drone_y_m: float
    drone_z_m: float
    gate_y_m: float
    gate_vy_m_s: float


class RotorPlot(msgspec.Struct, kw_only=True):
    stamp_s: float
    flight: int
    omega_cmd_rad_s: list[float]
    saturated: bool
    trajectory_seq: int


class DetectionPlot(msgspec.Struct, kw_only=True):
    stamp_s: float
    source_stamp_s: float
    flight: int
    tracker: str
    latency_ms: float
    """Detection age when available: stamp - source stamp (what the planner sees)."""
    compute_ms: float
    sensor_ms: float
    confidence: float
    gate_y_m: float | None = None
    centre_u_px: float | None = None
    centre_v_px: float | None = None


class EventsPlot(msgspec.Struct, kw_only=True):
    stamp_s: float
    flight: int
    events: int
    on_events: int
    window_ms: float


class TrajectoryPlot(msgspec.Struct, kw_only=True):
    stamp_s: float
    flight: int
    tracker: str
    t_traj_s: float
    t_traj_nominal_s: float
    t_traj_lengthened: bool
    max_rotor_thrust_fraction: float
    detections_used: int
    detection_latency_ms_p50: float | None = None
    detection_latency_ms_p99: float | None = None
    v_pred_m_s: float | None = None
    velocity_fallback: bool = False
    gate_point_y_m: float


def json_channel_schema(struct_type: type) -> dict:
    """msgspec's JSON Schema with the Struct at the top (Foxglove wants `type: object` there)."""
    s = msgspec.json.schema(struct_type)
    defs = s.pop("$defs", {})
    body = defs.get(struct_type.__name__, s) if "$ref" in s else s
    return {**body, "title": f"evplanner.{struct_type.__name__}", **({"$defs": defs} if defs else {})}


def _ts(ns: int) -> fm.Timestamp:
    sec, nsec = divmod(max(int(ns), 0), 1_000_000_000)
    return fm.Timestamp(sec, nsec)


def _color(rgb, a: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)


def _v3(p) -> fm.Vector3:
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(p=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=_v3(p), orientation=fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _transform(ts: fm.Timestamp, child: str, p, q=(0.0, 0.0, 0.0, 1.0)) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=child, translation=_v3(p),
                             rotation=fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def box_outline_px(box: Box) -> list[tuple[float, float]]:
    """The corners of the pixels a pixel-index box covers, in Foxglove's corner-origin coordinates."""
    u0, v0, u1, v1 = float(box.u_min), float(box.v_min), float(box.u_max) + 1.0, float(box.v_max) + 1.0
    return [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]


def _box_annotations(ts: fm.Timestamp, box: Box, rgb, label: str) -> fm.ImageAnnotations:
    corners = box_outline_px(box)
    outline = fm.PointsAnnotation(timestamp=ts, type=fm.PointsAnnotationType.LineLoop, points=[fm.Point2(x=u, y=v) for u, v in corners],
                                  outline_color=_color(rgb), thickness=2.0)
    text = fm.TextAnnotation(timestamp=ts, position=fm.Point2(x=corners[0][0], y=max(corners[0][1] - 2.0, 0.0)), text=label, font_size=12.0,
                             text_color=_color(rgb), background_color=_color((0, 0, 0), 0.5))
    return fm.ImageAnnotations(timestamp=ts, points=[outline], texts=[text])


def _calibration(ts: fm.Timestamp, k: Intrinsics) -> fm.CameraCalibration:
    """Pinhole, no distortion; our intrinsics are pixel-index (OpenCV/ROS) ones, which K expects."""
    return fm.CameraCalibration(
        timestamp=ts, frame_id="camera", width=int(k.width_px), height=int(k.height_px), distortion_model="plumb_bob", D=[0.0] * 5,
        K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0], R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def _image(ts: fm.Timestamp, a: np.ndarray, encoding: str) -> fm.RawImage:
    if a.ndim != 2 or a.size == 0:
        raise BadMessage(f"image of shape {a.shape}: expected a non-empty HxW array")
    a = np.ascontiguousarray(a)
    return fm.RawImage(timestamp=ts, frame_id="camera", width=a.shape[1], height=a.shape[0], encoding=encoding, step=a.shape[1] * a.itemsize,
                       data=a.tobytes())


class _Exporter:
    """Turns decoded messages into Foxglove messages, keeping the per-flight state the 3-D scene
    needs (time offsets, frame stamps, gate geometry, the flown path)."""

    def __init__(self, ctx: Context):
        self.ctx = ctx
        self.counts: Counter[str] = Counter()
        self._channels: dict[str, object] = {}
        self._offset_ns: dict[int, int] = {}
        self._frames_s: dict[int, list[float]] = {}
        self._gate: dict[int, GateParams] = {}
        self._static_sent: set[int] = set()
        self._flown: dict[int, list[tuple[float, float, float]]] = {}
        self.handlers = {
            "sim/state": self.state, "sim/frame": self.frame, "sensor/depth": self.depth, "sensor/events": self.events, "sensor/intensity": self.frame_camera,
            **{t.output: self.detection for t in TRACKER_ROWS}, "plan/trajectory": self.trajectory, "control/rotors": self.rotors, "sim/outcome": self.outcome,
            "ctl/reset": self.reset,
        }
        """Per stream suffix; the others (acks, recorder status) have nothing to show and are not decoded."""

    # --- writing

    def write(self, out: list[tuple[str, object, int]]) -> None:
        for topic, msg, log_time_ns in out:
            ch = self._channels.get(topic)
            if ch is None:
                ch = self._channels[topic] = self._new_channel(topic, msg)
            ch.log(msgspec.json.encode(msg) if isinstance(msg, msgspec.Struct) else msg, log_time=log_time_ns)
            self.counts[topic] += 1

    def _new_channel(self, topic: str, msg):
        if isinstance(msg, msgspec.Struct):
            return Channel(topic, schema=json_channel_schema(type(msg)), context=self.ctx)
        return getattr(fch, f"{type(msg).__name__}Channel")(topic, context=self.ctx)

    # --- time

    def _anchor(self, flight: int, stamp_s: float, log_time_ns: int) -> None:
        self._offset_ns.setdefault(flight, log_time_ns - round(stamp_s * 1e9))

    def _at(self, flight: int, stamp_s: float, log_time_ns: int) -> fm.Timestamp:
        off = self._offset_ns.get(flight, log_time_ns - round(stamp_s * 1e9))
        return _ts(off + round(stamp_s * 1e9))

    def _frame_stamp_s(self, flight: int, t_s: float) -> float:
        """The recorded camera frame's stamp nearest `t_s` (itself where none is that near)."""
        frames = self._frames_s.get(flight, [])
        i = bisect.bisect_left(frames, t_s)
        near = [frames[j] for j in (i - 1, i) if 0 <= j < len(frames)]
        best = min(near, key=lambda s: abs(s - t_s), default=None)
        return best if best is not None and abs(best - t_s) <= FRAME_SNAP_S else t_s

    # --- the static scene of a flight

    def _statics(self, flight: int, log_time_ns: int) -> list:
        if flight in self._static_sent:
            return []
        self._static_sent.add(flight)
        g = self._gate.setdefault(flight, GateParams())
        ts = self._at(flight, 0.0, log_time_ns)
        th = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
        circle = [fm.Point3(x=0.0, y=float(g.major_radius_m * math.cos(a)), z=float(g.major_radius_m * math.sin(a))) for a in th]
        ring = fm.SceneEntity(timestamp=ts, frame_id="ring", id="ring", frame_locked=True, lines=[fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineLoop, pose=_pose(), thickness=g.tube_diameter_m, scale_invariant=False, points=circle,
            color=_color(_RING_RGB))], metadata=[fm.KeyValuePair(key="outer_diameter_m", value=repr(g.outer_diameter_m))])
        body = fm.SceneEntity(timestamp=ts, frame_id="drone", id="drone", frame_locked=True,
                              cubes=[fm.CubePrimitive(pose=_pose(), size=_v3(_DRONE_SIZE_M), color=_color((30, 30, 30), 0.9))])
        return [(TOPICS["ring"], fm.SceneUpdate(entities=[ring]), log_time_ns), (TOPICS["drone"], fm.SceneUpdate(entities=[body]), log_time_ns)]

    def _flown_path(self, flight: int, log_time_ns: int) -> list:
        pts = self._flown.get(flight, [])
        if len(pts) < 2:
            return []
        ts = self._at(flight, 0.0, log_time_ns)
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.02, scale_invariant=False,
                                points=[fm.Point3(x=p[0], y=p[1], z=p[2]) for p in pts], color=_color(_FLOWN_RGB))
        return [(TOPICS["flown_path"], fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=ts, frame_id="world", id="flown_path", lines=[line])]), log_time_ns)]

    # --- one handler per stream type; each returns (topic, message, log time) triples

    def reset(self, m: Reset, t: int) -> list:
        flight = m.header.seq  # not a time anchor: in realtime the sim starts a little after it
        self._gate[flight] = m.flown.gate
        self._static_sent.discard(flight)  # this reset's gate, even if a state came first
        self._flown[flight] = []
        sc = m.flown
        text = (f"flight {flight}: tracker {m.config.tracker}, seed {m.config.seed}, depth {sc.depth_m:g} m, drone y {sc.drone_y_m:g} m, "
                f"gate y {sc.gate_y_m:g} m dir {sc.gate_direction:+d} at {sc.gate_speed_m_s:g} m/s, clock {m.clock}")
        log = fm.Log(timestamp=self._at(flight, m.header.stamp_s, t), level=fm.LogLevel.Info, message=text, name="reset")
        return [*self._statics(flight, t), (TOPICS["log"], log, t)]

    def state(self, m: SimState, t: int) -> list:
        h, d = m.header, m.drone
        if len(d.pos_m) != 3 or len(d.quat_xyzw) != 4:
            raise BadMessage("drone pose of the wrong size")
        self._anchor(h.flight, h.stamp_s, t)
        ts = self._at(h.flight, h.stamp_s, t)
        g = self._gate.get(h.flight, GateParams())
        out = self._statics(h.flight, t)
        out += [
            (TOPICS["tf"], _transform(ts, "drone", d.pos_m, d.quat_xyzw), t),
            (TOPICS["tf"], _transform(ts, "ring", (g.plane_x_m, m.gate_y_m, g.centre_z_m)), t),
            (TOPICS["state"], StatePlot(
                stamp_s=h.stamp_s, flight=h.flight, phase=m.phase, energy_j=m.energy_j, power_w=m.power_w, rotor_speed_rad_s=list(d.rotor_speed_rad_s),
                speed_m_s=float(np.linalg.norm(d.vel_m_s)), drone_x_m=d.pos_m[0], drone_y_m=d.pos_m[1], drone_z_m=d.pos_m[2], gate_y_m=m.gate_y_m,
                gate_vy_m_s=m.gate_vy_m_s), t),
        ]
        path = self._flown.setdefault(h.flight, [])
        path.append(tuple(float(x) for x in d.pos_m))
        if len(path) % FLOWN_PATH_EVERY == 0 or m.phase == "done":
            out += self._flown_path(h.flight, t)
        return out

    def frame(self, m: CameraFrame, t: int) -> list:
        h = m.header
        img = m.intensity.numpy() if m.intensity is not None else None
        if img is not None and img.dtype != np.uint8:  # an old recording's float image, I in 0..1
            img = (np.clip(img, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
        self._anchor(h.flight, h.stamp_s, t)
        bisect.insort(self._frames_s.setdefault(h.flight, []), h.stamp_s)
        ts = self._at(h.flight, h.stamp_s, t)
        out = [(TOPICS["tf"], _transform(ts, "camera", m.camera_pos_m, m.camera_quat_xyzw), t)]
        if img is not None:
            out += [(TOPICS["image"], _image(ts, img, "mono8"), t), (TOPICS["calibration"], _calibration(ts, m.intrinsics), t)]
        if m.gate_box is not None:
            out.append((TOPICS["truth_box"], _box_annotations(ts, m.gate_box, _TRUTH_RGB, "truth"), t))
        return out

    def depth(self, m: DepthFrame, t: int) -> list:
        """At its capture time (the camera frame it was taken from), logged when it was available."""
        h = m.header
        mm = m.depth_mm.numpy()
        if mm.dtype.kind != "u" or mm.dtype.itemsize != 2:
            raise BadMessage(f"depth image of dtype {mm.dtype}: expected uint16 millimetres")
        ts = self._at(h.flight, h.source_stamp_s if h.source_stamp_s is not None else h.stamp_s, t)
        return [(TOPICS["depth"], _image(ts, mm.astype("<u2", copy=False), "16UC1"), t), (TOPICS["calibration"], _calibration(ts, m.intrinsics), t)]

    def frame_camera(self, m: IntensityFrame, t: int) -> list:
        """The frame camera's 8-bit image (with its read noise), at the start of its exposure,
        logged when it reached the host."""
        h = m.header
        img = m.image_u8.numpy()
        if img.dtype != np.uint8:
            raise BadMessage(f"frame camera image of dtype {img.dtype}: expected uint8 intensity")
        ts = self._at(h.flight, h.source_stamp_s if h.source_stamp_s is not None else h.stamp_s, t)
        return [(TOPICS["frame_camera"], _image(ts, img, "mono8"), t)]

    def events(self, m: EventBatch, t: int) -> list:
        """ON events green, OFF red, over the frame that carried them (the batch's stamp)."""
        ev = m.events.numpy()
        if ev.dtype.names is None or not {"x", "y", "p"} <= set(ev.dtype.names):
            raise BadMessage(f"events of dtype {ev.dtype}: expected x, y, t, p")
        h = m.header
        ts = self._at(h.flight, self._frame_stamp_s(h.flight, h.stamp_s), t)
        on = ev["p"].astype(bool)
        groups = []
        for sel, rgb in ((on, (40, 220, 40)), (~on, (230, 40, 40))):
            xs, ys = ev["x"][sel].astype(float) + 0.5, ev["y"][sel].astype(float) + 0.5
            if xs.size:
                groups.append(fm.PointsAnnotation(timestamp=ts, type=fm.PointsAnnotationType.Points, points=[fm.Point2(x=x, y=y) for x, y in zip(xs, ys)],
                                                  outline_color=_color(rgb), thickness=1.0))
        return [
            (TOPICS["events"], fm.ImageAnnotations(timestamp=ts, points=groups), t),
            (TOPICS["events_plot"], EventsPlot(stamp_s=h.stamp_s, flight=h.flight, events=int(ev.size), on_events=int(on.sum()),
                                               window_ms=(m.t_end_us - m.t_start_us) * 1e-3), t),
        ]

    def detection(self, m: Detection, t: int) -> list:
        """Its box on the camera frame it came from: the depth frame's capture; for events, the
        frame whose emulation delivered the step's last events (source + the sensor stage)."""
        h = m.header
        name = m.tracker if _SAFE_NAME.match(m.tracker) else "other"
        src = h.source_stamp_s if h.source_stamp_s is not None else h.stamp_s
        row = TRACKER.get(m.tracker)
        frame_s = self._frame_stamp_s(h.flight, src + (m.stages.sensor_s if row is not None and row.frame_after_source else 0.0))
        rgb = _TRACKER_RGB.get(m.tracker, (255, 255, 255))
        out = []
        if m.box is not None:
            label = f"{m.tracker} {m.confidence:.2f}"
            out.append((f"/camera/annotations/{name}", _box_annotations(self._at(h.flight, frame_s, t), m.box, rgb, label), t))
        if m.position_m is not None:
            ts = self._at(h.flight, src, t)
            sphere = fm.SpherePrimitive(pose=_pose(m.position_m), size=_v3((0.12, 0.12, 0.12)), color=_color(rgb))
            ent = fm.SceneEntity(timestamp=ts, frame_id="world", id=f"detection_{name}", lifetime=fm.Duration.from_secs(DETECTION_LIFETIME_S), spheres=[sphere])
            out.append((f"/scene/detection/{name}", fm.SceneUpdate(entities=[ent]), t))
        centre = m.centre_px or (None, None)
        out.append((f"/plot/detection/{name}", DetectionPlot(
            stamp_s=h.stamp_s, source_stamp_s=src, flight=h.flight, tracker=m.tracker, latency_ms=(h.stamp_s - src) * 1e3,
            compute_ms=m.compute_time_s * 1e3, sensor_ms=m.stages.sensor_s * 1e3, confidence=m.confidence, gate_y_m=m.gate_y_m,
            centre_u_px=centre[0], centre_v_px=centre[1]), t))
        return out

    def trajectory(self, m: Trajectory, t: int) -> list:
        h = m.header
        path = path_from_msg(m)
        pts = path.sample(np.linspace(path.t0_s, path.t_end_s, 100))
        if not np.all(np.isfinite(pts)):
            raise BadMessage("trajectory with non-finite samples")
        ts = self._at(h.flight, h.stamp_s, t)
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.03, points=[fm.Point3(x=p[0], y=p[1], z=p[2]) for p in pts.tolist()],
                                color=_color(_PLANNED_RGB))
        gate_point = fm.SpherePrimitive(pose=_pose(m.gate_point_m), size=_v3((0.1, 0.1, 0.1)), color=_color(_PLANNED_RGB))
        ent = fm.SceneEntity(timestamp=ts, frame_id="world", id="planned_path", lines=[line], spheres=[gate_point])
        return [
            (TOPICS["planned_path"], fm.SceneUpdate(entities=[ent]), t),
            (TOPICS["trajectory"], TrajectoryPlot(
                stamp_s=h.stamp_s, flight=h.flight, tracker=m.tracker, t_traj_s=m.t_traj_s, t_traj_nominal_s=m.t_traj_nominal_s,
                t_traj_lengthened=m.t_traj_lengthened, max_rotor_thrust_fraction=m.max_rotor_thrust_fraction, detections_used=m.detections_used,
                detection_latency_ms_p50=m.detection_latency_ms_p50, detection_latency_ms_p99=m.detection_latency_ms_p99, v_pred_m_s=m.v_pred_m_s,
                velocity_fallback=m.velocity_fallback, gate_point_y_m=m.gate_point_m[1]), t),
        ]

    def rotors(self, m: RotorCommand, t: int) -> list:
        h = m.header
        return [(TOPICS["rotors"], RotorPlot(stamp_s=h.stamp_s, flight=h.flight, omega_cmd_rad_s=list(m.omega_cmd_rad_s), saturated=m.saturated,
                                             trajectory_seq=m.trajectory_seq), t)]

    def outcome(self, m: Outcome, t: int) -> list:
        h, r = m.header, m.result
        if m.aborted or r is None:
            text, level = f"flight {h.flight} aborted: {m.reason}", fm.LogLevel.Error
        else:
            text = f"flight {h.flight} {'success' if r.success else 'failure'}: energy {r.energy_j:.1f} J, t_traj {r.t_traj_s} s"
            level = fm.LogLevel.Info if r.success else fm.LogLevel.Warning
        log = fm.Log(timestamp=self._at(h.flight, h.stamp_s, t), level=level, message=text, name="outcome")
        return [*self._flown_path(h.flight, t), (TOPICS["outcome"], m, t), (TOPICS["log"], log, t)]


def _source_summary(path: Path) -> tuple[int | None, list[tuple[str, dict[str, str]]]]:
    """(message count, metadata records) from the summary; (None, []) for a file without one."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                return None, []
            meta = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
            return (summary.statistics.message_count if summary.statistics else None), meta
    except Exception:  # a truncated file: its messages are still read sequentially
        return None, []


def export_foxglove(src: str | Path, dst: str | Path, progress: bool = False, force: bool = False) -> dict:
    """Write `dst`, a Foxglove-readable copy of the recording `src` (see the module's docstring).
    Messages that do not decode, or whose content is unusable, are skipped and counted (`bad`);
    streams with nothing to show (acks, recorder status) are counted in `unused`. Refuses to write
    over `src`, and over an existing file unless `force`; `dst` appears only once complete."""
    src, dst = Path(src), Path(dst)
    check_mcap(src)
    check_output(dst, src, force=force)
    from tqdm import tqdm

    total, metadata = _source_summary(src)
    bad: Counter[str] = Counter()
    unused: Counter[str] = Counter()
    read = 0
    ctx = Context()  # our own: channels of an earlier export in this process stay out of this file
    with atomic_output(dst) as tmp, open_mcap(tmp, context=ctx) as writer:
        for name, data in metadata:
            if data:
                writer.write_metadata(name, data)
        ex = _Exporter(ctx)
        with tqdm(total=total, desc="export foxglove", unit="msg", disable=not progress) as bar:
            for rec in read_messages(src, tolerate_truncation=True):
                read += 1
                bar.update()
                suffix = stream_suffix(rec.topic)
                handler = ex.handlers.get(suffix)
                if handler is None:
                    unused[suffix or "unknown"] += 1
                    continue
                try:
                    out = handler(rec.decoded(), rec.log_time_ns)
                except (msgspec.DecodeError, msgspec.ValidationError, BadMessage, ValueError, TypeError, IndexError):
                    bad[suffix] += 1
                    continue
                ex.write(out)
        writer.write_metadata("foxglove_export", {"source": str(src), "source_messages": str(read), "bad": str(sum(bad.values())),
                                                  "times": "log_time: the source's; timestamp: sim time on the source's log timeline"})
    return {
        "source": str(src),
        "output": str(dst),
        "complete": total is not None,
        "source_messages": read,
        "messages": sum(ex.counts.values()),
        "channels": dict(sorted(ex.counts.items())),
        "bad": sum(bad.values()),
        "bad_by_stream": dict(sorted(bad.items())),
        "unused": dict(sorted(unused.items())),
    }
