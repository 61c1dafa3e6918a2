"""The PyBullet scene: drone body, moving ring gate, backdrop and on-board camera.

Its names load on first use (PEP 562), so importing one light module of the package (the gate's
motion, the camera's parameters) does not compile-load the ray caster's numba kernels and
PyBullet: every `evplanner` command, the readiness probes among them, imports the config."""

import importlib

_HOME = {
    "Camera": "camera", "CameraImage": "camera", "CameraParams": "camera", "Intrinsics": "camera", "intrinsics": "camera",
    "GateMotion": "gate", "GateParams": "gate", "fold_into_range": "gate",
    "BoundingBox": "scene", "DroneState": "scene", "World": "scene",
}
__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module 'evplanner.world' has no attribute {name!r}")
    return getattr(importlib.import_module(f"evplanner.world.{_HOME[name]}"), name)
