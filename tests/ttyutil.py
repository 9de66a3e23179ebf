"""Run a command on a pseudo-terminal (progress bars show only on a terminal): its exit code and output."""
from __future__ import annotations

import os
import pty
import subprocess


def pty_run(argv, env, cwd, timeout: float = 300) -> tuple[int, str]:
    master, slave = pty.openpty()
    p = subprocess.Popen(argv, cwd=cwd, stdout=slave, stderr=slave, env=env)
    os.close(slave)
    buf = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        buf += chunk
    os.close(master)
    return p.wait(timeout), buf.decode(errors="replace")
