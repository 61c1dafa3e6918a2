"""One-way latency pub -> router -> sub (three processes, like `evplanner bench bus`), tcp vs tls.

usage: bench_tls.py [COUNT] [RATE_HZ]       (defaults 300, 100)
Variants: tcp; tls (mTLS, EC P-256); tls+auth+acl (mTLS + usrpwd + access_control); each with
shared memory off (payload through the link), and tls with shm on for 600KB (payload via /dev/shm).
"""

from __future__ import annotations

import json
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from seclib import (HERE, base, free_port, run_acl, tls_connect, tls_listen, to_config, with_tls, with_usrpwd)

CERTS = HERE / "certs" / "ec"
DICT = HERE / "run" / "users.txt"
SIZES = {"1KB": 1024, "600KB": 600 * 1024}


def cfg(mode: str, variant: str, ep: str, role: str | None = None, shm: bool = False) -> dict:
    d = base(mode, listen=[ep] if mode == "router" else [], connect=[ep] if mode != "router" else [])
    d["transport"]["shared_memory"] = {"enabled": shm, "transport_optimization": {"enabled": False}}
    if variant.startswith("tls"):
        with_tls(d, tls_listen(CERTS) if mode == "router" else tls_connect(CERTS, role))
    if variant == "tls+auth+acl":
        if mode == "router":
            with_usrpwd(d, dictionary_file=DICT)
            d["access_control"] = run_acl("bench", {"sim": ["sim/**"], "planner": ["planner/**"]})
        else:
            with_usrpwd(d, user=role, password={"sim": "sim-secret", "planner": "planner-secret"}[role])
    return d


def sub_main(variant, ep, count, out, shm):
    s = zenoh.open(to_config(cfg("client", variant, ep, "planner", shm)))
    lat = []
    via = [0]

    def cb(sample):
        via[0] += sample.payload.as_shm() is not None
        sent_ns, k = struct.unpack_from("<qq", sample.payload.to_bytes())
        if k >= 0:
            lat.append((time.time_ns() - sent_ns) / 1e6)

    sub = s.declare_subscriber("evp/bench/sim/frame", cb)
    Path(out + ".ready").write_text("1")
    end = time.time() + 60
    while len(lat) < count and time.time() < end:
        time.sleep(0.01)
    sub.undeclare()
    s.close()
    Path(out).write_text(json.dumps({"lat": lat, "via_shm": via[0]}))


def pub_main(variant, ep, count, out, size, rate, shm):
    s = zenoh.open(to_config(cfg("client", variant, ep, "sim", shm)))
    pub = s.declare_publisher("evp/bench/sim/frame", congestion_control=zenoh.CongestionControl.BLOCK,
                              reliability=zenoh.Reliability.RELIABLE, express=True)
    end = time.monotonic() + 20
    while not pub.matching_status.matching and time.monotonic() < end:
        time.sleep(0.01)
    body = bytes(SIZES[size] - 16)
    provider = None
    if shm:
        from zenoh import shm as zshm
        provider = zshm.ShmProvider.default_backend(64 * 1024 * 1024)

    def payload(k):
        data = struct.pack("<qq", time.time_ns(), k) + body
        if provider is None:
            return data
        buf = provider.alloc(len(data), zshm.GarbageCollect(zshm.JustAlloc(), zshm.Defragment()))
        buf[:] = data
        return buf

    for _ in range(20):
        pub.put(payload(-1)); time.sleep(0.02)
    for k in range(count):
        pub.put(payload(k)); time.sleep(1.0 / rate)
    time.sleep(0.5)
    pub.undeclare()
    s.close()


def wait_file(p, proc, t=30):
    end = time.time() + t
    while not os.path.exists(p):
        if proc.poll() is not None or time.time() > end:
            raise RuntimeError(f"no {p}")
        time.sleep(0.01)


def run_variant(variant, size, count, rate, shm=False):
    ep = f"{'tls' if variant.startswith('tls') else 'tcp'}/127.0.0.1:{free_port()}"
    router = zenoh.open(to_config(cfg("router", variant, ep, shm=shm)))
    out = tempfile.mktemp(prefix="zsec-", dir=HERE / "run")
    me = [sys.executable, __file__]
    try:
        sub = subprocess.Popen([*me, "sub", variant, ep, str(count), out, "1" if shm else "0"])
        wait_file(out + ".ready", sub)
        c0 = time.process_time()
        pub = subprocess.Popen([*me, "pub", variant, ep, str(count), out, size, str(rate), "1" if shm else "0"])
        pub.wait(120); sub.wait(60)
        router_cpu = (time.process_time() - c0) * 1e3 / count
        got = json.loads(Path(out).read_text())
        lat = got["lat"]
    finally:
        router.close()
        for p in (out, out + ".ready"):
            if os.path.exists(p):
                os.unlink(p)
    q = statistics.quantiles(lat, n=100) if len(lat) > 2 else [float("nan")] * 99
    return {"variant": variant + ("+shm" if shm else ""), "size": size, "n": len(lat), "p50_ms": statistics.median(lat),
            "p90_ms": q[89], "p99_ms": q[98], "router_cpu_ms_per_msg": router_cpu, "via_shm": got["via_shm"]}


def main():
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    rate = float(sys.argv[2]) if len(sys.argv) > 2 else 100.0
    (HERE / "run").mkdir(exist_ok=True)
    DICT.write_text("sim:sim-secret\nplanner:planner-secret\n")
    rows = []
    for size in ("1KB", "600KB"):
        for variant in ("tcp", "tls", "tls+auth+acl"):
            rows.append(run_variant(variant, size, count, rate))
            print(json.dumps(rows[-1]), flush=True)
    for variant in ("tcp", "tls"):
        rows.append(run_variant(variant, "600KB", count, rate, shm=True))
        print(json.dumps(rows[-1]), flush=True)
    print(f"\n{'variant':<16}{'size':<7}{'n':>5}{'p50 ms':>9}{'p90 ms':>9}{'p99 ms':>9}{'router cpu ms/msg':>19}{'via shm':>9}")
    for r in rows:
        print(f"{r['variant']:<16}{r['size']:<7}{r['n']:>5}{r['p50_ms']:>9.3f}{r['p90_ms']:>9.3f}{r['p99_ms']:>9.3f}{r['router_cpu_ms_per_msg']:>19.3f}{r['via_shm']:>9}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "sub":
        sub_main(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5], sys.argv[6] == "1")
    elif len(sys.argv) > 1 and sys.argv[1] == "pub":
        pub_main(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5], sys.argv[6], float(sys.argv[7]), sys.argv[8] == "1")
    else:
        main()
