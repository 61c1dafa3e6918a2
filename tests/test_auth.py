"""An authenticated, encrypted bus: a real router with mutual TLS, user/password and access
control, real client sessions, no mocks. Zenoh refuses a session by timing out, and drops what
its access control denies silently, so every refusal below is shown next to the same thing
allowed: the right certificate and password get in, an owned stream arrives."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from evplanner.bus.acl import merge_acls, run_acl
from evplanner.bus.certs import make_certs, make_leaf
from evplanner.bus.config import AUTH_FILE_ENV, TLS_DIR_ENV, Security, check_exposure, open_client, zenoh_config
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.runtime.security import router_acl, stream_owners
from helpers import services_in_threads

REPO = Path(__file__).resolve().parents[1]
SERVICES = ["sim", "planner", "controller", "recorder", "monitor", "pgnn", "client", "observer"]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """Run A's certificates and users (`evplanner certs`), and run B's signed by the same CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    root = tmp_path_factory.mktemp("pki")
    a = make_certs(root / "a", "runA", SERVICES)
    ca_key = serialization.load_pem_private_key((root / "a" / "ca.key").read_bytes(), None)
    ca_cert = x509.load_pem_x509_certificate((root / "a" / "ca.pem").read_bytes())
    b = root / "b"
    b.mkdir()
    shutil.copy(root / "a" / "ca.pem", b / "ca.pem")
    for s in ("sim", "planner"):
        key, cert = make_leaf(ca_key, ca_cert, f"{s}.runB", [f"{s}.runB"], server=False)
        (b / f"{s}.key").write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
        (b / f"{s}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (b / "users.txt").write_text("sim.runB:b-sim-secret\nplanner.runB:b-planner-secret\n")
    both = root / "users-ab.txt"  # what the router admits: both runs' users
    both.write_text((root / "a" / "users.txt").read_text() + (b / "users.txt").read_text())
    make_certs(root / "other", "runA", ["sim"])  # another CA
    return {"a": Security(a["folder"], a["auth_file"]), "b": Security(str(b), str(b / "users.txt")),
            "router": Security(a["folder"], str(both)), "other_ca": Security(str(root / "other"), a["auth_file"]),
            "root": root}


@pytest.fixture(scope="module")
def router(pki):
    ep = free_loopback_endpoint(tls=True)
    sec = pki["router"]
    acl = merge_acls(router_acl("runA", sec), run_acl("runB", {"sim": ["sim/state"], "planner": ["plan/trajectory"]}))
    session = open_router([ep], acl=acl, security=sec)
    yield ep
    session.close()


def _client(ep, security, who, run, timeout_s=3.0):
    return open_client([ep], connect_timeout_s=timeout_s, shm=False, identity=who, run_id=run, security=security)


ROUTER_CLIENT_AUTH_ENV = "EVP_TEST_ROUTER_CLIENT_AUTH"
"""`off` runs the router-side refusal tests against a router that does not ask clients for a
certificate (`enable_mtls: false` on its TLS listener): both must then fail, which shows they
test the router's check and nothing else."""


@pytest.fixture(scope="module")
def mtls_router(pki):
    """A TLS router whose only check on a client is its certificate (mutual TLS): no
    user/password, no access control, so a refusal can only be the router's client-cert check."""
    sec = Security(pki["a"].tls_dir, None)
    ep = free_loopback_endpoint(tls=True)
    c = zenoh_config("router", listen=[ep], security=sec)
    if os.environ.get(ROUTER_CLIENT_AUTH_ENV) == "off":
        c.insert_json5("transport/link/tls", json.dumps({**sec.tls_listen(), "enable_mtls": False}))
    session = zenoh.open(c)
    yield ep
    session.close()


def _tls_client(ep, pki, cert_dir: str | None):
    """A client that trusts run A's CA (so it accepts the router) and presents `cert_dir`'s
    sim certificate (None: no certificate at all); the session, or None if it was refused."""
    a = Path(pki["a"].tls_dir)
    c = zenoh_config("client", connect=[ep], connect_timeout_s=1.0, shm=False, security=Security(str(a), None), identity="sim")
    link = {"root_ca_certificate": str(a / "ca.pem"), "verify_name_on_connect": True, "enable_mtls": cert_dir is not None}
    if cert_dir is not None:
        link.update(connect_certificate=str(Path(cert_dir) / "sim.pem"), connect_private_key=str(Path(cert_dir) / "sim.key"))
    c.insert_json5("transport/link/tls", json.dumps(link))
    try:
        return zenoh.open(c)
    except zenoh.ZError as e:
        assert "Unable to connect" in str(e), e
        return None


def _refused_by_the_router(ep, pki, cert_dir):
    t0 = time.monotonic()
    s = _tls_client(ep, pki, cert_dir)
    if s is not None:
        s.close()
    assert time.monotonic() - t0 < 5
    good = _tls_client(ep, pki, pki["a"].tls_dir)  # the same client with run A's own certificate gets in
    assert good is not None and good.info.routers_zid()
    good.close()
    return s is None


def test_the_router_refuses_a_client_whose_certificate_is_from_another_ca(pki, mtls_router):
    """The client trusts the right CA (it accepts the router's certificate, as the control
    client shows) and presents a certificate of another CA: only the router can refuse it.
    Fails when the router does not check client certificates: run
    `EVP_TEST_ROUTER_CLIENT_AUTH=off pytest tests/test_auth.py -k router_refuses` (`enable_mtls:
    false` on the router's listener) and this test and the next fail, the clients get in."""
    assert _refused_by_the_router(mtls_router, pki, str(pki["root"] / "other")), "the router let a foreign-CA certificate in"


def test_the_router_refuses_a_client_with_no_certificate(pki, mtls_router):
    """The client trusts the right CA and presents no certificate at all; the router must ask
    for one and refuse. Fails with the router's client authentication off (see the test above)."""
    assert _refused_by_the_router(mtls_router, pki, None), "the router let a client with no certificate in"


def test_the_acl_follows_the_dataflow_table():
    owners = stream_owners()
    assert set(owners["sim"]) == {"sim/state", "sim/frame", "sim/outcome", "ctl/ack"}
    assert owners["planner"] == ("plan/trajectory", "ctl/ack") and owners["client"] == ("ctl/reset", "sim/outcome")
    assert owners["monitor"] == () and "router" not in owners
    acl = run_acl("r1", owners)
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["evp-r1-planner-put"]["key_exprs"] == ["evp/r1/ctl/ack", "evp/r1/plan/trajectory"]
    assert "evp-r1-monitor-put" not in rules  # owns nothing, puts nothing (Zenoh rejects an empty key list)
    assert {"id": "evp-r1-sim", "cert_common_names": ["sim.r1"], "usernames": ["sim.r1"]} in acl["subjects"]
    assert all(k.startswith("evp/r1/") for r in acl["rules"] for k in r["key_exprs"])
    with pytest.raises(ConfigError, match="one key suffix"):
        run_acl("r1", {"sim": ["**"]})
    assert router_acl("r1", Security()) is None  # nothing to tell services apart by


def test_an_unauthenticated_client_is_refused_by_a_tls_auth_router(pki, router):
    a = pki["a"]
    refused = {
        "plain tcp to the TLS port": Security(),
        "a certificate but no user/password": Security(a.tls_dir, None),
        "a wrong password": None,
        "a certificate of another CA": pki["other_ca"],
    }
    wrong = pki["root"] / "wrong.txt"
    wrong.write_text("".join(f"{u}:not-{p}\n" for u, p in a.users().items()))
    refused["a wrong password"] = Security(a.tls_dir, str(wrong))
    for why, sec in refused.items():
        ep = router.replace("tls/", "tcp/") if not sec.tls else router
        t0 = time.monotonic()
        with pytest.raises(InfrastructureError, match="no Zenoh router"):
            _client(ep, sec, "sim", "runA", timeout_s=1.0).close()
        assert time.monotonic() - t0 < 5, why
    s = _client(router, a, "sim", "runA")  # the same client with its own certificate and password gets in
    try:
        assert s.info.routers_zid()
    finally:
        s.close()


def test_a_run_cannot_reach_another_runs_keys_nor_put_on_a_stream_it_does_not_own(pki, router):
    a, b = pki["a"], pki["b"]
    sess = {n: _client(router, a, n, "runA") for n in ("sim", "planner", "controller", "recorder", "monitor", "client")}
    sess.update({f"b_{n}": _client(router, b, n, "runB") for n in ("sim", "planner")})
    sess["wide"] = _client(router, a, "client", "runA")  # a session that subscribes to nothing else
    got: dict[str, list] = {}
    handles = []

    def sub(who, key):
        got[(who, key)] = box = []
        handles.append(sess[who].declare_subscriber(key, lambda s: box.append((str(s.key_expr), bytes(s.payload.to_bytes())))))

    try:
        sub("recorder", "evp/runA/**")  # run A's observer: all of run A
        sub("controller", "evp/runA/sim/state")
        sub("recorder", "evp/runB/**")  # run A's recorder subscribing under run B
        sub("wide", "**")  # wider than its run: refused, gets nothing at all
        sub("b_planner", "evp/runB/**")  # run B's own observer
        tokens = [sess["sim"].liveliness().declare_token("evp/runA/alive/sim"),
                  sess["b_sim"].liveliness().declare_token("evp/runB/alive/sim"),
                  sess["planner"].liveliness().declare_token("evp/runA/alive/controller")]  # passing for another: dropped
        handles.extend(tokens)
        time.sleep(0.8)  # declarations travel through the router
        sess["sim"].put("evp/runA/sim/state", b"a-state")  # owned: arrives
        sess["planner"].put("evp/runA/plan/trajectory", b"a-plan")  # owned: arrives
        sess["planner"].put("evp/runA/sim/state", b"planner-forged-state")  # not its stream
        sess["monitor"].put("evp/runA/ctl/reset", b"monitor-reset")  # owns nothing (and a session's own puts reach its own subscribers)
        sess["client"].put("evp/runA/ctl/reset", b"a-reset")  # the client's stream
        sess["client"].put("evp/runA/control/rotors", b"client-rotors")  # not the client's
        sess["sim"].put("evp/runB/sim/state", b"a-into-b")  # run A's sim into run B
        sess["b_sim"].put("evp/runB/sim/state", b"b-state")  # run B's own: reaches B, not A's subscriber
        time.sleep(1.0)
        assert sorted(p for _, p in got[("recorder", "evp/runA/**")]) == [b"a-plan", b"a-reset", b"a-state"]
        assert got[("controller", "evp/runA/sim/state")] == [("evp/runA/sim/state", b"a-state")]
        assert got[("b_planner", "evp/runB/**")] == [("evp/runB/sim/state", b"b-state")]
        assert got[("recorder", "evp/runB/**")] == [] and got[("wide", "**")] == []
        alive_a = [str(r.ok.key_expr) for r in sess["client"].liveliness().get("evp/runA/alive/*", timeout=1.0) if r.ok]
        alive_b = [str(r.ok.key_expr) for r in sess["client"].liveliness().get("evp/runB/alive/*", timeout=1.0) if r.ok]
        assert alive_a == ["evp/runA/alive/sim"] and alive_b == []
    finally:
        for h in handles:
            h.undeclare()
        for s in sess.values():
            s.close()


def test_the_observer_looks_inside_its_run_and_does_nothing_else(pki, router):
    """The tools' identity (`topic list|echo|hz`, `alive`): it receives the run's streams and
    liveliness, and everything else it tries is dropped at the router: a put on the client's own
    stream, a token (passing for a service), a query to a service's status, a look at run B."""
    a, b = pki["a"], pki["b"]
    obs, sim, client, b_sim = (_client(router, a, "observer", "runA"), _client(router, a, "sim", "runA"), _client(router, a, "client", "runA"),
                               _client(router, b, "sim", "runB"))
    got: dict[str, list] = {"obs": [], "client": [], "obs_b": []}
    handles = [obs.declare_subscriber("evp/runA/**", lambda s: got["obs"].append((str(s.key_expr), s.payload.to_bytes()))),
               client.declare_subscriber("evp/runA/**", lambda s: got["client"].append((str(s.key_expr), s.payload.to_bytes()))),
               obs.declare_subscriber("evp/runB/**", lambda s: got["obs_b"].append(str(s.key_expr))),
               sim.liveliness().declare_token("evp/runA/alive/sim"), obs.liveliness().declare_token("evp/runA/alive/planner")]
    status = sim.declare_queryable("evp/runA/status/sim")
    try:
        time.sleep(0.8)
        sim.put("evp/runA/sim/state", b"a-state")
        b_sim.put("evp/runB/sim/state", b"b-state")
        obs.put("evp/runA/ctl/reset", b"observer-reset")  # the client's stream, not the observer's
        time.sleep(0.8)
        assert (b"a-state" in [p for _, p in got["obs"]]) and got["obs_b"] == []
        assert [p for _, p in got["client"]] == [b"a-state"]  # the observer's reset never left its session
        assert [str(r.ok.key_expr) for r in client.liveliness().get("evp/runA/alive/*", timeout=1.0) if r.ok] == ["evp/runA/alive/sim"]
        assert "evp/runA/alive/sim" in [str(r.ok.key_expr) for r in obs.liveliness().get("evp/runA/alive/*", timeout=1.0) if r.ok]
        list(obs.get("evp/runA/status/sim", timeout=1.0))
        assert status.try_recv() is None  # its query never reached the sim
        list(client.get("evp/runA/status/sim", timeout=1.0))
        time.sleep(0.2)
        assert status.try_recv() is not None  # the same query from client does
    finally:
        for h in handles:
            h.undeclare()
        status.undeclare()
        for s in (obs, sim, client, b_sim):
            s.close()
    without = pki["root"] / "no-observer"  # a folder `evplanner certs` made before the observer: the tools are client there
    without.mkdir(exist_ok=True)
    (without / "client.pem").write_text("")
    assert Security(str(without), None).identity("observer") == "client" and a.identity("observer") == "observer"


def test_queries_stay_inside_the_run(pki, router):
    a, b = pki["a"], pki["b"]
    pgnn, client, b_sim = _client(router, a, "pgnn", "runA"), _client(router, a, "planner", "runA"), _client(router, b, "sim", "runB")
    impostor = _client(router, a, "sim", "runA")
    fake = impostor.declare_queryable("evp/runA/pgnn/speed")  # not the sim's to answer: never reached
    qbl = pgnn.declare_queryable("evp/runA/pgnn/speed")
    try:
        time.sleep(0.5)

        def answer(deadline):
            while time.monotonic() < deadline:
                q = qbl.try_recv()
                if q is not None:
                    q.reply("evp/runA/pgnn/speed", b"3.1")
                    q.drop()
                    return True
                time.sleep(0.01)
            return False

        replies = client.get("evp/runA/pgnn/speed", timeout=2.0)
        assert answer(time.monotonic() + 2.0)
        assert [bytes(r.ok.payload.to_bytes()) for r in replies if r.ok] == [b"3.1"]
        assert fake.try_recv() is None
        replies = b_sim.get("evp/runA/pgnn/speed", timeout=1.0)
        assert not answer(time.monotonic() + 1.0)  # run B's query never reaches run A's queryable
        assert [r for r in replies if r.ok] == []
    finally:
        qbl.undeclare()
        fake.undeclare()
        for s in (pgnn, client, b_sim, impostor):
            s.close()


def test_a_secured_router_may_listen_off_loopback_and_clients_dial_it(pki):
    sec = pki["a"]
    port = free_loopback_endpoint().rsplit(":", 1)[1]
    assert check_exposure([f"tls/0.0.0.0:{port}"], insecure=False, security=sec) == []
    for listen, security in ((f"tcp/0.0.0.0:{port}", sec), (f"tls/0.0.0.0:{port}", Security(sec.tls_dir, None)),
                             (f"tls/0.0.0.0:{port}", Security(None, sec.auth_file))):
        with pytest.raises(ConfigError, match="refusing to listen"):
            check_exposure([listen], insecure=False, security=security)
    r = open_router([f"tls/0.0.0.0:{port}"], insecure=False, acl=router_acl("runA", sec), security=sec)
    try:
        for ep in (f"tls/127.0.0.1:{port}", f"tls/0.0.0.0:{port}"):  # compose.yaml dials the listen address itself
            s = _client(ep, sec, "sim", "runA")
            s.close()
    finally:
        r.close()


def _router_check(*args, env):
    base = {k: v for k, v in os.environ.items() if k not in ("EVP_INSECURE", TLS_DIR_ENV, AUTH_FILE_ENV)}
    return subprocess.run([sys.executable, "-m", "services.router", *args, "--check"], cwd=REPO, capture_output=True, text=True,
                          timeout=60, env={**base, **env})


def test_the_router_service_lifts_its_refusal_only_with_tls_and_auth(pki):
    tls = {TLS_DIR_ENV: pki["a"].tls_dir}
    p = _router_check("--listen", "tls/0.0.0.0:7999", "--run", "runA", env=tls)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    p = _router_check("--listen", "tls/0.0.0.0:7999", "--run", "runA", env={})
    assert p.returncode == 2 and "refusing to listen on tls/0.0.0.0:7999" in p.stderr
    p = _router_check("--listen", "tls/0.0.0.0:7999", "--run", "runZ", env=tls)  # certificates of another run
    assert p.returncode == 2 and "no user of run 'runZ'" in p.stderr and p.stderr.count("\n") == 1
    empty = pki["root"] / "empty"
    empty.mkdir(exist_ok=True)
    (empty / "users.txt").write_text("sim.runA:x\n")
    p = _router_check("--listen", "tls/0.0.0.0:7999", "--run", "runA", env={TLS_DIR_ENV: str(empty)})
    assert p.returncode == 2 and "ca.pem is missing" in p.stderr


def test_tls_turns_shared_memory_off_unless_asked(monkeypatch):
    from evplanner.bus.config import shm_enabled

    monkeypatch.delenv("EVP_SHM", raising=False)
    monkeypatch.setenv(TLS_DIR_ENV, "/nonexistent")
    assert shm_enabled() is False
    monkeypatch.setenv("EVP_SHM", "1")
    assert shm_enabled() is True
    monkeypatch.delenv(TLS_DIR_ENV)
    monkeypatch.delenv("EVP_SHM")
    assert shm_enabled() is True


def test_a_flight_flies_over_tls_with_auth_and_acl(tmp_path, monkeypatch):
    """The sim, planner and controller as threads, each with its own certificate and user, on a
    TLS router with the run's access control; the flight client flies an oracle flight."""
    from evplanner.config import FlightConfig
    from evplanner.runtime.pipeline import attached_fly
    from evplanner.scenario import Scenario

    run = "tlsfly"
    certs = make_certs(tmp_path / "certs", run, [*(n for n in stream_owners() if n != "client"), "client"])
    monkeypatch.setenv(TLS_DIR_ENV, certs["folder"])
    monkeypatch.delenv(AUTH_FILE_ENV, raising=False)
    monkeypatch.delenv("EVP_SHM", raising=False)
    ep = free_loopback_endpoint()
    assert ep.startswith("tls/127.0.0.1:")
    router = open_router([ep], acl=router_acl(run))
    try:
        with services_in_threads(("sim", "planner", "controller"), run, ep) as nodes:
            assert not nodes[0].shm  # TLS on: shared memory off (it would bypass the encryption)
            config = FlightConfig(scenario=Scenario(depth_m=3.0, drone_y_m=1.0, gate_y_m=-1.0, gate_direction=1), seed=5)
            flight = attached_fly(run, ep, config)
            assert flight.outcome.result.success, flight.outcome
            # the access control was on: the client may not put the sim's state (the planner's session sees nothing)
            spy = open_client([ep], shm=False, identity="planner", run_id=run)
            forger = open_client([ep], shm=False, identity="client", run_id=run)
            got = []
            sub = spy.declare_subscriber(f"evp/{run}/sim/*", lambda s: got.append(str(s.key_expr)))
            try:
                time.sleep(0.5)
                forger.put(f"evp/{run}/sim/state", b"forged")
                forger.put(f"evp/{run}/sim/outcome", b"abort")  # the client's own stream: arrives
                time.sleep(0.7)
                assert got == [f"evp/{run}/sim/outcome"]
            finally:
                sub.undeclare()
                spy.close()
                forger.close()
    finally:
        router.close()
