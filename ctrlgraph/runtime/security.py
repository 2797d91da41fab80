"""A team's certificates and Zenoh configs: mutual TLS plus access control (docs/security.md).

``ctrlgraph secure init`` (:func:`init_team`) makes a team certificate authority and, for every
*principal* -- each robot, each named observer and (unless left out) the simulated world --
an EC P-256 key (mode 0600), a certificate signed by the team CA whose common name says the
principal's role and name (``robot:<id>``, ``observer:<name>``, ``world:world``), and a
complete Zenoh JSON5 config: TLS only, mutual authentication against the team CA, this
principal's certificate and key, multicast scouting off, and the team's access-control rules.
The configs carry no endpoints: the command line inserts them (``--listen``/``--connect``).

The rules (:func:`access_control`) are the same in every principal's file. Every node enforces
them on what it receives from and sends to each remote principal, identified by its
certificate's common name:

- every member may subscribe to, query and watch the liveliness of everything of the team, and
  is sent everything of the team;
- robot ``<id>`` may put (and delete) only on ``ctrlgraph/<team>/robot/<id>/**`` and its own
  control-graph key, declare queryables and reply only there, and declare only the liveliness
  tokens ``alive/robot/<id>`` and ``alive/coordinator/<id>``;
- the world may put only on ``ctrlgraph/<team>/robot/*/detections`` (it plays every robot's
  perception: a simulator credential, never deployed on real robots);
- an observer puts nothing and declares nothing but subscriptions and queries;
- anything else -- a CA-signed certificate with a name the rules do not list, another key
  space -- is denied (``default_permission: deny``).

Zenoh 1.10's access control matches a subject by its exact common name and its rules name
static key expressions (there is no per-connection template), so every node must list every
principal: :func:`add_robot` admits an id reserved at ``init`` (``--reserve``) without touching
any other file, and any other id only by rewriting the other principals' configs (their keys
and certificates stay as they are).

Relative paths in the generated configs are file names in the same directory;
:class:`~ctrlgraph.runtime.zenoh_transport.ZenohOptions` resolves ``transport/link/tls`` paths
against the config file's directory.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol import keys

__all__ = [
    "CA_CERT",
    "CA_KEY",
    "MANIFEST",
    "Principal",
    "SecureTeam",
    "SecurityError",
    "access_control",
    "add_robot",
    "init_team",
    "issue_certificate",
    "load_team",
    "make_ca",
    "principal_config",
]

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
MANIFEST = "team.json"
RESERVED_NAMES = frozenset({"ca", "team"})
DEFAULT_DAYS = 825
ROLES = ("robot", "observer", "world")
WORLD = "world"

# Every kind of message Zenoh's access control knows (zenoh 1.10).
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
READ_MESSAGES = ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query")


class SecurityError(Exception):
    """A team directory cannot be made or changed; ``str(error)`` is one line for the user."""


@dataclass(frozen=True)
class Principal:
    """Whoever holds one certificate: a robot, an observer or the simulated world."""

    role: str  # "robot" | "observer" | "world"
    name: str  # the robot id, the observer's name, or "world"; also the files' stem

    @property
    def common_name(self) -> str:
        """The certificate's common name, as the access-control subjects name it."""
        return f"{self.role}:{self.name}"


@dataclass(frozen=True)
class SecureTeam:
    """A team directory's manifest (``team.json``): who is admitted, and who holds files."""

    team: str
    robots: tuple[str, ...]
    observers: tuple[str, ...]
    world: bool
    reserved: tuple[str, ...] = ()  # robot ids in the rules that have no certificate yet
    # where the manifest was read (load_team), so that missing_principals checks the files too
    directory: Path | None = field(default=None, compare=False, repr=False)

    def principals(self) -> list[Principal]:
        """Every principal that holds files, in a stable order."""
        found = [Principal("robot", r) for r in self.robots]
        found += [Principal("observer", o) for o in self.observers]
        if self.world:
            found.append(Principal("world", WORLD))
        return found

    def admitted(self) -> list[Principal]:
        """Every principal the rules name (reserved robot ids included), in a canonical order.

        The order does not depend on when a robot was admitted, so an id admitted from the
        reservations gives exactly the rules the others already carry.
        """
        found = self.principals() + [Principal("robot", r) for r in self.reserved]
        return sorted(found, key=lambda p: (ROLES.index(p.role), p.name))

    def to_json(self) -> dict[str, Any]:
        """The manifest's content."""
        return {
            "team": self.team,
            "robots": list(self.robots),
            "observers": list(self.observers),
            "world": self.world,
            "reserved": list(self.reserved),
        }


# -- certificates ------------------------------------------------------------------------------


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def make_ca(team: str, *, days: int = 3650) -> tuple[Any, Any]:
    """A new team CA: ``(private_key, certificate)`` (EC P-256, self-signed)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"ctrlgraph team {team} CA")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def issue_certificate(
    ca_key: Any,
    ca_cert: Any,
    common_name: str,
    *,
    hosts: Sequence[str] = ("localhost", "127.0.0.1"),
    not_before: datetime.datetime | None = None,
    not_after: datetime.datetime | None = None,
    days: int = DEFAULT_DAYS,
) -> tuple[Any, Any]:
    """A new key and a certificate for ``common_name`` signed by the CA (client and server)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    start = not_before if not_before is not None else _now() - datetime.timedelta(minutes=5)
    end = not_after if not_after is not None else start + datetime.timedelta(days=days)
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def _key_pem(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    data: bytes = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return data


def _cert_pem(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    data: bytes = cert.public_bytes(serialization.Encoding.PEM)
    return data


def _write(path: Path, data: bytes, mode: int, *, clear: int = 0o777) -> None:
    """Write ``data`` to ``path``, its permission bits under ``clear`` set as in ``mode``.

    The others are what the umask left of ``mode`` (or an existing file had).
    """
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as file:
        now = stat.S_IMODE(os.fstat(fd).st_mode)
        os.fchmod(fd, (now & ~clear) | (mode & clear))
        file.write(data)


def write_private(path: Path, data: bytes) -> None:
    """Write a secret: created with mode 0600 (never readable by others, even for a moment)."""
    _write(path, data, 0o600)


def write_public(path: Path, data: bytes) -> None:
    """Write a file others may read but never change: at most 0644 (a stricter umask stays).

    A certificate or config others could write would let anyone on the machine swap in another
    CA or switch the access control off.
    """
    _write(path, data, 0o644, clear=0o022)


def write_key_and_cert(directory: Path, stem: str, key: Any, cert: Any) -> None:
    """``<stem>.key`` (0600) and ``<stem>.pem`` (0644) in ``directory``."""
    write_private(directory / f"{stem}.key", _key_pem(key))
    write_public(directory / f"{stem}.pem", _cert_pem(cert))


# -- access control and configs ----------------------------------------------------------------


def _control_graph_key(team: str, candidate_id: str) -> str:
    """The key candidate ``candidate_id`` announces on: its own, so the rules can tell them apart.

    Followers take a graph only from the key of the coordinator it names, and only while that
    coordinator is elected (docs/protocol.md); the rules let a robot put only on its own.
    """
    return keys.control_graph_key(team, candidate_id)


def access_control(team: SecureTeam) -> dict[str, Any]:
    """The ``access_control`` section that every principal's config carries (see module doc)."""
    name = team.team
    everything = keys.team_wildcard(name)
    admitted = team.admitted()
    rules: list[dict[str, Any]] = [
        {
            "id": "read",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": list(READ_MESSAGES),
            "key_exprs": [everything],
        },
        {
            "id": "receive",
            "permission": "allow",
            "flows": ["egress"],
            "messages": list(ALL_MESSAGES),
            "key_exprs": [everything],
        },
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "members", "cert_common_names": [p.common_name for p in admitted]}
    ]
    policies: list[dict[str, Any]] = [
        {"id": "members", "rules": ["read", "receive"], "subjects": ["members"]}
    ]
    for principal in admitted:
        cn = principal.common_name
        own: list[str] = []
        if principal.role == "robot":
            rid = principal.name
            rules.append(
                {
                    "id": f"speak {cn}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put", "delete", "declare_queryable", "reply"],
                    "key_exprs": [
                        f"{keys.PREFIX}/{name}/robot/{rid}/**",
                        _control_graph_key(name, rid),
                    ],
                }
            )
            rules.append(
                {
                    "id": f"alive {cn}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["liveliness_token"],
                    "key_exprs": [
                        keys.alive_robot_key(name, rid),
                        keys.alive_coordinator_key(name, rid),
                    ],
                }
            )
            own = [f"speak {cn}", f"alive {cn}"]
        elif principal.role == "world":
            rules.append(
                {
                    "id": f"speak {cn}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": [keys.robot_wildcard(name, "detections")],
                }
            )
            own = [f"speak {cn}"]
        if own:
            subjects.append({"id": cn, "cert_common_names": [cn]})
            policies.append({"id": cn, "rules": own, "subjects": [cn]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def principal_config(team: SecureTeam, principal: Principal, *, acl: Any = None) -> dict[str, Any]:
    """The complete Zenoh config of ``principal`` (no endpoints; paths relative to its dir).

    ``acl`` replaces the ``access_control`` section (default: :func:`access_control`).
    """
    stem = principal.name
    return {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": CA_CERT,
                    "listen_certificate": f"{stem}.pem",
                    "listen_private_key": f"{stem}.key",
                    "connect_certificate": f"{stem}.pem",
                    "connect_private_key": f"{stem}.key",
                    "enable_mtls": True,
                    # Identity is the mutual certificate and its common name (the rules);
                    # peers learnt by gossip are dialled by address, not by a known host name.
                    "verify_name_on_connect": False,
                    "close_link_on_expiration": True,
                },
            }
        },
        "access_control": access_control(team) if acl is None else acl,
    }


class _Rules:
    """The ``access_control`` section, encoded once for every principal's file.

    The section grows with the team and ``json.dumps(indent=...)`` is pure Python: encoding it
    once instead of per principal keeps ``secure init`` of 500 robots at seconds, not a minute.
    """

    def __init__(self, team: SecureTeam) -> None:
        text = json.dumps(access_control(team), indent=2)
        self.text = text.replace("\n", "\n  ")  # indented as a member of the top-level map


_PLACEHOLDER = "@access_control@"


def _config_text(team: SecureTeam, principal: Principal, rules: _Rules | None = None) -> str:
    head = (
        f"// ctrlgraph team {team.team}: the Zenoh config of {principal.common_name}\n"
        "// (made by ctrlgraph secure; endpoints come from the command line, e.g.\n"
        "//  ctrlgraph agent --config this-file -l tls/0.0.0.0:7447 -e tls/<peer>:7447).\n"
        "// Paths are relative to this file's directory.\n"
    )
    rules = rules or _Rules(team)
    body = json.dumps(principal_config(team, principal, acl=_PLACEHOLDER), indent=2)
    return head + body.replace(json.dumps(_PLACEHOLDER), rules.text, 1) + "\n"


def _write_config(
    directory: Path, team: SecureTeam, principal: Principal, rules: _Rules | None = None
) -> None:
    path = directory / f"{principal.name}.json5"
    write_public(path, _config_text(team, principal, rules).encode())


def _write_manifest(directory: Path, team: SecureTeam) -> None:
    write_public(directory / MANIFEST, (json.dumps(team.to_json(), indent=2) + "\n").encode())


# -- the team directory ------------------------------------------------------------------------


def _check_names(robots: Sequence[str], observers: Sequence[str], world: bool) -> None:
    seen: dict[str, str] = {}
    named = [("robot", r) for r in robots] + [("observer", o) for o in observers]
    if world:
        named.append(("world", WORLD))
    for role, name in named:
        try:
            keys.validate_chunk(name, f"{role} name")
        except keys.InvalidChunkError as err:
            raise SecurityError(str(err)) from None
        if name in RESERVED_NAMES:
            raise SecurityError(f"{role} name {name!r} is reserved for the directory's own files")
        if name in seen:
            raise SecurityError(
                f"{role} {name!r} and {seen[name]} {name!r} would share the files {name}.*: "
                "every principal needs its own name"
            )
        seen[name] = role


def init_team(
    directory: Path,
    team: str,
    robots: Sequence[str],
    *,
    observers: Sequence[str] = ("observer",),
    world: bool = True,
    reserve: Sequence[str] = (),
    hosts: Sequence[str] = ("localhost", "127.0.0.1"),
    days: int = DEFAULT_DAYS,
) -> SecureTeam:
    """Create ``directory`` with the team CA and every principal's key, certificate and config.

    Raises :class:`SecurityError` if ``directory`` already holds a team (nothing is
    overwritten) or a name is unusable.
    """
    try:
        keys.validate_chunk(team, "team")
    except keys.InvalidChunkError as err:
        raise SecurityError(str(err)) from None
    if not robots:
        raise SecurityError("the team has no robots")
    for rid in reserve:
        if rid in robots:
            raise SecurityError(f"--reserve {rid}: robot {rid!r} is already in the team")
        if reserve.count(rid) > 1:
            raise SecurityError(f"--reserve {rid}: given more than once")
    _check_names([*robots, *reserve], observers, world)
    if directory.exists() and not directory.is_dir():
        raise SecurityError(f"--out {directory}: exists and is not a directory")
    if (directory / CA_KEY).exists() or (directory / MANIFEST).exists():
        raise SecurityError(f"--out {directory}: already holds a team (remove it first)")
    if directory.exists() and any(directory.iterdir()):
        raise SecurityError(f"--out {directory}: is not empty (give a new directory)")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(directory, 0o700)  # also an empty directory that existed: it will hold keys
    secure = SecureTeam(team, tuple(robots), tuple(observers), world, tuple(reserve))
    ca_key, ca_cert = make_ca(team)
    write_key_and_cert(directory, "ca", ca_key, ca_cert)
    rules = _Rules(secure)
    for principal in secure.principals():
        key, cert = issue_certificate(
            ca_key, ca_cert, principal.common_name, hosts=hosts, days=days
        )
        write_key_and_cert(directory, principal.name, key, cert)
        _write_config(directory, secure, principal, rules)
    _write_manifest(directory, secure)
    return secure


def load_team(directory: Path) -> SecureTeam:
    """The manifest of a team directory made by :func:`init_team`."""
    path = directory / MANIFEST
    try:
        data = json.loads(path.read_text())
        return SecureTeam(
            team=str(data["team"]),
            robots=tuple(str(r) for r in data["robots"]),
            observers=tuple(str(o) for o in data["observers"]),
            world=bool(data["world"]),
            reserved=tuple(str(r) for r in data.get("reserved", ())),
            directory=directory,
        )
    except FileNotFoundError:
        raise SecurityError(
            f"{directory}: not a team directory (no {MANIFEST}; make one with ctrlgraph "
            "secure init)"
        ) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SecurityError(f"{path}: unreadable ({err})") from None


def _load_ca(directory: Path) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    try:
        key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
        cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
    except FileNotFoundError as err:
        raise SecurityError(
            f"{directory}: the team CA ({err.filename}) is not here: admitting a robot needs "
            "the CA's key"
        ) from None
    except ValueError as err:
        raise SecurityError(f"{directory}: the team CA cannot be read ({err})") from None
    return key, cert


@dataclass(frozen=True)
class Admission:
    """What :func:`add_robot` wrote."""

    team: SecureTeam
    written: tuple[str, ...]  # file names
    rewritten: tuple[str, ...]  # other principals' configs that changed (redeploy, restart)


def add_robot(
    directory: Path,
    robot_id: str,
    *,
    update_others: bool = False,
    hosts: Sequence[str] = ("localhost", "127.0.0.1"),
    days: int = DEFAULT_DAYS,
) -> Admission:
    """Admit robot ``robot_id``: its key, certificate and config.

    An id reserved at :func:`init_team` is already in every principal's rules: nothing else is
    touched. Any other id must be added to every node's rules (Zenoh 1.10 matches exact
    common names against static key expressions): only with ``update_others``, which rewrites
    the other principals' configs (never their keys or certificates).
    """
    team = load_team(directory)
    if robot_id in team.robots:
        raise SecurityError(f"robot {robot_id!r} is already a member of team {team.team}")
    reserved = robot_id in team.reserved
    if not reserved:
        _check_names([*team.robots, *team.reserved, robot_id], team.observers, team.world)
    if not reserved and not update_others:
        others = ", ".join(f"{p.name}.json5" for p in team.principals())
        raise SecurityError(
            f"robot {robot_id!r} was not reserved at init: every node's rules must name it, so "
            f"admitting it rewrites {others} (then redeploy them and restart those processes); "
            "pass --update-others to do so"
        )
    ca_key, ca_cert = _load_ca(directory)
    updated = SecureTeam(
        team.team,
        (*team.robots, robot_id),
        team.observers,
        team.world,
        tuple(r for r in team.reserved if r != robot_id),
    )
    principal = Principal("robot", robot_id)
    key, cert = issue_certificate(ca_key, ca_cert, principal.common_name, hosts=hosts, days=days)
    write_key_and_cert(directory, robot_id, key, cert)
    rules = _Rules(updated)
    _write_config(directory, updated, principal, rules)
    rewritten: list[str] = []
    if not reserved:
        for other in team.principals():
            _write_config(directory, updated, other, rules)
            rewritten.append(f"{other.name}.json5")
    _write_manifest(directory, updated)
    written = (f"{robot_id}.key", f"{robot_id}.pem", f"{robot_id}.json5", MANIFEST)
    return Admission(updated, written, tuple(rewritten))


def config_path(directory: Path, name: str) -> Path:
    """The config file of principal ``name`` in a team directory (it must exist)."""
    path = directory / f"{name}.json5"
    if not path.is_file():
        raise SecurityError(f"{directory}: no config for {name!r} ({path.name} is missing)")
    return path


def missing_principals(team: SecureTeam, names: Iterable[str]) -> list[str]:
    """The ``names`` that hold no files in ``team``.

    A name the manifest lists is missing too if the team directory (when ``team`` was read from
    one) lacks its key, certificate or config, or the CA's certificate.
    """
    held = {p.name for p in team.principals()}
    directory = team.directory
    if directory is not None:
        ca = (directory / CA_CERT).is_file()
        held = {
            name
            for name in held
            if ca
            and all((directory / f"{name}{ext}").is_file() for ext in (".key", ".pem", ".json5"))
        }
    return [name for name in names if name not in held]
