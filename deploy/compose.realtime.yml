# Real-time scheduling for the plant and the axis workers: SCHED_FIFO for the non-root user of the image.
#
#   MARBLE_RT_PRIORITY=50 docker-compose -f docker-compose.yml -f deploy/compose.realtime.yml up
#
# RLIMIT_RTPRIO lets an unprivileged process ask for SCHED_FIFO up to that priority (no CAP_SYS_NICE needed).
# Raising the limit needs an engine with CAP_SYS_RESOURCE (any ordinary root dockerd); the machines that test
# marble lack it (runc: "error setting rlimit type 14"), so this file is not used by CI. Without it the services
# print "SCHED_FIFO refused" in their ready line and run with normal scheduling. Measured in prototypes at 1 kHz:
# SCHED_FIFO + lowlatency (MARBLE_LOWLATENCY=true) cut the cycle miss rate from 0.9-2.4 % to 0.18-0.9 %.
#
# The plant runs one priority level above the axes (MARBLE_PLANT_RT_PRIORITY, default 51), as `marble up` does:
# the loop's clock preempts an axis that is mid-answer. Outside containers the real-time services also hold the
# CPU wake-up latency at 0 us (/dev/cpu_dma_latency, root only: README, Performance); the image's non-root user
# cannot, so on the robot host hold it from outside the containers for the run, e.g. as root:
#   python3 -c "import os,signal; f=os.open('/dev/cpu_dma_latency', os.O_WRONLY); os.write(f, bytes(4)); signal.pause()"
services:
  plant:
    ulimits: {rtprio: 99}
    environment:
      MARBLE_RT_PRIORITY: ${MARBLE_PLANT_RT_PRIORITY:-51}
  axis0:
    ulimits: {rtprio: 99}
  axis1:
    ulimits: {rtprio: 99}
  axis2:
    ulimits: {rtprio: 99}
