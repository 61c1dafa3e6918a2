"""Tracking control: the Lee geometric controller and its gains."""

from evplanner.control.lee import DEFAULT_GAINS, ROTORS_BEBOP2_GAINS, ControlOutput, LeeController, LeeGains

__all__ = ["DEFAULT_GAINS", "ControlOutput", "LeeController", "LeeGains", "ROTORS_BEBOP2_GAINS"]
