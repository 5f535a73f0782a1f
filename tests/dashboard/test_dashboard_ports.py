"""The dashboard advertises only addresses it holds: a port taken by another process (another robot's dashboard)
between the free-port check and Rerun's own bind is never shown to a user as this robot's viewer."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap

from marble.services.dashboard import listening


def test_listening_sees_this_processes_own_listener_and_not_a_closed_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert not listening(port, timeout_s=0.1), "bound but not listening"
        s.listen()
        assert listening(port, timeout_s=0.1)


def test_a_data_port_taken_before_rerun_binds_it_is_not_advertised_and_the_dashboard_exits_1():
    # Its own process: Rerun's server threads stay out of the test runner. The other process holds the port;
    # port_or_free is made to miss it, as a race with another dashboard does.
    script = textwrap.dedent("""
        import subprocess, sys
        from marble.runtime.memory import MemoryNetwork
        import marble.services.dashboard as d
        holder = "import socket, sys; s = socket.socket(); s.bind(('127.0.0.1', 0)); s.listen(); " \
                 "print(s.getsockname()[1], flush=True); sys.stdin.read()"
        other = subprocess.Popen([sys.executable, "-c", holder], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True)
        taken = int(other.stdout.readline())
        real = d.port_or_free
        d.port_or_free = lambda port, bind: taken if port == 4242 else real(port, bind)
        d.copy_viewer_files = lambda viewer: None
        code = d.main(d.DashboardConfig(web_port=0, grpc_port=4242), MemoryNetwork().bus())
        print("exit", code, "taken", taken)
        other.stdin.close(); other.wait()
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stderr
    code, taken = out.stdout.split()[1], out.stdout.split()[3]
    assert code == "1", out.stdout + out.stderr
    assert f"the Rerun data port {taken} was taken by another process" in out.stderr
    assert "dashboard ready" not in out.stdout + out.stderr, "nothing was advertised"
