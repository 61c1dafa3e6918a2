"""The simulated world: PyBullet in DIRECT mode with the Bebop 2, the moving ring and a backdrop.

The world owns physics only: it takes rotor speed commands, runs the motors' lag, applies each
rotor's thrust, reaction torque, rotor drag and rolling moment, and advances one fixed step.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import msgspec
from evplanner.world._pybullet import pb

from evplanner.errors import ConfigError
from evplanner.geometry import cross, quat_to_matrix, yaw_to_quat
from evplanner.vehicle.motors import MotorLag
from evplanner.vehicle.params import BEBOP2, DroneParams
from evplanner.world.bodies import backdrop_geometry, backdrop_textures, create_backdrop, create_ring, load_drone
from evplanner.world.camera import Camera, CameraImage, CameraParams
from evplanner.world.gate import GateMotion, torus_points
from evplanner.world.raycast import RaycastScene, RaycastShading, TexturedQuad


class DroneState(msgspec.Struct, frozen=True):
    """Ground-truth state. `omega_body_rad_s` is in the body frame; `rot` maps body to world."""

    t_s: float
    pos: np.ndarray
    quat: np.ndarray
    rot: np.ndarray
    vel: np.ndarray
    omega_body_rad_s: np.ndarray
    rotor_speed_rad_s: np.ndarray
    rotor_accel_rad_s2: np.ndarray


class BoundingBox(msgspec.Struct, frozen=True):
    """Axis-aligned box in pixel-index coordinates (inclusive extremes), and whether all of the
    object projects inside the image."""

    u_min: float
    v_min: float
    u_max: float
    v_max: float
    fully_in_view: bool


class World:
    def __init__(
        self,
        gate_motion: GateMotion,
        start_pos_m,
        start_yaw_rad: float,
        rng: np.random.Generator,
        drone: DroneParams = BEBOP2,
        camera: CameraParams | None = None,
        physics_rate_hz: int = 240,
        render_scene: bool = True,
    ):
        if physics_rate_hz < 240:
            raise ConfigError(f"physics rate must be at least 240 Hz, got {physics_rate_hz}")
        self.drone = drone
        self.gate = gate_motion.params
        self.gate_motion = gate_motion
        self.physics_rate_hz = int(physics_rate_hz)
        self.dt_s = 1.0 / self.physics_rate_hz
        self.step_count = 0
        self._tmp = tempfile.TemporaryDirectory(prefix="evplanner-world-")
        folder = Path(self._tmp.name)
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.setGravity(0, 0, -drone.gravity_m_s2, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt_s, numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=c
        )
        # The ray caster draws the scene itself: PyBullet then holds no visual shapes, only the same
        # bodies and collision shapes, and the textures come from `rng` in the same order.
        tiny = camera is None or camera.renderer == "pybullet"
        textures = backdrop_textures(rng) if render_scene else None
        if render_scene:
            self.ground, self.wall = create_backdrop(folder, self.gate, textures, c, visual=tiny)
        else:
            self.ground, self.wall = self._plain_ground(), -1
        self.ring = create_ring(self.gate, self.gate_motion.centre(0.0), c, visual=render_scene and tiny)
        self.body = load_drone(drone, folder, list(start_pos_m), yaw_to_quat(start_yaw_rad), c)
        pb.resetBasePositionAndOrientation(self.body, list(start_pos_m), yaw_to_quat(start_yaw_rad), physicsClientId=c)
        self.names = {self.ground: "ground", self.ring: "gate", self.wall: "wall"}
        hover = np.full(len(drone.rotors), drone.hover_rotor_speed_rad_s)
        self.motors = MotorLag(drone, self.dt_s, hover)
        self.rotor_pos_body = np.array(drone.rotor_positions_m())
        self.spin_moment = np.array([r.spin * drone.moment_constant_m for r in drone.rotors])
        scene = None
        if camera is not None and camera.renderer == "raycast":
            if not render_scene:
                raise ConfigError("a world with a raycast camera must be built with render_scene=True")
            shade = RaycastShading()
            quads = [TexturedQuad(*geom[:3], tex, body, gain) for geom, tex, body, gain in
                     zip(backdrop_geometry(self.gate), textures, (self.ground, self.wall), (shade.ground_gain, shade.wall_gain))]
            scene = RaycastScene(self.gate, quads, self.ring)
        self.camera = Camera(camera, c, scene) if camera is not None else None
        self._ring_pts = torus_points(self.gate)

    def _plain_ground(self) -> int:
        col = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=self.client)
        return pb.createMultiBody(0.0, col, -1, physicsClientId=self.client)

    @property
    def t_s(self) -> float:
        return self.step_count * self.dt_s

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            pb.disconnect(self.client)
            self.client = -1
        self._tmp.cleanup()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def state(self) -> DroneState:
        pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        vel, omega_w = pb.getBaseVelocity(self.body, physicsClientId=self.client)
        rot = quat_to_matrix(quat)
        return DroneState(
            self.t_s,
            np.array(pos),
            np.array(quat),
            rot,
            np.array(vel),
            rot.T @ np.array(omega_w),
            self.motors.omega_rad_s.copy(),
            self.motors.omega_dot_rad_s2.copy(),
        )

    def _rotor_wrench(self, omega: np.ndarray) -> tuple[list[float], list[float], tuple]:
        """World-frame force and torque about the centre of mass from all rotors, and the COM position."""
        c = self.client
        pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=c)
        vel, omega_w = pb.getBaseVelocity(self.body, physicsClientId=c)
        rot = quat_to_matrix(quat)
        zb = rot[:, 2]
        d = self.drone
        thrust = d.thrust_coeff_n_per_rad2_s2 * omega * omega
        r_world = self.rotor_pos_body @ rot.T
        v_hub = np.asarray(vel) + cross(np.asarray(omega_w), r_world)
        v_perp = v_hub - np.outer(v_hub @ zb, zb)
        drag = (d.rotor_drag_coeff * omega)[:, None] * v_perp
        f_rotor = np.outer(thrust, zb) - drag
        torque = cross(r_world, f_rotor).sum(axis=0)
        torque -= zb * float(self.spin_moment @ thrust)
        torque -= (d.rolling_moment_coeff / d.rotor_drag_coeff) * drag.sum(axis=0) if d.rotor_drag_coeff else 0.0
        return f_rotor.sum(axis=0).tolist(), torque.tolist(), pos

    def step(self, omega_cmd_rad_s: np.ndarray) -> None:
        """Advance one physics step holding the rotor speed command."""
        omega = self.motors.step(np.asarray(omega_cmd_rad_s, dtype=float))
        force, torque, pos = self._rotor_wrench(omega)
        c = self.client
        pb.applyExternalForce(self.body, -1, force, pos, pb.WORLD_FRAME, physicsClientId=c)
        pb.applyExternalTorque(self.body, -1, torque, pb.WORLD_FRAME, physicsClientId=c)
        gy = self.gate_motion.y_m(self.t_s)
        pb.resetBasePositionAndOrientation(self.ring, (self.gate.plane_x_m, gy, self.gate.centre_z_m), (0, 0, 0, 1), physicsClientId=c)
        pb.stepSimulation(physicsClientId=c)
        self.step_count += 1

    def contacts(self) -> list[str]:
        """Names of the bodies the drone touched during the last step."""
        pts = pb.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        return sorted({self.names.get(p[2], str(p[2])) for p in pts})

    def clearance_to_gate_m(self, max_distance_m: float = 3.0) -> float:
        """Closest distance between the drone's collision shapes and the ring (inf beyond the query range)."""
        pts = pb.getClosestPoints(self.body, self.ring, max_distance_m, physicsClientId=self.client)
        return min((p[8] for p in pts), default=float("inf"))

    def gate_centre(self, t_s: float | None = None) -> np.ndarray:
        return self.gate_motion.centre(self.t_s if t_s is None else t_s)

    def render(self, segmentation: bool = False) -> CameraImage:
        if self.camera is None:
            raise ConfigError("this world has no camera")
        s = self.state()
        pb.resetBasePositionAndOrientation(self.ring, self.gate_centre().tolist(), [0, 0, 0, 1], physicsClientId=self.client)
        return self.camera.render(s.t_s, s.pos, s.rot, segmentation)

    def gate_box(self, state: DroneState | None = None) -> BoundingBox | None:
        """Ground-truth box of the ring's projection in the camera image (None when behind the camera)."""
        if self.camera is None:
            raise ConfigError("this world has no camera")
        s = state or self.state()
        pts = self._ring_pts + self.gate_centre(s.t_s)
        pc = self.camera.world_to_camera(pts, s.pos, s.rot)
        front = pc[:, 2] > self.camera.params.near_m
        if not front.any():
            return None
        uv = self.camera.K.project(pc[front])
        w, h = self.camera.params.width_px, self.camera.params.height_px
        inside = bool(front.all() and uv[:, 0].min() >= 0 and uv[:, 1].min() >= 0 and uv[:, 0].max() <= w - 1 and uv[:, 1].max() <= h - 1)
        u0, v0 = np.clip(uv.min(axis=0), 0, [w - 1, h - 1])
        u1, v1 = np.clip(uv.max(axis=0), 0, [w - 1, h - 1])
        if u0 >= u1 or v0 >= v1:
            return None
        return BoundingBox(float(u0), float(v0), float(u1), float(v1), inside)
