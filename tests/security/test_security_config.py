"""Bus security settings: off by default, rendered into zenoh's configuration when given, read from the command
line and environment at the edge; and the committed ACL grants each key to its publishers only."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pytest
import zenoh

from marble.messages import keys
from marble.runtime.config import BusConfig, add_bus_arguments, bus_config_from_args
from marble.runtime.zenoh_bus import zenoh_config

ROOT = Path(__file__).resolve().parents[2]
ACL = ROOT / "deploy" / "zenoh" / "acl" / "acl.json5"
TLS: dict[str, Any] = {"tls_ca": "/pki/ca.pem", "tls_cert": "/pki/axis0.pem", "tls_key": "/pki/axis0.key"}


def tls_config(**kwargs: Any) -> BusConfig:
    return BusConfig(**TLS, **kwargs)
SECURITY_ENV = ("MARBLE_ZENOH_CONFIG", "MARBLE_ZENOH_USER", "MARBLE_ZENOH_PASSWORD_FILE", "MARBLE_ZENOH_USERS_FILE",
                "MARBLE_TLS_CA", "MARBLE_TLS_CERT", "MARBLE_TLS_KEY")


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for name in SECURITY_ENV:
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def parse(*argv: str) -> BusConfig:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return bus_config_from_args(parser.parse_args(list(argv)))


def test_the_default_configuration_has_no_authentication_tls_or_acl(clean_env: pytest.MonkeyPatch) -> None:
    rendered = parse().to_zenoh_json()
    assert "auth" not in rendered["transport"], "no login unless asked for"
    assert set(rendered["transport"]["link"]) == {"tx"}, "no tls settings or protocol whitelist unless asked for"
    assert rendered["listen"]["endpoints"] == ["tcp/127.0.0.1:0"], "peers still listen on plain tcp by default"
    assert rendered["scouting"]["gossip"] == {"enabled": True, "multihop": False, "autoconnect_strategy": {
        "peer": {"to_router": "always", "to_peer": "greater-zid"}}}, "one dialer per pair of peers, logins or not"
    assert json.loads(zenoh_config(BusConfig()).get_json("access_control"))["enabled"] is False


def test_tls_renders_mutual_tls_only_tls_links_and_tls_default_endpoints() -> None:
    peer = tls_config()
    link = peer.to_zenoh_json()["transport"]["link"]
    assert link["protocols"] == ["tls"], "with TLS a plain tcp link would bypass authentication: refuse it"
    assert link["tls"]["enable_mtls"] is True, "both ends show a certificate"
    assert link["tls"]["listen_certificate"] == link["tls"]["connect_certificate"] == TLS["tls_cert"]
    assert link["tls"]["root_ca_certificate"] == TLS["tls_ca"]
    assert peer.listen_endpoints() == ("tls/127.0.0.1:0",)
    assert tls_config(mode="router").listen_endpoints() == ("tls/127.0.0.1:7447",)


@pytest.mark.parametrize("kwargs,reason", [
    ({"user": "axis0"}, "user and password"),
    ({"password": "x"}, "user and password"),
    ({"tls_ca": "/pki/ca.pem", "tls_cert": "/pki/a.pem"}, "all three"),
    ({**TLS, "connect": ("tcp/127.0.0.1:7447",)}, "tls/"),
])
def test_incomplete_or_contradictory_security_settings_are_refused(kwargs: dict, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        BusConfig(**kwargs)


def test_the_password_stays_out_of_the_repr() -> None:
    assert "s3cret" not in repr(BusConfig(user="axis0", password="s3cret")), "configs get logged"


def test_options_and_environment_fill_the_security_settings(tmp_path: Path, clean_env: pytest.MonkeyPatch) -> None:
    pw = tmp_path / "axis0.pw"
    pw.write_text("correct horse\nignored second line\n")
    cfg = parse("--user", "axis0", "--password-file", str(pw), "--users-file", "/etc/marble/users.txt",
                "--zenoh-config", str(ACL))
    assert (cfg.user, cfg.password, cfg.users_file, cfg.config_file) == (
        "axis0", "correct horse", "/etc/marble/users.txt", str(ACL)), "the password is the file's first line"
    assert cfg.to_zenoh_json()["transport"]["auth"]["usrpwd"] == {
        "user": "axis0", "password": "correct horse", "dictionary_file": "/etc/marble/users.txt"}
    assert cfg.to_zenoh_json()["scouting"]["gossip"]["autoconnect_strategy"]["peer"]["to_peer"] == "greater-zid", (
        "with logins only one peer of a pair dials the other (simultaneous dials can leave no link: zenoh #2577)")

    clean_env.setenv("MARBLE_TLS_CA", TLS["tls_ca"])
    clean_env.setenv("MARBLE_TLS_CERT", TLS["tls_cert"])
    clean_env.setenv("MARBLE_TLS_KEY", TLS["tls_key"])
    clean_env.setenv("MARBLE_ZENOH_USER", "plant")
    clean_env.setenv("MARBLE_ZENOH_PASSWORD_FILE", str(pw))
    from_env = parse()
    assert (from_env.tls_ca, from_env.tls_cert, from_env.tls_key) == tuple(TLS.values())
    assert (from_env.user, from_env.password) == ("plant", "correct horse")


def test_an_unreadable_password_file_is_a_usage_error(tmp_path: Path, clean_env: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parse("--user", "axis0", "--password-file", str(tmp_path / "missing.pw"))
    assert "cannot read password file" in capsys.readouterr().err


def test_the_config_file_keeps_its_acl_and_the_generated_settings_win() -> None:
    cfg = zenoh_config(BusConfig(connect=("tcp/127.0.0.1:7447",), lease_ms=500, config_file=str(ACL)))
    acl = json.loads(cfg.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny", "the file's access control is kept"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 500
    assert json.loads(cfg.get_json("connect/retry"))["period_max_ms"] == 1000, "a section null by default is set"


def test_a_missing_config_file_is_a_connection_error_naming_it() -> None:
    with pytest.raises(ConnectionError, match=r"no-such\.json5"):
        zenoh_config(BusConfig(config_file="/nonexistent/no-such.json5"))


# --- the committed ACL ------------------------------------------------------------------------------------

def _acl() -> dict:
    return json.loads(zenoh_config(BusConfig(config_file=str(ACL))).get_json("access_control"))


def _may(acl: dict, role: str, message: str, key: str) -> bool:
    """Does `acl` let a node whose certificate says `role` send `message` on `key` in (ingress)?"""
    def matches(subject: dict) -> bool:  # a subject naming no identity at all matches everyone
        names = subject.get("cert_common_names")
        return role in (names or []) or (names is None and subject.get("usernames") is None)

    subjects = {s["id"] for s in acl["subjects"] if matches(s)}
    rules = {r["id"]: r for r in acl["rules"]}
    granted = [rules[r] for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]]
    return any(r["permission"] == "allow" and message in r["messages"] and "ingress" in r.get("flows", ["ingress"])
               and any(zenoh.KeyExpr(k).includes(key) for k in r["key_exprs"]) for r in granted)


ROLES = ("plant", "axis0", "axis1", "axis2", "supervisor", "perception", "dashboard", "operator", "observer")
PUBLISHERS = {  # the publishers of keys.TABLE, as roles (the router forwards what it has checked)
    keys.impedance("arm1"): {"supervisor"},
    keys.task("arm1"): {"operator"},
    keys.state("arm1"): {"plant"},
    keys.observe("arm1"): {"plant"},
    keys.deadline("arm1"): {"plant"},
    keys.effort("arm1", 0): {"axis0"},
    keys.effort("arm1", 1): {"axis1"},
    keys.effort("arm1", 2): {"axis2"},
    keys.invaders("arm1"): {"perception"},
    keys.health("arm1", "axis1"): {"axis1"},
    keys.health("arm1", "supervisor"): {"supervisor"},
    keys.error("arm1"): {"plant", "axis0", "axis1", "axis2", "supervisor", "perception", "dashboard"},
}


def test_the_acl_lets_each_key_be_published_by_its_publishers_only() -> None:
    acl = _acl()
    assert acl["enabled"] and acl["default_permission"] == "deny"
    for info in keys.TABLE:
        expr = info.pattern.replace("<robot>", "arm1").replace("<axis>", "*").replace("<service>", "*")
        assert info.message is None or any(zenoh.KeyExpr(expr).includes(k) for k in PUBLISHERS), f"{expr} is checked"
    for key, publishers in PUBLISHERS.items():
        allowed = {role for role in ROLES if _may(acl, role, "put", key)}
        assert allowed == publishers, f"{key}: published by {sorted(publishers)} only, the ACL allows {sorted(allowed)}"
    assert _may(acl, "router", "put", keys.task("arm1")), "the router forwards the clients' task commands"


def test_the_acl_lets_each_service_declare_its_own_liveliness_token_only() -> None:
    acl = _acl()
    for role in ("plant", "axis0", "supervisor", "perception", "dashboard"):
        others = {r for r in ROLES if r != role and _may(acl, r, "liveliness_token", keys.alive("arm1", role))}
        assert _may(acl, role, "liveliness_token", keys.alive("arm1", role)), f"{role} declares its token"
        assert not others, f"only {role} may claim to be {role} alive, not {sorted(others)}"


def test_an_unknown_identity_gets_nothing() -> None:
    acl = _acl()
    assert not _may(acl, "intruder", "put", keys.error("arm1"))
    assert not _may(acl, "intruder", "declare_subscriber", "marble/**"), "not even reading"
