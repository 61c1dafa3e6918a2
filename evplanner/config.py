"""A flight's configuration and its result: the one place they live (they travel in messages)."""

from __future__ import annotations

import enum
import math

import msgspec

from evplanner.control.lee import LeeGains
from evplanner.energy.params import DEFAULT_ENERGY, MotorEnergyParams
from evplanner.errors import ConfigError, parse_mode
from evplanner.failsafe import DEFAULT_FAILSAFE, Failsafe, FailsafeParams
from evplanner.planner.params import PlannerParams
from evplanner.scenario import RunVariation, Scenario
from evplanner.tracking.params import PerceptionParams
from evplanner.trackers import TRACKERS, TrackerMode  # noqa: F401 (TRACKERS: re-exported for the CLI)
from evplanner.vehicle.params import BEBOP2, DroneParams
from evplanner.world.camera import CameraParams

class Clock(enum.StrEnum):
    """`lockstep`: every node answers every tick before the sim steps (deterministic);
    `realtime`: the sim steps at the wall clock and applies the newest command."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class LearnedModel(enum.StrEnum):
    """Velocity models answered by the `pgnn` service: the physics-guided network, the plain ANN,
    interpolation of the per-depth fits."""

    PGNN = "pgnn"
    ANN = "ann"
    INTERP = "interp"


LEARNED_MODELS = tuple(LearnedModel)
VELOCITY_MODELS = (*LEARNED_MODELS, "fixed")
"""Plus `fixed:V` (V m/s)."""
MAX_SPEED_M_S = 16.0
"""The fastest cruise speed a flight may ask for: the Bebop 2's rated top speed and the top of the
PgNN's energy sweep."""
MAX_SEED = 2**32 - 1
"""numpy and torch take any non-negative seed; 32 bits keep it exact in every JSON reader."""
MAX_SIM_TIME_S = 600.0
"""Ten minutes of sim time: far beyond any flight here (about 3 s), short enough that a client's
wait for the outcome stays bounded."""


class Fixed(msgspec.Struct, frozen=True, tag="fixed"):
    """Fly at `speed_m_s` (None: the planner's cruise speed)."""

    speed_m_s: float | None = None


class Learned(msgspec.Struct, frozen=True, tag="learned"):
    """Ask the `pgnn` service's model `name` (one of LEARNED_MODELS) for the speed."""

    name: LearnedModel


VelocityModel = Fixed | Learned


def parse_velocity_model(text: str) -> VelocityModel:
    """`pgnn`, `ann`, `interp`, `fixed` or `fixed:V`: the one parser (the config, the CLI, the planner)."""
    if text in LEARNED_MODELS:
        return Learned(LearnedModel(text))
    if text == "fixed":
        return Fixed()
    head, _, tail = text.partition(":")
    try:
        v = float(tail) if head == "fixed" else math.nan
    except ValueError:
        v = math.nan
    if not 0 < v <= MAX_SPEED_M_S:
        raise ConfigError(f"unknown velocity model {text!r} (pgnn, ann, interp, fixed, fixed:V with 0 < V <= {MAX_SPEED_M_S:g} m/s)")
    return Fixed(v)


class FlightConfig(msgspec.Struct, frozen=True):
    scenario: Scenario = Scenario()
    tracker: TrackerMode = TrackerMode.ORACLE
    seed: int = 0
    physics_rate_hz: int = 240
    control_rate_hz: int = 240
    settle_after_s: float = 0.5
    max_sim_time_s: float = 30.0
    planner: PlannerParams = PlannerParams()
    gains: LeeGains = LeeGains()
    energy: MotorEnergyParams = DEFAULT_ENERGY
    drone: DroneParams = BEBOP2
    render_rate_hz: int = 0
    """Render the on-board camera at this rate during the flight (0: physics only in `oracle`
    mode; the perception modes render at `perception.camera_rate_hz`)."""
    camera: CameraParams = CameraParams()
    perception: PerceptionParams = PerceptionParams()
    failsafe: FailsafeParams = DEFAULT_FAILSAFE
    variation: RunVariation = RunVariation()
    """What differs between runs of the scenario, drawn from the seed: the flown world is
    `world`; `scenario` is the nominal set-up, all that a perceiving planner is told."""
    velocity_model: str = "fixed"
    """What sets t_traj = depth / v: `fixed` (planner.cruise_speed_m_s), `fixed:V` (V m/s),
    `pgnn` (the physics-guided network, served by the `pgnn` service), `ann` (the plain network)."""

    @property
    def world(self) -> Scenario:
        """The scenario as this run flies it (the sim's truth, the oracle's, the best flight's)."""
        return self.scenario.realized(self.seed, self.variation)

    def __post_init__(self):
        msgspec.structs.force_setattr(self, "tracker", parse_mode(TrackerMode, self.tracker, "tracker"))
        parse_velocity_model(self.velocity_model)
        if isinstance(self.seed, bool) or not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed {self.seed} is outside 0..{MAX_SEED}")
        v = self.planner.cruise_speed_m_s
        if not (math.isfinite(v) and 0 < v <= MAX_SPEED_M_S):
            raise ConfigError(f"cruise speed {v:g} m/s is outside (0, {MAX_SPEED_M_S:g}] m/s (the Bebop 2's top speed)")
        if not (math.isfinite(self.max_sim_time_s) and 0 < self.max_sim_time_s <= MAX_SIM_TIME_S):
            raise ConfigError(f"max sim time {self.max_sim_time_s:g} s is outside (0, {MAX_SIM_TIME_S:g}] s")
        if not (math.isfinite(self.settle_after_s) and 0 <= self.settle_after_s <= self.max_sim_time_s):
            raise ConfigError(f"settle time {self.settle_after_s:g} s is outside 0..{self.max_sim_time_s:g} s")
        if self.control_rate_hz <= 0 or self.physics_rate_hz % self.control_rate_hz:
            raise ConfigError(f"control rate {self.control_rate_hz} Hz must divide the physics rate {self.physics_rate_hz} Hz")
        if self.render_rate_hz < 0 or (self.frame_rate_hz and self.control_rate_hz % self.frame_rate_hz):
            raise ConfigError(f"camera rate {self.frame_rate_hz} Hz must divide the control rate {self.control_rate_hz} Hz")
        if self.perception.depth.max_range_m > 65.535:
            raise ConfigError(f"depth sensor range {self.perception.depth.max_range_m:g} m is past a uint16 millimetre image's 65.535 m")
        if self.perceiving and self.frame_rate_hz % self.perception.depth.rate_hz:
            raise ConfigError(f"depth rate {self.perception.depth.rate_hz} Hz must divide the camera rate {self.frame_rate_hz} Hz")

    @property
    def speed_model(self) -> VelocityModel:
        return parse_velocity_model(self.velocity_model)

    @property
    def perceiving(self) -> bool:
        """The planner flies on perceived gate positions (not ground truth)."""
        return self.tracker != "oracle"

    @property
    def frame_rate_hz(self) -> int:
        """The rate the sim renders camera frames at (0: none)."""
        return self.render_rate_hz or (self.perception.camera_rate_hz if self.perceiving else 0)

    def is_frame_tick(self, tick: int) -> bool:
        """A tick of the camera's rate (sensors and trackers act on these)."""
        return self.frame_rate_hz > 0 and tick % (self.control_rate_hz // self.frame_rate_hz) == 0

    def is_depth_frame(self, tick: int) -> bool:
        """A camera tick whose frame the depth sensor captures (the sim attaches depth only to
        these): every (camera / depth rate)-th; every frame when the rates do not divide (a
        viewer's render rate: the sensor then picks the first frame of each of its periods)."""
        if not self.is_frame_tick(tick):
            return False
        fr, dr = self.frame_rate_hz, self.perception.depth.rate_hz
        return fr % dr != 0 or (tick // (self.control_rate_hz // fr)) % (fr // dr) == 0

    def renders_at(self, tick: int, committed: bool) -> bool:
        """The one rule for whether the sim renders at `tick`: a camera tick, unless the planner
        has committed and perception stops at the commit (`camera_after_commit=False`)."""
        return self.is_frame_tick(tick) and (self.perception.camera_after_commit or not committed or not self.perceiving)

    @property
    def physics_steps_per_tick(self) -> int:
        return self.physics_rate_hz // self.control_rate_hz


class FlightResult(msgspec.Struct, frozen=True):
    success: bool
    collided: bool
    crossed_inside: bool
    crossing_offset_m: float | None
    contacts: list[str]
    energy_j: float
    hover_energy_j: float
    flight_energy_j: float
    flight_time_s: float
    hover_time_s: float
    perception_time_s: float
    """From the first gate reading the planner used to its commit: how long perception took to
    give an estimate good enough to fly on (hover_time_s also counts the wait for a first reading)."""
    min_clearance_m: float
    max_tracking_error_m: float
    detections_used: int
    """Detections the planner's estimate was fitted on before it committed (0 for `oracle`)."""
    detection_latency_ms_p50: float | None
    detection_latency_ms_p99: float | None
    """Age of the data behind those detections when they became available (sensor timing +
    compute + bus), in sim time: modelled in lockstep, measured in realtime."""
    velocity_model: str
    v_pred_m_s: float | None
    velocity_fallback: bool
    t_traj_s: float | None
    t_traj_nominal_s: float | None
    t_traj_lengthened: bool
    gate_y_predicted_m: float | None
    gate_y_at_crossing_m: float | None
    saturated_fraction: float
    tracker: str
    seed: int
    sim_time_s: float
    wall_time_s: float
    timed_out: bool
    failsafe: Failsafe | None = None
    """The failsafe that ended the flight (`command_loss`, `plan_loss`: the sim's; `perception_loss`: the planner's), or None."""
    touchdown_speed_m_s: float | None = None
    """The drone's speed at its first contact with the ground (None: it never touched it)."""
    crossing_time_s: float | None = None
    """Sim time at which the drone's centre crossed the gate plane (None: it never did)."""
    replans: int = 0
    """How many times the planner replanned in flight (whole-flight perception)."""
