"""The Rerun mirror: drone and ring in 3-D, the camera image with the events and both trackers'
boxes over it, the depth image, EV vs Depth detection latency, power, energy and rotor speeds as
plots. Fed live by the `viewer` service or from an MCAP file (`mcap_to_rrd`); every recording
carries the layout (`blueprint()`), so the viewer opens on it, not on its automatic one.

Time: one `sim_time` duration timeline, from the messages' `header.stamp_s` (detections, event
overlays and sensor depth at the stamp of their data, `source_stamp_s`). Each flight's sim time
starts at 0, so each flight is shifted to start at the first multiple of `FLIGHT_SPACING_S`
(100 s) at least 1 s past everything logged before it, in the order flights first appear: a demo's
Depth flight starts at 100 s, and 103.2 s on the time panel is its 3.2 s. What came only at t = 0
(the pipeline's warm-up flight: one state, one frame) takes no room, so the first real flight
starts at 0. A `flight` sequence timeline holds the flight id (its `Reset`'s seq), to filter by.

Size: images go in as PNG (`EncodedImage`; lossless, and smaller than JPEG on rendered frames),
the events as a transparent PNG overlay (one per overlay, not a point per event), depth as
uint16 millimetres (`DepthImage`, meter = 1000), and a file-only recording batches rows into
chunks for `FILE_FLUSH_S` (each chunk carries its own schema: small chunks were most of a file).

Analytics: the SDK, writing a file or streaming over gRPC, records none (RUST_LOG=debug shows no
`re_analytics` activity, and nothing appears under Rerun's config or data folders); the viewer
does. Rerun 0.41's viewer skips its analytics pipeline when `CI` is set ("Analytics disabled on
CI") unless `FORCE_RERUN_ANALYTICS` is truthy, so `open_viewer` starts it with `CI=1`: per
process, the user's Rerun config untouched. `FORCE_RERUN_ANALYTICS=1` sends them anyway;
`rerun analytics disable` opts out for good (and for viewers started by hand, e.g. for `--grpc`).
"""

from __future__ import annotations

import io
import math
import os
import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from evplanner.errors import ConfigError, EvplannerError
from evplanner.messages import CameraFrame, DepthFrame, Detection, EventBatch, Header, Outcome, Reset, SimState, Trajectory
from evplanner.dataflow.convert import path_from_msg
from evplanner.trackers import ORACLE, ORACLE_COLOUR_RGB, PERCEIVING, TRACKER_ROWS
from evplanner.world.gate import GateParams, torus_points

APP_ID = "evplanner"
TIMELINE = "sim_time"
FLIGHT_TIMELINE = "flight"
FLIGHT_SPACING_S = 100.0
"""Flights after the first start at a multiple of this on `sim_time` (see the module docstring)."""
DEPTH_VIEW_RATE_HZ = 10.0
"""Depth images are logged at most this often, live or converted: a sensor frame is 150 kB raw,
~60 kB compressed (its noise does not compress), and at 30 Hz they were most of a file."""
FLOWN_PATH_RATE_HZ = 20.0
"""Points of the flown path per sim second (the whole strip is logged again every 5 points)."""
FILE_FLUSH_S = 30.0
"""How long a file-only recording gathers rows before it writes a chunk (Rerun's default: 0.2 s;
every chunk carries its schema, ~3 kB). A killed viewer service loses at most this much."""
RRD_MAGIC = b"RRF2"

TRACKERS = PERCEIVING
_TRACKER_COLORS = {t.mode: list(t.colour_rgb) for t in TRACKER_ROWS} | {ORACLE: list(ORACLE_COLOUR_RGB)}
_TRUTH_COLOR = list(ORACLE_COLOUR_RGB)
_EVENT_PALETTE = [0, 0, 0, 40, 220, 40, 230, 40, 40]
"""Event overlay pixels: 0 none (transparent), 1 ON (green), 2 OFF (red)."""

# Entity paths: the blueprint's views are built from these, and the tests check each exists.
CAMERA = "camera"
IMAGE = "camera/image"
INTENSITY = "camera/image/intensity"
EVENTS = "camera/image/events"
DEPTH = "camera/image/depth"
TRUTH_BOX = "camera/image/gate_box_truth"
DETECTION_BOX = "camera/image/detection"
LATENCY = "plots/detection_latency_ms"
POWER = "plots/power_w"
ENERGY = "plots/energy_j"
ROTORS = "plots/rotor_speed_rad_s"
GATE_Y = "plots/gate_y_m"
OUTCOME = "outcome"
_PER_FLIGHT = ("world/planned_path", "world/gate_point", "world/flown_path", "world/detection", DETECTION_BOX, TRUTH_BOX, EVENTS)
"""Cleared when a flight starts, so the next one does not show the last one's path or boxes."""


def viewer_env(environ: dict | None = None) -> dict[str, str]:
    """The variables to add to a viewer's environment to keep Rerun's analytics off: `CI=1`
    (Rerun 0.41 sends none when `CI` is set), unless FORCE_RERUN_ANALYTICS asks for them."""
    environ = os.environ if environ is None else environ
    if environ.get("FORCE_RERUN_ANALYTICS"):
        return {}
    return {"CI": environ.get("CI") or "1"}


def blueprint():
    """The layout: camera (events, EV / Depth / truth boxes) and depth images over the 3-D world
    on the left; latency, gate estimates, power and energy, rotor speeds, outcome on the right.
    Only what it shows is logged: each view costs ~6 kB of the file, each entity ~3 kB."""
    import rerun.blueprint as rrb

    camera = rrb.Spatial2DView(name="Camera: events, EV (blue) / Depth (magenta) / truth (green) boxes", origin=IMAGE,
                               contents=["$origin/**", f"- {DEPTH}"])
    depth = rrb.Spatial2DView(name="Depth image", origin=IMAGE, contents=[DEPTH, f"{DETECTION_BOX}/depth"])
    world = rrb.Spatial3DView(name="World: drone, ring, camera, planned (yellow) and flown (blue) paths", origin="/",
                              contents=["world/**", CAMERA, IMAGE, INTENSITY])
    latency = rrb.TimeSeriesView(name="Detection latency (ms): EV vs Depth", origin=LATENCY)
    gate_y = rrb.TimeSeriesView(name="Gate y (m): truth, EV and Depth estimates", origin=GATE_Y)
    power = rrb.TimeSeriesView(name="Power (W) and energy (J)", origin="plots", contents=[POWER, ENERGY])
    rotors = rrb.TimeSeriesView(name="Rotor speeds (rad/s)", origin=ROTORS)
    outcome = rrb.TextLogView(name="Outcome", origin=OUTCOME)
    layout = rrb.Horizontal(
        rrb.Vertical(rrb.Horizontal(camera, depth), world, row_shares=[1, 1]),
        rrb.Vertical(latency, gate_y, power, rotors, outcome, row_shares=[3, 3, 3, 3, 1]),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(layout, rrb.TimePanel(timeline=TIMELINE), auto_views=False)


def _png(gray: np.ndarray) -> bytes:
    from PIL import Image as PILImage

    out = io.BytesIO()
    PILImage.fromarray(np.ascontiguousarray(gray)).save(out, format="PNG", compress_level=6)
    return out.getvalue()


def _event_png(classes: np.ndarray) -> bytes:
    """A palette PNG of event classes (0 transparent): 2-4 kB where an RGBA one is 5-7 kB and a
    point per event (x, y, colour) ~20 kB."""
    from PIL import Image as PILImage

    img = PILImage.fromarray(classes)
    img.putpalette(_EVENT_PALETTE)  # mode L -> P
    out = io.BytesIO()
    img.save(out, format="PNG", transparency=0, optimize=True)
    return out.getvalue()


def _mm(depth_m: np.ndarray) -> np.ndarray:
    """Metric depth as uint16 millimetres, 0 where there is no reading (a DepthFrame's encoding)."""
    d = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.rint(d * 1000.0), 0, 65535).astype(np.uint16)


def _box(rr, b, color, label: str):
    """A `Box` (pixel indices, inclusive) as Rerun's pixel-edge box: it covers u_min..u_max + 1."""
    return rr.Boxes2D(mins=[[b.u_min, b.v_min]], sizes=[[b.u_max - b.u_min + 1, b.v_max - b.v_min + 1]], colors=[color], labels=[label])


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
    default, so that it does not take the CPU the flight needs), and depth images go in at most at
    `DEPTH_VIEW_RATE_HZ`; detections, trajectories and outcomes are always logged. None logs
    everything else (converting a recording). `logged` counts what went in, by kind (`state`,
    `frame`, `image`, `depth`, `events`, `detection/<tracker>`, `trajectory`, `outcome`)."""

    def __init__(self, recording, gate: GateParams = GateParams(), rate_hz: float | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.gate = gate
        self._state_due, self._frame_due, self._events_due = _Every(rate_hz), _Every(rate_hz), _Every(rate_hz)
        self._depth_due = _Every(DEPTH_VIEW_RATE_HZ if rate_hz is None else min(rate_hz, DEPTH_VIEW_RATE_HZ))
        self._path_due = _Every(FLOWN_PATH_RATE_HZ)
        self._events: list[np.ndarray] = []
        self._path: list[list[float]] = []
        self._offset_s: dict[int, float] = {}
        self._end_s = 0.0
        self._sensor_depth = False
        self.logged: Counter[str] = Counter()
        s = dict(static=True)
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, **s)
        ring = torus_points(gate, n_major=64, n_minor=6)
        self.rec.log("world/ring/shape", rr.Points3D(ring, radii=0.02, colors=[[200, 60, 20]]), **s)
        self.rec.log("world/ground", rr.Boxes3D(centers=[[0, 0, -0.005]], half_sizes=[[8, 4, 0.005]], colors=[[90, 90, 90]]), **s)
        self.rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[0.19, 0.21, 0.03]], colors=[[30, 30, 30]]), **s)
        for tracker in TRACKERS:
            color = _TRACKER_COLORS[tracker]
            self.rec.log(f"{LATENCY}/{tracker}", rr.SeriesPoints(colors=[color], names=[tracker], markers=["circle"], marker_sizes=[3.0]), **s)
            self.rec.log(f"{GATE_Y}/{tracker}", rr.SeriesPoints(colors=[color], names=[tracker], markers=["circle"], marker_sizes=[3.0]), **s)
        self.rec.log(f"{GATE_Y}/truth", rr.SeriesLines(colors=[_TRUTH_COLOR], names=["truth"]), **s)
        self.rec.log(POWER, rr.SeriesLines(colors=[[250, 160, 30]], names=["power (W)"]), **s)
        self.rec.log(ENERGY, rr.SeriesLines(colors=[[200, 60, 20]], names=["energy (J)"]), **s)
        self.rec.log(ROTORS, rr.SeriesLines(names=[f"rotor {i}" for i in range(4)]), **s)

    def _at(self, h: Header, stamp_s: float | None = None) -> float:
        """Set the timelines for data of flight `h.flight` at sim time `stamp_s` (default the
        header's stamp); a flight not seen before gets its offset (and a clean slate) here."""
        t = h.stamp_s if stamp_s is None else stamp_s
        offset = self._offset_s.get(h.flight)
        new = offset is None
        if new:
            offset = 0.0 if self._end_s <= 0.0 else FLIGHT_SPACING_S * math.ceil((self._end_s + 1.0) / FLIGHT_SPACING_S)
            self._offset_s[h.flight] = offset
        self._end_s = max(self._end_s, offset + t)
        self.rec.set_time(TIMELINE, duration=offset + t)
        self.rec.set_time(FLIGHT_TIMELINE, sequence=h.flight)
        if new:
            self._new_flight(clear=len(self._offset_s) > 1)
        return t

    def _new_flight(self, clear: bool) -> None:
        self._path, self._events, self._plans = [], [], []
        if clear:
            for path in _PER_FLIGHT:
                self.rec.log(path, self.rr.Clear(recursive=True))

    def on_state(self, m: SimState) -> None:
        rr = self.rr
        if not self._state_due(m.header.stamp_s):
            return
        self._at(m.header)
        d = m.drone
        self.rec.log("world/drone", rr.Transform3D(translation=d.pos_m, quaternion=d.quat_xyzw))
        self.rec.log("world/ring", rr.Transform3D(translation=[self.gate.plane_x_m, m.gate_y_m, self.gate.centre_z_m]))
        if self._path_due(m.header.stamp_s) or m.phase == "done":
            self._path.append(list(d.pos_m))
        if len(self._path) >= 2 and (len(self._path) % 5 == 0 or m.phase == "done"):
            self.rec.log("world/flown_path", rr.LineStrips3D([self._path], colors=[[30, 120, 250]]))
        self.rec.log(ROTORS, rr.Scalars(d.rotor_speed_rad_s))  # one series per rotor
        self.rec.log(POWER, rr.Scalars(m.power_w))
        self.rec.log(ENERGY, rr.Scalars(m.energy_j))
        self.rec.log(f"{GATE_Y}/truth", rr.Scalars(m.gate_y_m))
        self.logged["state"] += 1

    def on_events(self, m: EventBatch) -> None:
        """The events since the last overlay, as one transparent image over the camera image:
        ON green, OFF red (a pixel's latest event wins)."""
        rr = self.rr
        t = m.header.source_stamp_s if m.header.source_stamp_s is not None else m.header.stamp_s
        self._at(m.header, t)
        self._events.append(m.events.numpy())
        if not self._events_due(t):
            return
        ev, self._events = np.concatenate(self._events), []
        classes = np.zeros((m.height_px, m.width_px), np.uint8)
        inside = (ev["x"] >= 0) & (ev["x"] < m.width_px) & (ev["y"] >= 0) & (ev["y"] < m.height_px)
        classes[ev["y"][inside], ev["x"][inside]] = np.where(ev["p"][inside], 1, 2)
        self.rec.log(EVENTS, rr.EncodedImage(contents=_event_png(classes), media_type="image/png", draw_order=0.0))
        self.logged["events"] += 1

    def on_detection(self, m: Detection) -> None:
        """Logged at the time of its data; its latency and gate estimate go to per-tracker plots."""
        rr = self.rr
        src = m.header.source_stamp_s if m.header.source_stamp_s is not None else m.header.stamp_s
        self._at(m.header, src)
        color = _TRACKER_COLORS.get(m.tracker, [255, 255, 255])
        if m.box is not None:
            self.rec.log(f"{DETECTION_BOX}/{m.tracker}", _box(rr, m.box, color, m.tracker))
        self.rec.log(f"{LATENCY}/{m.tracker}", rr.Scalars((m.header.stamp_s - src) * 1e3))
        if m.gate_y_m is not None:
            self.rec.log(f"{GATE_Y}/{m.tracker}", rr.Scalars(m.gate_y_m))
        if m.position_m is not None:
            self.rec.log(f"world/detection/{m.tracker}", rr.Points3D([m.position_m], radii=0.06, colors=[color]))
        self.logged[f"detection/{m.tracker}"] += 1

    def _camera(self, k, pos_m, quat_xyzw) -> None:
        rr = self.rr
        self.rec.log(CAMERA, rr.Transform3D(translation=pos_m, quaternion=quat_xyzw))
        self.rec.log(IMAGE, rr.Pinhole(focal_length=[k.fx, k.fy], principal_point=[k.cx + 0.5, k.cy + 0.5],
                                       resolution=[k.width_px, k.height_px], image_plane_distance=0.4))

    def _depth(self, depth_mm: np.ndarray) -> None:
        self.rec.log(DEPTH, self.rr.DepthImage(depth_mm, meter=1000.0))
        self.logged["depth"] += 1

    def on_frame(self, m: CameraFrame) -> None:
        """Pose, intrinsics and truth box of each frame due; its image as PNG; its true depth only
        where no depth sensor's frames come (the live viewer: `sensor/depth` is not among its
        inputs, so it sees depth only on the frames of `sim/frame` it gets)."""
        rr = self.rr
        depth_due = m.depth_m is not None and not self._sensor_depth and self._depth_due(m.header.stamp_s)
        frame_due = self._frame_due(m.header.stamp_s)
        if not (frame_due or depth_due):
            return
        self._at(m.header)
        self._camera(m.intrinsics, m.camera_pos_m, m.camera_quat_xyzw)
        if depth_due:  # even on a frame not due for its image: few frames carry one
            self._depth(_mm(m.depth_m.numpy()))
        if not frame_due:
            return
        if m.intensity is not None:
            img = m.intensity.numpy()
            img = img if img.dtype == np.uint8 else (np.clip(img, 0, 1) * 255).astype(np.uint8)
            self.rec.log(INTENSITY, rr.EncodedImage(contents=_png(img), media_type="image/png", draw_order=-10.0))
            self.logged["image"] += 1
        if m.gate_box is not None:
            self.rec.log(TRUTH_BOX, _box(rr, m.gate_box, _TRUTH_COLOR, "truth"))
        self.logged["frame"] += 1

    def on_depth(self, m: DepthFrame) -> None:
        """The depth sensor's frame (what the Depth tracker saw), at its capture time."""
        self._sensor_depth = True
        t = m.header.source_stamp_s if m.header.source_stamp_s is not None else m.header.stamp_s
        if not self._depth_due(t):
            return
        self._at(m.header, t)
        self._depth(m.depth_mm.numpy())

    def on_trajectory(self, m: Trajectory) -> None:
        self._at(m.header)
        path = path_from_msg(m)
        self._plans.append((path.sample(np.linspace(path.t0_s, path.t_end_s, 100)), m.gate_point_m))
        # Every plan of the flight: the one flown now bright, those it replaced (replans in flight) faded.
        colours = [[120, 100, 40]] * (len(self._plans) - 1) + [[250, 200, 30]]
        self.rec.log("world/planned_path", self.rr.LineStrips3D([pts for pts, _ in self._plans], colors=colours))
        self.rec.log("world/gate_point", self.rr.Points3D([g for _, g in self._plans], radii=0.05, colors=colours))
        self.logged["trajectory"] += 1

    def on_outcome(self, m: Outcome) -> None:
        self._at(m.header)
        r = m.result
        self.logged["outcome"] += 1
        if m.aborted or r is None:
            self.rec.log(OUTCOME, self.rr.TextLog(f"flight {m.header.flight} aborted: {m.reason}", level="ERROR"))
            return
        self.rec.log(OUTCOME, self.rr.TextLog(
            f"flight {m.header.flight} ({r.tracker}) {'success' if r.success else 'failure'}: energy {r.energy_j:.1f} J, t_traj {r.t_traj_s} s"))

    def on_reset(self, m: Reset) -> None:
        """The ring where this flight's run put it (its variation moves the gate's plane and height)."""
        self.gate = m.flown.gate

    def on_message(self, msg) -> None:
        handler = {
            Reset: self.on_reset, SimState: self.on_state, CameraFrame: self.on_frame, Trajectory: self.on_trajectory, Outcome: self.on_outcome,
            EventBatch: self.on_events, Detection: self.on_detection, DepthFrame: self.on_depth,
        }.get(type(msg))
        if handler is not None:
            handler(msg)


def new_recording(run_id: str, live: bool = False):
    """A recording of run `run_id`. Not `live` (only a file will read it): rows are gathered for
    `FILE_FLUSH_S` per chunk and there is no `log_time` timeline, which makes the file smaller."""
    import rerun as rr

    if live:
        return rr.RecordingStream(APP_ID, recording_id=run_id)
    rec = rr.RecordingStream(APP_ID, recording_id=run_id, batcher_config=rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_S, flush_num_bytes=8 * 2**20))
    rec.set_log_time_enabled(False)  # the wall clock of the viewer's logging call: sim_time is the time
    return rec


def open_sinks(rec, save: str | os.PathLike | None = None, grpc_url: str | None = None) -> None:
    """Send `rec` to a .rrd file and/or a live viewer (both at once: `set_sinks`, since each of
    `save` and `connect_grpc` replaces the other), then the layout, made active and default."""
    import rerun as rr

    sinks = [rr.FileSink(str(save))] if save else []
    if grpc_url:
        sinks.append(rr.GrpcSink(grpc_url))
    if sinks:
        rec.set_sinks(*sinks)
    rec.send_blueprint(blueprint(), make_active=True, make_default=True)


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
        open_sinks(rec, save=tmp)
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


@dataclass(frozen=True)
class ViewPlan:
    """What `open_viewer` does: the .rrd it opens, the MCAP it converts first (None: nothing to
    convert), the command it runs and the environment variables it sets for it."""

    rrd: Path
    convert_from: Path | None
    command: list[str]
    env: dict[str, str] = field(default_factory=dict)
    returncode: int | None = None
    """The viewer's exit status (None: not run, a dry run)."""


def rerun_executable() -> str:
    """The `rerun` viewer that rerun-sdk installs beside this Python, else the one on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.is_file() and os.access(beside, os.X_OK) else shutil.which("rerun")
    if found is None:
        raise EvplannerError("the Rerun viewer `rerun` is not installed (it comes with rerun-sdk: pip install rerun-sdk)")
    return found


def _is_rrd(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(RRD_MAGIC)) == RRD_MAGIC


def open_viewer(path: str | Path, *, dry_run: bool = False, viewer: str | None = None) -> ViewPlan:
    """Open a recording in the Rerun viewer and wait for it to close. A .rrd opens as it is; an
    .mcap opens through its sibling `<stem>.rrd`, converted first unless one is already there
    (the live mirror of the same run, or an earlier conversion: neither is overwritten, nor is
    any input). `dry_run`: convert nothing, start nothing, only return the plan. `viewer`: the
    executable (default `rerun_executable()`). Rerun's analytics are off in the viewer (`viewer_env`)."""
    from evplanner.io.recording import check_mcap

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".rrd":
        if not _is_rrd(p):
            raise EvplannerError(f"{p}: not a Rerun .rrd file")
        rrd, convert_from = p, None
    elif suffix == ".mcap":
        check_mcap(p)
        rrd = p.with_suffix(".rrd")
        if rrd.exists() and not (rrd.is_file() and _is_rrd(rrd)):
            raise EvplannerError(f"{rrd} exists and is not a Rerun file: convert with `evplanner convert {p} -o OTHER.rrd`")
        convert_from = None if rrd.exists() else p
    else:
        raise ConfigError(f"{p}: expected a .mcap or .rrd file")
    env = viewer_env()
    command = [viewer or rerun_executable(), str(rrd)]
    plan = ViewPlan(rrd=rrd, convert_from=convert_from, command=command, env=env)
    if dry_run:
        return plan
    if convert_from is not None:
        mcap_to_rrd(str(convert_from), str(rrd), run_id=convert_from.stem)
    try:
        rc = subprocess.run(command, env={**os.environ, **env}, stdin=subprocess.DEVNULL).returncode
    except OSError as e:
        raise EvplannerError(f"cannot start the viewer {command[0]}: {e.strerror}") from None
    return ViewPlan(rrd=rrd, convert_from=convert_from, command=command, env=env, returncode=rc)
