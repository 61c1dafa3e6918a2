"""The shipped experiments, their settings, their smoke versions and the report (`evplanner report`)."""

import json
import shutil
from pathlib import Path

import msgspec
import numpy as np
import pytest

from evplanner.config import FlightConfig
from evplanner.dataflow.flight import fly_in_process
from evplanner.errors import ConfigError
from evplanner.experiments.report import headline_table, load_results, write_report
from evplanner.experiments.sweep import Experiment, Part, flight_config_of, load_experiment, run_sweep, start_of
from evplanner.scenario import paper_scenarios

REPO = Path(__file__).resolve().parents[1]
SHIPPED = ("paper-table", "energy", "ablation", "tracking", "commit-rule", "latency", "stress", "maneuver")
SMALL = REPO / "tests" / "data" / "results-smoke"


def test_every_shipped_experiment_loads_with_its_full_grid():
    sizes = {name: load_experiment(REPO / "experiments" / f"{name}.toml").flights() for name in SHIPPED}
    assert len(sizes["paper-table"]) == 15 * 10 * 3
    assert len(sizes["energy"]) == 25 * 10 * 4
    assert len(sizes["ablation"]) == 25 * 3 * 2 * 4
    assert len(sizes["maneuver"]) == 15 * 4 * 2 * 2 + 10 * 6 * 6 * 3  # the table both ways; 10 starts x 6 leads x 6 dv x 3 arms
    assert {f["cell"] for f in sizes["paper-table"]} == {name for name, _ in paper_scenarios()}
    assert len({(f["depth_m"], f["drone_y_m"]) for f in sizes["energy"]}) == 25
    lat = sizes["latency"]
    assert max(f["depth_extra_latency_ms"] for f in lat) >= 2000 and max(f["ev_extra_latency_ms"] for f in lat) == 100
    stress = {f["part"] for f in sizes["stress"]}
    assert stress == {"gate-speed", "far", "event-noise", "depth-noise", "contrast", "dim"}


def test_a_cell_spreads_its_runs_over_its_sign_and_direction_variants():
    variants = [sc for name, sc in paper_scenarios() if name == "d5/row1"]
    assert len(variants) == 8
    settings = {"cell": "d5/row1", "start": "", "gate_speed_m_s": 0.8}
    got = [start_of(settings, run) for run in range(10)]
    want = [variants[r % 8] for r in range(10)]
    assert [(g["depth_m"], g["drone_y_m"], g["gate_y_m"], g["gate_direction"]) for g in got] == [
        (v.depth_m, v.drone_y_m, v.gate_y_m, v.gate_direction) for v in want]
    start = start_of({"cell": "", "start": "d3/y-1", "gate_speed_m_s": 0.8}, 0)
    assert (start["depth_m"], start["drone_y_m"], start["gate_y_m"]) == (3.0, -1.0, 1.0)  # the table: drone -+1 -> ring +-1
    with pytest.raises(ConfigError, match="unknown cell"):
        start_of({"cell": "d7/row0", "start": "", "gate_speed_m_s": 0.8}, 0)
    with pytest.raises(ConfigError, match="not both"):
        start_of({"cell": "d2/row0", "start": "d2/y0", "gate_speed_m_s": 0.8}, 0)


def test_parts_are_checked_and_a_flight_two_parts_share_has_one_id():
    exp = Experiment(name="x", fixed={"tracker": "ev"}, part=[Part(name="a", grid={"depth_m": [2.0, 3.0]}), Part(name="b", grid={"gate_y_m": [2.0]})])
    flights = exp.flights()
    assert [f["part"] for f in flights] == ["a", "a", "b"]
    assert flights[1]["id"] != flights[2]["id"] and flights[0]["id"] != flights[2]["id"]
    same = Experiment(name="y", part=[Part(name="a", grid={"depth_m": [4.0]}), Part(name="b", grid={"gate_y_m": [2.0]})])
    assert len({f["id"] for f in same.flights()}) == 1  # depth 4, gate y 2 are the defaults: one flight in both parts
    with pytest.raises(ConfigError, match="unknown setting"):
        Experiment(name="z", part=[Part(name="a", grid={"deph_m": [1.0]})])
    with pytest.raises(ConfigError, match="same name"):
        Experiment(name="z", part=[Part(name="a"), Part(name="a")])
    with pytest.raises(ConfigError, match="put the grid in a part"):
        Experiment(name="z", grid={"depth_m": [1.0]}, part=[Part(name="a")])


def test_the_smoke_version_keeps_every_tracker_and_each_axis_ends():
    exp = load_experiment(REPO / "experiments" / "stress.toml").smoke()
    assert exp.name == "stress-smoke" and exp.runs == 1
    speed = next(p for p in exp.part if p.name == "gate-speed")
    assert speed.grid["gate_speed_m_s"] == [0.4, 2.0] and speed.grid["tracker"] == ["oracle", "ev", "depth"] and len(speed.grid["start"]) == 1
    for name in SHIPPED:
        n = len(load_experiment(REPO / "experiments" / f"{name}.toml").smoke().flights())
        assert 3 <= n <= 30, name


def test_the_sensor_settings_reach_the_flight_config():
    base = {**load_experiment(REPO / "experiments" / "stress.toml").flights()[0]}
    cfg0 = flight_config_of(base)
    cfg = flight_config_of({**base, "event_noise_scale": 4.0, "depth_noise_scale": 2.0, "contrast_threshold": 0.1, "exposure_gain": 0.2,
                            "ev_extra_latency_ms": 50.0, "depth_extra_latency_ms": 1000.0})
    e0, e = cfg0.perception.events, cfg.perception.events
    assert (e.shot_noise_hz, e.leak_hz, e.hot_pixel_hz) == (4 * e0.shot_noise_hz, 4 * e0.leak_hz, 4 * e0.hot_pixel_hz)
    assert e.contrast_on == e.contrast_off == 0.1
    d0, d = cfg0.perception.depth, cfg.perception.depth
    assert (d.noise_sigma0_m, d.noise_k_per_m) == (2 * d0.noise_sigma0_m, 2 * d0.noise_k_per_m)
    assert cfg.camera.exposure_gain == 0.2 and cfg0.camera.exposure_gain == 1.0
    assert (cfg.perception.latency.ev_extra_ms, cfg.perception.latency.depth_extra_ms) == (50.0, 1000.0)
    with pytest.raises(ConfigError, match="unknown measure"):
        flight_config_of({**base, "measure": "vibes"})


def test_added_depth_latency_delays_the_commit_by_as_much():
    """The depth pipeline's added latency is charged to every detection: the first reading, the
    commit and so the hover move later by the same amount, and the energy grows by hover power."""
    cfg = FlightConfig(tracker="depth", seed=3)
    slow = msgspec.structs.replace(cfg, perception=msgspec.structs.replace(
        cfg.perception, latency=msgspec.structs.replace(cfg.perception.latency, depth_extra_ms=500.0)))
    r0, _ = fly_in_process(cfg)
    r1, _ = fly_in_process(slow)
    assert r0.success and r1.success
    assert r1.hover_time_s - r0.hover_time_s == pytest.approx(0.5, abs=1 / 30 + 1e-6)  # within a depth frame
    assert r1.detection_latency_ms_p50 - r0.detection_latency_ms_p50 == pytest.approx(500.0, abs=1e-6)
    hover_power_w = (r1.energy_j - r0.energy_j) / (r1.hover_time_s - r0.hover_time_s)
    assert 100 < hover_power_w < 160


def test_exposure_gain_darkens_the_image_but_not_the_depth():
    from evplanner.world.camera import CameraParams
    from evplanner.world.gate import GateMotion, GateParams
    from evplanner.world.scene import World

    imgs = []
    for gain in (1.0, 0.2):
        world = World(GateMotion(GateParams(), 0.0, 1), [2.0, 0.0, 1.5], np.pi, np.random.default_rng(0), camera=CameraParams(exposure_gain=gain))
        try:
            imgs.append(world.render())
        finally:
            world.close()
    assert np.allclose(imgs[1].intensity, 0.2 * imgs[0].intensity, atol=1e-6)
    assert np.array_equal(imgs[1].depth_m, imgs[0].depth_m)
    with pytest.raises(ConfigError, match="exposure gain"):
        CameraParams(exposure_gain=0.0)


def test_the_report_of_the_committed_small_set_is_byte_for_byte_the_committed_one(tmp_path):
    out = tmp_path / "results.md"
    summary = write_report(SMALL, out)
    assert out.read_bytes() == (REPO / "tests" / "data" / "results-smoke.md").read_bytes()
    assert {Path(f).name for f in summary["figures"]} == {
        "success-heatmaps.png", "energy-bars.png", "ablation-bars.png", "tracking-iou.png", "commit-rule.png", "latency-ratio.png", "stress-success.png"}
    assert all(Path(f).stat().st_size > 10_000 for f in summary["figures"])


def test_docs_results_is_what_the_committed_results_give(tmp_path):
    out = tmp_path / "results.md"
    write_report(REPO / "results", out)
    assert out.read_bytes() == (REPO / "docs" / "results.md").read_bytes(), "regenerate: evplanner report results/ -o docs/results.md --force"
    readme = (REPO / "README.md").read_text()
    assert headline_table(out.read_text()) in readme, "the README's headline table is not the report's"


def test_the_report_numbers_are_the_rows_numbers():
    """Recomputed here from the small set's own JSON lines: the paired Depth / EV ratio, a success
    rate, a tracking IoU."""
    res = load_results(SMALL)
    text = (REPO / "tests" / "data" / "results-smoke.md").read_text()
    energy = {r["tracker"]: r for r in res["energy-smoke"].rows}
    ratio = energy["depth"]["energy_j"] / energy["ev"]["energy_j"]
    assert f"| Depth / EV | 1 | {ratio:.3f} |" in text
    ev_limit = energy["ev"]["energy_j"] / energy["limit"]["energy_j"]
    assert f"| EV / centre-crossing | 1 | {ev_limit:.3f} |" in text  # legacy `limit` rows: named what they are
    assert "goal ≤ 1.1 not met; 1 of 1 flights above it" in text and "physical limit" not in text
    track = [r for r in res["tracking-smoke"].rows if r["tracker"] == "depth" and r["depth_m"] == 2.0]
    assert "| 2 m | " in text and f"{track[0]['mean_iou']:.3f} ± –" in text
    stress = [r for r in res["stress-smoke"].rows if r["part"] == "far"]
    assert len(stress) == 12 and f"| oracle | 7 | 2 | {sum(r['success'] for r in stress if r['tracker'] == 'oracle' and r['depth_m'] == 7.0) / 2:.2f} |" in text


def test_report_refuses_a_folder_without_results(tmp_path):
    with pytest.raises(ConfigError, match="no experiment results"):
        write_report(tmp_path, tmp_path / "r.md")


@pytest.fixture(scope="module")
def smoke_root(tmp_path_factory):
    """Where the smoke sweeps go: one folder per experiment, filled by `_smoke_swept`."""
    return tmp_path_factory.mktemp("smoke") / "results"


_SWEPT: dict[Path, dict] = {}


def _smoke_swept(root: Path, name: str) -> dict:
    """Sweep experiment `name`'s smoke version into `root/name` once per module, and return the
    sweep's report (a later test that needs it reuses the folder; each sweep stays within one
    test's timeout). One worker, whose pipeline start costs more than its few flights, except
    for the stress experiment's 28 and the maneuver experiment's 16 (10 of them camera-on)."""
    if root / name not in _SWEPT:
        _SWEPT[root / name] = run_sweep(REPO / "experiments" / f"{name}.toml", root / name, workers=2 if name in ("stress", "maneuver") else 1, smoke=True)
    return _SWEPT[root / name]


@pytest.mark.slow
@pytest.mark.timeout(360)  # the maneuver smoke: 10 camera-on flights, 100-190 s on 2 busy cores
@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_experiment_sweeps_and_tabulates_in_its_smoke_version(smoke_root, name):
    """The sweep and the table of every experiment, on a few flights each (the headline numbers
    are the full runs' business, not this test's)."""
    import pyarrow.parquet as pq

    report = _smoke_swept(smoke_root, name)
    declared = load_experiment(REPO / "experiments" / f"{name}.toml").smoke().flights()
    assert report["flights"] == len(declared) and report["successes"] >= 1
    table = pq.read_table(smoke_root / name / "flights.parquet").to_pylist()
    assert [r["id"] for r in table] == [f["id"] for f in declared]
    assert all(r["energy_j"] is not None or r["measure"] == "tracking" for r in table)
    sweeps = [json.loads(line) for line in (smoke_root / name / "sweeps.jsonl").read_text().splitlines()]
    assert len(sweeps) == 1 and sweeps[0]["flown_now"] == report["distinct_flights"] == len({f["id"] for f in declared})


@pytest.mark.slow
@pytest.mark.timeout(600)  # on a worker of its own it sweeps every smoke version itself
def test_the_smoke_sweeps_of_every_experiment_report_every_section_reproducibly(smoke_root, tmp_path):
    for name in SHIPPED:
        _smoke_swept(smoke_root, name)
    out = tmp_path / "docs" / "results.md"
    summary = write_report(smoke_root, out)
    text = out.read_text()
    assert summary["flights"] == sum(len(load_experiment(REPO / "experiments" / f"{n}.toml").smoke().flights()) for n in SHIPPED)
    for heading in ("## Success rates, the paper's table", "## Actuation energy", "## Ablation", "## Tracking", "## When to commit",
                    "## Energy vs added latency", "## Stress", "## Gates that change course", "## Where we differ from the paper"):
        assert heading in text
    assert len(summary["figures"]) == 8
    again = tmp_path / "again" / "results.md"
    shutil.copytree(smoke_root, tmp_path / "copy")
    write_report(tmp_path / "copy", again)
    assert again.read_bytes() == out.read_bytes()


def test_settings_are_checked_before_anything_flies():
    with pytest.raises(ConfigError, match="is not a float"):
        Experiment(name="x", fixed={"exposure_gain": "0.2"})
    with pytest.raises(ConfigError, match="cell sets the start"):
        Experiment(name="x", grid={"cell": ["d2/row0"], "depth_m": [3.0]})
    with pytest.raises(ConfigError, match="scores a tracker"):
        Experiment(name="x", grid={"tracker": ["oracle", "ev"]}, fixed={"measure": "tracking"})
    assert Experiment(name="a", grid={"depth_m": [2]}).flights()[0]["id"] == Experiment(name="b", grid={"depth_m": [2.0]}).flights()[0]["id"]


def test_the_report_never_writes_into_its_results_and_skips_a_torn_sweep_line(tmp_path):
    root = tmp_path / "results"
    shutil.copytree(SMALL, root)
    with pytest.raises(ConfigError, match="never writes into its input"):
        write_report(root, root / "energy" / "flights.jsonl")
    with open(root / "energy" / "sweeps.jsonl", "a") as f:
        f.write('{"experiment": "energy-smoke", "wall_ti')
    (tmp_path / "docs").mkdir()
    write_report(root, tmp_path / "docs" / "results.md")
    assert (tmp_path / "docs" / "results.md").read_bytes() == (REPO / "tests" / "data" / "results-smoke.md").read_bytes()
