"""`evplanner bench bus`: latency of the node runtime against raw Zenoh, lockstep cost, recorder rate.

Latency is one-way, publisher process -> router (this process) -> subscriber process, measured
as the subscriber's wall clock at delivery minus the publisher's at publish (same host, same
clock). For the runtime, delivery is when the service loop holds the decoded message; for raw
Zenoh, when the subscriber callback runs with the bytes: the ratio is the runtime's whole cost.

The 600 KB frame (320x240 float32 intensity + depth) is measured with shared memory (the default:
the payload goes through the publisher's `ShmProvider`, `evplanner.bus.node`) and without it
(`EVP_SHM=0` in both peers), against the same router in the same run. Each figure also carries
CPU time per message: process CPU (all threads, Zenoh's included) of the publisher over its timed
loop, of the subscriber from its first to its last timed message, and of this process (the
router) while the publisher's timed loop runs, each divided by the messages.

`tls_benchmark` (`bench bus --tls`) measures the same one-way latency through a plain TCP router
and through a TLS router with user/password authentication and access control (certificates
made for it by `evplanner.bus.certs`), shared memory off in both (it would bypass TLS), the two
interleaved over a few rounds in one run: its ratio is what securing the bus costs.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np

from evplanner.stats import percentiles
from evplanner.bench import _stats
from evplanner.bus.config import SHM_ENV, shm_enabled
from evplanner.bus.node import Node, ShmPool
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.messages import Array, CameraFrame, Header, Intrinsics

SIZES = {"1KB": (16, 16), "600KB": (240, 320)}  # float32 intensity (+ depth for the large one)
SHM_SIZES = ("600KB",)
"""Sizes also measured without shared memory (the 1 KB message is below the threshold anyway)."""
PEER_TIMEOUT_S = 60.0


def _frame(shape: tuple[int, int], tick: int, with_depth: bool) -> CameraFrame:
    img = np.full(shape, 0.5, dtype=np.float32)
    return CameraFrame(
        header=Header(stamp_s=tick / 240, tick=tick), intensity=Array.of(img), depth_m=Array.of(img) if with_depth else None,
        intrinsics=Intrinsics(1, 1, 0, 0, shape[1], shape[0]), camera_pos_m=(0, 0, 0), camera_quat_xyzw=(0, 0, 0, 1),
    )


def _percentiles(xs_ms: list[float]) -> dict:
    return {**percentiles(xs_ms, (50, 90, 99), key="p{q}_ms"), "n": len(xs_ms)}


def _wait_file(path: str, proc: subprocess.Popen, what: str, timeout_s: float = PEER_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not os.path.exists(path):
        if proc.poll() is not None and not os.path.exists(path):
            raise RuntimeError(f"bench {what} exited ({proc.returncode}) before {Path(path).suffix or 'its result'}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench {what}: no {Path(path).suffix or 'result'} after {timeout_s:.0f} s")
        time.sleep(0.01)


def peer(mode: str, endpoint: str, run_id: str, count: int, out_path: str) -> None:
    """Subscriber side, in its own process: latencies, CPU per message, how many came via shm."""
    import zenoh

    from evplanner.bus.config import zenoh_config
    from evplanner.bus.keys import key

    lat: list[float] = []
    cpu: list[float] = []  # process CPU at the first and at each timed message
    via_shm = 0
    if mode == "node":
        with Node("bench_sub", run_id, inputs=["sim/frame"], connect=[endpoint]) as node:
            Path(out_path + ".ready").write_text("1")
            shm_seen = 0
            while len(lat) < count:
                ev = node.recv(10.0)
                if ev is None:
                    break
                if ev.msg.header.tick >= 0:
                    lat.append((time.time_ns() - ev.msg.header.wall_ns) / 1e6)
                    cpu.append(time.process_time())
                    via_shm += node.received_shm["sim/frame"] > shm_seen
                shm_seen = node.received_shm["sim/frame"]
    else:
        session = zenoh.open(zenoh_config("client", connect=[endpoint]))
        shm_count = [0]

        def cb(sample) -> None:
            data = sample.payload.to_bytes()
            (sent_ns, tick) = struct.unpack_from("<qq", data)
            if tick >= 0:
                lat.append((time.time_ns() - sent_ns) / 1e6)
                cpu.append(time.process_time())
                shm_count[0] += sample.payload.as_shm() is not None

        sub = session.declare_subscriber(key(run_id, "raw/frame"), cb)
        Path(out_path + ".ready").write_text("1")
        deadline = time.time() + PEER_TIMEOUT_S
        while len(lat) < count and time.time() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        session.close()
        via_shm = shm_count[0]
    cpu_ms = (cpu[-1] - cpu[0]) * 1e3 / (len(cpu) - 1) if len(cpu) > 1 else None
    Path(out_path).write_text(json.dumps({"lat_ms": lat, "cpu_ms_per_msg": cpu_ms, "via_shm": via_shm}))


def publisher(mode: str, endpoint: str, run_id: str, count: int, out_path: str, size: str, rate_hz: float) -> None:
    """Publisher side, in its own process: `.go` after the warm-up, `.done` after the timed loop."""
    import zenoh

    from evplanner.bus.config import zenoh_config
    from evplanner.bus.keys import key

    shape = SIZES[size]
    with_depth = size == "600KB"
    period = 1.0 / rate_hz
    if mode == "node":
        with Node("bench_pub", run_id, outputs=["sim/frame"], connect=[endpoint]) as pub:
            if not pub.wait_matched("sim/frame", PEER_TIMEOUT_S):
                raise RuntimeError("bench publisher: the subscriber never matched")
            for _ in range(20):  # warm-up and route establishment
                pub.publish("sim/frame", _frame(shape, -1, with_depth))
                time.sleep(0.02)
            Path(out_path + ".go").write_text("1")
            warm_shm, warm_fallbacks = pub.sent_shm["sim/frame"], pub.shm_fallbacks["sim/frame"]
            c0 = time.process_time()
            for k in range(count):
                pub.publish("sim/frame", _frame(shape, k, with_depth))
                time.sleep(period)
            c1 = time.process_time()
            Path(out_path + ".done").write_text("1")
            sent_shm, fallbacks = pub.sent_shm["sim/frame"] - warm_shm, pub.shm_fallbacks["sim/frame"] - warm_fallbacks
    else:
        payload = bytes(len(_encoded(shape, with_depth)))
        pool = ShmPool(enabled=shm_enabled())  # the node's publish path without the node; EVP_SHM decides
        session = zenoh.open(zenoh_config("client", connect=[endpoint]))
        try:
            pub = session.declare_publisher(
                key(run_id, "raw/frame"), congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE, express=True
            )
            deadline = time.monotonic() + PEER_TIMEOUT_S
            while not pub.matching_status.matching:
                if time.monotonic() > deadline:
                    raise RuntimeError("bench publisher: the subscriber never matched")
                time.sleep(0.01)
            for _ in range(20):
                pub.put(pool.payload(struct.pack("<qq", time.time_ns(), -1) + payload[16:])[0])
                time.sleep(0.02)
            Path(out_path + ".go").write_text("1")
            warm_shm, warm_fallbacks = pool.sent, pool.fallbacks
            c0 = time.process_time()
            for k in range(count):
                pub.put(pool.payload(struct.pack("<qq", time.time_ns(), k) + payload[16:])[0])
                time.sleep(period)
            c1 = time.process_time()
            Path(out_path + ".done").write_text("1")
            sent_shm, fallbacks = pool.sent - warm_shm, pool.fallbacks - warm_fallbacks
            pub.undeclare()
        finally:
            session.close()
    cpu_ms = (c1 - c0) * 1e3 / count
    Path(out_path + ".pub").write_text(json.dumps({"cpu_ms_per_msg": cpu_ms, "sent_shm": sent_shm, "shm_fallbacks": fallbacks}))


def _run_latency(mode: str, endpoint: str, size: str, count: int, rate_hz: float, shm: bool = True, run_id: str | None = None,
                 env: dict | None = None) -> dict:
    """One variant: subscriber and publisher processes through the router in this process
    (`env`: the peers' whole environment instead of ours)."""
    run_id = run_id or f"bench-{mode}-{size}-{'shm' if shm else 'net'}"
    out = tempfile.mktemp(prefix="evp-bench-")
    env = dict(os.environ if env is None else env, **{SHM_ENV: "1" if shm else "0"})
    me = [sys.executable, "-m", "evplanner.bench.bus"]
    sub = subprocess.Popen([*me, "sub", mode, endpoint, run_id, str(count), out], env=env)
    pub = None
    try:
        _wait_file(out + ".ready", sub, "subscriber")
        pub = subprocess.Popen([*me, "pub", mode, endpoint, run_id, str(count), out, size, repr(rate_hz)], env=env)
        _wait_file(out + ".go", pub, "publisher")
        c0 = time.process_time()
        _wait_file(out + ".done", pub, "publisher", timeout_s=PEER_TIMEOUT_S + count / rate_hz * 3)
        router_cpu_ms = (time.process_time() - c0) * 1e3 / count
        pub.wait(PEER_TIMEOUT_S)
        sub.wait(PEER_TIMEOUT_S)
        got = json.loads(Path(out).read_text())
        sent = json.loads(Path(out + ".pub").read_text())
        return {
            **_percentiles(got["lat_ms"]),
            "pub_cpu_ms_per_msg": sent["cpu_ms_per_msg"],
            "sub_cpu_ms_per_msg": got["cpu_ms_per_msg"],
            "router_cpu_ms_per_msg": router_cpu_ms,
            "sent_shm": sent["sent_shm"],
            "shm_fallbacks": sent["shm_fallbacks"],
            "received_shm": got["via_shm"],
        }
    finally:
        for proc in (pub, sub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        for suffix in ("", ".ready", ".go", ".done", ".pub"):
            if os.path.exists(out + suffix):
                os.unlink(out + suffix)


def _encoded(shape, with_depth) -> bytes:
    from evplanner.messages import encode

    return encode(_frame(shape, 0, with_depth))


def _cpu(v: dict) -> float:
    return v["pub_cpu_ms_per_msg"] + (v["sub_cpu_ms_per_msg"] or 0.0) + v["router_cpu_ms_per_msg"]


def latency_benchmark(count: int = 1000, rate_hz: float = 200.0) -> dict:
    """Per size: runtime and raw Zenoh (shared memory on, the default), and for `SHM_SIZES` the
    same without shared memory, all through one router in one run."""
    if count < 2:
        raise ValueError(f"latency benchmark needs at least 2 messages, not {count}")
    endpoint = free_loopback_endpoint()
    router = open_router([endpoint], shm=True)
    out: dict = {}
    try:
        for size in SIZES:
            raw = _run_latency("raw", endpoint, size, count, rate_hz)
            node = _run_latency("node", endpoint, size, count, rate_hz)
            out[size] = {
                "bytes": len(_encoded(SIZES[size], size == "600KB")),
                "node": node,
                "raw_zenoh": raw,
                "ratio_p50": node["p50_ms"] / raw["p50_ms"],
                "ratio_p99": node["p99_ms"] / raw["p99_ms"],
            }
            if size in SHM_SIZES:
                raw_net = _run_latency("raw", endpoint, size, count, rate_hz, shm=False)
                node_net = _run_latency("node", endpoint, size, count, rate_hz, shm=False)
                out[size].update({
                    "node_no_shm": node_net,
                    "raw_zenoh_no_shm": raw_net,
                    "shm_speedup_p50": node_net["p50_ms"] / node["p50_ms"],
                    "shm_speedup_p99": node_net["p99_ms"] / node["p99_ms"],
                    "shm_cpu_ratio": _cpu(node) / _cpu(node_net),
                })
    finally:
        router.close()
    return out


TLS_RUN = "benchtls"


def tls_benchmark(count: int = 1000, rate_hz: float = 200.0, rounds: int = 3, modes: tuple[str, ...] = ("node", "raw")) -> dict:
    """Per size and mode (runtime, raw Zenoh): one-way latency through a plain TCP router and
    through a TLS + user/password + access-control router, shared memory off, `rounds` times
    each, interleaved. Per variant: each round's percentiles, the median p50 and its spread
    (min, max over rounds); per size and mode the TLS/plain ratios of the medians."""
    import shutil

    from evplanner.bus.acl import run_acl
    from evplanner.bus.certs import make_certs
    from evplanner.bus.config import AUTH_FILE_ENV, TLS_DIR_ENV, Security

    if count < 2 or rounds < 1:
        raise ValueError(f"TLS benchmark needs at least 2 messages and 1 round, not {count} and {rounds}")
    folder = tempfile.mkdtemp(prefix="evp-bench-tls-")
    certs = make_certs(Path(folder) / "certs", TLS_RUN, ["client"])
    secure = Security(certs["folder"], certs["auth_file"])
    plain_env = {k: v for k, v in os.environ.items() if k not in (TLS_DIR_ENV, AUTH_FILE_ENV)}
    tls_env = dict(plain_env, **{TLS_DIR_ENV: certs["folder"], AUTH_FILE_ENV: certs["auth_file"]})
    plain_ep, tls_ep = free_loopback_endpoint(tls=False), free_loopback_endpoint(tls=True)
    routers = []
    out: dict = {"setup": {"rounds": rounds, "count": count, "rate_hz": rate_hz, "shm": False, "tls": "mutual TLS (rustls), EC P-256 certificates",
                           "auth": "user/password", "access_control": True, "plain": plain_ep.split("/")[0], "secured": tls_ep.split("/")[0]}}
    try:
        routers.append(open_router([plain_ep], shm=False, security=Security()))
        routers.append(open_router([tls_ep], shm=False, security=secure, acl=run_acl(TLS_RUN, {"client": ["sim/frame", "raw/frame"]})))
        for size in SIZES:
            out[size] = {"bytes": len(_encoded(SIZES[size], size == "600KB"))}
            for mode in modes:
                runs: dict[str, list[dict]] = {"plain": [], "tls": []}
                for _ in range(rounds):
                    runs["plain"].append(_run_latency(mode, plain_ep, size, count, rate_hz, shm=False, run_id=TLS_RUN, env=plain_env))
                    runs["tls"].append(_run_latency(mode, tls_ep, size, count, rate_hz, shm=False, run_id=TLS_RUN, env=tls_env))
                row: dict = {}
                for variant, xs in runs.items():
                    p50s = sorted(x["p50_ms"] for x in xs)
                    row[variant] = {"rounds": xs, "p50_ms_median": float(np.median(p50s)), "p50_ms_min": p50s[0], "p50_ms_max": p50s[-1],
                                    "p99_ms_median": float(np.median([x["p99_ms"] for x in xs])),
                                    "cpu_ms_per_msg_median": float(np.median([_cpu(x) for x in xs]))}
                row["ratio_p50"] = row["tls"]["p50_ms_median"] / row["plain"]["p50_ms_median"]
                row["ratio_p99"] = row["tls"]["p99_ms_median"] / row["plain"]["p99_ms_median"]
                row["added_p50_ms"] = row["tls"]["p50_ms_median"] - row["plain"]["p50_ms_median"]
                out[size][{"node": "runtime", "raw": "raw_zenoh"}[mode]] = row
    finally:
        for r in routers:
            r.close()
        shutil.rmtree(folder, ignore_errors=True)
    lines = []
    for size in SIZES:
        for label, row in out[size].items():
            if isinstance(row, dict):
                pl, tl = row["plain"], row["tls"]
                lines.append(f"{size} {label}: plain p50 {pl['p50_ms_median']:.3f} ms ({pl['p50_ms_min']:.3f}-{pl['p50_ms_max']:.3f}) "
                             f"p99 {pl['p99_ms_median']:.3f}; TLS+auth+ACL p50 {tl['p50_ms_median']:.3f} ms ({tl['p50_ms_min']:.3f}-"
                             f"{tl['p50_ms_max']:.3f}) p99 {tl['p99_ms_median']:.3f}; ratio p50 {row['ratio_p50']:.2f}x p99 {row['ratio_p99']:.2f}x")
    out["summary"] = "\n".join(lines)
    return out


def lockstep_benchmark(repeats: int = 3) -> dict:
    from evplanner.dataflow.flight import FlightConfig, fly_in_process
    from evplanner.runtime.pipeline import Pipeline

    cfg = FlightConfig()
    out: dict = {}
    direct = []
    for _ in range(repeats):
        r, _ = fly_in_process(cfg)
        direct.append(r.wall_time_s / r.sim_time_s)
    out["direct_cores_s_per_sim_s"] = _stats(direct)
    for label, procs in (("threads_s_per_sim_s", False), ("procs_s_per_sim_s", True)):
        xs = []
        with Pipeline(procs=procs) as p:
            for _ in range(repeats):
                t0 = time.perf_counter()
                o = p.fly(cfg)
                xs.append((time.perf_counter() - t0) / o.result.sim_time_s)
        out[label] = _stats(xs)
    return out


def recorder_benchmark(seconds: float = 4.0) -> dict:
    """Publish 600 KB frames and 1 KB commands as fast as BLOCK allows into a recorder process."""
    from evplanner.messages import Header as H, RotorCommand
    from evplanner.io.recording import info

    endpoint = free_loopback_endpoint()
    router = open_router([endpoint])
    folder = tempfile.mkdtemp(prefix="evp-rec-bench-")
    path = os.path.join(folder, "bench.mcap")
    rec = subprocess.Popen([sys.executable, "-m", "evplanner.services.recorder", "--run", "recbench", "--connect", endpoint, "--output", path])
    try:
        with Node("bench_pub", "recbench", outputs=["sim/frame", "control/rotors"], connect=[endpoint]) as pub:
            pub.wait_alive(["recorder"], timeout_s=30)
            time.sleep(0.5)
            rng = np.random.default_rng(0)
            frames = []
            for _ in range(8):  # incompressible content: the worst case for zstd and the disk
                img = rng.random(SIZES["600KB"], dtype=np.float32)
                frames.append(msgspec.structs.replace(_frame(SIZES["600KB"], 0, False), intensity=Array.of(img), depth_m=Array.of(img[::-1].copy())))
            n_frames = n_cmds = 0
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                pub.publish("sim/frame", frames[n_frames % len(frames)])
                n_frames += 1
                for _ in range(8):
                    pub.publish("control/rotors", RotorCommand(header=H(stamp_s=0.0, tick=n_cmds), omega_cmd_rad_s=[380.0] * 4, saturated=False))
                    n_cmds += 1
            pub_s = time.perf_counter() - t0
            time.sleep(1.0)  # closing a session drops what is still queued in it
        rec.send_signal(15)
        rec.wait(60)
        rep = info(path)
        wall_s = max(rep["duration_s"], pub_s)  # first to last write by the recorder (it may lag the publisher)
        summary = json.loads(rep["metadata"]["recorder_summary"]["summary"])
        return {
            "published_messages": n_frames + n_cmds,
            "recorded_messages": rep["messages"],
            "bytes": summary["bytes"],
            "seconds": wall_s,
            "publish_seconds": pub_s,
            "mb_per_s": summary["bytes"] / wall_s / 1e6,
            "messages_per_s": rep["messages"] / wall_s,
            "gaps": summary["gaps"],
            "file_mb": os.path.getsize(path) / 1e6,
        }
    finally:
        if rec.poll() is None:
            rec.kill()
        router.close()


def bus_benchmark(count: int = 1000) -> dict:
    lat = latency_benchmark(count)
    lock = lockstep_benchmark()
    rec = recorder_benchmark()
    summary = [
        f"{size}: runtime p50 {v['node']['p50_ms']:.3f} ms p99 {v['node']['p99_ms']:.3f} ms; raw Zenoh p50 {v['raw_zenoh']['p50_ms']:.3f} ms "
        f"p99 {v['raw_zenoh']['p99_ms']:.3f} ms; ratio p50 {v['ratio_p50']:.2f}x p99 {v['ratio_p99']:.2f}x"
        for size, v in lat.items()
    ]
    for size, v in lat.items():
        if "node_no_shm" in v:
            summary.extend(
                f"{size} {label}: p50 {x['p50_ms']:.3f} p90 {x['p90_ms']:.3f} p99 {x['p99_ms']:.3f} ms; CPU ms/msg pub {x['pub_cpu_ms_per_msg']:.3f} "
                f"sub {x['sub_cpu_ms_per_msg']:.3f} router {x['router_cpu_ms_per_msg']:.3f}; {x['received_shm']}/{x['n']} via shm"
                for label, x in (("runtime shm", v["node"]), ("runtime no shm", v["node_no_shm"]),
                                 ("raw shm", v["raw_zenoh"]), ("raw no shm", v["raw_zenoh_no_shm"]))
            )
    summary.append(
        "lockstep wall s per sim s: direct cores {:.3f}, services as threads {:.3f}, as processes {:.3f}".format(
            lock["direct_cores_s_per_sim_s"]["median"], lock["threads_s_per_sim_s"]["median"], lock["procs_s_per_sim_s"]["median"]
        )
    )
    summary.append(
        f"recorder: {rec['mb_per_s']:.1f} MB/s, {rec['messages_per_s']:.0f} msg/s, "
        f"{rec['recorded_messages']}/{rec['published_messages']} recorded, gaps {sum(len(g) for g in rec['gaps'].values())}"
    )
    return {"latency": lat, "lockstep": lock, "recorder": rec, "summary": "\n".join(summary)}


if __name__ == "__main__":
    if sys.argv[1] == "pub":
        publisher(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), sys.argv[6], sys.argv[7], float(sys.argv[8]))
    else:  # "sub"
        peer(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), sys.argv[6])
