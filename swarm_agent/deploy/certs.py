"""Certificates of a secured team: one CA, a certificate per process, with ``cryptography``.

Common names (the router's access control matches them, see :mod:`swarm_agent.bus.security`)::

    robot-{i}.{team}       agent of robot i
    world-sim.{team}       the world-sim (or the robots' drivers' bridge)
    shape-server.{team}    the shape server
    operator.{team}        the operator's tools (swarm stop, swarm shape set)
    router.{team}          every router of the team (server and router-to-router links)

The router's name carries its team, like every other name, so that a CA shared by two
teams does not give one team's router any right on the other's keys (the access control
of team T grants ``router.T`` only). One folder holds one team's certificates:
:func:`check_one_team` refuses to mix them unless asked.

Every key is ECDSA P-256. Leaf certificates carry both the server and the client
extended key usage so that one file serves a listener and a connector; the router's
carries the DNS names and addresses clients dial (``verify_name_on_connect``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from swarm_agent.extras import require

require("cryptography", "deploy")  # one clear line where the [deploy] extra is missing
from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

from swarm_agent.bus import keys  # noqa: E402
from swarm_agent.bus.security import TlsFiles  # noqa: E402

__all__ = [
    "CA_CERT",
    "ROUTER_NAME",
    "check_one_team",
    "common_name",
    "make_ca",
    "make_leaf",
    "make_team_certs",
    "read_common_name",
    "roles",
]

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
ROUTER_NAME = "router"
_ROLES = ("world-sim", "shape-server", "operator")
#: Names the router's certificate is valid for by default (loopback, the compose services).
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "::1", "router", "operator-router")


def common_name(role: str, team: str, robot_id: int | None = None) -> str:
    """Certificate common name of a process: ``robot-3.lab``, ``operator.lab``, ``router.lab``."""
    keys.validate_team(team)
    if role == "robot":
        if robot_id is None:
            raise ValueError("a robot's common name needs its id")
        keys.robot_key(team, robot_id, "cmd")  # checks the id
        return f"robot-{robot_id}.{team}"
    if role == ROUTER_NAME:
        return f"{ROUTER_NAME}.{team}"
    if role not in _ROLES:
        raise ValueError(f"role must be robot, router or one of {_ROLES}, got {role!r}")
    return f"{role}.{team}"


def roles(team: str, robots: int) -> list[str]:
    """Common names of a whole team: robots 0..robots-1, world-sim, shape server, operator."""
    return [common_name("robot", team, i) for i in range(robots)] + [
        common_name(r, team) for r in _ROLES]


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _replace_file(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to a new file and rename it over ``path`` (atomic, never via a link).

    The new file is created next to ``path`` with ``mode`` (``mkstemp`` opens it 0600 and
    exclusively, so no other file is written through). ``os.replace`` renames onto the
    name itself: a symlink at ``path`` is replaced, its target is not touched, and an old
    file's looser mode does not survive. A reader sees the old file or the new, never half.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), mode)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    _replace_file(path, data, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    _replace_file(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def make_ca(cert_dir: Path, *, name: str = "nsb-swarm CA", days: int = 3650) -> tuple[Path, Path]:
    """Create ``ca.pem`` and ``ca.key`` (mode 600) in ``cert_dir``; return their paths."""
    d = Path(cert_dir)
    d.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = _now()
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(d / CA_KEY, key)
    _write_cert(d / CA_CERT, cert)
    return d / CA_CERT, d / CA_KEY


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def make_leaf(cert_dir: Path, cn: str, *, hosts: Iterable[str] = (), days: int = 365,
              file_name: str | None = None) -> TlsFiles:
    """Sign a certificate with common name ``cn`` by the CA in ``cert_dir``.

    Parameters
    ----------
    cert_dir : Path
        Holds ``ca.pem`` and ``ca.key``; the new ``{file_name}.pem`` and ``.key`` go there.
    cn : str
        Common name (what the router's access control matches).
    hosts : iterable of str
        DNS names or IP addresses for the subject alternative names (a router's); the CN
        is always one of them.
    days : int
        Validity.
    file_name : str, optional
        Base name of the files (default: ``cn``).

    Returns
    -------
    TlsFiles
        The CA, the certificate and its key.
    """
    d = Path(cert_dir)
    ca_key = serialization.load_pem_private_key((d / CA_KEY).read_bytes(), password=None)
    ca_cert = x509.load_pem_x509_certificate((d / CA_CERT).read_bytes())
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise ValueError(f"{d / CA_KEY} is not an EC key")
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    names = list(dict.fromkeys([cn, *hosts]))
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False, crl_sign=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName(_san(names)), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    base = file_name or cn
    files = TlsFiles.in_dir(d, base)
    _write_key(files.key, key)
    _write_cert(files.cert, cert)
    return files


def read_common_name(cert_file: Path) -> str:
    """Common name of the certificate in ``cert_file``."""
    cert = x509.load_pem_x509_certificate(Path(cert_file).read_bytes())
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not attrs:
        raise ValueError(f"{cert_file} has no common name")
    return str(attrs[0].value)


def _team_of(cn: str) -> str | None:
    """Team part of a leaf's common name (``robot-3.lab`` -> ``lab``); None without one."""
    return cn.rsplit(".", 1)[1] if "." in cn else None


def check_one_team(cert_dir: Path, team: str) -> None:
    """Raise if ``cert_dir`` holds another team's certificates than ``team``'s.

    Every leaf certificate (``*.pem`` but ``ca.pem``) is read; a name of the old form
    without a team (``router``) counts as another team's, since it is valid for any team.

    Raises
    ------
    ValueError
        Naming the other teams found and the flag that allows the mix.
    """
    d = Path(cert_dir)
    if not d.is_dir():
        return
    others: set[str] = set()
    for pem in sorted(d.glob("*.pem")):
        if pem.name == CA_CERT or pem.is_symlink():
            continue
        try:
            cn = read_common_name(pem)
        except (ValueError, OSError):
            continue  # not a certificate of ours
        owner = _team_of(cn)
        if owner != team:
            others.add(owner if owner is not None else f"{cn!r} (no team)")
    if others:
        raise ValueError(f"{d} holds certificates of another team ({', '.join(sorted(others))}),"
                         f" not {team!r}; use one folder per team, or --mix-teams to allow it")


def make_team_certs(cert_dir: Path, *, team: str, robots: int,
                    router_hosts: Iterable[str] = DEFAULT_ROUTER_HOSTS,
                    days: int = 365, overwrite: bool = False,
                    mix_teams: bool = False) -> dict[str, TlsFiles]:
    """Create a CA (unless ``cert_dir`` has one) and every certificate of a team.

    Returns
    -------
    dict
        Common name -> files, ``router.{team}`` included.

    Raises
    ------
    FileExistsError
        If a certificate to create exists and ``overwrite`` is false.
    ValueError
        If ``cert_dir`` holds another team's certificates and ``mix_teams`` is false.
    """
    if not 1 <= robots <= keys.MAX_ROBOT_ID + 1:
        raise ValueError(f"robots must be in [1, {keys.MAX_ROBOT_ID + 1}], got {robots}")
    d = Path(cert_dir)
    if not mix_teams:
        check_one_team(d, team)
    if not (d / CA_CERT).is_file() or not (d / CA_KEY).is_file():
        make_ca(d)
    router = common_name(ROUTER_NAME, team)
    names = [router, *roles(team, robots)]
    if not overwrite:
        clash = [n for n in names if (d / f"{n}.pem").exists()]
        if clash:
            raise FileExistsError(f"certificates exist already in {d}: {', '.join(clash[:5])}"
                                  f"{' ...' if len(clash) > 5 else ''} (use --overwrite)")
    out = {}
    for n in names:
        out[n] = make_leaf(d, n, hosts=router_hosts if n == router else (), days=days)
    return out
