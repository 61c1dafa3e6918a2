"""The machine record beside every committed result, and the comparison rule it decides."""

import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from evplanner import machine
from evplanner.machine import CROSS_MACHINE_RTOL, close, differences, fingerprint, record, same_machine

REPO = Path(__file__).resolve().parents[1]


def test_the_record_is_this_cpu_with_its_isa_flags_and_a_stable_fingerprint(tmp_path):
    rec = record()
    info = machine._cpuinfo()
    assert rec["cpu_model"] == info["model name"] and rec["isa_flags"] == sorted(set(info["flags"].split()))
    assert {"sse2", "avx2"} <= set(rec["isa_flags"]) or rec["arch"] != "x86_64"
    assert rec["libraries"]["torch"].startswith("2.13.0") and rec["libraries"]["numpy"]
    assert rec["fingerprint"] == fingerprint(json.loads(json.dumps(rec))) and len(rec["fingerprint"]) == 16
    assert same_machine(rec) and not same_machine(None) and not same_machine({})
    other = {**rec, "isa_flags": [f for f in rec["isa_flags"] if f != "avx2"]}  # same model, other vector units
    assert fingerprint(other) != rec["fingerprint"] and not same_machine({**other, "fingerprint": fingerprint(other)})
    assert fingerprint({**rec, "cores": 64}) == rec["fingerprint"]  # the core count decides no rounding
    two = tmp_path / "cpuinfo"
    two.write_text("processor\t: 0\nmodel name\t: A\nflags\t\t: b a\n\nprocessor\t: 1\nmodel name\t: A\nflags\t\t: b a\n")
    assert machine._cpuinfo(two) == {"processor": "0", "model name": "A", "flags": "b a"}
    assert machine._cpuinfo(tmp_path / "none") == {}


def test_every_committed_result_a_test_compares_against_records_its_machine():
    """The shipped dataset and models (`pgnn`) each record their machine, and every committed sweep
    that records one records it whole (its fingerprint matches): a result is compared bit for bit
    on its own machine, within the tolerance on another (`report --check`)."""
    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load
    from evplanner.pgnn.model import load_model

    for rec in (load(files.DATASET).machine, load_model(files.PGNN).machine, load_model(files.ANN).machine):
        assert rec and rec["fingerprint"] == fingerprint(rec) and rec["isa_flags"] and rec["cpu_model"]
    for path in (REPO / "results").glob("*/sweeps.jsonl"):
        for line in path.read_text().splitlines():
            m = json.loads(line).get("machine")
            assert m is None or isinstance(m, str) or m["fingerprint"] == fingerprint(m), path


@given(st.floats(1e-3, 1e6), st.integers(-3, 3))
def test_close_is_1e_9_relative_and_a_1e_12_perturbation_passes_a_1e_6_one_fails(x, sign):
    assert close(x, x * (1 + sign * 1e-12)) and close(x * (1 + sign * 1e-12), x)
    assert sign == 0 or not close(x, x * (1 + sign * 1e-6))
    assert close(x, x * (1 + 0.9 * CROSS_MACHINE_RTOL)) and not close(x, x * (1 + 1.1 * CROSS_MACHINE_RTOL))


def test_differences_are_bits_on_one_machine_and_tolerance_plus_outcomes_across():
    want = {"energy_j": 300.0, "success": True, "detections_used": 12, "tracker": "ev", "p99": None, "x": math.nan}
    nudged = {**want, "energy_j": 300.0 * (1 + 1e-12)}
    assert differences(want, want, same=True) == [] and differences(dict(want), want, same=False) == []
    assert differences(nudged, want, same=False) == []
    assert differences(nudged, want, same=True) == ["energy_j: 300.0000000003 against 300.0 (1.0e-12 relative)"]
    for bad in ({"energy_j": 300.0003}, {"success": False}, {"detections_used": 13}, {"tracker": "depth"}, {"p99": 1.0}):
        assert len(differences({**want, **bad}, want, same=False)) == 1, bad
    assert differences({**want, "new_field": 1}, want, same=False, keys=list(want)) == []


@pytest.mark.parametrize("a, b, ok", [(None, None, True), (None, 0.0, False), (0.0, 0.0, True), (0.0, 1e-300, False),
                                      (math.nan, math.nan, True), (math.inf, math.inf, True), (True, 1.0, False)])
def test_close_at_the_edges(a, b, ok):
    assert close(a, b) is ok
