"""Compose runs every shipped arm: ``docker-compose.yml`` is the paper's 3-axis arm, and
``deploy/compose.<model>.yml`` adds that arm's other axis workers and tells every service its model. Read as YAML
(no docker needed); where ``docker-compose`` is installed, its own merge is checked too."""

from __future__ import annotations

import copy
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from ruamel.yaml import YAML

from marble.robot import MODELS, describe

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "docker-compose.yml"


def override(model: str) -> Path:
    return ROOT / "deploy" / f"compose.{model}.yml"


def _load(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = YAML(typ="safe").load(path.read_text())
    return data


def _merge(base: Any, over: Any) -> Any:
    """Compose's merge of an override, as far as these files use it: mappings key by key, anything else replaced."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(over)


def services(model: str) -> dict[str, Any]:
    """The services ``docker-compose -f docker-compose.yml [-f deploy/compose.<model>.yml]`` runs."""
    base = _load(BASE)["services"]
    return base if model == "rrp" else _merge(base, _load(override(model))["services"])


def _axes(svcs: dict[str, Any]) -> dict[str, Any]:
    return {name: s for name, s in svcs.items() if name.startswith("axis")}


@pytest.mark.parametrize("model", MODELS)
def test_each_model_runs_exactly_its_axes_each_with_its_own_index(model):
    n = describe(model).n
    axes = _axes(services(model))
    assert sorted(axes) == sorted(f"axis{i}" for i in range(n)), f"{model} has {n} axes: one service each"
    for i in range(n):
        cmd = axes[f"axis{i}"]["command"]
        assert cmd[cmd.index("--axis") + 1] == str(i), f"axis{i} must run --axis {i}, runs {cmd}"


@pytest.mark.parametrize("model", MODELS)
def test_every_service_is_checked_by_the_file_it_writes_itself(model):
    """No check opens a zenoh session or starts Python (issue 20): the shell check reads the service's own file."""
    for name, s in services(model).items():
        assert s["healthcheck"]["test"] == ["CMD", "sh", "/opt/marble-deploy/healthcheck.sh"], name
        assert s["environment"].get("MARBLE_HEALTH_FILE") == "/tmp/marble-health", name


@pytest.mark.parametrize("model", MODELS)
def test_every_service_is_told_the_model(model):
    for name, s in services(model).items():
        assert s["environment"].get("MARBLE_MODEL") == model, f"{name} runs {s['environment'].get('MARBLE_MODEL')}"
        assert "--model" not in s["command"], f"{name}'s command names a model: the environment is the one place"


@pytest.mark.parametrize("model", [m for m in MODELS if m != "rrp"])
def test_an_added_axis_is_the_base_files_axis0_with_another_index(model):
    """The override cannot use the base file's anchors, so it copies axis0's settings: they must not drift."""
    svcs = services(model)
    for name, s in _axes(svcs).items():
        i = name.removeprefix("axis")
        expected = copy.deepcopy(svcs["axis0"])
        expected["command"] = [i if c == "0" else c for c in expected["command"]]
        assert s == expected, f"{model}'s {name} differs from axis0 by more than its index"


def test_every_shipped_arm_but_the_base_files_has_an_override():
    found = sorted(p.name for p in (ROOT / "deploy").glob("compose.*.yml") if p.name != "compose.realtime.yml")
    assert found == sorted(f"compose.{m}.yml" for m in MODELS if m != "rrp"), "one override per shipped arm"


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed")
@pytest.mark.parametrize("model", [m for m in MODELS if m != "rrp"])
def test_docker_compose_merges_the_override_as_this_test_reads_it(model):
    """``docker-compose config`` needs no engine: compose's own merge gives the same services and models."""
    out = subprocess.run(["docker-compose", "-f", str(BASE), "-f", str(override(model)), "config"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    merged = YAML(typ="safe").load(out)["services"]
    assert sorted(merged) == sorted(services(model)), "the same services"
    assert {n: s["environment"]["MARBLE_MODEL"] for n, s in merged.items()} == dict.fromkeys(merged, model)
    ours = _axes(services(model))
    assert {n: s["command"] for n, s in _axes(merged).items()} == {n: s["command"] for n, s in ours.items()}
