# marble: the distributed impedance-control loop, one container per process, on one host.
#
#   docker-compose up          build the images (first time, 1.5-5 min) and run the invader demo; the
#                              dashboard's ready line prints where to look, by default
#                              http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy
#   docker-compose down        stop and remove everything (a few seconds)
#
# This file runs the paper's 3-axis arm (rrp). Another arm adds its axes and tells every service its model:
#   docker-compose -f docker-compose.yml -f deploy/compose.panda.yml up     (7 axes; deploy/compose.ur5.yml: 6)
# A second robot on this one's router (its own project, robot name and dashboard ports; no router of its own):
#   MARBLE_ROBOT=right MARBLE_DASHBOARD_WEB_PORT=9091 MARBLE_DASHBOARD_GRPC_PORT=9877 \
#     docker-compose -p right up -d --no-deps plant axis0 axis1 axis2 perception supervisor dashboard
# (docs/deploy.md, "Two robots under compose"; `docker-compose -p right down` stops that robot only).
#
# Needs docker-compose >= 1.28 (v1) or Docker Compose v2: this file uses the Compose Specification (no
# `version:` key) with extension fields and YAML merge keys.
#
# Every service uses host networking: no NAT or bridge on the real-time path (state -> axis -> effort in a
# fraction of a millisecond), and zenoh endpoints are plain host addresses. All traffic stays on 127.0.0.1
# unless you change the endpoints below.
#
# Configuration by environment (shell or a .env file beside this one), with defaults:
#   MARBLE_ROBOT=arm1              the <robot> in marble/<robot>/... keys
#   MARBLE_RATE=1000               axis rate, Hz (plant and supervisor)
#   MARBLE_SCENARIO=invaders       invaders | crowd | free | soak (perception and supervisor)
#   MARBLE_LOWLATENCY=false        zenoh low-latency transport, set on every node, router included
#   MARBLE_RT_PRIORITY=0           SCHED_FIFO priority for the plant and the axes (e.g. 50; 0: normal scheduling);
#                                  needs the RLIMIT_RTPRIO of deploy/compose.realtime.yml, else they say it was
#                                  refused and run with normal scheduling
#   MARBLE_ROUTER_HOST=127.0.0.1   where the services find the router
#   MARBLE_ROUTER_PORT=7447        the router's port
#   MARBLE_ROUTER_BIND=127.0.0.1   the address the router listens on (0.0.0.0 to serve other hosts)
#   MARBLE_LISTEN=tcp/127.0.0.1:0  each service's own peer endpoint (tcp/0.0.0.0:0 across hosts)
#   MARBLE_DASHBOARD_WEB_PORT=9090 the dashboard's web viewer (its ready line in the log prints the full address)
#   MARBLE_DASHBOARD_GRPC_PORT=9876 the dashboard's Rerun data port
#   MARBLE_DASHBOARD_BIND=127.0.0.1 the data port's address (0.0.0.0 to watch from another machine)
#   MARBLE_HEALTH_INTERVAL=        how often each container's healthcheck runs (unset: 9.7-12.5 s, a different
#                                  interval per service, so that the checks drift apart instead of firing together;
#                                  set: that one for all): each costs ~45 ms of the machine's CPU (docker exec
#                                  itself); a service hung for 5 s is ended by the second check after that
#   MARBLE_LEASE_MS=300            zenoh link lease: a hung process is declared gone after about this long
#   MARBLE_IMAGE_TAG=latest        the tag of the images: marble-<role>:<tag>, one image per role (below)
# Running across several hosts: README.md, "Running across several hosts"; zenoh configs in deploy/zenoh/.

x-marble: &marble
  network_mode: host
  init: true  # PID 1 forwards SIGTERM and reaps: `down` takes a second, not 10 s per container
  restart: unless-stopped
  stop_grace_period: 5s
  logging:
    driver: json-file
    options: {max-size: 10m, max-file: "3"}

# One image per role (deploy/Dockerfile, MARBLE_ROLE): each service runs the one that holds what it imports and no
# more (tests/test_image_roles.py; sizes in docs/deploy.md). core: router, axes, perception, supervisor; plant: +
# Exudyn and libGL; dashboard: + Rerun; ros2: + rosbags.
x-build: &build
  context: .
  dockerfile: deploy/Dockerfile
  network: host

x-core: &core
  <<: *marble
  image: marble-core:${MARBLE_IMAGE_TAG:-latest}
  build: {<<: *build, args: {MARBLE_ROLE: core}}

# Every process joins the bus through the router; a peer also listens on a port of its own for direct links.
x-bus-env: &bus-env
  MARBLE_ROBOT: ${MARBLE_ROBOT:-arm1}
  MARBLE_MODEL: rrp  # the arm every service computes for; deploy/compose.<model>.yml sets another (and its axes)
  MARBLE_CONNECT: tcp/${MARBLE_ROUTER_HOST:-127.0.0.1}:${MARBLE_ROUTER_PORT:-7447}
  MARBLE_LISTEN: ${MARBLE_LISTEN:-tcp/127.0.0.1:0}
  MARBLE_LOWLATENCY: ${MARBLE_LOWLATENCY:-false}
  MARBLE_LEASE_MS: ${MARBLE_LEASE_MS:-300}
  MARBLE_HEALTH_FILE: /tmp/marble-health

x-rt-env: &rt-env
  <<: *bus-env
  MARBLE_RT_PRIORITY: ${MARBLE_RT_PRIORITY:-0}

# Healthy = the service says it does its job, in the file it rewrites with every health message (0.5 s):
# deploy/healthcheck.sh reads a line and a file's age (no Python, no zenoh session: the old check's 0.3 s of CPU
# braked the loop; what is left is docker exec's own ~45 ms of CPU per check). A verdict never depends on another
# service: a dead router leaves the others healthy. A process found stale (no refresh for 5 s: hung, SIGSTOP) or stuck
# by two checks in a row is ended by its check (SIGKILL: a failure), and the restart policy (unless-stopped; the
# router's on-failure) starts it again: compose itself never restarts an unhealthy container.
x-health: &health
  test: ["CMD", "sh", "/opt/marble-deploy/healthcheck.sh"]
  interval: ${MARBLE_HEALTH_INTERVAL:-10s}
  timeout: 5s
  retries: 2
  start_period: 60s

services:
  # A router port that is taken (another robot's router, another project's: docs/deploy.md, "Two robots under
  # compose") is said in its log and the router exits 0 (--if-taken stop), which on-failure does not restart: it
  # stays down instead of restarting for ever. A crash, or its healthcheck's kill of a hung router, is a failure.
  router:
    <<: *core
    command: ["python", "-m", "marble.services.router", "--if-taken", "stop",
              "--listen", "tcp/${MARBLE_ROUTER_BIND:-127.0.0.1}:${MARBLE_ROUTER_PORT:-7447}"]
    restart: on-failure
    environment:
      <<: *bus-env
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-9.7s}"}

  plant:
    <<: *marble
    image: marble-plant:${MARBLE_IMAGE_TAG:-latest}
    build: {<<: *build, args: {MARBLE_ROLE: plant}}
    command: ["python", "-m", "marble.services.plant", "--rate", "${MARBLE_RATE:-1000}"]
    environment:
      <<: *rt-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-10s}"}

  axis0:
    <<: *core
    command: ["python", "-m", "marble.services.axis", "--axis", "0"]
    environment:
      <<: *rt-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-10.3s}"}

  axis1:
    <<: *core
    command: ["python", "-m", "marble.services.axis", "--axis", "1"]
    environment:
      <<: *rt-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-10.6s}"}

  axis2:
    <<: *core
    command: ["python", "-m", "marble.services.axis", "--axis", "2"]
    environment:
      <<: *rt-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-10.9s}"}

  perception:
    <<: *core
    command: ["python", "-m", "marble.services.perception", "--scenario", "${MARBLE_SCENARIO:-invaders}"]
    environment:
      <<: *bus-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-11.3s}"}

  # Compose mode: supervises (targets -> impedance commands, deadline watch, safe stop, liveliness) but never
  # spawns; the containers are the processes and compose restarts a dead one.
  supervisor:
    <<: *core
    command: ["python", "-m", "marble.services.supervisor",
              "--scenario", "${MARBLE_SCENARIO:-invaders}", "--rate", "${MARBLE_RATE:-1000}"]
    environment:
      <<: *bus-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-11.7s}"}

  dashboard:
    <<: *marble
    image: marble-dashboard:${MARBLE_IMAGE_TAG:-latest}
    build: {<<: *build, args: {MARBLE_ROLE: dashboard}}
    # Its ready line prints the viewer's address (another free port is taken if one of these is busy). It lowers
    # its own priority (nice 5): it costs ~40 % of a core and is never on the real-time path.
    command: ["python", "-m", "marble.services.dashboard",
              "--web-port", "${MARBLE_DASHBOARD_WEB_PORT:-9090}", "--grpc-port", "${MARBLE_DASHBOARD_GRPC_PORT:-9876}",
              "--bind", "${MARBLE_DASHBOARD_BIND:-127.0.0.1}"]
    environment:
      <<: *bus-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-12.1s}"}

  # Optional, off by default: `docker-compose --profile ros2 up` adds it. The robot as a ROS 2 node on rmw_zenoh
  # (JointState on /joint_states, PoseStamped on /<robot>/end_point_pose, goals on /<robot>/goal_pose): a ROS 2
  # machine with RMW_IMPLEMENTATION=rmw_zenoh_cpp whose session connects to this router sees it (docs/ros2.md).
  ros2-bridge:
    <<: *marble
    image: marble-ros2:${MARBLE_IMAGE_TAG:-latest}
    build: {<<: *build, args: {MARBLE_ROLE: ros2}}
    profiles: ["ros2"]
    network_mode: host
    command: ["python", "-m", "marble.services.ros2", "--domain-id", "${ROS_DOMAIN_ID:-0}"]
    environment:
      <<: *bus-env
    depends_on: [router]
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-12.5s}"}
