"""A slow CPU never loses frames silently: canplayer plays the production-rate drive log onto vcan0; every
input frame it sent is read by the daemon or counted as lost at the daemon's socket (SO_RXQ_OVFL), every
frame read is processed or counted as shed, and no counter gap is blamed on a sender (E2EErrorCount 0).

Under TCG the guest is slow enough to fall behind production traffic (docs/vm.md):
- with the production default (bus.max_lag = 0.25 s) the daemon sheds its backlog (newest frame of each
  input kept) and its socket never overflows;
- with shedding off and a small receive queue (net.core.rmem_default/rmem_max lowered while the daemon
  opens its socket) the kernel drops frames at the full queue, and the daemon counts them exactly. Since
  the compiled kernel the TCG guest's daemon keeps up with the log, so this test stalls it (SIGSTOP for
  STALL_S of the playback, then SIGCONT: a CPU taken by something else) to make the queue overflow.
Natively the daemon keeps up: then nothing is lost and the same accounting holds with zeros.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from cte_vcan import (IFACE, INPUT_IDS, STATUS_ID, Background, parse_status_text, proc_cpu_seconds,
                      read_candump, run_tool, start_daemon, statuses)
from test_socketcan_live import READY_TIMEOUT, save_artifacts

pytestmark = pytest.mark.socketcan

IN_VM = os.environ.get("CTE_VM_GUEST") == "1"
DRAIN_TIMEOUT = 180.0 if IN_VM else 20.0
SMALL_RMEM = 16384         # bytes: the kernel doubles it -> a 32 KiB queue, ~40 CAN frames (768 B each)
RMEM = ("/proc/sys/net/core/rmem_default", "/proc/sys/net/core/rmem_max")
STALL_S = 1.5              # the daemon stopped this long while ~400 frames/s arrive: >> the ~40-frame queue


def _final(stderr: str) -> dict[str, str]:
    line = next((ln for ln in reversed(stderr.splitlines()) if "stopped: " in ln), "")
    return parse_status_text(line.split("stopped: ", 1)[-1])


def play_and_account(tmp: Path, drive_log: Path, config: Path, *, rmem: int | None = None,
                     stall_s: float = 0.0) -> dict:
    """Daemon up -> canplayer plays the log (the daemon stopped for its first `stall_s` seconds) -> wait
    until every frame is read or counted -> stop. Returns the counts (daemon's final line, the last status
    frame on the bus) and CPU."""
    tmp.mkdir(parents=True, exist_ok=True)
    played = sum(1 for f in read_candump(drive_log) if f.can_id in INPUT_IDS)
    log_iface = next(f for f in open(drive_log) if f.startswith("(")).split()[1]
    dump = Background(["candump", "-L", f"{IFACE},{STATUS_ID:03X}:7FF"], stdout=tmp / "status.log")
    saved = [Path(p).read_text() for p in RMEM] if rmem else None
    try:
        if rmem:
            for p in RMEM:
                Path(p).write_text(f"{rmem}\n")
        d = start_daemon(tmp, "--config", str(config), record=False)
        try:
            d.wait_ready(READY_TIMEOUT)
        finally:
            if saved:                             # the daemon's socket keeps its size; nothing else gets it
                for p, v in zip(RMEM, saved):
                    Path(p).write_text(v)
        nums: dict = {"played": played}
        try:
            c0, t0 = proc_cpu_seconds(d.proc.pid), time.monotonic()
            resume = None
            if stall_s:
                os.kill(d.proc.pid, signal.SIGSTOP)
                resume = threading.Timer(stall_s, os.kill, (d.proc.pid, signal.SIGCONT))
                resume.start()
            try:
                run_tool("canplayer", "-I", str(drive_log), f"{IFACE}={log_iface}", timeout=120)
            finally:
                if resume is not None:
                    resume.join()
                    os.kill(d.proc.pid, signal.SIGCONT)
            nums["play_s"] = round(time.monotonic() - t0, 2)
            c_play = proc_cpu_seconds(d.proc.pid)
            nums["cpu_play_pct"] = round(100 * (c_play - c0) / nums["play_s"], 1)
            end = time.monotonic() + DRAIN_TIMEOUT
            while time.monotonic() < end and d.alive():
                st = d.status()
                if int(st.get("read", 0)) + int(st.get("overflow", 0)) >= played:
                    break
                time.sleep(0.3)
            nums["drained_s"] = round(time.monotonic() - t0, 2)
            c1 = proc_cpu_seconds(d.proc.pid)
            nums["cpu_busy_pct"] = round(100 * (c1 - c0) / (time.monotonic() - t0), 1)
            time.sleep(1.5)                       # a few status frames with the final counts
            assert d.alive(), f"daemon died:\n{d.stderr[-2000:]}"
        finally:
            nums["daemon_rc"] = d.stop()
    finally:
        time.sleep(0.3)
        dump.stop()
    final = _final(d.stderr)
    st = statuses(read_candump(tmp / "status.log"))
    nums.update({k: int(final[k]) for k in ("rx", "read", "overflow", "shed", "e2e") if k in final})
    nums["lag_s"] = float(final.get("lag", "nan"))
    nums["status_frames"] = len(st)
    if st:
        nums["RxDropCount"] = st[-1]["RxDropCount"]
        nums["E2EErrorCount"] = st[-1]["E2EErrorCount"]
    nums["warnings"] = [ln.split(": ", 1)[-1][:160] for ln in d.stderr.splitlines() if "WARNING" in ln][:6]
    save_artifacts(tmp, tmp.name)
    return nums


def check_accounting(n: dict) -> list[str]:
    problems = []
    if n.get("daemon_rc") != 0:
        problems.append(f"daemon exit code {n.get('daemon_rc')}")
    if not {"read", "overflow", "shed", "rx", "e2e"} <= set(n):
        return problems + ["no final counts in the daemon's log"]
    if n["read"] + n["overflow"] != n["played"]:
        problems.append(f"sent {n['played']} != read {n['read']} + lost at the socket {n['overflow']}")
    if n["read"] != n["rx"] + n["shed"]:
        problems.append(f"read {n['read']} != processed {n['rx']} + shed {n['shed']}")
    if n["e2e"] != 0 or n.get("E2EErrorCount") != 0:
        problems.append(f"unexplained counter gaps: e2e {n['e2e']}, E2EErrorCount {n.get('E2EErrorCount')}")
    if n.get("RxDropCount") != min(127, n["overflow"] + n["shed"]):
        problems.append(f"RxDropCount {n.get('RxDropCount')} on the last status frame, "
                        f"counted {n['overflow'] + n['shed']}")
    return problems


def test_production_rate_with_load_shedding(tmp_path, drive_log, shed_config):
    n = play_and_account(tmp_path / "shed", drive_log, shed_config)
    print("\nsocketcan shedding (bus.max_lag default):", json.dumps(n))
    problems = check_accounting(n)
    if n.get("shed"):
        assert any("behind: shed" in w for w in n["warnings"]), n["warnings"]
    assert not problems, "\n".join(problems) + f"\n{json.dumps(n)}"


def test_socket_overflow_without_shedding_is_counted_exactly(tmp_path, drive_log, service_config):
    if os.geteuid() != 0:
        pytest.skip("lowering net.core.rmem_* needs root (run in the VM harness)")
    n = play_and_account(tmp_path / "overflow", drive_log, service_config, rmem=SMALL_RMEM, stall_s=STALL_S)
    print("\nsocketcan overflow (shedding off, 32 KiB queue, daemon stopped 1.5 s):", json.dumps(n))
    problems = check_accounting(n)
    if not n.get("overflow"):
        problems.append("the stopped daemon never overflowed its 32 KiB queue: the test proved nothing")
    else:
        assert n.get("shed") == 0 and any("receive queue full" in w for w in n["warnings"]), n["warnings"]
    assert not problems, "\n".join(problems) + f"\n{json.dumps(n)}"
