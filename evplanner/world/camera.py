"""A pinhole camera rigidly mounted on the drone, rendered by the ray caster (`raycast.py`, the
default) or by PyBullet's TinyRenderer (`renderer="pybullet"`, the slower reference).

Camera frame is OpenCV's: x right, y down, z along the optical axis, which is the drone's nose
(body +x). Depth is metric z-depth along the optical axis (the ray caster's hit distance, or
converted from TinyRenderer's OpenGL z-buffer). Pixels that see nothing read `far_m`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import msgspec

from evplanner.errors import ConfigError

if TYPE_CHECKING:
    from evplanner.world.raycast import RaycastScene

# Body-from-camera rotation: camera z = body x, camera x = body -y, camera y = body -z.
BODY_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RENDERERS = ("raycast", "pybullet")


class Box(msgspec.Struct, frozen=True):
    """Pixel-index box with inclusive extremes."""

    u_min: float
    v_min: float
    u_max: float
    v_max: float

    @property
    def centre_px(self) -> tuple[int, int]:
        """The paper's Eq. (center): min + floor((max - min) / 2)."""
        return (int(self.u_min + (self.u_max - self.u_min) // 2), int(self.v_min + (self.v_max - self.v_min) // 2))


class CameraParams(msgspec.Struct, frozen=True):
    width_px: int = 320
    height_px: int = 240
    horizontal_fov_deg: float = 80.0
    near_m: float = 0.05
    far_m: float = 30.0
    mount_offset_m: tuple[float, float, float] = (0.20, 0.0, 0.0)
    """Optical centre relative to the centre of mass, body axes: ahead of the propeller tips
    (0.19 m) so that no part of the drone is in view."""
    renderer: str = "raycast"
    """"raycast" (exact primitives, a few ms a frame) or "pybullet" (TinyRenderer, the reference)."""
    ring_edge_supersampling: int = 1
    """Ray caster only: n x n rays in each pixel on the ring's silhouette (anti-aliased edges for
    the event camera); 1 casts one ray per pixel, as TinyRenderer draws (no anti-aliasing)."""
    exposure_gain: float = 1.0
    """Scales the rendered intensity (a dim scene: 0.2); depth is unaffected."""

    def __post_init__(self):
        if self.renderer not in RENDERERS:
            raise ConfigError(f"camera renderer {self.renderer!r} is not one of {', '.join(RENDERERS)}")
        if not 0 < self.exposure_gain <= 1:
            raise ConfigError(f"exposure gain {self.exposure_gain} is outside (0, 1]")
        if not 1 <= self.ring_edge_supersampling <= 8:
            raise ConfigError(f"ring edge supersampling must be 1..8, got {self.ring_edge_supersampling}")
        if not 0 < self.near_m < self.far_m:
            raise ConfigError(f"camera clip range {self.near_m}..{self.far_m} m is invalid")
        if self.width_px < 8 or self.height_px < 8:
            raise ConfigError(f"camera resolution {self.width_px}x{self.height_px} is too small")
        if not 10.0 <= self.horizontal_fov_deg <= 170.0:
            raise ConfigError(f"horizontal field of view {self.horizontal_fov_deg} deg is outside 10..170")

    @property
    def aspect(self) -> float:
        return self.width_px / self.height_px

    @property
    def vertical_fov_deg(self) -> float:
        return math.degrees(2 * math.atan(math.tan(math.radians(self.horizontal_fov_deg) / 2) / self.aspect))


class Intrinsics(msgspec.Struct, frozen=True):
    """Pinhole intrinsics in pixel-index coordinates (pixel (u, v) has its centre at (u, v))."""

    fx: float
    fy: float
    cx: float
    cy: float
    width_px: int
    height_px: int

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """(n, 2) pixel coordinates of camera-frame points (z > 0)."""
        z = pts_cam[:, 2]
        return np.column_stack([self.fx * pts_cam[:, 0] / z + self.cx, self.fy * pts_cam[:, 1] / z + self.cy])

    def backproject(self, u_px: float, v_px: float, depth_m: float) -> np.ndarray:
        return np.array([(u_px - self.cx) / self.fx * depth_m, (v_px - self.cy) / self.fy * depth_m, depth_m])


def intrinsics(cam: CameraParams) -> Intrinsics:
    f = (cam.height_px / 2) / math.tan(math.radians(cam.vertical_fov_deg) / 2)
    return Intrinsics(f, f, cam.width_px / 2 - 0.5, cam.height_px / 2 - 0.5, cam.width_px, cam.height_px)


class CameraImage(msgspec.Struct):
    """One rendered frame: intensity in [0, 1], metric z-depth (m), segmentation (body id or -1)."""

    stamp_s: float
    intensity: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray | None


class Camera:
    """Renders what the PyBullet world `client` holds. The ray caster needs `scene` (the backdrop's
    textures and the ring's body id); it reads the ring's position from PyBullet at each frame."""

    def __init__(self, params: CameraParams, client: int, scene: RaycastScene | None = None):
        self.params = params
        self.client = client
        self.K = intrinsics(params)
        self.raycaster = None
        from evplanner.world._pybullet import pb  # here, not at import: every process reads CameraParams
        from evplanner.world.raycast import Raycaster

        self._pb = pb
        if params.renderer == "raycast":
            if scene is None:
                raise ConfigError("the raycast renderer needs the scene (textures and ring id)")
            k = self.K
            self.ring_id = scene.ring_id
            self.raycaster = Raycaster(params.width_px, params.height_px, k.fx, k.fy, k.cx, k.cy,
                                       params.near_m, params.far_m, scene.gate, scene.quads, scene.ring_id,
                                       edge_supersampling=params.ring_edge_supersampling)
        projection = list(pb.computeProjectionMatrixFOV(
            params.vertical_fov_deg, params.aspect, params.near_m, params.far_m, physicsClientId=client
        ))
        # TinyRenderer samples pixel (u, v) at (u - 0.5, v + 0.5) of the intrinsics; shifting the
        # frustum by half a pixel puts its samples on the pixel centres everything else assumes
        # (its images then match the ray caster's texel for texel).
        projection[8] += 1.0 / params.width_px
        projection[9] += 1.0 / params.height_px
        self.projection = projection
        self.offset = np.asarray(params.mount_offset_m)

    def pose(self, drone_pos: np.ndarray, drone_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position of the optical centre and world-from-camera rotation."""
        return drone_pos + drone_rot @ self.offset, drone_rot @ BODY_FROM_CAMERA

    def render(self, stamp_s: float, drone_pos, drone_rot, segmentation: bool = False) -> CameraImage:
        eye, r_wc = self.pose(np.asarray(drone_pos), np.asarray(drone_rot))
        if self.raycaster is not None:
            ring_pos, ring_quat = self._pb.getBasePositionAndOrientation(self.ring_id, physicsClientId=self.client)
            if abs(ring_quat[3]) < 1.0 - 1e-9:
                raise ConfigError("the raycast renderer draws the ring with its axis along world X (unrotated)")
            intensity, depth, seg_img = self.raycaster.render(eye, r_wc, np.asarray(ring_pos))
            return CameraImage(stamp_s, self._exposed(intensity), depth, seg_img if segmentation else None)
        view = self._pb.computeViewMatrix(eye, eye + r_wc[:, 2], -r_wc[:, 1], physicsClientId=self.client)
        flags = 0 if segmentation else self._pb.ER_NO_SEGMENTATION_MASK
        w, h = self.params.width_px, self.params.height_px
        _, _, rgba, zbuf, seg = self._pb.getCameraImage(
            w, h, view, self.projection, renderer=self._pb.ER_TINY_RENDERER, flags=flags, physicsClientId=self.client
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].astype(np.float32)
        intensity = (rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)) / 255.0
        near, far = self.params.near_m, self.params.far_m
        zb = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
        depth = (far * near / (far - (far - near) * zb)).astype(np.float32)
        seg_img = np.asarray(seg, dtype=np.int32).reshape(h, w) if segmentation else None
        return CameraImage(stamp_s, self._exposed(intensity), depth, seg_img)

    def _exposed(self, intensity: np.ndarray) -> np.ndarray:
        g = self.params.exposure_gain
        return intensity if g == 1.0 else intensity * np.float32(g)

    def world_to_camera(self, pts_world: np.ndarray, drone_pos, drone_rot) -> np.ndarray:
        eye, r_wc = self.pose(np.asarray(drone_pos), np.asarray(drone_rot))
        return (pts_world - eye) @ r_wc
