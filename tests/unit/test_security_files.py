"""The files of a secured deployment (issue 20): private keys are 0600 from their first byte,
never reach the repository or the image, the CA can be kept elsewhere, and the ACL is derived
from the contract so no key can be forgotten. No Zenoh here: files and rules only."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, odos_cli

pytest.importorskip("cryptography")

from odos.security import make_certs  # noqa: E402


@pytest.fixture
def open_calls(monkeypatch):
    """Every os.open and every other way of creating a file, recorded."""
    calls: list[tuple[str, int, int]] = []
    real_open = os.open

    def recording_open(path, flags, mode=0o777, *args, **kwargs):
        calls.append((str(path), flags, mode))
        return real_open(path, flags, mode, *args, **kwargs)

    monkeypatch.setattr(os, "open", recording_open)
    for name in ("write_bytes", "write_text", "touch"):
        real = getattr(Path, name)

        def guarded(self, *args, real=real, **kwargs):
            assert self.suffix != ".key", f"{self} written through a umask-dependent path"
            return real(self, *args, **kwargs)

        monkeypatch.setattr(Path, name, guarded)
    return calls


@pytest.mark.parametrize("robots", [(), ("robot1", "robot2")])
def test_private_keys_are_0600_from_their_first_byte(tmp_path, open_calls, robots):
    """Under the loosest umask (0), every key is created by open(2) with O_CREAT|O_EXCL and
    mode 0600, so it never exists with a wider mode, not even for an instant; the folders are
    0700."""
    old = os.umask(0)
    try:
        written = make_certs(tmp_path / "certs", robots=list(robots))
    finally:
        os.umask(old)
    keys = [p for p in written if p.suffix == ".key"]
    assert len(keys) == 2 + (len(robots) * 6 + 1 if robots else 7)  # CA, router, identities
    created = {path: (flags, mode) for path, flags, mode in open_calls}
    for key in keys:
        flags, mode = created[str(key)]
        assert flags & os.O_CREAT and flags & os.O_EXCL, key
        assert mode == 0o600, (key, oct(mode))
        assert key.stat().st_mode & 0o777 == 0o600, key
    for folder in {p.parent for p in written}:
        assert folder.stat().st_mode & 0o777 == 0o700, folder


def test_a_replaced_key_is_a_new_file_never_the_old_wider_one(tmp_path):
    certs = tmp_path / "certs"
    make_certs(certs)
    old = certs / "router.key"
    old.chmod(0o644)
    before = old.read_bytes()
    link_target = tmp_path / "planted"
    (certs / "monitor.key").unlink()
    (certs / "monitor.key").symlink_to(link_target)  # a link planted where a key goes
    make_certs(certs, force=True)
    assert old.stat().st_mode & 0o777 == 0o600 and old.read_bytes() != before
    assert not link_target.exists() and not (certs / "monitor.key").is_symlink()


def test_identities_are_issued_from_a_ca_kept_elsewhere(tmp_path):
    from cryptography import x509

    ca, out = tmp_path / "ca", tmp_path / "robot"
    make_certs(ca)
    make_certs(out, ca_dir=ca)
    assert not (out / "ca.key").exists()
    assert (out / "ca.pem").read_bytes() == (ca / "ca.pem").read_bytes()
    root = x509.load_pem_x509_certificate((ca / "ca.pem").read_bytes())
    for identity in ("router", "localisation", "monitor", "ros2"):
        cert = x509.load_pem_x509_certificate((out / f"{identity}.pem").read_bytes())
        cert.verify_directly_issued_by(root)  # raises if another CA signed it
    proc = odos_cli("certs", str(tmp_path / "third"), "--ca", str(tmp_path / "nowhere"))
    assert proc.returncode == 2 and "--ca" in proc.stderr and "no CA there" in proc.stderr


def test_odos_certs_says_what_is_secret_and_where_ca_key_belongs(tmp_path):
    proc = odos_cli("certs", str(tmp_path / "c"), "--robots", "robot1,robot2")
    assert proc.returncode == 0, proc.stderr
    secret = re.search(r"^SECRET.*?: (.*)$", proc.stdout, re.M).group(1).split()
    made = {str(p.relative_to(tmp_path / "c")) for p in (tmp_path / "c").rglob("*.key")}
    assert set(secret) == made and "ca.key" in made and "robot2/encoder_bridge.key" in made
    assert "ca.key is the CA's private key: it belongs on no robot" in proc.stdout
    assert "/VelocityEncR" in proc.stdout and "share them" in proc.stdout
    again = odos_cli("certs", str(tmp_path / "c"))
    assert again.returncode == 2 and "--force" in again.stderr


# --- the repository and the image ---------------------------------------------------------


def readme_cert_folders() -> list[str]:
    """The folders the README's steps tell a user to make identities in."""
    text = (ROOT / "README.md").read_text() + (ROOT / "docker-compose.secure.yml").read_text()
    found = set(re.findall(r"^[#\s]*odos certs ([\w.~/<][\w./-]*)", text, re.M))
    assert found, "the README shows no `odos certs` step"
    return sorted(f for f in found if not f.startswith(("~", "/", "<")))


def made_by_readme_steps(tmp_path) -> list[str]:
    """Every file the README's `odos certs` steps create, as paths inside the checkout."""
    names = set()
    for made, robots in ((tmp_path / "fleet", []), (tmp_path / "robots", ["robot1"])):
        make_certs(made, robots=robots)
        names |= {str(p.relative_to(made)) for p in made.rglob("*") if p.is_file()}
    return [f"{folder}/{n}" for folder in readme_cert_folders() for n in sorted(names)]


def _docker_regex(pattern: str) -> str:
    """Go's filepath.Match with Docker's '**' (any number of folders, none included)."""
    out, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out, i = out + "(.*/)?", i + 3
        elif pattern.startswith("**", i):
            out, i = out + ".*", i + 2
        elif pattern[i] == "*":
            out, i = out + "[^/]*", i + 1
        elif pattern[i] == "?":
            out, i = out + "[^/]", i + 1
        else:
            out, i = out + re.escape(pattern[i]), i + 1
    return out + r"\Z"


def dockerignore_excludes(patterns: list[str], path: str) -> bool:
    """Docker's rule: patterns in order, the last match wins ('!' re-includes); a pattern
    matches a path or any folder above it; '**' spans folders."""
    excluded = False
    for raw in patterns:
        negate = raw.startswith("!")
        regex = _docker_regex(raw.lstrip("!").strip("/"))
        parts = path.split("/")
        if any(re.match(regex, "/".join(parts[:i])) for i in range(1, len(parts) + 1)):
            excluded = not negate
    return excluded


def dockerignore() -> list[str]:
    return [
        line.strip()
        for line in (ROOT / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]


def image_files(context_files: list[str], patterns: list[str]) -> list[str]:
    """The files the Dockerfile's COPY lines put into the image, from the build context."""
    sent = [f for f in context_files if not dockerignore_excludes(patterns, f)]
    copied = []
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if not line.startswith(("COPY ", "ADD ")):
            continue
        *sources, _dest = [a for a in shlex.split(line)[1:] if not a.startswith("--")]
        for src in sources:
            src = src.strip("/").removeprefix("./")
            copied += [f for f in sent if src in (".", f) or f.startswith(src + "/")]
    return copied


def test_no_private_key_reaches_the_image(tmp_path):
    context = [
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*")
        if p.is_file() and ".git" not in p.relative_to(ROOT).parts
    ]
    keys = [f for f in made_by_readme_steps(tmp_path) if f.endswith(".key")]
    assert "deploy/secure/ca.key" in keys
    # the check can fail: without the .dockerignore those keys would be copied (COPY deploy)
    assert set(keys) <= set(image_files(context + keys, []))
    image = image_files(context + keys, dockerignore())
    assert not [f for f in image if f.endswith(".key")], "a private key is in the image"
    on_disk = [ROOT / f for f in image if (ROOT / f).is_file()]
    assert not [p for p in on_disk if b"PRIVATE KEY" in p.read_bytes()]
    assert "deploy/odos.toml" in image and "odos/security/certs.py" in image  # a real list


def test_image_file_list_follows_docker_rules():
    assert dockerignore_excludes(["deploy/secure"], "deploy/secure/robot1/ros2.key")
    assert dockerignore_excludes(["**/*.key"], "a/b/c.key")
    assert dockerignore_excludes(["**/*.key"], "c.key")
    assert not dockerignore_excludes(["tests"], "odos/tests.py")
    assert not dockerignore_excludes(["*.key", "!keep.key"], "keep.key")


def test_git_ignores_every_key_the_readme_steps_make(tmp_path):
    keys = [f for f in made_by_readme_steps(tmp_path) if f.endswith(".key")]
    proc = subprocess.run(
        ["git", "check-ignore", "--no-index", "--verbose", "--non-matching", *keys],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if proc.returncode == 128:
        pytest.skip(f"no git checkout here: {proc.stderr.strip()}")
    not_ignored = [
        line.split("\t")[-1] for line in proc.stdout.splitlines() if line.startswith("::")
    ]
    assert not not_ignored, not_ignored


# --- the ACL follows the contract ---------------------------------------------------------


def test_every_key_of_the_contract_has_an_owner_in_the_acl(monkeypatch):
    import schemas
    from odos.security import identities

    identities.check_contract()  # as the contract is today

    class Wider(schemas.Keys):
        @property
        def battery(self) -> str:
            return f"{self.ns}/battery"

    monkeypatch.setattr(identities, "Keys", Wider)
    with pytest.raises(ValueError, match="no ACL owner for battery"):
        identities.grants()


def test_grants_per_robot_name_only_that_robots_keys():
    from odos.security import grants

    g = grants(["robot1", "robot2"])
    mine = g["robot2/encoder_bridge"]
    assert "robot2/wheels" in mine.publish and "robot2/cmd_vel" in mine.subscribe
    everything = [k for kind in mine.__dataclass_fields__ for k in getattr(mine, kind)]
    native = [k for k in everything if "::" not in k and "/" in k and not k.startswith("@")]
    assert native and not [k for k in native if "robot1" in k or k.startswith("*/")], native
    assert "robot1/localisation/set_pose" in g["robot1/operator"].ask
    assert "robot1/localisation/set_pose" not in g["robot2/operator"].ask


@pytest.mark.parametrize(
    "endpoint,exposed",
    [
        ("tcp/0.0.0.0:7447", True),
        ("tcp/[::]:7447", True),
        ("tcp/192.168.1.20:7447", True),
        ("udp/0.0.0.0:7447", True),
        ("tcp/robot.local:7447", True),
        ("tcp/127.0.0.1:7447", False),
        ("tcp/127.0.0.2:7447", False),
        ("tcp/[::1]:7447", False),
        ("tcp/localhost:7447", False),
        ("tls/0.0.0.0:7447", False),
    ],
)
def test_listening_beyond_loopback_without_tls_is_named(endpoint, exposed):
    from odos.runtime import exposure_warning

    warning = exposure_warning([endpoint])
    assert (warning is not None) == exposed
    if exposed:
        assert warning.count("\n") == 0 and endpoint in warning and "--secure" in warning


def test_a_bad_identity_file_is_one_line_naming_it_before_any_connection(tmp_path):
    """An outside tester's: an expired or missing certificate or key, or another identity's
    certificate, all said "cannot reach the Zenoh router ... Unable to connect", and a service
    retried it every second for good. Each is now one line naming the file, exit 2, before
    any session opens; a key others can read is one warning."""
    import datetime

    from cryptography import x509

    from odos.security import CertError, check_tls_files

    certs = tmp_path / "certs"
    make_certs(certs)
    files = {
        "root_ca_certificate": str(certs / "ca.pem"),
        "connect_certificate": str(certs / "monitor.pem"),
        "connect_private_key": str(certs / "monitor.key"),
    }
    config = str(certs / "monitor.json5")
    assert check_tls_files(files, config) == []
    pem = x509.load_pem_x509_certificate((certs / "monitor.pem").read_bytes())
    later = pem.not_valid_after_utc + datetime.timedelta(days=1)
    with pytest.raises(CertError, match=r"monitor.pem: the certificate expired on \d{4}-"):
        check_tls_files(files, config, now=later)
    earlier = pem.not_valid_before_utc - datetime.timedelta(days=1)
    with pytest.raises(CertError, match="is the clock right"):
        check_tls_files(files, config, now=earlier)
    (certs / "monitor.key").chmod(0o644)
    assert check_tls_files(files, config) == [
        f"{certs}/monitor.key: a private key that others can read (mode 644); "
        f"chmod 600 {certs}/monitor.key"
    ]
    (certs / "monitor.pem").write_bytes((certs / "tf_tree.pem").read_bytes())
    nodes = odos_cli("nodes", "--secure", str(certs), "--as", "monitor", "-e", "tls/127.0.0.1:9")
    assert nodes.returncode == 2
    assert nodes.stderr.splitlines()[-1] == (
        f"odos nodes: error: zenoh.config: {certs}/monitor.pem is the certificate of tf_tree, "
        f"not of monitor"
    )
    (certs / "tf_tree.key").unlink()
    service = subprocess.run(
        [sys.executable, "-m", "services.tf_tree", "--secure", str(certs), "-e", "tls/127.0.0.1:9"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert service.returncode == 2, service.stderr
    assert service.stderr.strip() == (
        f"python -m services.tf_tree: error: zenoh.config: {certs}/tf_tree.json5: "
        f"transport/link/tls/connect_private_key: no file {certs}/tf_tree.key"
    )


def test_the_robots_note_names_the_bridge_outputs_they_share_too():
    """An outside tester's: with --robots and a bridge, r2's localisation could publish /odom
    and /tf that r1's bridge forwards into r1's DDS, and the note named only the inputs."""
    import msgspec

    from odos.config import Settings
    from odos.security import shared_ros_names

    plain = Settings()
    bridge = msgspec.structs.replace(
        plain, ros2=msgspec.structs.replace(plain.ros2, format="bridge")
    )
    shared = shared_ros_names(["r1", "r2"], bridge)
    assert {"/odom", "/tf", "/tf_static", "/joint_states", "/VelocityEncR", "/cmd_vel"} <= set(
        shared
    )


def test_another_robots_identity_a_certificate_beside_another_key_or_another_ca_is_one_line(
    tmp_path,
):
    """An outside tester's: robot2's folder given to robot1's localisation connected and saw
    nothing (the ACL hid robot1 from it; no odom, no error, and the one-instance check never
    fired); a certificate copied beside another identity's key, or signed by another
    folder's CA, was "waiting for the router" for good. Each is now one line naming the
    files, before any session opens."""
    from odos.security import CertError, check_tls_files

    certs, other = tmp_path / "certs", tmp_path / "other"
    make_certs(certs, robots=["robot1", "robot2"])
    make_certs(other, robots=["robot1"])

    def files(folder, robot, identity, cert=None):
        return {
            "root_ca_certificate": str(folder / "ca.pem"),
            "connect_certificate": str(cert or folder / robot / f"{identity}.pem"),
            "connect_private_key": str(folder / robot / f"{identity}.key"),
        }

    config = str(certs / "robot2" / "localisation.json5")
    assert check_tls_files(files(certs, "robot2", "localisation"), config, ns="robot2") == []
    with pytest.raises(CertError) as exc:
        check_tls_files(files(certs, "robot2", "localisation"), config, ns="robot1")
    assert str(exc.value) == (
        f"{certs}/robot2/localisation.pem is the certificate of robot2/localisation, not of "
        f"robot1/localisation (ns robot1): another robot's identity, which the router's ACL "
        f"lets see nothing of robot1"
    )
    mixed = files(certs, "robot1", "localisation", cert=certs / "robot2" / "localisation.pem")
    config = str(certs / "robot1" / "localisation.json5")
    with pytest.raises(CertError) as exc:
        check_tls_files(mixed, config)
    assert str(exc.value) == (
        f"{certs}/robot2/localisation.pem does not match its private key "
        f"{certs}/robot1/localisation.key"
    )
    stranger = files(other, "robot1", "localisation")
    stranger["root_ca_certificate"] = str(certs / "ca.pem")
    with pytest.raises(CertError) as exc:
        check_tls_files(stranger, config, ns="robot1")
    assert str(exc.value) == (
        f"{other}/robot1/localisation.pem is not signed by the CA {certs}/ca.pem: an "
        f"identity of another `odos certs` folder?"
    )
    # through a service, before it opens a session: one line, exit 2
    service = subprocess.run(
        [sys.executable, "-m", "services.localisation", "--secure", str(certs / "robot2"),
         "--ns", "robot1", "-e", "tls/127.0.0.1:9"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert service.returncode == 2, service.stderr
    assert service.stderr.strip().endswith("lets see nothing of robot1"), service.stderr


def test_a_ca_bundle_and_a_users_intermediate_chain_pass_the_ca_check(tmp_path):
    """A reviewer's: the CA check read only the first certificate of root_ca_certificate (a
    bundle of the old and the new CA while one is rotated was refused) and refused a leaf of a
    user's intermediate CA carried in the certificate file (Zenoh accepts both)."""
    from cryptography.hazmat.primitives import serialization

    from odos.security import CertError, check_tls_files
    from odos.security.certs import _sign

    old, new = tmp_path / "old", tmp_path / "new"
    make_certs(old)
    make_certs(new)
    bundle = tmp_path / "bundle.pem"
    bundle.write_bytes((old / "ca.pem").read_bytes() + (new / "ca.pem").read_bytes())
    for folder in (old, new):
        files = {
            "root_ca_certificate": str(bundle),
            "connect_certificate": str(folder / "monitor.pem"),
            "connect_private_key": str(folder / "monitor.key"),
        }
        assert check_tls_files(files, str(folder / "monitor.json5")) == []
    pem = serialization.Encoding.PEM
    root, root_key = _sign("root", None, None, ca=True)
    middle, middle_key = _sign("intermediate", root, root_key, ca=True)
    leaf, leaf_key = _sign("localisation", middle, middle_key)
    (tmp_path / "root.pem").write_bytes(root.public_bytes(pem))
    (tmp_path / "chain.pem").write_bytes(leaf.public_bytes(pem) + middle.public_bytes(pem))
    (tmp_path / "leaf.key").write_bytes(
        leaf_key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    (tmp_path / "leaf.key").chmod(0o600)
    files = {
        "root_ca_certificate": str(tmp_path / "root.pem"),
        "connect_certificate": str(tmp_path / "chain.pem"),
        "connect_private_key": str(tmp_path / "leaf.key"),
    }
    assert check_tls_files(files, str(tmp_path / "localisation.json5")) == []
    (tmp_path / "chain.pem").write_bytes(leaf.public_bytes(pem))  # without its intermediate
    with pytest.raises(CertError, match="is not signed by the CA"):
        check_tls_files(files, str(tmp_path / "localisation.json5"))
