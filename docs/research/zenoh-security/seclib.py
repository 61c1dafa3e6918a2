"""Config builders for a secured Zenoh 1.10 router/client (TLS, mTLS, usrpwd, ACL), as plain dicts."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import zenoh

HERE = Path(__file__).resolve().parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def base(mode: str, *, listen=(), connect=(), connect_timeout_ms: int = 3000) -> dict:
    d = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"shared_memory": {"enabled": False}},
    }
    if mode == "client":
        d["connect"]["timeout_ms"] = connect_timeout_ms
    return d


def tls_listen(certs: Path, *, mtls: bool = True) -> dict:
    """transport.link.tls for the router (listening side)."""
    return {
        "root_ca_certificate": str(certs / "ca.pem"),  # used to verify client certs (mTLS)
        "listen_private_key": str(certs / "router.key"),
        "listen_certificate": str(certs / "router.pem"),
        "enable_mtls": mtls,
        "verify_name_on_connect": True,
    }


def tls_connect(certs: Path, name: str | None, *, mtls: bool = True) -> dict:
    """transport.link.tls for a client (connecting side); `name` = service cert to present."""
    d = {
        "root_ca_certificate": str(certs / "ca.pem"),  # used to verify the router cert
        "enable_mtls": mtls,
        "verify_name_on_connect": True,
    }
    if mtls and name:
        d["connect_private_key"] = str(certs / f"{name}.key")
        d["connect_certificate"] = str(certs / f"{name}.pem")
    return d


def with_tls(d: dict, tls: dict) -> dict:
    d["transport"].setdefault("link", {})["tls"] = tls
    return d


def with_usrpwd(d: dict, *, user=None, password=None, dictionary_file=None) -> dict:
    u = {}
    if user is not None:
        u["user"] = user
    if password is not None:
        u["password"] = password
    if dictionary_file is not None:
        u["dictionary_file"] = str(dictionary_file)
    d["transport"]["auth"] = {"usrpwd": u}
    return d


def to_config(d: dict) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(d))


def open_session(d: dict):
    """(session, None) or (None, 'ExceptionType: message', seconds taken)."""
    t0 = time.monotonic()
    try:
        return zenoh.open(to_config(d)), None, time.monotonic() - t0
    except Exception as e:  # noqa: BLE001 - we report the type
        return None, f"{type(e).__name__}: {str(e).splitlines()[0][:300]}", time.monotonic() - t0


def roundtrip_ok(pub_s, sub_s, key: str, payload: bytes = b"hello", wait_s: float = 2.0, sub_key: str | None = None) -> bool:
    """Does a put by pub_s on key reach a subscriber of sub_s (on sub_key or key)?"""
    got = []
    sub = sub_s.declare_subscriber(sub_key or key, lambda s: got.append(bytes(s.payload.to_bytes())))
    try:
        time.sleep(0.3)  # declaration propagation through the router
        pub_s.put(key, payload)
        t_end = time.monotonic() + wait_s
        while not got and time.monotonic() < t_end:
            time.sleep(0.02)
        return bool(got) and got[0] == payload
    finally:
        sub.undeclare()


ALL_BUT_DATA = [
    "declare_subscriber", "declare_queryable", "query", "reply",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]


def run_acl(run: str, owners: dict[str, list[str]], *, by: str = "cert_common_names") -> dict:
    """access_control for one run: every role may subscribe/query/liveliness under evp/<run>/**,
    receive data under it, and put/delete only on the streams it owns (`owners`: role -> key suffixes,
    e.g. {"sim": ["sim/**"]}). Default deny: nothing else, no key outside evp/<run>/**.
    `by`: subject field to identify roles ("cert_common_names" for mTLS CN, "usernames" for usrpwd)."""
    base_key = f"evp/{run}"
    rules = [
        {"id": f"{run}-use", "messages": ALL_BUT_DATA, "flows": ["ingress", "egress"],
         "permission": "allow", "key_exprs": [f"{base_key}/**"]},
        {"id": f"{run}-deliver", "messages": ["put", "delete"], "flows": ["egress"],
         "permission": "allow", "key_exprs": [f"{base_key}/**"]},
    ]
    subjects, policies = [], []
    for role, streams in owners.items():
        mine = [f"{run}-use", f"{run}-deliver"]
        if streams:  # an empty key_exprs list is rejected by Zenoh
            rules.append({"id": f"{run}-{role}-write", "messages": ["put", "delete"], "flows": ["ingress"],
                          "permission": "allow", "key_exprs": [f"{base_key}/{s}" for s in streams]})
            mine.append(f"{run}-{role}-write")
        subjects.append({"id": f"{run}-{role}", by: [role]})
        policies.append({"id": f"{run}-{role}", "rules": mine, "subjects": [f"{run}-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def merge_acl(*acls: dict) -> dict:
    out = {"enabled": True, "default_permission": "deny", "rules": [], "subjects": [], "policies": []}
    for a in acls:
        for k in ("rules", "subjects", "policies"):
            out[k] += a[k]
    return out
