"""What a real-time service asks of the kernel at start, and how it falls back when refused."""

import os
import sys
from pathlib import Path

from marble.runtime.service import hold_cpu_wake_latency


def test_the_wake_latency_request_writes_zero_and_stays_open_for_the_process_lifetime(tmp_path: Path):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    assert hold_cpu_wake_latency(str(device)) == "CPU wake-up latency held at 0 us"
    assert device.read_bytes() == (0).to_bytes(4, sys.byteorder, signed=True), "PM QoS takes a binary s32"
    fds = {os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd") if fd.isdigit()
           and os.path.exists(f"/proc/self/fd/{fd}")}
    assert str(device) in fds, "closing the file would withdraw the request: it must stay open"
    assert hold_cpu_wake_latency(str(device)) == "CPU wake-up latency held at 0 us"
    assert device.read_bytes() == (0).to_bytes(4, sys.byteorder, signed=True), "asked once, not twice"


def test_a_refused_wake_latency_request_says_why_and_the_service_carries_on(tmp_path: Path):
    missing = tmp_path / "no-such-device"
    message = hold_cpu_wake_latency(str(missing))
    assert message.startswith("CPU wake-up latency not held") and str(missing) in message, message
    read_only = tmp_path / "read-only"
    read_only.write_bytes(b"")
    read_only.chmod(0o444)
    if os.geteuid() != 0:  # root may write anyway
        assert hold_cpu_wake_latency(str(read_only)).startswith("CPU wake-up latency not held")
