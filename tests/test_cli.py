import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def run(*args, check=True):
    p = subprocess.run([sys.executable, "-m", "evplanner", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_fly_json_contract():
    p = run("fly", "--depth", "3", "--drone-y", "1", "--gate-y", "-1", "--gate-speed", "0.8", "--gate-direction", "+1", "--tracker", "oracle", "--seed", "3", "--json")
    out = json.loads(p.stdout)
    for key in ("success", "collided", "crossed_inside", "energy_j", "flight_time_s", "hover_time_s", "min_clearance_m", "sim_time_s", "wall_time_s",
                "tracker", "perception_time_s", "detection_latency_ms", "velocity_model", "v_pred_m_s", "t_traj_s", "t_traj_lengthened"):
        assert key in out
    for repeated in ("v_pred", "detection_latency_ms_p50", "detection_latency_ms_p99"):  # each figure once: the unit-named or the nested one
        assert repeated not in out
    assert out["success"] is True and out["collided"] is False
    assert out["tracker"] == "oracle" and out["detection_latency_ms"] == {"p50": None, "p99": None}
    assert out["velocity_model"] == "pgnn" and not out["velocity_fallback"] and 2.0 < out["v_pred_m_s"] < 3.5  # the network's speed for 3 m
    assert 200 < out["energy_j"] < 400
    assert out["seed"] == 3
    cal = out["latency_calibration"]  # the shipped calibration, named the same on every machine, and its content hash
    assert cal["path"] == "evplanner/tracking/data/latency-calibration.json"
    assert cal["sha256"] == hashlib.sha256((REPO / cal["path"]).read_bytes()).hexdigest()
    assert out["latency_mode"] == "calibrated" and out["reproducible"] is True and out["dropped"] == {} and out["late_ticks"] == 0 and out["behind"] is False
    assert p.stderr == ""


def test_energy_hover_json():
    out = json.loads(run("energy", "hover", "--json").stdout)
    assert out["power_w"] == pytest.approx(120.0, rel=0.03)
    assert json.loads(run("energy", "hover", "--set", "paper_table", "--json").stdout)["power_w"] == pytest.approx(146, rel=0.02)


@pytest.mark.parametrize(
    "args",
    [
        ("fly", "--depth", "-1"),
        ("fly", "--tracker", "sonar"),
        ("fly", "--gate-y", "2.5"),
        ("fly", "--gate-direction", "0"),
        ("fly", "--cruise-speed", "0"),
        ("fly", "--no-such-flag"),
        ("fly", "--velocity-model", "warp"),
        ("fly", "--velocity-model", "fixed:-2"),
        ("eval", "closed-loop", "--trackers", "sonar"),
        ("retrack", "/nonexistent.mcap"),
        ("replay", "/nonexistent.mcap", "--run", "x"),
        ("energy", "hover", "--set", "nope"),
        ("nosuchcommand",),
    ],
)
def test_bad_arguments_are_one_line_and_non_zero(args):
    p = run(*args, check=False)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stdout == ""


def _all_commands():
    """Every command path of the CLI, walked from the click group: a new command is covered without
    anyone adding it here."""
    import click

    from evplanner.cli import cli

    out = [()]

    def walk(group, path):
        for name, cmd in group.commands.items():
            out.append((*path, name))
            if isinstance(cmd, click.Group):
                walk(cmd, (*path, name))

    walk(cli, ())
    return out


@pytest.mark.parametrize("cmd", _all_commands(), ids=lambda c: " ".join(c) or "evplanner")
def test_every_command_has_help(cmd):
    p = run(*cmd, "--help")
    assert "Usage:" in p.stdout


def test_fly_writes_a_plot(tmp_path):
    png = tmp_path / "flight.png"
    run("fly", "--in-process", "--plot", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fly_over_zenoh_json_has_run_fields(tmp_path):
    out = json.loads(run("fly", "--depth", "3", "--record", str(tmp_path / "r.mcap"), "--json").stdout)
    assert out["success"] and out["clock"] == "lockstep"
    assert out["recording"] == str(tmp_path / "r.mcap") and out["run_id"]
    assert out["rtf"] > 0
    info = json.loads(run("info", out["recording"], "--json").stdout)
    assert info["complete"] and info["messages"] > 1000
    assert info["sim_duration_s"] == pytest.approx(out["sim_time_s"], abs=0.01) and info["wall_duration_s"] > 0
    assert info["bytes"] == (tmp_path / "r.mcap").stat().st_size
    assert info["payload_bytes"] == sum(st["bytes"] for st in info["streams"].values()) > info["bytes"]  # zstd
    rrd = tmp_path / "r.rrd"
    run("convert", out["recording"], "-o", str(rrd))
    assert rrd.stat().st_size > 1000


def test_recording_is_never_overwritten(tmp_path):
    target = tmp_path / "exists.mcap"
    target.write_bytes(b"keep")
    p = run("fly", "--record", str(target), check=False)
    assert p.returncode == 2 and f"{target} exists: pass --force" in p.stderr
    assert target.read_bytes() == b"keep"


def test_schemas_check_passes():
    assert "up to date" in run("schemas", "--check").stdout


def test_eval_tracking_json_shape(tmp_path):
    out = json.loads(run("eval", "tracking", "--seconds", "0.6", "--plot", str(tmp_path / "iou.png"), "--json").stdout)
    assert set(out) == {"ev", "depth"}
    for name in ("ev", "depth"):
        assert set(out[name]) == {"2", "3", "4", "5", "6"}
        for r in out[name].values():
            assert {"mean_iou", "peak_iou", "lateral_error_m", "latency_ms_p50", "latency_ms_p99", "frames"} <= set(r)
            assert r["frames"] > 0 and 0.5 < r["mean_iou"] <= 1.0
    assert (tmp_path / "iou.png").read_bytes()[:4] == b"\x89PNG"


def test_bench_render_json_contract():
    out = json.loads(run("bench", "render", "--frames", "3", "--json").stdout)
    rows = {(r["renderer"], r["width"], r["height"]): r for r in out["results"]}
    assert set(rows) == {(r, w, h) for r in ("raycast", "pybullet") for w, h in ((320, 240), (640, 480))}
    assert all(0 < r["ms_p50"] <= r["ms_p90"] for r in rows.values())
    # generous: the ray caster is ~10x faster; slower than TinyRenderer would be a bug
    assert rows[("raycast", 320, 240)]["ms_p50"] < rows[("pybullet", 320, 240)]["ms_p50"]
    assert out["speedup_320x240"] == pytest.approx(rows[("pybullet", 320, 240)]["ms_p50"] / rows[("raycast", 320, 240)]["ms_p50"])


SAMPLE = REPO / "recordings" / "samples" / "ev-depth-3m.mcap"


@pytest.mark.parametrize("cmd", [("fly",), ("record",), ("replay",), ("certs",), ("soak",), ("up",), ("alive",), ("topic", "list"), ("topic", "echo"), ("topic", "hz"), ("topic", "pub")])
def test_every_command_that_takes_a_run_spells_it_run_with_run_id_as_alias(cmd):
    assert "--run, --run-id" in run(*cmd, "--help").stdout


def test_run_id_is_the_run_on_certs_and_replay(tmp_path):
    out = json.loads(run("certs", "-o", str(tmp_path / "c"), "--run-id", "r7", "--json").stdout)
    assert out["run_id"] == "r7" and "sim.r7" in out["users"]
    p = run("replay", str(SAMPLE), "--run-id", "x", "--through", "tracker_ev", check=False)
    assert p.returncode == 2 and "no --run" in p.stderr  # --run-id is --run: refused with --through like it


@pytest.mark.parametrize(
    "args, says",
    [
        (("fly", "--record-frames"), "--record-frames needs --record"),
        (("demo", "--record-frames"), "--record-frames needs --record"),
        (("fly", "--strict"), "--strict needs --clock realtime"),
        (("fly", "--clock", "realtime", "--latency", "model"), "--latency needs --clock lockstep"),
        (("bench", "latency", "--ks-plot", "k.png"), "--ks-plot needs --ks"),
        (("bench", "latency", "--lockstep-flights", "3"), "--lockstep-flights needs --ks"),
        (("bench", "latency", "-o", "cal.json"), "-o needs --calibrate"),
        (("record", "--run", "demo", "--record-frames", "--frame-rate", "5"), "give it or --frame-rate, not both"),
        (("report", "--check", "1", "-o", "r.md"), "-o needs a report to write"),
        (("replay", str(SAMPLE), "--run", "x", "--force"), "--force needs --through"),
    ],
)
def test_an_option_that_would_do_nothing_without_its_partner_is_a_usage_error(args, says, tmp_path):
    t0 = time.monotonic()
    p = run(*args, check=False)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [p.stderr.strip()] and says in p.stderr, p.stderr
    assert p.stdout == "" and time.monotonic() - t0 < 60  # refused before any flight


def test_ctrl_c_during_fly_json_prints_an_interrupted_object_and_exits_130(tmp_path):
    rec = tmp_path / "r.mcap"
    # Realtime from 10 m: seconds of wall time after the recorder is up, so Ctrl-C lands mid-flight
    # (a lockstep flight could end before the signal on a fast machine).
    fly = subprocess.Popen([sys.executable, "-m", "evplanner", "fly", "--depth", "10", "--clock", "realtime", "--max-sim-time", "60", "--record", str(rec),
                            "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    while not Path(str(rec) + ".part").exists() and time.monotonic() < deadline and fly.poll() is None:
        time.sleep(0.1)  # the recorder is up: the pipeline is starting or flying
    assert fly.poll() is None, fly.communicate()
    fly.send_signal(signal.SIGINT)
    out, err = fly.communicate(timeout=60)
    assert fly.returncode == 130, err
    report = json.loads(out)
    assert report["interrupted"] is True and report["success"] is False
    assert report["run_id"] and report["recording"] == str(rec) and report["tracker"] == "oracle" and report["seed"] == 0
    assert err.splitlines()[-1] == "evplanner: interrupted" and "" not in err.splitlines()  # one line, no blank one before it


def test_only_the_commands_that_fly_carry_the_flight_exit_codes():
    text = run("fly", "--help").stdout
    assert "Exit codes:" in text and all(f"  {c}  " in text for c in range(5))
    demo = run("demo", "--help").stdout
    assert "Exit codes:" in demo and "  3  " in demo and "  4  " not in demo  # lockstep: never behind
    for cmd in (("view",), ("info",), ("convert",), ("export",), ("report",), ("compose",), ("bench", "physics")):
        assert "Exit codes" not in run(*cmd, "--help").stdout, cmd


def test_top_level_help_groups_the_commands_and_says_where_to_start():
    text = run("--help").stdout
    sections = ["Start here:", "Pipelines:", "Recordings:", "Experiments:", "Benchmarks:"]
    at = [text.index(s) for s in sections]
    assert at == sorted(at) and "evplanner demo" in text.split("Options:")[0]
    start = text[at[0]:at[1]].split()[2:]
    assert start[0] == "demo" and "fly" in start
    listed = [line.split()[0] for line in text[at[0]:].splitlines() if line.startswith("  ")]
    import evplanner.cli as c

    assert sorted(listed) == sorted(n for n, cmd in c.cli.commands.items() if not cmd.hidden)  # each command once


def test_info_json_holds_the_recorder_summary_as_an_object():
    meta = json.loads(run("info", str(SAMPLE), "--json").stdout)["metadata"]
    summary = meta["recorder_summary"]["summary"]
    assert isinstance(summary, dict) and summary["messages"] == 4415
    assert isinstance(meta["flight/0"]["config"], dict) and meta["flight/0"]["config"]["scenario"]["depth_m"] == 3.0
    assert meta["flight/0"]["seed"] == "0"  # a plain string stays one


@pytest.mark.slow
def test_an_interrupted_sweep_records_its_wall_time(tmp_path):
    out = tmp_path / "smoke"
    sweep = subprocess.Popen([sys.executable, "-m", "evplanner", "sweep", str(REPO / "experiments" / "smoke.toml"), "-o", str(out), "--json"],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = out / "flights.jsonl"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 150 and not (lines.exists() and lines.read_text().count("\n") >= 1):
        time.sleep(0.2)
    assert sweep.poll() is None, sweep.communicate()
    sweep.send_signal(signal.SIGINT)
    _, err = sweep.communicate(timeout=60)
    assert sweep.returncode == 130, err
    logged = [json.loads(line) for line in (out / "sweeps.jsonl").read_text().splitlines()]
    assert len(logged) == 1 and logged[0]["interrupted"] is True and logged[0]["finished"] is None
    flown = len(lines.read_text().splitlines())
    assert logged[0]["flown_now"] == flown >= 1 and 0 < logged[0]["wall_time_s"] < time.monotonic() - t0 + 5


def test_the_install_prints_no_deprecation_warning():
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-e", str(REPO), "--no-deps", "--dry-run", "--no-build-isolation"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "Warning" not in p.stdout + p.stderr and "deprecated" not in p.stdout + p.stderr, p.stdout + p.stderr
