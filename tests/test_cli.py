import hashlib
import json
import subprocess
import sys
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
                "tracker", "perception_time_s", "detection_latency_ms", "velocity_model", "v_pred", "t_traj_s", "t_traj_lengthened"):
        assert key in out
    assert out["success"] is True and out["collided"] is False
    assert out["tracker"] == "oracle" and out["detection_latency_ms"] == {"p50": None, "p99": None}
    assert out["velocity_model"] == "pgnn" and not out["velocity_fallback"] and 2.0 < out["v_pred"] < 3.5  # the network's speed for 3 m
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


@pytest.mark.parametrize(
    "cmd",
    [(), ("fly",), ("energy",), ("energy", "hover"), ("table",), ("bench",), ("bench", "physics"), ("bench", "render"), ("up",), ("ps",),
     ("alive",), ("record",), ("info",), ("recover",), ("convert",), ("schemas",), ("eval",), ("eval", "tracking"), ("bench", "tracking"),
     ("demo",), ("retrack",), ("replay",), ("eval", "closed-loop"), ("pgnn",), ("pgnn", "dataset"), ("pgnn", "train"), ("pgnn", "eval"), ("bench", "pgnn"),
     ("bench", "latency"), ("bench", "realtime"), ("bench", "bus"), ("sweep",), ("compose",)],
)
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
    assert p.returncode != 0 and "never overwritten" in p.stderr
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
