# Real-time scheduling for the plant and the axis workers: SCHED_FIFO for the non-root user of the image.
#
#   MARBLE_RT_PRIORITY=50 docker-compose -f docker-compose.yml -f deploy/compose.realtime.yml up
#
# RLIMIT_RTPRIO lets an unprivileged process ask for SCHED_FIFO up to that priority (no CAP_SYS_NICE needed).
# Raising the limit needs an engine with CAP_SYS_RESOURCE (any ordinary root dockerd); the machines that test
# marble lack it (runc: "error setting rlimit type 14"), so this file is not used by CI. Without it the services
# print "SCHED_FIFO refused" in their ready line and run with normal scheduling. Measured in prototypes at 1 kHz:
# SCHED_FIFO + lowlatency (MARBLE_LOWLATENCY=true) cut the cycle miss rate from 0.9-2.4 % to 0.18-0.9 %.
services:
  plant:
    ulimits: {rtprio: 99}
  axis0:
    ulimits: {rtprio: 99}
  axis1:
    ulimits: {rtprio: 99}
  axis2:
    ulimits: {rtprio: 99}
