"""A ray caster for the scene's few primitives: it replaces PyBullet's TinyRenderer for the camera.

TinyRenderer rasterises every triangle of every visual shape (a 3072-triangle ring, two big
textured quads) at ~20-30 ms a 320x240 frame; the scene is two textured rectangles and one torus,
which one ray per pixel intersects exactly at a few ms. PyBullet stays the physics world, and the
TinyRenderer path stays the reference (`CameraParams(renderer="pybullet")`).

Everything TinyRenderer-specific is data in `RaycastShading`, calibrated against PyBullet renders
of the same poses (see tests/test_raycast.py): its lighting (ambient 0.6 + diffuse 0.35 + specular
0.05 of a fixed light direction), nearest-texel lookups, and 8-bit channels. The ring's
intensity is lit with its exact surface normal; the ground and wall are flat, so each gets one
gain. One numba kernel does a whole frame on one core; it is deterministic (no `parallel`, no
`fastmath`). Its first call in a fresh process loads the compiled kernel from numba's cache
(`cache=True`), or compiles it (a few seconds) when the cache is missing or stale.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numba import njit

from evplanner.errors import ConfigError
from evplanner.world.bodies import RING_RGB
from evplanner.world.gate import GateParams

NO_BODY = -1
NEWTON_RANGE_M = 2e-3


class RaycastShading(msgspec.Struct, frozen=True):
    """TinyRenderer's default lighting, as fitted to its renders of this scene.

    Channel value = floor(base * (ambient + diffuse * max(n.l, 0) + specular * max(r.v, 0)^shininess)),
    clipped to 255, with base = the texel (planes) or floor(255 * rgba) (ring)."""

    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    shininess: float = 5.0
    light_dir: tuple[float, float, float] = (-50.0, 30.0, 100.0)
    """Towards the light, world frame (TinyRenderer's default for a z-up world); normalised on use."""
    ring_rgb: tuple[float, float, float] = RING_RGB
    ground_gain: float = 0.940
    wall_gain: float = 0.600
    """Grey out / texel in on the flat ground and wall: TinyRenderer's lighting there, fitted to its
    renders (95 % of ground pixels and all wall pixels then agree to the 8-bit level)."""
    background_grey: float = 255.0
    """Channel value where a ray hits nothing (TinyRenderer clears to white)."""

    def __post_init__(self):
        if min(self.ambient, self.diffuse, self.specular) < 0 or self.shininess <= 0:
            raise ConfigError(f"shading coefficients must be non-negative, got {self}")
        if math.hypot(*self.light_dir) <= 0:
            raise ConfigError("light direction must be non-zero")


class TexturedQuad(msgspec.Struct, frozen=True):
    """A rectangle centre + s * half_u + t * half_v (s, t in [-1, 1]), textured once over its area
    with PyBullet's mapping of `bodies.textured_quad` (uv = ((s + 1) / 2, (t + 1) / 2))."""

    centre_m: tuple[float, float, float]
    half_u_m: tuple[float, float, float]
    half_v_m: tuple[float, float, float]
    texture: np.ndarray
    """(rows, cols) grey levels 0..255, as written to the PNG (row 0 first)."""
    body_id: int
    gain: float
    """Shaded grey / texel (flat surface, fixed light)."""


class RaycastScene(msgspec.Struct, frozen=True):
    """What the ray caster draws: the textured quads and the ring (its pose is read from PyBullet)."""

    gate: GateParams
    quads: list[TexturedQuad]
    ring_id: int


# Layout of the per-quad float parameters handed to the kernel.
_Q_CENTRE, _Q_U, _Q_V, _Q_N = 0, 3, 6, 9
_Q_FLOATS = 12


@njit(cache=True, fastmath=False, nogil=True)
def _shade(base, gain):
    """TinyRenderer's 8-bit channel: truncation, clipped at 255."""
    x = math.floor(base * gain)
    return 255.0 if x > 255.0 else x


@njit(cache=True, fastmath=False, nogil=True)
def _render_kernel(
    eye, r_wc, fx, fy, cx, cy, near_m, far_m,
    quad_f, quad_id, quad_lut, tex_flat, tex_off, tex_rows, tex_cols,
    ring_centre, ring_major_m, ring_tube_m, ring_id, ring_base, lum,
    ambient, diffuse, specular, shininess, light, background,
    u_lo, u_hi, v_lo, v_hi, offset_u, offset_v, supersampling,
    out_intensity, out_depth, out_seg,
):
    """One ray per pixel centre. Ray x(t) = eye + t * r_wc @ ((u - cx) / fx, (v - cy) / fy, 1), so t
    is the camera z-depth. Planes are intersected exactly; the torus is sphere-traced on its exact
    signed distance, only for pixels in [u_lo, u_hi) x [v_lo, v_hi) (the ring's projected box).
    With `supersampling` n > 1, pixels on the ring's silhouette (ring in the pixel or in a 4-neighbour
    but not in both) get the mean grey of n x n sub-pixel rays; depth and id stay the centre ray's."""
    h, w = out_depth.shape
    nq = quad_id.shape[0]
    big_r = ring_major_m
    small_r = ring_tube_m
    bg = background / 255.0
    bound_r = big_r + small_r
    # Per quad, everything along a pixel's ray is affine in (xn, yn) = ((u - cx) / fx, (v - cy) / fy):
    # n.d (for the hit distance t = num / n.d) and hu.d, hv.d (for the quad coordinates s, q).
    coef = np.empty((nq, 3, 3))  # [quad, (n, hu/|hu|^2, hv/|hv|^2), (xn, yn, 1) coefficient]
    base = np.empty((nq, 3))  # [quad, (n.(c - eye), (eye - c).hu/|hu|^2, (eye - c).hv/|hv|^2)]
    for q in range(nq):
        o = q * _Q_FLOATS
        for k in range(3):
            off = o + (_Q_N, _Q_U, _Q_V)[k]
            ax, ay, az = quad_f[off], quad_f[off + 1], quad_f[off + 2]
            scale = 1.0 if k == 0 else 1.0 / (ax * ax + ay * ay + az * az)
            for j in range(3):
                coef[q, k, j] = scale * (ax * r_wc[0, j] + ay * r_wc[1, j] + az * r_wc[2, j])
            ex = eye[0] - quad_f[o + _Q_CENTRE]
            ey = eye[1] - quad_f[o + _Q_CENTRE + 1]
            ez = eye[2] - quad_f[o + _Q_CENTRE + 2]
            base[q, k] = (-1.0 if k == 0 else scale) * (ax * ex + ay * ey + az * ez)
    row_c = np.empty((nq, 3))  # coef[:, :, 1] * yn + coef[:, :, 2] for the current yn
    # Pass 0: one ray per pixel. Pass 1 (supersampling n > 1): n x n rays in each silhouette pixel.
    n = max(supersampling, 1)
    n_edges = 0
    edge_u = np.empty(0, np.int64)
    edge_v = np.empty(0, np.int64)
    acc = np.empty(0)
    for pass_ in range(2 if n > 1 else 1):
        if pass_ == 0:
            count = h * w
        else:
            edge_u = np.empty((v_hi - v_lo) * (u_hi - u_lo), np.int64)
            edge_v = np.empty_like(edge_u)
            for v in range(v_lo, v_hi):
                for u in range(u_lo, u_hi):
                    on = out_seg[v, u] == ring_id
                    if ((u > 0 and (out_seg[v, u - 1] == ring_id) != on) or (u + 1 < w and (out_seg[v, u + 1] == ring_id) != on)
                            or (v > 0 and (out_seg[v - 1, u] == ring_id) != on) or (v + 1 < h and (out_seg[v + 1, u] == ring_id) != on)):
                        edge_u[n_edges] = u
                        edge_v[n_edges] = v
                        n_edges += 1
            acc = np.zeros(n_edges)
            count = n_edges * n * n
        u, v, e, i, j = -1, 0, 0, 0, 0
        yn = math.nan
        for _ in range(count):
            if pass_ == 0:  # pixels in row order
                u += 1
                if u == w:
                    u = 0
                    v += 1
                xn = (u + offset_u - cx) / fx
                yn_k = (v + offset_v - cy) / fy
                near_ring = u_lo <= u < u_hi and v_lo <= v < v_hi
            else:  # sub-pixel rays of each silhouette pixel
                xn = (edge_u[e] + offset_u - 0.5 + (i + 0.5) / n - cx) / fx
                yn_k = (edge_v[e] + offset_v - 0.5 + (j + 0.5) / n - cy) / fy
                near_ring = True
            if yn_k != yn:
                yn = yn_k
                for q in range(nq):
                    for kk in range(3):
                        row_c[q, kk] = coef[q, kk, 1] * yn + coef[q, kk, 2]
            best_t = far_m
            best = -1
            best_s = 0.0
            best_q = 0.0
            for q in range(nq):
                den = coef[q, 0, 0] * xn + row_c[q, 0]
                if den > -1e-12:  # parallel or seen from behind (TinyRenderer culls back faces)
                    continue
                t = base[q, 0] / den
                if t < near_m or t >= best_t:
                    continue
                s = base[q, 1] + t * (coef[q, 1, 0] * xn + row_c[q, 1])
                tt = base[q, 2] + t * (coef[q, 2, 0] * xn + row_c[q, 2])
                if s < -1.0 or s > 1.0 or tt < -1.0 or tt > 1.0:
                    continue
                best_t, best, best_s, best_q = t, q, s, tt
            seg = NO_BODY
            grey = bg
            if best >= 0:
                # Nearest texel of uv = ((s + 1) / 2, (t + 1) / 2), as TinyRenderer (which stores the
                # PNG bottom row first): column = uv u * cols, row from the top = (1 - uv v) * rows.
                rows, cols = tex_rows[best], tex_cols[best]
                col = int((best_s + 1.0) * 0.5 * cols)
                row = rows - 1 - int((best_q + 1.0) * 0.5 * rows)
                col = min(max(col, 0), cols - 1)
                row = min(max(row, 0), rows - 1)
                grey = quad_lut[best, tex_flat[tex_off[best] + row * cols + col]]
                seg = quad_id[best]
            if near_ring:
                # Ring: bound the ray by the torus's bounding sphere and its slab |x| <= tube radius.
                dx = r_wc[0, 0] * xn + r_wc[0, 1] * yn + r_wc[0, 2]
                dy = r_wc[1, 0] * xn + r_wc[1, 1] * yn + r_wc[1, 2]
                dz = r_wc[2, 0] * xn + r_wc[2, 1] * yn + r_wc[2, 2]
                ox, oy, oz = eye[0] - ring_centre[0], eye[1] - ring_centre[1], eye[2] - ring_centre[2]
                dd = dx * dx + dy * dy + dz * dz
                b = ox * dx + oy * dy + oz * dz
                c = ox * ox + oy * oy + oz * oz - bound_r * bound_r
                disc = b * b - dd * c
                if disc > 0.0:
                    sq = math.sqrt(disc)
                    t0 = (-b - sq) / dd
                    t1 = (-b + sq) / dd
                    if abs(dx) > 1e-12:
                        s0 = (-small_r - ox) / dx
                        s1 = (small_r - ox) / dx
                        if s0 > s1:
                            s0, s1 = s1, s0
                        t0 = max(t0, s0)
                        t1 = min(t1, s1)
                    t0 = max(t0, near_m)
                    t1 = min(t1, best_t)
                    # Reject rays whose distance from the axis over [t0, t1] misses the tube's
                    # radial span [R - r, R + r] (most of the window: the hole and the corners).
                    ayz = dy * dy + dz * dz
                    tc = -(oy * dy + oz * dz) / ayz if ayz > 0.0 else t0
                    tc = min(max(tc, t0), t1)
                    rho_min2 = (oy + tc * dy) ** 2 + (oz + tc * dz) ** 2
                    rho_max2 = max((oy + t0 * dy) ** 2 + (oz + t0 * dz) ** 2, (oy + t1 * dy) ** 2 + (oz + t1 * dz) ** 2)
                    norm = math.sqrt(dd)
                    if t0 > t1 or rho_min2 > bound_r * bound_r or rho_max2 < (big_r - small_r) ** 2:
                        t1 = -1.0
                    # Sphere tracing (never steps through the surface), finished by Newton steps once
                    # within NEWTON_RANGE_M of the surface and heading into it at more than ~6 deg
                    # (such a short, steep step cannot skip a whole tube section); |sdf| < 1e-5 m.
                    t = t0
                    hit = False
                    for _ in range(160):
                        if t > t1:
                            break
                        qx, qy, qz = ox + t * dx, oy + t * dy, oz + t * dz
                        rho = math.sqrt(qy * qy + qz * qz)
                        ry_ = rho - big_r
                        dist = math.sqrt(ry_ * ry_ + qx * qx)
                        sdf = dist - small_r
                        if abs(sdf) < 1e-5:
                            hit = True
                            break
                        # d(sdf)/d(distance along the ray) = unit normal . unit ray direction.
                        slope = (qx * dx + ry_ * (qy * dy + qz * dz) / rho) / (dist * norm)
                        if sdf < 0.0:  # a Newton step went in: step back out along the ray
                            if slope < -1e-3:
                                t -= sdf / slope / norm
                            else:
                                hit = True
                                break
                        elif sdf < NEWTON_RANGE_M and slope < -0.1:
                            t += sdf / -slope / norm
                        else:
                            t += sdf / norm
                    if hit and t <= t1:
                        qx, qy, qz = ox + t * dx, oy + t * dy, oz + t * dz
                        rho = math.sqrt(qy * qy + qz * qz)
                        nx = qx
                        ny = qy - big_r * qy / rho
                        nz = qz - big_r * qz / rho
                        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
                        nx, ny, nz = nx / nn, ny / nn, nz / nn
                        ndl = nx * light[0] + ny * light[1] + nz * light[2]
                        # Reflected light against the direction to the eye.
                        rx = 2.0 * ndl * nx - light[0]
                        ry = 2.0 * ndl * ny - light[1]
                        rz = 2.0 * ndl * nz - light[2]
                        rdv = -(rx * dx + ry * dy + rz * dz) / norm
                        gain = ambient + diffuse * max(ndl, 0.0) + specular * max(rdv, 0.0) ** shininess
                        grey = (
                            lum[0] * _shade(ring_base[0], gain)
                            + lum[1] * _shade(ring_base[1], gain)
                            + lum[2] * _shade(ring_base[2], gain)
                        ) / 255.0
                        best_t = t
                        seg = ring_id
            if pass_ == 0:
                out_intensity[v, u] = grey
                out_depth[v, u] = best_t
                out_seg[v, u] = seg
            else:
                acc[e] += grey
                i += 1
                if i == n:
                    i = 0
                    j += 1
                    if j == n:
                        j = 0
                        e += 1
    for e in range(n_edges):
        out_intensity[edge_v[e], edge_u[e]] = acc[e] / (n * n)


def _constant_blocks(tex: np.ndarray) -> np.ndarray:
    """The texture with each b x b block of equal texels kept once (largest power-of-two b that
    divides both sides): the same nearest-texel lookups, since floor(x * n) // b = floor(x * n / b)
    for a power of two b, from a far smaller, cache-resident array (a 2048 px ground of 16 px cells
    becomes 128 x 128)."""
    b = 1
    rows, cols = tex.shape
    while rows % (2 * b) == 0 and cols % (2 * b) == 0:
        cand = tex[:: 2 * b, :: 2 * b]
        if not np.array_equal(np.repeat(np.repeat(cand, 2 * b, 0), 2 * b, 1), tex):
            break
        b *= 2
    return np.ascontiguousarray(tex[::b, ::b])


class Raycaster:
    """Renders the scene (ground, wall, ring) for a pinhole camera; see the module docstring."""

    def __init__(self, width_px: int, height_px: int, fx: float, fy: float, cx: float, cy: float,
                 near_m: float, far_m: float, gate: GateParams, quads: list[TexturedQuad], ring_id: int,
                 shading: RaycastShading = RaycastShading(), pixel_offset_px: tuple[float, float] = (0.0, 0.0),
                 edge_supersampling: int = 1):
        if not quads:
            raise ConfigError("the ray caster needs at least one textured quad")
        self.shape = (int(height_px), int(width_px))
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.near_m, self.far_m = float(near_m), float(far_m)
        self.gate = gate
        self.ring_id = int(ring_id)
        self.shading = shading
        # Where each pixel's ray is cast, relative to its centre per the intrinsics ((0, 0): exact).
        self.offset_u_px, self.offset_v_px = (float(x) for x in pixel_offset_px)
        # n x n rays in each pixel on the ring's silhouette (1: none, as TinyRenderer, which does
        # not anti-alias): graded ring edges for the event camera; for n = 2, ~+1 ms at 4 m.
        if not 1 <= int(edge_supersampling) <= 8:
            raise ConfigError(f"edge supersampling must be 1..8, got {edge_supersampling}")
        self.edge_supersampling = int(edge_supersampling)
        light = np.asarray(shading.light_dir, dtype=float)
        self._light = light / np.linalg.norm(light)
        f, texs = [], []
        for q in quads:
            c, hu, hv = (np.asarray(x, dtype=float) for x in (q.centre_m, q.half_u_m, q.half_v_m))
            n = np.cross(hu, hv)
            n /= np.linalg.norm(n)
            f.append(np.concatenate([c, hu, hv, n]))
            if q.gain <= 0:
                raise ConfigError(f"quad gain must be positive, got {q.gain}")
            tex = np.asarray(q.texture)
            if tex.ndim != 2:
                raise ConfigError(f"textures must be 2-D grey images, got shape {tex.shape}")
            texs.append(_constant_blocks(np.clip(tex, 0, 255).astype(np.uint8)))
        self._quad_f = np.concatenate(f)
        self._quad_id = np.array([q.body_id for q in quads], dtype=np.int32)
        # Shaded intensity of each texel value, per quad: TinyRenderer's 8-bit truncation.
        levels = np.arange(256.0)
        self._quad_lut = np.array([np.minimum(np.floor(levels * q.gain), 255.0) / 255.0 for q in quads])
        self._tex_rows = np.array([t.shape[0] for t in texs], dtype=np.int64)
        self._tex_cols = np.array([t.shape[1] for t in texs], dtype=np.int64)
        self._tex_off = np.concatenate([[0], np.cumsum([t.size for t in texs])[:-1]]).astype(np.int64)
        self._tex_flat = np.concatenate([t.ravel() for t in texs])
        self._ring_base = np.floor(255.0 * np.asarray(shading.ring_rgb))
        self._lum = np.array([0.299, 0.587, 0.114])
        _warm(self)

    def ring_pixel_window(self, eye: np.ndarray, r_wc: np.ndarray, ring_centre: np.ndarray) -> tuple[int, int, int, int]:
        """[u_lo, u_hi) x [v_lo, v_hi): pixels whose ray may meet the ring, from the projection of
        the corners of its bounding box (whole image when any corner is behind the camera)."""
        h, w = self.shape
        ext = np.array([self.gate.tube_radius_m, self.gate.outer_diameter_m / 2, self.gate.outer_diameter_m / 2])
        corners = ring_centre + ext * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        pc = (corners - eye) @ r_wc
        if np.any(pc[:, 2] <= self.near_m):
            return 0, w, 0, h
        u = self.fx * pc[:, 0] / pc[:, 2] + self.cx
        v = self.fy * pc[:, 1] / pc[:, 2] + self.cy
        u_lo = int(np.clip(np.floor(u.min()) - 1, 0, w))
        u_hi = int(np.clip(np.ceil(u.max()) + 2, 0, w))
        v_lo = int(np.clip(np.floor(v.min()) - 1, 0, h))
        v_hi = int(np.clip(np.ceil(v.max()) + 2, 0, h))
        return u_lo, u_hi, v_lo, v_hi

    def render(self, eye, r_wc, ring_centre) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intensity [0, 1] (float32), z-depth m (float32, far where nothing), body ids (int32, -1 for none)."""
        eye = np.ascontiguousarray(eye, dtype=float)
        r_wc = np.ascontiguousarray(r_wc, dtype=float)
        ring_centre = np.ascontiguousarray(ring_centre, dtype=float)
        h, w = self.shape
        intensity = np.empty((h, w), np.float32)
        depth = np.empty((h, w), np.float32)
        seg = np.empty((h, w), np.int32)
        u_lo, u_hi, v_lo, v_hi = self.ring_pixel_window(eye, r_wc, ring_centre)
        s = self.shading
        _render_kernel(
            eye, r_wc, self.fx, self.fy, self.cx, self.cy, self.near_m, self.far_m,
            self._quad_f, self._quad_id, self._quad_lut, self._tex_flat, self._tex_off, self._tex_rows, self._tex_cols,
            ring_centre, self.gate.major_radius_m, self.gate.tube_radius_m, self.ring_id, self._ring_base, self._lum,
            s.ambient, s.diffuse, s.specular, s.shininess, self._light, s.background_grey,
            u_lo, u_hi, v_lo, v_hi, self.offset_u_px, self.offset_v_px, self.edge_supersampling, intensity, depth, seg,
        )
        return intensity, depth, seg


_WARM = False


def _warm(raycaster: "Raycaster") -> None:
    """Load the compiled kernel (about 0.15 s from numba's cache, seconds without) once per process,
    when the first camera is built: not on a flight's first frame, where a realtime sim would fall
    behind the wall clock by that much."""
    global _WARM
    if not _WARM:
        raycaster.render(np.zeros(3), np.eye(3), np.array([-2.0, 0.0, 1.5]))
        _WARM = True
