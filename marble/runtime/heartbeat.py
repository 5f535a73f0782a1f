"""A file that says whether this service does its job, for a container's healthcheck.

The health messages rewrite it (at most every 0.25 s, ``BEAT_MIN_S`` in marble.runtime.service, and at once
when the verdict changes), atomically (a new file renamed over the old): one line,

    ok <pid> <detail>           the service does its job
    stuck <pid> <detail>        it runs but does not do its job (its status is ``degraded``: a plant that does not
                                step, a supervisor that sees states but sends no command)

so the check (``deploy/healthcheck.sh``) reads a line and the file's age: a shell and a stat, no Python and no zenoh
session (a check that opened one cost 0.3-0.4 s of CPU and braked the loop while it ran). A stale file means a
process that stopped running (hung, SIGSTOP); the check then ends that process by its pid, and the container's
restart policy brings the service back. A service never judges itself by another one's death: the plant steps
whether or not the axes answer (the deadline brakes them), an axis is working whether or not states come.

Off unless a path is given (``--health-file``, ``$MARBLE_HEALTH_FILE``): compose sets it, ``marble up`` does not.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)

HEALTH_FILE_ENV = "MARBLE_HEALTH_FILE"


class Heartbeat:
    def __init__(self, path: str) -> None:
        self.path = path
        self._tmp = f"{path}.{os.getpid()}.tmp"
        self._pid = os.getpid()
        self.error: str | None = None  # why the last write failed, else None

    def beat(self, working: bool, detail: str) -> bool:
        """Write the verdict; False (and ``error`` set, logged when it starts failing) if it could not be written."""
        line = f"{'ok' if working else 'stuck'} {self._pid} {' '.join(detail.split())[:300]}\n"
        try:
            with open(self._tmp, "w", encoding="utf-8") as f:
                f.write(line)
            os.replace(self._tmp, self.path)
        except OSError as exc:
            if self.error is None:
                log.warning("cannot write the health file %s: %s", self.path, exc.strerror)
            self.error = f"cannot write the health file {self.path}: {exc.strerror}"
            return False
        self.error = None
        return True


def read(path: str) -> tuple[bool, int, str]:
    """``(working, pid, detail)`` of a heartbeat file (a test's and a tool's view of what the check reads)."""
    with open(path, encoding="utf-8") as f:
        verdict, pid, *rest = f.readline().rstrip("\n").split(" ", 2)
    if verdict not in ("ok", "stuck"):
        raise ValueError(f"{path}: not a heartbeat line (starts with {verdict!r})")
    return verdict == "ok", int(pid), rest[0] if rest else ""
