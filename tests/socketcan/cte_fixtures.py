"""Inputs of the SocketCAN suites, made on the HOST (guest Python is ~15x slower under TCG):

    drive.log   `vehicle-sim --scenario S --duration D --no-truth --log drive.log` (candump -L)
    steady.log  the same for steady-3 (the fault suite plays it in a loop)
    config.toml the service config both use: the input timeout factor is 10 in the VM (TCG makes
                canplayer's pacing jitter reach ~40 ms: with the default 3 x period every such gap would
                be an input timeout), the default 3 elsewhere; load shedding off (bus.max_lag = 0)
    config-shed.toml  the same with the production default bus.max_lag (the shedding suite)
    ref.log     `estimator replay drive.log --config config.toml --out ref.log` (the reference estimates)
    meta.json   scenario, duration, commands, seconds taken

`python -m tools.vm suites` runs this file on the host and hands the directory to the guest as
$CTE_SOCKETCAN_FIXTURES; directly on a vcan0 host the conftest calls it into a temp dir. If a command is
missing or fails (a piece of the service not landed yet) error.txt names it and the suites skip with it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

SCENARIO = os.environ.get("CTE_SOCKETCAN_SCENARIO", "upshift-1-2")
DURATION = float(os.environ.get("CTE_SOCKETCAN_DURATION", "4"))
STEADY = "steady-3"   # the fault suite loops this one: steady driving wraps around without a jump


def make_fixtures(out: Path, python: str = sys.executable, scenario: str = SCENARIO,
                  duration: float = DURATION, vm: bool = False) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    (out / "error.txt").unlink(missing_ok=True)
    factor = 10.0 if vm else 3.0
    head = "# written by tests/socketcan/cte_fixtures.py\n"
    # the identity and fault suites need every frame: load shedding off (the guest's 8 MiB socket buffers
    # hold a lagging daemon's backlog); the shedding suite runs with the production default
    (out / "config.toml").write_text(f"{head}[bus]\nmax_lag = 0.0\n[timeouts]\nfactor = {factor}\n")
    (out / "config-shed.toml").write_text(f"{head}[timeouts]\nfactor = {factor}\n")
    # the fault suite: silence long enough that the daemon keeps sending (invalid) estimates across gaps
    # under emulation also estimates every 50 ms (not 10): the daemon must keep up with its input there
    (out / "config-faults.toml").write_text(f"{head}[bus]\nmax_lag = 0.0\n[timeouts]\n"
                                            f"factor = {factor}\nsilence = 60.0\nhorizon = 120.0\n"
                                            + ("[tx]\nperiod = 0.05\n" if vm else ""))
    cmds = {
        "drive": [python, "-m", "vehicle_sim", "--scenario", scenario, "--duration", f"{duration:g}",
                  "--no-truth", "--log", str(out / "drive.log")],
        "steady": [python, "-m", "vehicle_sim", "--scenario", STEADY, "--duration", f"{duration:g}",
                   "--no-truth", "--log", str(out / "steady.log")],
        "ref": [python, "-m", "estimator", "replay", str(out / "drive.log"), "--config", str(out / "config.toml"),
                "--out", str(out / "ref.log")],
    }
    meta = {"scenario": scenario, "duration": duration, "timeout_factor": factor, "commands": {}}
    for name, cmd in cmds.items():
        t0 = time.monotonic()
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.TimeoutExpired) as e:
            r = subprocess.CompletedProcess(cmd, 127, "", str(e))
        meta["commands"][name] = {"argv": cmd[1:], "rc": r.returncode, "s": round(time.monotonic() - t0, 2),
                                  "stderr": r.stderr.strip()[-400:]}
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
            (out / "error.txt").write_text(f"`{' '.join(cmd[1:4])}` failed (rc {r.returncode}): {last}\n")
            break
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta


if __name__ == "__main__":
    print(json.dumps(make_fixtures(Path(sys.argv[1]), vm="--vm" in sys.argv[2:]), indent=1))
