"""`evplanner soak`: many flights back to back on one `evplanner up` pipeline, watching what grows.

After each flight it samples every service process of the pipeline (the supervisor's state file
names their pids): its resident memory (`VmRSS` of `/proc/<pid>/status`, MB) and its open file
descriptors (entries of `/proc/<pid>/fd`). The flights vary: flight i flies start configuration
`i % 66` of the paper's table (`paper_scenarios`: 15 cells, their sign variants, both gate
directions) with seed `(i // 66) % SEEDS`, so from flight `66 * SEEDS` on every config has been flown before and its outcome must be *identical* (lockstep
is deterministic: a service that carries state from flight to flight shows here); the first
`check` flights are also compared with the in-process reference flight (`fly_in_process`, the
single-run outcome). Every flight's recording (the recorder splits by flight) is read for
sequence gaps (`sequence_gaps`, as `evplanner info` counts them).

The report (`--json`, and `json_path` rewritten after every flight, so an interrupted soak still
gives its numbers): `{"flights": [{"success", "matches", "rss_mb": {SERVICE: MB}, "fds": {SERVICE:
N}, ...}], "recording_gaps": N, "summary": {...}}`; `summary` compares the last flight with
flight `baseline` (default 10: the first flights warm caches, allocator pools and Zenoh's
buffers, and are not growth).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import msgspec

from evplanner.config import Clock, FlightConfig, FlightResult
from evplanner.errors import ConfigError, FlightAborted, InfrastructureError
from evplanner.runtime.up import UpPipeline
from evplanner.scenario import paper_scenarios

SEEDS = 2
"""Seeds cycled per start configuration: 66 configs x 2 seeds = 132 distinct flights, then repeats."""
BASELINE_FLIGHT = 10


def soak_config(i: int, tracker: str = "ev", velocity_model: str = "pgnn") -> tuple[str, FlightConfig]:
    """Flight i's (label, config): the paper's start configurations in turn, then the next seed."""
    table = paper_scenarios()
    name, scenario = table[i % len(table)]
    seed = (i // len(table)) % SEEDS
    label = f"{name} drone_y={scenario.drone_y_m:+g} gate_y={scenario.gate_y_m:+g} dir={scenario.gate_direction:+d} seed={seed}"
    return label, FlightConfig(scenario=scenario, tracker=tracker, seed=seed, velocity_model=velocity_model)


def comparable(result: FlightResult | None) -> dict | None:
    """A result without its wall time: what a lockstep flight must reproduce exactly."""
    return None if result is None else {k: v for k, v in msgspec.structs.asdict(result).items() if k != "wall_time_s"}


def proc_rss_mb(pid: int) -> float | None:
    """Resident memory of `pid` in MB (VmRSS), None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def proc_fds(pid: int) -> int | None:
    """Open file descriptors of `pid`, None when it is gone (or not ours to read)."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def service_pids(state_file: str | Path) -> dict[str, dict]:
    """Each process of the supervisor's state: {"pid", "restarts", "state"} (pid None if not running)."""
    from evplanner.runtime.supervisor import read_state

    state = read_state(state_file)
    if not state["supervisor_alive"]:
        raise InfrastructureError(f"the supervisor of {state_file} is not running")
    return {n: {"pid": p["pid"], "restarts": p["restarts"], "state": p["state"]} for n, p in state["processes"].items()}


def sample(pids: dict[str, dict], fd_samples: int = 3, spacing_s: float = 0.15) -> tuple[dict[str, float | None], dict[str, int | None]]:
    """RSS (MB) and open fds per service. The fds are the least of `fd_samples` counts
    `spacing_s` apart: a client that has just closed its session (the flight client's) leaves the
    router a socket that closes a moment later, which is not growth."""
    rss = {n: (None if p["pid"] is None else proc_rss_mb(p["pid"])) for n, p in pids.items()}
    fds: dict[str, int | None] = {n: None for n in pids}
    for k in range(fd_samples):
        if k:
            time.sleep(spacing_s)
        for n, p in pids.items():
            c = None if p["pid"] is None else proc_fds(p["pid"])
            fds[n] = c if fds[n] is None else (fds[n] if c is None else min(fds[n], c))
    return {n: None if v is None else round(v, 1) for n, v in rss.items()}, fds


def _gaps(path: str | None, final: bool = False) -> int | None:
    """Sequence gaps in one flight's finished recording; None while the recorder still writes it
    (`final`: read its `.part` then, the file of a pipeline left running)."""
    from evplanner.io.recording import read_messages, sequence_gaps

    if path is None:
        return None
    for candidate in (path, path + ".part") if final else (path,):
        if Path(candidate).exists():
            try:
                return sum(len(g) for g in sequence_gaps(read_messages(candidate, tolerate_truncation=True)).values())
            except Exception:  # noqa: BLE001 (a file the recorder is writing at this very moment: counted later)
                return None
    return None


def _growth(flights: list[dict], baseline: int) -> dict:
    """Last flight vs flight `baseline` (1-based; the first one when fewer flew): RSS and fds per service."""
    if not flights:
        return {}
    base = flights[min(baseline, len(flights)) - 1]
    last = flights[-1]
    rows = {}
    for name in last["rss_mb"]:
        b, e = base["rss_mb"].get(name), last["rss_mb"].get(name)
        fb, fe = base["fds"].get(name), last["fds"].get(name)
        fd_all = [f["fds"].get(name) for f in flights[min(baseline, len(flights)) - 1:]]
        rows[name] = {
            "rss_mb_base": b, "rss_mb_last": e, "rss_mb_max": max((f["rss_mb"].get(name) or 0.0) for f in flights),
            "growth_pct": None if not b or e is None else round(100.0 * (e - b) / b, 2),
            "fds_base": fb, "fds_last": fe, "fds_min": min((x for x in fd_all if x is not None), default=None),
            "fds_max": max((x for x in fd_all if x is not None), default=None),
        }
    return {"baseline_flight": base["index"] + 1, "last_flight": last["index"] + 1, "services": rows,
            "max_growth_pct": max((r["growth_pct"] for r in rows.values() if r["growth_pct"] is not None), default=None),
            "fds_constant": all(r["fds_min"] == r["fds_max"] for r in rows.values())}


class Progress:
    """One line on stderr, redrawn per flight."""

    def __init__(self, total: int, enabled: bool = True, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.t0 = time.monotonic()

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        fill = int(self.width * done / max(self.total, 1))
        elapsed = time.monotonic() - self.t0
        eta = elapsed / done * (self.total - done) if done else 0.0
        sys.stderr.write(f"\rsoak [{'#' * fill}{'.' * (self.width - fill)}] {done}/{self.total} {elapsed:5.0f} s (eta {eta:4.0f} s) {note}\x1b[K")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _write_json(path: str | Path | None, report: dict) -> None:
    if path is None:
        return
    from evplanner.safepath import atomic_output

    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(report, indent=1))


def _in_process(config: FlightConfig) -> dict | None:
    from evplanner.dataflow.flight import fly_in_process

    return comparable(fly_in_process(config)[0])


def soak(
    flights: int, tracker: str = "ev", connect: str | None = None, run_id: str | None = None, state_file: str | None = None,
    json_path: str | None = None, check: int = 3, baseline: int = BASELINE_FLIGHT, progress: bool = True,
    keep_recordings: bool = False, workdir: str | None = None, reference: Callable[[FlightConfig], dict | None] = _in_process,
    velocity_model: str = "pgnn",
) -> dict:
    """Fly `flights` lockstep flights back to back, on the pipeline at `connect` (run `run_id`, its
    supervisor's `state_file`), or on one this starts (`evplanner up` of compose.yaml, stopped at
    the end). Returns the report (see the module doc)."""
    if flights < 1:
        raise ConfigError(f"--flights must be at least 1, not {flights}")
    if check < 0 or baseline < 1:
        raise ConfigError("--check must be >= 0 and --baseline >= 1")
    if connect is not None:
        from evplanner.bus.config import connect_endpoints

        connect_endpoints(connect)
        if run_id is None or state_file is None:
            raise ConfigError("--connect needs --run-id and the supervisor's --state file (to find the services' pids)")
    tmp = None
    if connect is None and workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="evp-soak-")
        workdir = tmp.name
    up = None if connect is not None else UpPipeline(workdir)
    try:
        if up is not None:
            if progress:
                sys.stderr.write(f"soak: starting evplanner up (run {up.run_id}, {up.endpoint}, logs in {up.logs})\n")
            up.start()
            connect, run_id, state_file = up.endpoint, up.run_id, str(up.state_file)
        # Recordings of a pipeline someone else runs are theirs: never deleted.
        return _soak(flights, tracker, connect, run_id, state_file, json_path, check, baseline, progress, keep_recordings or up is None, reference, velocity_model,
                     stop=None if up is None else up.close)
    finally:
        if up is not None:
            up.close()
        if tmp is not None:
            tmp.cleanup()


def _soak(flights, tracker, connect, run_id, state_file, json_path, check, baseline, progress, keep_recordings, reference, velocity_model, stop) -> dict:
    from evplanner.runtime.pipeline import attached_fly

    bar = Progress(flights, progress)
    first_seen: dict[str, dict | None] = {}
    report: dict = {"tracker": tracker, "clock": Clock.LOCKSTEP.value, "velocity_model": velocity_model, "run_id": run_id, "connect": connect,
                    "flights_asked": flights, "complete": False, "flights": [], "recording_gaps": 0, "summary": {}}
    pending_gaps: list[dict] = []  # flights whose recording was still being written when sampled

    def count_gaps(final: bool) -> None:
        for f in list(pending_gaps):
            n = _gaps(f["recording"], final)
            if n is not None or final:
                f["gaps"] = n
                pending_gaps.remove(f)
                if n is not None and not keep_recordings and f["recording"]:
                    for p in (f["recording"], f["recording"] + ".part"):
                        Path(p).unlink(missing_ok=True)
        report["recording_gaps"] = sum(f["gaps"] or 0 for f in report["flights"])
        report["recordings_missing"] = sum(1 for f in report["flights"] if f["recording"] is None and not f["aborted"])

    try:
        pids0 = service_pids(state_file)
        report["pids"] = {n: p["pid"] for n, p in pids0.items()}
        rss, fds = sample(pids0)
        report["before"] = {"rss_mb": rss, "fds": fds}
        for i in range(flights):
            label, config = soak_config(i, tracker, velocity_model)
            t0 = time.monotonic()
            row: dict = {"index": i, "config": label, "seed": config.seed}
            try:
                flight = attached_fly(run_id, connect, config, Clock.LOCKSTEP)
                result = flight.outcome.result
                row.update(success=bool(result.success), aborted=False, reason=None, energy_j=result.energy_j, timed_out=result.timed_out,
                           recording=None if flight.recording is None else flight.recording.path)
            except FlightAborted as e:
                result = None
                row.update(success=False, aborted=True, reason=e.reason, energy_j=None, timed_out=False, recording=None)
            row["wall_s"] = round(time.monotonic() - t0, 2)
            got = comparable(result)
            # The same config flown before must give the same result; the first flights also against the reference.
            if label in first_seen:
                row["matches"] = got is not None and got == first_seen[label]
                row["matches_what"] = "earlier flight"
            elif i < check:
                first_seen[label] = got
                ref = reference(config)
                row["matches"] = got is not None and got == ref
                row["matches_what"] = "in-process reference"
            else:
                first_seen[label] = got
                row["matches"], row["matches_what"] = None, None
            pids = service_pids(state_file)
            row["restarts"] = {n: p["restarts"] for n, p in pids.items() if p["restarts"]}
            row["rss_mb"], row["fds"] = sample(pids)
            row["gaps"] = None
            report["flights"].append(row)
            pending_gaps.append(row)
            count_gaps(final=False)
            report["summary"] = _summary(report, baseline)
            _write_json(json_path, report)
            bar.update(i + 1, f"{'ok' if row['success'] else 'FAIL'} "
                       f"{'=' if row['matches'] else ('!=' if row['matches'] is False else ' ')} {row['wall_s']:.1f} s")
        report["complete"] = True
    finally:
        bar.close()
        if stop is not None:
            stop()  # the recorder finishes the last flight's file
        count_gaps(final=True)
        report["summary"] = _summary(report, baseline)
        _write_json(json_path, report)
    return report


def _summary(report: dict, baseline: int) -> dict:
    fl = report["flights"]
    out = _growth(fl, baseline)
    out.update(
        flights=len(fl), successes=sum(f["success"] for f in fl), aborted=sum(f["aborted"] for f in fl),
        compared=sum(f["matches"] is not None for f in fl), mismatches=sum(f["matches"] is False for f in fl),
        restarts=sum(sum(f["restarts"].values()) for f in fl[-1:]), recording_gaps=report["recording_gaps"],
        mean_wall_s=round(sum(f["wall_s"] for f in fl) / len(fl), 2) if fl else None,
    )
    return out


def format_table(report: dict) -> str:
    """The per-service table: RSS at the baseline flight and at the last, growth, fds."""
    s = report["summary"]
    if not s.get("services"):
        return "no flights"
    b, e = s["baseline_flight"], s["last_flight"]
    lines = [f"{'service':<14} {'RSS@' + str(b):>9} {'RSS@' + str(e):>9} {'growth':>8} {'fds@' + str(b):>8} {'fds@' + str(e):>8}  fds range"]
    for name, r in s["services"].items():
        g = "-" if r["growth_pct"] is None else f"{r['growth_pct']:+.1f} %"
        lines.append(f"{name:<14} {r['rss_mb_base'] or 0:>9.1f} {r['rss_mb_last'] or 0:>9.1f} {g:>8} {r['fds_base'] or 0:>8} {r['fds_last'] or 0:>8}  "
                     f"{r['fds_min']}..{r['fds_max']}")
    lines.append(f"flights {s['flights']}: {s['successes']} succeeded, {s['aborted']} aborted; outcomes compared {s['compared']}, "
                 f"mismatches {s['mismatches']}; recording gaps {s['recording_gaps']}; fds constant: {s['fds_constant']}; "
                 f"max RSS growth {s['max_growth_pct']} %; mean {s['mean_wall_s']} s per flight")
    return "\n".join(lines)
