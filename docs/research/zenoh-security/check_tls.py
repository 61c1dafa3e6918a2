"""TLS / mTLS with Zenoh 1.10.2 Python: what connects, what is refused, and how a refusal surfaces."""

from __future__ import annotations

import sys
import time

import zenoh

from seclib import HERE, base, free_port, open_session, roundtrip_ok, tls_connect, tls_listen, with_tls

zenoh.init_log_from_env_or("error")
CERTS = HERE / "certs"
results = []


def check(name, want_ok, sess, err, t):
    ok = sess is not None
    status = "PASS" if ok == want_ok else "FAIL"
    results.append(status)
    print(f"{status} {name}: {'connected' if ok else 'refused'} in {t:.2f}s{'' if ok else ' -> ' + str(err)}")
    return sess


def router(certdir, mtls=True, host="127.0.0.1"):
    ep = f"tls/{host}:{free_port()}"
    r, err, t = open_session(with_tls(base("router", listen=[ep]), tls_listen(certdir, mtls=mtls)))
    assert r is not None, err
    return r, ep


# 1. every key type/format the cert script makes: router + two clients, a message goes through.
for kind in ["ec", "rsa", "ec-sec1", "rsa-pkcs1"]:
    c = CERTS / kind
    r, ep = router(c)
    a = check(f"[{kind}] sim mTLS", True, *open_session(with_tls(base("client", connect=[ep]), tls_connect(c, "sim"))))
    b = check(f"[{kind}] planner mTLS", True, *open_session(with_tls(base("client", connect=[ep]), tls_connect(c, "planner"))))
    if a and b:
        got = roundtrip_ok(a, b, "evp/demo/sim/state", b"x" * 1000)
        results.append("PASS" if got else "FAIL")
        print(f"{'PASS' if got else 'FAIL'} [{kind}] put sim -> sub planner over TLS: {got}")
        a.close(); b.close()
    r.close()

ec, other = CERTS / "ec", CERTS / "other"
r, ep = router(ec)
port = ep.rsplit(":", 1)[1]
# 2. refusals against an mTLS router
cfg = with_tls(base("client", connect=[ep]), {
    "root_ca_certificate": str(ec / "ca.pem"),  # trusts the router...
    "connect_private_key": str(other / "sim.key"), "connect_certificate": str(other / "sim.pem"),  # ...but cert from another CA
    "enable_mtls": True})
check("client cert signed by another CA", False, *open_session(cfg))
check("client without a client cert (enable_mtls false)", False,
      *open_session(with_tls(base("client", connect=[ep]), tls_connect(ec, None, mtls=False))))
check("client that does not trust the router's CA", False,
      *open_session(with_tls(base("client", connect=[ep]), tls_connect(other, "sim"))))
check("client without root_ca_certificate (webpki roots)", False,
      *open_session(with_tls(base("client", connect=[ep]), {k: v for k, v in tls_connect(ec, "sim").items() if k != "root_ca_certificate"})))
check("plain tcp client on the TLS port", False, *open_session(base("client", connect=[f"tcp/127.0.0.1:{port}"])))
# 3. names: router cert SAN has 127.0.0.1, localhost, ::1
s = check("tls/localhost:<port> (SAN DNS localhost)", True,
          *open_session(with_tls(base("client", connect=[f"tls/localhost:{port}"]), tls_connect(ec, "sim"))))
s and s.close()
r.close()
# server cert without the right SAN: connect by a name not in the SAN -> name check fails; verify_name_on_connect=false skips it
r, ep = router(ec, host="127.0.0.2")  # 127.0.0.2 is loopback but not in the SAN
check("router cert lacks SAN 127.0.0.2, verify_name_on_connect=true", False,
      *open_session(with_tls(base("client", connect=[ep]), tls_connect(ec, "sim"))))
s = check("same, verify_name_on_connect=false", True,
          *open_session(with_tls(base("client", connect=[ep]), {**tls_connect(ec, "sim"), "verify_name_on_connect": False})))
s and s.close()
r.close()
# 4. router TLS without mTLS: any client that trusts the CA gets in (no client identity -> no cert_common_names for ACL)
r, ep = router(ec, mtls=False)
s = check("router enable_mtls=false, client without cert", True,
          *open_session(with_tls(base("client", connect=[ep]), tls_connect(ec, None, mtls=False))))
s and s.close()
r.close()

print(f"\n{results.count('PASS')} passed, {results.count('FAIL')} failed")
sys.exit(1 if "FAIL" in results else 0)
