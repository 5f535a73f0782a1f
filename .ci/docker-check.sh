#!/usr/bin/env bash
# CI step "docker-compose up, for real": build the images and run the whole system with docker-compose on an
# isolated engine, as a user would on a fresh host, and check from the host that the control loop runs.
#
#   .ci/docker-check.sh
#
# Stages: refuse unless every service uses network_mode: host (and builds use network: host); start an isolated
# dockerd in a temp dir (../shared/ci); build the stand-in python:3.11-slim; docker-compose build: one image per
# role (deploy/Dockerfile), each one's size printed, and no dangling image left; each image holds its services'
# packages and not the others' heavy ones; up -d; wait for every healthcheck; `marble status` over zenoh shows the cycles advancing, every service alive and zero
# collisions; SIGKILL one axis worker's process and see compose restart its container while the plant's deadline
# fallback brakes that axis and the loop keeps advancing; what the healthchecks cost the loop (braked periods as
# deployed and with one more check a second in every container, interleaved); SIGSTOP each service's process for
# 5 s (its healthcheck ends it, the restart policy restarts it; or it resumes at SIGCONT), docker pause an axis,
# docker kill the plant and the router (manual stops: docker-compose up -d brings them back), each timed and
# printed as a row of the faults table; a second robot (right, its own project and dashboard ports, no router of
# its own) up beside arm1 on arm1's router, both loops advancing, then its down leaves arm1 running; a third
# project's router, its port taken, says so, exits 0 and is not restarted; down; stop the engine. The engine is
# ALWAYS stopped
# and its directory removed (trap EXIT), on failure too. Prints the time of each stage.
#
# Environment: MARBLE_ROUTER_PORT (default 17447, so it never meets a router on the usual 7447; the next free
# port is taken if busy), MARBLE_DASHBOARD_WEB_PORT / MARBLE_DASHBOARD_GRPC_PORT (19090 / 19876),
# MARBLE_DOCKER_DIR (keep the engine's data there between runs: reuses the base image and the build cache;
# default: a fresh temp dir), MARBLE_RATE (default 500 here), MARBLE_LOWLATENCY, MARBLE_HEALTH_INTERVAL.
set -euo pipefail

ROOT=$(git -C "$(dirname "$0")" rev-parse --show-toplevel 2>/dev/null || (cd "$(dirname "$0")/.." && pwd))
cd "$ROOT"
SHARED_CI="$ROOT/../shared/ci"
[ -x "$SHARED_CI/dockerd-start.sh" ] || SHARED_CI=/work/shared/ci
if [ ! -x "$SHARED_CI/dockerd-start.sh" ]; then
  echo "docker-check: no shared/ci scripts beside the repository or in /work/shared/ci" >&2
  exit 1
fi
PY="$ROOT/.venv/bin/python"
MARBLE="$ROOT/.venv/bin/marble"
[ -x "$MARBLE" ] || { echo "docker-check: $MARBLE missing: run scripts/setup first" >&2; exit 1; }

export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-marble-ci}
export MARBLE_IMAGE_TAG=${MARBLE_IMAGE_TAG:-ci}
ROLES=(core plant dashboard ros2)  # the images: marble-<role>:$MARBLE_IMAGE_TAG (deploy/Dockerfile's MARBLE_ROLE)
RIGHT_PROJECT=$COMPOSE_PROJECT_NAME-right TAKEN_PROJECT=$COMPOSE_PROJECT_NAME-taken
export MARBLE_ROBOT=${MARBLE_ROBOT:-arm1}
export MARBLE_ROUTER_HOST=127.0.0.1 MARBLE_ROUTER_BIND=127.0.0.1 MARBLE_LISTEN=tcp/127.0.0.1:0
export MARBLE_LOWLATENCY=${MARBLE_LOWLATENCY:-false}
# 500 Hz: in containers the loop runs without SCHED_FIFO (the test machines' engine cannot grant it), and on a busy
# 2-core machine 1 kHz then misses most deadlines; this step checks the deployment, the benchmarks the timing.
export MARBLE_RATE=${MARBLE_RATE:-500}
export MARBLE_HEALTH_INTERVAL=${MARBLE_HEALTH_INTERVAL:-2s}
export COMPOSE_HTTP_TIMEOUT=${COMPOSE_HTTP_TIMEOUT:-300}
export COMPOSE_DOCKER_CLI_BUILD=0  # compose builds through the engine API: no legacy-builder banner per service
unset DOCKER_HOST  # only ever our own engine, set below

# --- timings and cleanup --------------------------------------------------------------------------------
T_START=$(date +%s.%N)
TIMINGS=()
STAGE=""
stage() { STAGE=$1; STAGE_T0=$(date +%s.%N); echo; echo "--- docker-check: $1"; }
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }
stage_done() { local t; t=$(elapsed "$STAGE_T0"); TIMINGS+=("$(printf '  %-44s %7s s' "$STAGE" "$t")"); echo "    done in $t s"; STAGE=""; }

WORK="" WORK_IS_TEMP=0 ENGINE=0 COMPOSE_UP=0 OTHERS_UP=0
cleanup() {
  local rc=$?
  set +e
  trap - EXIT INT TERM
  if [ "$rc" -ne 0 ]; then
    echo; echo "docker-check: FAILED (exit $rc)${STAGE:+ in stage: $STAGE}"
    if [ "$COMPOSE_UP" = 1 ]; then
      echo "--- last log lines of every service"
      docker-compose logs --no-color --tail 15 2>&1 | tail -150
    fi
    if [ "$OTHERS_UP" = 1 ]; then
      for p in "$RIGHT_PROJECT" "$TAKEN_PROJECT"; do
        echo "--- last log lines of project $p"
        COMPOSE_PROJECT_NAME=$p docker-compose logs --no-color --tail 10 2>&1 | tail -80
      done
    fi
  fi
  if [ "$OTHERS_UP" = 1 ]; then
    for p in "$RIGHT_PROJECT" "$TAKEN_PROJECT"; do
      COMPOSE_PROJECT_NAME=$p docker-compose down --timeout 5 2>&1 | grep -v -e '^Stopping' -e '^Removing'
    done
  fi
  if [ "$COMPOSE_UP" = 1 ]; then
    docker-compose down --timeout 5 --remove-orphans 2>&1 | grep -v -e '^Stopping' -e '^Removing'
  fi
  if [ "$ENGINE" = 1 ] && [ -n "${DOCKER_HOST:-}" ]; then
    # whatever is still there (a down that failed): the engine is ours alone, so remove every container it has,
    # else a kept MARBLE_DOCKER_DIR would bring them back (restart policy) when the engine next starts
    docker ps -aq | xargs -r docker rm -f >/dev/null 2>&1
  fi
  if [ "$ENGINE" = 1 ]; then
    "$SHARED_CI/dockerd-stop.sh" "$WORK"
  fi
  if [ -n "$WORK" ]; then
    # anything the engine left mounted under WORK (deepest first), then the directory itself if it is ours
    findmnt -rn -o TARGET | grep -F "$WORK/" | sort -r | while read -r m; do umount -l "$m"; done
    if [ "$WORK_IS_TEMP" = 1 ]; then rm -rf "$WORK"; fi
  fi
  echo; echo "docker-check timings:"
  [ ${#TIMINGS[@]} -eq 0 ] || printf '%s\n' "${TIMINGS[@]}"
  printf '  %-44s %7s s\n' "total" "$(elapsed "$T_START")"
  [ "$rc" -eq 0 ] && echo "docker-check: OK"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- the refusal: host networking only --------------------------------------------------------------------
# Parses `docker-compose config` (merge keys and interpolation resolved) with PyYAML if present, else with a
# small reader of its normalised block layout (two-space indents, one key per line; .venv has no PyYAML).
check_host_network() {
  local cfg
  cfg=$(mktemp)
  if ! docker-compose config >"$cfg"; then rm -f "$cfg"; echo "docker-check: docker-compose config failed" >&2; exit 1; fi
  "$PY" - "$cfg" <<'PY' || { rm -f "$cfg"; exit 1; }
import sys


def normalised(text):
    """services -> {key: value, build: {...}} from `docker-compose config` output, without PyYAML."""
    services, cur, in_services, in_build = {}, None, False, False
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        indent = len(line) - len(line.lstrip(" "))
        key, _, val = s.partition(":")
        key, val = key.strip().strip("'\""), val.strip().strip("'\"")
        if indent == 0:
            in_services, cur = key == "services", None
        elif in_services and indent == 2:
            cur, in_build = key, False
            services[cur] = {}
        elif in_services and cur is not None and indent == 4:
            in_build = key == "build"
            if in_build:
                services[cur]["build"] = {"context": val} if val else {}
            elif val:
                services[cur][key] = val
        elif in_services and cur is not None and indent == 6 and in_build:
            services[cur]["build"][key] = val
    return services


text = open(sys.argv[1]).read()
try:
    import yaml
except ImportError:
    services = normalised(text)
else:
    services = (yaml.safe_load(text) or {}).get("services") or {}
if not services:
    sys.exit("docker-check: no services found in docker-compose config")
bad = []
for name, svc in sorted(services.items()):
    mode = svc.get("network_mode", "unset")
    if str(mode) != "host":
        bad.append(f"{name}: network_mode is {mode!r}, not host")
    build = svc.get("build")
    if build is not None and (not isinstance(build, dict) or str(build.get("network", "")) != "host"):
        bad.append(f"{name}: build.network is not host")
if bad:
    print("docker-check: REFUSING to run: every service must use host networking on these machines "
          "(no bridge traffic is allowed here):", file=sys.stderr)
    print("\n".join("  " + b for b in bad), file=sys.stderr)
    sys.exit(1)
print(f"docker-check: {len(services)} services, all with network_mode: host: {' '.join(sorted(services))}")
PY
  rm -f "$cfg"
}

stage "compose file: host networking only"
CHECKED=0
if command -v docker-compose >/dev/null; then check_host_network; CHECKED=1; fi
stage_done

# --- ports: never collide with a marble already running on this host ---------------------------------------
port_busy() { ss -Hltn "sport = :$1" 2>/dev/null | grep -q .; }
free_port() { local p=$1; while port_busy "$p"; do p=$((p + 1)); done; echo "$p"; }
MARBLE_ROUTER_PORT=$(free_port "${MARBLE_ROUTER_PORT:-17447}")
MARBLE_DASHBOARD_WEB_PORT=$(free_port "${MARBLE_DASHBOARD_WEB_PORT:-19090}")
MARBLE_DASHBOARD_GRPC_PORT=$(free_port "${MARBLE_DASHBOARD_GRPC_PORT:-19876}")
export MARBLE_ROUTER_PORT MARBLE_DASHBOARD_WEB_PORT MARBLE_DASHBOARD_GRPC_PORT
ROUTER="tcp/127.0.0.1:$MARBLE_ROUTER_PORT"
echo "docker-check: router on $ROUTER, robot $MARBLE_ROBOT, $MARBLE_RATE Hz, project $COMPOSE_PROJECT_NAME;" \
  "load average $(cut -d ' ' -f 1-3 /proc/loadavg)"

# The dashboard is part of the system once it exists; until then the check runs everything else.
SERVICES=(router plant axis0 axis1 axis2 perception supervisor)
if [ -f marble/services/dashboard/__main__.py ]; then
  SERVICES+=(dashboard)
else
  echo "docker-check: marble/services/dashboard has no __main__.py yet: running without the dashboard service"
fi

# --- engine ------------------------------------------------------------------------------------------------
stage "start an isolated dockerd"
if [ -n "${MARBLE_DOCKER_DIR:-}" ]; then
  WORK=$(mkdir -p "$MARBLE_DOCKER_DIR" && cd "$MARBLE_DOCKER_DIR" && pwd)
else
  WORK=$(mktemp -d /tmp/marble-docker-check.XXXXXX); WORK_IS_TEMP=1
fi
ENGINE=1
START_OUT=$("$SHARED_CI/dockerd-start.sh" "$WORK")
EXPORT_LINE=$(printf '%s\n' "$START_OUT" | tail -n 1)
case "$EXPORT_LINE" in
  "export DOCKER_HOST=unix://$WORK/docker.sock") eval "$EXPORT_LINE" ;;
  *) echo "docker-check: dockerd-start.sh did not print the DOCKER_HOST export: $START_OUT" >&2; exit 1 ;;
esac
echo "docker-check: engine at $DOCKER_HOST ($(docker version --format '{{.Server.Version}}'))," \
  "$(docker-compose version --short 2>/dev/null || docker-compose version | head -n 1)"
LEFTOVERS=$(docker ps -aq)
if [ -n "$LEFTOVERS" ]; then  # from an earlier run in a kept MARBLE_DOCKER_DIR
  echo "docker-check: removing $(echo "$LEFTOVERS" | wc -l) containers left by an earlier run"
  echo "$LEFTOVERS" | xargs docker rm -f >/dev/null
fi
stage_done
if [ "$CHECKED" = 0 ]; then stage "compose file: host networking only"; check_host_network; stage_done; fi

stage "base image python:3.11-slim (stand-in)"
"$SHARED_CI/base-image.sh" python:3.11-slim
stage_done

stage "docker-compose build (one image per role)"
# A kept MARBLE_DOCKER_DIR holds the images of an earlier run: dangling ones are removed first, and the ones this
# build replaces lose their tag (dangling then, and removed); any other dangling image is a build stage left
# behind, a failure. One service per role is built (the others run the same image): building the core image once
# per service would also supersede it within the run if a source file changed meanwhile (a shared tree).
BEFORE_DANGLING=$(docker images -q --no-trunc -f dangling=true)
if [ -n "$BEFORE_DANGLING" ]; then
  echo "docker-check: removing $(echo "$BEFORE_DANGLING" | wc -l) dangling images of an earlier run"
  echo "$BEFORE_DANGLING" | xargs docker rmi >/dev/null
fi
OLD_IMAGES=$(for r in "${ROLES[@]}"; do docker images -q --no-trunc "marble-$r:$MARBLE_IMAGE_TAG"; done | sort -u)
docker-compose build --quiet router plant "${SERVICES[@]:7}"  # core, plant, and the dashboard once it exists
docker-compose --profile ros2 build --quiet ros2-bridge  # not run here (no ROS 2 machine), but built and checked
SUPERSEDED=() LEFT_DANGLING=()
while read -r id; do
  [ -n "$id" ] || continue
  if grep -qxF "$id" <<<"$OLD_IMAGES"; then SUPERSEDED+=("$id"); else LEFT_DANGLING+=("$id"); fi
done < <(docker images -q --no-trunc -f dangling=true)
if [ ${#SUPERSEDED[@]} -gt 0 ]; then
  echo "docker-check: removing ${#SUPERSEDED[@]} images of an earlier run that this build replaced"
  docker rmi "${SUPERSEDED[@]}" >/dev/null
fi
for r in "${ROLES[@]}"; do
  label=$(docker image inspect -f '{{index .Config.Labels "org.marble.role"}}' "marble-$r:$MARBLE_IMAGE_TAG")
  [ "$label" = "$r" ] || { echo "docker-check: marble-$r:$MARBLE_IMAGE_TAG is labelled role '$label'" >&2; exit 1; }
done
echo "docker-check: images (docker image ls; shared layers stored once):"
docker image ls --format '{{.Repository}}:{{.Tag}}  {{.Size}}  ({{.ID}})' | grep -E "^marble-[a-z0-9]+:$MARBLE_IMAGE_TAG " \
  | sed 's/^/  /'
echo "docker-check: all images on the engine together: $(docker system df --format '{{.Type}} {{.Size}}' | awk '$1 == "Images" {print $2}')" \
  "(the python:3.11-slim stand-in included)"
if [ ${#LEFT_DANGLING[@]} -gt 0 ]; then
  echo "docker-check: the build left ${#LEFT_DANGLING[@]} dangling images (docker images -f dangling=true):" >&2
  docker images -f dangling=true >&2
  exit 1
fi
echo "docker-check: no dangling image (docker images -f dangling=true is empty)"
stage_done

# Each image, run as compose runs it: what its services import is there, the others' heavy packages are not
# (tests/test_image_roles.py checks the same in the source tree), and its CMD (marble --help) runs.
stage "each image holds its services' packages, and not the heavy ones it does not need"
image_check() {  # image_check ROLE 'import ...' 'absent packages'
  local img="marble-$1:$MARBLE_IMAGE_TAG"
  docker run --rm --network host "$img" python -c "
import importlib.util, sys
$2
present = [m for m in '$3'.split() if importlib.util.find_spec(m) is not None]
sys.exit(f'$img has {present}') if present else print('docker-check: $img: imports its services; lacks $3')"
  docker run --rm --network host "$img" >/dev/null || { echo "docker-check: $img: marble --help failed" >&2; exit 1; }
}
image_check core "import zenoh, marble.services.axis, marble.services.router, marble.services.supervisor, marble.services.perception
from marble.robot import load; load('panda')" "exudyn rerun pyarrow matplotlib PIL rosbags mcap"
image_check plant "import exudyn, marble.services.plant.service
from marble.robot import load; load('ur5')" "rerun pyarrow matplotlib rosbags mcap"
image_check dashboard "import rerun, marble.services.dashboard.recorder" "exudyn matplotlib rosbags mcap"
image_check ros2 "import marble.services.ros2, marble.ros2.bridge
from rosbags.typesys import Stores, get_typestore; get_typestore(Stores.ROS2_HUMBLE)" "exudyn rerun pyarrow matplotlib mcap"
stage_done

# --- run -----------------------------------------------------------------------------------------------------
stage "docker-compose up -d"
COMPOSE_UP=1
docker-compose up -d --no-build "${SERVICES[@]}"
stage_done

# Container ids, looked up once by compose's labels (a restart keeps the id); one `docker inspect` per poll:
# docker-compose itself costs ~0.5 s of CPU per call, which a polling loop would take from the control loop.
declare -A CID=()
load_cids() {  # load_cids PROJECT [PREFIX]: CID[PREFIX<service>] for each container of that compose project
  local service id
  while read -r service id; do CID[${2:-}$service]=$id; done < <(docker ps -a --no-trunc \
    --filter "label=com.docker.compose.project=$1" --format '{{.Label "com.docker.compose.service"}} {{.ID}}')
}
load_cids "$COMPOSE_PROJECT_NAME"
for s in "${SERVICES[@]}"; do [ -n "${CID[$s]:-}" ] || { echo "docker-check: no container for $s" >&2; exit 1; }; done
cid() { echo "${CID[$1]}"; }
health_of() { docker inspect -f '{{.State.Status}}/{{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}' "$@"; }
last_check() { docker inspect -f '{{range .State.Health.Log}}{{.Output}}{{end}}' "$(cid "$1")" | tail -n 1; }
# An unhealthy or restarting container may still recover (a starved healthcheck times out): wait until TIMEOUT_S.
wait_healthy() {  # wait_healthy TIMEOUT_S SERVICE...: prints each service's time to healthy
  local timeout=$1; shift
  local t0=$SECONDS i n ids=() states=()
  declare -A seen=()
  for s in "$@"; do ids+=("$(cid "$s")"); done
  while :; do
    mapfile -t states < <(health_of "${ids[@]}")
    n=0
    for i in "${!ids[@]}"; do
      s=${*:i+1:1}
      case "${states[i]}" in
        running/healthy)
          n=$((n + 1))
          [ -n "${seen[$s]:-}" ] || { seen[$s]=1; echo "docker-check: $s healthy after $((SECONDS - t0)) s"; } ;;
        dead/*)
          echo "docker-check: $s is ${states[i]}; its last healthcheck said: $(last_check "$s")" >&2
          return 1 ;;
      esac
    done
    [ "$n" -eq $# ] && return 0
    if [ $((SECONDS - t0)) -ge "$timeout" ]; then
      for i in "${!ids[@]}"; do
        s=${*:i+1:1}
        echo "docker-check: $s: ${states[i]}; last healthcheck: $(last_check "$s")" >&2
      done
      echo "docker-check: not every service healthy after $timeout s" >&2
      return 1
    fi
    sleep 2
  done
}

stage "wait until every service is healthy"
wait_healthy 150 "${SERVICES[@]}"
stage_done

# `marble status` from the host, as a zenoh client of the compose router.
LL=(); case "${MARBLE_LOWLATENCY,,}" in 1|true|yes|on) LL=(--lowlatency) ;; esac
status() {  # status OUTFILE [ROBOT]: 2 s of liveliness, health and deadline reports
  "$MARBLE" status --json --robot "${2:-$MARBLE_ROBOT}" --connect "$ROUTER" --wait 2 "${LL[@]}" >"$1" || true
}
# check_loop PHASE NOW.json [BEFORE.json]: every service alive on the bus, zero collisions, and the cycles
# advancing (since BEFORE, taken a few seconds earlier: a busy machine can stall the plant for a moment);
# prints the figures. Phase after-crash: axis1 was braked in between; recovered: axis1's efforts are on time again.
check_loop() {
  "$PY" - "$@" "${SERVICES[*]}" <<'PY'
import json, sys

phase, now_path, *rest = sys.argv[1:]
services = rest[-1].split()
before = json.load(open(rest[0])) if len(rest) == 2 else None
now = json.load(open(now_path))
dl, sup = now.get("deadline"), now["services"].get("supervisor", {})
problems = []
missing = sorted(set(services) - {"router"} - set(now["alive"]))
if missing:
    problems.append(f"not alive on the bus: {missing}")
if not dl:
    problems.append("no deadline report from the plant")
figures = sup.get("figures", {})
if "collisions" not in figures:
    problems.append("no supervisor health figures")
elif figures["collisions"] != 0:
    problems.append(f"supervisor counts {figures['collisions']:g} collisions")
elif figures.get("speed_bound_violations", 0) != 0:  # since the supervisor (re)started
    problems.append(f"supervisor counts {figures['speed_bound_violations']:g} states faster than their energy bound")
b = before.get("deadline") if before else None
if dl and b:
    if dl["cycles"] <= b["cycles"]:
        problems.append(f"cycles did not advance since the previous check ({b['cycles']} -> {dl['cycles']})")
    if phase == "after-crash" and dl["brake"][1] <= b["brake"][1]:
        problems.append(f"axis1 was never braked while its container was down (brake {b['brake']} -> {dl['brake']})")
    if phase == "recovered" and dl["on_time"][1] <= b["on_time"][1]:
        problems.append(f"axis1 answers no efforts after its restart (on time {b['on_time']} -> {dl['on_time']})")
elif dl and before is not None:
    problems.append("no deadline report in the previous check")
if dl:
    c = max(1, dl["cycles"])
    print(f"docker-check [{phase}]: {dl['cycles']} cycles at {dl['rate_hz']:g} Hz, t = {dl['t_s']:.1f} s, "
          f"missed {dl['cycles_missed']} ({100 * dl['cycles_missed'] / c:.1f} %), braked {dl['brake']}, "
          f"on time {dl['on_time']}, p50/p99 {dl['latency_us']['p50']:.0f}/{dl['latency_us']['p99']:.0f} us; "
          "supervisor: " + ", ".join(f"{k} {v:.3g}" for k, v in sorted(figures.items())) + f"; alive {now['alive']}")
    if phase == "running" and dl["cycles_missed"] > 0.2 * c:
        print(f"docker-check [{phase}]: NOTE: {100 * dl['cycles_missed'] / c:.0f} % of the cycles missed a deadline: "
              "the machine is busy (no SCHED_FIFO in these containers); this step checks the deployment, "
              "not the timing")
if problems:
    if dl and dl["cycles_missed"] > 0.2 * max(1, dl["cycles"]):
        with open("/proc/loadavg") as f:
            load = f.read().split()[0]
        problems.append(f"NOTE: {100 * dl['cycles_missed'] / max(1, dl['cycles']):.0f} % of the cycles missed their "
                        f"deadline (load average {load} on this machine): a starved loop is braked and safe-stopped, "
                        "and the sweeping invader can then hit the held arm; rerun on a quieter machine")
    sys.exit(f"docker-check [{phase}]: " + "; ".join(problems))
PY
}

stage "loop runs (marble status over zenoh)"
status "$WORK/s1.json"
check_loop started "$WORK/s1.json"
sleep 3
status "$WORK/s2.json"
check_loop running "$WORK/s2.json" "$WORK/s1.json"
stage_done

# `docker kill` (and `docker-compose kill`) counts as a manual stop: the engine never restarts such a container,
# whatever its policy. A crash does: SIGKILL the axis worker's own process (the child of the container's init).
stage "crash axis1 (SIGKILL its process): compose restarts it"
AXIS_CID=$(cid axis1)
RESTARTS0=$(docker inspect -f '{{.RestartCount}}' "$AXIS_CID")
INIT_PID=$(docker inspect -f '{{.State.Pid}}' "$AXIS_CID")
AXIS_PID=$(ps -o pid= --ppid "$INIT_PID" | head -n 1 | tr -d ' ')
[ -n "$AXIS_PID" ] || { echo "docker-check: no process under axis1's init ($INIT_PID)" >&2; exit 1; }
echo "docker-check: axis1 process $AXIS_PID ($(ps -o args= -p "$AXIS_PID")): SIGKILL"
KILL_T0=$(date +%s.%N)
kill -KILL "$AXIS_PID"
for _ in $(seq 1 300); do
  [ "$(docker inspect -f '{{.RestartCount}} {{.State.Running}}' "$AXIS_CID")" = "$((RESTARTS0 + 1)) true" ] && break
  sleep 0.1
done
[ "$(docker inspect -f '{{.RestartCount}}' "$AXIS_CID")" -gt "$RESTARTS0" ] || { echo "docker-check: axis1 was not restarted" >&2; exit 1; }
echo "docker-check: axis1 container restarted after $(elapsed "$KILL_T0") s"
# back on the bus: its liveliness token again, the plant's efforts on time again
for _ in $(seq 1 30); do
  status "$WORK/s3.json"
  "$PY" -c 'import json,sys; sys.exit("axis1" not in json.load(open(sys.argv[1]))["alive"])' "$WORK/s3.json" && break
done
echo "docker-check: axis1 alive on the bus again $(elapsed "$KILL_T0") s after the kill"
check_loop after-crash "$WORK/s3.json" "$WORK/s2.json"
sleep 1
status "$WORK/s4.json"
check_loop recovered "$WORK/s4.json" "$WORK/s3.json"
wait_healthy 60 axis1
stage_done

# --- what the healthchecks cost the loop: braked axis periods with the checks as deployed, and with one more
# check a second in every container (the deployed interval is MARBLE_HEALTH_INTERVAL, 2 s), interleaved A B A B
braked() {  # braked OUT.json: braked axis-periods and cycles, now
  "$PY" -c 'import json,sys; d=json.load(open(sys.argv[1]))["deadline"]; print(sum(d["brake"]), d["cycles"])' "$1"
}
cpu_jiffies() { awk '/^cpu /{print $2+$3+$4+$6+$7+$8}' /proc/stat; }
stage "healthcheck cost A/B: braked periods as run here (a check every $MARBLE_HEALTH_INTERVAL), and with 1 more exec/s in every container"
HC_ROWS=()
for round in 1 2; do
  for variant in deployed extra; do
    status "$WORK/h0.json"; read -r b0 c0 < <(braked "$WORK/h0.json"); j0=$(cpu_jiffies); n=0
    t_end=$((SECONDS + 15))
    while [ $SECONDS -lt $t_end ]; do
      if [ "$variant" = extra ]; then
        # what a check costs is docker exec's own work; the check's payload (a read and a stat) is next to nothing
        for s in "${SERVICES[@]}"; do docker exec "$(cid "$s")" cat /tmp/marble-health >/dev/null 2>&1 & done
        n=$((n + ${#SERVICES[@]}))
      fi
      sleep 1
    done
    wait
    j1=$(cpu_jiffies); status "$WORK/h1.json"; read -r b1 c1 < <(braked "$WORK/h1.json")
    HC_ROWS+=("$(awk -v v="$variant" -v r="$round" -v db=$((b1 - b0)) -v dc=$((c1 - c0)) -v n="$n" -v dj=$((j1 - j0)) \
      -v hz="$(getconf CLK_TCK)" 'BEGIN { printf "  round %d %-9s %6d cycles, braked axis-periods %5d (%.2f %% of cycles x axes), %3d extra checks, machine CPU %.2f cores", r, v, dc, db, 100 * db / (3 * (dc > 0 ? dc : 1)), n, dj / hz / 15 }')")
    echo "docker-check: ${HC_ROWS[-1]}"
  done
done
stage_done

# --- faults as compose users meet them; each prints one row of the faults table (docs/deploy.md) -------------
FAULT_ROWS=()
proc_of() {  # the service's own process: the child of its container's init
  local init; init=$(docker inspect -f '{{.State.Pid}}' "$(cid "$1")")
  ps -o pid= --ppid "$init" | head -n 1 | tr -d ' '
}
restarts_of() { docker inspect -f '{{.RestartCount}}' "$(cid "$1")"; }
# seconds from T0 (date +%s.%N) to the first supervisor log line after T0 containing TEXT, or "-"
said_after() {
  docker logs --timestamps --since "$(( ${1%.*} - 1 ))" "$(cid supervisor)" 2>&1 | "$PY" -c '
import datetime, sys
t0, text = float(sys.argv[1]), sys.argv[2]
for line in sys.stdin:
    try:
        t = datetime.datetime.fromisoformat(line.split()[0][:26] + "+00:00").timestamp()
    except (ValueError, IndexError):
        continue
    if t >= t0 and text in line:
        print(f"{t - t0:.2f}")
        break
else:
    print("-")' "$1" "$2"
}
# wait_loop PHASE: the loop advances again with every service alive and zero collisions (within 60 s)
wait_loop() {
  local phase=$1 i
  status "$WORK/f0.json"
  for i in $(seq 1 20); do
    sleep 1
    status "$WORK/f1.json"
    if check_loop "$phase" "$WORK/f1.json" "$WORK/f0.json" >"$WORK/f.out" 2>&1; then cat "$WORK/f.out"; return 0; fi
    cp "$WORK/f1.json" "$WORK/f0.json"
  done
  cat "$WORK/f.out"; return 1
}
# hang SERVICE [SECONDS]: SIGSTOP its process for SECONDS (5), then SIGCONT unless its healthcheck ended it meanwhile
# (a process not refreshing its health file for 5 s is ended by the second check after that; the restart policy
# restarts the container)
hang() {
  local svc=$1 for_s=${2:-5} pid r0 t0 t_restart="-" t_healthy resumed=0 how
  wait_healthy 90 "$svc" >/dev/null
  pid=$(proc_of "$svc"); r0=$(restarts_of "$svc")
  [ -n "$pid" ] || { echo "docker-check: no process in $svc" >&2; return 1; }
  t0=$(date +%s.%N)
  kill -STOP "$pid" || { echo "docker-check: $svc's process $pid is gone (restarted meanwhile?)" >&2; return 1; }
  while awk -v a="$(elapsed "$t0")" -v b="$for_s" 'BEGIN { exit !(a < b) }'; do
    if [ "$(restarts_of "$svc")" != "$r0" ]; then t_restart=$(elapsed "$t0"); break; fi
    sleep 0.2
  done
  if [ "$t_restart" = "-" ] && kill -CONT "$pid" 2>/dev/null; then resumed=1; fi
  if [ "$resumed" = 0 ] && [ "$t_restart" = "-" ]; then
    for _ in $(seq 1 300); do
      if [ "$(restarts_of "$svc")" != "$r0" ]; then t_restart=$(elapsed "$t0"); break; fi
      sleep 0.2
    done
  fi
  wait_healthy 90 "$svc" >/dev/null
  t_healthy=$(elapsed "$t0")
  wait_loop "after-hang-$svc"
  if [ "$resumed" = 1 ]; then how="resumed at SIGCONT (not restarted)"
  else how="ended by its healthcheck, its container restarted after $t_restart s"; fi
  FAULT_ROWS+=("$(printf '| SIGSTOP %-10s %2s s | %5s | %s | %5s | %5s |' "$svc" "$for_s" \
    "$(said_after "$t0" "$svc lost its liveliness")" "$how" "$(said_after "$t0" "$svc is back")" "$t_healthy")")
  echo "docker-check: ${FAULT_ROWS[-1]}"
}

stage "hung services: SIGSTOP each process for 5 s (its healthcheck ends it; the restart policy restarts it)"
for svc in axis2 plant perception supervisor router "${SERVICES[@]:7}"; do hang "$svc"; done
stage_done

stage "hung for good: axis2 SIGSTOPped with no SIGCONT (its healthcheck ends it; the restart policy restarts it)"
hang axis2 40
case "${FAULT_ROWS[-1]}" in
  *"ended by its healthcheck"*) ;;
  *) echo "docker-check: axis2 stopped for good was not ended by its healthcheck" >&2; exit 1 ;;
esac
stage_done

stage "docker pause axis0 for 5 s, then unpause"
T0=$(date +%s.%N)
docker pause "$(cid axis0)" >/dev/null
sleep 5
docker unpause "$(cid axis0)" >/dev/null
wait_healthy 60 axis0 >/dev/null
wait_loop after-pause
FAULT_ROWS+=("$(printf '| docker pause axis0 5 s | %5s | resumed at unpause | %5s | %5s |' "$(said_after "$T0" "axis0 lost its liveliness")" \
  "$(said_after "$T0" "axis0 is back")" "$(elapsed "$T0")")")
echo "docker-check: ${FAULT_ROWS[-1]}"
stage_done

# `docker kill` is a manual stop: the engine restarts no such container, whatever its policy (by design: the
# operator asked for it). The loop stays safe without it, and `docker-compose up -d` brings it back.
for svc in plant router; do
  stage "docker kill $svc; docker-compose up -d brings it back"
  status "$WORK/k0.json"
  T0=$(date +%s.%N)
  docker kill "$(cid "$svc")" >/dev/null
  sleep 3
  state=$(docker inspect -f '{{.State.Status}} {{.State.ExitCode}}' "$(cid "$svc")")
  echo "docker-check: 3 s after docker kill, $svc is $state (not restarted: a manual stop)"
  if [ "$svc" = plant ]; then  # the others, seen through the router: the axes hold, nothing moves
    status "$WORK/k.json"
    "$PY" - "$WORK/k.json" <<'PY'
import json, sys
now = json.load(open(sys.argv[1]))
axes = {k: v for k, v in now["services"].items() if k.startswith("axis")}
print(f"docker-check: meanwhile alive {now['alive']}; axes: "
      + ", ".join(f"{k} {v.get('status')} ({v.get('detail', '')[:40]})" for k, v in sorted(axes.items())))
PY
  fi
  T1=$(date +%s.%N)
  docker-compose up -d --no-build "$svc" 2>&1 | grep -v -e 'is up-to-date' -e '^Starting' || true
  wait_healthy 90 "$svc" >/dev/null
  wait_loop "after-kill-$svc"
  if [ "$svc" = router ]; then  # the loop flows peer to peer: the plant kept stepping while no router ran
    status "$WORK/k1.json"
    "$PY" - "$WORK/k0.json" "$WORK/k1.json" "$(elapsed "$T0")" <<'PY'
import json, sys
a, b = (json.load(open(p))["deadline"] for p in sys.argv[1:3])
wall = float(sys.argv[3])
share = (b["cycles"] - a["cycles"]) / (b["rate_hz"] * wall)
print(f"docker-check: while the router was down the plant stepped {b['cycles'] - a['cycles']} cycles in {wall:.1f} s "
      f"({100 * share:.0f} % of real time)")
if b["cycles"] < a["cycles"] or share < 0.3:
    sys.exit("docker-check: the loop did not keep running without the router")
PY
  fi
  FAULT_ROWS+=("$(printf '| docker kill %-6s | %5s | not restarted (manual stop); docker-compose up -d | %5s | %5s after up -d |' "$svc" \
    "$(said_after "$T0" "$svc lost its liveliness")" "$(said_after "$T1" "$svc is back")" "$(elapsed "$T1")")")
  echo "docker-check: ${FAULT_ROWS[-1]}"
  stage_done
done

# `docker stop` is the same manual stop, SIGTERM first: the axis says it is stopping and exits 0; the plant brakes
# its joint meanwhile, and `docker-compose up -d` brings it back.
stage "docker stop axis1; docker-compose up -d brings it back"
RESTARTS1=$(docker inspect -f '{{.RestartCount}}' "$(cid axis1)")
T0=$(date +%s.%N)
docker stop "$(cid axis1)" >/dev/null
state=$(docker inspect -f '{{.State.Status}} {{.State.ExitCode}}' "$(cid axis1)")
echo "docker-check: docker stop axis1 returned after $(elapsed "$T0") s; axis1 is $state (not restarted: a manual stop)"
sleep 3
state=$(docker inspect -f '{{.State.Status}} {{.State.ExitCode}} {{.RestartCount}}' "$(cid axis1)")
if [ "$state" != "exited 0 $RESTARTS1" ]; then
  echo "docker-check: 3 s after docker stop, axis1 is '$state', not 'exited 0 $RESTARTS1' (a clean exit, no restart)" >&2
  exit 1
fi
T1=$(date +%s.%N)
docker-compose up -d --no-build axis1 2>&1 | grep -v -e 'is up-to-date' -e '^Starting' || true
wait_healthy 90 axis1 >/dev/null
wait_loop "after-stop-axis1"
FAULT_ROWS+=("$(printf '| docker stop axis1  | %5s | not restarted (manual stop); docker-compose up -d | %5s | %5s after up -d |' \
  "$(said_after "$T0" "axis1 lost its liveliness")" "$(said_after "$T1" "axis1 is back")" "$(elapsed "$T1")")")
echo "docker-check: ${FAULT_ROWS[-1]}"
stage_done

# --- two robots under compose (docs/deploy.md, "Two robots under compose") ---------------------------------------
# The second robot is the same compose file as another project (-p right) with its own robot name and dashboard
# ports, and without a router: --no-deps keeps compose from starting the router its services depend on, and they
# connect to the one on MARBLE_ROUTER_PORT, arm1's.
ROBOT_ROWS=()
RIGHT_SERVICES=("${SERVICES[@]:1}")  # every service but the router
RIGHT_WEB=$(free_port $((MARBLE_DASHBOARD_WEB_PORT + 1)))
RIGHT_GRPC=$(free_port $((MARBLE_DASHBOARD_GRPC_PORT + 1)))
right() {
  COMPOSE_PROJECT_NAME=$RIGHT_PROJECT MARBLE_ROBOT=right MARBLE_DASHBOARD_WEB_PORT=$RIGHT_WEB \
    MARBLE_DASHBOARD_GRPC_PORT=$RIGHT_GRPC docker-compose "$@"
}
restarts_all() { local s; for s in "$@"; do restarts_of "$s"; done | tr '\n' ' '; }
stage "second robot: right (project $RIGHT_PROJECT, no router) up beside arm1 on arm1's router"
ARM1_RESTARTS=$(restarts_all "${SERVICES[@]}")
status "$WORK/r_a0.json"; TA0=$(date +%s.%N)
T0=$(date +%s.%N)
OTHERS_UP=1
right up -d --no-build --no-deps "${RIGHT_SERVICES[@]}"
T_UP=$(elapsed "$T0")
load_cids "$RIGHT_PROJECT" right/
for s in "${RIGHT_SERVICES[@]}"; do [ -n "${CID[right/$s]:-}" ] || { echo "docker-check: no container for right's $s" >&2; exit 1; }; done
[ -z "${CID[right/router]:-}" ] || { echo "docker-check: project $RIGHT_PROJECT started a router of its own" >&2; exit 1; }
echo "docker-check: right's ${#RIGHT_SERVICES[@]} containers created in $T_UP s (no router); dashboard ports $RIGHT_WEB/$RIGHT_GRPC"
wait_healthy 150 "${RIGHT_SERVICES[@]/#/right/}"
T_HEALTHY=$(elapsed "$T0")
status "$WORK/r_b0.json" right; TB0=$(date +%s.%N)
sleep 3
status "$WORK/r_b1.json" right; TB1=$(date +%s.%N)
check_loop right-running "$WORK/r_b1.json" "$WORK/r_b0.json"
T_LOOPING=$(elapsed "$T0")
status "$WORK/r_a1.json"; TA1=$(date +%s.%N)
check_loop arm1-beside-right "$WORK/r_a1.json" "$WORK/r_a0.json"
[ "$(restarts_all "${SERVICES[@]}")" = "$ARM1_RESTARTS" ] || { echo "docker-check: an arm1 container restarted meanwhile" >&2; exit 1; }
# each robot's cycles between two reports against its rate over the wall time between them (arm1: from before
# right's up -d to after its loop ran), and the share of those cycles that missed their deadline
ROBOT_FIGS=$("$PY" - "$WORK/r_a0.json" "$WORK/r_a1.json" "$TA0" "$TA1" "$WORK/r_b0.json" "$WORK/r_b1.json" "$TB0" "$TB1" <<'PY'
import json, sys
def share(p0, p1, t0, t1):
    x, y = (json.load(open(p))["deadline"] for p in (p0, p1))
    n, wall = y["cycles"] - x["cycles"], float(t1) - float(t0)
    return (f"{n} cycles in {wall:.1f} s wall ({100 * n / (y['rate_hz'] * wall):.0f} % of real time), missed "
            f"{100 * (y['cycles_missed'] - x['cycles_missed']) / max(1, n):.0f} %")
print(f"arm1 {share(*sys.argv[1:5])}; right {share(*sys.argv[5:9])}")
PY
)
ROBOT_ROWS+=("$(printf '| right up beside arm1 (no router) | up -d %s s, all healthy %s s, loop seen advancing %s s | %s |' "$T_UP" "$T_HEALTHY" "$T_LOOPING" "$ROBOT_FIGS")")
echo "docker-check: ${ROBOT_ROWS[-1]}"
stage_done

stage "down of right leaves arm1 running"
T0=$(date +%s.%N)
right down --timeout 10 2>&1 | grep -v -e '^Stopping' -e '^Removing' || true
T_DOWN=$(elapsed "$T0")
LEFT=$(docker ps -aq --filter "label=com.docker.compose.project=$RIGHT_PROJECT" | wc -l)
[ "$LEFT" -eq 0 ] || { echo "docker-check: $LEFT containers of $RIGHT_PROJECT left after its down" >&2; exit 1; }
mapfile -t STATES < <(for s in "${SERVICES[@]}"; do health_of "$(cid "$s")"; done)
for i in "${!SERVICES[@]}"; do
  [ "${STATES[i]}" = running/healthy ] || { echo "docker-check: arm1's ${SERVICES[i]} is ${STATES[i]} after right's down" >&2; exit 1; }
done
[ "$(restarts_all "${SERVICES[@]}")" = "$ARM1_RESTARTS" ] || { echo "docker-check: an arm1 container restarted" >&2; exit 1; }
wait_loop arm1-after-right-down
ROBOT_ROWS+=("$(printf '| down of right | %s s, %s containers left | arm1: every container running and healthy, none restarted, the loop advancing |' "$T_DOWN" "$LEFT")")
echo "docker-check: ${ROBOT_ROWS[-1]}"
stage_done

# A second full project on the same router port: its router cannot listen, says so and exits 0 (--if-taken stop),
# and restart: on-failure leaves it down. Only its router is started here: its other services would connect to the
# router that holds the port (arm1's) and run as robot MARBLE_ROBOT beside it, which the stage above checks.
stage "a project whose router port is taken: its router says so, exits 0 and stays down"
T0=$(date +%s.%N)
COMPOSE_PROJECT_NAME=$TAKEN_PROJECT MARBLE_ROBOT=taken docker-compose up -d --no-build router
load_cids "$TAKEN_PROJECT" taken/
TAKEN_CID=${CID[taken/router]:?no router container in $TAKEN_PROJECT}
T_EXIT="-"
for _ in $(seq 1 300); do
  if [ "$(docker inspect -f '{{.State.Status}}' "$TAKEN_CID")" = exited ]; then T_EXIT=$(elapsed "$T0"); break; fi
  sleep 0.2
done
[ "$T_EXIT" != "-" ] || { echo "docker-check: the router of $TAKEN_PROJECT did not exit within 60 s" >&2; exit 1; }
sleep 10  # on-failure would restart a failure within 0.1-0.2 s
read -r T_STATUS T_CODE T_RESTARTS < <(docker inspect -f '{{.State.Status}} {{.State.ExitCode}} {{.RestartCount}}' "$TAKEN_CID")
SAID=$(docker logs "$TAKEN_CID" 2>&1 | grep -m 1 "the port is taken" || true)
echo "docker-check: its router: $T_STATUS, exit code $T_CODE, RestartCount $T_RESTARTS, 10 s after it exited; it said: ${SAID:-nothing}"
[ "$T_STATUS $T_CODE $T_RESTARTS" = "exited 0 0" ] || { echo "docker-check: the router of $TAKEN_PROJECT was restarted or failed" >&2; exit 1; }
[ -n "$SAID" ] || { echo "docker-check: the router of $TAKEN_PROJECT did not say that its port is taken" >&2; exit 1; }
[ "$(health_of "$(cid router)")" = running/healthy ] || { echo "docker-check: arm1's router is not healthy" >&2; exit 1; }
wait_loop arm1-beside-taken-router
COMPOSE_PROJECT_NAME=$TAKEN_PROJECT docker-compose down --timeout 5 2>&1 | grep -v -e '^Stopping' -e '^Removing' || true
OTHERS_UP=0
ROBOT_ROWS+=("$(printf '| router of a project whose port is taken | exited %s s after up -d, exit code %s | RestartCount %s 10 s later; arm1 looping |' "$T_EXIT" "$T_CODE" "$T_RESTARTS")")
echo "docker-check: ${ROBOT_ROWS[-1]}"
stage_done

echo
echo "docker-check healthcheck cost (15 s windows):"
printf '%s\n' "${HC_ROWS[@]}"
echo "docker-check faults table (seconds from the fault): | fault | supervisor saw it lost | what brought it back | supervisor saw it back | healthy and looping again |"
printf '%s\n' "${FAULT_ROWS[@]}"
echo "docker-check two robots under compose: | case | times | figures |"
printf '%s\n' "${ROBOT_ROWS[@]}"

stage "docker-compose down"
DOWN_T0=$(date +%s.%N)
docker-compose down --timeout 10 --remove-orphans
COMPOSE_UP=0
echo "docker-check: every container stopped and removed in $(elapsed "$DOWN_T0") s"
LEFT=$(docker ps -aq | wc -l)
[ "$LEFT" -eq 0 ] || { echo "docker-check: $LEFT containers left after down" >&2; exit 1; }
stage_done
