"""access_control on the router: roles by mTLS cert CN (or by usrpwd username), run isolation.

Observer: a subscriber on `**` in the router's own session sees what the router accepted on ingress
(the ACL filters transports, not the router's local session)."""

from __future__ import annotations

import json
import sys
import time

import zenoh

from seclib import (HERE, base, free_port, merge_acl, open_session, run_acl, tls_connect, tls_listen, with_tls,
                    with_usrpwd)

zenoh.init_log_from_env_or("error")
ec = HERE / "certs" / "ec"
DICT = HERE / "run" / "users.txt"
DICT.parent.mkdir(exist_ok=True)
DICT.write_text("sim:sim-secret\nplanner:planner-secret\nrecorder:rec-secret\nr2sim:r2-secret\n")
PW = {"sim": "sim-secret", "planner": "planner-secret", "recorder": "rec-secret", "r2sim": "r2-secret"}
OWNERS = {"sim": ["sim/**"], "planner": ["planner/**"], "recorder": []}
results = []


def expect(name, want, got):
    status = "PASS" if want == got else "FAIL"
    results.append(status)
    print(f"{status} {name}: {'delivered' if got else 'not delivered'}")


class Tap:
    def __init__(self, sess, key):
        self.got = []
        self.sub = sess.declare_subscriber(key, lambda s: self.got.append((str(s.key_expr), bytes(s.payload.to_bytes()))))

    def saw(self, key, payload):
        return (key, payload) in self.got


def put_and_look(pub, key, taps, tag):
    payload = f"{tag}-{time.monotonic_ns()}".encode()
    pub.put(key, payload)
    time.sleep(0.4)
    return [t.saw(key, payload) for t in taps]


def scenario(by: str):
    proto = "tls" if by == "cert_common_names" else "tcp"
    ep = f"{proto}/127.0.0.1:{free_port()}"
    acl = merge_acl(run_acl("demo", OWNERS, by=by), run_acl("r2", {"r2sim": ["sim/**"]}, by=by))
    rd = with_usrpwd(base("router", listen=[ep]), dictionary_file=DICT)
    if proto == "tls":
        rd = with_tls(rd, tls_listen(ec))
    rd["access_control"] = acl
    if by == "cert_common_names":
        print("router access_control =", json.dumps(acl, indent=None)[:3000])
    router, err, _ = open_session(rd)
    assert router, err

    def client(role, user=None):
        d = with_usrpwd(base("client", connect=[ep]), user=user or role, password=PW[user or role])
        if proto == "tls":
            d = with_tls(d, tls_connect(ec, role))
        s, err, _ = open_session(d)
        assert s, err
        return s

    sim, planner, recorder, r2 = client("sim"), client("planner"), client("recorder"), client("r2sim")
    obs = Tap(router, "**")
    rec_all = Tap(recorder, "evp/demo/**")
    planner_sim = Tap(planner, "evp/demo/sim/state")
    sim_all = Tap(sim, "evp/demo/**")
    sim_b = client("sim")  # a second sim session whose only subscriber is on ** (not inside evp/demo/** -> denied)
    sim_star = Tap(sim_b, "**")
    planner_own = Tap(planner, "evp/demo/sim/**")  # same-session delivery never passes the router
    sim_other = Tap(sim, "evp/r2/**")  # another run's keys -> denied
    r2_all = Tap(r2, "evp/**")  # wider than its run -> denied
    r2_own = Tap(r2, "evp/r2/**")
    time.sleep(0.5)
    p = f"[{by}]"
    a = put_and_look(sim, "evp/demo/sim/state", [obs, planner_sim, rec_all, sim_star, r2_own, r2_all], "s1")
    expect(f"{p} sim put evp/demo/sim/state -> router", True, a[0])
    expect(f"{p} sim put evp/demo/sim/state -> planner sub", True, a[1])
    expect(f"{p} sim put evp/demo/sim/state -> recorder sub evp/demo/**", True, a[2])
    expect(f"{p} sim put evp/demo/sim/state -> other sim session's sub on ** (denied declare)", False, a[3])
    expect(f"{p} sim put evp/demo/sim/state -> run r2 sub evp/r2/**", False, a[4])
    expect(f"{p} sim put evp/demo/sim/state -> run r2 sub evp/** (denied declare)", False, a[5])
    b = put_and_look(planner, "evp/demo/sim/state", [obs, rec_all, sim_all, planner_own], "p1")
    expect(f"{p} planner put evp/demo/sim/state -> planner's OWN sub (session-local, ACL can't see it)", True, b[3])
    expect(f"{p} planner put evp/demo/sim/state (not its stream) -> router", False, b[0])
    expect(f"{p} planner put evp/demo/sim/state -> recorder sub", False, b[1])
    expect(f"{p} planner put evp/demo/sim/state -> sim sub", False, b[2])
    c = put_and_look(planner, "evp/demo/planner/plan", [obs, sim_all], "p2")
    expect(f"{p} planner put evp/demo/planner/plan -> sim sub", True, c[1])
    d = put_and_look(recorder, "evp/demo/recorder/x", [obs], "r1")
    expect(f"{p} recorder (owns nothing) put evp/demo/recorder/x -> router", False, d[0])
    e = put_and_look(sim, "evp/other/sim/state", [obs], "s2")
    expect(f"{p} sim put evp/other/sim/state (outside run) -> router", False, e[0])
    f = put_and_look(sim, "evp/r2/sim/state", [obs, r2_own], "s3")
    expect(f"{p} sim put evp/r2/sim/state (other run) -> r2 sub", False, f[1])
    g = put_and_look(r2, "evp/r2/sim/state", [obs, r2_own, sim_other], "r2")
    expect(f"{p} r2sim put evp/r2/sim/state -> r2 sub", True, g[1])
    expect(f"{p} r2sim put evp/r2/sim/state -> demo sim sub on evp/r2/** (denied declare)", False, g[2])
    h = put_and_look(router, "evp/other/x", [sim_star, sim_other], "rt")
    expect(f"{p} router-local put evp/other/x -> sim sub ** (egress denied)", False, h[0])

    # queries and liveliness inside the run
    q = sim.declare_queryable("evp/demo/status/sim", lambda qq: qq.reply("evp/demo/status/sim", b"ok"))
    tok = sim.liveliness().declare_token("evp/demo/alive/sim")
    tok2 = r2.liveliness().declare_token("evp/r2/alive/r2sim")
    time.sleep(0.5)
    rep = [r.ok.payload.to_bytes() for r in planner.get("evp/demo/status/sim", timeout=1.0) if r.ok]
    expect(f"{p} planner get evp/demo/status/sim -> sim's queryable replies", True, rep == [b"ok"])
    rep = [r for r in planner.get("evp/demo/status/**", timeout=1.0) if r.ok]
    expect(f"{p} planner get evp/demo/status/** -> reply", True, len(rep) == 1)
    alive = sorted(str(r.ok.key_expr) for r in planner.liveliness().get("evp/demo/alive/*", timeout=1.0) if r.ok)
    expect(f"{p} planner liveliness get evp/demo/alive/* -> {alive}", True, alive == ["evp/demo/alive/sim"])
    alive = sorted(str(r.ok.key_expr) for r in planner.liveliness().get("evp/*/alive/*", timeout=1.0) if r.ok)
    expect(f"{p} planner liveliness get evp/*/alive/* (cross-run, as Node.alive_runs) -> {alive}", False, bool(alive))
    q.undeclare(); tok.undeclare(); tok2.undeclare()
    for s in (sim, sim_b, planner, recorder, r2):
        s.close()
    router.close()


scenario("cert_common_names")
scenario("usernames")
print(f"\n{results.count('PASS')} passed, {results.count('FAIL')} failed")
sys.exit(1 if "FAIL" in results else 0)
