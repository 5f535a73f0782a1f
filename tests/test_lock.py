"""The lock files agree with pyproject.toml, and this environment holds exactly the locked versions."""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9_.\-\[\]]+)==([^\s\\;]+)")


def pins(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        if m := PIN.match(line):
            out[canonicalize_name(m.group(1).split("[")[0])] = m.group(2)
    return out


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_every_requirement_of_pyproject_is_locked_at_a_version_it_allows():
    p = project()
    for lock, reqs in (("requirements.lock", p["dependencies"]),
                       ("requirements-test.lock", p["dependencies"] + p["optional-dependencies"]["test"])):
        locked = pins(ROOT / lock)
        for text in reqs:
            req = Requirement(text)
            name = canonicalize_name(req.name)
            assert name in locked, f"{req.name} is in pyproject.toml but not in {lock}: run scripts/lock"
            assert req.specifier.contains(locked[name], prereleases=True), \
                f"{lock} pins {req.name}=={locked[name]}, which pyproject.toml's {text!r} excludes: run scripts/lock"


def test_every_line_of_the_locks_carries_a_hash_and_the_two_locks_agree():
    runtime, test = pins(ROOT / "requirements.lock"), pins(ROOT / "requirements-test.lock")
    for lock in ("requirements.lock", "requirements-test.lock"):
        text = (ROOT / lock).read_text()
        assert text.count("--hash=sha256:") >= len(pins(ROOT / lock)), f"{lock}: every pin has its hashes"
    for name, version in runtime.items():
        assert test.get(name) == version, f"{name}: {version} in requirements.lock, {test.get(name)} in the test lock"
    assert {"ruff", "mypy"} <= set(test), "the lint tools are locked too (lint cannot change without a code change)"


def test_this_environment_holds_exactly_the_locked_versions():
    wrong = {}
    for name, version in pins(ROOT / "requirements-test.lock").items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = None
        if installed != version:
            wrong[name] = (version, installed)
    assert not wrong, f"locked vs installed: {wrong}; run scripts/setup (it installs from requirements-test.lock)"
