"""PyBullet bodies of the scene: the Bebop 2 (from a URDF written from its parameters), the ring
gate (rendered torus mesh, collision as a compound of capsules), a textured ground and backdrop."""

from __future__ import annotations

import zlib
import struct
from pathlib import Path

import numpy as np
from evplanner.world._pybullet import pb

from evplanner.vehicle.params import DroneParams
from evplanner.world.gate import GateParams, torus_mesh

RING_RGB = (0.35, 0.06, 0.03)
"""The ring's colour: dark against every texel of the backdrop."""


def bebop2_urdf(drone: DroneParams) -> str:
    """URDF of the airframe: a body box plus four propeller discs; collision covers the discs."""
    ixx, iyy, izz = drone.inertia_kg_m2
    com = drone.centre_of_mass_m
    hx, hy, hz = drone.body_half_extents_m
    r = drone.propeller_radius_m
    discs_vis, discs_col = [], []
    for rotor in drone.rotors:
        origin = f'<origin xyz="{rotor.x_m} {rotor.y_m} {rotor.z_m + hz + 0.005}" rpy="0 0 0"/>'
        geom = f'<geometry><cylinder radius="{r}" length="0.01"/></geometry>'
        discs_vis.append(f'<visual>{origin}{geom}<material name="prop"/></visual>')
        discs_col.append(f"<collision>{origin}{geom}</collision>")
    box = f'<geometry><box size="{2 * hx} {2 * hy} {2 * hz}"/></geometry>'
    return f"""<?xml version="1.0"?>
<robot name="{drone.name}">
  <material name="body"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="prop"><color rgba="0.8 0.8 0.8 0.6"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="{com[0]} {com[1]} {com[2]}" rpy="0 0 0"/>
      <mass value="{drone.mass_kg}"/>
      <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/>{box}<material name="body"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/>{box}</collision>
    {"".join(discs_vis)}
    {"".join(discs_col)}
  </link>
</robot>
"""


def load_drone(drone: DroneParams, folder: Path, pos, quat, client: int) -> int:
    path = folder / f"{drone.name}.urdf"
    path.write_text(bebop2_urdf(drone))
    body = pb.loadURDF(str(path), pos, quat, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    pb.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    return body


def create_ring(gate: GateParams, pos, client: int, visual: bool = True) -> int:
    n = gate.collision_segments
    th = (np.arange(n) + 0.5) * 2 * np.pi / n
    chord = 2 * gate.major_radius_m * np.sin(np.pi / n)
    positions, orientations = [], []
    for t in th:
        positions.append([0.0, gate.major_radius_m * np.cos(t), gate.major_radius_m * np.sin(t)])
        # Capsule axis (local z) along the tangent (0, -sin t, cos t): rotate about x by t.
        orientations.append(pb.getQuaternionFromEuler([t, 0.0, 0.0]))
    col = pb.createCollisionShapeArray(
        [pb.GEOM_CAPSULE] * n,
        radii=[gate.tube_radius_m] * n,
        lengths=[chord] * n,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
    if not visual:
        return pb.createMultiBody(0.0, col, -1, basePosition=pos, physicsClientId=client)
    verts, idx, normals = torus_mesh(gate)
    vis = pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=verts.tolist(),
        indices=idx.tolist(),
        normals=normals.tolist(),
        rgbaColor=[*RING_RGB, 1.0],
        physicsClientId=client,
    )
    return pb.createMultiBody(0.0, col, vis, basePosition=pos, physicsClientId=client)


def write_png(path: Path, gray: np.ndarray) -> None:
    """Minimal 8-bit grayscale PNG writer (no imaging dependency)."""
    h, w = gray.shape
    raw = b"".join(b"\x00" + gray[i].astype(np.uint8).tobytes() for i in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    path.write_bytes(png)


def texture_pattern(size_px: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """A checkerboard with per-cell random grey levels (0.24..0.9): edges everywhere for an event
    camera, and never as dark as the ring (0.12), so the ring always stands out."""
    levels = rng.uniform(100, 230, size=(cells, cells))
    check = (np.add.outer(np.arange(cells), np.arange(cells)) % 2).astype(float)
    grey = np.clip(levels * (0.6 + 0.4 * check), 0, 255)  # per cell, then spread: the same values, 256x less arithmetic
    k = size_px // cells
    return np.broadcast_to(grey[:, None, :, None], (cells, k, cells, k)).reshape(size_px, size_px)


def textured_quad(centre, half_u, half_v, normal, texture: int, client: int, collide: bool) -> int:
    """A rectangle spanned by half-axis vectors `half_u` and `half_v`, textured once over its area."""
    c, u, v = (np.asarray(x, dtype=float) for x in (centre, half_u, half_v))
    corners = [(-u - v), (u - v), (u + v), (-u + v)]
    uvs = [[0, 0], [1, 0], [1, 1], [0, 1]]
    n = np.asarray(normal, dtype=float)
    vis = pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=[list(x) for x in corners],
        indices=[0, 1, 2, 0, 2, 3],
        uvs=uvs,
        normals=[list(n)] * 4,
        physicsClientId=client,
    )
    col = -1
    if collide:
        col = pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=list(n), physicsClientId=client)
    body = pb.createMultiBody(0.0, col, vis, basePosition=list(c), physicsClientId=client)
    pb.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    return body


def backdrop_textures(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Ground and wall textures (grey 0..255), drawn in this order from `rng` so that a seed gives
    the same scene in both renderers."""
    return texture_pattern(2048, 128, rng), texture_pattern(1024, 32, rng)


def backdrop_geometry(gate: GateParams) -> tuple[tuple, tuple]:
    """(centre, half_u, half_v, normal) of the ground and of the wall behind the gate."""
    wall_x = gate.plane_x_m - 8.0
    ground = ((0.0, 0.0, 0.0), (32.0, 0.0, 0.0), (0.0, 32.0, 0.0), (0.0, 0.0, 1.0))
    wall = ((wall_x, 0.0, 8.0), (0.0, 16.0, 0.0), (0.0, 0.0, 8.0), (1.0, 0.0, 0.0))
    return ground, wall


def create_backdrop(folder: Path, gate: GateParams, textures: tuple[np.ndarray, np.ndarray], client: int, visual: bool = True) -> tuple[int, int]:
    """Ground plane (collides) and a wall behind the gate (visual only), both textured.

    Without `visual` the same two bodies are made with no visual shapes (for the ray caster, which
    draws them itself): same body ids, same collision."""
    ground_geom, wall_geom = backdrop_geometry(gate)
    if not visual:
        col = pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=list(ground_geom[3]), physicsClientId=client)
        ground = pb.createMultiBody(0.0, col, -1, basePosition=list(ground_geom[0]), physicsClientId=client)
        wall = pb.createMultiBody(0.0, -1, -1, basePosition=list(wall_geom[0]), physicsClientId=client)
        return ground, wall
    ground_png, wall_png = folder / "ground.png", folder / "wall.png"
    write_png(ground_png, textures[0])
    write_png(wall_png, textures[1])
    ground_tex = pb.loadTexture(str(ground_png), physicsClientId=client)
    wall_tex = pb.loadTexture(str(wall_png), physicsClientId=client)
    ground = textured_quad(*ground_geom, ground_tex, client, collide=True)
    wall = textured_quad(*wall_geom, wall_tex, client, collide=False)
    return ground, wall
