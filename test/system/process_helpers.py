"""Helpers of the process-level tests."""

from __future__ import annotations

import signal
import subprocess


def end_process(proc: subprocess.Popen, sigint_wait: float = 10.0) -> None:
    """SIGINT, then SIGKILL, to a process that is still running."""
    for sig, wait in ((signal.SIGINT, sigint_wait), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            pass
