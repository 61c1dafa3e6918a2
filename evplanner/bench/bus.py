"""`evplanner bench bus`: latency of the node runtime against raw Zenoh, lockstep cost, recorder rate.

Latency is one-way, publisher process -> router (this process) -> subscriber process, measured
as the subscriber's wall clock at delivery minus the publisher's at publish (same host, same
clock). For the runtime, delivery is when the service loop holds the decoded message; for raw
Zenoh, when the subscriber callback runs with the bytes: the ratio is the runtime's whole cost.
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
from evplanner.bus.node import Node
from evplanner.bus.router import free_loopback_endpoint, open_router
from evplanner.messages import Array, CameraFrame, Header, Intrinsics

SIZES = {"1KB": (16, 16), "600KB": (240, 320)}  # float32 intensity (+ depth for the large one)


def _frame(shape: tuple[int, int], tick: int, with_depth: bool) -> CameraFrame:
    img = np.full(shape, 0.5, dtype=np.float32)
    return CameraFrame(
        header=Header(stamp_s=tick / 240, tick=tick), intensity=Array.of(img), depth_m=Array.of(img) if with_depth else None,
        intrinsics=Intrinsics(1, 1, 0, 0, shape[1], shape[0]), camera_pos_m=(0, 0, 0), camera_quat_xyzw=(0, 0, 0, 1),
    )


def _percentiles(xs_ms: list[float]) -> dict:
    return {**percentiles(xs_ms, (50, 90, 99), key="p{q}_ms"), "n": len(xs_ms)}


def peer(mode: str, endpoint: str, run_id: str, count: int, out_path: str) -> None:
    """Subscriber side, in its own process."""
    import zenoh

    from evplanner.bus.config import zenoh_config
    from evplanner.bus.keys import key

    lat: list[float] = []
    if mode == "node":
        with Node("bench_sub", run_id, inputs=["sim/frame"], connect=[endpoint]) as node:
            Path(out_path + ".ready").write_text("1")
            while len(lat) < count:
                ev = node.recv(10.0)
                if ev is None:
                    break
                if ev.msg.header.tick >= 0:
                    lat.append((time.time_ns() - ev.msg.header.wall_ns) / 1e6)
    else:
        session = zenoh.open(zenoh_config("client", connect=[endpoint]))

        def cb(sample) -> None:
            data = sample.payload.to_bytes()
            (sent_ns, tick) = struct.unpack_from("<qq", data)
            if tick >= 0:
                lat.append((time.time_ns() - sent_ns) / 1e6)

        sub = session.declare_subscriber(key(run_id, "raw/frame"), cb)
        Path(out_path + ".ready").write_text("1")
        deadline = time.time() + 60
        while len(lat) < count and time.time() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        session.close()
    Path(out_path).write_text(json.dumps(lat))


def _run_latency(mode: str, endpoint: str, size: str, count: int, rate_hz: float) -> list[float]:
    import zenoh

    from evplanner.bus.config import zenoh_config
    from evplanner.bus.keys import key

    run_id = f"bench-{mode}-{size}"
    out = tempfile.mktemp(prefix="evp-bench-")
    proc = subprocess.Popen([sys.executable, "-m", "evplanner.bench.bus", mode, endpoint, run_id, str(count), out])
    try:
        while not os.path.exists(out + ".ready"):
            time.sleep(0.02)
            if proc.poll() is not None:
                raise RuntimeError("bench peer died")
        shape = SIZES[size]
        with_depth = size == "600KB"
        if mode == "node":
            with Node("bench_pub", run_id, outputs=["sim/frame"], connect=[endpoint]) as pub:
                for _ in range(20):  # warm-up and route establishment
                    pub.publish("sim/frame", _frame(shape, -1, with_depth))
                    time.sleep(0.02)
                for k in range(count):
                    pub.publish("sim/frame", _frame(shape, k, with_depth))
                    time.sleep(1.0 / rate_hz)
        else:
            payload = bytes(len(_encoded(shape, with_depth)))
            session = zenoh.open(zenoh_config("client", connect=[endpoint]))
            try:
                pub = session.declare_publisher(
                    key(run_id, "raw/frame"), congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE, express=True
                )
                for _ in range(20):
                    pub.put(struct.pack("<qq", time.time_ns(), -1) + payload[16:])
                    time.sleep(0.02)
                for k in range(count):
                    pub.put(struct.pack("<qq", time.time_ns(), k) + payload[16:])
                    time.sleep(1.0 / rate_hz)
                pub.undeclare()
            finally:
                session.close()
        proc.wait(60)
        return json.loads(Path(out).read_text())
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in (out, out + ".ready"):
            if os.path.exists(p):
                os.unlink(p)


def _encoded(shape, with_depth) -> bytes:
    from evplanner.messages import encode

    return encode(_frame(shape, 0, with_depth))


def latency_benchmark(count: int = 1000, rate_hz: float = 200.0) -> dict:
    endpoint = free_loopback_endpoint()
    router = open_router([endpoint])
    out: dict = {}
    try:
        for size in SIZES:
            raw = _run_latency("raw", endpoint, size, count, rate_hz)
            node = _run_latency("node", endpoint, size, count, rate_hz)
            r, n = _percentiles(raw), _percentiles(node)
            out[size] = {
                "bytes": len(_encoded(SIZES[size], size == "600KB")),
                "node": n,
                "raw_zenoh": r,
                "ratio_p50": n["p50_ms"] / r["p50_ms"],
                "ratio_p99": n["p99_ms"] / r["p99_ms"],
            }
    finally:
        router.close()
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
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    rec = subprocess.Popen([sys.executable, "-m", "services.recorder", "--run", "recbench", "--connect", endpoint, "--output", path], env=env)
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
    peer(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5])
