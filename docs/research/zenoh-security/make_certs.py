"""Make a small CA, a router cert (SAN 127.0.0.1, localhost, ::1) and per-service client certs (PEM).

usage: make_certs.py OUTDIR [--key ec|rsa] [--key-format pkcs8|traditional] [--services sim,planner,...]
             [--ca-name NAME]

Files: OUTDIR/ca.pem, ca.key, router.pem, router.key, <svc>.pem, <svc>.key.
The client cert's subject CN is the service name (Zenoh ACL `cert_common_names` matches it).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID


def new_key(kind: str):
    if kind == "ec":
        return ec.generate_private_key(ec.SECP256R1())
    return rsa.generate_private_key(public_exponent=65537, key_size=2048)


def write_key(path: Path, key, fmt: str) -> None:
    enc = serialization.PrivateFormat.PKCS8 if fmt == "pkcs8" else serialization.PrivateFormat.TraditionalOpenSSL
    data = key.private_bytes(serialization.Encoding.PEM, enc, serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "evplanner"), x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_ca(kind: str, cn: str, days: int = 3650):
    key = new_key(kind)
    now = dt.datetime.now(dt.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                key_encipherment=False, data_encipherment=False, key_agreement=False,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_leaf(kind: str, ca_key, ca_cert, cn: str, *, server: bool, sans: list[str] | None = None, days: int = 825):
    key = new_key(kind)
    now = dt.datetime.now(dt.timezone.utc)
    eku = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
    b = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, key_encipherment=(kind == "rsa"), content_commitment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False
        )
    )
    names: list[x509.GeneralName] = []
    for s in sans or []:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(s)))
        except ValueError:
            names.append(x509.DNSName(s))
    if not server:
        # rustls/webpki ignore the CN; a DNS SAN equal to the service name is harmless and explicit.
        names.append(x509.DNSName(cn))
    if names:
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return key, b.sign(ca_key, hashes.SHA256())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("outdir")
    ap.add_argument("--key", choices=["ec", "rsa"], default="ec")
    ap.add_argument("--key-format", choices=["pkcs8", "traditional"], default="pkcs8")
    ap.add_argument("--services", default="sim,planner,recorder")
    ap.add_argument("--ca-name", default="evplanner-ca")
    a = ap.parse_args()
    out = Path(a.outdir)
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca_cert = make_ca(a.key, a.ca_name)
    write_key(out / "ca.key", ca_key, a.key_format)
    write_cert(out / "ca.pem", ca_cert)
    k, c = make_leaf(a.key, ca_key, ca_cert, "router", server=True, sans=["127.0.0.1", "localhost", "::1"])
    write_key(out / "router.key", k, a.key_format)
    write_cert(out / "router.pem", c)
    for svc in [s for s in a.services.split(",") if s]:
        k, c = make_leaf(a.key, ca_key, ca_cert, svc, server=False)
        write_key(out / f"{svc}.key", k, a.key_format)
        write_cert(out / f"{svc}.pem", c)
    print(f"wrote CA + router + {a.services} ({a.key}, {a.key_format}) to {out}")


if __name__ == "__main__":
    main()
