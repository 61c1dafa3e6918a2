import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import cli

REPO = Path(__file__).resolve().parent.parent


def run(*args, check=True):
    """`python -m evplanner ARGS` in its own process: for the commands that fly, time or catch a signal."""
    p = subprocess.run([sys.executable, "-m", "evplanner", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def invoke(capsys, *args, check=True) -> subprocess.CompletedProcess:
    """`evplanner ARGS` in this process, through the console entry's own `main` (its one-line
    errors and exit codes): for the commands that are refused, print help or read a file."""
    from evplanner.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    if check:
        assert rc == 0, out.err
    return subprocess.CompletedProcess(args, rc, out.out, out.err)


def help_text(*cmd: str) -> str:
    """The --help of command `cmd` (a path such as ("bench", "render")), in process."""
    from click.testing import CliRunner

    from evplanner.cli import cli

    r = CliRunner().invoke(cli, [*cmd, "--help"], prog_name="evplanner", terminal_width=78)  # as click wraps on an 80-column terminal
    assert r.exit_code == 0, r.output
    return r.output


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
    assert out["gate_maneuver"] is None and out["maneuver_to_crossing_s"] is None and 0.3 < out["crossing_time_s"] < out["sim_time_s"]
    assert out["perception"] is None and out["replans"] == 0  # the oracle perceives nothing
    cal = out["latency_calibration"]  # the shipped calibration, named the same on every machine, and its content hash
    assert cal["path"] == "evplanner/tracking/data/latency-calibration.json"
    assert cal["sha256"] == hashlib.sha256((REPO / cal["path"]).read_bytes()).hexdigest()
    assert out["latency_mode"] == "calibrated" and out["reproducible"] is True and out["dropped"] == {} and out["late_ticks"] == 0 and out["behind"] is False
    assert p.stderr == ""


def test_energy_hover_json(capsys):
    out = json.loads(invoke(capsys, "energy", "hover", "--json").stdout)
    assert out["power_w"] == pytest.approx(120.0, rel=0.03)
    assert json.loads(invoke(capsys, "energy", "hover", "--set", "paper_table", "--json").stdout)["power_w"] == pytest.approx(146, rel=0.02)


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
def test_bad_arguments_are_one_line_and_non_zero(args, capsys):
    p = invoke(capsys, *args, check=False)
    assert p.returncode != 0
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stdout == ""


def _all_commands() -> dict[tuple[str, ...], object]:
    """Every command of the CLI by its path, walked from the click group (the root is ()): a new
    command is covered without anyone adding it here."""
    import click

    from evplanner.cli import cli

    out = {(): cli}

    def walk(group, path):
        for name in group.list_commands(None):
            cmd = group.get_command(None, name)
            out[(*path, name)] = cmd
            if isinstance(cmd, click.Group):
                walk(cmd, (*path, name))

    walk(cli, ())
    return out


FLIGHT_EXIT_CODES = {("fly",), ("demo",), ("soak",), ("bench", "realtime")}
"""The commands that fly and say so in an "Exit codes:" epilog (soak has its own)."""


def test_the_walk_finds_every_command_and_subcommand():
    """The walk reaches the groups' subcommands, so a command added anywhere is counted (a list kept
    by hand misses the ones added after it)."""
    paths = set(_all_commands())
    assert {("fly",), ("demo",), ("eval", "closed-loop"), ("bench", "realtime"), ("topic", "pub"), ("pgnn", "eval"), ("energy", "hover"), ("schemas",)} <= paths
    assert len(paths) == 46  # the root, 26 commands, 19 subcommands of 6 groups


@pytest.mark.parametrize("cmd", list(_all_commands()), ids=lambda c: " ".join(c) or "evplanner")
def test_every_command_has_help(cmd):
    """Each command's --help (in process) starts with its usage line and names every option it takes."""
    text = help_text(*cmd)
    assert text.startswith(f"Usage: {' '.join(['evplanner', *cmd])} ")
    for param in _all_commands()[cmd].params:
        if getattr(param, "hidden", False) or param.param_type_name != "option":
            continue
        for spelling in [*param.opts, *param.secondary_opts]:
            assert spelling in text, (cmd, spelling)
    assert ("Exit codes:" in text) == (cmd in FLIGHT_EXIT_CODES), cmd


def test_the_console_entry_runs():
    """The one check in a process of its own: `python -m evplanner` and the installed `evplanner`
    script both reach the CLI and print the same help as the in-process group."""
    import shutil

    script = shutil.which("evplanner", path=str(Path(sys.executable).parent))
    assert script, "the console script is installed with the package"
    for argv in ([sys.executable, "-m", "evplanner", "--help"], [script, "--help"]):
        p = subprocess.run(argv, capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "80"})
        assert p.returncode == 0 and p.stderr == "", p.stderr
        assert p.stdout == help_text(), argv


def test_the_cli_is_a_package_of_modules_of_at_most_300_lines():
    import evplanner.cli as c

    folder = Path(c.__file__).parent
    assert hasattr(c, "__path__") and folder.name == "cli"
    sizes = {f.name: len(f.read_text().splitlines()) for f in folder.glob("*.py")}
    assert len(sizes) >= 8 and max(sizes.values()) <= 300, sizes


OWNERS_CHANGED = """
import evplanner.planner.params as planner, evplanner.scenario as scenario, evplanner.world.gate as gate

class Gate(gate.GateParams, frozen=True):
    half_range_m: float = 3.0

class Start(scenario.Scenario, frozen=True):
    depth_m: float = 5.0
    gate_speed_m_s: float = 1.1

class Planner(planner.PlannerParams, frozen=True):
    cruise_speed_m_s: float = 3.5

gate.GateParams, scenario.Scenario, planner.PlannerParams = Gate, Start, Planner
from click.testing import CliRunner
from evplanner.cli import cli
for cmd in (["fly"], ["demo"], ["table"], ["eval", "best"], ["eval", "closed-loop"]):
    print(" ".join(CliRunner().invoke(cli, [*cmd, "--help"], terminal_width=1000).output.split()))
"""


def test_the_help_texts_and_defaults_come_from_their_owners():
    """Change the owners' values (the gate's travel L in GateParams, the start configuration in
    Scenario, the cruise speed in PlannerParams) before the CLI is imported, in a process of its
    own: every help text and default follows them (a copied constant would not)."""
    p = subprocess.run([sys.executable, "-c", OWNERS_CHANGED], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    fly, demo, table, best, closed_loop = p.stdout.splitlines()
    for text in (fly, demo):
        assert "within +-L = +-3 m (its travel)" in text and "Drone start Y (m, within +-4)" in text  # L + the 1 m margin
        assert "(m, 1..10). [default: 5.0]" in text
    assert "Gate speed v_r (m/s, 0..4). [default: 1.1]" in fly and "(m/s, up to 16). [default: 3.5]" in fly
    assert table.count("[default: 1.1]") == 1 and table.count("[default: 3.5]") == 1
    assert "Distance to the gate plane (m). [default: 5.0]" in best and "Gate speed (m/s). [default: 1.1]" in best
    assert "Defaults to fixed (3.5 m/s)" in closed_loop


def test_eval_tracking_hovers_as_long_as_the_library():
    """--seconds copies TRACKING_HOVER_S (the CLI does not import its module, which imports torch)."""
    from evplanner.tracking.evaluate import TRACKING_HOVER_S

    assert next(p.default for p in _all_commands()[("eval", "tracking")].params if p.name == "seconds") == TRACKING_HOVER_S


def test_fly_writes_a_plot(tmp_path):
    png = tmp_path / "flight.png"
    run("fly", "--in-process", "--plot", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fly_over_zenoh_json_has_run_fields(tmp_path):
    out = json.loads(run("fly", "--depth", "3", "--record", str(tmp_path / "r.mcap"), "--json").stdout)
    assert out["success"] and out["clock"] == "lockstep"
    assert out["recording"] == str(tmp_path / "r.mcap") and out["run_id"]
    assert out["rtf"] > 0
    p = cli("info", out["recording"], "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["complete"] and info["messages"] > 1000
    assert info["sim_duration_s"] == pytest.approx(out["sim_time_s"], abs=0.01) and info["wall_duration_s"] > 0
    assert info["bytes"] == (tmp_path / "r.mcap").stat().st_size
    assert info["payload_bytes"] == sum(st["bytes"] for st in info["streams"].values()) > info["bytes"]  # zstd
    rrd = tmp_path / "r.rrd"
    p = cli("convert", out["recording"], "-o", str(rrd))
    assert p.returncode == 0, p.stderr
    assert rrd.stat().st_size > 1000


def test_recording_is_never_overwritten(tmp_path, capsys):
    target = tmp_path / "exists.mcap"
    target.write_bytes(b"keep")
    p = invoke(capsys, "fly", "--record", str(target), check=False)
    assert p.returncode == 2 and f"{target} exists: pass --force" in p.stderr
    assert target.read_bytes() == b"keep"


def test_schemas_check_passes(capsys):
    assert "up to date" in invoke(capsys, "schemas", "--check").stdout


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


def test_every_command_that_takes_a_run_spells_it_run_with_run_id_as_alias():
    takes_a_run = {cmd for cmd, c in _all_commands().items() if any(p.name == "run_id" for p in c.params)}
    assert {("fly",), ("record",), ("replay",), ("certs",), ("soak",), ("up",), ("alive",), ("topic", "list"), ("topic", "echo"), ("topic", "hz"),
            ("topic", "pub")} <= takes_a_run
    for cmd in takes_a_run:
        assert "--run, --run-id" in help_text(*cmd), cmd


def test_run_id_is_the_run_on_certs_and_replay(tmp_path, capsys):
    out = json.loads(invoke(capsys, "certs", "-o", str(tmp_path / "c"), "--run-id", "r7", "--json").stdout)
    assert out["run_id"] == "r7" and "sim.r7" in out["users"]
    p = invoke(capsys, "replay", str(SAMPLE), "--run-id", "x", "--through", "tracker_ev", check=False)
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
def test_an_option_that_would_do_nothing_without_its_partner_is_a_usage_error(args, says, tmp_path, capsys):
    t0 = time.monotonic()
    p = invoke(capsys, *args, check=False)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [p.stderr.strip()] and says in p.stderr, p.stderr
    assert p.stdout == "" and time.monotonic() - t0 < 60  # refused before any flight


def _sigint_default() -> None:
    """The child takes Ctrl-C as a terminal's foreground process does, whoever started the suite: a
    shell starts a background job with SIGINT ignored, and Python then never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_during_fly_json_prints_an_interrupted_object_and_exits_130(tmp_path):
    rec = tmp_path / "r.mcap"
    # Realtime from 10 m: seconds of wall time after the recorder is up, so Ctrl-C lands mid-flight
    # (a lockstep flight could end before the signal on a fast machine).
    fly = subprocess.Popen([sys.executable, "-m", "evplanner", "fly", "--depth", "10", "--clock", "realtime", "--max-sim-time", "60", "--record", str(rec),
                            "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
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
    text = help_text("fly")
    assert "Exit codes:" in text and all(f"  {c}  " in text for c in range(5))
    demo = help_text("demo")
    assert "Exit codes:" in demo and "  3  " in demo and "  4  " not in demo  # lockstep: never behind
    realtime = help_text("bench", "realtime")
    assert all(f"  {c}  " in realtime for c in (0, 2, 3, 4)) and "  1  " not in realtime
    for cmd in set(_all_commands()) - FLIGHT_EXIT_CODES:
        assert "Exit codes" not in help_text(*cmd), cmd


def test_top_level_help_groups_the_commands_and_says_where_to_start():
    text = help_text()
    sections = ["Start here:", "Pipelines:", "Recordings:", "Experiments:", "Benchmarks:"]
    at = [text.index(s) for s in sections]
    assert at == sorted(at) and "evplanner demo" in text.split("Options:")[0]
    start = text[at[0]:at[1]].split()[2:]
    assert start[0] == "demo" and "fly" in start
    listed = [line.split()[0] for line in text[at[0]:].splitlines() if line.startswith("  ")]
    import evplanner.cli as c

    assert sorted(listed) == sorted(n for n in c.cli.list_commands(None) if not c.cli.get_command(None, n).hidden)  # each command once


def test_info_json_holds_the_recorder_summary_as_an_object(capsys):
    meta = json.loads(invoke(capsys, "info", str(SAMPLE), "--json").stdout)["metadata"]
    summary = meta["recorder_summary"]["summary"]
    assert isinstance(summary, dict) and summary["messages"] == 4415
    assert isinstance(meta["flight/0"]["config"], dict) and meta["flight/0"]["config"]["scenario"]["depth_m"] == 3.0
    assert meta["flight/0"]["seed"] == "0"  # a plain string stays one


def test_info_prints_the_recordings_lines(capsys):
    """`info` prints what the library's `info_lines` makes of the recording: its counts and streams."""
    from evplanner.io.recording import info, info_lines

    lines = invoke(capsys, "info", str(SAMPLE)).stdout.splitlines()
    assert lines == info_lines(info(SAMPLE))
    assert "messages: 4415" in lines[1] and any(line.split()[0].endswith("track/ev") for line in lines[2:])


def test_the_closed_loop_table_is_the_librarys():
    """eval closed-loop's table, from the library's summary of rows: successes, mean energy of the
    successful flights (nan: none), and EV within one flight in ten of the oracle."""
    from evplanner.experiments.closed_loop import summarise, table_lines

    def row(config, tracker, success, energy_j):
        return {"config": config, "tracker": tracker, "success": success, "energy_j": energy_j, "hover_time_s": 0.5, "detection_latency_ms_p50": None}

    rows = [row("d2/row0", "oracle", True, 200.0), row("d2/row0", "oracle", True, 202.0), row("d2/row0", "ev", True, 210.0), row("d2/row0", "ev", False, 999.0),
            row("d4/row1", "oracle", False, 250.0), row("d4/row1", "ev", False, 1.0)]
    report = {"configurations": summarise(rows, ("oracle", "ev"))}
    assert table_lines(report, ("oracle", "ev")) == ["   d2/row0  oracle 2/2  201.0 J  ev 1/2  210.0 J  EV WORSE",
                                                     "   d4/row1  oracle 0/1    nan J  ev 0/1    nan J  ev ok"]


@pytest.mark.slow
def test_an_interrupted_sweep_records_its_wall_time(tmp_path):
    out = tmp_path / "smoke"
    sweep = subprocess.Popen([sys.executable, "-m", "evplanner", "sweep", str(REPO / "experiments" / "smoke.toml"), "-o", str(out), "--json"],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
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


def test_each_command_is_found_in_the_module_that_defines_it_and_alive_loads_no_simulator():
    import importlib
    import pkgutil

    import evplanner.cli as c

    defined = {}
    for m in pkgutil.iter_modules(c.__path__):
        for command in () if m.name == "__main__" else getattr(importlib.import_module(f"evplanner.cli.{m.name}"), "COMMANDS", ()):
            defined[command.name] = m.name
    assert defined == c.COMMAND_MODULES
    probe = "import sys; from evplanner.cli import main; main(['alive', '--help']); print(sorted(m for m in ('numba', 'pybullet', 'torch') if m in sys.modules))"
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.splitlines()[-1] == "[]", p.stdout + p.stderr
