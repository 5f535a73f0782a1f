"""Each Docker image role holds what its services import, and only the services that need a heavy package get it
(issue 20): the core image (router, axes, perception, supervisor) has no Exudyn, Rerun, pyarrow or matplotlib.

The services and their roles are docker-compose.yml's (``build.args.MARBLE_ROLE``, ``python -m MODULE``); a role's
packages are ``deploy/requirements/<role>.lock``. Imports are lazy here (``marble --help`` loads no zenoh), so
running a service with ``--help`` proves little. Two checks, with no bus:

- statically, every module of marble that a service can reach, following imports at any depth (inside functions
  too), imports only packages its role's lock installs;
- for real, in a fresh interpreter whose ``sys.meta_path`` refuses every package of requirements.lock that the role
  lacks (as if it were not installed): each of those modules imports, the service's ``python -m`` parses
  ``--help``, ``marble --help`` (every image's CMD) runs, and the rigid-body math of a non-paper arm loads.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest
from packaging.utils import canonicalize_name
from ruamel.yaml import YAML
from test_lock import pins

ROOT = Path(__file__).resolve().parents[1]
REQUIREMENTS = ROOT / "deploy" / "requirements"
# What no service of these roles may import (the point of the slim images), whatever the locks say.
NEVER = {"core": {"exudyn", "rerun", "pyarrow", "matplotlib", "PIL", "rosbags", "mcap"},
         "plant": {"rerun", "pyarrow", "matplotlib", "rosbags", "mcap"},
         "dashboard": {"exudyn", "matplotlib", "rosbags", "mcap"},
         "ros2": {"exudyn", "rerun", "pyarrow", "matplotlib", "mcap"}}


def compose_services() -> dict[str, tuple[str, str]]:
    """service -> (role, the module it runs), from docker-compose.yml."""
    data: dict[str, Any] = YAML(typ="safe").load((ROOT / "docker-compose.yml").read_text())
    out = {}
    for name, s in data["services"].items():
        cmd = s["command"]
        out[name] = (s["build"]["args"]["MARBLE_ROLE"], cmd[cmd.index("-m") + 1])
    return out


@cache
def _dists_of_import() -> dict[str, set[str]]:
    """import name -> the distributions that install it. Like ``metadata.packages_distributions()``, but it also
    sees into cmeel's prefix (pin installs ``pinocchio`` under ``cmeel.prefix/lib/python3.11/site-packages``)."""
    out: dict[str, set[str]] = {}
    for dist in metadata.distributions():
        for f in dist.files or ():
            parts = f.parts
            if parts and parts[0] == "cmeel.prefix" and "site-packages" in parts:
                parts = parts[parts.index("site-packages") + 1:]
            if len(parts) < 1 or parts[0] in ("..", "__pycache__") or parts[0].endswith((".dist-info", ".data")):
                continue
            top = parts[0].split(".")[0] if len(parts) == 1 else parts[0]
            if top and not top.endswith(".pth") and top.isidentifier():
                out.setdefault(top, set()).add(canonicalize_name(dist.metadata["Name"]))
    return out


def import_names(dists: set[str]) -> set[str]:
    """The top-level import names these distributions install (as this environment, requirements-test.lock, has
    them)."""
    return {name for name, of in _dists_of_import().items() if of & dists}


def role_dists(role: str) -> set[str]:
    return set(pins(REQUIREMENTS / f"{role}.lock"))


def lacking(role: str) -> set[str]:
    """The import names of requirements.lock's packages that the role's image does not install."""
    return import_names(set(pins(ROOT / "requirements.lock")) - role_dists(role)) - import_names(role_dists(role))


def _module_file(name: str) -> Path | None:
    p = ROOT.joinpath(*name.split("."))
    for f in (p / "__init__.py", p.with_suffix(".py")):
        if f.exists():
            return f
    return None


def _imports(name: str) -> list[tuple[str, int]]:
    """Every module an ``import`` of this module names, at any depth (a function's body too), with its line."""
    path = _module_file(name)
    assert path is not None, name
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.append((base, node.lineno))
            out += [(f"{base}.{a.name}", node.lineno) for a in node.names]  # `from pkg import module`
    return out


def reach(module: str) -> tuple[set[str], dict[str, list[str]]]:
    """The marble modules ``python -m module`` can import, and each third-party package they import -> where."""
    start = f"{module}.__main__" if _module_file(f"{module}.__main__") else module
    seen: set[str] = set()
    third: dict[str, list[str]] = {}
    todo = [start]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [p for i in range(1, len(parts)) if _module_file(p := ".".join(parts[:i]))]  # its packages run first
        for name, line in _imports(m):
            top = name.partition(".")[0]
            if top == "marble":
                if _module_file(name):
                    todo.append(name)
            elif top and top not in sys.stdlib_module_names and top != "__future__":
                third.setdefault(top, []).append(f"{m}:{line}")
    return seen, third


SERVICES = compose_services()


def test_every_role_of_compose_has_its_list_and_lock():
    for name, (role, _) in SERVICES.items():
        assert (REQUIREMENTS / f"{role}.in").exists() and (REQUIREMENTS / f"{role}.lock").exists(), name
        assert role in NEVER, f"{name}: role {role} has no entry in NEVER"


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_every_package_a_service_can_import_is_in_its_image(service):
    role, module = SERVICES[service]
    _, third = reach(module)
    have = import_names(role_dists(role))
    missing = {top: where for top, where in third.items() if top not in have}
    assert not missing, (f"{service} ({role} image) imports packages its image lacks: {missing}; add them to "
                         f"deploy/requirements/{role}.in (scripts/lock), or import them only where they are used")
    heavy = {top: where for top, where in third.items() if top in NEVER[role]}
    assert not heavy, f"{service} ({role} image) imports {heavy}, which its image must not need"


def test_the_slim_images_lack_the_heavy_packages():
    for role, never in NEVER.items():
        assert not import_names(role_dists(role)) & never, f"deploy/requirements/{role}.lock installs {never}"


_BLOCKED_RUN = r"""
import importlib, importlib.abc, runpy, sys
blocked = set(sys.argv[1].split(","))
early = sorted(m for m in sys.modules if m.partition(".")[0] in blocked)
assert not early, f"imported before the blocker (a .pth file?): {early}"


class NotInThisImage(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in blocked:
            raise ModuleNotFoundError(f"No module named {name!r} (not in this image)", name=name)
        return None


sys.meta_path.insert(0, NotInThisImage())
role, module, *modules = sys.argv[2:]
for m in modules:
    if not m.endswith(".__main__"):
        importlib.import_module(m)
for main, argv in ((module, [module, "--help"]), ("marble", ["marble", "--help"])):
    sys.argv = argv
    try:
        runpy.run_module(main, run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        assert exc.code in (0, None), f"{argv}: exit {exc.code}"
from marble.robot import load
load("panda")
print("imported", len(modules), "modules")
"""


@pytest.mark.parametrize(("role", "module"), sorted(set(SERVICES.values())), ids=lambda v: v.rpartition(".")[2])
def test_every_service_module_loads_with_the_packages_its_image_lacks_refused(role, module):
    service = ", ".join(n for n, rm in SERVICES.items() if rm == (role, module))
    modules, _ = reach(module)
    blocked = lacking(role)
    assert NEVER[role] & import_names(set(pins(ROOT / "requirements.lock"))) <= blocked
    r = subprocess.run([sys.executable, "-c", _BLOCKED_RUN, ",".join(sorted(blocked)), role, module, *sorted(modules)],
                       cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, f"{service} in the {role} image (without {sorted(blocked)}):\n{r.stderr[-3000:]}"
    assert "imported" in r.stdout
