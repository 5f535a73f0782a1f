"""Helpers for tests that run the whole system as processes on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from marble.runtime.config import free_port

ROOT = Path(__file__).resolve().parents[2]
MARBLE = [sys.executable, "-m", "marble"]


@pytest.fixture
def marble_up(tmp_path):
    """Run ``marble up`` to completion with a private router port; returns (report dict, output)."""

    def run(*args: str, timeout: float = 110.0, popen_hook=None) -> tuple[dict, str]:
        report = tmp_path / "report.json"
        argv = [*MARBLE, "up", "--quiet", "--no-dashboard", "--report", str(report),
                "--router", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs"), *args]
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            if popen_hook is not None:
                popen_hook(proc)
            out, _ = proc.communicate(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, f"marble up exited {proc.returncode}:\n{out}"
        return json.loads(report.read_text()), out

    return run
