"""Experiment drivers behind the CLI: build configs from arguments, run flights and sweeps, plot."""

from __future__ import annotations

import msgspec

from evplanner.energy.params import ENERGY_SETS, MotorEnergyParams
from evplanner.errors import ConfigError
from evplanner.flight import FlightConfig, FlightLog, FlightResult, fly
from evplanner.planner.params import PlannerParams
from evplanner.scenario import Scenario, paper_scenarios


def energy_set(name: str) -> MotorEnergyParams:
    try:
        return ENERGY_SETS[name]
    except KeyError:
        raise ConfigError(f"unknown energy set {name!r} (choose from {', '.join(ENERGY_SETS)})") from None


def flight_config(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction, tracker, cruise_speed_m_s, energy_name, seed) -> FlightConfig:
    if not cruise_speed_m_s > 0:
        raise ConfigError(f"cruise speed must be > 0 m/s, got {cruise_speed_m_s}")
    scenario = Scenario(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction)
    return FlightConfig(
        scenario=scenario,
        tracker=tracker,
        seed=seed,
        planner=PlannerParams(cruise_speed_m_s=cruise_speed_m_s),
        energy=energy_set(energy_name),
    )


def run_flight(config: FlightConfig, plot_path: str | None = None) -> FlightResult:
    log = FlightLog() if plot_path else None
    result, plan = fly(config, log)
    if plot_path:
        from evplanner.plots import plot_flight

        plot_flight(log, config, result, plot_path)
    return result


def run_table(gate_speed_m_s: float, cruise_speed_m_s: float, plot_path: str | None, progress: bool) -> dict:
    from tqdm import tqdm

    rows = []
    flights = paper_scenarios(gate_speed_m_s)
    for name, sc in tqdm(flights, desc="oracle flights", disable=not progress, unit="flight"):
        cfg = FlightConfig(scenario=sc, planner=PlannerParams(cruise_speed_m_s=cruise_speed_m_s))
        r, _ = fly(cfg)
        rows.append(
            {
                "config": name,
                "depth_m": sc.depth_m,
                "drone_y_m": sc.drone_y_m,
                "gate_y_m": sc.gate_y_m,
                "gate_direction": sc.gate_direction,
                **msgspec.structs.asdict(r),
            }
        )
    report = {"flights": len(rows), "successes": sum(r["success"] for r in rows), "rows": rows}
    if plot_path:
        from evplanner.plots import plot_table

        plot_table(rows, plot_path)
    return report
