"""`evplanner certs`: a small certificate authority for one deployment of the bus.

A CA, a router certificate (server and client use; its subject alternative names are the hosts
clients dial: loopback by default, more with `--host`), and one client certificate per service
of the dataflow table with common name `<service>.<run>`, the name Zenoh's access control matches
(`cert_common_names`), so one run's sim is not another run's. EC P-256 keys in PKCS#8 (rustls,
under Zenoh, takes it; `docs/research/zenoh-security/REPORT.md` has what else it takes), written
0600; nothing is ever overwritten, so re-running cannot invalidate a deployed CA by accident.
`users.txt` (0600) gives each service (and `client`) a user `<service>.<run>` with a random
password, for Zenoh's user/password authentication (`EVP_TLS_DIR`: `evplanner.bus.config`).
Built with `cryptography` (pyca), not by hand and not by shelling out to openssl.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from pathlib import Path

from evplanner.errors import ConfigError

CA_DAYS = 3650
LEAF_DAYS = 825
"""The longest a TLS server certificate may live for the browsers' rules (kept for habit's sake)."""
LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "evplanner"), x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _builder(subject, issuer, public_key, days: int):
    from cryptography import x509

    now = dt.datetime.now(dt.timezone.utc)
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(public_key)
            .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False))


def _usage(**on: bool):
    from cryptography import x509

    fields = ("digital_signature", "content_commitment", "key_encipherment", "data_encipherment", "key_agreement", "key_cert_sign",
              "crl_sign", "encipher_only", "decipher_only")
    return x509.KeyUsage(**{f: on.get(f, False) for f in fields})


def _san(hosts: list[str]):
    from cryptography import x509

    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def make_ca(cn: str = "evplanner-ca"):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    cert = (_builder(_name(cn), _name(cn), key.public_key(), CA_DAYS)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_usage(digital_signature=True, key_cert_sign=True, crl_sign=True), critical=True)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(ca_key, ca_cert, cn: str, hosts: list[str], server: bool):
    """A certificate signed by the CA: `server` for the router (it also dials other routers)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    eku = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
    cert = (_builder(_name(cn), ca_cert.subject, key.public_key(), LEAF_DAYS)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_usage(digital_signature=True), critical=True)
            .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False)
            .add_extension(_san(hosts), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _write(path: Path, data: bytes, private: bool, force: bool = False) -> None:
    """A new file, created with its mode (a key is never readable by others, not even briefly);
    with `force`, a new file renamed over the old one."""
    target = path.with_name(f".{path.name}.{os.getpid()}.tmp") if force else path
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if force:
        os.replace(target, path)


def make_certs(out_dir: str | Path, run_id: str, services: list[str], hosts: list[str] = (), force: bool = False) -> dict:
    """The CA, the router's and each service's key and certificate under `out_dir` (which must
    not hold any of them yet, unless `force`); returns the files written."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import NameOID

    from evplanner.bus.keys import check_run_id

    run_id = check_run_id(run_id)
    names = list(services)
    bad = [n for n in names if not n or not n.replace("_", "").replace("-", "").isalnum() or n in ("ca", "router")]
    if bad:
        raise ConfigError(f"bad service name(s) for a certificate: {', '.join(map(repr, bad))}")
    out = Path(out_dir)
    from evplanner.bus.config import USERS_FILE

    stems = ["ca", "router", *names]
    taken = [str(out / f"{s}{ext}") for s in stems for ext in (".pem", ".key") if (out / f"{s}{ext}").exists()]
    taken += [str(out / USERS_FILE)] if (out / USERS_FILE).exists() else []
    if taken and not force:
        raise ConfigError(f"{taken[0]} exists: pass --force to overwrite it (a deployed CA then no longer matches; or use another folder)")
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca_cert = make_ca()
    pairs = [("ca", ca_key, ca_cert), ("router", *make_leaf(ca_key, ca_cert, "router", [*LOOPBACK_HOSTS, *hosts], server=True))]
    pairs += [(n, *make_leaf(ca_key, ca_cert, f"{n}.{run_id}", [f"{n}.{run_id}"], server=False)) for n in names]
    files = {}
    for stem, key, cert in pairs:
        _write(out / f"{stem}.key", key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                     serialization.NoEncryption()), private=True, force=force)
        _write(out / f"{stem}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False, force=force)
        files[stem] = {"certificate": str(out / f"{stem}.pem"), "key": str(out / f"{stem}.key"),
                       "common_name": cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value}
    users = "".join(f"{n}.{run_id}:{secrets.token_urlsafe(24)}\n" for n in names)
    _write(out / USERS_FILE, users.encode(), private=True, force=force)
    return {"folder": str(out), "run_id": run_id, "router_hosts": [*LOOPBACK_HOSTS, *hosts], "files": files,
            "auth_file": str(out / USERS_FILE), "users": [f"{n}.{run_id}" for n in names]}
