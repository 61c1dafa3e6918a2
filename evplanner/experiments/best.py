"""The best known flight of a start configuration: the whole flight as an optimal control problem.

Not a limit. IPOPT finds a local optimum of a discretised model, and the flight that the Lee
controller then flies differs from it; nothing here proves that no flight costs less. What it is:
the least-energy flight this project knows how to find, flown in the same loop as every other.

The problem (CasADi, direct multiple shooting, RK4):

- Vehicle: the Bebop 2 of `evplanner/vehicle` (mass, inertia, rotor layout, thrust and moment
  coefficients, rotor drag and rolling moment, rotor speed limits). State per node: position,
  velocity, roll/pitch/yaw (Z-Y-X), body rates and the four rotor speeds; controls: the rotor
  accelerations, held over each interval. The motors' first-order lag (`MotorLag`: time constants
  up and down, commands clipped to the speed limits) bounds what a rotor's acceleration can be:
  (w_min - w) / tau_down <= w' <= (w_headroom - w) / tau_up.
- Objective: the actuation energy of `evplanner/energy` (the BLDC model, `power_coefficients`),
  integrated from t = 0 to the end of the flight, exactly what the sim's meter integrates.
- Gate: its motion is known at t = 0 (`GateMotion`, bounces included). Between two bounces the
  ring's y is linear in time, so each bounce-free segment the crossing may fall in is solved as its
  own problem (crossing time bounded to the segment) and the best flown one is kept.
- Start: at rest, level, hovering at the start point (the sim's start), t = 0 (no hover: the gate
  is known). Crossing: the drone's centre is in the ring's plane at a free time `t_cross_s`, at a
  free point within the clearance of the ring's centre (see `clearance_m`).
- End rule, the planner's (`planner/plan.py::gate_path`): the flight stops at rest
  `stop_past_gate_m` (1 m) past the gate plane, at the crossing's y and z; the energy is metered
  until then (the sim stops metering at the trajectory's end). At the end the drone hovers level
  (rotors at the hover speed, no body rate), so the controller then only holds.

The flight: the optimum's nodes (position, velocity, acceleration) become a C2 piecewise quintic,
committed at t = 0 by an all-knowing planner core, and flown by `fly_in_process` (the sim, Lee
controller, motors and energy meter of every flight). `model_energy_j` is the optimum's energy,
`energy_j` the flown one.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np

from evplanner.config import FlightConfig
from evplanner.scenario import NO_VARIATION, Scenario


class BestParams(msgspec.Struct, frozen=True):
    """Discretisation and margins of the best-flight problem."""

    intervals_to_gate: int = 36
    intervals_after_gate: int = 14
    clearance_margin_m: float = 0.1
    """Kept free beyond the drone's half-width, for the controller's tracking error and the ring
    tube's thickness the drone crosses in a finite time while both move sideways; widened by as
    much again (twice at most) when a segment's optimum flies into the ring."""
    min_thrust_fraction: float | None = 0.1
    """Each rotor's thrust stays at or above this fraction of its maximum (None: the planner's rule,
    `PlannerParams.min_thrust_fraction`, 0.05). The energy optimum coasts on the least thrust it may
    (thrown, ballistic); at 0.05 the Lee controller loses the attitude it needs and the flight hits
    the ring (d4/y2 run 1: 230.7 J in the model, 255.5 J flown, failed), at 0.1 it flies."""
    max_thrust_fraction: float | None = None
    """... and at or below this one (None: `PlannerParams.max_thrust_fraction`)."""
    max_body_rate_rad_s: float = 1e3
    max_tilt_rad: float = 1.2
    rotor_accel_weight: float = 1e-8
    """J s^3 / rad^2 on the rotor accelerations' square: smoothness the controller can follow."""
    min_height_m: float = 0.3
    t_cross_min_s: float = 0.2
    t_cross_max_s: float = 10.0
    max_iter: int = 400
    tol: float = 1e-8


class OcpSolution(msgspec.Struct, frozen=True):
    status: str
    success: bool
    model_energy_j: float
    objective: float
    """What IPOPT minimised: the energy plus the rotor-acceleration smoothing term."""
    t_cross_s: float
    t_end_s: float
    times_s: np.ndarray
    states: np.ndarray
    """(nodes, 16): position, velocity, roll/pitch/yaw, body rates, rotor speeds."""
    controls: np.ndarray
    """(intervals, 4) rotor accelerations."""
    accel_m_s2: np.ndarray
    crossing_m: np.ndarray
    gate_y_at_crossing_m: float
    segment: int
    solve_s: float


def clearance_m(scenario: Scenario, base: FlightConfig, params: BestParams) -> float:
    """How far the drone's centre may cross from the ring's centre: the opening's radius less the
    drone's half-width (outermost rotor hub plus propeller radius, the planner's rule) less the margin."""
    from evplanner.planner.reaction import ring_clearance_m

    return ring_clearance_m(scenario.gate_params, base.drone) - params.clearance_margin_m


def gate_segments(scenario: Scenario, t_max_s: float) -> list[tuple[float, float, float, float]]:
    """Bounce-free stretches of the ring's motion up to `t_max_s`, split at its maneuver too:
    (t0, t1, y at t0, dy/dt)."""
    return scenario.gate_motion.segments(t_max_s)


def _dynamics(drone):
    """x' = f(x, u) of the Bebop 2 (CasADi), and the acceleration of a state."""
    import casadi as ca

    x = ca.SX.sym("x", 16)
    u = ca.SX.sym("u", 4)
    v, eul, wb, om = x[3:6], x[6:9], x[9:12], x[12:16]
    phi, th, psi = eul[0], eul[1], eul[2]
    cph, sph, cth, sth, cps, sps = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th), ca.cos(psi), ca.sin(psi)
    rot = ca.vertcat(
        ca.horzcat(cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph),
        ca.horzcat(sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph),
        ca.horzcat(-sth, cth * sph, cth * cph),
    )
    zb = rot[:, 2]
    w_world = rot @ wb
    kf, cd = drone.thrust_coeff_n_per_rad2_s2, drone.rotor_drag_coeff
    force = ca.vertcat(0, 0, -drone.mass_kg * drone.gravity_m_s2)
    torque = ca.SX.zeros(3)
    drag_sum = ca.SX.zeros(3)
    for i, (rotor, r_body) in enumerate(zip(drone.rotors, drone.rotor_positions_m())):
        r_w = rot @ ca.DM(r_body)
        v_hub = v + ca.cross(w_world, r_w)
        v_perp = v_hub - ca.dot(v_hub, zb) * zb
        thrust = kf * om[i] ** 2
        f_i = thrust * zb - cd * om[i] * v_perp
        force += f_i
        torque += ca.cross(r_w, f_i) - zb * rotor.spin * drone.moment_constant_m * thrust
        drag_sum += cd * om[i] * v_perp
    if cd:
        torque -= (drone.rolling_moment_coeff / cd) * drag_sum
    inertia = ca.DM(drone.inertia_kg_m2)
    tau_b = rot.T @ torque
    wdot = (tau_b - ca.cross(wb, inertia * wb)) / inertia
    p_, q_, r_ = wb[0], wb[1], wb[2]
    eul_dot = ca.vertcat(p_ + sph * sth / cth * q_ + cph * sth / cth * r_, cph * q_ - sph * r_, (sph * q_ + cph * r_) / cth)
    acc = force / drone.mass_kg
    xdot = ca.vertcat(v, acc, eul_dot, wdot, u)
    return ca.Function("f", [x, u], [xdot]), ca.Function("acc", [x], [acc])


def _power(coeffs):
    import casadi as ca

    om = ca.SX.sym("om", 4)
    wd = ca.SX.sym("wd", 4)
    c0, c1, c2, c3, c4, c5 = (float(c) for c in coeffs)
    p = ca.sum1(c0 + om * (c1 + om * (c2 + om * (c3 + om * c4))) + c5 * wd * wd)
    return ca.Function("power", [om, wd], [p])


def solve_ocp(scenario: Scenario, base: FlightConfig = FlightConfig(), params: BestParams = BestParams(),
              segment: tuple[float, float, float, float] | None = None, fixed_crossing: tuple[float, float, float] | None = None,
              guess: OcpSolution | None = None) -> OcpSolution:
    """Solve the best-flight problem with the crossing in `segment` of the gate's motion.

    `fixed_crossing` = (t_cross_s, y_m, z_m) pins the crossing instead (the perturbation bench);
    `guess` warm-starts from an earlier solution (same discretisation)."""
    import casadi as ca

    from evplanner.energy.model import power_coefficients

    drone, gate, planner = base.drone, scenario.gate_params, base.planner
    n1, n2 = params.intervals_to_gate, params.intervals_after_gate
    f, acc_of = _dynamics(drone)
    power = _power(power_coefficients(base.energy))
    hover = drone.hover_rotor_speed_rad_s
    # The planner's rule for what a commanded path may ask of a rotor (`PlannerParams`): headroom
    # on both sides for the controller's corrections (and a thrust direction it can compute).
    lo = planner.min_thrust_fraction if params.min_thrust_fraction is None else params.min_thrust_fraction
    hi = planner.max_thrust_fraction if params.max_thrust_fraction is None else params.max_thrust_fraction
    w_min, w_max = math.sqrt(lo) * drone.max_rotor_speed_rad_s, math.sqrt(hi) * drone.max_rotor_speed_rad_s
    start = np.array(scenario.start_m)
    yaw = scenario.start_yaw_rad
    if segment is None:
        segment = gate_segments(scenario, params.t_cross_max_s)[0]
    seg_t0, seg_t1, seg_y0, seg_vy = segment

    opti = ca.Opti()
    X = opti.variable(16, n1 + n2 + 1)
    U = opti.variable(4, n1 + n2)
    t1 = opti.variable()  # crossing time
    t2 = opti.variable()  # crossing to stop
    energy = 0
    smooth = 0
    for k in range(n1 + n2):
        h = (t1 / n1) if k < n1 else (t2 / n2)
        xk, uk = X[:, k], U[:, k]
        k1 = f(xk, uk)
        k2 = f(xk + h / 2 * k1, uk)
        k3 = f(xk + h / 2 * k2, uk)
        k4 = f(xk + h * k3, uk)
        opti.subject_to(X[:, k + 1] == xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        om_mid = xk[12:16] + 0.5 * h * uk  # rotor speeds are linear over an interval
        energy += h / 6 * (power(xk[12:16], uk) + 4 * power(om_mid, uk) + power(X[12:16, k + 1], uk))
        smooth += h * ca.sumsqr(uk)
        opti.subject_to(uk <= (w_max - xk[12:16]) / drone.motor_time_constant_up_s)
        opti.subject_to(uk >= (w_min - xk[12:16]) / drone.motor_time_constant_down_s)
        opti.subject_to(uk <= (w_max - X[12:16, k + 1]) / drone.motor_time_constant_up_s)
    opti.subject_to(opti.bounded(w_min, ca.vec(X[12:16, :]), w_max))
    opti.subject_to(X[2, :] >= params.min_height_m)
    opti.subject_to(opti.bounded(-params.max_tilt_rad, ca.vec(X[6:8, :]), params.max_tilt_rad))
    opti.subject_to(opti.bounded(-params.max_body_rate_rad_s, ca.vec(X[9:12, :]), params.max_body_rate_rad_s))
    x0 = np.concatenate([start, np.zeros(3), [0.0, 0.0, yaw], np.zeros(3), np.full(4, hover)])
    opti.subject_to(X[:, 0] == x0)
    xc = X[:, n1]
    opti.subject_to(xc[0] == gate.plane_x_m)
    opti.subject_to(X[0, :n1] >= gate.plane_x_m)
    opti.subject_to(X[0, n1 + 1:] <= gate.plane_x_m)
    if fixed_crossing is None:
        r = clearance_m(scenario, base, params)
        gy = seg_y0 + seg_vy * (t1 - seg_t0)
        opti.subject_to((xc[1] - gy) ** 2 + (xc[2] - gate.centre_z_m) ** 2 <= r**2)
        opti.subject_to(opti.bounded(max(seg_t0, params.t_cross_min_s), t1, seg_t1))
    else:
        tc, yc, zc = fixed_crossing
        opti.subject_to(t1 == tc)
        opti.subject_to(xc[1] == yc)
        opti.subject_to(xc[2] == zc)
    opti.subject_to(opti.bounded(0.2, t2, 5.0))
    xe = X[:, -1]
    opti.subject_to(xe[0] == gate.plane_x_m - planner.stop_past_gate_m)
    opti.subject_to(xe[1:3] == xc[1:3])
    opti.subject_to(xe[3:6] == 0)
    opti.subject_to(xe[6:9] == ca.DM([0.0, 0.0, yaw]))
    opti.subject_to(xe[9:12] == 0)
    opti.subject_to(xe[12:16] == hover)
    objective = energy + params.rotor_accel_weight * smooth
    opti.minimize(objective)
    _initial_guess(opti, X, U, t1, t2, x0, scenario, segment, fixed_crossing, guess, params, planner.stop_past_gate_m)
    opti.solver("ipopt", {"print_time": False, "expand": True}, {"print_level": 0, "max_iter": params.max_iter, "tol": params.tol, "sb": "yes"})
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        ok = True
    except RuntimeError:
        sol = opti.debug
        ok = False
    solve_s = time.perf_counter() - t0
    status = str(opti.stats().get("return_status", "unknown"))
    tc, te = float(sol.value(t1)), float(sol.value(t1 + t2))
    xs = np.array(sol.value(X)).T
    us = np.array(sol.value(U)).T
    times = np.concatenate([np.linspace(0, tc, n1 + 1), np.linspace(tc, te, n2 + 1)[1:]])
    accel = np.array([np.array(acc_of(x)).ravel() for x in xs])
    gy_c = float(np.asarray(seg_y0 + seg_vy * (tc - seg_t0)))
    return OcpSolution(status, ok, float(sol.value(energy)), float(sol.value(objective)), tc, te, times, xs, us, accel, xs[n1, :3].copy(), gy_c,
                       0, solve_s)


def _initial_guess(opti, X, U, t1, t2, x0, scenario, segment, fixed_crossing, guess, params, stop_past_m):
    """A straight flight at about 3 m/s to the ring's centre (or `guess`, an earlier solution)."""
    if guess is not None:
        opti.set_initial(X, guess.states.T)
        opti.set_initial(U, guess.controls.T)
        opti.set_initial(t1, guess.t_cross_s)
        opti.set_initial(t2, guess.t_end_s - guess.t_cross_s)
        return
    n1, n2 = params.intervals_to_gate, params.intervals_after_gate
    seg_t0, seg_t1, seg_y0, seg_vy = segment
    if fixed_crossing is None:
        tc = float(np.clip(scenario.depth_m / 3.0, max(seg_t0, params.t_cross_min_s) + 1e-3, seg_t1 - 1e-3))
        yc, zc = seg_y0 + seg_vy * (tc - seg_t0), scenario.gate.centre_z_m
    else:
        tc, yc, zc = fixed_crossing
    te = 2 * stop_past_m / 3.0 * 1.5
    cross = np.array([scenario.gate.plane_x_m, yc, zc])
    stop = cross - np.array([stop_past_m, 0.0, 0.0])
    guess_x = np.tile(x0, (n1 + n2 + 1, 1))
    for k in range(n1 + 1):
        s = k / n1
        guess_x[k, :3] = x0[:3] + (cross - x0[:3]) * s
    for k in range(1, n2 + 1):
        guess_x[n1 + k, :3] = cross + (stop - cross) * (k / n2)
    opti.set_initial(X, guess_x.T)
    opti.set_initial(U, 0.0)
    opti.set_initial(t1, tc)
    opti.set_initial(t2, te)


def solution_path(sol: OcpSolution, drone, substeps: int = 1):
    """The optimum as a C2 piecewise quintic through its states' position, velocity and
    acceleration, taken at the nodes and at `substeps` points of each interval (the problem's own
    dynamics integrated under the interval's held rotor accelerations, RK4): the controller gets the
    optimum's acceleration profile, not a spline's guess between nodes."""
    from evplanner.trajectory.path import PiecewiseQuintic
    from evplanner.trajectory.quintic import QuinticSegment

    f, acc_of = _dynamics(drone)
    ts, xs = [sol.times_s[0]], [sol.states[0]]
    for k in range(len(sol.times_s) - 1):
        h = float(sol.times_s[k + 1] - sol.times_s[k]) / substeps
        x, u = sol.states[k], sol.controls[k]
        for i in range(substeps):
            k1 = np.array(f(x, u)).ravel()
            k2 = np.array(f(x + h / 2 * k1, u)).ravel()
            k3 = np.array(f(x + h / 2 * k2, u)).ravel()
            k4 = np.array(f(x + h * k3, u)).ravel()
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            ts.append(sol.times_s[k] + (i + 1) * h)
            xs.append(sol.states[k + 1] if i == substeps - 1 else x)
    xs = np.array(xs)
    p, v = xs[:, :3], xs[:, 3:6]
    a = np.array([np.array(acc_of(x)).ravel() for x in xs])
    a[0] = a[-1] = 0.0  # rest to rest: ~1e-9 already
    segs = [QuinticSegment(float(ts[k + 1] - ts[k]), np.stack([p[k], v[k], a[k]]), np.stack([p[k + 1], v[k + 1], a[k + 1]]))
            for k in range(len(ts) - 1)]
    return PiecewiseQuintic(segs, 0.0)


class CommittedPlanner:
    """A planner core that commits `path` at the first state (t = 0): the gate is known, no hover."""

    def __init__(self, path, crossing_m: np.ndarray, t_cross_s: float):
        self.path, self.crossing_m, self.t_cross_s = path, crossing_m, t_cross_s
        self.plan = None
        self._sent = False

    def handle(self, msg):
        from evplanner.dataflow.convert import path_msg
        from evplanner.messages import Header, SimState

        if self._sent or not isinstance(msg, SimState):
            return []
        self._sent = True
        h = msg.header
        stop = [float(x) for x in self.path.sample([self.path.t_end_s])[0]]
        traj = path_msg(self.path, Header(stamp_s=h.stamp_s, tick=h.tick, flight=h.flight, source_stamp_s=h.stamp_s), tracker="best",
                        t_traj_s=self.t_cross_s, t_traj_nominal_s=self.t_cross_s, gate_point_m=[float(x) for x in self.crossing_m],
                        stop_point_m=stop, perception_started_s=h.stamp_s)
        return [("plan/trajectory", traj)]


def fly_solution(scenario: Scenario, sol: OcpSolution, base: FlightConfig = FlightConfig()):
    """Fly the optimum in the in-process loop (sim, Lee controller, motors, meter of every flight)."""
    from evplanner.dataflow.flight import fly_in_process

    cfg = msgspec.structs.replace(base, scenario=scenario, tracker="oracle", velocity_model="fixed")
    planner = CommittedPlanner(solution_path(sol, cfg.drone), sol.crossing_m, sol.t_cross_s)
    return fly_in_process(cfg, cores={"planner": planner})[0]


def as_flown(scenario: Scenario, base: FlightConfig) -> tuple[Scenario, FlightConfig]:
    """The run as its seed's variation flies it (known at t = 0, like the gate's motion), and a
    base that flies exactly that, with no second draw. Applied twice, it changes nothing."""
    world = msgspec.structs.replace(base, scenario=scenario).world
    return world, msgspec.structs.replace(base, scenario=world, variation=NO_VARIATION)


def best_flight(scenario: Scenario, base: FlightConfig = FlightConfig(), params: BestParams = BestParams()) -> dict:
    """The best known flight: each bounce-free segment's optimum, flown; the least flown energy
    among the successful ones (the winner's figures, with every candidate's).

    Segments are tried in time order; one that starts later than the best flown energy would buy
    in hover (`hover_power_w`) is skipped: a heuristic, like everything here a best known, not a bound."""
    from evplanner.energy.model import hover_power_w

    t0 = time.perf_counter()
    scenario, base = as_flown(scenario, base)
    hover_w = hover_power_w(base.drone, base.energy)
    candidates = []
    for i, seg in enumerate(gate_segments(scenario, params.t_cross_max_s)):
        best_j = min((r.energy_j for _, r, _ in candidates if r is not None and r.success), default=math.inf)
        if seg[1] <= params.t_cross_min_s or hover_w * seg[0] >= best_j:
            continue
        candidates.append(_fly_segment(scenario, base, params, seg, i))
    flown = [(s, r, m) for s, r, m in candidates if r is not None and r.success]
    report = {"scenario": {k: v for k, v in msgspec.structs.asdict(scenario).items() if k != "gate"},
              "clearance_m": clearance_m(scenario, base, params), "params": msgspec.structs.asdict(params), "lower_bound_j": None,
              "bound": "none: IPOPT finds a local optimum of a discretised model; this is the best known flight, not a limit",
              "candidates": [{"segment": s.segment, "status": s.status, "model_energy_j": s.model_energy_j,
                              "energy_j": None if r is None else r.energy_j, "success": bool(r is not None and r.success),
                              "t_cross_s": s.t_cross_s, "solve_s": s.solve_s, "clearance_margin_m": m} for s, r, m in candidates]}
    if not flown:
        return {**report, "success": False, "energy_j": None, "model_energy_j": None, "crossing_offset_m": None, "t_cross_s": None,
                "wall_s": time.perf_counter() - t0, "solution": None}
    sol, r, margin = min(flown, key=lambda c: c[1].energy_j)
    return {**report, **best_fields(scenario, sol, r, base.drone), "clearance_margin_m": margin,
            "clearance_m": clearance_m(scenario, base, msgspec.structs.replace(params, clearance_margin_m=margin)),
            "wall_s": time.perf_counter() - t0, "solution": sol}


def _fly_segment(scenario: Scenario, base: FlightConfig, params: BestParams, seg, i: int, widenings: int = 2):
    """A segment's optimum, flown; when the flight touches the ring, solved again with the margin
    widened by `clearance_margin_m` each time (up to `widenings` times, warm-started): the
    controller's tracking error at the crossing is what the margin is for."""
    sol, r, margin = None, None, params.clearance_margin_m
    for _ in range(widenings + 1):
        p = msgspec.structs.replace(params, clearance_margin_m=margin)
        sol = msgspec.structs.replace(solve_ocp(scenario, base, p, seg, guess=sol if sol is not None and sol.success else None), segment=i)
        r = fly_solution(scenario, sol, base) if sol.success else None
        if r is not None and (r.success or not r.collided):
            break
        margin += params.clearance_margin_m
    return sol, r, margin


def perturbed_flights(scenario: Scenario, best: dict, count: int, seed: int, base: FlightConfig = FlightConfig(),
                      params: BestParams = BestParams(), crossing_m: float = 0.1, time_fraction: float = 0.05, on_flight=None) -> list[dict]:
    """`count` flights of the problem re-solved with its crossing pinned near the optimum's (y and z
    each uniform within +-`crossing_m`, the time within +-`time_fraction`), warm-started from it and
    flown in the same loop: whether the optimum is a local one in the simulator too."""
    sol: OcpSolution = best["solution"]
    scenario, base = as_flown(scenario, base)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        dy, dz = rng.uniform(-crossing_m, crossing_m, 2)
        dt = rng.uniform(-time_fraction, time_fraction)
        pin = (sol.t_cross_s * (1 + dt), float(sol.crossing_m[1] + dy), float(sol.crossing_m[2] + dz))
        p = solve_ocp(scenario, base, params, fixed_crossing=pin, guess=sol)
        r = fly_solution(scenario, p, base) if p.success else None
        row = {"k": k, "dy_m": float(dy), "dz_m": float(dz), "dt_fraction": float(dt), "solver_status": p.status,
               "model_energy_j": p.model_energy_j, "success": bool(r is not None and r.success),
               "energy_j": None if r is None else r.energy_j, "ratio_to_best": None if r is None else r.energy_j / best["energy_j"]}
        out.append(row)
        if on_flight is not None:
            on_flight(row)
    return out


def sweep_row(scenario: Scenario, base: FlightConfig) -> dict:
    """The best known flight as a sweep row (the fields of a flight's row, plus the model's)."""
    b = best_flight(scenario, base)
    if not b["success"]:
        return {"success": False}
    keep = ("success", "collided", "crossed_inside", "energy_j", "hover_energy_j", "flight_energy_j", "hover_time_s", "min_clearance_m",
            "max_tracking_error_m", "saturated_fraction", "model_energy_j", "crossing_offset_m", "t_cross_s")
    return {**{k: b[k] for k in keep}, "perception_time_s": 0.0, "t_traj_s": b["t_cross_s"], "detections_used": 0,
            "flight_time_s": b["t_end_s"], "gate_y_at_crossing_m": b["gate_y_at_crossing_m"], "solver_status": b["solver_status"]}


def best_fields(scenario: Scenario, sol: OcpSolution, r, drone) -> dict:
    """The figures of one flown optimum."""
    offset = float(math.hypot(sol.crossing_m[1] - sol.gate_y_at_crossing_m, sol.crossing_m[2] - scenario.gate.centre_z_m))
    return {"success": bool(r.success), "energy_j": r.energy_j, "model_energy_j": sol.model_energy_j,
            "model_vs_flown": r.energy_j / sol.model_energy_j - 1.0, "hover_energy_j": r.hover_energy_j,
            "flight_energy_j": r.flight_energy_j, "hover_time_s": r.hover_time_s, "t_cross_s": sol.t_cross_s, "t_end_s": sol.t_end_s,
            "crossing_offset_m": offset, "crossing_offset_flown_m": r.crossing_offset_m, "crossing_point_m": [float(x) for x in sol.crossing_m],
            "gate_y_at_crossing_m": sol.gate_y_at_crossing_m, "min_clearance_m": r.min_clearance_m,
            "max_tracking_error_m": r.max_tracking_error_m, "saturated_fraction": r.saturated_fraction, "collided": r.collided,
            "crossed_inside": r.crossed_inside, "solver_status": sol.status, "solve_s": sol.solve_s, "segment": sol.segment,
            "max_rotor_speed_fraction": float(sol.states[:, 12:16].max()) / drone.max_rotor_speed_rad_s}
def fly_centre_crossing(scenario: Scenario, speed_m_s: float, base: FlightConfig = FlightConfig()):
    """The centre-crossing reference's flight: the planner's minimum-jerk path through the ring's centre at
    t_traj = depth / `speed_m_s`, planned at t = 0 on the true gate motion (no hover)."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.planner import PlannerCore
    from evplanner.planner.oracle import TruthEstimator

    scenario, base = as_flown(scenario, base)
    cfg = msgspec.structs.replace(base, scenario=scenario, tracker="oracle", velocity_model=f"fixed:{speed_m_s:.6g}")
    planner = PlannerCore(cfg)
    planner.estimator = TruthEstimator(scenario.gate_motion)
    return fly_in_process(cfg, cores={"planner": planner})[0]


def centre_crossing_search(scenario: Scenario, speeds_m_s=tuple(0.5 * k for k in range(2, 17)), refine_steps: int = 6,
                           base: FlightConfig = FlightConfig()) -> dict:
    """The centre-crossing baseline (`eval limit`; no "physical limit", since ordinary off-centre
    flights beat it): the least energy over successful centre-crossing flights at the
    grid's speeds, refined by golden section between the best speed's neighbours."""
    tried: dict[float, object] = {}

    def energy(v: float) -> float:
        if v not in tried:
            tried[v] = fly_centre_crossing(scenario, v, base)
        r = tried[v]
        return r.energy_j if r.success else math.inf

    grid = sorted(speeds_m_s)
    best = min(grid, key=energy)
    if math.isinf(energy(best)):
        return {"energy_j": None, "speed_m_s": None, "flights": len(tried)}
    i = grid.index(best)
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    g = (math.sqrt(5) - 1) / 2
    for _ in range(refine_steps):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if energy(a) <= energy(b):
            hi = b
        else:
            lo = a
    v = min(tried, key=energy)
    return {"energy_j": tried[v].energy_j, "speed_m_s": v, "flights": len(tried)}
