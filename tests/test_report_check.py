"""`evplanner report --check N`: committed results flown again, bit for bit on their machine and
within 1e-9 relative with the same outcome on another (`evplanner.machine`). A tiny result set
is swept here (the real sweep: a worker process, its own router and services), then checked,
then tampered with."""

import json
from pathlib import Path

import msgspec
import pytest

from evplanner.experiments.check import check, pick
from evplanner.experiments.report import load_results
from evplanner.experiments.sweep import run_sweep
from evplanner.machine import record
from helpers import cli

OTHER_MACHINE = "0" * 16


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two oracle flights (seeds 0 and 1) swept into a results folder."""
    root = tmp_path_factory.mktemp("check")
    toml = root / "tiny.toml"
    toml.write_text('name = "tiny"\nruns = 2\n[grid]\ntracker = ["oracle"]\n[fixed]\ndepth_m = 3.0\ndrone_y_m = 1.0\ngate_y_m = -1.0\n')
    out = root / "results" / "tiny"
    report = run_sweep(toml, out, workers=1)
    assert report["flights"] == 2 and report["successes"] == 2
    return out


def _rows(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "flights.jsonl").read_text().splitlines()]


def _variant(tiny: Path, tmp_path: Path, change) -> Path:
    """A copy of the tiny results with `change(row)` applied to the row `--check 1` flies."""
    root = tmp_path / "results"
    (root / "tiny").mkdir(parents=True)
    for f in ("experiment.json", "sweeps.jsonl"):
        (root / "tiny" / f).write_bytes((tiny / f).read_bytes())
    target = pick(load_results(tiny.parent), 1)[0][1]["id"]
    rows = [change(dict(r)) if r["id"] == target else r for r in _rows(tiny)]
    (root / "tiny" / "flights.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return root


def test_the_sweep_records_its_machine_and_its_rows_come_back_bit_for_bit(tiny):
    rows = _rows(tiny)
    here = record()
    assert {r["machine"] for r in rows} == {here["fingerprint"]}
    sweep = json.loads((tiny / "sweeps.jsonl").read_text().splitlines()[0])
    assert sweep["machine"]["fingerprint"] == here["fingerprint"] and sweep["machine"]["isa_flags"] == here["isa_flags"]
    rep = check(tiny.parent, 5)
    assert rep["checked"] == 2 and rep["mismatches"] == 0, rep
    assert all(r["same_machine"] and r["rule"] == "bit-identical" for r in rep["rows"])


def test_a_row_off_in_its_last_bits_fails_on_its_own_machine(tiny, tmp_path):
    root = _variant(tiny, tmp_path, lambda r: {**r, "energy_j": r["energy_j"] * (1 + 1e-12)})
    p = cli("report", "--check", "1", str(root))
    assert p.returncode == 1, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("evplanner: mismatch:")]
    assert len(lines) == 1 and "tiny" in lines[0] and "bit-identical" in lines[0] and "energy_j" in lines[0], p.stderr
    assert "1 rows flown again (1 on the machine that flew them): 1 mismatch(es)" in p.stdout


@pytest.mark.parametrize("change, holds", [
    (lambda r: {**r, "energy_j": r["energy_j"] * (1 + 1e-12), "hover_time_s": r["hover_time_s"] * (1 - 1e-12)}, True),
    (lambda r: {**r, "energy_j": r["energy_j"] * (1 + 1e-6)}, False),
    (lambda r: {**r, "success": not r["success"]}, False),
    (lambda r: {**r, "detections_used": r["detections_used"] + 1}, False),
], ids=["1e-12: within the tolerance", "1e-6: a real deviation", "another outcome", "another count"])
def test_on_another_machine_a_row_holds_within_1e_9_relative_with_the_same_outcome(tiny, tmp_path, change, holds):
    """The cross-machine comparison: the committed row perturbed at 1e-12 relative still passes;
    a 1e-6 deviation, a flipped outcome or another count fails."""
    root = _variant(tiny, tmp_path, lambda r: change({**r, "machine": OTHER_MACHINE}))
    rep = check(root, 1)
    assert rep["rows"][0]["same_machine"] is False and rep["rows"][0]["rule"].startswith("within 1e-09")
    assert (rep["mismatches"] == 0) is holds, rep["rows"][0]["differences"]


def test_the_rows_are_picked_spread_and_the_same_every_time():
    """From the committed small set: every experiment and tracker gets a turn before any gets two."""
    res = load_results(Path(__file__).resolve().parent / "data" / "results-smoke")
    a, b = pick(res, 12), pick(res, 12)
    assert [r["id"] for _, r in a] == [r["id"] for _, r in b]
    groups = {(n, r["tracker"] if r["measure"] == "flight" else r["measure"]) for n, rs in res.items() for r in rs.rows}
    first = pick(res, len(groups))
    assert {(n, r["tracker"] if r["measure"] == "flight" else r["measure"]) for n, r in first} == groups


def _copy_with(src: Path, dst: Path, change) -> Path:
    import shutil

    shutil.copytree(src, dst)
    for f in dst.glob("*/flights.jsonl"):
        rows = [json.loads(line) for line in f.read_text().splitlines()]
        f.write_text("".join(json.dumps(r) + "\n" for r in change(rows)))
    return dst


RESULT_NUMBERS = ("energy_j", "hover_energy_j", "flight_energy_j", "crossing_offset_m", "min_clearance_m", "mean_iou", "lateral_error_m")


def _nudged(rel: float):
    def change(rows):
        return [{**r, **{k: r[k] * (1 + rel * (-1) ** i) for k in RESULT_NUMBERS if isinstance(r.get(k), float)}} for i, r in enumerate(rows)]
    return change


@pytest.mark.parametrize("change, same", [
    (lambda rows: rows[::-1], True), (_nudged(1e-12), True), (_nudged(1e-3), False),
], ids=["another summation order", "results perturbed at 1e-12", "results perturbed at 1e-3"])
def test_the_report_is_the_same_on_every_machine(tmp_path, change, same):
    """docs/results.md is compared byte for byte with the report of the committed results: the
    report sums with `math.fsum` (exactly rounded, so independent of the order another CPU's
    SIMD sums in) and fits without LAPACK, so the same committed bytes give the same Markdown on
    any machine. Shown on the committed small set: rows in another order give the same report,
    result figures perturbed at 1e-12 relative too; at 1e-3 the printed figures (3 decimals) move."""
    from evplanner.experiments.report import write_report

    small = Path(__file__).resolve().parent / "data" / "results-smoke"
    root = _copy_with(small, tmp_path / "results", change)
    write_report(root, tmp_path / "out" / "results.md")
    assert ((tmp_path / "out" / "results.md").read_bytes() == (small.parent / "results-smoke.md").read_bytes()) is same


def test_the_committed_results_are_what_the_code_flies():
    """`report --check 3` on the committed results that carry machine records, the suite's guard
    against results drifting from the code. Rows with no machine fingerprint come from code that
    predates the records, so this code need not fly them the same; their experiment is left out
    (`report` names the code commit that flew each one)."""
    root = Path(__file__).resolve().parents[1] / "results"
    recorded = sorted(name for name, res in load_results(root).items() if res.rows and all(r.get("machine") for r in res.rows))
    if not recorded:
        pytest.skip("no committed experiment carries machine records: fly them again (evplanner sweep), then this checks them")
    rep = check(root, 3, experiments=recorded)
    assert rep["checked"] == 3 and rep["mismatches"] == 0, rep["rows"]


def test_the_report_reads_best_known_flight_rows_and_computes_its_goal(tmp_path):
    """An energy result with `best` rows (the best known flight, `eval best`'s fields) beside
    EV and Depth: named the best known flight, EV / best, Depth / best and EV / Depth per start,
    the goal met or not from the numbers (1.1002 is not <= 1.1), each figure's rule and latency."""
    from evplanner.experiments.report import goal, write_report
    from evplanner.experiments.sweep import Experiment

    exp = Experiment(name="energy", runs=2, grid={"start": ["d2/y-2"], "tracker": ["ev", "depth", "best"]},
                     fixed={"commit_rule": "uncertainty", "latency": "calibrated"})
    energy = {"ev": [330.06, 300.0], "depth": [340.0, 310.0], "best": [300.0, 300.0]}
    rows = []
    for f in exp.flights():
        row = {**f, "success": True, "collided": False, "timed_out": False, "crossed_inside": True, "energy_j": energy[f["tracker"]][f["run"]],
               "hover_energy_j": 0.0, "flight_energy_j": energy[f["tracker"]][f["run"]], "hover_time_s": 0.0, "crossing_offset_m": 0.3}
        if f["tracker"] == "best":
            row.update(model_energy_j=295.0, t_cross_s=1.2)
        else:
            row["latency_mode"] = "calibrated"
        rows.append(row)
    folder = tmp_path / "results" / "energy"
    folder.mkdir(parents=True)
    (folder / "experiment.json").write_bytes(msgspec.json.encode(exp))
    (folder / "flights.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    write_report(tmp_path / "results", tmp_path / "out" / "results.md")
    text = (tmp_path / "out" / "results.md").read_text()
    assert "best known flight" in text and "centre-crossing" not in text and "physical limit" not in text
    assert "| EV / best known flight (uncertainty rule, calibrated latency) | – | 1.050 (goal ≤ 1.1 met; 1 of 2 flights above it; worst flight 1.100) |" in text
    assert "| d2/y-2 | 315 ± 21 | 325 ± 21 | – | 300 | 1.050 | 1.083 | 0.969 |" in text
    assert "against the optimal control model's 295.0 ± 0.0 J" in text
    assert goal([1.1002], 1.1).startswith("goal ≤ 1.1 not met; 1 of 1") and goal([1.1, 1.1], 1.1).startswith("goal ≤ 1.1 met; 0 of 2")
