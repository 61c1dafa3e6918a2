"""Realtime accounting: every tick's lateness against its deadline, and whether a flight kept up.

A realtime sim steps tick k and then sleeps until its deadline, `wall0 + t_s` (the sim time
after the step): a tick done after its deadline is late by the difference. The sim never skips
a tick, so after a stall it catches up on the absolute deadlines (no sleep until it is on time
again); every tick of that catch-up is counted late, with its own lateness, so a lag that was
caught up before the flight ended still shows. `rtf` is the whole flight's sim time over its
wall time (the final sleep included), so it falls below 1 only where the sim ended late.

A flight fell `behind` when any tick was later than one camera period (a frame the trackers saw
late) or anything was dropped anywhere (`drops`). Lockstep has no deadlines: nothing is late.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from evplanner.config import FlightConfig


class Pacing:
    """The realtime sim's clock for one flight: `start()` at tick 0, then `done(t_s)` after each
    step, which records the tick's lateness and returns how long to sleep (0 when late)."""

    def __init__(self, physics_period_s: float, now: Callable[[], float] = time.perf_counter):
        self.physics_period_s, self.now = physics_period_s, now
        self.wall0 = 0.0
        self.late_s: list[float] = []
        """Per tick, how late it was done (0.0 when on time)."""
        self.t_s: list[float] = []
        """Per tick, its sim time (the deadline's)."""

    def start(self) -> None:
        self.wall0 = self.now()

    def done(self, t_s: float) -> float:
        late = self.now() - (self.wall0 + t_s)
        self.late_s.append(max(0.0, late))
        self.t_s.append(t_s)
        return max(0.0, -late)

    def wall_s(self) -> float:
        """Wall time since `start()`."""
        return self.now() - self.wall0

    def summary(self, sim_time_s: float) -> dict:
        """The outcome's realtime fields: `rtf` (sim over wall time of the whole flight),
        `late_ticks` (ticks later than one physics period), `max_late_ms` and the sim time of that
        tick (`max_late_at_s`: where in the flight the lag was), `late_p99_ms`."""
        late = np.asarray(self.late_s)
        worst = int(np.argmax(late)) if late.size else -1
        return {
            "rtf": sim_time_s / max(self.wall_s(), 1e-9),
            "late_ticks": int(np.sum(late > self.physics_period_s)),
            "max_late_ms": float(late[worst] * 1e3) if late.size else 0.0,
            "max_late_at_s": self.t_s[worst] if late.size and late[worst] > 0 else 0.0,
            "late_p99_ms": float(np.percentile(late, 99) * 1e3) if late.size else 0.0,
        }


def camera_period_ms(config: FlightConfig) -> float:
    """The camera period a flight is judged against (the perception camera's when it renders none)."""
    return 1e3 / (config.frame_rate_hz or config.perception.camera_rate_hz)


def behind(config: FlightConfig, max_late_ms: float, drops: dict[str, int], unreported: list[str] = ()) -> bool:
    """Whether a realtime flight fell behind: a tick later than one camera period, anything
    dropped at any stage, or a stage that did not report its drops (they cannot be ruled out)."""
    return max_late_ms > camera_period_ms(config) or any(n > 0 for n in drops.values()) or bool(unreported)


def stage_drops(service: str, flight_drops: dict[str, int], counters: dict[str, int]) -> dict[str, int]:
    """One service's drops for the flight's `dropped` object, keyed `<service>.<kind>`: its node's
    (`refused`, `bad`, `lost`: `NodeStatus.flight_drops`) and its core's counters (the trackers'
    stale inputs: `stale_batches`, `stale_frames`)."""
    return {f"{service}.{kind}": int(n) for kind, n in {**flight_drops, **counters}.items()}
