import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from dataclasses import dataclass

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

settings.register_profile("ci", max_examples=60, deadline=None)
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def paper_table_results():
    """Every oracle flight of the paper's start configurations (flown once per test session)."""
    from evplanner.dataflow.flight import FlightConfig, fly_in_process
    from evplanner.scenario import paper_scenarios

    return [(name, sc, fly_in_process(FlightConfig(scenario=sc))) for name, sc in paper_scenarios()]


@dataclass(frozen=True)
class UpPipeline:
    endpoint: str
    run: str
    state_file: Path

    def state(self) -> dict | None:
        try:
            return json.loads(self.state_file.read_text())
        except (OSError, ValueError):
            return None

    def wait_ready(self, timeout_s: float = 60.0) -> dict:
        """The supervisor's state once every process is ready again."""
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            st = self.state()
            if st and all(p["ready"] for p in st["processes"].values()):
                return st
            time.sleep(0.1)
        raise AssertionError(f"pipeline not ready after {timeout_s:.0f} s: {self.state()}")

    # the old tuple shape: `ep, run = up`
    def __iter__(self):
        return iter((self.endpoint, self.run))


@pytest.fixture(scope="session")
def up(tmp_path_factory):
    """`evplanner up` of the checked-in compose.yaml on a private port and run id, shared by the
    session (its start takes about a minute on a loaded 2-core machine: torch in two services,
    eleven processes). Tests that kill its processes must leave it flying (the supervisor restarts
    them; `wait_ready`)."""
    tmp = tmp_path_factory.mktemp("up")
    from evplanner.bus.router import free_loopback_endpoint

    ep, run = free_loopback_endpoint(), f"up{os.getpid()}"
    state_file = tmp / "state.json"
    env = {**os.environ, "EVP_RUN": run, "EVP_ROUTER": ep, "EVPLANNER_UP_STATE": str(state_file), "EVP_RECORDINGS": str(tmp)}
    sup = subprocess.Popen([sys.executable, "-m", "evplanner", "up", "-f", "compose.yaml", "--logs", str(tmp / "logs"), "--quiet"],
                           cwd=REPO, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline, st = time.time() + 150, None
        while time.time() < deadline:
            try:
                st = json.loads(state_file.read_text())
            except (OSError, ValueError):
                st = None
            if st and all(p["ready"] for p in st["processes"].values()):
                break
            assert sup.poll() is None, sup.stderr.read().decode()[-2000:]
            time.sleep(0.2)
        else:
            raise AssertionError(f"pipeline never ready: {st}")
        yield UpPipeline(ep, run, state_file)
    finally:
        if sup.poll() is None:
            sup.send_signal(signal.SIGINT)
            try:
                sup.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(sup.pid, signal.SIGKILL)
        from helpers import pids_of_run

        for pid in pids_of_run(run):
            os.kill(pid, signal.SIGKILL)


