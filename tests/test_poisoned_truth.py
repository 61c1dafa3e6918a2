"""The perception modes read no ground truth: with every piece of truth about the gate that
reaches the other cores poisoned, an `ev` or `depth` flight is bit-identical to the clean one,
while the same poisoning changes an `oracle` flight (so the poisoning is real, and the
equality could fail).

Poisoned, for every consumer (in-process: the loop is the services' bit-identical reference):
the sim state's gate Y and velocity, the camera frame's ground-truth box and in-view flag, and
the gate's motion in the config the cores are built from (start Y, direction, speed; a Reset
carries the same config to the services). Not poisoned: the rendered images (the sensors'
input), the drone's own state, the gate's known geometry, and the sim's judgement, which reads
its world and never these messages.
"""

import dataclasses

import msgspec
import pytest

import evplanner.dataflow.flight as flight
from evplanner.config import FlightConfig
from evplanner.messages import Box
from evplanner.dataflow.sim import SimCore
from evplanner.scenario import Scenario
from evplanner.tracking.params import PerceptionParams

FAST = PerceptionParams(camera_after_commit=False)
SCENARIO = Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1)


def strip(result) -> dict:
    return {k: v for k, v in msgspec.structs.asdict(result).items() if k != "wall_time_s"}


def poisoned_config(c: FlightConfig) -> FlightConfig:
    sc = c.scenario
    return msgspec.structs.replace(c, scenario=msgspec.structs.replace(
        sc, gate_y_m=-sc.gate_y_m * 0.5 + 0.3, gate_direction=-sc.gate_direction, gate_speed_m_s=sc.gate_speed_m_s * 1.7 + 0.2,
    ))


class Poison:
    """Wraps the sim core's outputs and the other cores' config; counts what it changed."""

    def __init__(self, monkeypatch):
        self.states = self.frames = self.boxes = 0
        real_state, real_frame = SimCore.state, SimCore.frame

        def state(sim):
            s = real_state(sim)
            self.states += 1
            return msgspec.structs.replace(s, gate_y_m=-s.gate_y_m - 0.7, gate_vy_m_s=-s.gate_vy_m_s + 0.5)

        def frame(sim):
            f = real_frame(sim)
            self.frames += 1
            w = f.intrinsics.width_px
            if f.gate_box is None:
                box = Box(0.0, 0.0, w - 1.0, f.intrinsics.height_px - 1.0)
            else:
                b = f.gate_box
                box = Box(w - 1 - b.u_max, b.v_min + 7, w - 1 - b.u_min, b.v_max + 7)  # mirrored and lowered
                self.boxes += 1
            return msgspec.structs.replace(f, gate_box=box, gate_fully_in_view=not f.gate_fully_in_view)

        monkeypatch.setattr(SimCore, "state", state)
        monkeypatch.setattr(SimCore, "frame", frame)
        roles = {
            name: dataclasses.replace(role, make=lambda c, clock, make=role.make: make(poisoned_config(c), clock))
            for name, role in flight.ROLES.items()
        }
        monkeypatch.setattr(flight, "ROLES", roles)


@pytest.mark.parametrize("rule, min_detections, min_frames", [("uncertainty", 3, 10), ("span", FAST.estimator.min_points, 20)])
@pytest.mark.parametrize("tracker", ["ev", "depth"])
def test_a_perception_flight_is_bit_identical_with_all_gate_truth_poisoned(monkeypatch, tracker, rule, min_detections, min_frames):
    """Under either commit rule (the default, uncertainty, commits on >= 3 points, so it sees fewer frames)."""
    perception = msgspec.structs.replace(FAST, estimator=msgspec.structs.replace(FAST.estimator, commit_rule=rule))
    cfg = FlightConfig(scenario=SCENARIO, tracker=tracker, seed=5, perception=perception)
    clean, _ = flight.fly_in_process(cfg)
    poison = Poison(monkeypatch)
    dirty, _ = flight.fly_in_process(cfg)
    assert clean.success and clean.detections_used >= min_detections
    # every state and frame the cores saw was poisoned, the ring's box in most of them
    assert poison.states == round(dirty.sim_time_s * cfg.control_rate_hz)  # one state a tick
    assert poison.frames >= min_frames and poison.boxes >= 0.5 * poison.frames
    assert strip(dirty) == strip(clean)


def test_the_same_poisoning_changes_an_oracle_flight(monkeypatch):
    cfg = FlightConfig(scenario=SCENARIO, tracker="oracle", seed=5)
    clean, _ = flight.fly_in_process(cfg)
    poison = Poison(monkeypatch)
    dirty, _ = flight.fly_in_process(cfg)
    assert clean.success and poison.states > 0
    # the oracle flies at the poisoned gate: its prediction moves by metres, the crossing misses
    assert abs(dirty.gate_y_predicted_m - clean.gate_y_predicted_m) > 0.5
    assert not dirty.success and strip(dirty) != strip(clean)
