"""Scheduling that holds on this kind of machine: niceness carried to the session's autogroup, the
CPU wake-up latency a realtime sim holds, and the hypervisor's steal measured over a flight."""

import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evplanner.bus.sched import AUTOGROUP, CpuTimes, WakeLatency, apply_niceness, autogroup_on
from evplanner.dataflow.graph import SERVICES

ROOT = os.geteuid() == 0
REPO = Path(__file__).resolve().parents[1]


def _in_own_session(code: str, stderr: list | None = None) -> str:
    """Run `code` in a child that leads its own session, as every launcher starts a service."""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, start_new_session=True, cwd=REPO)
    assert p.returncode == 0, p.stderr
    if stderr is not None:
        stderr.append(p.stderr)
    return p.stdout.strip()


@pytest.mark.skipif(not autogroup_on(), reason="no autogroup scheduling on this kernel")
def test_a_session_leader_takes_its_niceness_for_its_autogroup_too():
    """Under autogroup, a niceness set on the process alone orders it only within its session;
    the group's must follow it, and the launcher's group is never touched."""
    before = AUTOGROUP.read_text()
    out = _in_own_session("from evplanner.bus.sched import apply_niceness, autogroup_niceness; import os\n"
                          "print(apply_niceness(7), os.getpriority(os.PRIO_PROCESS, 0), autogroup_niceness())")
    assert out.split() == ["7", "7", "7"]
    assert AUTOGROUP.read_text() == before
    if ROOT:
        assert _in_own_session("from evplanner.bus.sched import apply_niceness, autogroup_niceness\n"
                               "print(apply_niceness(-3), autogroup_niceness())").split() == ["-3", "-3"]


def test_a_process_that_shares_its_launchers_session_leaves_the_group_alone():
    before = AUTOGROUP.read_text() if autogroup_on() else None
    p = subprocess.run([sys.executable, "-c", "from evplanner.bus.sched import apply_niceness; print(apply_niceness(4))"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.stdout.split() == ["4"]
    assert (AUTOGROUP.read_text() if autogroup_on() else None) == before


def test_a_niceness_it_may_not_take_is_logged_and_left():
    """Unprivileged, lowering the niceness fails with a warning; the process keeps running as it was."""
    drop = "import os; os.setuid(65534)\n" if ROOT else ""  # after the imports: nobody cannot read this Python's library
    err: list[str] = []
    assert _in_own_session("import logging\nfrom evplanner.bus.sched import apply_niceness\n" + drop + "print(apply_niceness(-10))", err) == str(os.getpriority(os.PRIO_PROCESS, 0))
    assert "cannot run at niceness -10" in err[0]


@pytest.mark.skipif(not autogroup_on(), reason="no autogroup scheduling on this kernel")
def test_pipeline_services_run_at_the_tables_niceness_in_their_own_groups():
    from evplanner.runtime.pipeline import Pipeline

    with Pipeline(run_id="nice", perception=False, procs=True, record_path=None) as p:
        procs = dict(p._procs)
        seen = {name: (os.getpriority(os.PRIO_PROCESS, proc.pid), Path(f"/proc/{proc.pid}/autogroup").read_text().split("nice")[-1].strip())
                for name, proc in procs.items()}
    want_sim = SERVICES["sim"].nice if ROOT else 0
    assert SERVICES["sim"].nice < 0 and seen["sim"] == (want_sim, str(want_sim))
    assert seen["controller"] == (0, "0")


def test_the_wake_latency_request_is_written_held_and_withdrawn(tmp_path):
    fake = tmp_path / "cpu_dma_latency"
    fake.write_bytes(b"")
    with WakeLatency(0, device=fake) as w:
        assert w.held and w.error is None and w._fd is not None
        assert struct.unpack("i", fake.read_bytes()) == (0,)
    assert w._fd is None
    with WakeLatency(0, device=tmp_path / "none" / "cpu_dma_latency") as w:
        assert not w.held and "No such file" in w.error


@pytest.mark.skipif(not (ROOT and Path("/dev/cpu_dma_latency").exists()), reason="needs root and /dev/cpu_dma_latency")
def test_the_real_request_keeps_idle_cpus_out_of_halting():
    """cpuidle's POLL state (exit latency 0) is the only one left while 0 us is requested."""
    states = sorted(Path("/sys/devices/system/cpu/cpu0/cpuidle").glob("state*"))
    if not states:
        pytest.skip("no cpuidle states")
    usage = {s.name: int((s / "usage").read_text()) for s in states}
    with WakeLatency(0) as w:
        assert w.held
        time.sleep(0.5)
        after = {s.name: int((s / "usage").read_text()) for s in states}
    halting = [s.name for s in states if int((s / "latency").read_text()) > 0]
    assert halting and all(after[n] - usage[n] <= 2 for n in halting)  # at most the wake-ups in flight when it was written


def test_steal_is_the_stolen_share_of_the_cpu_time_since_the_snapshot(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 800 0 0 0 50 0 0\ncpu0 1 2 3\n")
    c = CpuTimes(stat)
    stat.write_text("cpu  150 0 60 830 0 0 0 110 0 0\ncpu0 1 2 3\n")
    assert c.steal_pct() == pytest.approx(100 * 60 / 150)  # user 50 + system 10 + idle 30 + steal 60
    assert CpuTimes(tmp_path / "missing").steal_pct() == 0.0


def test_the_wake_latency_request_is_set_by_the_environment_or_turned_off(tmp_path):
    from evplanner.bus.sched import REALTIME_WAKE_LATENCY_US, realtime_wake_latency_us
    from evplanner.errors import ConfigError

    assert realtime_wake_latency_us({}) == REALTIME_WAKE_LATENCY_US == 0
    assert realtime_wake_latency_us({"EVP_WAKE_LATENCY_US": "50"}) == 50
    assert realtime_wake_latency_us({"EVP_WAKE_LATENCY_US": " OFF "}) is None
    for bad in ("-1", "fast", "1.5"):
        with pytest.raises(ConfigError, match="EVP_WAKE_LATENCY_US"):
            realtime_wake_latency_us({"EVP_WAKE_LATENCY_US": bad})
    fake = tmp_path / "cpu_dma_latency"
    fake.write_bytes(b"")
    with WakeLatency(None, device=fake) as w:
        assert not w.held and w.error == "EVP_WAKE_LATENCY_US=off" and fake.read_bytes() == b""


def test_a_bad_wake_latency_stops_the_sim_at_start_with_one_line():
    env = dict(os.environ, EVP_WAKE_LATENCY_US="fast")
    p = subprocess.run([sys.executable, "-m", "services.sim", "--run", "badwake", "--connect", "tcp/127.0.0.1:9"], capture_output=True, text=True,
                       timeout=60, cwd=REPO, env=env)
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "EVP_WAKE_LATENCY_US='fast'" in lines[0], p.stderr
