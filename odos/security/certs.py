"""``odos certs``: a private CA, the router's certificate and one client identity per service
and tool, plus a Zenoh config for each (mutual TLS; the certificate's CN is the identity the
router's ACL names). Pure file work with ``cryptography``; nothing here opens a session.

Private keys never exist with a wider mode than 0600 (created so, in 0700 folders), and the
configs name their files relative to themselves, so a folder copied or mounted anywhere (a
container's /etc/odos/secure) works as made."""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from pathlib import Path

from schemas import validate_ns

from ..errors import OdosError
from .identities import IDENTITIES, PER_ROBOT, acl, grants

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


def _private_file(path: Path) -> int:
    """A new file only its owner may read, 0600 from its first byte: O_EXCL (never an existing
    file, never through a link an attacker planted), the mode given to open(2), which the umask
    can only narrow; an old file of the same name is removed first."""
    if path.is_symlink() or path.exists():
        path.unlink()
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)


def _write_key(path: Path, key) -> None:
    _, _, serialization, _, _, _ = _crypto()
    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = _private_file(path)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _private_folder(path: Path) -> None:
    """A folder only its owner may enter (0700), made so from the start."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    path.chmod(0o700)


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


def _tls_paths(tls: dict, base: Path, config_folder: Path) -> dict:
    """The TLS file names relative to the config's own folder: odos resolves them against it,
    so the folder works wherever it is mounted."""
    return {k: os.path.relpath(base / v, config_folder) for k, v in tls.items()}


def client_config(directory: Path, identity: str) -> dict:
    """The Zenoh client config of one identity (``robot1/operator``: in ``robot1/``): TLS to the
    router with its own certificate; paths relative to the config file."""
    where = (directory / identity).parent
    return {
        "mode": "client",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    **_tls_paths(
                        {
                            "root_ca_certificate": "ca.pem",
                            "connect_certificate": f"{identity}.pem",
                            "connect_private_key": f"{identity}.key",
                        },
                        directory,
                        where,
                    ),
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                }
            }
        },
    }


def router_config(
    directory: Path, listen: str = "tls/127.0.0.1:7447", robots=(), settings=None
) -> dict:
    """The router's config: TLS only, mutual TLS, the ACL with default deny."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],  # plain TCP is refused on the secured router
                "tls": {
                    "listen_certificate": "router.pem",
                    "listen_private_key": "router.key",
                    "root_ca_certificate": "ca.pem",
                    "enable_mtls": True,
                },
            }
        },
        "access_control": acl(_grants(robots, settings)),
    }


def _grants(robots, settings):
    try:
        return grants(robots, settings)
    except ValueError as exc:  # a key of the contract with no owner: no ACL can be made
        raise CertError(str(exc)) from None


def _load_ca(ca_dir: Path):
    x509, _, serialization, _, _, _ = _crypto()
    try:
        cert = x509.load_pem_x509_certificate((ca_dir / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((ca_dir / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise CertError(f"--ca {ca_dir}: no CA there (ca.pem and ca.key): {exc}") from None
    return cert, key


def make_certs(
    directory: str | Path,
    hosts: list[str] = (),
    force: bool = False,
    ca_dir: str | Path | None = None,
    robots: list[str] = (),
    settings=None,
) -> list[Path]:
    """Write the CA (ca.pem, and ca.key unless ``ca_dir`` holds the CA to issue from),
    router.pem/key (SAN: 127.0.0.1, localhost and ``hosts``), one <identity>.pem/key/json5 per
    identity (with ``robots``: monitor at the top, the rest in one folder per robot), and
    router.json5. Private keys are 0600 from their first byte, in 0700 folders. Returns the
    files."""
    _crypto()
    out = Path(directory)
    for robot in robots:
        try:
            validate_ns(robot)
        except ValueError as exc:
            raise CertError(f"--robots: {exc}") from None
    held = [p for p in ("ca.key", "router.key") if (out / p).exists()]
    if held and not force:
        raise CertError(
            f"{out}: already holds identities ({', '.join(held)}); pass --force to replace them "
            f"(every identity must then be replaced)"
        )
    _private_folder(out)
    written = []

    def save(stem: str, cert, key) -> None:
        _private_folder((out / stem).parent)
        _write_cert(out / f"{stem}.pem", cert)
        written.append(out / f"{stem}.pem")
        if key is not None:
            _write_key(out / f"{stem}.key", key)
            written.append(out / f"{stem}.key")

    if ca_dir is not None:
        ca_cert, ca_key = _load_ca(Path(ca_dir))
        save("ca", ca_cert, None)  # the CA's key stays where it is kept
        if (out / "ca.key").exists() and Path(ca_dir).resolve() != out.resolve():
            (out / "ca.key").unlink()
    else:
        ca_cert, ca_key = _sign("odos CA", None, None, ca=True)
        save("ca", ca_cert, ca_key)
    sans = ["127.0.0.1", "localhost", *hosts]
    save("router", *_sign("router", ca_cert, ca_key, sans=sans, server=True))
    identities = (
        ["monitor", *(f"{r}/{i}" for r in robots for i in PER_ROBOT)] if robots else IDENTITIES
    )
    for identity in identities:
        save(identity, *_sign(identity, ca_cert, ca_key))
        path = out / f"{identity}.json5"
        path.write_text(json.dumps(client_config(out, identity), indent=2) + "\n")
        written.append(path)
    path = out / "router.json5"
    path.write_text(
        json.dumps(router_config(out, robots=robots, settings=settings), indent=2) + "\n"
    )
    written.append(path)
    return written


#: the TLS files of a Zenoh config's transport/link/tls that hold a certificate or a key
CERTIFICATE_FILES = ("connect_certificate", "listen_certificate")
KEY_FILES = ("connect_private_key", "listen_private_key")


#: Each certificate key of a Zenoh config, with the private key it must match.
KEY_OF = {"connect_certificate": "connect_private_key", "listen_certificate": "listen_private_key"}


def check_tls_files(
    files: dict[str, str],
    config: str,
    now: datetime.datetime | None = None,
    ns: str | None = None,
) -> list[str]:
    """Checks, before Zenoh reads them, the TLS files a Zenoh ``config`` names (``files``:
    its transport/link/tls key -> the file): each exists; the certificate is valid now (not
    expired, not yet valid: a clock that is off), matches its private key and, for an identity
    ``odos certs`` made (``<identity>.json5``), is that identity's, of robot ``ns`` when it is
    a robot's (``--robots``), and signed by the config's CA. Raises CertError in one line
    naming the file (Zenoh said "Unable to connect" for all of them, and a service retried
    forever; another robot's identity connected, and the ACL hid everything from it).
    Returns warnings: a private key that others can read."""
    for key, path in files.items():
        if not os.path.isfile(path):
            raise CertError(f"{config}: transport/link/tls/{key}: no file {path}")
    modes = {files[k]: os.stat(files[k]).st_mode & 0o777 for k in KEY_FILES if k in files}
    warnings = [
        f"{key}: a private key that others can read (mode {mode:o}); chmod 600 {key}"
        for key, mode in modes.items()
        if mode & 0o077
    ]
    cert_key = next((k for k in CERTIFICATE_FILES if k in files), None)
    cert = files[cert_key] if cert_key else None
    try:
        from cryptography import x509
        from cryptography.x509.oid import NameOID
    except ImportError:  # odos's own certs need it; another's config is Zenoh's to check
        return warnings
    if cert is None:
        return warnings
    try:
        parsed = x509.load_pem_x509_certificate(Path(cert).read_bytes())
    except ValueError:
        raise CertError(f"{cert}: not a PEM certificate") from None
    now = now or datetime.datetime.now(datetime.UTC)
    if parsed.not_valid_after_utc < now:
        raise CertError(
            f"{cert}: the certificate expired on {parsed.not_valid_after_utc:%Y-%m-%d %H:%M} "
            f"UTC; make new ones with `odos certs DIR --force`"
        )
    if parsed.not_valid_before_utc > now:
        raise CertError(
            f"{cert}: the certificate is valid from {parsed.not_valid_before_utc:%Y-%m-%d %H:%M} "
            f"UTC, and this computer's clock says {now:%Y-%m-%d %H:%M} UTC: is the clock right?"
        )
    identity = Path(config).stem
    ours = identity in (*IDENTITIES, "router")  # else another's config: the rest is Zenoh's
    if ours:
        names = parsed.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        holder = str(names[0].value) if names else ""
        robot, _, holder_identity = holder.rpartition("/")
        if holder_identity != identity:
            raise CertError(f"{cert} is the certificate of {holder or 'nobody'}, not of {identity}")
        if robot and ns is not None and robot != ns:
            raise CertError(
                f"{cert} is the certificate of {holder}, not of {ns}/{identity} (ns {ns}): "
                f"another robot's identity, which the router's ACL lets see nothing of {ns}"
            )
    if (key_file := files.get(KEY_OF[cert_key])) is not None:
        _check_key_pair(parsed, cert, key_file)
    if ours and (ca_file := files.get("root_ca_certificate")) is not None:
        _check_issued_by(parsed, cert, ca_file)
    return warnings


def _check_key_pair(cert, cert_file: str, key_file: str) -> None:
    """The certificate's public key is the private key's (a certificate copied beside another
    identity's key failed every TLS handshake: "Unable to connect", retried forever)."""
    from cryptography.hazmat.primitives import serialization

    try:
        key = serialization.load_pem_private_key(Path(key_file).read_bytes(), password=None)
    except (ValueError, TypeError):
        raise CertError(f"{key_file}: not an unencrypted PEM private key") from None
    spki = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise CertError(f"{cert_file} does not match its private key {key_file}")


def _check_issued_by(cert, cert_file: str, ca_file: str) -> None:
    """The certificate is signed by one of the CAs of ``ca_file`` (a bundle, while a CA is
    rotated) or by an intermediate its own file carries after it (a user's PKI: Zenoh checks
    that chain); one of another `odos certs` folder is refused by every peer (retried
    forever)."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature

    try:
        cas = x509.load_pem_x509_certificates(Path(ca_file).read_bytes())
        chain = x509.load_pem_x509_certificates(Path(cert_file).read_bytes())[1:]
    except ValueError:
        raise CertError(f"{ca_file}: not a PEM certificate") from None
    if any(c.subject == cert.issuer for c in chain):
        return  # issued by an intermediate of the chain: Zenoh's to verify
    for ca in cas:
        try:
            cert.verify_directly_issued_by(ca)
            return
        except (ValueError, TypeError, InvalidSignature):
            continue
    raise CertError(
        f"{cert_file} is not signed by the CA {ca_file}: an identity of another "
        f"`odos certs` folder?"
    )
