"""A run's variation: what differs between two real runs of one start configuration (without it,
seeds 0, 1 and 7 fly the same EV flight to 1e-9 J, and a sample of runs is one flight)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from evplanner.config import FlightConfig
from evplanner.errors import ConfigError
from evplanner.scenario import DEPTH_RANGE_M, NO_VARIATION, PathStart, RunVariation, Scenario
from evplanner.world.gate import GateMotion

seeds = st.integers(0, 2**32 - 1)
scenarios = st.builds(
    Scenario,
    depth_m=st.floats(1.0, 10.0),
    drone_y_m=st.floats(-3.0, 3.0),
    gate_y_m=st.floats(-2.0, 2.0),
    gate_speed_m_s=st.floats(0.0, 4.0),
    gate_direction=st.sampled_from([-1, 1]),
)


@settings(max_examples=300, deadline=None)
@given(scenarios, seeds)
def test_a_realized_run_is_a_valid_scenario_within_three_sigma_of_the_nominal(sc, seed):
    v = RunVariation()
    w = sc.realized(seed, v)  # __post_init__ checks every bound again
    d = v.draws(seed)
    assert all(abs(x) <= 3 * s + 1e-12 for x, s in zip(d.values(), [v.gate_phase_m, v.gate_speed_frac, v.gate_plane_x_m, v.gate_centre_z_m,
                                                                       v.drone_start_m, v.drone_start_m, v.drone_start_m, v.drone_yaw_rad]))
    assert abs(w.start_m[1] - sc.start_m[1]) <= 3 * v.drone_start_m + 1e-12
    assert abs(w.start_m[2] - sc.start_m[2]) <= 3 * v.drone_start_m + 1e-12
    lo, hi = DEPTH_RANGE_M
    if lo + 0.2 < sc.depth_m < hi - 0.2:  # not clipped: the drone's take-off x moved by its own draw
        assert w.start_m[0] - sc.start_m[0] == pytest.approx(d["drone_x_m"], abs=1e-9)
    assert abs(w.yaw_offset_rad) <= 3 * v.drone_yaw_rad + 1e-12
    assert w.gate.outer_diameter_m == sc.gate.outer_diameter_m and w.gate.half_range_m == sc.gate.half_range_m


@settings(max_examples=300, deadline=None)
@given(scenarios.filter(lambda s: s.gate_speed_m_s > 0.05), seeds)
def test_the_gate_start_phase_is_the_nominal_motion_shifted_in_time_bounces_included(sc, seed):
    """With only the phase varied, the realized gate is the nominal one seen a time delta/v later
    (earlier for delta < 0), through any bounce: y and direction both follow the triangle wave."""
    v = msgspec.structs.replace(NO_VARIATION, gate_phase_m=0.3)
    w = sc.realized(seed, v)
    shift_s = v.draws(seed)["gate_phase_m"] / sc.gate_speed_m_s
    nominal, flown = GateMotion(sc.gate_params, sc.gate_y_m, sc.gate_direction), GateMotion(w.gate_params, w.gate_y_m, w.gate_direction)
    t = np.linspace(0.0, 6.0, 61)
    assert np.allclose(flown.y_m(t), nominal.y_m(t + shift_s), atol=1e-9)


@given(scenarios, seeds)
def test_no_variation_flies_the_nominal_scenario_and_a_path_start_never_varies(sc, seed):
    assert sc.realized(seed, NO_VARIATION) is sc
    assert FlightConfig(scenario=sc, seed=seed, variation=NO_VARIATION).world == sc
    p = PathStart(**msgspec.structs.asdict(sc))
    assert p.realized(seed, RunVariation()) is p


def test_the_same_seed_gives_the_same_run_and_other_seeds_other_runs():
    sc = Scenario()
    runs = [FlightConfig(scenario=sc, seed=s).world for s in range(50)]
    assert FlightConfig(scenario=sc, seed=7).world == runs[7]
    assert len({(r.gate_y_m, r.drone_y_m, r.yaw_offset_rad) for r in runs}) == 50
    # The draws have the stated spread (50 seeds: the sample std within 35 % of sigma).
    dy = np.array([r.drone_y_m for r in runs])
    assert 0.65 * 0.05 < dy.std() < 1.35 * 0.05


@pytest.mark.parametrize("bad", [{"gate_phase_m": -0.1}, {"drone_start_m": math.nan}, {"gate_speed_frac": 0.5}, {"drone_yaw_rad": 0.5}])
def test_a_variation_out_of_its_bounds_is_refused(bad):
    with pytest.raises(ConfigError):
        RunVariation(**bad)


def test_three_seeds_give_three_distinct_ev_flights_and_the_sim_flies_the_realized_world():
    """EV flights with seeds 0, 1 and 7, which the nominal world flies alike (to 1e-9 J): each seed
    is its own run: energies at least 0.5 J apart, and each flight starts where its run put it."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.dataflow.sim import SimCore

    energies = []
    for seed in (0, 1, 7):
        cfg = FlightConfig(seed=seed, tracker="ev", velocity_model="pgnn")
        r = fly_in_process(cfg)[0]
        assert r.success
        energies.append(r.energy_j)
        sim = SimCore(cfg)
        assert np.allclose(sim.world.state().pos, cfg.world.start_m, atol=1e-6)
        assert sim.motion.y0_m == cfg.world.gate_y_m and sim.motion.params.plane_x_m == cfg.world.gate.plane_x_m
    gaps = np.diff(sorted(energies))
    assert gaps.min() > 0.5, energies


def test_the_report_counts_a_flight_flown_again_under_another_seed_once():
    """Runs under other seeds can fly one flight (seeds 0, 1, 7 in the nominal world): the report
    must count distinct flights and compute ratio intervals over distinct pairs, not over runs."""
    from evplanner.experiments.report import _distinct, _pairs

    def row(tracker, run, energy, start="d4/y0"):
        return {"start": start, "cell": None, "depth_m": 4.0, "drone_y_m": 0.0, "gate_y_m": 2.0, "gate_direction": -1, "gate_speed_m_s": 0.8,
                "run": run, "tracker": tracker, "success": True, "energy_j": energy, "t_traj_s": 1.3, "hover_time_s": 0.3}

    same = [row("ev", k, 251.03282184909838) for k in range(3)] + [row("depth", k, 256.0) for k in range(3)]
    assert _distinct([r for r in same if r["tracker"] == "ev"]) == 1
    assert _pairs(same, {"tracker": "depth"}, {"tracker": "ev"}) == [256.0 / 251.03282184909838]
    varied = [row("ev", k, 250.0 + k) for k in range(3)] + [row("depth", k, 256.0 + 2 * k) for k in range(3)]
    assert _distinct([r for r in varied if r["tracker"] == "ev"]) == 3
    assert len(_pairs(varied, {"tracker": "depth"}, {"tracker": "ev"})) == 3
    # The same flights at another start are other units.
    other = [dict(r, start="d5/y0") for r in same]
    assert len(_pairs(same + other, {"tracker": "depth"}, {"tracker": "ev"})) == 2


def test_no_two_random_sources_of_a_run_share_a_stream():
    """Two generators on one stream draw the same numbers (the variation and the EV tracker's
    latency would then be correlated): every source has a stream of its own."""
    from evplanner.seeds import STREAMS, rng

    assert len(set(STREAMS.values())) == len(STREAMS)
    firsts = {name: rng(7, name).random() for name in STREAMS}
    assert len(set(firsts.values())) == len(STREAMS)


def test_a_reset_without_its_world_flies_the_nominal_scenario_in_every_service():
    """A reset with no `world` (in a recording from before runs varied) flew the nominal
    scenario, so decoding one gives a config with no variation (what every replaying service flies)
    and that scenario as its world; a reset that names its world keeps its config's variation."""
    from evplanner.messages import Header, Reset, decode, encode

    sc = Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1)
    config = FlightConfig(scenario=sc, seed=7, tracker="ev")
    assert config.world != sc  # the default variation moves it
    old = decode(encode({"type": "reset", "header": {"stamp_s": 0.0, "tick": -1}, "run_id": "r", "config": msgspec.to_builtins(config)}), Reset)
    assert old.config.variation == NO_VARIATION and old.config.world == sc == old.world == old.flown
    new = decode(encode(Reset(header=Header(stamp_s=0.0, tick=-1), run_id="r", config=config, world=config.world)), Reset)
    assert new.config == config and new.world == config.world != sc
