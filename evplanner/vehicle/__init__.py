"""Vehicle model: airframe parameters, allocation and motor dynamics."""

from evplanner.vehicle.allocation import Mixer, allocation_matrix
from evplanner.vehicle.motors import MotorLag
from evplanner.vehicle.params import BEBOP2, DroneParams, Rotor

__all__ = ["BEBOP2", "DroneParams", "MotorLag", "Mixer", "Rotor", "allocation_matrix"]
