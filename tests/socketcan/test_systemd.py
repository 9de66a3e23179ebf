"""The shipped unit (deploy/systemd/clutch-torque-estimator.service) under a real systemd as PID 1 on vcan0
(the VM harness: `python -m tools.vm suites` switch_roots into the host's systemd 252).

Nothing persistent is touched: the unit goes to /run/systemd/system with a drop-in that only points
ExecStart at this checkout's venv and a test config in /run, and exposes the Python installation when it
lives under a home directory (ProtectHome=tmpfs + BindReadOnlyPaths=). Tests run in file order: start +
readiness, idle bus (no watchdog restart), estimates on vcan0, reload good/bad, SIGSTOP -> watchdog
restart, stop -> clean exit < 1 s + complete recording, `systemd-analyze security` score.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cte_vcan import IFACE, REPO, TX_IDS, Background, decode, read_candump, run_tool, systemd_skip_reason

pytestmark = pytest.mark.systemd

UNIT = "clutch-torque-estimator.service"
UNIT_SRC = REPO / "deploy" / "systemd" / UNIT
RUN_DIR = Path("/run/cte-systemd-test")
IN_VM = os.environ.get("CTE_VM_GUEST") == "1"
START_TIMEOUT = 300 if IN_VM else 60   # Python imports take 15-60 s under TCG
STATE_DIR = Path("/var/lib/clutch-torque-estimator")
RESULTS: dict = {}


def sh(*argv: str, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    r = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(argv)} -> {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r


def prop(name: str) -> str:
    return sh("systemctl", "show", "-p", name, "--value", UNIT).stdout.strip()


def journal(since: str = "") -> str:
    args = ["journalctl", "-u", UNIT, "--no-pager", "-o", "cat"]
    if since:
        args += ["--since", since]
    return sh(*args, check=False).stdout


def write_config(path: Path, variant: str = "improved", broken: bool = False) -> None:
    factor = 10.0 if IN_VM else 3.0
    # load shedding off: under TCG the daemon cannot keep up with production traffic and would shed
    # (estimates invalid across the gaps); the shedding suite tests that (test_socketcan_shedding.py)
    text = (f'[bus]\ninterface = "socketcan"\nchannel = "{IFACE}"\nmax_lag = {0.0 if IN_VM else 0.25}\n'
            f'[estimator]\nvariant = "{variant}"\n'
            f"[timeouts]\nfactor = {factor}\n"
            f'[recording]\nenabled = true\npath = "{STATE_DIR}/recording.log"\nmax_bytes = 0\n')
    if broken:
        text += "[timeouts\nfactor = = 3\n"      # a TOML syntax error
    path.write_text(text)


def drop_in() -> str:
    py = Path(REPO / ".venv" / "bin" / "python")
    py = py if py.exists() else Path(sys.executable)
    lines = ["[Service]", "ExecStart=",
             f"ExecStart={py} -m estimator run --config {RUN_DIR}/config.toml",
             f"TimeoutStartSec={START_TIMEOUT}"]
    home, tmp = ("/root", "/home"), ("/tmp/", "/var/tmp/")
    binds = [str(p) for p in (Path(sys.base_prefix).resolve(), REPO.resolve()) if str(p).startswith(home + tmp)]
    if any(b.startswith(home) for b in binds):
        # the test machine's Python (pyenv under /root): expose just that, read-only
        lines.append("ProtectHome=tmpfs")
    if binds:
        # DynamicUser= implies a private /tmp that cannot be turned off: a CI clone under /tmp is bound
        # into it read-only (systemd mounts the private /tmp first, then the deeper binds)
        lines.append("BindReadOnlyPaths=" + " ".join(binds))
    return "\n".join(lines) + "\n"


def wait_active(timeout: float) -> str:
    end = time.monotonic() + timeout
    state = ""
    while time.monotonic() < end:
        state = prop("ActiveState")
        if state == "active":
            return state
        if state == "failed":
            break
        time.sleep(0.5)
    raise AssertionError(f"{UNIT} not active ({state}); journal:\n{journal()[-3000:]}")


@pytest.fixture(scope="module")
def unit(drive_log):
    reason = systemd_skip_reason()
    if reason:
        pytest.skip(reason)
    RUN_DIR.mkdir(parents=True, exist_ok=True)
    write_config(RUN_DIR / "config.toml")
    shutil.copy2(UNIT_SRC, Path("/run/systemd/system") / UNIT)
    d = Path("/run/systemd/system") / f"{UNIT}.d"
    d.mkdir(exist_ok=True)
    (d / "50-test.conf").write_text(drop_in())
    sh("systemctl", "daemon-reload")
    try:
        t0 = time.monotonic()
        r = sh("systemctl", "start", UNIT, timeout=START_TIMEOUT + 30, check=False)  # notify: returns at READY=1
        if r.returncode != 0:
            raise AssertionError(f"systemctl start {UNIT} -> {r.returncode}; journal:\n{journal()[-3000:]}")
        RESULTS["start_to_ready_s"] = round(time.monotonic() - t0, 1)
        yield
    finally:
        sh("systemctl", "stop", UNIT, check=False, timeout=60)
        print("\nsystemd:", json.dumps(RESULTS))
        for p in (Path("/run/systemd/system") / UNIT, d / "50-test.conf"):
            p.unlink(missing_ok=True)
        shutil.rmtree(d, ignore_errors=True)
        shutil.rmtree(RUN_DIR, ignore_errors=True)
        sh("systemctl", "daemon-reload", check=False)
        sh("systemctl", "reset-failed", UNIT, check=False)


def test_started_and_ready(unit):
    assert prop("ActiveState") == "active"
    assert prop("Type") == "notify"
    assert prop("StatusText").startswith("state="), prop("StatusText")
    user = sh("ps", "-o", "user=", "-p", prop("MainPID")).stdout.strip()
    RESULTS["user"] = user
    assert user != "root", "the daemon runs as root"


def test_idle_bus_does_not_trigger_the_watchdog(unit):
    pid, restarts = prop("MainPID"), prop("NRestarts")
    wd = int(prop("WatchdogUSec")) / 1e6 if prop("WatchdogUSec").isdigit() else 5.0
    time.sleep(1.5 * wd)
    assert prop("MainPID") == pid and prop("NRestarts") == restarts, journal()[-2000:]
    assert prop("ActiveState") == "active"


def test_estimates_on_vcan0(unit, drive_log, tmp_path):
    log_iface = next(f for f in open(drive_log) if f.startswith("(")).split()[1]
    filt = ",".join(f"{i:03X}:7FF" for i in TX_IDS)
    with Background(["candump", "-L", f"{IFACE},{filt}"], stdout=tmp_path / "bc.log"):
        time.sleep(0.5)
        run_tool("canplayer", "-I", str(drive_log), f"{IFACE}={log_iface}", timeout=120)
        time.sleep(3.0 if IN_VM else 0.5)
    est = decode(read_candump(tmp_path / "bc.log"), (0x300,))
    RESULTS["estimate_frames"] = len(est)
    RESULTS["valid_estimates"] = sum(e.signals["EstimateValid"] for e in est)
    assert est, "no estimate frames from the service on vcan0"
    assert RESULTS["valid_estimates"] > 0


def test_reload_good_and_bad_config(unit):
    pid = prop("MainPID")
    since = time.strftime("%Y-%m-%d %H:%M:%S")
    write_config(RUN_DIR / "config.toml", variant="paper")
    sh("systemctl", "reload", UNIT, timeout=120)
    time.sleep(1.0)
    good = journal(since)
    assert "reloaded config" in good, good[-2000:]
    write_config(RUN_DIR / "config.toml", variant="paper", broken=True)
    sh("systemctl", "reload", UNIT, timeout=120)
    time.sleep(1.0)
    bad = journal(since)
    assert "reload failed" in bad, bad[-2000:]
    assert prop("MainPID") == pid and prop("ActiveState") == "active"
    write_config(RUN_DIR / "config.toml")


def test_sigstop_makes_the_watchdog_restart_it(unit):
    pid, restarts = prop("MainPID"), int(prop("NRestarts"))
    t0 = time.monotonic()
    os.kill(int(pid), 19)   # SIGSTOP: the loop stops pinging
    end = t0 + START_TIMEOUT + 30
    while time.monotonic() < end:
        if int(prop("NRestarts")) > restarts and prop("ActiveState") == "active" and prop("MainPID") != pid:
            break
        time.sleep(0.5)
    RESULTS["watchdog_restart_to_ready_s"] = round(time.monotonic() - t0, 1)
    assert int(prop("NRestarts")) == restarts + 1, journal()[-2000:]
    assert prop("MainPID") != pid and prop("ActiveState") == "active"
    assert "watchdog" in journal().lower()


def test_stop_exits_cleanly_within_1s_with_a_complete_log(unit):
    pid = int(prop("MainPID"))
    # give the fresh process some frames to record
    run_tool("cansend", IFACE, "7FF#00")
    t0 = time.monotonic()
    sh("systemctl", "stop", UNIT, timeout=60)
    stop_s = time.monotonic() - t0
    RESULTS["stop_s"] = round(stop_s, 2)
    assert prop("Result") == "success", prop("Result")
    assert prop("ExecMainStatus") == "0", prop("ExecMainStatus")
    assert not Path(f"/proc/{pid}").exists()
    # 1 s natively (measured 0.64 s in the VM on an idle host); emulated Python on a loaded host is
    # slower: there only below TimeoutStopSec (no SIGKILL, Result=success above)
    limit = 5.0 if IN_VM else 1.0
    assert stop_s < limit, f"systemctl stop took {stop_s:.2f} s"
    logs = sorted(Path("/var/lib/private/clutch-torque-estimator").glob("recording*.log")) or \
        sorted(STATE_DIR.glob("recording*.log"))
    assert logs, "no recording file"
    for p in logs:
        text = p.read_text()
        assert text == "" or text.endswith("\n"), f"{p} ends in a partial line"
        bad = [line for line in text.splitlines() if line and not re.match(r"^\(\d+\.\d+\) \S+ [0-9A-F]+#", line)]
        assert not bad, f"{p}: malformed lines {bad[:3]}"
    RESULTS["recordings"] = [p.name for p in logs]


def test_systemd_analyze_security_score(unit):
    r = sh("systemd-analyze", "security", "--no-pager", UNIT, check=False)
    line = next((x for x in r.stdout.splitlines() if "Overall exposure level" in x), "")
    off = sh("systemd-analyze", "security", "--no-pager", "--offline=yes", str(UNIT_SRC), check=False)
    off_line = next((x for x in off.stdout.splitlines() if "Overall exposure level" in x), "")
    print(f"\nsystemd-analyze security {UNIT} (with the test drop-in): {line.strip()}")
    print(f"systemd-analyze security --offline=yes {UNIT_SRC.relative_to(REPO)}: {off_line.strip()}")
    m = re.search(r"level for \S+: (\d+\.\d+)", off_line or line)
    assert m, r.stdout[-2000:] + off.stdout[-2000:]
    RESULTS["security_exposure"] = float(m.group(1))
    assert float(m.group(1)) <= 2.0
