"""Endurance and untrusted input on one real `evplanner up` pipeline: a short soak (`evplanner soak`'s
library: flights back to back, per-service RSS and fds, recording gaps, outcomes against the
in-process reference), then a flood of `sim/state` at ~10x its lockstep rate with one 100 MB
payload in the middle, during a flight that must come out identical."""

import threading
import time

import pytest
import zenoh

from evplanner.bus import limits, zenoh_config
from evplanner.config import Clock
from evplanner.messages import DroneStateMsg, Header, SimState, encode
from evplanner.runtime.pipeline import attached_fly
from evplanner.runtime.soak import comparable, proc_rss_mb, service_pids, soak, soak_config


@pytest.mark.slow
def test_a_short_soak_reports_every_service_constant_fds_no_gaps_and_the_reference_outcomes(up, tmp_path):
    out = tmp_path / "soak.json"
    r = soak(4, "ev", connect=up.endpoint, run_id=up.run_id, state_file=str(up.state_file), json_path=str(out), check=2, baseline=1, progress=False)
    import json

    assert json.loads(out.read_text())["flights"] == r["flights"]  # the partial file is the report
    from evplanner.dataflow.graph import TABLE

    services = {svc.name for svc in TABLE if svc.deployed}  # every process of compose.yaml: router, sim, each camera and tracker, ...
    assert len(services) == 13
    assert len(r["flights"]) == 4 and r["complete"]
    for f in r["flights"]:
        assert set(f["rss_mb"]) == set(f["fds"]) == services
        assert all(v is not None and v > 20 for v in f["rss_mb"].values()) and all(v and v > 3 for v in f["fds"].values())
        assert f["success"] and not f["aborted"] and f["recording"]
    assert [f["matches"] for f in r["flights"][:2]] == [True, True]  # identical to fly_in_process
    assert r["recording_gaps"] == 0 and r["recordings_missing"] == 0
    s = r["summary"]
    assert s["fds_constant"], {n: (x["fds_min"], x["fds_max"]) for n, x in s["services"].items()}
    assert s["max_growth_pct"] < 5.0
    assert s["successes"] == 4 and s["mismatches"] == 0


def _state(k: int) -> SimState:
    drone = DroneStateMsg(pos_m=(0.0, 0.0, 1.5), quat_xyzw=(0.0, 0.0, 0.0, 1.0), vel_m_s=(0.0,) * 3, omega_body_rad_s=(0.0,) * 3,
                          rotor_speed_rad_s=[380.0] * 4, rotor_accel_rad_s2=[0.0] * 4)
    return SimState(header=Header(stamp_s=k / 240, tick=k, seq=k, flight=10**6, source="flood"), drone=drone, gate_y_m=0.0, gate_vy_m_s=0.8,
                    energy_j=0.0, power_w=120.0, phase="hover")


@pytest.mark.slow
def test_a_flood_at_10x_and_a_100_mb_payload_leave_the_flight_identical_and_memory_bounded(up):
    pids = service_pids(up.state_file)
    peak = {n: 0.0 for n in pids}
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            for n, p in pids.items():
                peak[n] = max(peak[n], proc_rss_mb(p["pid"]) or 0.0)
            time.sleep(0.05)

    _, config = soak_config(0)
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    normal = attached_fly(up.run_id, up.endpoint, config, Clock.LOCKSTEP)
    base = dict(peak)
    sess = zenoh.open(zenoh_config("client", connect=[up.endpoint]))
    sent, t_flood = [0], threading.Event()
    try:
        pub = sess.declare_publisher(f"evp/{up.run_id}/sim/state")

        def flood():
            t0 = time.perf_counter()
            while not t_flood.is_set():  # 2400 Hz: 10x the sim's 240 Hz (lockstep runs at about that here)
                while sent[0] < (time.perf_counter() - t0) * 2400:
                    pub.put(encode(_state(sent[0])))
                    sent[0] += 1
                time.sleep(0.005)

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        time.sleep(0.5)
        for size in (100 * limits.MB, 1 * limits.MB):  # over Zenoh's message cap; under it, over sim/state's limit
            sess.put(f"evp/{up.run_id}/sim/state", b"\x00" * size, congestion_control=zenoh.CongestionControl.BLOCK)
        t = time.monotonic()
        flooded = attached_fly(up.run_id, up.endpoint, config, Clock.LOCKSTEP)
        wall = time.monotonic() - t
        t_flood.set()
        th.join(10)
    finally:
        sess.close()
    time.sleep(1.0)
    stop.set()
    sampler.join(5)
    assert comparable(flooded.outcome.result) == comparable(normal.outcome.result)  # the flight within its normal outcome: identical
    assert sent[0] / (wall + 0.5) > 1500 and wall < 30
    over = {n: round(peak[n] - base[n], 1) for n in pids if n != "router"}
    print("\nRSS over the normal flight's peak, MB:", over, "router", round(peak["router"] - base["router"], 1))
    logs = {n: (up.logs / f"{n}.log").read_text() for n in ("planner", "controller", "recorder")}
    for n, text in logs.items():  # refused, with the key and the reason, by every subscriber of the key
        assert f"on evp/{up.run_id}/sim/state" in text and "payload of 1048576 bytes is over the 65536-byte limit of sim/state" in text, n
        assert "104857600" not in text, n  # dropped by Zenoh's transport while reassembled: it never reached a node
    assert int(zenoh_config("client").get_json("transport/link/rx/max_message_size")) == limits.TRANSPORT_MAX_MESSAGE_BYTES < 100 * limits.MB
    assert max(over.values()) < 50.0 and peak["router"] - base["router"] < 50.0, (over, peak["router"] - base["router"])
