"""Secure by default: nothing listens off loopback unless it is a `tls/` endpoint with TLS and
user/password authentication on (tests/test_auth.py, docs/security.md) or asked with --insecure
(and then it warns), however the endpoint is given."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evplanner.bus.config import check_exposure, is_loopback
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("endpoint, local", [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.8.9.1:7447", True), ("tcp/localhost:7447", True), ("tcp/[::1]:7447", True),
    ("unixsock-stream//tmp/evp.sock", True), ("tcp/0.0.0.0:7447", False), ("tcp/192.168.1.5:7447", False),
    ("tls/10.0.0.2:7447", False), ("udp/[::]:7447", False), ("tcp/robot.local:7447", False),
])
def test_only_loopback_counts_as_local(endpoint, local):
    assert is_loopback(endpoint) is local


def test_an_exposed_endpoint_is_refused_unless_insecure(monkeypatch):
    monkeypatch.delenv("EVP_INSECURE", raising=False)
    assert check_exposure(["tcp/127.0.0.1:7447"]) == []
    with pytest.raises(ConfigError, match=r"refusing to listen on tcp/0\.0\.0\.0:7447"):
        check_exposure(["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7447"])
    assert "without TLS or authentication" in check_exposure(["tcp/0.0.0.0:7447"], insecure=True)[0]
    monkeypatch.setenv("EVP_INSECURE", "1")
    assert check_exposure(["tcp/0.0.0.0:7447"])
    monkeypatch.delenv("EVP_INSECURE")
    with pytest.raises(ConfigError):
        open_router(["tcp/0.0.0.0:" + free_loopback_endpoint().rsplit(":", 1)[1]])


def _run(*args, env=None, timeout=60):
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env={k: v for k, v in {**os.environ, **(env or {})}.items() if k != "EVP_INSECURE"})


def test_the_router_service_refuses_in_one_line_and_warns_when_told():
    p = _run("-m", "services.router", "--listen", "tcp/0.0.0.0:7999", "--check")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "refusing to listen on tcp/0.0.0.0:7999" in p.stderr
    p = _run("-m", "services.router", "--check", env={"EVPLANNER_ZENOH_LISTEN": "tcp/0.0.0.0:7999"})
    assert p.returncode == 2  # the environment's endpoint is checked the same way
    p = _run("-m", "services.router", "--listen", "tcp/0.0.0.0:7999", "--check", "--insecure")
    assert p.returncode == 0 and "router: warning: listening on tcp/0.0.0.0:7999 without TLS" in p.stderr


def test_up_with_an_exposed_router_exits_before_starting_anything(tmp_path):
    logs = tmp_path / "logs"
    t0 = time.monotonic()
    p = _run("-m", "evplanner", "up", "-f", str(REPO / "compose.yaml"), "--logs", str(logs), "--quiet",
             env={"EVP_ROUTER": "tcp/0.0.0.0:7999", "EVPLANNER_UP_STATE": str(tmp_path / "state.json")})
    assert p.returncode != 0 and time.monotonic() - t0 < 30
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "process router: refusing to listen on tcp/0.0.0.0:7999" in lines[0], p.stderr
    assert not (tmp_path / "state.json").exists()  # the supervisor was never made
    assert not logs.exists() or not list(logs.glob("*.log"))  # and no process has a log
    assert not [c for c in _cmdlines() if "0.0.0.0:7999" in c and "--check" not in c]  # and none is left running


def _cmdlines() -> list[str]:
    """Every process's command line (what `up` would have left behind)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                out.append((d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
            except OSError:  # gone meanwhile
                pass
    return out
