#!/bin/sh
# A container's healthcheck: the service's own verdict, from the file it rewrites with every health message
# (every 0.5 s; marble/runtime/heartbeat.py). A read and a stat: no Python, no zenoh session.
#
#   healthcheck.sh [MAX_AGE_S [KILL_AFTER]]        (defaults 5 and 2)
#
# healthy    the file is at most MAX_AGE_S old and says "ok"
# unhealthy  no file yet (starting); or it says "stuck" (the service runs but does not do its job: a plant that
#            does not step, a supervisor that sees states and sends no command); or it is older than MAX_AGE_S
#            (the process does not run: hung, stopped)
# A service found stuck or stale by KILL_AFTER checks in a row is ended (SIGKILL, by the pid in the file): the
# container then exits and its restart policy starts the service again. Compose itself never restarts an
# unhealthy container; this is what acts on the check. A service whose own process is fine but whose peers
# died stays healthy: no verdict depends on another service.
f=${MARBLE_HEALTH_FILE:-/tmp/marble-health}
max=${1:-5}  # the file is rewritten every 0.5 s; its age counts in whole seconds
kill_after=${2:-2}
fails="$f.fails"
if [ ! -f "$f" ]; then
  echo "no health file $f yet: starting"
  exit 1
fi
mtime=$(stat -c %Y "$f")
# A file older than this container's start (PID 1's) is the previous process's, left by a restart: its pid may
# be the new process's now. Not a verdict: starting.
btime=$(awk '/^btime/ {print $2}' /proc/stat)
started=$(( btime + $(cut -d ' ' -f 22 /proc/1/stat) / $(getconf CLK_TCK) ))
if [ "$mtime" -lt "$started" ]; then
  rm -f "$f" "$fails"
  echo "the health file is from before this container started: starting"
  exit 1
fi
age=$(( $(date +%s) - mtime ))
read -r verdict pid detail < "$f"
if [ "$age" -le "$max" ] && [ "$verdict" = ok ]; then
  rm -f "$fails"
  echo "ok: $detail"
  exit 0
fi
n=$(( $(cat "$fails" 2>/dev/null || echo 0) + 1 ))
echo "$n" > "$fails"
if [ "$age" -gt "$max" ]; then
  why="its health file is $age s old (more than $max s): process $pid is hung or stopped"
else
  why="it says it does not do its job: $detail"
fi
if [ "$n" -ge "$kill_after" ]; then
  echo "$why; check $n in a row: ending process $pid so that the restart policy starts it again"
  kill -KILL "$pid" 2>/dev/null
else
  echo "$why (check $n in a row)"
fi
exit 1
