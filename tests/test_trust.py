"""What a user can trust, on a real `evplanner up` pipeline: a flight client that notices a dead
service or router within seconds, bad flight options refused once where they are built, a bad
reset on the bus that crash-loops nothing, exit codes a script can act on."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest

from evplanner.bus import Node
from evplanner.dataflow.graph import DATAFLOW_ORDER
from evplanner.bus.router import free_loopback_endpoint
from evplanner.config import FlightConfig
from evplanner.messages import Ack, Header, Reset, encode
from helpers import cli

REPO = Path(__file__).resolve().parents[1]


def _cli(*args, env=None) -> subprocess.CompletedProcess:
    return cli(*args, cwd=REPO, env=env)


class Up:
    """The session's `evplanner up` (conftest's `up`), as these tests drive it: through the CLI."""

    def __init__(self, pipeline):
        self.ep, self.run, self.state_file, self.env = pipeline.endpoint, pipeline.run_id, pipeline.state_file, pipeline.env

    def ps(self) -> dict:
        p = _cli("ps", "--json", "--state", str(self.state_file), env=self.env)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)["processes"]

    def fly(self, *args: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "evplanner", "fly", "--connect", self.ep, "--run-id", self.run, "--json", *args],
                                cwd=REPO, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture()
def up(up):
    up.wait_ready(120.0)  # again: an earlier test may have killed one of its processes
    return Up(up)


def _wait_for_tick(up: Up, min_tick: int, timeout_s: float = 120.0) -> None:
    """Block until the sim has published a state of tick >= min_tick (the flight is under way)."""
    with Node("watch", up.run, latest=["sim/state"], connect=[up.ep]) as node:
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            ev = node.recv(0.2)
            if ev is not None and ev.msg.header.tick >= min_tick:
                return
    raise AssertionError(f"no sim tick {min_tick} within {timeout_s} s")


def _restarted(up: Up, name: str, old_pid: int, timeout_s: float = 60.0) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        p = up.ps()[name]
        if p["pid"] not in (None, old_pid) and p["ready"]:
            return
        time.sleep(0.2)
    raise AssertionError(f"{name} was not restarted")


def _kill_mid_flight(up: Up, service: str, tracker: str, within_s: float) -> tuple[int, dict, str]:
    """SIGKILL `service` once an attached flight is under way; the client must end within `within_s`
    with exit 3 and an aborted report. Returns the killed pid, the report and stderr."""
    client = up.fly("--tracker", tracker)
    try:
        _wait_for_tick(up, 40)
        victim = up.ps()[service]["pid"]
        os.kill(victim, signal.SIGKILL)
        t_kill = time.monotonic()
        out, err = client.communicate(timeout=30)
        ended_after_s = time.monotonic() - t_kill
    finally:
        if client.poll() is None:
            client.kill()
            client.wait()
    print(f"SIGKILL {service}: the client ended {ended_after_s:.2f} s later")
    assert ended_after_s < within_s, f"the client took {ended_after_s:.2f} s after the kill of {service}"
    assert client.returncode == 3, (client.returncode, err)
    report = json.loads(out)
    assert report["aborted"] is True
    return victim, report, err


@pytest.mark.slow
def test_killed_tracker_ends_the_attached_flight_within_3_s_and_the_next_flight_succeeds(up):
    victim, report, err = _kill_mid_flight(up, "tracker_ev", "ev", within_s=3.0)
    assert report["success"] is False
    assert report["service"] == "tracker_ev" and "tracker_ev" in report["reason"]
    assert len(err.strip().splitlines()) == 1 and "tracker_ev" in err and "Traceback" not in err
    _restarted(up, "tracker_ev", victim)
    again = up.fly("--tracker", "ev")
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    report = json.loads(out)
    assert report["success"] is True
    assert report["recording"] is not None and Path(report["recording"]).name.startswith(f"{up.run}_")  # the pipeline's recorder, one file per flight
    assert report["recording_flight"] == 0


@pytest.mark.slow
def test_killed_router_ends_the_attached_flight_within_5_s_and_a_flight_succeeds_after_its_restart(up):
    victim, report, err = _kill_mid_flight(up, "router", "depth", within_s=5.0)
    assert report["service"] == "router" and "router" in err
    _restarted(up, "router", victim)
    deadline = time.monotonic() + 60
    while True:  # the services reconnect on their own; the flight client waits for them
        again = up.fly("--tracker", "oracle")
        out, err = again.communicate(timeout=300)
        if again.returncode == 0 or time.monotonic() > deadline:
            break
        time.sleep(1.0)
    assert again.returncode == 0, err
    assert json.loads(out)["success"] is True


def test_a_reset_with_a_negative_seed_on_the_bus_is_rejected_and_restarts_nothing(up):
    before = {name: p["restarts"] for name, p in up.ps().items()}
    good = encode(Reset(header=Header(stamp_s=0.0, tick=-1, seq=7), run_id=up.run, config=FlightConfig(tracker="ev")))
    raw = msgspec.msgpack.decode(good)
    raw["config"]["seed"] = -5
    bad = msgspec.msgpack.encode(raw)
    with Node("intruder", up.run, inputs=["ctl/ack"], raw=["ctl/reset"], connect=[up.ep]) as node:
        import zenoh

        pub = node.session.declare_publisher(f"evp/{up.run}/ctl/reset", congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.time() + 10
        while not pub.matching_status.matching and time.time() < deadline:
            time.sleep(0.05)
        pub.put(bad)
        refusals: dict[str, str] = {}
        deadline = time.time() + 10
        while time.time() < deadline and len(refusals) < 1 + len(DATAFLOW_ORDER):
            ev = node.recv(0.2)
            if ev is not None and isinstance(ev.msg, Ack) and ev.msg.reset_seq == 7 and ev.msg.error:
                refusals[ev.msg.service] = ev.msg.error
        pub.undeclare()
    assert {"sim", *DATAFLOW_ORDER} <= set(refusals), refusals  # the sim and every lockstep node
    assert all("seed -5" in why for why in refusals.values()), refusals
    time.sleep(2.0)  # a crash would be reaped and restarted within this
    after = up.ps()
    assert {name: p["restarts"] for name, p in after.items()} == before
    assert all(p["ready"] for p in after.values())


def test_fly_on_a_run_id_nobody_serves_names_it_and_the_runs_alive(up):
    t0 = time.monotonic()
    p = _cli("fly", "--connect", up.ep, "--run-id", "nosuchrun", env=up.env)
    assert time.monotonic() - t0 < 20
    assert p.returncode == 3
    assert "'nosuchrun'" in p.stderr and up.run in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_connect_to_a_port_with_no_router_says_so():
    ep = free_loopback_endpoint()
    for args in (("fly", "--connect", ep), ("alive", "sim", "--connect", ep)):
        p = _cli(*args)
        assert p.returncode == 3, (args, p.stderr)
        assert f"no Zenoh router at {ep}" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.parametrize(
    "args, words",
    [
        (("--seed", "-5"), "seed -5"),
        (("--gate-speed", "50"), "gate speed 50"),
        (("--depth", "1000"), "depth 1000"),
        (("--gate-y", "nan"), "finite"),
        (("--drone-y", "9"), "drone start y 9"),
        (("--cruise-speed", "40"), "cruise speed 40"),
        (("--connect", "foo"), "bad Zenoh endpoint 'foo'"),
        (("--connect", "tcp/127.0.0.1:99999"), "port 1-65535"),
        (("--velocity-model", "fixed:99"), "fixed:V"),
        (("--energy-set", "nope"), "nope"),
    ],
)
def test_bad_flight_options_are_one_line_and_exit_2(args, words):
    p = _cli("fly", *args)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr and words in p.stderr, p.stderr
    assert p.stdout == ""


def test_the_config_rule_is_the_services_rule():
    """A reset that fails the config's bounds does not decode anywhere (the same __post_init__)."""
    raw = msgspec.msgpack.decode(encode(Reset(header=Header(stamp_s=0.0, tick=-1), run_id="x", config=FlightConfig())))
    for path, value in ((("seed",), -5), (("scenario", "gate_speed_m_s"), 50.0), (("scenario", "depth_m"), 1000.0), (("max_sim_time_s",), 1e9)):
        bad = json.loads(json.dumps(raw))
        node = bad["config"]
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = value
        from evplanner.messages import decode

        with pytest.raises(msgspec.ValidationError):
            decode(msgspec.msgpack.encode(bad), Reset)


def test_a_failed_flight_exits_1_and_the_codes_are_in_the_help():
    p = _cli("fly", "--max-sim-time", "0.6", "--json")
    assert p.returncode == 1, p.stderr
    report = json.loads(p.stdout)
    assert report["success"] is False and report["timed_out"] is True
    assert "failed: timed out" in p.stderr
    helptext = _cli("fly", "--help").stdout
    for code in ("0  success", "1  the flight failed", "2  usage", "3  infrastructure"):
        assert code in helptext


@pytest.mark.slow
def test_a_realtime_flight_that_falls_behind_says_so_and_fails(capsys):
    """An EV tracker that finds every batch too old (max age 0 ms) drops them all: the report says
    `behind` with the count from the tracker's own status under its stage, and the CLI's verdict
    is exit 1 (the flight failed), or 4 with `--strict` (it fell behind)."""
    import click

    from evplanner.cli.flight import _verdict
    from evplanner.experiments.flights import FlyOptions, run_flight
    from evplanner.tracking.params import PerceptionParams

    cfg = FlightConfig(tracker="ev", max_sim_time_s=1.5, perception=PerceptionParams(realtime_max_event_age_ms=0.0))
    report = run_flight(cfg, FlyOptions(clock="realtime"))
    assert report["clock"] == "realtime" and report["success"] is False and report["timed_out"] is True
    assert report["detections_used"] == 0
    stale = report["dropped"]["tracker_ev.stale_batches"]
    assert stale > 100  # one batch per 120 Hz frame over 1.5 s
    assert report["behind"] is True and report["unreported"] == []
    for strict, code in ((False, 1), (True, 4)):
        with pytest.raises(click.exceptions.Exit) as e:
            _verdict(report, strict)
        assert e.value.exit_code == code
    err = capsys.readouterr().err
    assert "fell behind real time" in err and f"tracker_ev.stale_batches {stale}" in err


def test_a_failing_core_refuses_the_flight_with_its_reason_and_its_service_lives_on(monkeypatch):
    """Fault injection in threads of one pipeline: a core that cannot be built, then one that raises
    mid-flight. The client aborts at once naming the service and the error; the next flight on
    the same services is a normal one (nothing raised out of a service loop)."""
    from evplanner.errors import FlightAborted
    from evplanner.dataflow.controller import ControllerCore
    from evplanner.dataflow.planner import PlannerCore
    from evplanner.runtime.pipeline import Pipeline

    def broken_init(self, *a, **k):
        raise RuntimeError("injected: no planner today")

    real_handle = ControllerCore.handle

    def broken_handle(self, msg):
        if msg.header.tick == 30:
            raise ZeroDivisionError("injected at tick 30")
        return real_handle(self, msg)

    with Pipeline() as p:
        with monkeypatch.context() as m:
            m.setattr(PlannerCore, "__init__", broken_init)
            t0 = time.monotonic()
            with pytest.raises(FlightAborted) as e:
                p.fly(FlightConfig())
            assert time.monotonic() - t0 < 5.0
        assert e.value.service == "planner" and "injected: no planner today" in e.value.reason
        with monkeypatch.context() as m:
            m.setattr(ControllerCore, "handle", broken_handle)
            with pytest.raises(FlightAborted) as e:
                p.fly(FlightConfig())
        assert e.value.service == "controller" and "tick 30" in e.value.reason and "ZeroDivisionError" in e.value.reason
        assert p.fly(FlightConfig()).result.success


def test_replay_warns_about_streams_the_file_lacks_and_a_run_nobody_listens_to(tmp_path):
    from evplanner.bus.router import open_router

    rec = tmp_path / "r.mcap"
    assert _cli("fly", "--record", str(rec), "--json").returncode == 0
    ep = free_loopback_endpoint()
    router = open_router([ep])
    try:
        p = _cli("replay", str(rec), "--run", "nobodyhere", "--connect", ep, "--rate", "0", "--only", "sim/state", "--skip", "track/nope")
    finally:
        router.close()
    assert p.returncode == 0, p.stderr
    warnings = [line for line in p.stderr.splitlines() if line.startswith("evplanner: warning:")]
    assert any("--skip track/nope: the recording has no such stream" in w for w in warnings), p.stderr
    assert any("nothing subscribes under evp/nobodyhere/" in w for w in warnings), p.stderr
    assert "replayed" in p.stdout


def test_help_names_the_bounds_and_the_choices():
    text = " ".join(_cli("fly", "--help").stdout.split())
    assert "+-L = +-2 m" in text  # --gate-y says what L is
    assert "[-1|+1|1]" in text  # --gate-direction is a choice, not a range that rejects 0
    assert "[pgnn|ann|interp|fixed|fixed:V]" in text
    assert "[paper_table|public_code]" in text
    loop = " ".join(_cli("eval", "closed-loop", "--help").stdout.split())
    assert "unlike `fly` (pgnn)" in loop  # the different default says why
