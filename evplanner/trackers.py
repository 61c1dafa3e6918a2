"""The dataflow's sensors and perceiving trackers as rows: the one place each of their facts lives.

Import-light and below everything that reads them (the flight config reads the tracker modes;
`evplanner.streams` the streams they put out). `dataflow.graph` builds the sensor and tracker
nodes from these rows, and wires the planner's, monitor's and viewer's inputs to every tracker's
output. So a new camera is a `Sensor` and a `Tracker` row here, `Stream` rows for what they put
out, its parameters and its cores; the viewer, the Foxglove export, `compare`, `retrack` and the
report read the rows.
"""

from __future__ import annotations

import enum
import importlib
from typing import NamedTuple


def load(path: str):
    """What a row's `module:name` names, imported on first use (torch only where the EV tracker runs)."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


class Sensor(NamedTuple):
    """A sensor node: the sim's camera frames in, one stream out, on the camera's ticks."""

    node: str
    core: str
    """`module:Class` of its core (imported on first use)."""
    output: str
    kind: str
    """`python -m services.sensor --kind <kind>`."""
    about: str
    """One line for `--help`."""
    message: str
    """The `evplanner.messages` type it puts out (`evplanner.streams` makes the output's row)."""
    max_payload_bytes: int
    """The output stream's largest payload (~100x a default flight's)."""
    noise_stream: int
    """Its noise generator's sub-stream of the run's seed (`evplanner.seeds`)."""
    model: str = ""
    """An image sensor's model, `module:factory` (config, generator) -> the model that
    `dataflow.perception.ImageSensorCore` runs: which image of the sim's frame it reads, its
    capture ticks and delay, what it measures; "" where the core is the sensor's own."""


class Tracker(NamedTuple):
    """A perceiving flight mode (`FlightConfig.tracker`): its node, what it reads, what it gives."""

    mode: str
    label: str
    """How tables and plots name it."""
    node: str
    core: str
    inputs: tuple[str, ...]
    """In the order a lockstep tick handles them."""
    sensors: tuple[str, ...]
    """The sensor nodes whose camera ticks it waits for."""
    output: str
    colour_rgb: tuple[int, int, int]
    compute_ms_field: str
    """The `LatencyModel` field with its compute figure (the `model` latency mode)."""
    extra_ms_field: str
    """The `LatencyModel` field of processing latency added to each of its detections (experiments)."""
    about: str
    """One line for `--help`."""
    latency_stream: int
    """Its `calibrated` latency draws' sub-stream of the run's seed (`evplanner.seeds`)."""
    model: str = ""
    """An image tracker's detector, `module:factory` (config) -> what
    `dataflow.perception.ImageTrackerCore` runs on each image; "" where the core is its own."""
    max_age_ms_field: str = ""
    """The `PerceptionParams` field with the realtime age past which an input is skipped."""
    frame_after_source: bool = False
    """Its detections' source stamp is the newest event's time, and the camera frame they came
    from is `stages.sensor_s` later (the frame whose emulation delivered them); else the source
    stamp is the frame's capture."""

    @property
    def colour_hex(self) -> str:
        return "#{:02x}{:02x}{:02x}".format(*self.colour_rgb)


_PERCEPTION = "evplanner.dataflow.perception"
_IMAGE_SENSOR, _IMAGE_TRACKER = f"{_PERCEPTION}:ImageSensorCore", f"{_PERCEPTION}:ImageTrackerCore"
MB = 1024 * 1024
"""Bytes in a mebibyte (the stream limits')."""
SENSOR_ROWS: tuple[Sensor, ...] = (
    Sensor("event_sensor", f"{_PERCEPTION}:EventSensorCore", "sensor/events", "events",
           "ESIM-style event camera on the sim's intensity frames; out: event batches (tonic layout)", "EventBatch", 32 * MB, 1),
    Sensor("depth_sensor", _IMAGE_SENSOR, "sensor/depth", "depth",
           "depth camera (frame rate, readout delay, range limits, noise) on the sim's depth; out: depth frames", "DepthFrame", 16 * MB, 2,
           model=f"{_PERCEPTION}:depth_sensor_model"),
    Sensor("frame_sensor", _IMAGE_SENSOR, "sensor/intensity", "frame",
           "frame camera (30 Hz global shutter, exposure + readout delay, read noise) on the sim's intensity; out: 8-bit images",
           "IntensityFrame", 8 * MB, 6, model="evplanner.tracking.frame:frame_camera_model"),
)
TRACKER_ROWS: tuple[Tracker, ...] = (
    Tracker("ev", "EV", "tracker_ev", f"{_PERCEPTION}:EvTrackerCore", ("sensor/depth", "sensor/events"), ("event_sensor", "depth_sensor"),
            "track/ev", (40, 140, 255), "ev_tracker_step_ms", "ev_extra_ms", "spiking network on events, depth fusion", 3,
            max_age_ms_field="realtime_max_event_age_ms", frame_after_source=True),
    Tracker("depth", "Depth", "tracker_depth", _IMAGE_TRACKER, ("sensor/depth",), ("depth_sensor",),
            "track/depth", (255, 60, 220), "depth_tracker_frame_ms", "depth_extra_ms", "ring fit on the depth image", 4,
            model=f"{_PERCEPTION}:depth_tracker_model", max_age_ms_field="realtime_max_depth_age_ms"),
    Tracker("frame", "Frame", "tracker_frame", _IMAGE_TRACKER, ("sensor/intensity",), ("frame_sensor",),
            "track/frame", (255, 160, 0), "frame_tracker_ms", "frame_extra_ms", "OpenCV ellipse fit on the frame camera's image", 7,
            model="evplanner.tracking.frame:frame_tracker_model", max_age_ms_field="realtime_max_frame_age_ms"),
)
TRACKER: dict[str, Tracker] = {t.mode: t for t in TRACKER_ROWS}
SENSOR: dict[str, Sensor] = {s.kind: s for s in SENSOR_ROWS}
PERCEIVING = tuple(TRACKER)
"""The perceiving modes, in table order: `ev`, `depth`, `frame`."""
ORACLE = "oracle"
"""The mode that flies on the gate's true motion (no perception: the upper bound)."""
TRACKERS = (ORACLE, *PERCEIVING)
TrackerMode = enum.StrEnum("TrackerMode", [(m.upper(), m) for m in TRACKERS], module=__name__)
"""`FlightConfig.tracker`: oracle and every row's mode, made from the rows (so a new row is a new mode)."""
ORACLE_COLOUR_RGB = (0, 255, 0)
