"""The one overwrite rule (evplanner/safepath.py), command by command: an existing output is
refused (exit 2, one line naming it and --force, its bytes unchanged) unless --force, and the
input is refused even with --force. The refusal comes before any work: before a flight, a
sweep, a training or a connection."""

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from helpers import cli

REPO = Path(__file__).resolve().parent.parent
SAMPLE = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"
SMALL = REPO / "tests" / "data" / "results-smoke"
KEEP = b"keep me\n"


def run(*args, cwd=None):
    return cli(*args, cwd=cwd)


def refused(p, *needles):
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture
def rec(tmp_path):
    """A private copy of the tracked sample recording (an EV and a Depth flight at 3 m)."""
    return Path(shutil.copy(SAMPLE, tmp_path / "in.mcap"))


# command -> (arguments with {out} and {in}, the output's name in tmp_path). {in} is the sample's copy.
WRITERS = {
    "fly --record": (["fly", "--depth", "3", "--record", "{out}"], "r.mcap"),
    "fly --rrd": (["fly", "--depth", "3", "--rrd", "{out}"], "r.mcap"),  # the user's case: a Rerun file over an MCAP
    "fly --plot": (["fly", "--in-process", "--plot", "{out}"], "f.png"),
    "demo --record": (["demo", "--record", "{out}"], "d.mcap"),
    "demo --rrd": (["demo", "--rrd", "{out}"], "d.rrd"),
    "convert": (["convert", "{in}", "-o", "{out}"], "o.rrd"),
    "export": (["export", "--foxglove", "{in}", "-o", "{out}"], "fox.mcap"),
    "recover": (["recover", "{in}", "-o", "{out}"], "fixed.mcap"),
    "report -o": (["report", "{results}", "-o", "{out}"], "report.md"),
    "report --readme": (["report", "{results}", "-o", "{tmp}/new.md", "--readme", "{out}"], "README.md"),
    "record": (["record", "--run", "demo", "-o", "{out}", "--connect", "tcp/127.0.0.1:9"], "rec.mcap"),
    "pgnn dataset": (["pgnn", "dataset", "-o", "{out}"], "ds.json"),
    "pgnn train": (["pgnn", "train", "--epochs", "1", "-o", "{tmp}/model"], "model.npz"),
    "pgnn eval": (["pgnn", "eval", "--plot-dir", "{tmp}"], "sample_efficiency.png"),
    "certs": (["certs", "-o", "{tmp}"], "ca.pem"),
    "compose": (["compose", "-o", "{out}"], "compose.yaml"),
    "bench latency --plot": (["bench", "latency", "--flights", "1", "--plot", "{out}"], "cdf.png"),
    "bench latency -o": (["bench", "latency", "--flights", "1", "--calibrate", "-o", "{out}"], "cal.json"),
    "bench realtime --record": (["bench", "realtime", "--flights", "1", "--record", "{out}"], "rt.mcap"),
    "compare": (["compare", "{in}", "-o", "{tmp}/cmp"], "cmp/compare.md"),
    "compare (its CDF plot)": (["compare", "{in}", "-o", "{tmp}/cmp"], "cmp/latency-cdf.png"),
    "compare (its tracking plot)": (["compare", "{in}", "-o", "{tmp}/cmp"], "cmp/tracking-over-time.png"),
    "replay --through": (["replay", "{in}", "--through", "tracker_ev", "-o", "{out}"], "through.mcap"),
    "table --plot": (["table", "--plot", "{out}"], "table.png"),
    "eval tracking --plot": (["eval", "tracking", "--plot", "{out}"], "iou.png"),
    "eval closed-loop --output": (["eval", "closed-loop", "--configs", "d2/row0", "--output", "{out}"], "cl.json"),
    "soak -o": (["soak", "--flights", "1", "-o", "{out}"], "soak.json"),
    "schemas": (["schemas", "--out", "{tmp}"], "Outcome.json"),
    "bench best --out": (["bench", "best", "--points", "d4/y2", "--out", "{out}"], "best.json"),
}


def _args(template, tmp_path, out, inp=None, results=None):
    return [a.format(out=out, tmp=tmp_path, results=results, **{"in": inp}) for a in template]


@pytest.mark.parametrize("command", WRITERS)
def test_an_existing_output_is_refused_before_any_work(command, tmp_path, rec):
    template, name = WRITERS[command]
    out = tmp_path / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(KEEP)
    results = Path(shutil.copytree(SMALL, tmp_path / "results"))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    t0 = time.monotonic()
    p = run(*_args(template, tmp_path, out, rec, results), cwd=tmp_path)
    refused(p, f"{out} exists", "pass --force")
    assert time.monotonic() - t0 < 60  # no flight, sweep or training ran (each takes minutes here)
    assert out.read_bytes() == KEEP and p.stdout == ""
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing else written either


FORCED = ["fly --plot", "convert", "export", "recover", "report -o", "report --readme", "compose", "certs", "compare", "pgnn train", "schemas",
          "replay --through"]
"""The writers cheap enough to let write over the file with --force (the others: the test above shows where they check)."""


@pytest.mark.parametrize("command", FORCED)
def test_force_writes_over_an_existing_output(command, tmp_path, rec):
    template, name = WRITERS[command]
    out = tmp_path / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(KEEP if command != "report --readme" else (REPO / "README.md").read_bytes())
    results = Path(shutil.copytree(SMALL, tmp_path / "results"))
    p = run(*_args(template, tmp_path, out, rec, results), "--force", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    written = out.read_bytes()
    assert written != KEEP and len(written) > 100
    if command == "certs":
        assert (tmp_path / "ca.key").stat().st_mode & 0o777 == 0o600  # a key written over is still private
    if command == "report --readme":
        assert written != (REPO / "README.md").read_bytes() and "from smoke sweeps alone" in (tmp_path / "new.md").read_text()


def test_fly_force_writes_the_recording_and_the_rrd_under_their_own_names(tmp_path):
    """The recorder and the viewer themselves write over the files (not beside them as r.1.mcap)."""
    out, rrd = tmp_path / "r.mcap", tmp_path / "r.rrd"
    out.write_bytes(KEEP)
    rrd.write_bytes(KEEP)
    p = run("fly", "--depth", "3", "--record", out, "--rrd", rrd, "--force", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert report["recording"] == str(out) and report["rrd"] == str(rrd)
    info = json.loads(run("info", out, "--json").stdout)
    assert info["complete"] and info["messages"] > 1000
    assert rrd.read_bytes()[:4] == b"RRF2"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["r.mcap", "r.rrd"]


def test_one_flight_output_over_another_is_refused(tmp_path):
    refused(run("fly", "--record", tmp_path / "x", "--rrd", tmp_path / "x", cwd=tmp_path), "--record and --rrd are the same file")
    refused(run("bench", "realtime", "--record", tmp_path / "x", "--rrd", tmp_path / "x", cwd=tmp_path), "--record and --rrd are the same file")


# command -> the arguments where the output is the input ({in}), --force given.
INPUTS = {
    "convert": ["convert", "{in}", "-o", "{out}"],
    "export": ["export", "--foxglove", "{in}", "-o", "{out}"],
    "recover": ["recover", "{in}", "-o", "{out}"],
    "replay --through": ["replay", "{in}", "--through", "tracker_ev", "-o", "{out}"],
    "pgnn train": ["pgnn", "train", "--epochs", "1", "--dataset", "{in}", "-o", "{stem}"],
}


@pytest.mark.parametrize("how", ["same path", "hard link"])
@pytest.mark.parametrize("command", INPUTS)
def test_the_input_is_refused_even_with_force(command, how, tmp_path, rec):
    inp = rec if command != "pgnn train" else Path(shutil.copy(REPO / "evplanner" / "pgnn" / "data" / "energy_sweep.json", tmp_path / "ds.json"))
    out = inp
    if how == "hard link":
        out = tmp_path / ("link" + inp.suffix)
        os.link(inp, out)
    before = inp.read_bytes()
    args = [a.format(out=out, stem=out.with_suffix(""), **{"in": inp}) for a in INPUTS[command]]
    p = run(*args, "--force", cwd=tmp_path)
    refused(p, "refusing to write over the input", "not even with --force")
    assert inp.read_bytes() == before and p.stdout == ""


def test_report_refuses_to_write_into_its_results_even_with_force(tmp_path):
    results = Path(shutil.copytree(SMALL, tmp_path / "results"))
    target = results / "energy" / "flights.jsonl"
    before = target.read_bytes()
    refused(run("report", results, "-o", target, "--force"), "never writes into its input")
    assert target.read_bytes() == before


def test_report_default_output_is_named_after_the_results_and_refuses_to_overwrite(tmp_path):
    """results-smoke/ goes to docs/results-smoke.md, not over docs/results.md; a second run is refused."""
    shutil.copytree(SMALL, tmp_path / "results-smoke")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_bytes(KEEP)
    p = run("report", "results-smoke", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["report"] == "docs/results-smoke.md"
    text = (tmp_path / "docs" / "results-smoke.md").read_text()
    assert "from smoke sweeps alone" in text and "-o docs/results.md" not in text  # it does not claim to be the full report
    assert (tmp_path / "docs" / "results.md").read_bytes() == KEEP
    refused(run("report", "results-smoke", cwd=tmp_path), "docs/results-smoke.md exists", "pass --force")


def test_no_two_outputs_of_one_command_are_one_file(tmp_path):
    """The rule is in `check_outputs` itself, so every writer with several outputs has it: by the
    option's name where a command names them, by the path otherwise (a hard link counts)."""
    from evplanner.errors import ConfigError
    from evplanner.safepath import check_outputs

    a = tmp_path / "a.png"
    with pytest.raises(ConfigError, match="are the same file"):
        check_outputs([a, None, a])
    a.write_bytes(b"x")
    os.link(a, tmp_path / "b.png")
    with pytest.raises(ConfigError, match="--plot and --ks-plot are the same file"):
        check_outputs({"--plot": a, "--ks-plot": tmp_path / "b.png"}, force=True)
    check_outputs([tmp_path / "c.png", tmp_path / "d.png"])  # distinct new files pass
