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
    out: dict[str, str] = {}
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


# --- the Docker images' locks: one per role (deploy/requirements/<role>.lock), the names of <role>.in at
# requirements.lock's versions and hashes (scripts/lock compiles them with -c requirements.lock)
REQUIREMENTS = ROOT / "deploy" / "requirements"
ROLES = ("core", "plant", "dashboard", "ros2")


def names_in(path: Path) -> set[str]:
    """The requirement names of a .in file, following its ``-r`` includes."""
    out: set[str] = set()
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line.startswith("-r "):
            out |= names_in(path.parent / line[3:].strip())
        elif line:
            out.add(canonicalize_name(Requirement(line).name))
    return out


def hashes(path: Path) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    name = None
    for line in path.read_text().splitlines():
        if m := PIN.match(line):
            name = canonicalize_name(m.group(1).split("[")[0])
            out[name] = set()
        elif name and (h := re.search(r"--hash=(sha256:[0-9a-f]+)", line)):
            out[name].add(h.group(1))
    return out


def test_the_roles_of_scripts_lock_are_the_role_lists_there_are():
    assert f"ROLES=({' '.join(ROLES)})" in (ROOT / "scripts" / "lock").read_text()
    assert sorted(p.stem for p in REQUIREMENTS.glob("*.in")) == sorted((*ROLES, "build"))
    assert sorted(p.stem for p in REQUIREMENTS.glob("*.lock")) == sorted((*ROLES, "build"))


def test_each_role_lock_is_its_lists_names_at_the_versions_and_hashes_of_requirements_lock():
    runtime, runtime_hashes = pins(ROOT / "requirements.lock"), hashes(ROOT / "requirements.lock")
    direct = {canonicalize_name(Requirement(t).name) for t in project()["dependencies"]}
    core = set(pins(REQUIREMENTS / "core.lock"))
    for role in ROLES:
        lock = REQUIREMENTS / f"{role}.lock"
        locked = pins(lock)
        wanted = names_in(REQUIREMENTS / f"{role}.in")
        assert wanted <= direct, f"{role}.in names {wanted - direct}, which are not marble's dependencies"
        assert wanted <= set(locked), f"{role}.in names {wanted - set(locked)}, not in {role}.lock: run scripts/lock"
        assert core <= set(locked), f"{role}.lock lacks the core's {core - set(locked)}: run scripts/lock"
        for name, version in locked.items():
            assert runtime.get(name) == version, f"{role}.lock pins {name}=={version}, requirements.lock " \
                f"{runtime.get(name)}: run scripts/lock"
        for name, got in hashes(lock).items():
            assert got and got <= runtime_hashes[name], f"{role}.lock: {name}'s hashes are not requirements.lock's"


def test_the_build_lock_is_pyprojects_build_requirements():
    build = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    listed = [line for line in (REQUIREMENTS / "build.in").read_text().splitlines()
              if line.strip() and not line.startswith("#")]
    assert sorted(map(str, map(Requirement, listed))) == sorted(map(str, map(Requirement, build))), \
        "deploy/requirements/build.in is pyproject.toml's [build-system] requires"
    locked, got = pins(REQUIREMENTS / "build.lock"), hashes(REQUIREMENTS / "build.lock")
    for text in build:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in locked and req.specifier.contains(locked[name]), f"build.lock: {text}: run scripts/lock"
    assert all(got.values()), "build.lock: every pin has its hashes"
