"""Several hosts on one machine: network namespaces joined by veth links, and faults on those links.

:class:`Hosts` makes one namespace per host (``a``, ``b``, ``c``), a veth pair between every two of them, and one
address per host on its own loopback (``192.0.2.101`` ... from the documentation range, routed over the direct
link), so a process that listens on its host's address is reached from the others over the veth between them and
nowhere else. Nothing is made in the machine's own namespace; closing (also on an error) ends every process left
in the namespaces and deletes them, which removes their veths and iptables rules with them.

Faults, each on one host's links (both directions):

* ``loss(host, p)``: iptables ``statistic --mode random`` drops a share ``p`` of the packets in and out;
* ``delay(host, d, jitter)``: this kernel has no netem, so every TCP packet in and out goes through an NFQUEUE to
  :func:`delay_main` (this file run as a script in that namespace), which releases it ``d`` ± ``jitter`` later,
  in order; its own lateness is measured and written out (``Delay.stats``);
* ``partition(host)`` / ``heal(host)``: its veths down / up.

``unavailable()`` says why namespaces cannot be made here (not root, no ``ip``, ...), for a skip.
"""

from __future__ import annotations

import contextlib
import ctypes
import heapq
import json
import os
import random
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

HOSTS = ("a", "b", "c")
NET = "192.0.2"  # RFC 5737 TEST-NET-1: never routed outside; here it exists only inside the namespaces
HOST_OCTET = {"a": 101, "b": 102, "c": 103}
# one /30 per link: (first host, second host) -> third octet base of the pair (.base+1 and .base+2)
LINKS = {("a", "b"): 0, ("b", "c"): 4, ("a", "c"): 8}
QUEUE_NUM = 7  # NFQUEUE number of the delay (per namespace: queues are per network namespace)


def sh(*argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    if check and done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {done.returncode}: {done.stderr.strip()[-2000:]}")
    return done


def unavailable() -> str | None:
    """Why namespaces cannot be used here, or None when they can (tried for real: one made and deleted)."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    for tool in ("ip", "iptables"):
        if shutil.which(tool) is None:
            return f"`{tool}` is not installed"
    name = f"mbl-probe-{os.getpid()}"
    made = sh("ip", "netns", "add", name, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    try:
        veth = sh("ip", "-n", name, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if veth.returncode != 0:
            return f"cannot make a veth pair: {veth.stderr.strip()}"
        ipt = sh("ip", "netns", "exec", name, "iptables", "-A", "INPUT", "-m", "statistic", "--mode", "random",
                 "--probability", "0.01", "-j", "DROP", check=False)
        if ipt.returncode != 0:
            return f"iptables (statistic match) does not work in a namespace: {ipt.stderr.strip()}"
    finally:
        sh("ip", "netns", "del", name, check=False)
    return None


def host_addr(host: str) -> str:
    return f"{NET}.{HOST_OCTET[host]}"


def _ifname(src: str, dst: str) -> str:
    return f"to-{dst}"  # inside namespace ``src``: its end of the veth to ``dst``


@dataclass
class Delay:
    """A running delay on one host's links; ``stats`` once stopped: what the delaying itself added."""

    host: str
    proc: subprocess.Popen[bytes]
    stats_path: Path
    stats: dict[str, float] = field(default_factory=dict)


class Hosts:
    """Three hosts (namespaces ``<prefix>-a`` ...), fully meshed by veths; a context manager that always cleans up."""

    def __init__(self, prefix: str | None = None, hosts: tuple[str, ...] = HOSTS) -> None:
        self.prefix = prefix or f"mbl{os.getpid()}"
        self.hosts = hosts
        self.procs: list[subprocess.Popen[bytes]] = []
        self.delays: dict[str, Delay] = {}
        self._made: list[str] = []

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def links(self, host: str) -> list[str]:
        """The interfaces of ``host`` that lead to the other hosts."""
        return [_ifname(host, o) for o in self.hosts if o != host]

    # --- making and removing -----------------------------------------------------------------------------

    def __enter__(self) -> Hosts:
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def _make(self) -> None:
        for h in self.hosts:
            sh("ip", "netns", "add", self.ns(h))
            self._made.append(self.ns(h))
            self.ip(h, "link", "set", "lo", "up")
            self.ip(h, "addr", "add", f"{host_addr(h)}/32", "dev", "lo")
        for (x, y), base in LINKS.items():
            if x not in self.hosts or y not in self.hosts:
                continue
            # made straight in the two namespaces: nothing appears in the machine's own, even for a moment
            sh("ip", "link", "add", _ifname(x, y), "netns", self.ns(x), "type", "veth", "peer", "name",
               _ifname(y, x), "netns", self.ns(y))
            for h, o, off in ((x, y, 1), (y, x, 2)):
                self.ip(h, "addr", "add", f"{NET}.{base + off}/30", "dev", _ifname(h, o))
                self.ip(h, "link", "set", _ifname(h, o), "up")
                # the other host's address is reached over the direct link only
                self.ip(h, "route", "add", f"{host_addr(o)}/32", "via", f"{NET}.{base + 3 - off}")

    def close(self) -> None:
        """Stop everything started in the namespaces and delete them (idempotent; never raises)."""
        for d in list(self.delays.values()):
            with contextlib.suppress(Exception):
                self._stop_delay(d)
        for p in self.procs:
            _stop(p)
        for name in self._made:
            pids = sh("ip", "netns", "pids", name, check=False).stdout.split()
            for pid in pids:  # whatever is left in a namespace of ours was started by us
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            for _ in range(50):
                if sh("ip", "netns", "del", name, check=False).returncode == 0:
                    break
                time.sleep(0.1)
        self._made.clear()

    # --- running things in a host ------------------------------------------------------------------------

    def ip(self, host: str, *args: str) -> str:
        return sh("ip", "-n", self.ns(host), *args).stdout

    def exec(self, host: str, *argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        return sh("ip", "netns", "exec", self.ns(host), *argv, check=check)

    def popen(self, host: str, argv: list[str], log: Path, cwd: Path | None = None) -> subprocess.Popen[bytes]:
        """Start ``argv`` in ``host``; its output goes to ``log`` (emptied first); stopped on close."""
        with open(log, "wb") as out:
            p = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *argv], cwd=cwd, stdin=subprocess.DEVNULL,
                                 stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs.append(p)
        return p

    def addresses(self, host: str) -> set[str]:
        """Every address of ``host``: its own (on its loopback) and its end of each veth (what it dials from)."""
        return {host_addr(host), *(self._peer_addr(o, host) for o in self.hosts if o != host)}

    def tcp_links(self, host: str, to: str) -> list[tuple[int, int]]:
        """(local port, remote port) of every established TCP connection between ``host`` and host ``to``."""
        out = self.exec(host, "ss", "-Htn", "state", "established").stdout
        theirs = self.addresses(to)
        links = []
        for line in out.splitlines():
            cols = line.split()
            if len(cols) >= 4 and cols[-1].rsplit(":", 1)[0] in theirs:
                links.append((int(cols[-2].rsplit(":", 1)[1]), int(cols[-1].rsplit(":", 1)[1])))
        return links

    # --- faults --------------------------------------------------------------------------------------------

    def _iptables(self, host: str, *args: str) -> None:
        self.exec(host, "iptables", "-w", *args)

    def loss(self, host: str, p: float) -> None:
        """Drop a share ``p`` of the packets in and out of ``host``'s links (0 removes the loss)."""
        self._chain(host, "MBL_LOSS")
        if p > 0:
            for iface in self.links(host):
                for direction in ("-i", "-o"):
                    self._iptables(host, "-A", "MBL_LOSS", direction, iface, "-m", "statistic", "--mode", "random",
                                   "--probability", f"{p:.6f}", "-j", "DROP")

    def _chain(self, host: str, chain: str) -> None:
        """An empty chain ``chain`` jumped to from INPUT and OUTPUT (made on first use)."""
        if self.exec(host, "iptables", "-w", "-F", chain, check=False).returncode != 0:
            self._iptables(host, "-N", chain)
            for hook in ("INPUT", "OUTPUT"):
                self._iptables(host, "-I", hook, "1", "-j", chain)

    def partition(self, host: str) -> None:
        for iface in self.links(host):
            self.ip(host, "link", "set", iface, "down")

    def heal(self, host: str) -> None:
        for iface in self.links(host):
            self.ip(host, "link", "set", iface, "up")
        for o in self.hosts:  # the routes over a link went with it
            if o != host:
                self.ip(host, "route", "replace", f"{host_addr(o)}/32", "via", self._peer_addr(host, o))
                self.ip(o, "route", "replace", f"{host_addr(host)}/32", "via", self._peer_addr(o, host))

    def _peer_addr(self, host: str, other: str) -> str:
        for (x, y), base in LINKS.items():
            if {x, y} == {host, other}:
                return f"{NET}.{base + (2 if host == x else 1)}"
        raise KeyError((host, other))

    def delay(self, host: str, delay_s: float, jitter_s: float, log_dir: Path) -> Delay:
        """Delay every TCP packet in and out of ``host``'s links by ``delay_s`` ± ``jitter_s`` (uniform, order kept)."""
        self.undelay(host)
        stats = log_dir / f"delay-{host}.json"
        proc = self.popen(host, [sys.executable, "-u", str(Path(__file__).resolve()), "delay", str(QUEUE_NUM),
                                 str(delay_s), str(jitter_s), str(stats)], log_dir / f"delay-{host}.log")
        deadline = time.monotonic() + 10.0
        log = log_dir / f"delay-{host}.log"
        while "bound" not in (log.read_text() if log.exists() else ""):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the delay did not start: {log.read_text() if log.exists() else ''}")
            time.sleep(0.02)
        self._chain(host, "MBL_DELAY")
        for iface in self.links(host):
            for direction in ("-i", "-o"):
                # --queue-bypass: should the delay process die, packets flow undelayed instead of being dropped
                self._iptables(host, "-A", "MBL_DELAY", direction, iface, "-p", "tcp", "-j", "NFQUEUE",
                               "--queue-num", str(QUEUE_NUM), "--queue-bypass")
        d = Delay(host, proc, stats)
        self.delays[host] = d
        return d

    def undelay(self, host: str) -> dict[str, float]:
        d = self.delays.get(host)
        return self._stop_delay(d) if d is not None else {}

    def _stop_delay(self, d: Delay) -> dict[str, float]:
        self._chain(d.host, "MBL_DELAY")
        time.sleep(0.05)  # the packets still held are released before the process goes
        _stop(d.proc)
        self.delays.pop(d.host, None)
        if d.stats_path.exists():
            d.stats = json.loads(d.stats_path.read_text())
        return d.stats


def _stop(p: subprocess.Popen[bytes], timeout_s: float = 10.0) -> int:
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode


@contextlib.contextmanager
def hosts(prefix: str | None = None) -> Iterator[Hosts]:
    with Hosts(prefix) as h:
        yield h


# --- the delay: an NFQUEUE listener on netlink, pure Python ---------------------------------------------------

NETLINK_NETFILTER = 12
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_CFG_QUEUE_MAXLEN = 1, 2, 3
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_META = 1
NFQA_PACKET_HDR, NFQA_VERDICT_HDR = 1, 2
NF_ACCEPT = 1
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2


def _attr(kind: int, payload: bytes) -> bytes:
    raw = struct.pack("=HH", 4 + len(payload), kind) + payload
    return raw + b"\0" * (-len(raw) % 4)


def _nfmsg(kind: int, queue: int, attrs: bytes, flags: int = NLM_F_REQUEST) -> bytes:
    body = struct.pack("=BBH", socket.AF_UNSPEC, 0, socket.htons(queue)) + attrs
    return struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | kind, flags, 0, 0) + body


def _packet_ids(buf: bytes) -> Iterator[int]:
    """The packet ids of the NFQNL_MSG_PACKET messages in one netlink read."""
    off = 0
    while off + 16 <= len(buf):
        length, kind = struct.unpack_from("=IH", buf, off)
        if length < 16:
            return
        if kind == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            a = off + 20
            while a + 4 <= off + length:
                alen, atype = struct.unpack_from("=HH", buf, a)
                if alen < 4:
                    break
                if atype & 0x3FFF == NFQA_PACKET_HDR:
                    yield struct.unpack_from("!I", buf, a + 4)[0]
                a += (alen + 3) & ~3
        off += (length + 3) & ~3


def delay_main(queue: int, delay_s: float, jitter_s: float, stats_path: str) -> int:
    """Hold each queued packet ``delay_s`` ± ``jitter_s`` (uniform), never releasing one before an earlier one (a
    TCP stream is not reordered); on SIGTERM write how late the releases were against their due times."""
    with contextlib.suppress(OSError):  # the tightest sleeps: no timer slack, and the CPU before the loop's processes
        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK, 1 ns
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(60))
    nl = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
    nl.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    nl.bind((0, 0))
    nl.send(_nfmsg(NFQNL_MSG_CONFIG, queue, _attr(NFQA_CFG_CMD, struct.pack("!BBH", NFQNL_CFG_CMD_BIND, 0,
                                                                               socket.AF_INET))))
    nl.send(_nfmsg(NFQNL_MSG_CONFIG, queue, _attr(NFQA_CFG_PARAMS, struct.pack("!IB", 0, NFQNL_COPY_META)) +
                   _attr(NFQA_CFG_QUEUE_MAXLEN, struct.pack("!I", 4096))))
    stop = False

    def on_term(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    print(f"delay {1e3 * delay_s:g} ms ± {1e3 * jitter_s:g} ms on queue {queue}: bound", flush=True)
    rng = random.Random(1)
    held: list[tuple[float, int]] = []  # (due, packet id), a heap
    last_due = 0.0
    late_us: list[float] = []
    now = time.monotonic
    while not stop:
        timeout = max(0.0, held[0][0] - now()) if held else 0.2
        try:
            ready, _, _ = select.select([nl], [], [], timeout)
        except InterruptedError:
            continue
        if ready:
            buf = nl.recv(1 << 16)
            t = now()
            for pid in _packet_ids(buf):
                last_due = max(last_due, t + delay_s + rng.uniform(-jitter_s, jitter_s))
                heapq.heappush(held, (last_due, pid))
        t = now()
        while held and held[0][0] <= t:
            due, pid = heapq.heappop(held)
            nl.send(_nfmsg(NFQNL_MSG_VERDICT, queue, _attr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, pid))))
            late_us.append(1e6 * (t - due))
    for _, pid in held:
        nl.send(_nfmsg(NFQNL_MSG_VERDICT, queue, _attr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, pid))))
    late_us.sort()

    def pct(q: float) -> float:
        return late_us[min(len(late_us) - 1, int(q * len(late_us)))] if late_us else 0.0

    Path(stats_path).write_text(json.dumps({"packets": len(late_us), "late_p50_us": pct(0.5),
                                            "late_p99_us": pct(0.99), "late_max_us": late_us[-1] if late_us else 0}))
    return 0


# --- a TCP round trip across a link: what a fault (or the delay itself) adds ----------------------------------

ECHO_PORT = 7399


def echo_main(addr: str, port: int) -> int:
    """Answer every 64-byte message with itself, one connection at a time, until SIGTERM."""
    srv = socket.create_server((addr, port))
    print("echo bound", flush=True)
    while True:
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with conn:
            while data := conn.recv(64):
                conn.sendall(data)


def rtt_main(addr: str, port: int, count: int, period_s: float) -> int:
    """``count`` round trips of 64 bytes, one every ``period_s``; prints their p50, p99 and max in us (JSON)."""
    conn = socket.create_connection((addr, port), timeout=5.0)
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    rtts = []
    msg = b"x" * 64
    for _ in range(count):
        t = time.perf_counter()
        conn.sendall(msg)
        got = 0
        while got < len(msg):
            got += len(conn.recv(64 - got))
        rtts.append(1e6 * (time.perf_counter() - t))
        time.sleep(period_s)
    rtts.sort()
    print(json.dumps({"n": count, "p50_us": rtts[count // 2], "p99_us": rtts[int(0.99 * count)], "max_us": rtts[-1]}))
    return 0


def echo(h: Hosts, host: str, log_dir: Path) -> subprocess.Popen[bytes]:
    """An echo server on ``host``'s address (stopped with the hosts)."""
    log = log_dir / f"echo-{host}.log"
    p = h.popen(host, [sys.executable, "-u", str(Path(__file__).resolve()), "echo", host_addr(host), str(ECHO_PORT)],
                log)
    deadline = time.monotonic() + 10.0
    while "bound" not in (log.read_text() if log.exists() else ""):
        if p.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"echo did not start: {log.read_text() if log.exists() else ''}")
        time.sleep(0.02)
    return p


def rtt(h: Hosts, host: str, to: str, count: int = 500, period_s: float = 0.002) -> dict[str, float]:
    """Round trips from ``host`` to the echo server on ``to`` (see :func:`echo`)."""
    out = h.exec(host, sys.executable, str(Path(__file__).resolve()), "rtt", host_addr(to), str(ECHO_PORT),
                 str(count), str(period_s)).stdout
    return dict(json.loads(out.strip().splitlines()[-1]))


if __name__ == "__main__":
    cmd = sys.argv[1] if len(sys.argv) > 1 else ""
    if cmd == "delay" and len(sys.argv) == 6:
        sys.exit(delay_main(int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]))
    if cmd == "echo" and len(sys.argv) == 4:
        sys.exit(echo_main(sys.argv[2], int(sys.argv[3])))
    if cmd == "rtt" and len(sys.argv) == 6:
        sys.exit(rtt_main(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])))
    print("usage (inside a namespace): netkit.py delay QUEUE DELAY_S JITTER_S STATS_JSON | echo ADDR PORT | "
          "rtt ADDR PORT COUNT PERIOD_S", file=sys.stderr)
    sys.exit(2)
