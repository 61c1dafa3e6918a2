"""`topic list | echo | hz` (evplanner.io.topic): statistics on synthetic arrivals; errors and
malformed input against a bare router; and the must-show numbers on a real `evplanner up` pipeline
(every declared stream listed and live during a flight, 240 Hz sim state in a realtime flight,
exactly N decoded messages from echo)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from helpers import cli, pids_of_run
from evplanner.bus import zenoh_config
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.config import Clock, FlightConfig
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.io import topic
from evplanner.io.topic import format_hz, format_list, format_message, hz_stats, topic_echo, topic_hz, topic_list
from evplanner.messages import DepthFrame, DroneStateMsg, Header, Reset, RotorCommand, SimState, decode, encode
from evplanner.streams import STREAMS
from evplanner.runtime.pipeline import attached_fly

REPO = Path(__file__).resolve().parents[1]


# -- hz statistics ------------------------------------------------------------------------------


def test_hz_stats_on_synthetic_arrivals():
    rng = np.random.default_rng(0)
    t = np.arange(481) / 240.0 + rng.uniform(-1e-3, 1e-3, 481)  # 240 Hz, +-1 ms jitter
    st = hz_stats(list(t), "k")
    gaps = np.diff(t)
    assert st.messages == 481 and st.window_s == pytest.approx(t[-1] - t[0])
    assert st.rate_hz == pytest.approx(1.0 / gaps.mean()) and st.rate_hz == pytest.approx(240.0, rel=0.01)
    assert (st.min_s, st.max_s) == (pytest.approx(gaps.min()), pytest.approx(gaps.max()))
    assert st.std_s == pytest.approx(gaps.std())
    assert "average rate 240." in format_hz(st)
    steady = hz_stats([0.0, 0.1, 0.2, 0.3])  # exact 10 Hz: no spread
    assert steady.rate_hz == pytest.approx(10.0) and steady.std_s == pytest.approx(0.0, abs=1e-12)
    assert hz_stats([]).rate_hz is None and hz_stats([1.0]).messages == 1
    with pytest.raises(ConfigError):
        hz_stats([0.0, 0.2, 0.1])


# -- a bare router: errors, malformed messages, undeclared keys ---------------------------------


@pytest.fixture()
def router():
    ep = free_loopback_endpoint()
    session = open_router([ep])
    yield ep, session
    session.close()


def _state(k: int) -> SimState:
    drone = DroneStateMsg(pos_m=(0.0, 0.0, 1.5), quat_xyzw=(0.0, 0.0, 0.0, 1.0), vel_m_s=(0.0, 0.0, 0.0), omega_body_rad_s=(0.0, 0.0, 0.0),
                          rotor_speed_rad_s=[380.0] * 4, rotor_accel_rad_s2=[0.0] * 4)
    return SimState(header=Header(stamp_s=k / 240, tick=k, seq=k), drone=drone, gate_y_m=0.0, gate_vy_m_s=0.8, energy_j=0.0, power_w=120.0,
                    phase="hover")


class Publisher:
    """A client that puts, every `period_s`, the payloads of `items()` (key, bytes) until stopped."""

    def __init__(self, ep: str, items, period_s: float = 0.02):
        self.session = zenoh.open(zenoh_config("client", connect=[ep]))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(items, period_s), daemon=True)

    def _run(self, items, period_s):
        k = 0
        while not self.stop.is_set():
            for key, payload in items(k):
                self.session.put(key, payload)
            k += 1
            time.sleep(period_s)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(5)
        self.session.close()


def test_no_router_is_one_clear_error_within_seconds(monkeypatch):
    ep = free_loopback_endpoint()  # nobody listens there
    t0 = time.monotonic()
    with pytest.raises(InfrastructureError, match=f"no Zenoh router at {ep}"):
        topic_list(ep, None, 1.0)
    assert time.monotonic() - t0 < topic.CONNECT_TIMEOUT_S + 3.0
    monkeypatch.setattr(topic, "CONNECT_TIMEOUT_S", 0.5)  # the same path, quicker
    for call in (lambda: next(topic_echo(ep, "evp/x/sim/state")), lambda: topic_hz(ep, "evp/x/sim/state", 1.0)):
        with pytest.raises(InfrastructureError, match="no Zenoh router at"):
            call()


def test_bad_arguments_are_config_errors(router):
    ep, _ = router
    with pytest.raises(ConfigError):
        next(topic_echo(ep, "evp/x/sim/state", count=0))
    with pytest.raises(ConfigError):
        topic_hz(ep, "evp/x/sim/state", window_s=0)
    with pytest.raises(ConfigError):
        topic_list(ep, "bad run!", 1.0)
    with pytest.raises(ConfigError, match="bad key"):
        next(topic_echo(ep, "evp/x/**/a**b", count=1, timeout_s=1))


def test_echo_skips_a_malformed_message_naming_its_key_and_counts_only_good_ones(router):
    ep, _ = router
    key = "evp/t/sim/state"
    bad: list[tuple[str, str]] = []
    with Publisher(ep, lambda k: [(key, b"\xc1 not msgpack"), (key, encode(RotorCommand(header=Header(stamp_s=0, tick=k), omega_cmd_rad_s=[0.0] * 4,
                                                                                       saturated=False))), (key, encode(_state(k)))]):
        got = list(topic_echo(ep, key, count=3, as_json=True, timeout_s=10, on_bad=lambda k, e: bad.append((k, e))))
    assert len(got) == 3 and all(isinstance(e.msg, SimState) for e in got)
    assert [e.msg.header.tick for e in got] == sorted(e.msg.header.tick for e in got)
    assert {k for k, _ in bad} == {key} and len(bad) >= 4  # garbage and a wrong type, each reported and skipped
    assert any("rotor_command" in e or "Expected" in e for _, e in bad)
    line = json.loads(got[0].text)
    assert line["key"] == key and line["type"] == "SimState" and line["msg"]["phase"] == "hover"


def test_echo_gives_up_on_silence_and_on_a_router_that_goes_away(router):
    ep, session = router
    t0 = time.monotonic()
    with pytest.raises(InfrastructureError, match=r"no message on evp/t/sim/state for 1 s \(0 of 2 received\)"):
        list(topic_echo(ep, "evp/t/sim/state", count=2, timeout_s=1.0))
    assert time.monotonic() - t0 < 4.0
    with pytest.raises(InfrastructureError, match="no message on evp/t/sim/state within 0.5 s"):
        topic_hz(ep, "evp/t/sim/state", window_s=1.0, timeout_s=0.5)
    errors = []

    def echo():
        try:
            list(topic_echo(ep, "evp/t/sim/state", timeout_s=None))
        except InfrastructureError as e:
            errors.append(str(e))

    th = threading.Thread(target=echo)
    th.start()
    time.sleep(1.0)
    session.close()  # the router goes away
    th.join(10)
    assert not th.is_alive() and errors and "went away" in errors[0]


def test_list_merges_declared_silent_streams_with_an_undeclared_one_and_the_run_is_discovered(router):
    ep, session = router
    token = session.liveliness().declare_token("evp/t/alive/sim")
    try:
        with Publisher(ep, lambda k: [("evp/t/sim/state", encode(_state(k))), ("evp/t/custom/cmd", encode(RotorCommand(
                header=Header(stamp_s=0, tick=k), omega_cmd_rad_s=[0.0] * 4, saturated=False)))], period_s=0.01):
            rows = {r["key"]: r for r in topic_list(ep, None, 1.0)}
            assert next(topic_echo(ep, "sim/state", count=1, timeout_s=5)).key == "evp/t/sim/state"  # the one alive run
            hz = topic_hz(ep, "sim/state", window_s=0.5, skip_s=0.3, timeout_s=5)  # the run discovered here too
        assert hz.key == "evp/t/sim/state" and 0.4 < hz.window_s <= 0.5 and 40 < hz.rate_hz < 110
        assert set(rows) == {f"evp/t/{s}" for s in STREAMS} | {"evp/t/custom/cmd"}
        assert rows["evp/t/sim/state"]["status"] == "active" and rows["evp/t/sim/state"]["alive_publishers"] == ["sim"]
        assert 40 < rows["evp/t/sim/state"]["rate_hz"] < 110  # put every 10 ms (plus the publisher's own time)
        assert rows["evp/t/custom/cmd"] | {"rate_hz": None} == {"key": "evp/t/custom/cmd", "run": "t", "stream": "custom/cmd", "type": "RotorCommand",
                                                               "declared": False, "status": "undeclared", "messages": rows["evp/t/custom/cmd"]["messages"],
                                                               "rate_hz": None, "publishers": [], "alive_publishers": []}
        assert {r["status"] for k, r in rows.items() if k not in ("evp/t/sim/state", "evp/t/custom/cmd")} == {"silent"}
        assert "evp/t/custom/cmd" in format_list(list(rows.values()))
        other = session.liveliness().declare_token("evp/u/alive/sim")
        try:
            time.sleep(0.2)
            with pytest.raises(ConfigError, match="several runs are alive.*t, u"):
                next(topic_echo(ep, "sim/state", count=1, timeout_s=1))
        finally:
            other.undeclare()
    finally:
        token.undeclare()


def test_the_node_and_the_topic_tools_see_the_same_alive_runs(router):
    """One `alive_runs` (bus.node) answers a node's and the topic tools' question: every run
    with its services, or one run's."""
    from evplanner.bus import Node
    from evplanner.bus.node import alive_runs

    ep, session = router
    tokens = [session.liveliness().declare_token(k) for k in ("evp/ra/alive/sim", "evp/ra/alive/planner", "evp/rb/alive/recorder")]
    try:
        with Node("watch", "ra", connect=[ep]) as node, topic._Session(ep) as s:
            want = {"ra": {"sim", "planner", "watch"}, "rb": {"recorder"}}
            deadline = time.monotonic() + 10
            while node.alive_runs(0.5) != want and time.monotonic() < deadline:
                time.sleep(0.05)  # the node's own token reaches the router asynchronously
            assert node.alive_runs(0.5) == s.alive_runs() == alive_runs(session) == want
            assert alive_runs(s.session, "rb") == {"rb": {"recorder"}}
            assert alive_runs(s.session, "nobody") == {}
    finally:
        for t in tokens:
            t.undeclare()


def _cli(*args) -> subprocess.CompletedProcess:
    return cli(*args, cwd=REPO, env=dict.fromkeys(("EVP_RUN", "EVP_TLS_DIR", "EVP_AUTH_FILE", "EVPLANNER_ZENOH_CONNECT")))


def _listen(ep: str, key: str):
    """A plain subscriber session on `key` and the (key, payload) list it fills."""
    session = zenoh.open(zenoh_config("client", connect=[ep]))
    got: list = []
    sub = session.declare_subscriber(key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    return session, sub, got


def test_pub_publishes_exactly_one_validated_message_that_a_subscriber_receives(router):
    ep, session = router
    token = session.liveliness().declare_token("evp/t/alive/sim")  # the one run alive: `pub` finds it as `echo` does
    sub_session, sub, got = _listen(ep, "evp/t/**")
    try:
        time.sleep(0.3)
        p = _cli("topic", "pub", "ctl/reset", json.dumps({"run_id": "t", "config": {"seed": 7, "tracker": "depth"}, "clock": "realtime"}),
                 "--connect", ep, "--once", "--json")
        assert p.returncode == 0, p.stderr
        sent = json.loads(p.stdout)
        assert (sent["key"], sent["type"], sent["matched"]) == ("evp/t/ctl/reset", "Reset", True)
        assert sent["msg"]["config"]["seed"] == 7 and sent["msg"]["header"]["source"] == "topic"
        time.sleep(0.5)
        assert [k for k, _ in got] == ["evp/t/ctl/reset"]  # exactly one
        msg = decode(got[0][1], Reset)
        assert (msg.run_id, msg.config.seed, msg.config.tracker, msg.clock) == ("t", 7, "depth", Clock.REALTIME)
        assert (msg.header.stamp_s, msg.header.tick, msg.header.source) == (0.0, 0, "topic") and msg.header.wall_ns > 0
        p = _cli("topic", "pub", "evp/t/custom/cmd", json.dumps({"header": {"stamp_s": 1.5, "tick": 360}, "omega_cmd_rad_s": [400.0] * 4,
                 "saturated": False}), "--type", "RotorCommand", "--connect", ep)  # a key the table does not declare: --type says what
        assert p.returncode == 0 and p.stdout.strip() == "published one RotorCommand on evp/t/custom/cmd", p.stderr
        time.sleep(0.5)
        assert [k for k, _ in got] == ["evp/t/ctl/reset", "evp/t/custom/cmd"]
        assert decode(got[1][1], RotorCommand).omega_cmd_rad_s == [400.0] * 4
    finally:
        sub.undeclare()
        sub_session.close()
        token.undeclare()


def test_pub_refuses_an_invalid_message_in_one_line_and_sends_nothing(router):
    ep, _ = router
    sub_session, sub, got = _listen(ep, "evp/**")
    bad = {
        ("sim/state", '{"gate_y_m": "left"}'): "not a valid SimState: Expected `float`, got `str` - at `$.gate_y_m`",
        ("sim/state", "{not json"): "the message is not JSON",
        ("sim/state", "[1, 2]"): "must be a JSON object (the fields of SimState)",
        ("ctl/reset", '{"run_id": "t", "config": {"seed": -1}}'): "not a valid Reset: seed -1 is outside 0..4294967295 - at `$.config`",
        ("custom/cmd", "{}"): "'custom/cmd' is not a stream of the table (schemas/streams.json): pass --type",
        ("evp/t/sim/*", "{}"): "publish on one key, not a pattern",
    }
    try:
        time.sleep(0.3)
        for (key, text), why in bad.items():
            p = _cli("topic", "pub", key, text, "--run", "t", "--connect", ep)
            lines = p.stderr.strip().splitlines()
            assert p.returncode == 2 and len(lines) == 1 and why in lines[0], (key, text, p.stderr)
        p = _cli("topic", "pub", "sim/state", "{}", "--type", "Reset", "--run", "t", "--connect", ep)
        assert p.returncode == 2 and "sim/state carries SimState, not Reset" in p.stderr
        time.sleep(0.3)
        assert got == []  # nothing sent
    finally:
        sub.undeclare()
        sub_session.close()


def test_arrays_are_summarised_unless_asked():
    frame = DepthFrame(header=Header(stamp_s=0.0, tick=0), depth_mm=_array(np.arange(12, dtype=np.uint16).reshape(3, 4)),
                       intrinsics=_intrinsics(), camera_pos_m=(0.0, 0.0, 1.5), camera_quat_xyzw=(0.0, 0.0, 0.0, 1.0))
    short = json.loads(format_message("evp/t/sensor/depth", frame, as_json=True))["msg"]["depth_mm"]
    assert short == {"dtype": "<u2", "shape": [3, 4], "bytes": 24}
    full = json.loads(format_message("evp/t/sensor/depth", frame, as_json=True, full_arrays=True))["msg"]["depth_mm"]
    assert full["data"] == np.arange(12).reshape(3, 4).tolist()
    text = format_message("evp/t/sensor/depth", frame, as_json=False)
    assert text.startswith("# evp/t/sensor/depth (DepthFrame)\n{") and text.endswith("\n---")
    assert '\n  "camera_pos_m": [0.0, 0.0, 1.5],\n' in text and '"shape": [3, 4]' in text  # a vector on one line


def _array(a):
    from evplanner.messages import Array

    return Array.of(a)


def _intrinsics():
    from evplanner.world.camera import Intrinsics

    return Intrinsics(fx=2.0, fy=2.0, cx=1.5, cy=1.0, width_px=4, height_px=3)


# -- a real `evplanner up` pipeline ------------------------------------------------------------


RENDERING = FlightConfig(render_rate_hz=10)
"""An oracle flight that renders: every stream of the table carries data (frames, both sensors,
both trackers), cheaply (10 Hz camera)."""


def _fly_during(ep: str, run: str, config: FlightConfig, clock: Clock, listen, lead_s: float = 1.0):
    """Run `listen(stop)` in a thread that starts `lead_s` before the flight (its subscriber is
    declared by then) and is told to stop 0.3 s after the outcome; (its result, the flight)."""
    out: dict = {}
    stop = threading.Event()

    def target():
        try:
            out["result"] = listen(stop)
        except BaseException as e:  # noqa: BLE001 (re-raised below, in the test's thread)
            out["error"] = e

    th = threading.Thread(target=target)
    th.start()
    try:
        time.sleep(lead_s)
        flight = attached_fly(run, ep, config, clock)
        time.sleep(0.3)
    finally:
        stop.set()
        th.join(60)
    assert not th.is_alive()
    if "error" in out:
        raise out["error"]
    return out["result"], flight


@pytest.mark.slow
def test_list_shows_every_declared_stream_of_an_up_pipeline_live_during_a_flight(up):
    ep, run = up.endpoint, up.run_id
    idle = topic_list(ep, None, 1.0)  # run discovered; between flights every stream is silent
    assert {r["stream"] for r in idle} == set(STREAMS) and {r["status"] for r in idle} == {"silent"}
    rows, flight = _fly_during(ep, run, RENDERING, Clock.LOCKSTEP, lambda stop: topic_list(ep, run, 60.0, stop=stop))
    assert flight.outcome.result.success
    print("\n" + format_list(rows))
    table = json.loads((REPO / "schemas" / "streams.json").read_text())["streams"]
    assert {r["stream"]: r["type"] for r in rows} == table == {s: t.__name__ for s, t in STREAMS.items()}
    assert all(r["key"] == f"evp/{run}/{r['stream']}" and r["declared"] for r in rows)
    assert {r["stream"]: r["status"] for r in rows} == {s: "active" for s in STREAMS}  # all 12 carried data
    by = {r["stream"]: r for r in rows}
    assert by["ctl/reset"]["messages"] >= 1 and by["sim/outcome"]["messages"] == 1
    assert by["sim/state"]["messages"] > 500 and by["sim/state"]["alive_publishers"] == ["sim"]
    assert all(r["alive_publishers"] == r["publishers"] for r in rows)  # every declared publisher is alive


@pytest.mark.slow
def test_echo_count_gives_exactly_n_decoded_messages_of_the_stream_type(up):
    ep, run = up.endpoint, up.run_id
    n = 25

    def listen(stop):
        depth: list = []
        th = threading.Thread(target=lambda: depth.extend(topic_echo(ep, f"evp/{run}/sensor/depth", count=3, as_json=True, timeout_s=60)))
        th.start()
        states = list(topic_echo(ep, "sim/state", count=n, as_json=True, timeout_s=60))  # the run discovered
        th.join(60)
        return states, depth

    (states, depth), flight = _fly_during(ep, run, RENDERING, Clock.LOCKSTEP, listen)
    assert flight.outcome.result.success
    assert len(states) == n and all(isinstance(e.msg, SimState) and e.key == f"evp/{run}/sim/state" for e in states)
    assert [e.msg.header.seq for e in states] == list(range(states[0].msg.header.seq, states[0].msg.header.seq + n))  # none lost
    lines = [json.loads(e.text) for e in states]
    assert all(line["type"] == "SimState" and line["msg"]["header"]["source"] == "sim" for line in lines)
    assert len(depth) == 3 and all(isinstance(e.msg, DepthFrame) for e in depth)
    img = json.loads(depth[0].text)["msg"]["depth_mm"]
    h, w = depth[0].msg.depth_mm.numpy().shape
    assert img == {"dtype": "<u2", "shape": [h, w], "bytes": 2 * h * w}  # summarised, not 2*h*w bytes of numbers
    print(f"\necho: {n} SimState (seq {states[0].msg.header.seq}..{states[-1].msg.header.seq}), 3 DepthFrame {h}x{w}")


@pytest.mark.slow
def test_hz_of_sim_state_in_a_realtime_flight_is_240_hz(up):
    """The sim paces its 240 Hz ticks to the wall clock. Its first tick can go out late, and it
    then catches up in a burst (a reading from the first message can show 251 Hz): the window
    opens 0.5 s in, on a 3.7 s flight (2 m/s cruise). A flight that fell behind for good (rtf <
    0.95: the sim starved of CPU, which a loaded 2-core machine can do to a cold first flight) is
    the sim's shortfall, not the tool's: such a flight is flown again, at most twice."""
    ep, run = up.endpoint, up.run_id
    config = FlightConfig(velocity_model="fixed:2")
    readings = []
    for _ in range(3):
        st, flight = _fly_during(ep, run, config, Clock.REALTIME,
                                 lambda stop: topic_hz(ep, "sim/state", window_s=2.0, run_id=run, timeout_s=30, skip_s=0.5))
        readings.append((round(flight.outcome.rtf, 3), round(st.rate_hz, 1), st.messages))
        if flight.outcome.rtf >= 0.95:
            break
    print(f"\n{format_hz(st)}\n(rtf, Hz, messages) per flight: {readings}")
    assert flight.outcome.result.sim_time_s > 3.0 and flight.outcome.rtf >= 0.95, readings
    assert st.rate_hz == pytest.approx(240.0, rel=0.05)
    assert st.window_s == pytest.approx(2.0, abs=0.05) and st.messages == pytest.approx(481, rel=0.05)
    assert 0 <= st.min_s <= 1 / 240 <= st.max_s and st.std_s >= 0


def _readme_topic_lines() -> list[str]:
    """The README's topic walkthrough: each command line, its comment left off."""
    import re

    text = (REPO / "README.md").read_text()
    block = text.split("<!-- topic walkthrough -->", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    return [re.sub(r"\s+#\s.*$", "", line) for line in block.splitlines() if line.strip()]


@pytest.mark.slow
@pytest.mark.timeout(600)  # three flights and five CLI starts, on top of the pipeline's start if this test is its first
def test_the_readmes_topic_walkthrough_runs_on_an_up_pipeline(up):
    """Each line as the README writes it, run by bash, on the session's `evplanner up` (in place
    of the first line's; its endpoint and run id for the README's default ones, tcp/127.0.0.1:7447
    and demo). The topic commands find the router through EVPLANNER_ZENOH_CONNECT and the run as
    the one alive."""
    import re

    ep, run = up.endpoint, up.run_id
    lines = _readme_topic_lines()
    assert lines[0] == "evplanner up &" and len(lines) == 5, lines
    env = {k: v for k, v in os.environ.items() if k not in ("EVP_RUN", "EVP_TLS_DIR", "EVP_AUTH_FILE")} | {"EVPLANNER_ZENOH_CONNECT": ep}

    def bash(line: str) -> subprocess.CompletedProcess:
        line = line.replace("tcp/127.0.0.1:7447", ep).replace("--run-id demo", f"--run-id {run}").replace('"run_id": "demo"', f'"run_id": "{run}"')
        line = re.sub(r"(^|& )evplanner ", rf"\1{sys.executable} -m evplanner ", line)
        return subprocess.run(["bash", "-c", line + "; wait"], cwd=REPO, capture_output=True, text=True, timeout=240, env=env)

    p = bash(lines[1])  # topic list
    assert p.returncode == 0, p.stderr
    out = p.stdout.strip().splitlines()
    deployed = set(up.state()["processes"])
    assert len(out) == 1 + len(STREAMS) + 1 and all(" silent " in line for line in out[1:-1])
    assert out[-1] == f"run {run}: {len(deployed)} services alive: {', '.join(sorted(deployed))}" and len(deployed) == 13
    p = bash(lines[2])  # hz & a realtime flight
    assert p.returncode == 0, p.stderr
    rate = float(re.search(r"evp/\S+/sim/state: average rate ([0-9.]+) Hz", p.stdout).group(1))
    assert 150 < rate < 300, p.stdout  # 240 Hz paced; test_hz_of_sim_state_in_a_realtime_flight_is_240_hz holds it to 5 %
    p = bash(lines[3])  # echo & an EV flight
    assert p.returncode == 0, p.stderr
    assert p.stdout.count(f"# evp/{run}/track/ev (Detection)\n") == 3, p.stdout
    outcome: list = []
    th = threading.Thread(target=lambda: outcome.extend(topic_echo(ep, "sim/outcome", count=1, timeout_s=120, run_id=run)))
    th.start()
    time.sleep(1.0)
    p = bash(lines[4])  # pub: a reset, which the pipeline flies
    th.join(150)
    assert p.returncode == 0, p.stderr
    sent = json.loads(p.stdout)
    assert (sent["key"], sent["type"], sent["matched"], sent["msg"]["config"]["seed"]) == (f"evp/{run}/ctl/reset", "Reset", True, 3)
    assert len(outcome) == 1 and outcome[0].msg.result.success  # the flight it started, to its end
    print(f"\nREADME walkthrough: hz {rate:.1f} Hz; {len(deployed)} services alive")
