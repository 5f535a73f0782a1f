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
        s = copy.deepcopy(s)
        intervals = (s["healthcheck"].pop("interval"), expected["healthcheck"].pop("interval"))
        assert s == expected, f"{model}'s {name} differs from axis0 by more than its index and check interval"
        assert name == "axis0" or intervals[0] != intervals[1], "each its own check interval (staggered)"


@pytest.mark.parametrize("model", MODELS)
def test_by_default_no_two_services_check_their_health_at_the_same_interval(model):
    """Checks started together at one interval would fire together for ever (5 of 8 did, every ~11.5 s): each
    service has its own default interval, so they drift apart; $MARBLE_HEALTH_INTERVAL sets one for all."""
    intervals = [s["healthcheck"]["interval"] for s in services(model).values()]
    assert len(set(intervals)) == len(intervals), intervals
    assert all(i.startswith("${MARBLE_HEALTH_INTERVAL:-") for i in intervals), intervals


def test_every_shipped_arm_but_the_base_files_has_an_override():
    found = sorted(p.name for p in (ROOT / "deploy").glob("compose.*.yml") if not p.name.startswith("compose.realtime"))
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
    for n, s in merged.items():
        assert s["image"].startswith(f"marble-{role_of(n)}:"), f"{n} runs {s['image']}"
        assert s["build"]["args"] == {"MARBLE_ROLE": role_of(n)}, n


REALTIME = ROOT / "deploy" / "compose.realtime.yml"


def realtime_files(model: str) -> list[Path]:
    """The override files that give an arm's real-time services their scheduling limit, after its own."""
    return [REALTIME] + ([] if model == "rrp" else [ROOT / "deploy" / f"compose.realtime.{model}.yml"])


@pytest.mark.parametrize("model", MODELS)
def test_real_time_scheduling_covers_the_plant_and_every_axis_of_each_arm(model):
    """With the real-time overrides every process of the loop may ask for SCHED_FIFO (the limit), and the files name
    no service the arm does not run (an override that did would add a service with no image)."""
    merged = services(model)
    for f in realtime_files(model):
        over = _load(f)["services"]
        assert set(over) <= set(merged), f"{f.name} names services {model} does not run: {set(over) - set(merged)}"
        merged = _merge(merged, over)
    loop = {n: s for n, s in merged.items() if n == "plant" or n.startswith("axis")}
    assert len(loop) == describe(model).n + 1, sorted(loop)
    for n, s in loop.items():
        assert s.get("ulimits", {}).get("rtprio") == 99, f"{model}: {n} has no real-time limit: {s.get('ulimits')}"
        assert "MARBLE_RT_PRIORITY" in s["environment"], f"{model}: {n} is not told its priority"
    others = {n for n, s in merged.items() if "ulimits" in s} - set(loop)
    assert not others, f"only the loop's processes run real time: {others}"
    if shutil.which("docker-compose") is not None:  # and compose's own merge agrees
        files = [a for f in [BASE, *([] if model == "rrp" else [override(model)]), *realtime_files(model)]
                 for a in ("-f", str(f))]
        out = subprocess.run(["docker-compose", *files, "config"], cwd=ROOT, capture_output=True, text=True,
                             timeout=60, check=True).stdout
        theirs = YAML(typ="safe").load(out)["services"]
        assert {n for n, s in theirs.items() if s.get("ulimits", {}).get("rtprio") == 99} == set(loop)


# The image each service runs (deploy/Dockerfile's MARBLE_ROLE): what it imports and no more (tests/test_image_roles.py)
ROLE_OF = {"router": "core", "perception": "core", "supervisor": "core", "plant": "plant", "dashboard": "dashboard",
           "ros2-bridge": "ros2"}


def role_of(service: str) -> str:
    return "core" if service.startswith("axis") else ROLE_OF[service]


@pytest.mark.parametrize("model", MODELS)
def test_every_service_runs_the_image_of_its_role_built_for_that_role(model):
    for name, s in services(model).items():
        role = role_of(name)
        assert s["image"] == f"marble-{role}:${{MARBLE_IMAGE_TAG:-latest}}", f"{name} runs {s['image']}, not {role}'s"
        build = s["build"]
        assert build["args"] == {"MARBLE_ROLE": role}, f"{name} builds {build.get('args')}, not the {role} role"
        assert (build["context"], build["dockerfile"], build["network"]) == (".", "deploy/Dockerfile", "host"), name
        assert (ROOT / "deploy" / "requirements" / f"{role}.lock").exists(), f"{role}: no lock"


def test_the_router_says_a_taken_port_and_stays_down_the_others_come_back_unless_stopped():
    """``--if-taken stop`` exits 0 on a taken port (another project's router holds it), which ``on-failure`` does not
    restart; a crash or its healthcheck's SIGKILL is a failure, and is restarted."""
    for name, s in services("rrp").items():
        if name == "router":
            assert s["restart"] == "on-failure"
            assert s["command"][s["command"].index("--if-taken") + 1] == "stop"
        else:
            assert s["restart"] == "unless-stopped", name
