"""``ctrlgraph secure``: the team directory, its rules, and ``--config`` handling (no network)."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest

from ctrlgraph.cli import main
from ctrlgraph.runtime.security import (
    SecureTeam,
    SecurityError,
    access_control,
    add_robot,
    init_team,
    load_team,
    principal_config,
)
from ctrlgraph.runtime.transport import TransportError
from ctrlgraph.runtime.zenoh_transport import ZenohOptions

EXAMPLES = Path(__file__).resolve().parents[2] / "coordinator" / "examples"


def read_config(path: Path) -> dict:
    """A generated config: comment lines, then JSON (valid JSON5)."""
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("//"))
    return json.loads(text)


def files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_init_makes_the_same_structure_every_time_with_private_keys(tmp_path: Path) -> None:
    layouts = []
    for run in range(2):
        out = tmp_path / f"team{run}"
        status = main(["secure", "init", str(EXAMPLES / "line3.json"), "--out", str(out)])
        assert status == 0
        layouts.append(files(out))
        for path in out.iterdir():
            mode = stat.S_IMODE(path.stat().st_mode)
            if path.suffix == ".key":
                assert mode == 0o600, (path.name, oct(mode))
            else:
                assert mode & 0o022 == 0, (path.name, oct(mode))
        assert stat.S_IMODE(out.stat().st_mode) == 0o700
        manifest = load_team(out)
        assert manifest.robots == ("1", "2", "3")
        assert manifest.observers == ("observer",)
    assert layouts[0] == layouts[1]
    stems = ["1", "2", "3", "observer", "world"]
    expected = sorted(
        ["ca.key", "ca.pem", "team.json"]
        + [f"{s}{ext}" for s in stems for ext in (".json5", ".key", ".pem")]
    )
    assert layouts[0] == expected
    # the same rules in every principal's config, and nothing but the certificates differ
    configs = {s: read_config(tmp_path / "team0" / f"{s}.json5") for s in stems}
    team = load_team(tmp_path / "team0")
    for principal in team.principals():  # the file says exactly what principal_config builds
        assert configs[principal.name] == principal_config(team, principal)
    rules = {json.dumps(c["access_control"], sort_keys=True) for c in configs.values()}
    assert len(rules) == 1
    for stem, config in configs.items():
        tls = config["transport"]["link"]["tls"]
        assert tls["listen_certificate"] == f"{stem}.pem"
        assert tls["connect_private_key"] == f"{stem}.key"
        assert tls["root_ca_certificate"] == "ca.pem"
        assert tls["enable_mtls"] is True
        assert config["transport"]["link"]["protocols"] == ["tls"]
        assert config["scouting"]["multicast"]["enabled"] is False
        assert "listen" not in config and "connect" not in config  # endpoints from flags


def test_a_permissive_umask_leaves_nothing_writable_or_readable_by_others(tmp_path: Path) -> None:
    import os

    previous = os.umask(0)
    try:
        init_team(tmp_path / "d", "demo", ["1", "2"], reserve=["7"])
        add_robot(tmp_path / "d", "7")
        add_robot(tmp_path / "d", "8", update_others=True)  # rewrites the others' configs
    finally:
        os.umask(previous)
    for path in (tmp_path / "d").iterdir():
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o600 if path.suffix == ".key" else 0o644), (path.name, oct(mode))
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o700


def test_a_strict_umask_stays_strict(tmp_path: Path) -> None:
    import os

    previous = os.umask(0o077)
    try:
        init_team(tmp_path / "d", "demo", ["1"])
    finally:
        os.umask(previous)
    for path in (tmp_path / "d").iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path.name


def test_missing_principals_checks_the_files_of_a_team_directory(tmp_path: Path) -> None:
    from ctrlgraph.runtime.security import missing_principals

    out = tmp_path / "d"
    init_team(out, "demo", ["1", "2", "3"], reserve=["7"])
    wanted = ["1", "2", "3", "observer", "world", "7"]
    assert missing_principals(load_team(out), wanted) == ["7"]  # reserved: no files yet
    (out / "2.json5").unlink()
    (out / "3.key").unlink()
    assert missing_principals(load_team(out), wanted) == ["2", "3", "7"]
    (out / "ca.pem").unlink()
    assert missing_principals(load_team(out), wanted) == wanted
    # a manifest alone (not read from a directory) is only the names
    assert missing_principals(SecureTeam("demo", ("1",), ("observer",), False), ["1", "x"]) == ["x"]


def test_certificates_name_their_principal_and_chain_to_the_ca(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    init_team(tmp_path / "d", "demo", ["1", "2"], observers=["laptop"])
    ca = x509.load_pem_x509_certificate((tmp_path / "d" / "ca.pem").read_bytes())
    for stem, cn in [("1", "robot:1"), ("laptop", "observer:laptop"), ("world", "world:world")]:
        cert = x509.load_pem_x509_certificate((tmp_path / "d" / f"{stem}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        cert.verify_directly_issued_by(ca)


def rules_of(acl: dict, cn: str) -> list[dict]:
    names = [p["rules"] for p in acl["policies"] if cn in p["subjects"]]
    wanted = {name for group in names for name in group}
    return [r for r in acl["rules"] if r["id"] in wanted]


def test_a_robot_may_speak_only_for_itself_and_an_observer_not_at_all() -> None:
    team = SecureTeam("demo", ("1", "2"), ("observer",), True, reserved=("9",))
    acl = access_control(team)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    members = next(s for s in acl["subjects"] if s["id"] == "members")
    assert sorted(members["cert_common_names"]) == sorted(
        ["robot:1", "robot:2", "robot:9", "observer:observer", "world:world"]
    )
    for rule in acl["rules"]:
        for key in rule["key_exprs"]:
            assert key.startswith("ctrlgraph/demo/"), key  # nothing outside the team
    speak = rules_of(acl, "robot:2")
    granted = {(m, k) for r in speak for m in r["messages"] for k in r["key_exprs"]}
    assert all(r["flows"] == ["ingress"] for r in speak)
    assert ("put", "ctrlgraph/demo/robot/2/**") in granted
    assert ("put", "ctrlgraph/demo/control_graph/2") in granted  # announces only as itself
    assert ("reply", "ctrlgraph/demo/control_graph/2") in granted
    assert ("liveliness_token", "ctrlgraph/demo/alive/robot/2") in granted
    assert ("liveliness_token", "ctrlgraph/demo/alive/coordinator/2") in granted
    assert not any("/1" in k or "/9" in k for _, k in granted)
    assert {m for m, _ in granted} == {
        "put",
        "delete",
        "declare_queryable",
        "reply",
        "liveliness_token",
    }
    assert rules_of(acl, "observer:observer") == []  # only the members' read rules
    world = {
        (m, k) for r in rules_of(acl, "world:world") for m in r["messages"] for k in r["key_exprs"]
    }
    assert world == {("put", "ctrlgraph/demo/robot/*/detections")}
    read = next(r for r in acl["rules"] if r["id"] == "read")
    assert set(read["messages"]) == {
        "declare_subscriber",
        "query",
        "declare_liveliness_subscriber",
        "liveliness_query",
    }


def test_add_robot_touches_no_other_file_for_a_reserved_id(tmp_path: Path) -> None:
    out = tmp_path / "d"
    init_team(out, "demo", ["1", "2"], reserve=["7"])
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    admission = add_robot(out, "7")
    assert admission.rewritten == ()
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    changed = {name for name in after if before.get(name) != after[name]}
    assert changed == {"7.key", "7.pem", "7.json5", "team.json"}
    assert load_team(out).robots == ("1", "2", "7") and load_team(out).reserved == ()
    assert stat.S_IMODE((out / "7.key").stat().st_mode) == 0o600
    assert (
        read_config(out / "7.json5")["access_control"]
        == read_config(out / "1.json5")["access_control"]
    )


def test_add_robot_of_an_unreserved_id_needs_consent_and_keeps_keys(tmp_path: Path) -> None:
    out = tmp_path / "d"
    init_team(out, "demo", ["1", "2"])
    with pytest.raises(SecurityError, match="not reserved"):
        add_robot(out, "8")
    assert not (out / "8.key").exists()
    keys_before = {p.name: p.read_bytes() for p in out.iterdir() if p.suffix in (".key", ".pem")}
    admission = add_robot(out, "8", update_others=True)
    assert set(admission.rewritten) == {"1.json5", "2.json5", "observer.json5", "world.json5"}
    for name, data in keys_before.items():
        assert (out / name).read_bytes() == data
    acl = read_config(out / "1.json5")["access_control"]
    assert (
        "robot:8" in next(s for s in acl["subjects"] if s["id"] == "members")["cert_common_names"]
    )
    with pytest.raises(SecurityError, match="already a member"):
        add_robot(out, "8")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["secure", "init", "missing.json", "--out", "{d}/x"], "missing.json"),
        (["secure", "add-robot", "{d}/nowhere", "5"], "not a team directory"),
        (
            ["secure", "init", str(EXAMPLES / "line3.json"), "--out", "{d}/y", "--observer", "1"],
            "share the files",
        ),
        (
            ["secure", "init", str(EXAMPLES / "line3.json"), "--out", "{d}/y", "--observer", "ca"],
            "reserved",
        ),
        (
            ["secure", "init", str(EXAMPLES / "line3.json"), "--out", "{d}/y", "--reserve", "2"],
            "--reserve 2: robot '2' is already in the team",
        ),
        (
            ["secure", "init", "LINE3", "--out", "{d}/y", "--reserve", "7", "--reserve", "7"],
            "--reserve 7: given more than once",
        ),
        (["secure", "init", "{d}/bad.json", "--out", "{d}/y"], "not valid json"),
        (["secure", "init", str(EXAMPLES / "line3.json"), "--out", "{d}/bad.json"], "not a dir"),
        (["secure", "add-robot", str(EXAMPLES), "5"], "not a team directory"),
    ],
)
def test_careless_secure_command_lines_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    argv = [str(EXAMPLES / "line3.json") if a == "LINE3" else a for a in argv]
    (tmp_path / "bad.json").write_text('{"team": "bad", "robots": [')
    status = main([a.replace("{d}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert status == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "y").exists()  # nothing half-made


def test_init_refuses_to_overwrite_a_team(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "d"
    assert main(["secure", "init", str(EXAMPLES / "line3.json"), "--out", str(out)]) == 0
    key = (out / "ca.key").read_bytes()
    assert main(["secure", "init", str(EXAMPLES / "line3.json"), "--out", str(out)]) == 2
    assert "already holds a team" in capsys.readouterr().err
    assert (out / "ca.key").read_bytes() == key
    other = tmp_path / "busy"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert main(["secure", "init", str(EXAMPLES / "line3.json"), "--out", str(other)]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]


# -- --config: endpoints inserted, scouting left off, TLS paths beside the file ---------------


def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def multicast(options: ZenohOptions) -> object:
    return json.loads(options.to_config().get_json("scouting/multicast/enabled"))


def test_a_config_file_does_not_turn_multicast_scouting_back_on(tmp_path: Path) -> None:
    silent = write(tmp_path / "silent.json5", "{ mode: 'peer' }")
    on = write(tmp_path / "on.json5", "{ scouting: { multicast: { enabled: true } } }")
    with_endpoints = write(tmp_path / "ep.json5", "{ connect: { endpoints: ['tcp/127.0.0.1:9'] } }")
    ep = ("tcp/127.0.0.1:7447",)
    assert multicast(ZenohOptions(connect=ep)) is False
    assert multicast(ZenohOptions(connect=ep, config_file=silent)) is False
    assert multicast(ZenohOptions(listen=ep, config_file=silent)) is False
    assert multicast(ZenohOptions(config_file=with_endpoints)) is False
    assert multicast(ZenohOptions(connect=ep, config_file=on)) is True  # the file says so
    assert multicast(ZenohOptions(connect=ep, config_file=on, multicast_scouting=False)) is False
    # no endpoints anywhere: zenoh's own default, with or without a file
    assert multicast(ZenohOptions()) is None
    assert multicast(ZenohOptions(config_file=silent)) is None


def test_endpoint_flags_go_into_the_file_and_tls_paths_resolve_beside_it(tmp_path: Path) -> None:
    init_team(tmp_path / "d", "demo", ["1"])
    config = ZenohOptions(
        connect=("tls/127.0.0.1:7447",),
        listen=("tls/127.0.0.1:0",),
        config_file=str(tmp_path / "d" / "1.json5"),
    ).to_config()
    assert json.loads(config.get_json("connect/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:0"]
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == str(tmp_path / "d" / "ca.pem")
    assert tls["listen_private_key"] == str(tmp_path / "d" / "1.key")
    assert json.loads(config.get_json("access_control/enabled")) is True


def test_a_tls_only_config_without_a_listen_flag_listens_on_tls(tmp_path: Path) -> None:
    init_team(tmp_path / "d", "demo", ["1"])
    config = ZenohOptions(config_file=str(tmp_path / "d" / "1.json5")).to_config()
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/[::]:0"]
    only_udp = write(tmp_path / "udp.json5", "{ transport: { link: { protocols: ['udp'] } } }")
    with pytest.raises(TransportError, match="give a listen endpoint"):
        ZenohOptions(config_file=only_udp).to_config()


# -- ctrlgraph up --secure: the plan, and careless command lines ------------------------------


def flag(command: tuple[str, ...], name: str) -> list[str]:
    return [command[i + 1] for i, word in enumerate(command) if word == name]


def test_up_secure_runs_every_process_on_its_own_principal_over_tls(tmp_path: Path) -> None:
    from coordinator.teamfile import load_team_file
    from ctrlgraph.cli import build_parser
    from ctrlgraph.cli.team import plan_up

    team_file = EXAMPLES / "line3.json"
    out = tmp_path / "d"
    init_team(out, load_team_file(team_file).name, ["1", "2", "3"])
    args = build_parser("up").parse_args(["up", str(team_file), "--secure", str(out)])
    plan = plan_up(args, load_team_file(team_file), seed_endpoint="tls/127.0.0.1:7000")
    assert [label for label, _ in plan.commands] == ["world", "1", "2", "3"]
    for label, command in plan.commands:
        assert flag(command, "--config") == [str(out / f"{label}.json5")]
        assert flag(command, "--listen") == ["tls/127.0.0.1:0"]
        assert flag(command, "--connect") == ["tls/127.0.0.1:7000"]
    assert plan.observer.config_file == str(out / "observer.json5")
    assert plan.observer.listen == ("tls/127.0.0.1:7000",)
    # without --secure: plain tcp, no config; with --config: that file everywhere
    plain = plan_up(
        build_parser("up").parse_args(["up", str(team_file), "--config", "z.json5"]),
        load_team_file(team_file),
        seed_endpoint="tcp/127.0.0.1:7000",
    )
    for _, command in plain.commands:
        assert flag(command, "--config") == ["z.json5"]
        assert flag(command, "--listen") == ["tcp/127.0.0.1:0"]
    assert plain.observer.config_file == "z.json5"


@pytest.mark.parametrize(
    ("setup", "extra", "message"),
    [
        ("none", [], "not a team directory"),
        ("other-team", [], "made for team 'other'"),
        ("no-world", [], "no certificate for world"),
        ("no-config-for-2", [], "no certificate for 2"),
        ("no-key-for-3", [], "no certificate for 3"),
        ("ok", ["--listen", "tcp/127.0.0.1:0"], "TLS only"),
        ("ok", ["--seed-endpoint", "tcp/127.0.0.1:7447"], "TLS only"),
        ("ok", ["--connect", "tls/127.0.0.1:7447", "-e", "tcp/10.0.0.2:7447"], "TLS only"),
    ],
)
def test_careless_up_secure_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], setup: str, extra: list[str], message: str
) -> None:
    from coordinator.teamfile import load_team_file

    team_file = EXAMPLES / "line3.json"
    name = load_team_file(team_file).name
    out = tmp_path / "d"
    if setup != "none":
        team = "other" if setup == "other-team" else name
        init_team(out, team, ["1", "2", "3"], world=setup != "no-world")
    if setup == "no-config-for-2":
        (out / "2.json5").unlink()  # the agent would otherwise start and exit at once
    if setup == "no-key-for-3":
        (out / "3.key").unlink()
    status = main(["up", str(team_file), "--secure", str(out), *extra])
    err = capsys.readouterr().err
    assert status == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize(
    ("argv", "options"),
    [
        (["agent", "--team", "t", "--id", "1"], True),
        (["coordinator", "--team", "t", "--id", "0"], True),
        (["watch", "--team", "t"], True),
        (["ros2", "--team", "t"], True),
        (["up", str(EXAMPLES / "line3.json")], False),
        (["sim", "line3"], False),
    ],
)
@pytest.mark.parametrize("flag", ["-c", "--config"])
def test_every_command_takes_a_config_file(argv: list[str], options: bool, flag: str) -> None:
    from ctrlgraph.cli import build_parser
    from ctrlgraph.runtime.options import zenoh_options

    endpoints = ["-e", "tls/10.0.0.1:7447"] if options else []  # (up and sim make their own)
    args = build_parser(argv[0]).parse_args([*argv, flag, "p.json5", *endpoints])
    assert args.config == "p.json5"
    if options:  # the endpoint flags go into the file's options, tls/ included
        zenoh = zenoh_options(args)
        assert zenoh.config_file == "p.json5" and zenoh.connect == ("tls/10.0.0.1:7447",)
        assert zenoh.multicast_scouting is None  # the file (or the endpoints) decide
