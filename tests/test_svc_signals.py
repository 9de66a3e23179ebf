"""The daemon as a process: sd_notify datagrams on a test socket, SIGTERM, SIGHUP good/bad, idle watchdog."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from estimator.service.notify import Notifier, watchdog_interval

ROOT = Path(__file__).resolve().parents[1]


class NotifySocket:
    def __init__(self, path: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(b"\0" + path[1:].encode() if path.startswith("@") else path)
        self.sock.settimeout(0.05)
        self.addr = path
        self.messages: list[str] = []

    def wait_for(self, line: str, timeout: float) -> float:
        """Seconds until a datagram containing `line` arrives (AssertionError on timeout)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            try:
                msg = self.sock.recv(4096).decode()
            except socket.timeout:
                continue
            self.messages.append(msg)
            if line in msg.split("\n"):
                return time.monotonic() - t0
        raise AssertionError(f"no {line!r} within {timeout} s; got {self.messages[-5:]}")


def start(tmp_path, notify_addr, config_text="", extra=()):
    cfg = tmp_path / "config.toml"
    cfg.write_text(config_text or '[bus]\ninterface = "virtual"\nchannel = "sig"\n'
                                  '[estimator]\nvariant = "paper"\n[logging]\nlevel = "info"\n')
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NOTIFY_SOCKET": notify_addr,
           "WATCHDOG_USEC": "400000", "PYTHONUNBUFFERED": "1"}
    env.pop("WATCHDOG_PID", None)
    p = subprocess.Popen([sys.executable, "-m", "estimator", "run", "--config", str(cfg), *extra], cwd=ROOT,
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return p, cfg


@pytest.fixture
def ns(tmp_path):
    s = NotifySocket(str(tmp_path / "notify.sock"))
    yield s
    s.sock.close()


def test_ready_without_frames_watchdog_on_idle_status_and_sigterm_exit(tmp_path, ns):
    p, _ = start(tmp_path, ns.addr)
    try:
        ns.wait_for("READY=1", 30)            # no frame on the bus at all: ready anyway
        t0 = time.monotonic()
        for _ in range(5):                    # idle bus: the loop keeps petting the watchdog
            ns.wait_for("WATCHDOG=1", 1.0)
        assert time.monotonic() - t0 < 2.0
        ns.wait_for("WATCHDOG=1", 1.0)
        assert any(m.startswith("STATUS=state=") or "\nSTATUS=" in m or m.startswith("STATUS=")
                   for m in ns.messages)
        t_kill = time.monotonic()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(5)
        elapsed = time.monotonic() - t_kill
        ns.wait_for("STOPPING=1", 0.5)
    finally:
        if p.poll() is None:
            p.kill()
    err = p.stderr.read()
    assert rc == 0 and elapsed < 1.0, (rc, elapsed, err)
    assert "Traceback" not in err and "stopped:" in err


def test_abstract_namespace_notify_socket(tmp_path):
    ns = NotifySocket(f"@cte-test-{os.getpid()}")
    try:
        n = Notifier(ns.addr)
        assert n.ready("hi")
        ns.wait_for("READY=1", 1.0)
        assert "STATUS=hi" in ns.messages[-1]
    finally:
        ns.sock.close()
    assert Notifier("").enabled is False and Notifier("").ready() is False    # no socket: no-op


def test_watchdog_interval_reads_env(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "5000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert watchdog_interval() == 2.5
    monkeypatch.setenv("WATCHDOG_PID", "1")            # for another process
    assert watchdog_interval() is None


def test_sighup_good_reload_then_bad_file_keeps_running(tmp_path, ns):
    p, cfg = start(tmp_path, ns.addr)
    try:
        ns.wait_for("READY=1", 30)
        cfg.write_text('[bus]\ninterface = "virtual"\nchannel = "sig"\n[estimator]\nvariant = "paper"\n'
                       '[tx]\nperiod = 0.02\n[logging]\nlevel = "info"\n')
        p.send_signal(signal.SIGHUP)
        ns.wait_for("RELOADING=1", 5)
        ns.wait_for("READY=1", 10)
        cfg.write_text('[tx]\nperiod = "fast"\n')           # bad value
        p.send_signal(signal.SIGHUP)
        ns.wait_for("RELOADING=1", 5)
        ns.wait_for("READY=1", 10)
        ns.wait_for("WATCHDOG=1", 1.0)                      # still looping
        assert p.poll() is None
        p.send_signal(signal.SIGINT)
        rc = p.wait(5)
    finally:
        if p.poll() is None:
            p.kill()
    err = p.stderr.read()
    assert rc == 0
    assert "reloaded config" in err
    # the file, the line and the field (estimator/errors.py `located`)
    assert f"reload failed, keeping the running configuration: {cfg}, line 2: tx.period must be a number" in err
    assert "Traceback" not in err


def test_reload_in_process_resets_observers_and_keeps_alive_counters(tmp_path):
    """SIGHUP semantics without a process: calibration change -> new pipeline, counters continue."""
    from estimator.service.daemon import Daemon
    from estimator.service.setup import load_setup

    s = load_setup(None, {"bus": {"interface": "virtual", "channel": "rl"}, "estimator": {"variant": "paper"}})
    calls = []

    def loader(cp, calp):
        calls.append((cp, calp))
        n = load_setup(None, {"bus": {"interface": "virtual", "channel": "rl"},
                              "estimator": {"variant": "paper"}})
        return n.config, n.calibration, n.codec

    d = Daemon(s.config, s.calibration, s.codec, install_signals=False, loader=loader)
    d.pipeline.alive_counters = dict(d.pipeline.alive_counters, ClutchTorqueEst=7)
    old = d.pipeline
    d._do_reload()
    assert calls and d.pipeline is not old and d.pipeline.alive_counters["ClutchTorqueEst"] == 7
    assert d.pipeline.last_estimate is None and d.reloads == 1

    def bad(cp, calp):
        raise ValueError("calibration: [driveline] J_e must be > 0")

    d.loader = bad
    cur = d.pipeline
    d._do_reload()
    assert d.pipeline is cur and d.reloads == 1
