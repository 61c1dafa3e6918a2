"""transport.auth.usrpwd on top of mTLS (and on plain tcp, to show it is independent of TLS)."""

from __future__ import annotations

import os
import sys

import zenoh

from seclib import HERE, base, free_port, open_session, roundtrip_ok, tls_connect, tls_listen, with_tls, with_usrpwd

zenoh.init_log_from_env_or("error")
ec = HERE / "certs" / "ec"
DICT = HERE / "run" / "users.txt"
DICT.parent.mkdir(exist_ok=True)
DICT.write_text("sim:sim-secret\nplanner:planner-secret\n")  # one `user:password` a line, plaintext
os.chmod(DICT, 0o600)
results = []


def check(name, want_ok, sess, err, t):
    ok = sess is not None
    status = "PASS" if ok == want_ok else "FAIL"
    results.append(status)
    print(f"{status} {name}: {'connected' if ok else 'refused'} in {t:.2f}s{'' if ok else ' -> ' + str(err)[:120]}")
    return sess


for proto in ["tls", "tcp"]:
    ep = f"{proto}/127.0.0.1:{free_port()}"
    rd = with_usrpwd(base("router", listen=[ep]), dictionary_file=DICT)
    if proto == "tls":
        rd = with_tls(rd, tls_listen(ec))

    def client(name, user=None, password=None):
        d = base("client", connect=[ep])
        if proto == "tls":
            d = with_tls(d, tls_connect(ec, name))
        if user is not None or password is not None:
            d = with_usrpwd(d, user=user, password=password)
        return d

    r, err, _ = open_session(rd)
    assert r, err
    a = check(f"[{proto}] sim, right password", True, *open_session(client("sim", "sim", "sim-secret")))
    b = check(f"[{proto}] planner, right password", True, *open_session(client("planner", "planner", "planner-secret")))
    check(f"[{proto}] sim, wrong password", False, *open_session(client("sim", "sim", "nope")))
    check(f"[{proto}] unknown user", False, *open_session(client("sim", "mallory", "x")))
    check(f"[{proto}] no credentials", False, *open_session(client("sim")))
    check(f"[{proto}] user only, no password", False, *open_session(client("sim", "sim", None)))
    if a and b:
        got = roundtrip_ok(a, b, "evp/demo/sim/state")
        results.append("PASS" if got else "FAIL")
        print(f"{'PASS' if got else 'FAIL'} [{proto}] put sim -> sub planner with usrpwd: {got}")
        a.close(); b.close()
    r.close()

print(f"\n{results.count('PASS')} passed, {results.count('FAIL')} failed")
sys.exit(1 if "FAIL" in results else 0)
