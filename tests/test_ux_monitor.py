"""`estimator monitor`: the pure state from real frames, and the program in a real terminal (tmux:
send keys, capture the pane): it starts, updates, survives a bus that goes quiet, quits on q."""
from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

pytest.importorskip("rich")

from estimator.monitor.state import MonitorState, sparkline  # noqa: E402
from estimator.service.io import open_log  # noqa: E402
from estimator.service.setup import load_setup  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ESTIMATOR = [sys.executable, "-m", "estimator"]


@pytest.fixture(scope="module")
def mixed_log(tmp_path_factory):
    """A vehicle-sim log (inputs + SimTruth) merged with its replay's estimate frames, as a daemon's
    bus carries them, with a 4 s silence in the middle (t > 1.5 s shifted by 4 s)."""
    from estimator.cli import main as est_main
    from vehicle_sim.cli import main as sim_main

    d = tmp_path_factory.mktemp("mon")
    sim, est = d / "sim.log", d / "est.log"
    assert sim_main(["--scenario", "upshift-1-2", "--log", str(sim)]) == 0
    assert est_main(["replay", str(sim), "--out", str(est), "--engine", "python"]) == 0

    def stamp(line):
        return float(line[1:line.index(")")])

    lines = sorted(sim.read_text().splitlines() + est.read_text().splitlines(), key=stamp)
    out = []
    for ln in lines:
        t = stamp(ln)
        out.append(f"({t + (4.0 if t > 1.5 else 0.0):.6f}){ln[ln.index(')') + 1:]}")
    p = d / "mixed.log"
    p.write_text("\n".join(out) + "\n")
    return p


def _state():
    return MonitorState.from_setup(load_setup(None, None), history=10.0)


def test_state_decodes_our_frames_gears_phase_and_rates(mixed_log):
    st = _state()
    seen_steps, shifting = set(), False
    for m in open_log(mixed_log):
        st.feed(m)
        if st.step is not None:
            seen_steps.add(st.step)
        shifting |= st.phase_text().startswith(("torque", "inertia"))
    assert st.counts["estimates"] == 299 and st.counts["status"] >= 29
    assert st.counts["crc_errors"] == 0 and st.counts["unpaired"] == 0
    assert st.status["state"] == "ok" and st.status["variant"] == "improved"
    assert st.gear == {"gear_actual": 2, "gear_target": 2}       # upshift 1 -> 2 done
    assert shifting                                               # SimTruth phases seen on the way
    assert len(seen_steps) >= 100                                 # the step counter moves (mod 256)
    tc = st.signals["T_c"]
    assert tc.valid and 150 < tc.value < 220                     # ~180 N·m after the shift
    assert any(not ok for _t, _v, ok in tc.history)              # the settling start is invalid
    r = st.rates()
    assert r["estimates"] == pytest.approx(100, abs=2) and r["inputs"] == pytest.approx(400, abs=5)


def test_state_counts_a_bad_crc_and_names_timed_out_inputs():
    from dbc.codec import Codec

    st = _state()
    codec = Codec()
    good = codec.encode("EstimatorStatus", {"EstimatorState": 2, "EstimatorVariant": 1,
                                            "InputTimeoutMask": 0b01010, "E2EErrorCount": 7, "DbcHash": 1,
                                            "CalibrationHash": 2}, 3)
    st.feed(can.Message(timestamp=1.0, arbitration_id=0x310, data=good))
    assert st.status["state"] == "degraded" and st.status["e2e_errors"] == 7
    assert st.timeouts() == ["TransmissionSpeeds", "WheelSpeeds"]
    bad = bytes([good[0] ^ 0xFF]) + good[1:]
    st.feed(can.Message(timestamp=1.1, arbitration_id=0x310, data=bad))
    assert st.counts["crc_errors"] == 1 and st.counts["status"] == 1   # not taken


def test_sparkline_marks_invalid_and_gaps():
    h = [(0.0, 0.0, True), (0.5, 10.0, True), (1.0, 5.0, False)]
    s = sparkline(h, 4, 1.0, 1.0)
    assert len(s) == 4 and s[0] == "▁" and "█" in s and s[-1] == "·" and " " in s


def test_not_a_terminal_plays_the_log_and_prints_one_screen(mixed_log):
    r = subprocess.run(ESTIMATOR + ["monitor", "--log", str(mixed_log), "--speed", "0"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "end of log" in r.stdout and "T_L" in r.stdout and "ok" in r.stdout
    r = subprocess.run(ESTIMATOR + ["monitor", "-i", "virtual", "-c", "x"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "needs a terminal" in r.stderr


def _pane(session: str) -> str:
    return subprocess.run(["tmux", "capture-pane", "-p", "-t", session], capture_output=True, text=True).stdout


def _wait(session: str, pred, timeout: float) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = _pane(session)
        if pred(text):
            return text
        time.sleep(0.2)
    raise AssertionError(f"pane never matched; last:\n{_pane(session)}")


def _step(text: str) -> int | None:
    import re

    m = re.search(r"step (\d+)", text)
    return int(m.group(1)) if m else None


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux not installed (Debian package tmux)")
def test_monitor_in_tmux_starts_updates_survives_quiet_bus_and_quits_on_q(mixed_log, tmp_path):
    session = f"cte-mon-{int(time.time() * 1000) % 10**8}"
    rc_file = tmp_path / "rc"
    cmd = (f"cd {ROOT} && {' '.join(ESTIMATOR)} monitor --log {mixed_log} --speed 1; "
           f"echo $? > {rc_file}; sleep 30")
    subprocess.run(["tmux", "new-session", "-d", "-s", session, "-x", "110", "-y", "30", cmd], check=True)
    try:
        first = _wait(session, lambda t: "estimator monitor" in t and _step(t) is not None, 30)
        s1 = _step(first)
        later = _wait(session, lambda t: (_step(t) or 0) != s1, 10)               # it updates
        assert "T_c" in later and "T_L" in later and "input timeouts" in later
        quiet = _wait(session, lambda t: "quiet: no frame for" in t, 10)          # the bus goes quiet
        assert "estimator monitor" in quiet
        back = _wait(session, lambda t: "quiet" not in t and (_step(t) or 0) > 150, 15)   # and comes back
        assert "shift phase" in back
        subprocess.run(["tmux", "send-keys", "-t", session, "q"], check=True)
        end = time.monotonic() + 10
        while not rc_file.exists() and time.monotonic() < end:
            time.sleep(0.1)
        assert rc_file.read_text().strip() == "0"
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)
