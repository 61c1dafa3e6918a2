"""The PgNN: the energy fits' maths, the shipped dataset and models, training, the service."""


import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner.pgnn.dataset import DepthFit, Sample, coeffs_at, fit_depth, minimise


@given(st.floats(1.5, 14.0), st.floats(1.0, 50.0), st.floats(50.0, 500.0))
def test_minimise_finds_the_vertex_of_an_interior_minimum(v0, a, c):
    coeffs = [c + a * v0**2, -2 * a * v0, a, 0, 0, 0]  # a (v - v0)^2 + c
    v, interior = minimise(coeffs, 1.0, 16.0)
    assert interior and v == pytest.approx(v0, abs=1e-6)


@given(st.floats(1.0, 100.0), st.floats(1.1, 16.0))
def test_minimise_reports_a_boundary_minimum_of_a_falling_curve(slope, v_hi):
    v, interior = minimise([1000.0, -slope, 0, 0, 0, 0], 1.0, v_hi)
    assert not interior and v == v_hi


def _fit(depth, c0):
    return DepthFit(depth, [c0, -1.0, 0.1, 0, 0, 0], 1.0, 5.0, 5.0, 0.0, True, 0.0)


@given(st.floats(1.0, 3.0))
def test_coefficients_between_depths_interpolate_linearly_and_hit_the_fits(d):
    fits = [_fit(1.0, 100.0), _fit(3.0, 300.0)]
    c = coeffs_at(fits, d)
    assert c[0] == pytest.approx(100.0 * d) and c[1] == -1.0
    np.testing.assert_array_equal(coeffs_at(fits, 1.0), fits[0].coeffs)
    np.testing.assert_array_equal(coeffs_at(fits, 0.2), fits[0].coeffs)  # clamped outside


def test_a_fit_uses_only_trackable_flights_and_reports_its_error():
    v = np.arange(1.0, 6.01, 0.5)
    e = 400 / v + 20 * v**2  # minimum at v = (10)^(1/3) = 2.15
    samples = [Sample(4.0, float(x), 4.0 / x, float(y), float(y), 0.01, 0.0, True) for x, y in zip(v, e)]
    samples.append(Sample(4.0, 8.0, 0.5, 1.0, 500.0, 3.0, 0.6, False))  # untrackable and absurd: ignored
    f = fit_depth(samples)
    assert f.interior and f.v_star_m_s == pytest.approx(10 ** (1 / 3), abs=0.05)
    assert f.v_max_m_s == 6.0 and f.rms_rel_error < 0.01


# -- the shipped dataset and models -------------------------------------------------------------

@pytest.fixture(scope="module")
def shipped():
    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load

    return load(files.DATASET)


def test_the_shipped_sweep_has_a_minimum_at_every_depth_and_fits_within_2_percent(shipped):
    assert [f.depth_m for f in shipped.fits] == [float(d) for d in range(1, 11)]
    for f in shipped.fits:
        assert f.rms_rel_error <= 0.02, f
        assert f.interior or f.v_star_m_s in (f.v_min_m_s, f.v_max_m_s), f
        trackable = [s for s in shipped.samples if s.depth_m == f.depth_m and s.trackable]
        flown_best = min(trackable, key=lambda s: s.energy_j)
        assert abs(flown_best.speed_m_s - f.v_star_m_s) <= 0.5, f  # the fit's minimum is where the flights' is
    # more depth, more energy and a faster best speed (the paper's figure, in numbers)
    v = [f.v_star_m_s for f in shipped.fits]
    e = [f.energy_at_v_star_j for f in shipped.fits]
    assert v == sorted(v) and e == sorted(e)
    assert sum(not s.trackable for s in shipped.samples) > 0  # marked, not dropped


def _sample_differences(got, want, same: bool) -> list[str]:
    """A flown sample against the shipped one: bit for bit on the machine that flew the dataset,
    elsewhere every number within `machine.CROSS_MACHINE_RTOL` (1e-9 relative) and the same
    outcome (`trackable`)."""
    from evplanner.machine import differences

    return differences(msgspec.structs.asdict(got), msgspec.structs.asdict(want), same)


def test_a_dataset_sample_is_the_closed_loop_flight_it_claims(shipped):
    """Deterministic, and the shipped file is what the code flies: bit for bit on the machine the
    dataset records (`Dataset.machine`), within 1e-9 relative with the same outcome elsewhere
    (another CPU gave 220.65063973468375 J for 220.65063973468293 J: 3.7e-15)."""
    from evplanner.experiments.energy_sweep import fly_sample
    from evplanner.machine import same_machine

    s = next(s for s in shipped.samples if s.depth_m == 4.0 and s.speed_m_s == 3.0)
    again = fly_sample(4.0, 3.0, shipped.params)
    assert _sample_differences(again, s, same_machine(shipped.machine)) == []
    assert _sample_differences(again, s, same=False) == []  # and the rule for other machines holds here too


def test_the_cross_machine_sample_rule_passes_a_1e_12_perturbation_and_fails_a_1e_6_one(shipped):
    """The flight's input, the drone's mass (in the physics and the controller), perturbed at
    1e-12 relative, as another CPU's last bits perturb every step, stays within the cross-machine
    rule; at 1e-6 it is a real deviation and fails. (Not the speed: it sets the path's duration,
    and a duration 1e-12 shorter can end the path a physics tick earlier, a discrete change no
    rounding makes.)"""
    from evplanner.config import FlightConfig
    from evplanner.experiments.energy_sweep import fly_sample

    def heavier(rel):
        cfg = FlightConfig()
        return fly_sample(4.0, 3.0, shipped.params, msgspec.structs.replace(cfg, drone=msgspec.structs.replace(cfg.drone, mass_kg=cfg.drone.mass_kg * (1 + rel))))

    s = next(s for s in shipped.samples if s.depth_m == 4.0 and s.speed_m_s == 3.0)
    tiny, real = heavier(1e-12), heavier(1e-6)
    assert tiny.energy_j != s.energy_j  # the perturbation reached the flight
    assert _sample_differences(tiny, s, same=False) == []
    bad = _sample_differences(real, s, same=False)
    assert any(line.startswith("energy_j") for line in bad), bad
    assert _sample_differences(msgspec.structs.replace(s, energy_j=s.energy_j * (1 + 1e-12)), s, same=False) == []
    assert _sample_differences(msgspec.structs.replace(s, energy_j=s.energy_j * (1 + 1e-12)), s, same=True) != []
    assert _sample_differences(msgspec.structs.replace(s, trackable=not s.trackable), s, same=False) != []


@pytest.mark.parametrize("name", ["pgnn", "ann", "interp"])
def test_shipped_models_reproduce_their_training_labels(shipped, name):
    from evplanner.pgnn.speeds import answer

    for f in shipped.fits:
        r = answer(f.depth_m, name)
        assert r.error is None and not r.extrapolated
        assert r.speed_m_s == pytest.approx(f.v_star_m_s, rel=0.02)
        assert r.t_traj_s == pytest.approx(f.depth_m / r.speed_m_s)


@pytest.mark.parametrize("bad", [0.0, -3.0, float("nan"), float("inf"), "4", None, True])
def test_bad_depths_get_an_error_reply_never_a_number(bad):
    from evplanner.pgnn.speeds import answer

    r = answer(bad, "pgnn")
    assert r.error and "depth" in r.error and r.speed_m_s is None and r.t_traj_s is None


def test_far_depths_are_clamped_and_flagged_and_unknown_models_refused():
    from evplanner.pgnn.speeds import answer

    far, edge = answer(40.0, "pgnn"), answer(10.0, "pgnn")
    assert far.extrapolated and not edge.extrapolated and far.speed_m_s == edge.speed_m_s
    assert answer(4.0, "gpt").error.startswith("unknown velocity model")


@pytest.fixture
def torch_threads():
    """Run with torch on n intra-op threads, restored after: a training's floats depend on it."""
    import torch

    before = torch.get_num_threads()
    yield torch.set_num_threads
    torch.set_num_threads(before)


def _recipe(name: str):
    from evplanner.pgnn.model import TrainParams

    return TrainParams() if name == "pgnn" else TrainParams(physics_lambda=0.0)  # `pgnn train`, --lambda 0 for the ANN


CROSS_MACHINE_SPEED_RTOL = 0.01
"""A model retrained on another machine answers within 1 % of the shipped model's speed at every
depth 1..10 m. Its weights are no test there: 2000 epochs of Adam grow last-bit differences
into weights up to 0.4 apart (a batch norm's variance, measured on an AMD EPYC against the
shipped files) that still answer within 0.5 %."""
CROSS_MACHINE_ENERGY_REGRET = 0.001
"""...and the energy its speeds cost (the dataset's E(v) fits) is within 0.1 % of the shipped
model's, at every depth (the regret bounds are 1 % mean, 3 % max)."""


def _cross_machine_differences(fresh, ship, ds) -> list[str]:
    """The rule for a model trained on another machine: outcomes, not bits (see the constants)."""
    from evplanner.pgnn.dataset import coeffs_at

    out = []
    for d in np.linspace(1.0, 10.0, 91):
        vf, vs = fresh.speed_m_s(float(d))[0], ship.speed_m_s(float(d))[0]
        if abs(vf / vs - 1) > CROSS_MACHINE_SPEED_RTOL:
            out.append(f"{d:.1f} m: speed {vf:.4f} against {vs:.4f} m/s")
        c = coeffs_at(ds.fits, float(d))
        ef, es = np.polynomial.polynomial.polyval(vf, c), np.polynomial.polynomial.polyval(vs, c)
        if ef / es - 1 > CROSS_MACHINE_ENERGY_REGRET:
            out.append(f"{d:.1f} m: energy {ef:.2f} against {es:.2f} J")
    for f in ds.fits:  # and it still learnt its labels
        if abs(fresh.speed_m_s(f.depth_m)[0] / f.v_star_m_s - 1) > 0.02:
            out.append(f"label {f.depth_m:g} m missed")
    return out


@pytest.mark.parametrize("name", ["pgnn", "ann"])
def test_training_reproduces_the_shipped_weights_bit_for_bit_on_their_machine_and_their_outcomes_elsewhere(shipped, name, torch_threads):
    """The shipped files are what the code trains: seeded training with the recorded thread count
    (2), on the machine the files record (`machine` in their JSON), gives their weights exactly (another
    thread count sums in another order and lands up to 1 % away: see the next test); on any other
    machine it gives their outcomes (`_cross_machine_differences`). 4 s quiet; 50-80 s while other
    processes load the 2 cores (two torch threads then wait on each other)."""
    import torch

    from evplanner.machine import same_machine
    from evplanner.pgnn.model import train
    from evplanner.pgnn.speeds import model

    ship = model(name)
    assert ship.info.params == _recipe(name) and ship.machine and ship.torch_threads == 2
    torch_threads(ship.torch_threads)
    fresh = train(shipped, _recipe(name))
    assert _cross_machine_differences(fresh, ship, shipped) == []
    if not same_machine(ship.machine):
        return
    a, b = fresh.net.state_dict(), ship.net.state_dict()
    assert list(a) == list(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k  # batch-norm statistics included
    info = lambda m: {k: v for k, v in msgspec.structs.asdict(m.info).items() if k != "train_seconds"}  # noqa: E731
    assert info(fresh) == info(ship)


def test_the_cross_machine_training_rule_passes_labels_perturbed_at_1e_12_and_fails_a_real_deviation(shipped, torch_threads):
    """Training on labels perturbed at 1e-12 relative (what another CPU's last bits do to the
    dataset), and on one thread (another summation order, as another CPU's kernels have), gives
    other weights but the shipped model's outcomes; a model 2 % off does not pass."""
    from evplanner.pgnn.model import train
    from evplanner.pgnn.speeds import model

    ship = model("pgnn")
    fits = [msgspec.structs.replace(f, v_star_m_s=f.v_star_m_s * (1 + 1e-12 * (-1) ** i)) for i, f in enumerate(shipped.fits)]
    torch_threads(1)
    fresh = train(msgspec.structs.replace(shipped, fits=fits), _recipe("pgnn"))
    assert _cross_machine_differences(fresh, ship, shipped) == []
    assert any(not np.array_equal(a.detach().numpy(), b.detach().numpy()) for a, b in zip(fresh.net.state_dict().values(), ship.net.state_dict().values()))
    off = type(ship)(msgspec.structs.replace(ship.info, output_mean=ship.info.output_mean * 1.02, output_std=ship.info.output_std * 1.02), ship.net)
    assert _cross_machine_differences(off, ship, shipped) != []


def test_a_full_training_takes_well_under_a_minute_and_gives_the_shipped_speeds(shipped, torch_threads):
    """Timed here, not read from the shipped metadata: the PgNN's 2000 epochs on one thread
    (about 3 s quiet; one thread so a busy machine cannot oversubscribe it) against the 1 min
    target. Its speeds agree with the shipped model's to 0.25 % (bound 0.5 %; without the
    batch-norm calibration, say, they are up to 6 % off)."""
    import time

    from evplanner.pgnn.model import train
    from evplanner.pgnn.speeds import model

    torch_threads(1)
    t0 = time.perf_counter()
    fresh = train(shipped, _recipe("pgnn"))
    elapsed = time.perf_counter() - t0
    assert 0 < fresh.info.train_seconds <= elapsed < 60.0
    depths = np.linspace(1.0, 10.0, 91)
    v_fresh = np.array([fresh.speed_m_s(float(d))[0] for d in depths])
    v_ship = np.array([model("pgnn").speed_m_s(float(d))[0] for d in depths])
    np.testing.assert_allclose(v_fresh, v_ship, rtol=0.005)


def test_pgnn_eval_runs_end_to_end_past_the_depth_cameras_range_and_meets_its_regret_bounds(tmp_path):
    """`pgnn eval` on a small case: held-out depth 8.5 m, whose rest-to-rest path starts 10.5 m
    from the (moved-away) gate's plane, past the depth camera's 10 m range, which bounds a gate
    flight's start and not a path's (the next test). Dense sweep 4..5.5 m/s at 0.1 m/s around the
    best speed (4.6 m/s; the full sweep's 1..8 m/s gives the same best). Regret bounds: mean <= 1 %,
    max <= 3 % (the full 9-depth figures: docs/pgnn/eval-*.json)."""
    import json
    import subprocess
    import sys

    from evplanner.experiments.pgnn_eval import within_bounds

    args = ["pgnn", "eval", "--depths", "8.5", "--speeds", "4:5.5", "--step", "0.1", "--sizes", "", "--workers", "1",
            "--plot-dir", str(tmp_path), "--json"]
    p = subprocess.run([sys.executable, "-m", "evplanner", *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    best = r["pgnn"]["per_depth"]["8.5"]
    assert 4.0 < best["v_best_m_s"] < 5.5  # an interior best: the window holds the minimum
    for name in ("pgnn", "ann", "interp"):
        assert r[name]["untrackable"] == 0 and 0.0 <= r[name]["max_regret"] <= 0.03 and r[name]["mean_regret"] <= 0.01, name
        assert r["bounds"][name] is True and within_bounds(r[name])
    assert best["energy_j"] >= best["best_energy_j"] and best["regret"] == pytest.approx(best["energy_j"] / best["best_energy_j"] - 1)
    assert not within_bounds({"mean_regret": 0.0100001, "max_regret": 0.0})  # computed, not rounded: 1.00001 % is over
    assert all((tmp_path / f).stat().st_size > 5_000 for f in ("energy_vs_speed.png", "predicted_vs_best_speed.png"))


def test_a_tracking_flight_has_no_depth_camera_bound_but_a_gate_flight_keeps_it():
    """The depth camera's 1..10 m range bounds where a gate flight may start (beyond it the
    depth tracker cannot range the ring); a tracking flight (`PathStart`: the gate 1 km off)
    only places its start, so the energy sweep's 10 m path (12 m from the gate's plane) flies."""
    from evplanner.errors import ConfigError
    from evplanner.scenario import PathStart, Scenario

    with pytest.raises(ConfigError, match="depth camera's range"):
        Scenario(depth_m=10.5)
    assert PathStart(depth_m=12.0).start_m[0] == 10.0
    with pytest.raises(ConfigError, match="finite"):
        PathStart(depth_m=float("nan"))
    with pytest.raises(ConfigError, match="height"):
        PathStart(depth_m=12.0, drone_z_m=9.0)
