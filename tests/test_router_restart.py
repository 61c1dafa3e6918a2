"""Router SIGKILL mid realtime flight under `evplanner up`: the supervisor restarts
it, every service reconnects on its own, the flight ends (success or a failsafe), the next one flies."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from evplanner.bus.node import Node
from evplanner.config import Clock, FlightConfig
from evplanner.runtime.pipeline import attached_fly

SERVICES_BACK_S = 5.0


def _router_pid(up) -> int:
    return up.state()["processes"]["router"]["pid"]


@pytest.mark.slow
def test_a_router_killed_mid_realtime_flight_is_restarted_and_every_service_reconnects(up):
    services = set(up.wait_ready()["processes"]) - {"router"}
    old_pid = _router_pid(up)
    out: dict = {}

    def fly() -> None:
        t0 = time.monotonic()
        try:
            out["flight"] = attached_fly(up.run_id, up.endpoint, FlightConfig(), Clock.REALTIME)
        except BaseException as e:  # noqa: BLE001 (re-raised in the test's thread)
            out["error"] = e
        out["flight_s"] = time.monotonic() - t0

    watcher = Node("test-restart", up.run_id, inputs=["plan/trajectory"], outputs=[], connect=[up.endpoint]).open()
    try:
        th = threading.Thread(target=fly)
        th.start()
        while (ev := watcher.recv(30.0)) is not None and not ev.key.endswith("plan/trajectory"):
            pass
        assert ev is not None, "the flight never committed"
        time.sleep(0.2)  # mid-flight
        os.kill(old_pid, signal.SIGKILL)
        killed = time.monotonic()
    finally:
        watcher.close()

    restarted = None
    while time.monotonic() - killed < 30.0:
        pid = _router_pid(up)
        if pid not in (None, old_pid):
            restarted = time.monotonic()
            break
        time.sleep(0.05)
    assert restarted is not None, f"the supervisor did not restart the router: {up.state()}"

    probe_at = time.monotonic()
    with Node("test-probe", up.run_id, inputs=[], outputs=[], connect=[up.endpoint], connect_timeout_s=10.0).open() as probe:
        back = probe.wait_alive(services, timeout_s=15.0)
        all_back = time.monotonic()
    assert back >= services, f"not back: {services - back}"
    outage_s, reconnect_s = restarted - killed, all_back - restarted
    print(f"\nrouter down {outage_s:.2f} s (kill -> restarted process); every service alive {reconnect_s:.2f} s after the restart"
          f" (probe opened {probe_at - restarted:.2f} s after)")
    assert reconnect_s <= SERVICES_BACK_S

    th.join(60.0)
    assert not th.is_alive(), "the flight hung"
    if "error" in out:
        raise out["error"]
    r = out["flight"].outcome.result
    print(f"flight ended {out['flight_s']:.1f} s after it started: success={r.success} failsafe={r.failsafe} "
          f"touchdown={r.touchdown_speed_m_s}")
    assert r.success or (r.failsafe == "command_loss" and not r.collided)

    nxt = attached_fly(up.run_id, up.endpoint, FlightConfig(), Clock.REALTIME)
    assert nxt.outcome.result.success and nxt.outcome.result.failsafe is None and not nxt.outcome.reason
