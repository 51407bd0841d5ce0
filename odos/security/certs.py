"""``odos certs``: a private CA, the router's certificate and one client identity per service
and tool, plus a Zenoh config for each (mutual TLS; the certificate's CN is the identity the
router's ACL names). Pure file work with ``cryptography``; nothing here opens a session."""

from __future__ import annotations

import datetime
import ipaddress
import json
from pathlib import Path

from ..errors import OdosError
from .identities import IDENTITIES, acl

VALID_DAYS = 825  # the longest a TLS leaf certificate is accepted for by common clients


class CertError(OdosError):
    """The certificates cannot be made (the message says why)."""


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise CertError(
            "odos certs needs the cryptography package: pip install 'odos[secure]'"
        ) from None
    return x509, hashes, serialization, ec, NameOID, ExtendedKeyUsageOID


def _write_key(path: Path, key) -> None:
    _, _, serialization, _, _, _ = _crypto()
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    path.chmod(0o600)


def _sign(
    subject_cn: str, issuer_cert, issuer_key, sans=(), ca: bool = False, server: bool = False
):
    x509, hashes, _, ec, NameOID, Eku = _crypto()
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, subject_cn),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "odos"),
        ]
    )
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(issuer_cert.subject if issuer_cert is not None else name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS if not ca else 3650))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if not ca:
        builder = builder.add_extension(
            x509.ExtendedKeyUsage(
                [Eku.SERVER_AUTH, Eku.CLIENT_AUTH] if server else [Eku.CLIENT_AUTH]
            ),
            critical=False,
        )
    if sans:
        names = []
        for host in sans:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = builder.sign(issuer_key if issuer_key is not None else key, hashes.SHA256())
    return cert, key


def _write_cert(path: Path, cert) -> None:
    _, _, serialization, _, _, _ = _crypto()
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def client_config(directory: Path, identity: str) -> dict:
    """The Zenoh client config of one identity: TLS to the router with its own certificate."""
    d = directory.resolve()
    return {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(d / "ca.pem"),
                    "enable_mtls": True,
                    "connect_certificate": str(d / f"{identity}.pem"),
                    "connect_private_key": str(d / f"{identity}.key"),
                    "verify_name_on_connect": True,
                }
            }
        },
    }


def router_config(directory: Path, listen: str = "tls/127.0.0.1:7447") -> dict:
    """The router's config: TLS only, mutual TLS, the ACL with default deny."""
    d = directory.resolve()
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],  # plain TCP is refused on the secured router
                "tls": {
                    "listen_certificate": str(d / "router.pem"),
                    "listen_private_key": str(d / "router.key"),
                    "root_ca_certificate": str(d / "ca.pem"),
                    "enable_mtls": True,
                },
            }
        },
        "access_control": acl(),
    }


def make_certs(directory: str | Path, hosts: list[str] = (), force: bool = False) -> list[Path]:
    """Write ca.pem/key, router.pem/key (SAN: 127.0.0.1, localhost and ``hosts``), one
    <identity>.pem/key and <identity>.json5 per identity, and router.json5. Returns the files."""
    x509, *_ = _crypto()
    out = Path(directory)
    if (out / "ca.key").exists() and not force:
        raise CertError(
            f"{out}: already holds a CA (ca.key); pass --force to make a new one "
            f"(every identity must then be replaced)"
        )
    out.mkdir(parents=True, exist_ok=True)
    ca_cert, ca_key = _sign("odos CA", None, None, ca=True)
    written = []

    def save(stem: str, cert, key) -> None:
        _write_cert(out / f"{stem}.pem", cert)
        _write_key(out / f"{stem}.key", key)
        written.extend([out / f"{stem}.pem", out / f"{stem}.key"])

    save("ca", ca_cert, ca_key)
    sans = ["127.0.0.1", "localhost", *hosts]
    save("router", *_sign("router", ca_cert, ca_key, sans=sans, server=True))
    for identity in IDENTITIES:
        save(identity, *_sign(identity, ca_cert, ca_key))
        path = out / f"{identity}.json5"
        path.write_text(json.dumps(client_config(out, identity), indent=2) + "\n")
        written.append(path)
    path = out / "router.json5"
    path.write_text(json.dumps(router_config(out), indent=2) + "\n")
    written.append(path)
    return written
