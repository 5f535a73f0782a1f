# The 7-axis Franka Panda under compose: the base file's services told the model, and the axis workers it has beyond
# the base's three (axis0..axis2).
#
#   docker-compose -f docker-compose.yml -f deploy/compose.panda.yml up
#   docker-compose -f docker-compose.yml -f deploy/compose.panda.yml down
#
# Every setting of docker-compose.yml holds (MARBLE_RATE, MARBLE_SCENARIO, ...). The axes added here are the base
# file's axis0 with another index (an override file cannot use the base file's anchors, hence the copy below;
# tests/test_compose_models.py checks that they agree). Seven axis processes need more than two cores to keep
# real time (docs/deploy.md, "Another arm"; short of them the supervisor stops the arm safely).
# Real-time scheduling: deploy/compose.realtime.yml (the plant and axis0..axis2) and deploy/compose.realtime.panda.yml.

x-axis: &axis
  image: marble-core:${MARBLE_IMAGE_TAG:-latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
    network: host
    args: {MARBLE_ROLE: core}
  network_mode: host
  init: true
  restart: unless-stopped
  stop_grace_period: 5s
  logging:
    driver: json-file
    options: {max-size: 10m, max-file: "3"}
  depends_on: [router]

x-axis-env: &axis-env
  MARBLE_ROBOT: ${MARBLE_ROBOT:-arm1}
  MARBLE_CONNECT: tcp/${MARBLE_ROUTER_HOST:-127.0.0.1}:${MARBLE_ROUTER_PORT:-7447}
  MARBLE_LISTEN: ${MARBLE_LISTEN:-tcp/127.0.0.1:0}
  MARBLE_LOWLATENCY: ${MARBLE_LOWLATENCY:-false}
  MARBLE_LEASE_MS: ${MARBLE_LEASE_MS:-300}
  MARBLE_HEALTH_FILE: /tmp/marble-health
  MARBLE_RT_PRIORITY: ${MARBLE_RT_PRIORITY:-0}
  MARBLE_MODEL: panda

x-health: &health
  test: ["CMD", "sh", "/opt/marble-deploy/healthcheck.sh"]
  interval: ${MARBLE_HEALTH_INTERVAL:-10s}
  timeout: 5s
  retries: 2
  start_period: 60s

x-model: &model
  environment: {MARBLE_MODEL: panda}

services:
  router: *model
  plant: *model
  axis0: *model
  axis1: *model
  axis2: *model
  perception: *model
  supervisor: *model
  dashboard: *model
  ros2-bridge: *model

  axis3:
    <<: *axis
    command: ["python", "-m", "marble.services.axis", "--axis", "3"]
    environment: *axis-env
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-11.1s}"}

  axis4:
    <<: *axis
    command: ["python", "-m", "marble.services.axis", "--axis", "4"]
    environment: *axis-env
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-11.5s}"}

  axis5:
    <<: *axis
    command: ["python", "-m", "marble.services.axis", "--axis", "5"]
    environment: *axis-env
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-11.9s}"}

  axis6:
    <<: *axis
    command: ["python", "-m", "marble.services.axis", "--axis", "6"]
    environment: *axis-env
    healthcheck: {<<: *health, interval: "${MARBLE_HEALTH_INTERVAL:-12.3s}"}
