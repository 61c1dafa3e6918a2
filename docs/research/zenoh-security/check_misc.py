"""Odds and ends: insert_json5 subtrees, *_base64 keys, protocols whitelist, auth asymmetry, loopback guard."""

from __future__ import annotations

import base64
import ipaddress
import json
import sys

import zenoh

from seclib import HERE, base, free_port, open_session, roundtrip_ok, tls_connect, tls_listen, to_config, with_tls, with_usrpwd

zenoh.init_log_from_env_or("error")
ec = HERE / "certs" / "ec"
DICT = HERE / "run" / "users.txt"
results = []


def check(name, cond, extra=""):
    results.append("PASS" if cond else "FAIL")
    print(f"{'PASS' if cond else 'FAIL'} {name}{': ' + extra if extra else ''}")


# 1. the project's style: zenoh.Config() + insert_json5 per subtree
ep = f"tls/127.0.0.1:{free_port()}"
c = zenoh.Config()
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", json.dumps([ep]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/link/tls", json.dumps(tls_listen(ec)))
c.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": str(DICT)}))
c.insert_json5("access_control", json.dumps({"enabled": True, "default_permission": "allow", "rules": [], "subjects": [], "policies": []}))
r = zenoh.open(c)
cc = zenoh.Config()
cc.insert_json5("mode", '"client"')
cc.insert_json5("connect/endpoints", json.dumps([ep]))
cc.insert_json5("connect/timeout_ms", "3000")
cc.insert_json5("transport/link/tls", json.dumps(tls_connect(ec, "sim")))
cc.insert_json5("transport/auth/usrpwd", json.dumps({"user": "sim", "password": "sim-secret"}))
s = zenoh.open(cc)
check("insert_json5('transport/link/tls' | 'transport/auth/usrpwd' | 'access_control', json.dumps(dict))", roundtrip_ok(s, s, "evp/demo/x"))
s.close(); r.close()

# 2. *_base64 keys: base64 of the PEM file's bytes (no files needed at run time)
b64 = lambda p: base64.b64encode(p.read_bytes()).decode()  # noqa: E731
ep = f"tls/127.0.0.1:{free_port()}"
rtls = {"root_ca_certificate_base64": b64(ec / "ca.pem"), "listen_private_key_base64": b64(ec / "router.key"),
        "listen_certificate_base64": b64(ec / "router.pem"), "enable_mtls": True}
r, err, _ = open_session(with_tls(base("router", listen=[ep]), rtls))
ctls = {"root_ca_certificate_base64": b64(ec / "ca.pem"), "connect_private_key_base64": b64(ec / "sim.key"),
        "connect_certificate_base64": b64(ec / "sim.pem"), "enable_mtls": True}
s, err2, _ = open_session(with_tls(base("client", connect=[ep]), ctls))
check("*_base64 keys (router and client)", r is not None and s is not None, err or err2 or "")
s and s.close()
_, err, _ = open_session(with_tls(base("client", connect=[ep]), {**ctls, "root_ca_certificate": str(ec / "ca.pem")}))
check("both root_ca_certificate and _base64 -> error", err is not None, err or "")
r and r.close()

# 3. transport.link.protocols whitelist: router that speaks tls only
d = base("router", listen=[f"tls/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"])
d["transport"]["link"] = {"protocols": ["tls"], "tls": tls_listen(ec)}
r, err, _ = open_session(d)
check("protocols ['tls'] + a tcp listen endpoint -> open fails", r is None, err or "opened!")
r and r.close()

# 4. auth asymmetry: a client with credentials on a router without usrpwd still connects
ep = f"tcp/127.0.0.1:{free_port()}"
r, _, _ = open_session(base("router", listen=[ep]))
s, err, _ = open_session(with_usrpwd(base("client", connect=[ep]), user="sim", password="sim-secret"))
check("client with usrpwd -> router without auth: REFUSED (both sides must have usrpwd)", s is None, err or "")
s and s.close(); r.close()


# 5. the guard: non-loopback listen needs TLS + auth unless --insecure (pure Python, no Zenoh)
def insecure_endpoints(endpoints: list[str], tls: dict | None, usrpwd: dict | None) -> list[str]:
    bad = []
    for e in endpoints:
        proto, _, rest = e.partition("/")
        host = rest.split("#")[0].split("?")[0].rsplit(":", 1)[0].strip("[]")
        if proto in ("unixsock-stream", "unixpipe"):
            continue
        try:
            loop = host == "localhost" or ipaddress.ip_address(host).is_loopback
        except ValueError:
            loop = False  # a DNS name or 0.0.0.0/[::] (is_loopback is False for unspecified)
        secured = proto in ("tls", "quic") and bool(usrpwd and usrpwd.get("dictionary_file"))
        if not loop and not secured:
            bad.append(e)
    return bad


check("guard", insecure_endpoints(["tcp/127.0.0.1:7447", "tls/[::1]:7448"], None, None) == []
      and insecure_endpoints(["tcp/0.0.0.0:7447"], None, None) == ["tcp/0.0.0.0:7447"]
      and insecure_endpoints(["tls/0.0.0.0:7447"], tls_listen(ec), None) == ["tls/0.0.0.0:7447"]
      and insecure_endpoints(["tls/0.0.0.0:7447"], tls_listen(ec), {"dictionary_file": "x"}) == [])

print(f"\n{results.count('PASS')} passed, {results.count('FAIL')} failed")
sys.exit(1 if "FAIL" in results else 0)
