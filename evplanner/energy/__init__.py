"""Actuation energy from the paper's brushless-DC motor model."""

from evplanner.energy.model import EnergyMeter, energy_j, hover_power_w, motor_power_w, power_coefficients
from evplanner.energy.params import DEFAULT_ENERGY, ENERGY_SETS, PAPER_TABLE, PUBLIC_CODE, MotorEnergyParams

__all__ = [
    "DEFAULT_ENERGY",
    "ENERGY_SETS",
    "EnergyMeter",
    "MotorEnergyParams",
    "PAPER_TABLE",
    "PUBLIC_CODE",
    "energy_j",
    "hover_power_w",
    "motor_power_w",
    "power_coefficients",
]
