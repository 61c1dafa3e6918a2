"""Perception parameters: sensors, trackers, the gate-motion estimator and the latency model.

Torch-free on purpose: the flight config holds these, and importing a config must stay cheap.
"""

from __future__ import annotations

import enum

import msgspec

from evplanner.errors import ConfigError, parse_mode
from evplanner.events.emulator import EventCameraParams
from evplanner.planner.estimate import EstimatorParams
from evplanner.planner.params import ReplanParams
from evplanner.sensors.depth import DepthSensorParams
from evplanner.sensors.odometry import OdometryParams


class SnnTrackerParams(msgspec.Struct, frozen=True):
    bin_us: int = 12000
    input_gain: float = 2.0
    centre_weight: float = 0.15
    beta: float = 0.1
    threshold: float = 1.75
    recovery_radius_px: int = 6
    """Half-width of the dilation around spikes: a 13x13 neighbourhood (DOTIE uses 12 px)."""
    window_bins: int = 3
    trim_fraction: float = 0.01
    min_events: int = 40

    def __post_init__(self):
        if self.bin_us <= 0 or self.input_gain <= 0 or not 0 < self.beta < 1 or self.threshold <= 0:
            raise ConfigError("bad SNN parameters")


IN_FLIGHT_MIN_ARC_DEG = 60.0
"""The least arc of the ring a circle fit may stand on in flight (both trackers). A circle of
known radius has two unknowns, so a shorter arc than the frame tracker's ellipse needs (120
degrees, five unknowns) places it: at 2 m the hover sees 64-107 degrees of the ring and the fit is
within 2 cm; a 30-degree corner of it, seen once the ring leaves the view, fitted 1.9 m off."""


class EgoMotionParams(msgspec.Struct, frozen=True):
    """The EV tracker's ego-motion compensation (`events/compensate.py`), in the manner of
    FAST-Dynamic-Vision: events on what the newest depth frame shows as the static scene (beyond
    the depth tracker's range, or on the ground), carried to the events' pose, are dropped; the
    box is taken over the window's kept events warped to its end by the odometry (rotation from
    the gyro, translation scaled by the depth frame's depth)."""

    max_gate_speed_m_s: float = 4.0
    """How fast the ring may have moved since the depth frame saw it (the scenario's bound on
    |v|): the foreground is widened by that motion's pixels at the ring's range."""
    margin_px: int = 2
    """Added to the widening: the depth frame's and the pose's own errors."""
    max_widening_px: int = 24
    """At most this (a stale frame at close range would otherwise let the whole image through)."""
    min_arc_deg: float = IN_FLIGHT_MIN_ARC_DEG
    """The ring's centre is fitted to the kept events only when they cover this much of its
    circle: a shorter arc fits centres metres apart equally well."""

    def __post_init__(self):
        if not self.max_gate_speed_m_s >= 0 or self.margin_px < 0 or self.max_widening_px < self.margin_px or not 0 < self.min_arc_deg <= 360:
            raise ConfigError("ego-motion compensation needs max_gate_speed_m_s >= 0, 0 <= margin_px <= max_widening_px and min_arc_deg in (0, 360]")


class DepthTrackerParams(msgspec.Struct, frozen=True):
    max_range_m: float = 9.0
    ground_clearance_m: float = 0.25
    trim_fraction: float = 0.005
    min_pixels: int = 60
    axial_band_m: float = 0.4
    """Points further than this behind the nearest ones along the gate's axis are not the ring."""
    max_fit_rms_m: float = 0.15
    """A ring fit with a larger RMS residual is not trusted (the median of the points is used)."""
    min_arc_deg: float = 0.0
    """A ring fit whose points cover less of the circle than this is not trusted either (0: any
    arc, the hover's tracker). Whole-flight perception sets `IN_FLIGHT_MIN_ARC_DEG`: in flight
    the ring leaves the view over the top of the image, and a corner of it is fitted metres off."""
    median_only_in_view: bool = False
    """Without a trusted fit, fall back to the median of the points only when the box is clear of
    the image border, else no gate (whole-flight perception: in flight, once the ring is out of
    view, the nearest thing above the ground is the wall, and its median is no ring)."""

    def __post_init__(self):
        if not 0 <= self.min_arc_deg <= 360:
            raise ConfigError(f"depth tracker min_arc_deg must be in 0..360, got {self.min_arc_deg!r}")


class FrameCameraParams(msgspec.Struct, frozen=True):
    """A global-shutter machine-vision camera on the sim's intensity: it integrates, then reads
    out, before the host has a pixel. The render is instantaneous, so motion blur within the
    exposure is not modelled: at 4 m/s and 4 m, 5 ms moves the ring 0.9 px."""

    rate_hz: int = 30
    exposure_s: float = 0.005
    """Integration time: 5 ms is a typical indoor exposure of a machine-vision camera at 30 fps."""
    readout_s: float = 0.010
    """Sensor readout and transfer to the host (global shutter, USB3: ~10 ms for a VGA-class frame)."""
    noise_sigma: float = 0.008
    """Read noise per pixel, in intensity units (2 DN of an 8-bit output)."""

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ConfigError("frame camera rate must be > 0 Hz")
        if min(self.exposure_s, self.readout_s, self.noise_sigma) < 0 or self.exposure_s + self.readout_s > 1 / self.rate_hz:
            raise ConfigError("frame camera exposure and readout must be >= 0 and fit in one frame interval")

    @property
    def latency_s(self) -> float:
        """From the capture's start to the frame at the host."""
        return self.exposure_s + self.readout_s


class FrameTrackerParams(msgspec.Struct, frozen=True):
    ring_max_intensity: float = 0.11
    """Darker than this (after smoothing) is ring: between the ring's paint (0.085) and the
    darkest backdrop texel (0.141)."""
    blur_px: int = 3
    """Gaussian smoothing kernel (odd): the read noise averaged down before the threshold."""
    min_contour_points: int = 12
    min_radius_px: float = 3.0
    min_arc_deg: float = 120.0
    """An ellipse fitted to less of the ring's edge than this (a ring mostly outside the image) is
    ill-conditioned: range errors of a metre and more were seen below 100 degrees."""

    def __post_init__(self):
        if self.blur_px % 2 != 1:
            raise ConfigError(f"frame tracker blur_px must be odd, got {self.blur_px}")
        if self.min_contour_points < 5:
            raise ConfigError(f"frame tracker min_contour_points must be >= 5 (an ellipse fit needs 5), got {self.min_contour_points}")


class LatencyMode(enum.StrEnum):
    """How a lockstep detection's age is charged (`LatencyModel`)."""

    MODEL = "model"
    CALIBRATED = "calibrated"
    MEASURED = "measured"


LATENCY_MODES = tuple(LatencyMode)


class LatencyModel(msgspec.Struct, frozen=True):
    """What a lockstep detection's age is charged on top of the sensor's own model (in realtime
    the wall clock measures all of it). `mode`:

    - `calibrated` (the default): a wall part drawn per detection from the live pipeline's
      calibration (`calibration`: "" is the one that ships, `evplanner/tracking/latency.py`), by a
      generator seeded from the run's seed: reproducible, and distributed like the live ages;
    - `model`: the constant figures below (the flights of the committed results before 2026-12-20);
    - `measured`: what this run measured, stage by stage (the render, the sim -> sensor hop, the
      sensor's compute, the sensor -> tracker hop, the tracker's compute:
      `dataflow.perception.measured_wall_s`), plus one `bus_hop_ms` for the tracker -> planner
      hop, which is measured only after the stamp is set; not the lockstep barrier's queue
      waits. Not bit-reproducible.

    The `model` figures: medians of `evplanner bench tracking` at 320x240 on the 2-core
    development VM (docs/bench-tracking-2026-12-15.json: the compiled SNN step and depth tracker),
    and the bus benchmark's 1 KB p50 per hop between processes (docs/bench-bus-2026-12-15.json;
    sensor -> tracker -> planner: two hops). They leave out the render, the sensor's compute and
    the queues, which the live pipeline has (docs/bench-latency-2026-12-15.json)."""

    ev_tracker_step_ms: float = 0.25
    depth_tracker_frame_ms: float = 1.59
    frame_tracker_ms: float = 0.10
    """The frame camera's tracker per image (median of `FrameTracker.detect` at 320x240 on the same
    VM); what `calibrated` charges it too while the shipped calibration has no frame rows."""
    bus_hop_ms: float = 0.62
    hops: int = 2
    ev_extra_ms: float = 0.0
    depth_extra_ms: float = 0.0
    frame_extra_ms: float = 0.0
    """Processing latency added to every EV / Depth / frame-camera detection in every mode
    (experiments: a slower network or sensor pipeline than ours; `experiments/latency.toml`)."""
    mode: LatencyMode = LatencyMode.CALIBRATED
    calibration: str = ""
    """The calibration file `calibrated` draws from: "" for the shipped one, else a path."""

    def __post_init__(self):
        msgspec.structs.force_setattr(self, "mode", parse_mode(LatencyMode, self.mode, "latency mode"))
        figures = [v for f, v in msgspec.structs.asdict(self).items() if f.endswith("_ms")]
        if min(figures) < 0 or self.hops < 0:
            raise ConfigError("latency model figures must be >= 0")

    def tracker_s(self, compute_ms_field: str) -> float:
        """The `model` figure of a tracker whose compute is the field `compute_ms_field` (its row's)."""
        return (getattr(self, compute_ms_field) + self.hops * self.bus_hop_ms) * 1e-3


class PerceptionSpan(enum.StrEnum):
    """How long perception feeds the planner: `hover-only` (the paper's: perceive while hovering,
    commit, fly open loop) or `whole-flight` (perceive and replan until the crossing)."""

    HOVER_ONLY = "hover-only"
    WHOLE_FLIGHT = "whole-flight"

    def params(self, base: "PerceptionParams") -> "PerceptionParams":
        """`base` perceiving for this span."""
        whole = self is PerceptionSpan.WHOLE_FLIGHT
        plain = DepthTrackerParams()
        if not whole:
            return msgspec.structs.replace(base, camera_after_commit=False, replan=None, ego_motion=None, depth_tracker=msgspec.structs.replace(
                base.depth_tracker, min_arc_deg=plain.min_arc_deg, median_only_in_view=plain.median_only_in_view))
        return msgspec.structs.replace(base, camera_after_commit=True, replan=base.replan or ReplanParams(), ego_motion=base.ego_motion or EgoMotionParams(),
                                       depth_tracker=msgspec.structs.replace(base.depth_tracker, min_arc_deg=IN_FLIGHT_MIN_ARC_DEG, median_only_in_view=True))


class PerceptionParams(msgspec.Struct, frozen=True):
    camera_rate_hz: int = 120
    """Rate the sim renders the on-board camera at for the perception modes (events interpolate
    between consecutive frames; 120 Hz keeps the ring's edge within a few pixels a frame)."""
    event_batch_us: int = 10_000
    """Event batches cover at most `event_batch_us` (the last one of a frame interval may be
    shorter). The emulator has a frame interval's events only when its frame arrives, so smaller
    batches of one frame all go out at the same moment: they buy no latency, only messages. 10 ms
    is one batch per 120 Hz frame (a third of the bus traffic of 4 ms batches, same detections)."""
    events: EventCameraParams = EventCameraParams()
    depth: DepthSensorParams = DepthSensorParams()
    snn: SnnTrackerParams = SnnTrackerParams()
    depth_tracker: DepthTrackerParams = DepthTrackerParams()
    frame: FrameCameraParams = FrameCameraParams()
    frame_tracker: FrameTrackerParams = FrameTrackerParams()
    estimator: EstimatorParams = EstimatorParams()
    latency: LatencyModel = LatencyModel()
    realtime_max_event_age_ms: float = 60.0
    """In realtime, an event batch older than this when the EV tracker gets to it is dropped (and
    the spiking layer restarts from the next one): an overloaded tracker stays current instead of
    falling ever further behind, as a real one on a busy processor would have to."""
    realtime_max_depth_age_ms: float = 60.0
    """In realtime, a depth frame older than this (wall clock since its camera frame went out) when
    the depth tracker gets to it is skipped and counted (`stale_frames`): the same rule as the
    event batches'. A tracker that keeps up sees its frames a few ms old; 60 ms is two depth periods."""
    realtime_max_frame_age_ms: float = 60.0
    """In realtime, the same rule for the frame camera's images (two of its periods at 30 Hz is 67 ms)."""
    camera_after_commit: bool = False
    """Keep rendering (and perceiving) once the planner has committed. Without `replan` the
    flight is the same either way (the planner commits once and stops listening), and after the
    commit the drone's own motion fills the image with events (1-6 million a second at cruise
    speed), which costs CPU, bus and recording; `fly --camera-after-commit` turns it on alone
    to study tracking during the flight."""
    replan: ReplanParams | None = None
    """Not None (with `camera_after_commit`): the planner keeps estimating after the commit and
    replans the rest of the flight by this rule (`planner/replan.py`): whole-flight perception."""
    ego_motion: EgoMotionParams | None = None
    """Not None: the EV tracker compensates the drone's own motion (whole-flight perception's
    default; None is the paper's tracker, which hover-only perception keeps)."""
    odometry: OdometryParams = OdometryParams()
    """The drone's own-motion sensors, read by the sim at every camera frame."""

    @property
    def span(self) -> PerceptionSpan:
        """`whole-flight` when the camera stays on and the planner replans; else `hover-only`."""
        return PerceptionSpan.WHOLE_FLIGHT if self.camera_after_commit and self.replan is not None else PerceptionSpan.HOVER_ONLY

    def __post_init__(self):
        if self.camera_rate_hz <= 0 or self.camera_rate_hz % self.depth.rate_hz:
            raise ConfigError(f"depth rate {self.depth.rate_hz} Hz must divide the camera rate {self.camera_rate_hz} Hz")
        if self.camera_rate_hz % self.frame.rate_hz:
            raise ConfigError(f"frame camera rate {self.frame.rate_hz} Hz must divide the camera rate {self.camera_rate_hz} Hz")
        if self.event_batch_us <= 0:
            raise ConfigError("event_batch_us must be > 0")
