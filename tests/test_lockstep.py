"""The lockstep ordering rules on the in-memory port, in milliseconds: whatever order the bus
delivers a publisher's keys in, a node handles each tick once, with the same inputs in the same
order; and the three races in docs/architecture.md (acks overtaking a reset, a republished
stalled tick, a consumer restarted between flights)."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner.config import FlightConfig
from evplanner.messages import Ack, Detection, Header, Outcome, Reset, RotorCommand, Trajectory
from evplanner.dataflow.graph import NodeRole, every_tick
from evplanner.dataflow.lockstep import Aborted, CoreFlight, Outbox, Restart, SimGate
from evplanner.dataflow.memory import MemoryPort


class Echo:
    """A core that notes what it handles and answers each input with one message."""

    def __init__(self, out: str):
        self.out, self.seen = out, []

    def handle(self, msg):
        h = msg.header
        self.seen.append((h.tick, h.source, h.seq))
        return [(self.out, Detection(header=Header(stamp_s=h.stamp_s, tick=h.tick, flight=h.flight), tracker=self.out))]


def _roles(cores: dict):
    sensor = NodeRole("depth_sensor", lambda c, clock: cores.setdefault("depth_sensor", Echo("sensor/depth")), ("sim/frame",), ("sensor/depth",),
                      "sim/frame")
    tracker = NodeRole("tracker_depth", lambda c, clock: cores.setdefault("tracker_depth", Echo("track/depth")), ("sensor/depth",), ("track/depth",),
                       None, (("depth_sensor", every_tick),))
    return sensor, tracker


def _reset(seq: int, clock: str = "lockstep") -> Reset:
    return Reset(header=Header(stamp_s=0.0, tick=-1, seq=seq), run_id="t", config=FlightConfig(), clock=clock, loop_services=("depth_sensor", "tracker_depth"))


def _frames(flight: int, ticks) -> list[tuple[str, Detection]]:
    return [("sim/frame", Detection(header=Header(stamp_s=k / 240, tick=k, flight=flight, seq=k, source="sim"), tracker="frame")) for k in ticks]


def _start(role, port, seq=0):
    flight = CoreFlight(port, Outbox(port), role, _reset(seq), role.make)
    port.take_sent()  # the reset ack
    return flight


def _sensor_output(ticks, flight=0):
    """What the sensor publishes for these frames, in its own order: data then ack, per tick."""
    cores: dict = {}
    sensor, _ = _roles(cores)
    port = MemoryPort("depth_sensor", list(sensor.all_outputs))
    f = _start(sensor, port, flight)
    for stream, msg in _frames(flight, ticks):
        f.take(stream, msg, f"evp/t/{stream}")
    return port.take_sent()


@given(st.lists(st.booleans(), min_size=0, max_size=80), st.integers(1, 12))
def test_a_consumer_handles_each_tick_once_in_order_whatever_the_interleaving_of_keys(choices, n_ticks):
    """Zenoh keeps each key's order from one publisher, not the order between keys: acks may come
    before or after the data they name. The tracker must see the same
    inputs, tick by tick, under every interleaving (its core is stateful, so any other order or
    a frame handled twice would show)."""
    sent = _sensor_output(range(n_ticks))
    data = [m for m in sent if m[0] == "sensor/depth"]
    acks = [m for m in sent if m[0] == "ctl/ack"]
    order, choices = [], list(choices)
    while data or acks:
        pick = data if (choices.pop(0) if choices else True) else acks
        pick = pick if pick else (data or acks)
        order.append(pick.pop(0))
    cores: dict = {}
    _, tracker = _roles(cores)
    port = MemoryPort("tracker_depth", list(tracker.all_outputs))
    f = _start(tracker, port)
    for stream, msg in order:
        f.take(stream, msg, f"evp/t/{stream}")
    seen = cores["tracker_depth"].seen
    handled_ticks = [a.header.tick for s, a in port.sent if s == "ctl/ack"]
    assert handled_ticks == list(range(n_ticks))
    assert seen == [(k, "depth_sensor", k) for k in range(n_ticks)]  # every frame once, in tick order
    assert [a.published for s, a in port.sent if s == "ctl/ack"] == [{"track/depth": k + 1} for k in range(n_ticks)]  # tick k's frame in before k's ack


def test_a_republished_stalled_tick_is_answered_again_without_running_the_core_again():
    cores: dict = {}
    sensor, _ = _roles(cores)
    port = MemoryPort("depth_sensor", list(sensor.all_outputs))
    f = _start(sensor, port)
    frames = _frames(0, range(3))
    for stream, msg in frames:
        f.take(stream, msg, "k")
    first = port.take_sent()
    f.take(*frames[2], "k")  # the sim republishes tick 2 (its state went unanswered for a second)
    again = port.take_sent()
    assert len(cores["depth_sensor"].seen) == 3
    assert [s for s, _ in again] == ["ctl/ack", "sensor/depth"]
    assert again[0][1].header.tick == 2 and again[0][1].published == first[-1][1].published == {"sensor/depth": 3}
    assert again[1][1].header.tick == 2
    f.take(*frames[1], "k")  # older than the last tick handled: nothing
    assert port.take_sent() == [] and len(cores["depth_sensor"].seen) == 3


def test_a_consumer_restarted_between_flights_waits_only_for_this_flights_messages():
    """Acks count per flight: after 5 frames in flight 0, flight 1's first ack names 1 frame, so a
    tracker that (re)started after flight 0 handles tick 0 as soon as that one frame is in."""
    cores: dict = {}
    sensor, tracker = _roles(cores)
    sport = MemoryPort("depth_sensor", list(sensor.all_outputs))
    outbox = Outbox(sport)
    f0 = CoreFlight(sport, outbox, sensor, _reset(0), sensor.make)
    for stream, msg in _frames(0, range(5)):
        f0.take(stream, msg, "k")
    sport.take_sent()
    f1 = CoreFlight(sport, outbox, sensor, _reset(1), sensor.make)
    f1.take(*_frames(1, [0])[0], "k")
    sent = sport.take_sent()
    assert sent[0][1].reset_seq == 1 and sent[0][1].published == {"sensor/depth": 0}
    assert sent[-1][1].published == {"sensor/depth": 1}  # not 6: the count is this flight's
    tport = MemoryPort("tracker_depth", list(tracker.all_outputs))
    fresh = _start(tracker, tport, seq=1)
    for stream, msg in sent[1:]:
        fresh.take(stream, msg, "k")
    assert [a.header.tick for s, a in tport.sent if s == "ctl/ack"] == [0]


def test_reset_acks_that_overtake_the_reset_still_count():
    early = [Ack(header=Header(stamp_s=0.0, tick=-1, flight=3), service="planner", reset_seq=3),
             Ack(header=Header(stamp_s=0.0, tick=-1, flight=2), service="controller", reset_seq=2)]
    gate = SimGate(3, early)
    assert not gate.acked_by(["planner", "controller"])
    gate.take(Ack(header=Header(stamp_s=0.0, tick=-1, flight=3), service="controller", reset_seq=3))
    assert gate.acked_by(["planner", "controller"])
    later = SimGate(4, early)  # an ack for the next reset, kept in the shared list while this one flies
    assert not later.acked_by(["planner"])


def test_the_sim_gate_waits_for_the_command_and_the_trajectory_it_names():
    gate = SimGate(0, [])
    h = Header(stamp_s=0.0, tick=5, flight=0)
    gate.take(RotorCommand(header=h, omega_cmd_rad_s=[1.0] * 4, saturated=False, trajectory_seq=0))
    assert not gate.command_ready(5)  # it names trajectory 0, which has not come
    traj = Trajectory(header=Header(stamp_s=0.0, tick=4, flight=0, seq=0), t0_s=0.1, durations_s=[], coeffs=[], t_traj_s=1.0, t_traj_nominal_s=1.0,
                      t_traj_lengthened=False, gate_point_m=(0.0, 0.0, 0.0), stop_point_m=(0.0, 0.0, 0.0), max_rotor_thrust_fraction=0.5)
    assert gate.take(traj) is traj and gate.command_ready(5)
    assert gate.take(RotorCommand(header=Header(stamp_s=0.0, tick=6, flight=9), omega_cmd_rad_s=[1.0] * 4, saturated=False)) is None
    assert not gate.command_ready(6)  # another flight's
    with pytest.raises(Restart):
        gate.take(_reset(7))
    gate.take(Outcome(header=Header(stamp_s=0.0, tick=-1, flight=1), run_id="t", aborted=True, reason="x"))  # another flight's abort
    with pytest.raises(Aborted):
        gate.take(Outcome(header=Header(stamp_s=0.0, tick=-1, flight=0), run_id="t", aborted=True, reason="tracker_ev went away"))


def test_a_core_that_fails_mid_flight_refuses_it_once_and_stops():
    class Failing(Echo):
        def handle(self, msg):
            if msg.header.tick == 2:
                raise RuntimeError("boom")
            return super().handle(msg)

    sensor = NodeRole("depth_sensor", lambda c, clock: Failing("sensor/depth"), ("sim/frame",), ("sensor/depth",), "sim/frame")
    port = MemoryPort("depth_sensor", list(sensor.all_outputs))
    f = _start(sensor, port)
    results = [f.take(s, m, "k") for s, m in _frames(0, range(3))]
    assert results[:2] == [f, f] and results[2] is None
    refusal = port.sent[-1][1]
    assert isinstance(refusal, Ack) and refusal.error.startswith("failed at tick 2: RuntimeError: boom") and refusal.header.flight == 0
