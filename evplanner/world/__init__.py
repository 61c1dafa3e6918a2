"""The PyBullet scene: drone body, moving ring gate, backdrop and on-board camera."""

from evplanner.world.camera import Camera, CameraImage, CameraParams, Intrinsics, intrinsics
from evplanner.world.gate import GateMotion, GateParams, fold_into_range
from evplanner.world.scene import BoundingBox, DroneState, World

__all__ = [
    "BoundingBox",
    "Camera",
    "CameraImage",
    "CameraParams",
    "DroneState",
    "GateMotion",
    "GateParams",
    "Intrinsics",
    "World",
    "fold_into_range",
    "intrinsics",
]
