"""Brushless-DC motor parameter sets of the energy model: the one place they live.

Two sets exist (facts file). `PUBLIC_CODE` is the default because it reproduces the paper's
reported hover power (~120 W; the paper quotes ~124 W average). It differs from the paper's table
by a unit slip: the public code used K_E = K_T = rpm/V = 7994/15 = 532.93 (a speed constant in
rpm/V, not a torque constant in N m/A) and T_f = V/rpm = 1.8764e-3 (its reciprocal), where the
paper's table lists K_E = K_T = 0.532 and T_f = 0.0187 N m. Taken literally, the paper's table gives
~146 W at hover (`PAPER_TABLE`).
"""

from __future__ import annotations

from typing import Literal

import msgspec

from evplanner.errors import ConfigError


class MotorEnergyParams(msgspec.Struct, frozen=True):
    """Constants of the per-motor electrical model P = e * i (paper Table 'Energy Model Specification')."""

    name: str
    resistance_ohm: float = 0.3
    supply_voltage_v: float = 15.0
    max_speed_rpm: float = 7994.0
    friction_torque_nm: float = 0.0187
    drag_torque_coeff: float = 9.04969e-9
    viscous_damping_nm_s: float = 2e-4
    torque_constant: float = 0.532
    voltage_constant: float = 0.532
    motor_inertia_kg_m2: float = 4.9e-6
    n_blades: int = 3
    blade_mass_kg: float = 0.001
    blade_radius_m: float = 0.1
    blade_clearance_m: float = 0.023
    c5_form: Literal["exact", "paper"] = "exact"
    """How the angular-acceleration term's coefficient is formed: `exact` is R J^2 / K_T^2, the
    square of the inertial current term (what expanding R i^2 gives, and what the public code used);
    `paper` is the paper's printed 2 R J k_tau / K_T^2, which is not dimensionally a w'^2 coefficient."""

    @property
    def load_inertia_kg_m2(self) -> float:
        return self.n_blades * self.blade_mass_kg * (self.blade_radius_m - self.blade_clearance_m) ** 2 / 4.0

    @property
    def rotor_inertia_kg_m2(self) -> float:
        return self.motor_inertia_kg_m2 + self.load_inertia_kg_m2


PAPER_TABLE = MotorEnergyParams(name="paper_table")
PUBLIC_CODE = MotorEnergyParams(
    name="public_code",
    friction_torque_nm=15.0 / 7994.0,
    torque_constant=7994.0 / 15.0,
    voltage_constant=7994.0 / 15.0,
)
ENERGY_SETS: dict[str, MotorEnergyParams] = {s.name: s for s in (PUBLIC_CODE, PAPER_TABLE)}


def energy_set(name: str) -> MotorEnergyParams:
    try:
        return ENERGY_SETS[name]
    except KeyError:
        raise ConfigError(f"unknown energy set {name!r} (choose from {', '.join(ENERGY_SETS)})") from None
DEFAULT_ENERGY = PUBLIC_CODE
