"""The machine a result was made on, and how two results may be compared because of it.

Floating-point results are bit-identical only on the same CPU with the same kernels: another
CPU (another vendor, or the same vendor with other vector units) runs other SIMD code paths in
NumPy, PyTorch and PyBullet's maths, which round differently in the last bits, and 2000 epochs of
training or a few thousand physics ticks grow those bits into 1e-12 .. 1e-3 differences. So each
committed result that a test or `report --check` compares against carries a `record()` of the
machine that made it, and a comparison is bit-exact only when `same_machine(record)`; otherwise
it uses a stated tolerance (`CROSS_MACHINE_RTOL`) or compares outcomes.

The fingerprint hashes the CPU model, its ISA flags (from /proc/cpuinfo), the architecture and
the versions of the numeric libraries that compute the results (NumPy, PyTorch, PyBullet): the
same fingerprint means the same code paths. A record without a fingerprint (a file from before
machine records) is another machine's.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import platform
from importlib import metadata
from pathlib import Path

CROSS_MACHINE_RTOL = 1e-9
"""Energies and other flight figures flown on another machine agree with the committed ones to
this relative tolerance (a physics tick's last-bit differences stay near 1e-14; an AMD EPYC
against the committed figures differs at 4e-15), and the outcome (success) is the same."""

LIBRARIES = ("numpy", "torch", "pybullet")


def _cpuinfo(path: str | Path = "/proc/cpuinfo") -> dict[str, str]:
    """The first processor's fields (every core of a machine reports the same model and flags)."""
    out: dict[str, str] = {}
    try:
        text = Path(path).read_text()
    except OSError:
        return out
    for line in text.splitlines():
        if not line.strip():
            if out:
                break
            continue
        key, _, value = line.partition(":")
        out.setdefault(key.strip(), value.strip())
    return out


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


@functools.lru_cache(maxsize=1)
def record() -> dict:
    """This machine: CPU model, ISA flags, architecture, library versions and their fingerprint."""
    info = _cpuinfo()
    flags = sorted(set((info.get("flags") or info.get("Features") or "").split()))
    rec = {
        "cpu_model": info.get("model name") or info.get("CPU part") or platform.processor() or "unknown",
        "isa_flags": flags,
        "arch": platform.machine(),
        "cores": os.cpu_count() or 0,
        "libraries": {name: _version(name) for name in LIBRARIES},
    }
    return {**rec, "fingerprint": fingerprint(rec)}


def fingerprint(rec: dict) -> str:
    """16 hex digits over what decides the floating-point code paths (not the core count)."""
    key = {k: rec.get(k) for k in ("cpu_model", "isa_flags", "arch", "libraries")}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def same_machine(rec: dict | None) -> bool:
    """True if `rec` (a result's machine record) is this machine: bit identity is then expected."""
    return bool(rec) and rec.get("fingerprint") == record()["fingerprint"]


def describe(rec: dict | None) -> str:
    """One line for a report: the CPU model, core count and fingerprint (or "unrecorded")."""
    if not rec:
        return "unrecorded machine"
    return f"{rec.get('cpu_model', 'unknown CPU')}, {rec.get('cores', '?')} cores, {rec.get('arch', '?')} (machine {rec.get('fingerprint', '?')})"


def close(a: float | None, b: float | None, rtol: float = CROSS_MACHINE_RTOL) -> bool:
    """`a` and `b` agree within `rtol` relative (None only with None; NaN only with NaN)."""
    if a is None or b is None:
        return a is b
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= rtol * max(abs(a), abs(b))


def differences(got: dict, want: dict, same: bool, rtol: float = CROSS_MACHINE_RTOL, keys=None) -> list[str]:
    """The fields of `got` that differ from `want`, one line each: bit for bit when `same` (the
    machine that made `want`), else numbers within `rtol` relative and everything else (outcomes:
    booleans, names, counts) exactly."""
    out = []
    for k in keys if keys is not None else sorted(set(got) | set(want)):
        a, b = got.get(k), want.get(k)
        ok = (a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))) if same else (
            close(a, b, rtol) if isinstance(a, float) or isinstance(b, float) else a == b)
        if not ok:
            rel = abs(float(a) - float(b)) / max(abs(float(a)), abs(float(b))) if all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, b)) and (a or b) else None
            out.append(f"{k}: {a!r} against {b!r}" + (f" ({rel:.1e} relative)" if rel is not None else ""))
    return out
