"""`evplanner report --check N [results/]`: fly N rows of the committed results again and compare.

The results are a claim about the code: each row is the outcome of a lockstep, seeded flight, so
flying its settings and seed again must give it back. On the machine that flew it (the row's
`machine` fingerprint, else its sweeps' when they all agree: `evplanner.machine`) it must come
back bit for bit; on any other machine every number within `machine.CROSS_MACHINE_RTOL` (1e-9
relative) and every outcome (success, counts, flags) exactly. A row that comes back otherwise is
a mismatch: the code has drifted from its results (fly them again) or they were never its own.

The rows are picked deterministically and spread: the results are grouped by experiment and
tracker (or measure), each group ordered by a hash of the row ids, and the groups take turns.
Ordinary flights are flown in-process (`fly_in_process`, bit-identical to the sweep's bus
flights); reference rows and tracking hovers through the sweep's own dispatch (`sweep._fly`).
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

from evplanner import machine
from evplanner.experiments.report import REFERENCES, load_results

EXTRA_FIELDS = ("model_energy_j", "t_cross_s")
"""Result fields of a best-known-flight row beyond a flight's (`experiments/best.py`)."""


def _result_fields() -> tuple[str, ...]:
    from evplanner.experiments.sweep import ROW_FIELDS, TRACKING_FIELDS, WALL_CLOCK_FIELDS

    return tuple(k for k in dict.fromkeys((*ROW_FIELDS, *TRACKING_FIELDS, *EXTRA_FIELDS)) if k not in WALL_CLOCK_FIELDS)


def pick(results: dict, n: int) -> list[tuple[str, dict]]:
    """`n` (experiment, row) pairs, spread over experiments and trackers, the same every time."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for name, res in sorted(results.items()):
        for r in res.rows:
            groups[(name, r["tracker"] if r.get("measure", "flight") == "flight" else str(r.get("measure")))].append(r)
    queues = {g: sorted({r["id"]: r for r in rows}.values(), key=lambda r: hashlib.sha1(r["id"].encode()).hexdigest())
              for g, rows in sorted(groups.items())}
    out: list[tuple[str, dict]] = []
    while len(out) < n and any(queues.values()):
        for (name, _), q in queues.items():
            if q and len(out) < n:
                out.append((name, q.pop(0)))
    return out


def flown_by(row: dict, sweeps: list[dict]) -> str | None:
    """The fingerprint of the machine that flew `row`: its own, else its sweeps' if they all
    recorded the same one (None: unknown, so another machine's)."""
    if row.get("machine"):
        return str(row["machine"])
    prints = {s["machine"].get("fingerprint") if isinstance(s.get("machine"), dict) else None for s in sweeps}
    return prints.pop() if len(prints) == 1 else None


def refly(row: dict) -> dict:
    """The row's flight flown again from its settings and seed: its result fields."""
    from evplanner.dataflow.flight import fly_in_process
    from evplanner.experiments import sweep

    flight = {**sweep.SETTINGS, **sweep.ADDED_SETTINGS, **{k: row[k] for k in sweep.SETTINGS if k in row},  # a row without a setting predates it
              "id": row["id"], "part": row.get("part", ""), "run": row.get("run", 0), "seed": row["seed"]}
    if flight["measure"] != "flight" or flight["tracker"] in REFERENCES:
        return sweep._fly(flight)
    result, _ = fly_in_process(sweep.flight_config_of(flight))
    return {k: getattr(result, k) for k in sweep.ROW_FIELDS if hasattr(result, k)}


def check(root: str | Path, n: int, progress: bool = False, experiments: list[str] | None = None) -> dict:
    """Fly `n` rows of the results under `root` (of `experiments` only, when given) again; each
    row's differences (none: it holds)."""
    from tqdm import tqdm

    results = load_results(root)
    if experiments is not None:
        results = {name: res for name, res in results.items() if name in experiments}
    here = machine.record()["fingerprint"]
    fields = _result_fields()
    rows = []
    for name, row in tqdm(pick(results, n), desc="report --check", unit="flight", disable=not progress):
        by = flown_by(row, results[name].sweeps)
        same = by == here
        try:
            got = refly(row)
            diffs = machine.differences(got, row, same, keys=[k for k in fields if k in row])
        except Exception as e:  # noqa: BLE001 (a row the code cannot fly any more is a mismatch, said in one line)
            diffs = [f"cannot fly it again: {type(e).__name__}: {e}"]
        rows.append({"experiment": name, "id": row["id"], "tracker": row["tracker"], "measure": row.get("measure", "flight"),
                     "seed": row["seed"], "flown_by": by, "same_machine": same,
                     "rule": "bit-identical" if same else f"within {machine.CROSS_MACHINE_RTOL:g} relative, same outcome",
                     "differences": diffs})
    return {"results": str(root), "checked": len(rows), "machine": here, "mismatches": sum(bool(r["differences"]) for r in rows),
            "rows": rows}


def mismatch_lines(report: dict) -> list[str]:
    """One line per differing field of each mismatching row."""
    return [f"{r['experiment']} {r['id']} ({r['tracker']}, seed {r['seed']}, {r['rule']}): {d}"
            for r in report["rows"] for d in r["differences"]]


def summary_line(report: dict) -> str:
    """`check`'s report in one line: rows flown again (how many on the machine that flew them) and mismatches."""
    same = sum(r["same_machine"] for r in report["rows"])
    return f"{report['checked']} rows flown again ({same} on the machine that flew them): {report['mismatches']} mismatch(es)"
