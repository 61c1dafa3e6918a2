"""The Rerun mirror: drone and ring in 3-D, the camera image with the events and both trackers'
boxes over it, EV vs Depth detection latency and gate estimates as plots, rotor speeds and
energy, on the sim-time timeline (and a `flight` sequence, for runs of several flights). Fed live
by the `viewer` service or from an MCAP file (`mcap_to_rrd`)."""

from __future__ import annotations

import numpy as np

from evplanner.messages import CameraFrame, Detection, EventBatch, Outcome, SimState, Trajectory
from evplanner.dataflow.convert import path_from_msg
from evplanner.world.gate import GateParams, torus_points

TIMELINE = "sim_time"
_TRACKER_COLORS = {"ev": [40, 140, 255], "depth": [255, 60, 220], "oracle": [0, 255, 0]}


class _Every:
    """Whether a stream is due at sim time `t` at `rate_hz` (None: always); a flight's restart of
    sim time starts it again."""

    def __init__(self, rate_hz: float | None):
        self.period_s = 1.0 / rate_hz if rate_hz else 0.0
        self.last_s: float | None = None

    def __call__(self, t_s: float) -> bool:
        if self.last_s is not None and self.last_s <= t_s < self.last_s + self.period_s - 1e-9:
            return False
        self.last_s = t_s
        return True


class RerunMirror:
    """`rate_hz` caps how often states, images and event overlays are logged (the live viewer's
    default, so that it does not take the CPU the flight needs); detections, trajectories and
    outcomes are always logged. None logs everything (converting a recording)."""

    def __init__(self, recording, gate: GateParams = GateParams(), rate_hz: float | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.gate = gate
        self._state_due, self._frame_due, self._events_due = _Every(rate_hz), _Every(rate_hz), _Every(rate_hz)
        self._events: list[np.ndarray] = []
        self._path: list[list[float]] = []
        ring = torus_points(gate, n_major=64, n_minor=6)
        self.rec.log("world/ring/shape", rr.Points3D(ring, radii=0.02, colors=[[200, 60, 20]]), static=True)
        self.rec.log("world/ground", rr.Boxes3D(centers=[[0, 0, -0.005]], half_sizes=[[8, 4, 0.005]], colors=[[90, 90, 90]]), static=True)
        self.rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[0.19, 0.21, 0.03]], colors=[[30, 30, 30]]), static=True)

    def _time(self, stamp_s: float, flight: int | None = None) -> None:
        self.rec.set_time(TIMELINE, duration=stamp_s)
        if flight is not None:
            self.rec.set_time("flight", sequence=flight)

    def on_state(self, m: SimState) -> None:
        rr = self.rr
        if not self._state_due(m.header.stamp_s):
            return
        self._time(m.header.stamp_s, m.header.flight)
        d = m.drone
        self.rec.log("world/drone", rr.Transform3D(translation=d.pos_m, quaternion=d.quat_xyzw))
        self.rec.log("world/ring", rr.Transform3D(translation=[self.gate.plane_x_m, m.gate_y_m, self.gate.centre_z_m]))
        self._path.append(list(d.pos_m))
        if len(self._path) % 12 == 0:
            self.rec.log("world/flown_path", rr.LineStrips3D([self._path], colors=[[30, 120, 250]]))
        for i, w in enumerate(d.rotor_speed_rad_s):
            self.rec.log(f"plots/rotor_speed_rad_s/{i}", rr.Scalars(w))
        self.rec.log("plots/power_w", rr.Scalars(m.power_w))
        self.rec.log("plots/energy_j", rr.Scalars(m.energy_j))
        self.rec.log("plots/gate_y_m/truth", rr.Scalars(m.gate_y_m))

    def on_events(self, m: EventBatch) -> None:
        """The events since the last overlay over the image: ON green, OFF red."""
        rr = self.rr
        t = m.header.source_stamp_s if m.header.source_stamp_s is not None else m.header.stamp_s
        self._events.append(m.events.numpy())
        if not self._events_due(t):
            return
        self._time(t, m.header.flight)
        ev, self._events = np.concatenate(self._events), []
        colors = np.where(ev["p"][:, None], np.array([[40, 220, 40]], np.uint8), np.array([[230, 40, 40]], np.uint8))
        self.rec.log("camera/image/events", rr.Points2D(np.column_stack([ev["x"], ev["y"]]).astype(np.float32) + 0.5, colors=colors, radii=0.5))
        self.rec.log("plots/event_rate_per_batch", rr.Scalars(float(ev.size)))

    def on_detection(self, m: Detection) -> None:
        """Logged at the time of its data; its latency and gate estimate go to per-tracker plots."""
        rr = self.rr
        src = m.header.source_stamp_s if m.header.source_stamp_s is not None else m.header.stamp_s
        self._time(src, m.header.flight)
        color = _TRACKER_COLORS.get(m.tracker, [255, 255, 255])
        if m.box is not None:
            b = m.box
            self.rec.log(f"camera/image/detection/{m.tracker}", rr.Boxes2D(
                mins=[[b.u_min, b.v_min]], sizes=[[b.u_max - b.u_min, b.v_max - b.v_min]], colors=[color], labels=[m.tracker],
            ))
        self.rec.log(f"plots/detection_latency_ms/{m.tracker}", rr.Scalars((m.header.stamp_s - src) * 1e3))
        self.rec.log(f"plots/tracker_compute_ms/{m.tracker}", rr.Scalars(m.compute_time_s * 1e3))
        if m.gate_y_m is not None:
            self.rec.log(f"plots/gate_y_m/{m.tracker}", rr.Scalars(m.gate_y_m))
        if m.position_m is not None:
            self.rec.log(f"world/detection/{m.tracker}", rr.Points3D([m.position_m], radii=0.06, colors=[color]))

    def on_frame(self, m: CameraFrame) -> None:
        rr = self.rr
        if not self._frame_due(m.header.stamp_s):
            return
        self._time(m.header.stamp_s)
        k = m.intrinsics
        self.rec.log("camera", rr.Transform3D(translation=m.camera_pos_m, quaternion=m.camera_quat_xyzw))
        self.rec.log("camera/image", rr.Pinhole(focal_length=[k.fx, k.fy], principal_point=[k.cx + 0.5, k.cy + 0.5], resolution=[k.width_px, k.height_px]))
        if m.intensity is not None:
            img = m.intensity.numpy()
            self.rec.log("camera/image/intensity", rr.Image(img if img.dtype == np.uint8 else (np.clip(img, 0, 1) * 255).astype(np.uint8)))
        if m.depth_m is not None:
            self.rec.log("camera/image/depth", rr.DepthImage(m.depth_m.numpy(), meter=1.0))
        if m.gate_box is not None:
            b = m.gate_box
            self.rec.log("camera/image/gate_box_truth", rr.Boxes2D(mins=[[b.u_min, b.v_min]], sizes=[[b.u_max - b.u_min, b.v_max - b.v_min]], colors=[[0, 255, 0]]))

    def on_trajectory(self, m: Trajectory) -> None:
        self._time(m.header.stamp_s)
        path = path_from_msg(m)
        pts = path.sample(np.linspace(path.t0_s, path.t_end_s, 100))
        self.rec.log("world/planned_path", self.rr.LineStrips3D([pts], colors=[[250, 200, 30]]))
        self.rec.log("world/gate_point", self.rr.Points3D([m.gate_point_m], radii=0.05, colors=[[250, 200, 30]]))

    def on_outcome(self, m: Outcome) -> None:
        self._time(m.header.stamp_s)
        r = m.result
        if m.aborted or r is None:
            self.rec.log("outcome", self.rr.TextLog(f"aborted: {m.reason}", level="ERROR"))
            return
        self.rec.log("outcome", self.rr.TextLog(f"{'success' if r.success else 'failure'}: energy {r.energy_j:.1f} J, t_traj {r.t_traj_s} s"))

    def on_message(self, msg) -> None:
        handler = {
            SimState: self.on_state, CameraFrame: self.on_frame, Trajectory: self.on_trajectory, Outcome: self.on_outcome,
            EventBatch: self.on_events, Detection: self.on_detection,
        }.get(type(msg))
        if handler is not None:
            handler(msg)


def new_recording(run_id: str):
    import rerun as rr

    return rr.RecordingStream("evplanner", recording_id=run_id)


def mcap_to_rrd(mcap_path: str, rrd_path: str, run_id: str = "evplanner") -> int:
    """Convert a recording to a Rerun file (Rerun cannot decode msgpack MCAP channels itself).
    The sink is closed before the file takes its name, so the .rrd is never seen half written."""
    from evplanner.io.recording import check_mcap, read_messages, stream_suffix
    from evplanner.safepath import atomic_output, check_not_input

    check_mcap(mcap_path)
    check_not_input(rrd_path, mcap_path)
    n = 0
    with atomic_output(rrd_path) as tmp:
        rec = new_recording(run_id)
        rec.save(tmp)
        try:
            mirror = RerunMirror(rec)
            for m in read_messages(mcap_path, tolerate_truncation=True):
                if stream_suffix(m.topic) is None:
                    continue
                mirror.on_message(m.decoded())
                n += 1
            rec.flush()
        finally:
            rec.disconnect()
    return n
