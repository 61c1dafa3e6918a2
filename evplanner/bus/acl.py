"""Zenoh access control for one run: a router's `access_control` config, from who owns what.

Default deny. Each identity of the run (`<service>.<run>`: its certificate's common name and/or
its user, both required when both are on) may

- declare subscribers and liveliness subscribers, query and reply, and receive puts, all only
  under `evp/<run>/**` (a subscriber on `**` or `evp/**` is refused, so it gets nothing, not
  even its own run's data);
- declare its own liveliness token (`alive/<service>`) and queryables (`status/<service>`, and
  those `queryables` gives it, e.g. the pgnn's `pgnn/speed`) only: no service can pass for
  another in the flight client's watchdog, nor answer another's queries;
- put (and delete) only on the streams it owns: `owners` maps each service to its output
  streams (key suffixes such as `sim/state`), as the dataflow table says (the caller passes
  the mapping: this layer does not know the table). A service that owns nothing puts nothing.

An observer (the command-line tools' identity) may declare subscribers and liveliness
subscribers and ask who is alive, under `evp/<run>/**`, and receives what it subscribed to and
its replies: it queries no service, declares no token or queryable and puts nothing.

What Zenoh's access control does not say: a denied put or declaration is not an error for the
client, it is silently dropped by the router (only the router's TRACE log names it). It filters
per session, not per subscriber, and a session's own puts reach its own subscribers whatever the
router does. Cross-run queries (`evp/*/alive/*`, `Node.alive_runs`) find nothing.
docs/research/zenoh-security/REPORT.md has the experiments behind these rules.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from evplanner.bus.keys import run_prefix
from evplanner.errors import ConfigError

IN_RUN = ["declare_subscriber", "query", "reply", "liveliness_query", "declare_liveliness_subscriber"]
"""Allowed in both directions, inside the run only."""
LOOK = ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
"""What an observer may send, inside the run only (subscribe, ask who is alive); it receives
what it subscribed to and the replies (`REPLIES`), and sends nothing else."""
REPLIES = ["reply"]
ANNOUNCE = ["liveliness_token", "declare_queryable"]
"""Forwarded to anyone in the run; declared by a service only on its own keys."""
DATA = ["put", "delete"]


def principal(service: str, run_id: str) -> str:
    """The common name of a service's certificate and its user name: `<service>.<run>`."""
    return f"{service}.{run_id}"


def _subject(tag: str, name: str, run_id: str, cert_names: bool, usernames: bool) -> dict:
    subject = {"id": f"{tag}-{name}"}
    if cert_names:
        subject["cert_common_names"] = [principal(name, run_id)]
    if usernames:
        subject["usernames"] = [principal(name, run_id)]
    return subject


def run_acl(run_id: str, owners: Mapping[str, Iterable[str]], *, queryables: Mapping[str, Iterable[str]] | None = None,
            observers: Iterable[str] = (), cert_names: bool = True, usernames: bool = True) -> dict:
    """`access_control` for run `run_id`: `owners` maps each service of the run to the streams it
    may put on, `queryables` to the query keys (suffixes) it may answer besides its status.
    `observers`: identities that only look (subscribe and ask who is alive, inside the run): no
    put, query, token or queryable. `cert_names` / `usernames`: identify a service by its
    certificate's common name (mutual TLS) and/or its user (user/password), both when both (the
    fields are ANDed)."""
    if not cert_names and not usernames:
        raise ConfigError("access control needs certificates or users to tell the services apart")
    base = run_prefix(run_id)
    tag = f"evp-{run_id}"
    rules = [
        {"id": f"{tag}-use", "permission": "allow", "flows": ["ingress", "egress"], "messages": IN_RUN, "key_exprs": [f"{base}/**"]},
        {"id": f"{tag}-deliver", "permission": "allow", "flows": ["egress"], "messages": DATA + ANNOUNCE, "key_exprs": [f"{base}/**"]},
    ]
    subjects, policies = [], []
    for service, streams in owners.items():
        if not service or not service.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"bad service name for access control: {service!r}")
        bad = [s for s in streams if not s or any(c in s for c in "*$?#") or s.startswith("/") or s.endswith("/")]
        if bad:
            raise ConfigError(f"{service}: a stream to own must be one key suffix, not {bad[0]!r}")
        mine = [f"{tag}-use", f"{tag}-deliver", f"{tag}-{service}-announce"]
        answers = [f"status/{service}", *((queryables or {}).get(service, ()))]
        rules.append({"id": f"{tag}-{service}-announce", "permission": "allow", "flows": ["ingress"], "messages": ANNOUNCE,
                      "key_exprs": [f"{base}/alive/{service}", *(f"{base}/{q}" for q in answers)]})
        keys = sorted({f"{base}/{s}" for s in streams})
        if keys:  # Zenoh rejects an empty key_exprs
            rules.append({"id": f"{tag}-{service}-put", "permission": "allow", "flows": ["ingress"], "messages": DATA, "key_exprs": keys})
            mine.append(f"{tag}-{service}-put")
        subjects.append(_subject(tag, service, run_id, cert_names, usernames))
        policies.append({"id": f"{tag}-{service}", "rules": mine, "subjects": [f"{tag}-{service}"]})
    for name in observers:
        if name in owners or not name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"bad observer name for access control: {name!r}")
        subjects.append(_subject(tag, name, run_id, cert_names, usernames))
        policies.append({"id": f"{tag}-{name}", "rules": [f"{tag}-look", f"{tag}-answers", f"{tag}-observe"], "subjects": [f"{tag}-{name}"]})
    if observers:
        rules += [{"id": f"{tag}-look", "permission": "allow", "flows": ["ingress"], "messages": LOOK, "key_exprs": [f"{base}/**"]},
                  {"id": f"{tag}-answers", "permission": "allow", "flows": ["egress"], "messages": REPLIES, "key_exprs": [f"{base}/**"]},
                  # the run's data and liveliness tokens reach it; queryables are not announced to it (it never queries)
                  {"id": f"{tag}-observe", "permission": "allow", "flows": ["egress"], "messages": DATA + ["liveliness_token"], "key_exprs": [f"{base}/**"]}]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def merge_acls(*acls: dict) -> dict:
    """One router's access control for several runs (each from `run_acl`; their ids differ by run)."""
    out = {"enabled": True, "default_permission": "deny", "rules": [], "subjects": [], "policies": []}
    for a in acls:
        for k in ("rules", "subjects", "policies"):
            out[k] += a[k]
    return out
