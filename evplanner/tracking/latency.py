"""The latency calibration: the live pipeline's per-stage detection latency on one machine.

`evplanner bench latency --calibrate` flies realtime flights over the Zenoh services (one process
per service), keeps every detection's stages (render, sensor model, each hop, each queue, each
compute; `StageTimes` and the arrival at the planner's place) and writes them here, one row per
detection, with the machine (CPU model, ISA flags), the date and the commit. A lockstep flight in
`calibrated` mode (the default) charges each detection the sensor's own model (the depth camera's
readout, the event frame's wait: sim time, as in every mode) plus a *wall part* drawn from these
rows: `total - sensor`, i.e. the render and everything from the frame's publication to the
detection's arrival at the planner. A flight starts at a row drawn uniformly by a generator
seeded from the run's seed (`draw_rng`) and takes the rows from there in their live order, one
per detection (`Calibration.draws_s`), so the same seed gives the same flight, bit for bit, and
the charged ages are distributed like the live ones, queueing included.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from evplanner.errors import ConfigError
from evplanner.seeds import latency_source, rng as seeded
from evplanner.trackers import PERCEIVING

CALIBRATION_FILE = Path(__file__).parent / "data" / "latency-calibration.json"
"""The calibration that ships (measured on the development machine: see its `machine`)."""
CALIBRATION_FORMAT = 1


def draw_rng(seed: int, tracker: str) -> np.random.Generator:
    """A tracker's draws come from its own stream of the run's seed (evplanner/seeds.py)."""
    return seeded(seed, latency_source(tracker))


def machine() -> dict:
    """What the figures were measured on: `evplanner.machine.record()` (CPU model, ISA flags,
    library versions, fingerprint) and the kernel."""
    from evplanner.machine import record

    return {**record(), "kernel": platform.release()}


def ref_path(path: Path) -> str:
    """How a calibration file is named in a flight's JSON and a recording: inside the package as
    `evplanner/...` (the same on every machine), else the path as resolved."""
    path = Path(path).resolve()
    pkg = Path(__file__).resolve().parent.parent
    try:
        return str(Path("evplanner") / path.relative_to(pkg))
    except ValueError:
        return str(path)


class Calibration:
    """A loaded calibration: per tracker, the wall part of each live detection's age (seconds)."""

    def __init__(self, path: Path, raw: bytes):
        self.path, self.sha256 = ref_path(path), hashlib.sha256(raw).hexdigest()
        try:
            data = json.loads(raw)
            if data.get("format") != CALIBRATION_FORMAT:
                raise ConfigError(f"latency calibration {path}: format {data.get('format')!r}, expected {CALIBRATION_FORMAT}")
            samples = {tr: data["trackers"][tr]["samples_ms"] for tr in PERCEIVING if tr in data["trackers"]}
            if not samples:
                raise KeyError(f"no tracker of {', '.join(PERCEIVING)}")
            self.wall_s = {tr: (np.asarray(s["total_s"], float) - np.asarray(s["sensor_s"], float)) * 1e-3 for tr, s in samples.items()}
            self.total_s = {tr: np.asarray(s["total_s"], float) * 1e-3 for tr, s in samples.items()}
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"latency calibration {path}: not a calibration file ({e})") from None
        for tr, w in self.wall_s.items():
            if w.size == 0 or not np.isfinite(w).all() or (w < 0).any():
                raise ConfigError(f"latency calibration {path}: {tr} has no samples, or a negative or non-finite one")
        self.data = data

    def has(self, tracker: str) -> bool:
        """Whether it measured `tracker` (a calibration from before a tracker existed has not)."""
        return tracker in self.wall_s

    def ref(self) -> dict[str, str]:
        """Which calibration: the path (see `ref_path`) and the SHA-256 of its bytes."""
        return {"path": self.path, "sha256": self.sha256}

    def draws_s(self, tracker: str, rng: np.random.Generator) -> Iterator[float]:
        """A flight's wall parts, detection after detection: the rows in their live order from a
        start drawn uniformly (one integer from `rng`), wrapping around. Consecutive rows keep the
        live pipeline's queueing: a slow detection is followed by the ones it held up, and none
        overtakes another, where independent draws would give a tracker that reorders its output
        and a FIFO on top of them would count the queueing twice."""
        w = self.wall_s[tracker]
        i = int(rng.integers(w.size))
        while True:
            yield float(w[i])
            i = (i + 1) % w.size


def charged_mode(mode: str, calibration: str, tracker: str) -> str:
    """The lockstep mode a tracker's detections are charged in: `model` for a `calibrated` flight
    whose calibration has no rows of that tracker (its constant figures), else `mode`."""
    if mode == "calibrated" and tracker in PERCEIVING and not load_calibration(calibration).has(tracker):
        return "model"
    return mode


def calibration_path(name: str) -> Path:
    """`LatencyModel.calibration`: "" is the shipped file, anything else a path."""
    return CALIBRATION_FILE if not name else Path(name).expanduser()


@functools.lru_cache(maxsize=8)
def _load(path: Path, mtime_ns: int, size: int) -> Calibration:
    return Calibration(path, path.read_bytes())


def load_calibration(name: str = "") -> Calibration:
    """The calibration `name` names (cached by path, modification time and size)."""
    path = calibration_path(name)
    try:
        st = path.stat()
    except OSError as e:
        raise ConfigError(f"latency calibration {path}: cannot read ({e.strerror})") from None
    return _load(path.resolve(), st.st_mtime_ns, st.st_size)


def build_calibration(samples_s: dict[str, dict[str, list[float]]], *, flights: int, commit: str | None, date_utc: str,
                      load_average: list[float], command: str, depth_m: float, runs: list[dict] = ()) -> dict:
    """The calibration file's content from `bench latency`'s per-tracker stage tables (seconds,
    one row per detection with a box): samples in ms rounded to 0.1 us; `runs`: the live flights
    (their health: a flight that fell behind shows here)."""
    trackers = {}
    for tr in (t for t in PERCEIVING if t in samples_s):
        by_stage = samples_s[tr]
        n = len(by_stage["total_s"])
        if n == 0:
            raise ConfigError(f"the live flights gave no {tr} detection: nothing to calibrate")
        trackers[tr] = {"n": n, "samples_ms": {s: [round(v * 1e3, 4) for v in vals] for s, vals in by_stage.items()}}
    return {
        "format": CALIBRATION_FORMAT,
        "what": "live per-stage detection latency (realtime, one process per service), one row per detection; "
                "lockstep `calibrated` mode charges the sensor model plus a drawn row's total_s - sensor_s",
        "command": command, "date_utc": date_utc, "commit": commit or "unknown", "machine": machine(),
        "load_average_1_5_15": [round(x, 2) for x in load_average], "flights_per_tracker": flights, "depth_m": depth_m,
        "flights": list(runs), "trackers": trackers,
    }
