"""Experiments: flights from the CLI, the closed-loop table, the energy sweep, evaluations and their plots."""
