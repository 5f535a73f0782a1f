# Real-time scheduling for the axis workers the UR5 adds (axis3..axis5), beside deploy/compose.realtime.yml
# (the plant and axis0..axis2), with the arm's own override:
#
#   MARBLE_RT_PRIORITY=50 docker-compose -f docker-compose.yml -f deploy/compose.ur5.yml \
#       -f deploy/compose.realtime.yml -f deploy/compose.realtime.ur5.yml up
#
# An override can only add to services a file before it defines, so the added axes get their limit here, not in
# compose.realtime.yml (tests/test_compose_models.py checks that every axis of every arm is covered). What the limit
# needs of the engine: deploy/compose.realtime.yml.
services:
  axis3:
    ulimits: {rtprio: 99}
  axis4:
    ulimits: {rtprio: 99}
  axis5:
    ulimits: {rtprio: 99}
