"""The `topic` tools and `alive` on a secured bus, as a user runs them (the CLI, in its own
process): a real TLS router with users and the run's access control (`router_acl`), real
services each with its own certificate and user, a real flight. The tools are the `client`
identity, which the access control lets subscribe and query inside its run only."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from evplanner.bus.certs import make_certs
from evplanner.bus.config import AUTH_FILE_ENV, TLS_DIR_ENV, open_client
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.config import FlightConfig
from evplanner.io import topic
from evplanner.io.topic import topic_echo, topic_list
from evplanner.messages import Outcome, decode
from evplanner.streams import STREAMS
from evplanner.runtime.pipeline import attached_fly
from evplanner.runtime.security import identities, router_acl
from evplanner.scenario import Scenario
from helpers import services_in_threads

REPO = Path(__file__).resolve().parents[1]
RUN = "tlstopic"
SERVICES = ("sim", "planner", "controller")


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """`evplanner certs` for the run, a TLS router with its access control, and the sim, planner
    and controller (the lockstep loop of an oracle flight) as threads with their own identities."""
    certs = make_certs(tmp_path_factory.mktemp("pki") / "certs", RUN, identities())  # as `evplanner certs` makes them
    mp = pytest.MonkeyPatch()
    mp.setenv(TLS_DIR_ENV, certs["folder"])
    for name in (AUTH_FILE_ENV, "EVP_SHM", "EVP_RUN", "EVPLANNER_ZENOH_CONNECT"):
        mp.delenv(name, raising=False)
    ep = free_loopback_endpoint()
    assert ep.startswith("tls/127.0.0.1:")
    router = open_router([ep], acl=router_acl(RUN))
    try:
        with services_in_threads(SERVICES, RUN, ep):
            time.sleep(0.5)  # the tokens travel through the router
            yield {"ep": ep, "env": dict(os.environ), "folder": certs["folder"]}
    finally:
        router.close()
        mp.undo()


def _cli(*args, env, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "evplanner", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


def test_topic_list_over_tls_sees_the_services_and_their_streams(secured):
    """The access control denies a session of one run a liveliness query of `evp/*/alive/*`, so the
    tools ask within their run (else `topic list --run` says "no service alive ... (alive runs: none)")."""
    ep, env = secured["ep"], secured["env"]
    p = _cli("topic", "list", "--connect", ep, "--run", RUN, "--window", "0.5", "--json", env=env)
    assert p.returncode == 0, p.stderr
    rows = {r["stream"]: r for r in json.loads(p.stdout)}
    assert set(rows) == set(STREAMS) and {r["status"] for r in rows.values()} == {"silent"}  # no flight yet
    assert rows["sim/state"]["alive_publishers"] == ["sim"] and rows["plan/trajectory"]["alive_publishers"] == ["planner"]
    assert rows["control/rotors"]["alive_publishers"] == ["controller"]
    assert sorted(rows["ctl/ack"]["alive_publishers"]) == sorted(SERVICES)
    p = _cli("topic", "list", "--connect", ep, "--window", "0.5", env=env)  # no --run: the run the client's credentials are for
    assert p.returncode == 0, p.stderr
    assert p.stdout.rstrip().endswith(f"run {RUN}: 3 services alive: controller, planner, sim")
    p = _cli("alive", "planner", "--run", RUN, "--connect", ep, env=env)
    assert p.returncode == 0, p.stderr
    with topic._Session(ep) as s:  # the tools that only look are the observer, which may do nothing else (tests/test_auth.py)
        assert (s.identity, s.run) == ("observer", RUN)


def test_topic_list_and_echo_over_tls_see_a_flight(secured):
    ep = secured["ep"]
    out: dict = {}
    stop = threading.Event()

    def listen():
        out["rows"] = topic_list(ep, None, 60.0, stop=stop)

    def echo():
        out["echo"] = list(topic_echo(ep, "sim/state", count=5, as_json=True, timeout_s=60))

    threads = [threading.Thread(target=listen), threading.Thread(target=echo)]
    for th in threads:
        th.start()
    try:
        time.sleep(1.5)
        config = FlightConfig(scenario=Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1), seed=5)
        flight = attached_fly(RUN, ep, config)
        time.sleep(0.3)
    finally:
        stop.set()
        for th in threads:
            th.join(60)
    assert flight.outcome.result.success
    rows = {r["stream"]: r for r in out["rows"]}
    assert rows["sim/state"]["status"] == "active" and rows["sim/state"]["messages"] > 100 and rows["sim/state"]["alive_publishers"] == ["sim"]
    assert rows["ctl/reset"]["messages"] >= 1 and rows["plan/trajectory"]["status"] == "active"
    assert len(out["echo"]) == 5 and all(e.key == f"evp/{RUN}/sim/state" for e in out["echo"])
    print(f"\nover TLS during a flight: sim/state {rows['sim/state']['messages']} messages, {rows['sim/state']['rate_hz']:.0f} Hz")


def test_a_tls_endpoint_without_tls_configured_is_one_line_that_says_how(secured, tmp_path):
    """Without TLS configured the client is refused at once, in one line saying what to set: a
    handshake would time out and blame the router ("refused this session's certificate or
    user/password") for credentials the client never had."""
    env = {k: v for k, v in secured["env"].items() if k not in (TLS_DIR_ENV, AUTH_FILE_ENV)}
    for args in (["topic", "list", "--run", RUN], ["topic", "echo", "sim/state", "--run", RUN], ["alive", "sim", "--run", RUN]):
        t0 = time.monotonic()
        p = _cli(*args, "--connect", secured["ep"], env=env)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, (args, p.stderr)
        assert f"{secured['ep']} is a TLS endpoint" in lines[0] and "EVP_TLS_DIR is not set" in lines[0], lines[0]
        assert "set EVP_TLS_DIR to the folder `evplanner certs` wrote" in lines[0] and "refused" not in lines[0]
        assert time.monotonic() - t0 < topic.CONNECT_TIMEOUT_S + 10  # said at once, not after a handshake timeout (the CLI's start is most of it)
    empty = tmp_path / "no-certs"
    empty.mkdir()
    p = _cli("topic", "list", "--connect", secured["ep"], env={**env, TLS_DIR_ENV: str(empty)})  # set, but to a folder without them
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and f"{empty}/client.pem is missing" in p.stderr and "evplanner certs" in p.stderr, p.stderr


def test_topic_pub_on_a_secured_bus_puts_what_the_client_owns_and_refuses_the_rest(secured):
    ep, env = secured["ep"], secured["env"]
    spy = open_client([ep], shm=False, identity="planner", run_id=RUN)  # another identity of the run, as a service would subscribe
    got: list = []
    sub = spy.declare_subscriber(f"evp/{RUN}/sim/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    forger = open_client([ep], shm=False, identity="client", run_id=RUN)
    try:
        time.sleep(0.5)
        forger.put(f"evp/{RUN}/sim/state", b"dropped")  # what the refusal below spares the user: the router drops it, silently
        state = {"header": {"stamp_s": 0.5, "tick": 120}, "drone": {"pos_m": [0, 0, 1.5], "quat_xyzw": [0, 0, 0, 1], "vel_m_s": [0, 0, 0],
                 "omega_body_rad_s": [0, 0, 0], "rotor_speed_rad_s": [380] * 4, "rotor_accel_rad_s2": [0] * 4},
                 "gate_y_m": 0.0, "gate_vy_m_s": 0.8, "energy_j": 0.0, "power_w": 120.0, "phase": "hover"}
        p = _cli("topic", "pub", "sim/state", json.dumps(state), "--connect", ep, "--run", RUN, env=env)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert (f"the secured router's access control lets client.{RUN} put only on evp/{RUN}/ctl/reset, evp/{RUN}/sim/outcome: "
                f"a put on evp/{RUN}/sim/state would be dropped silently") in lines[0]
        outcome = {"header": {"stamp_s": 0.0, "tick": -1, "flight": 99}, "run_id": RUN, "aborted": True, "reason": "operator"}
        p = _cli("topic", "pub", "sim/outcome", json.dumps(outcome), "--connect", ep, "--json", env=env)  # the client's own stream
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["matched"] is True
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not got:
            time.sleep(0.05)
        time.sleep(0.3)
        assert [k for k, _ in got] == [f"evp/{RUN}/sim/outcome"]
        msg = decode(got[0][1], Outcome)
        assert (msg.header.flight, msg.aborted, msg.reason, msg.header.source) == (99, True, "operator", "topic")
    finally:
        sub.undeclare()
        spy.close()
        forger.close()


def test_the_tools_refuse_a_run_their_credentials_are_not_for(secured):
    p = _cli("topic", "list", "--connect", secured["ep"], "--run", "other", env=secured["env"])
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and f"are for run(s) {RUN}" in lines[0] and "evplanner certs --run other" in lines[0], p.stderr
    p = _cli("topic", "echo", "evp/*/sim/state", "--connect", secured["ep"], env=secured["env"])  # would wait for nothing: the router denies it
    assert p.returncode == 2 and f"evp/*/sim/state: a secured router admits observer.{RUN} to evp/{RUN}/** only" in p.stderr, p.stderr
