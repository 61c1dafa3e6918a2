"""`evplanner certs`: a CA and per-service certificates that a real Zenoh mTLS link accepts."""

import ipaddress
import json
import stat
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.verification import PolicyBuilder, Store

from evplanner.bus.certs import make_certs
from evplanner.bus.router import free_loopback_endpoint
from evplanner.errors import ConfigError
from helpers import cli

REPO = Path(__file__).resolve().parents[1]


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(Path(path).read_bytes())


def test_the_chain_verifies_for_the_router_and_each_service_and_keys_are_private(tmp_path):
    rep = make_certs(tmp_path / "c", "run7", ["sim", "planner"], hosts=["10.1.2.3", "robot.lan"])
    f = rep["files"]
    assert [f[s]["common_name"] for s in ("router", "sim", "planner")] == ["router", "sim.run7", "planner.run7"]
    store = Store([_cert(f["ca"]["certificate"])])
    for host in ("localhost", "robot.lan"):
        PolicyBuilder().store(store).build_server_verifier(x509.DNSName(host)).verify(_cert(f["router"]["certificate"]), [])
    PolicyBuilder().store(store).build_server_verifier(x509.IPAddress(ipaddress.ip_address("10.1.2.3"))).verify(
        _cert(f["router"]["certificate"]), [])
    for s in ("sim", "planner"):
        PolicyBuilder().store(store).build_client_verifier().verify(_cert(f[s]["certificate"]), [])
    other = make_certs(tmp_path / "other", "run7", ["sim"])["files"]
    with pytest.raises(Exception):  # a certificate of another CA does not chain to this one
        PolicyBuilder().store(store).build_client_verifier().verify(_cert(other["sim"]["certificate"]), [])
    for stem in f.values():
        assert stat.S_IMODE(Path(stem["key"]).stat().st_mode) == 0o600
    users = dict(line.split(":", 1) for line in Path(rep["auth_file"]).read_text().splitlines())  # user/password, one each
    assert sorted(users) == sorted(rep["users"]) == ["planner.run7", "sim.run7"] and len(set(users.values())) == 2
    assert stat.S_IMODE(Path(rep["auth_file"]).stat().st_mode) == 0o600
    with pytest.raises(ConfigError, match="exists: pass --force"):
        make_certs(tmp_path / "c", "run7", ["sim"])
    with pytest.raises(ConfigError, match="bad service name"):
        make_certs(tmp_path / "d", "run7", ["../sim"])


def _tls(certs: Path, who: str, listen: bool) -> dict:
    side = "listen" if listen else "connect"
    return {"root_ca_certificate": str(certs / "ca.pem"), f"{side}_private_key": str(certs / f"{who}.key"),
            f"{side}_certificate": str(certs / f"{who}.pem"), "enable_mtls": True, "verify_name_on_connect": True}


def _config(mode: str, endpoint: str, tls: dict):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints" if mode == "router" else "connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if mode == "client":
        c.insert_json5("connect/timeout_ms", "2000")
    c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def test_a_zenoh_mtls_link_takes_these_certificates_and_refuses_another_cas(tmp_path):
    certs = Path(make_certs(tmp_path / "c", "demo", ["sim", "planner"])["folder"])
    other = Path(make_certs(tmp_path / "o", "demo", ["sim"])["folder"])
    endpoint = "tls/127.0.0.1:" + free_loopback_endpoint().rsplit(":", 1)[1]
    router = zenoh.open(_config("router", endpoint, _tls(certs, "router", listen=True)))
    try:
        sim = zenoh.open(_config("client", endpoint, _tls(certs, "sim", listen=False)))
        planner = zenoh.open(_config("client", endpoint, _tls(certs, "planner", listen=False)))
        try:
            sub = planner.declare_subscriber("evp/demo/sim/state", zenoh.handlers.FifoChannel(16))
            time.sleep(0.5)
            sim.put("evp/demo/sim/state", b"over tls")
            deadline, got = time.monotonic() + 10, None
            while got is None and time.monotonic() < deadline:
                got = sub.try_recv() or time.sleep(0.02)
            assert got is not None and got.payload.to_bytes() == b"over tls"
        finally:
            sim.close()
            planner.close()
        with pytest.raises(zenoh.ZError):
            zenoh.open(_config("client", endpoint, _tls(other, "sim", listen=False)))
    finally:
        router.close()


def test_the_cli_writes_them_and_refuses_to_overwrite_in_one_line(tmp_path):
    cmd = ["certs", "-o", str(tmp_path / "c"), "--run", "demo", "--json"]
    p = cli(*cmd, cwd=REPO)
    assert p.returncode == 0, p.stderr
    files = json.loads(p.stdout)["files"]
    assert {"ca", "router", "sim", "tracker_ev", "planner", "recorder", "client"} <= set(files)
    p = cli(*cmd, cwd=REPO)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "pass --force" in p.stderr
