"""Scheduling that holds on a small shared machine: niceness the kernel honours, the CPU wake-up
latency a realtime sim holds, and the CPU time a hypervisor took meanwhile.

Every service runs in its own session (the launchers start it with `setsid`, so a stop signal
reaches its whole process group). With the kernel's autogroup scheduling on (the default on
desktop and server kernels, `/proc/sys/kernel/sched_autogroup_enabled`), each session is its own
scheduling group, and CFS shares the CPU between groups first: a process's own nice value then
only orders it against processes of its own session. `nice -n 5 python -m services.recorder`
alone therefore yields nothing to the sim in another session. The group's niceness is
`/proc/self/autogroup`, which a session leader may set like its own (raising it needs no
privilege; lowering it needs CAP_SYS_NICE). See sched(7), "The autogroup feature".
"""

from __future__ import annotations

import logging
import os
import struct
from pathlib import Path

from evplanner.errors import ConfigError

AUTOGROUP = Path("/proc/self/autogroup")
AUTOGROUP_ENABLED = Path("/proc/sys/kernel/sched_autogroup_enabled")


def autogroup_on() -> bool:
    try:
        return AUTOGROUP_ENABLED.read_text().strip() == "1" and AUTOGROUP.exists()
    except OSError:
        return False


def apply_niceness(nice: int, log: logging.Logger | None = None) -> int:
    """Run this process at niceness `nice` (absolute, not added to what it has) and, when it
    leads its own session under autogroup scheduling, give its session's group the same, so that
    it orders the process against the other services too. What it may not take (below its
    current niceness without CAP_SYS_NICE) is logged and left as it is. Returns the niceness
    in effect for the process."""
    log = log or logging.getLogger(__name__)
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice != current:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
            current = nice
        except OSError as e:
            log.warning("cannot run at niceness %d (%s): running at %d", nice, e.strerror, current)
    if os.getsid(0) == os.getpid() and autogroup_on():  # a process in its launcher's session leaves that group alone
        try:
            AUTOGROUP.write_text(str(current))
        except OSError as e:
            log.warning("cannot give this session's autogroup niceness %d (%s): other sessions ignore this process's", current, e.strerror)
    return current


def autogroup_niceness() -> int | None:
    """This process's autogroup niceness (None: no autogroup scheduling)."""
    if not autogroup_on():
        return None
    return int(AUTOGROUP.read_text().split("nice")[-1])


CPU_DMA_LATENCY = Path("/dev/cpu_dma_latency")
REALTIME_WAKE_LATENCY_US = 0
"""The CPU wake-up latency a realtime sim asks for while it flies: 0 keeps idle CPUs polling
(cpuidle's POLL state) instead of halting. On a VM, a halted vCPU is woken by the hypervisor,
and that delay is counted as steal: measured on the development VM (firecracker, haltpoll with
polling off), realtime flights lost a median 24-39 % of the CPU time to steal without the
request and 1-6 % with it, and only then could they keep up (docs/benchmarks.md, "Realtime")."""


WAKE_LATENCY_ENV = "EVP_WAKE_LATENCY_US"
"""The realtime sim's wake-up latency request in microseconds (default `REALTIME_WAKE_LATENCY_US`),
or `off` for none: polling idle CPUs burn power, which a laptop's user may not want for the
seconds a realtime flight lasts."""


def realtime_wake_latency_us(env=os.environ) -> int | None:
    """The request a realtime sim makes (None: `off`)."""
    raw = env.get(WAKE_LATENCY_ENV, "").strip().lower()
    if raw == "off":
        return None
    if not raw:
        return REALTIME_WAKE_LATENCY_US
    try:
        us = int(raw)
    except ValueError:
        raise ConfigError(f"{WAKE_LATENCY_ENV}={raw!r}: a whole number of microseconds >= 0, or off") from None
    if us < 0:
        raise ConfigError(f"{WAKE_LATENCY_ENV}={raw!r}: a whole number of microseconds >= 0, or off")
    return us


class WakeLatency:
    """A PM QoS request for CPU wake-up latency (`/dev/cpu_dma_latency`, as cyclictest and
    tuned's latency profiles make it), held while the context is open. It needs write access to
    the device (root): without it, `held` is False and `error` says why, and nothing changes."""

    def __init__(self, latency_us: int | None = REALTIME_WAKE_LATENCY_US, device: Path = CPU_DMA_LATENCY):
        self.latency_us, self.device = latency_us, device
        self.held, self.error = False, None if latency_us is not None else f"{WAKE_LATENCY_ENV}=off"
        self._fd: int | None = None

    def __enter__(self) -> "WakeLatency":
        if self.latency_us is None:
            return self
        try:
            self._fd = os.open(self.device, os.O_WRONLY)
            os.write(self._fd, struct.pack("i", self.latency_us))
            self.held = True
        except OSError as e:
            self.error = f"{self.device}: {e.strerror}"
            self.__exit__()
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file withdraws the request
            self._fd = None


class CpuTimes:
    """The machine's CPU time by kind (`/proc/stat`, all CPUs), to tell what a span of wall
    time lost to the hypervisor (`steal`). Without /proc/stat every share is 0."""

    FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")

    def __init__(self, path: Path = Path("/proc/stat")):
        self.path = path
        self.ticks = self._read()

    def _read(self) -> tuple[int, ...]:
        try:
            with open(self.path) as f:
                return tuple(int(x) for x in f.readline().split()[1:1 + len(self.FIELDS)])
        except (OSError, ValueError):
            return (0,) * len(self.FIELDS)

    def steal_pct(self) -> float:
        """The share (%) of all CPU time since this snapshot that was stolen."""
        now = self._read()
        spent = [b - a for a, b in zip(self.ticks, now)]
        total = sum(spent)
        return 100.0 * spent[self.FIELDS.index("steal")] / total if total > 0 else 0.0
