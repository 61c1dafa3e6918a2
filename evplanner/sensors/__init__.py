"""Sensor models applied to rendered frames: the depth camera (the event camera is `evplanner.events`)."""

from evplanner.sensors.depth import DepthSensor, DepthSensorParams

__all__ = ["DepthSensor", "DepthSensorParams"]
