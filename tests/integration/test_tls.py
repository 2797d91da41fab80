"""Real Zenoh sessions over ``tls/127.0.0.1`` with the configs of ``ctrlgraph secure init``.

Who gets a link at all (mutual TLS against the team CA, unexpired certificates), and what the
access-control rules let a linked principal say. Every negative check runs beside a positive
control on the same links (a legitimate message that must arrive first), and the rules' own
effect is shown by loosening them: the same attack then gets through.
"""

from __future__ import annotations

import asyncio
import datetime
import json
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
import pytest_asyncio

from ctrlgraph.runtime.processes import free_port
from ctrlgraph.runtime.security import (
    init_team,
    issue_certificate,
    write_key_and_cert,
)
from ctrlgraph.runtime.transport import TransportError
from ctrlgraph.runtime.zenoh_transport import ZenohOptions, ZenohTransport, open_transport

pytestmark = pytest.mark.asyncio

TEAM = "tlsteam"
DEADLINE_S = 30.0  # generous: CI machines are shared
NO_LINK_WAIT_S = 3.0  # how long a refused peer tries before open_transport gives up


def read_config(path: Path) -> dict:
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("//"))
    return json.loads(text)


def write_config(path: Path, config: dict) -> str:
    path.write_text(json.dumps(config))
    return str(path)


@pytest.fixture(scope="module")
def team_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("secure") / "team"
    init_team(out, TEAM, ["1", "2", "3"], observers=["observer"])
    return out


def loosened(team_dir: Path, stem: str, tmp_path: Path) -> str:
    """``stem``'s config with the access control switched off (TLS unchanged)."""
    config = read_config(team_dir / f"{stem}.json5")
    config["access_control"]["enabled"] = False
    tls = config["transport"]["link"]["tls"]
    for name, value in list(tls.items()):
        if isinstance(value, str):
            tls[name] = str(team_dir / value)
    return write_config(tmp_path / f"{stem}-open.json5", config)


def with_certificate(team_dir: Path, stem: str, key: Path, cert: Path, tmp_path: Path) -> str:
    """``stem``'s config, but presenting another key and certificate."""
    config = read_config(team_dir / f"{stem}.json5")
    tls = config["transport"]["link"]["tls"]
    tls["root_ca_certificate"] = str(team_dir / "ca.pem")
    for side in ("listen", "connect"):
        tls[f"{side}_certificate"] = str(cert)
        tls[f"{side}_private_key"] = str(key)
    return write_config(tmp_path / f"{stem}-{cert.stem}.json5", config)


@pytest_asyncio.fixture
async def opened() -> AsyncIterator[Callable[..., asyncio.Future[ZenohTransport]]]:
    sessions: list[ZenohTransport] = []

    async def open_one(
        config: str, *, listen: str | None = None, connect: str | None = None, wait_s: float = 10.0
    ) -> ZenohTransport:
        transport = await open_transport(
            ZenohOptions(
                listen=(listen,) if listen else ("tls/127.0.0.1:0",),
                connect=(connect,) if connect else (),
                config_file=config,
                lease_ms=1000,
                connect_timeout_s=wait_s,
            )
        )
        sessions.append(transport)
        return transport

    yield open_one  # type: ignore[misc]
    for transport in reversed(sessions):
        await transport.close()


def endpoint() -> str:
    return f"tls/127.0.0.1:{free_port()}"


class Heard:
    """What one session received on the team's keys (and its liveliness tokens)."""

    def __init__(self, transport: ZenohTransport) -> None:
        self.keys: list[str] = []
        self.alive: set[str] = set()
        transport.subscribe(f"ctrlgraph/{TEAM}/**", lambda k, _p: self.keys.append(k), lossy=False)
        transport.watch_liveliness(f"ctrlgraph/{TEAM}/alive/**", self._token)

    def _token(self, key: str, alive: bool) -> None:
        (self.alive.add if alive else self.alive.discard)(key)

    def count(self, key: str) -> int:
        return self.keys.count(key)


async def until(predicate: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        await asyncio.sleep(0.02)


async def speak(
    transport: ZenohTransport, legit: str, forged: list[str], listener: Heard, rounds: int = 20
) -> None:
    """Publish the forged keys, then the legitimate one, until ``rounds`` legitimate ones arrived.

    Zenoh delivers in order on a link, so every forged put sent before a legitimate one that
    arrived would have arrived too, had it been let through.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + DEADLINE_S
    while listener.count(legit) < rounds:
        for key in forged:
            transport.publish(key, b"forged")
        transport.publish(legit, b"legit")
        if loop.time() > deadline:
            raise AssertionError(f"{legit}: the legitimate messages did not arrive")
        await asyncio.sleep(0.02)


def team_key(*chunks: str) -> str:
    return "/".join(("ctrlgraph", TEAM, *chunks))


@pytest.mark.parametrize("rules", ["enforced", "loosened"])
async def test_a_robot_speaks_only_for_itself(
    opened, team_dir: Path, tmp_path: Path, rules: str
) -> None:
    seed = endpoint()
    one = await opened(str(team_dir / "1.json5"), listen=seed)
    heard = Heard(one)
    stem2 = str(team_dir / "2.json5") if rules == "enforced" else loosened(team_dir, "2", tmp_path)
    if rules == "loosened":  # the receiver's rules are what counts: loosen them too
        await one.close()
        one = await opened(loosened(team_dir, "1", tmp_path), listen=(seed := endpoint()))
        heard = Heard(one)
    two = await opened(stem2, connect=seed)
    forged_tokens = [team_key("alive", "robot", "3"), team_key("alive", "coordinator", "0")]
    two.declare_token(team_key("alive", "robot", "2"))
    for key in forged_tokens:
        two.declare_token(key)
    forged = [
        team_key("robot", "3", "pose"),
        team_key("robot", "4", "edges"),
        team_key("control_graph", "1"),
        team_key("control_graph"),
        "elsewhere/robot/2/pose",
    ]
    await speak(two, team_key("robot", "2", "pose"), forged, heard)
    await until(lambda: team_key("alive", "robot", "2") in heard.alive, "robot 2's own token")
    if rules == "enforced":
        assert [k for k in heard.keys if k in forged] == []
        assert heard.alive.isdisjoint(forged_tokens)
    else:  # without the rules the same session gets everything in the team through
        await until(lambda: all(heard.count(k) for k in forged[:4]), "the forged keys")
        await until(lambda: set(forged_tokens) <= heard.alive, "the forged tokens")


async def test_an_observer_reads_everything_and_says_nothing(opened, team_dir: Path) -> None:
    seed = endpoint()
    one = await opened(str(team_dir / "1.json5"), listen=seed)
    heard_by_one = Heard(one)
    watcher = await opened(str(team_dir / "observer.json5"), connect=seed)
    watched = Heard(watcher)
    watcher.declare_token(team_key("alive", "robot", "observer"))
    await speak(one, team_key("robot", "1", "pose"), [], watched)  # it reads
    await speak(
        watcher, team_key("robot", "1", "pose"), [team_key("robot", "1", "edges")], watched
    )  # local delivery only: nothing crosses to robot 1
    one.publish(team_key("robot", "1", "edges"), b"marker")
    await until(lambda: watched.count(team_key("robot", "1", "edges")) >= 1, "robot 1's marker")
    assert heard_by_one.count(team_key("robot", "1", "edges")) == 1  # only its own
    assert team_key("alive", "robot", "observer") not in heard_by_one.alive


async def assert_no_link(opened, config: str, seed: str, listen: str = "tls") -> None:
    with pytest.raises(TransportError, match="cannot reach"):
        await opened(config, connect=seed, listen=f"{listen}/127.0.0.1:0", wait_s=NO_LINK_WAIT_S)


async def test_no_certificate_another_ca_or_plain_tcp_get_no_link(
    opened, team_dir: Path, tmp_path: Path
) -> None:
    seed = endpoint()
    one = await opened(str(team_dir / "1.json5"), listen=seed)
    # a TLS client that presents no certificate
    bare = read_config(team_dir / "2.json5")
    bare.pop("access_control")
    tls = bare["transport"]["link"]["tls"]
    for name in (
        "listen_certificate",
        "listen_private_key",
        "connect_certificate",
        "connect_private_key",
    ):
        tls.pop(name)
    tls["root_ca_certificate"] = str(team_dir / "ca.pem")
    bare["transport"]["link"]["protocols"] = ["tls", "tcp"]
    await assert_no_link(opened, write_config(tmp_path / "bare.json5", bare), seed, "tcp")
    # a certificate from another team's CA, with a name this team knows
    other = tmp_path / "other"
    init_team(other, TEAM, ["1", "2"])
    await assert_no_link(opened, str(other / "2.json5"), seed)
    # plain tcp to the tls port
    bare["transport"]["link"].pop("tls")
    await assert_no_link(
        opened, write_config(tmp_path / "plain.json5", bare), seed.replace("tls/", "tcp/"), "tcp"
    )
    assert list(one.session.info.peers_zid()) == []
    # the positive control: a member links at once
    await opened(str(team_dir / "2.json5"), connect=seed)
    await until(lambda: len(list(one.session.info.peers_zid())) == 1, "robot 2's link")


def ca_of(team_dir: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    key = serialization.load_pem_private_key((team_dir / "ca.key").read_bytes(), None)
    cert = x509.load_pem_x509_certificate((team_dir / "ca.pem").read_bytes())
    return key, cert


async def test_an_expired_certificate_is_refused_both_ways(
    opened, team_dir: Path, tmp_path: Path
) -> None:
    ca_key, ca_cert = ca_of(team_dir)
    now = datetime.datetime.now(datetime.UTC)
    key, cert = issue_certificate(
        ca_key,
        ca_cert,
        "robot:2",
        not_before=now - datetime.timedelta(days=30),
        not_after=now - datetime.timedelta(days=1),
    )
    write_key_and_cert(tmp_path, "expired", key, cert)
    expired = with_certificate(
        team_dir, "2", tmp_path / "expired.key", tmp_path / "expired.pem", tmp_path
    )
    seed = endpoint()
    one = await opened(str(team_dir / "1.json5"), listen=seed)
    await assert_no_link(opened, expired, seed)  # an expired client
    stale_seed = endpoint()
    await opened(expired, listen=stale_seed)
    await assert_no_link(opened, str(team_dir / "3.json5"), stale_seed)  # an expired server
    assert list(one.session.info.peers_zid()) == []
    # the same name on a valid certificate from the same CA links (the control)
    key, cert = issue_certificate(ca_key, ca_cert, "robot:2")
    write_key_and_cert(tmp_path, "valid", key, cert)
    valid = with_certificate(
        team_dir, "2", tmp_path / "valid.key", tmp_path / "valid.pem", tmp_path
    )
    await opened(valid, connect=seed)
    await until(
        lambda: len(list(one.session.info.peers_zid())) == 1, "the valid certificate's link"
    )


async def test_a_ca_signed_stranger_links_but_is_denied_everything(
    opened, team_dir: Path, tmp_path: Path
) -> None:
    ca_key, ca_cert = ca_of(team_dir)
    key, cert = issue_certificate(ca_key, ca_cert, "robot:99")
    write_key_and_cert(tmp_path, "stranger", key, cert)
    stranger_config = with_certificate(
        team_dir, "2", tmp_path / "stranger.key", tmp_path / "stranger.pem", tmp_path
    )
    seed = endpoint()
    one = await opened(str(team_dir / "1.json5"), listen=seed)
    heard = Heard(one)
    stranger = await opened(stranger_config, connect=seed)
    stranger_heard = Heard(stranger)
    two = await opened(str(team_dir / "2.json5"), connect=seed)
    two_heard = Heard(two)
    stranger.declare_token(team_key("alive", "robot", "99"))
    forged = [
        team_key("robot", "99", "pose"),
        team_key("robot", "1", "pose"),
        team_key("control_graph", "99"),
    ]
    for _ in range(20):
        for key_ in forged:
            stranger.publish(key_, b"forged")
        await asyncio.sleep(0.02)
    await speak(two, team_key("robot", "2", "pose"), [], heard)  # the control, after the attack
    await speak(one, team_key("robot", "1", "edges"), [], two_heard)  # the team talks
    assert [k for k in heard.keys if k in forged] == []
    assert team_key("alive", "robot", "99") not in heard.alive
    # and it is told nothing: robot 1's edges reached robot 2, not the stranger
    assert stranger_heard.count(team_key("robot", "1", "edges")) == 0
    assert not any(k.startswith(team_key("robot", "2")) for k in stranger_heard.keys)


async def test_a_reserved_robot_admitted_later_joins_nodes_whose_files_never_changed(
    opened, tmp_path: Path
) -> None:
    from ctrlgraph.runtime.security import add_robot

    out = tmp_path / "team"
    init_team(out, TEAM, ["1", "2"], reserve=["7"])
    before = (out / "1.json5").read_bytes()
    seed = endpoint()
    one = await opened(str(out / "1.json5"), listen=seed)  # opened before 7 exists
    heard = Heard(one)
    add_robot(out, "7")
    assert (out / "1.json5").read_bytes() == before
    seven = await opened(str(out / "7.json5"), connect=seed)
    seven.declare_token(team_key("alive", "robot", "7"))
    await speak(seven, team_key("robot", "7", "pose"), [team_key("robot", "1", "pose")], heard)
    await until(lambda: team_key("alive", "robot", "7") in heard.alive, "robot 7's token")
    assert heard.count(team_key("robot", "1", "pose")) == 0  # and still only for itself


def reply_with(reply_keys: list[str]) -> Callable[[object], None]:
    """A raw Zenoh queryable callback that answers every query on each of ``reply_keys``."""

    def answer(query) -> None:  # type: ignore[no-untyped-def]
        for key in reply_keys:
            query.reply(key, b"forged")

    return answer


@pytest.mark.parametrize("rules", ["enforced", "loosened"])
async def test_wildcards_deletes_and_replies_speak_only_for_the_robot_too(
    opened, team_dir: Path, tmp_path: Path, rules: str
) -> None:
    """Robot 2's certificate, through raw Zenoh: key expressions wider than its own (which a rule
    matching by intersection would let through), a delete of another robot's key, tokens on
    wildcards, and queryables on its own keys that reply on other robots' keys."""
    seed = endpoint()
    if rules == "enforced":
        one_config, two_config = str(team_dir / "1.json5"), str(team_dir / "2.json5")
    else:  # the control: the same session with the rules off
        one_config = loosened(team_dir, "1", tmp_path)
        two_config = loosened(team_dir, "2", tmp_path)
    one = await opened(one_config, listen=seed)
    heard = Heard(one)
    two = await opened(two_config, connect=seed)
    wide = [
        team_key("robot", "*", "pose"),
        team_key("robot", "**"),
        team_key("**"),
        team_key("robot", "2$*", "pose"),  # "2", but also "20", "21", ...
        team_key("control_graph", "*"),
    ]
    wide_tokens = [
        team_key("alive", "robot", "*"),
        team_key("alive", "coordinator", "*"),
        team_key("alive", "**"),
    ]
    for key in wide_tokens:
        two.declare_token(key)
    queryables = [  # on its own keys (allowed), answering on others' keys too; one wide
        two.session.declare_queryable(
            team_key("control_graph", "2"),
            reply_with([team_key("control_graph", "1"), team_key("control_graph", "2")]),
        ),
        two.session.declare_queryable(
            team_key("robot", "2", "**"),
            reply_with([team_key("robot", "3", "pose"), team_key("robot", "2", "pose")]),
        ),
        two.session.declare_queryable(
            team_key("robot", "*", "edges"), reply_with([team_key("robot", "4", "edges")])
        ),
    ]
    try:
        for _ in range(5):
            two.session.delete(team_key("robot", "3", "pose"))
        # the wide puts, then its own pose (in order on the link), until 20 of its own arrived
        await speak(two, team_key("robot", "2", "pose"), wide, heard)
        replied = set()
        for selector in (
            team_key("control_graph", "*"),
            team_key("robot", "*", "pose"),
            team_key("robot", "4", "edges"),
        ):
            replied |= {key for key, _ in await one.get(selector, timeout_s=3.0)}
        if rules == "enforced":
            assert [k for k in heard.keys if k in wide or k == team_key("robot", "3", "pose")] == []
            assert heard.alive.isdisjoint(wide_tokens)
            # its replies on its own keys are the control: they arrive, the others' do not
            assert replied == {team_key("control_graph", "2"), team_key("robot", "2", "pose")}
        else:
            await until(lambda: set(wide_tokens) <= heard.alive, "the wide tokens")
            assert set(wide) <= set(heard.keys)
            assert team_key("robot", "3", "pose") in heard.keys  # the delete
            assert {
                team_key("control_graph", "1"),
                team_key("robot", "3", "pose"),
                team_key("robot", "4", "edges"),
            } <= replied
    finally:
        for queryable in queryables:
            queryable.undeclare()
