"""Service loops: each wraps one node core in the lockstep or realtime protocol.

Lockstep, per tick k: the sim publishes `sim/state` (k); the planner answers with its trajectory
(if it commits one) and an `Ack` (k) naming the last trajectory seq; the controller waits for that
ack (and that trajectory), then publishes `control/rotors` (k), which is its ack; the sim waits for
the command and the other services' acks (and the trajectory the command names), then steps. So
every service sees exactly what the in-process loop would, in the same order, and the flight is
bit-identical however the processes are scheduled. A `Reset` starts a flight: every loop service
acks it before the sim publishes tick 0. Realtime: the sim steps at the wall clock and applies
the newest command; the others answer the newest state.
"""

from __future__ import annotations

import time

import msgspec

from evplanner.bus.node import Node
from evplanner.messages import Ack, Header, Outcome, Reset, RotorCommand, SimState, Trajectory
from evplanner.nodes.controller import ControllerCore
from evplanner.nodes.planner import PlannerCore
from evplanner.nodes.sim import SimCore

SIM_INPUTS = ["ctl/reset", "control/rotors", "ctl/ack", "plan/trajectory"]
SIM_OUTPUTS = ["sim/state", "sim/frame", "sim/outcome", "ctl/ack"]
PLANNER_INPUTS, PLANNER_LATEST, PLANNER_OUTPUTS = ["ctl/reset"], ["sim/state"], ["plan/trajectory", "ctl/ack"]
CONTROLLER_INPUTS = ["ctl/reset", "plan/trajectory", "ctl/ack"]
CONTROLLER_LATEST, CONTROLLER_OUTPUTS = ["sim/state"], ["control/rotors", "ctl/ack"]


def _ack(node: Node, flight: int, tick: int, stamp_s: float, reset_seq: int = -1) -> None:
    published = {s: node.last_seq.get(s, -1) for s in node.outputs if s != "ctl/ack"}
    header = Header(stamp_s=stamp_s, tick=tick, flight=flight)
    node.publish("ctl/ack", Ack(header=header, service=node.service, reset_seq=reset_seq, published=published))


class _Restart(Exception):
    def __init__(self, reset: Reset):
        self.reset = reset


def serve_sim(node: Node, clock: str | None = None, max_flights: int | None = None) -> None:
    """`clock` ("lockstep"/"realtime") overrides the clock each `Reset` asks for."""
    flights = 0
    reset = None
    early_acks: list[Ack] = []  # reset acks can overtake the reset itself (they take other routes)
    while not node.stopping and (max_flights is None or flights < max_flights):
        if reset is None:
            ev = node.recv(0.2)
            if ev is not None and isinstance(ev.msg, Ack) and ev.msg.reset_seq >= 0:
                early_acks = [*early_acks[-32:], ev.msg]
            if ev is None or not isinstance(ev.msg, Reset):
                continue
            reset = ev.msg
        if clock is not None and reset.clock != clock:
            reset = msgspec.structs.replace(reset, clock=clock)
        try:
            _fly(node, reset, early_acks)
            flights += 1
            reset = None
        except _Restart as r:
            reset = r.reset


def _fly(node: Node, reset: Reset, early_acks: list[Ack]) -> None:
    del early_acks[:-32]
    rseq = reset.header.seq
    _ack(node, rseq, -1, 0.0, reset_seq=rseq)
    core = SimCore(reset.config, flight_id=rseq)
    try:
        others = [s for s in reset.loop_services if s != "controller"]
        reset_acks: set[str] = {a.service for a in early_acks if a.reset_seq == rseq}
        acks: set[tuple[str, int]] = set()
        commands: dict[int, RotorCommand] = {}
        traj_seq = -1

        def take(ev) -> None:
            nonlocal traj_seq
            m = ev.msg
            if isinstance(m, Reset):
                raise _Restart(m)
            if isinstance(m, Ack) and m.reset_seq >= 0:
                early_acks.append(m)  # possibly for a reset that is still on its way
                if m.reset_seq == rseq:
                    reset_acks.add(m.service)
            elif m.header.flight != rseq:
                return  # left over from an earlier flight
            elif isinstance(m, Ack):
                acks.add((m.service, m.header.tick))
            elif isinstance(m, RotorCommand):
                commands[m.header.tick] = m
            elif isinstance(m, Trajectory) and m.header.seq > traj_seq:
                traj_seq = m.header.seq
                core.set_trajectory(m)

        def wait(done, on_idle=None) -> bool:
            """Take events until `done()`. After a second without any, `on_idle()` (republish)."""
            idle_since = time.monotonic()
            while not done():
                ev = node.recv(0.5)
                if node.stopping:
                    return False
                if ev is not None:
                    take(ev)
                    idle_since = time.monotonic()
                elif on_idle is not None and time.monotonic() - idle_since > 1.0:
                    on_idle()
                    idle_since = time.monotonic()
            return True

        if not wait(lambda: reset_acks >= set(reset.loop_services)):
            return
        realtime = reset.clock == "realtime"
        wall0 = time.perf_counter()
        last_cmd = RotorCommand(header=core.header(), omega_cmd_rad_s=list(core.world.motors.omega_rad_s), saturated=False)
        while not core.finished:
            k = core.tick
            state = core.state()
            node.publish("sim/state", state)
            if core.is_frame_tick():
                node.publish("sim/frame", core.frame())
            if realtime:
                while (ev := node.recv(0.0)) is not None:
                    take(ev)
                last_cmd = commands.pop(max(commands), last_cmd) if commands else last_cmd
                commands.clear()
                core.step(last_cmd, strict=False)
                lag = wall0 + core.t_s - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
                continue
            # A subscriber that has just (re)connected may miss a first publication: if the tick
            # stalls, the same state goes out again (the others answer a tick once, idempotently).
            ok = wait(
                lambda k=k: k in commands and all((s, k) in acks for s in others) and commands[k].trajectory_seq <= traj_seq,
                on_idle=lambda state=state: node.publish("sim/state", state),
            )
            if not ok:
                return
            core.step(commands.pop(k))
            acks.difference_update((s, k) for s in others)
        wall = time.perf_counter() - wall0
        node.publish("sim/state", core.state())
        result = core.result()
        node.publish(
            "sim/outcome",
            Outcome(header=core.header(), run_id=reset.run_id, result=result, rtf=result.sim_time_s / max(wall, 1e-9), clock=reset.clock),
        )
    finally:
        core.close()


def serve_planner(node: Node) -> None:
    core, flight, lockstep, last_tick = None, -1, True, -1
    for ev in node:
        m = ev.msg
        if isinstance(m, Reset):
            core, flight, lockstep, last_tick = PlannerCore(m.config), m.header.seq, m.clock == "lockstep", -1
            _ack(node, flight, -1, 0.0, reset_seq=flight)
        elif isinstance(m, SimState) and core is not None and m.header.flight == flight:
            if m.header.tick > last_tick:  # a republished state is only acked again
                last_tick = m.header.tick
                traj = core.on_state(m)
                if traj is not None:
                    node.publish("plan/trajectory", traj)
            if lockstep:
                _ack(node, flight, m.header.tick, m.header.stamp_s)


def serve_controller(node: Node) -> None:
    core, flight, lockstep = None, -1, True
    waits_for_planner = True
    states: dict[int, SimState] = {}
    planner_acks: dict[int, int] = {}
    seen_traj_seq = -1  # over all flights: the planner's ack counts its publications, not per flight
    for ev in node:
        m = ev.msg
        if isinstance(m, Trajectory):
            seen_traj_seq = max(seen_traj_seq, m.header.seq)
        if isinstance(m, Reset):
            core, flight, lockstep = ControllerCore(m.config), m.header.seq, m.clock == "lockstep"
            waits_for_planner = "planner" in m.loop_services
            states.clear()
            planner_acks.clear()
            _ack(node, flight, -1, 0.0, reset_seq=flight)
            continue
        if core is None or m.header.flight != flight:
            continue
        if isinstance(m, Trajectory):
            core.on_trajectory(m)
        elif isinstance(m, Ack) and m.service == "planner" and m.reset_seq < 0:
            planner_acks[m.header.tick] = m.published.get("plan/trajectory", -1)
        elif isinstance(m, SimState):
            states[m.header.tick] = m
        if not lockstep:
            if states:
                node.publish("control/rotors", core.on_state(states.pop(max(states))))
                states.clear()
            continue
        for k in sorted(states):
            if waits_for_planner and (k not in planner_acks or planner_acks[k] > seen_traj_seq):
                break
            node.publish("control/rotors", core.on_state(states.pop(k)))
            planner_acks.pop(k, None)

