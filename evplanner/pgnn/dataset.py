"""The energy sweep behind the PgNN: rest-to-rest minimum-jerk flights over depth x speed.

Each sample flies the real closed loop (PyBullet, Lee controller, motor lag) along a quintic
rest-to-rest path of `depth_m` along the drone's nose, duration depth / speed, and meters the
motor model's energy over the whole path (acceleration and deceleration included). A flight the
drone cannot track (rotors saturated on more than `max_saturated_fraction` of the control ticks,
or a tracking error above `max_error_m`) is kept and marked `trackable = False`; the fits use
trackable flights only. Why a fraction and not "any saturated tick": near the energy minimum the
mixer briefly clips a rotor at the peak acceleration while the drone still tracks within a few
cm and the flown energy stays within a few % of the motor model along the plan; those flights are
flyable, and excluding them would push every minimum to an artificial boundary.

Per depth, E(v) is fitted with a 5th-order polynomial in speed (least squares on the trackable
speeds; a lower order where fewer than 8 speeds are trackable, which happens at 1 m, where the
drone can only fly 1..1.5 m/s rest-to-rest) and `v*` is its minimiser on that trackable range:
the root of dE/dv with dE2/dv2 > 0 inside the range, or the lower-energy end (a boundary minimum,
marked `interior = False`) if none.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np

from evplanner.errors import ConfigError
from evplanner.safepath import atomic_output

POLY_ORDER = 5


class SweepParams(msgspec.Struct, frozen=True):
    depths_m: tuple[float, ...] = tuple(float(d) for d in range(1, 11))
    speeds_m_s: tuple[float, ...] = tuple(float(v) for v in np.arange(1.0, 16.01, 0.25))
    max_error_m: float = 0.15
    max_saturated_fraction: float = 0.10
    hover_before_s: float = 0.2
    energy_set: str = "public_code"
    seed: int = 0


class Sample(msgspec.Struct, frozen=True):
    depth_m: float
    speed_m_s: float
    t_traj_s: float
    energy_j: float
    model_energy_j: float
    max_error_m: float
    saturated_fraction: float
    trackable: bool


class DepthFit(msgspec.Struct, frozen=True):
    depth_m: float
    coeffs: list[float]
    """E(v) = sum coeffs[i] v^i, i = 0..5 (J, speed in m/s)."""
    v_min_m_s: float
    v_max_m_s: float
    """The trackable speed range the fit holds on."""
    v_star_m_s: float
    energy_at_v_star_j: float
    interior: bool
    """True: v* is a stationary point inside the range; False: a boundary minimum."""
    rms_rel_error: float
    """RMS of (fit - flown) / flown over the trackable samples."""


class Dataset(msgspec.Struct, frozen=True):
    params: SweepParams
    samples: list[Sample]
    fits: list[DepthFit]
    machine: dict | None = None
    """The machine that flew the samples (`evplanner.machine.record()`): they are bit-exact only
    there; elsewhere within `machine.CROSS_MACHINE_RTOL` (None: flown before machine records)."""


def fit_lines(ds: Dataset) -> list[str]:
    """The dataset's per-depth fits for a person: v*, whether it is interior, E*, the trackable range, the fit's RMS error."""
    return [f"{f.depth_m:4g} m: v* {f.v_star_m_s:5.2f} m/s ({'interior' if f.interior else 'boundary'}) E* {f.energy_at_v_star_j:6.1f} J, "
            f"trackable {f.v_min_m_s:g}..{f.v_max_m_s:g} m/s, fit RMS {100 * f.rms_rel_error:.2f} %" for f in ds.fits]


def fit_depth(samples: list[Sample]) -> DepthFit:
    ok = [s for s in samples if s.trackable]
    if len(ok) < 3:
        raise ConfigError(f"depth {samples[0].depth_m} m: only {len(ok)} trackable speeds, need 3 for a fit")
    v = np.array([s.speed_m_s for s in ok])
    e = np.array([s.energy_j for s in ok])
    order = min(POLY_ORDER, len(ok) - 3)  # keep >= 2 spare points so the fit's error means something
    coeffs = np.zeros(POLY_ORDER + 1)
    coeffs[: max(order, 2) + 1] = np.polynomial.polynomial.polyfit(v, e, max(order, 2))
    rel = (np.polynomial.polynomial.polyval(v, coeffs) - e) / e
    v_star, interior = minimise(coeffs, float(v.min()), float(v.max()))
    return DepthFit(
        ok[0].depth_m, [float(c) for c in coeffs], float(v.min()), float(v.max()), v_star,
        float(np.polynomial.polynomial.polyval(v_star, coeffs)), interior, float(np.sqrt(np.mean(rel**2))),
    )


def minimise(coeffs, v_lo: float, v_hi: float) -> tuple[float, bool]:
    """Minimiser of the polynomial on [v_lo, v_hi]: (v, True) for an interior stationary minimum."""
    d1 = np.polynomial.polynomial.polyder(coeffs)
    d2 = np.polynomial.polynomial.polyder(d1)
    cands = [(float(r.real), True) for r in np.polynomial.polynomial.polyroots(d1)
             if abs(r.imag) < 1e-9 and v_lo < r.real < v_hi and np.polynomial.polynomial.polyval(r.real, d2) > 0]
    cands += [(v_lo, False), (v_hi, False)]
    return min(cands, key=lambda c: np.polynomial.polynomial.polyval(c[0], coeffs))


def fit_all(samples: list[Sample]) -> list[DepthFit]:
    depths = sorted({s.depth_m for s in samples})
    return [fit_depth([s for s in samples if s.depth_m == d]) for d in depths]


def coeffs_at(fits: list[DepthFit], depth_m: float) -> np.ndarray:
    """Polynomial coefficients at any depth: linear interpolation of each coefficient between the
    two nearest fitted depths (clamped to the end fits outside the range). Energy is close to
    linear in depth at a fixed speed (hover time and cruise both scale with it), so blending
    neighbouring fits stays near the truth; the stationarity term only needs dE/dv near v*."""
    ds = np.array([f.depth_m for f in fits])
    cs = np.array([f.coeffs for f in fits])
    if not math.isfinite(depth_m):
        raise ConfigError(f"depth must be finite, got {depth_m}")
    return np.array([np.interp(depth_m, ds, cs[:, i]) for i in range(cs.shape[1])])


def save(ds: Dataset, path: str | Path) -> None:
    with atomic_output(path) as tmp:
        tmp.write_bytes(msgspec.json.format(msgspec.json.encode(ds), indent=1))


def load(path: str | Path) -> Dataset:
    try:
        return msgspec.json.decode(Path(path).read_bytes(), type=Dataset)
    except (OSError, msgspec.DecodeError, msgspec.ValidationError) as e:
        raise ConfigError(f"{path}: not a PgNN dataset ({e})") from None
