"""can-utils as the peer on a real vcan0: canplayer plays the host-made drive log, the daemon estimates,
candump records its broadcast; the broadcast decodes with cantools, equals the replay of the daemon's own
input recording bit for bit (the identity) and agrees with `estimator replay` of the original log.

A deliberately broken daemon (`--listen-only`: never transmits) must make the same check fail."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from cte_vcan import (CLUTCH_ID, IFACE, INPUT_IDS, OUTPUT_ID, PY, STATUS_ID, TX_IDS, Background, decode,
                      proc_cpu_seconds, read_candump, run_tool, start_daemon)

pytestmark = pytest.mark.socketcan

IN_VM = os.environ.get("CTE_VM_GUEST") == "1"
READY_TIMEOUT = 90.0 if IN_VM else 30.0        # daemon start: ~10 s of imports under TCG
# Agreement of the live estimates with `estimator replay` of the original log. The live daemon sees the
# frames with the kernel's receive stamps (canplayer's pacing jitter: ~1 ms on a host, several ms under
# TCG), so observer inputs differ slightly in time; measured in the VM and on the host: docs/vm.md.
TOL_RMS_NM = 30.0
TOL_P95_NM = 20.0
MIN_VALID_AGREE = 0.90
DRAIN_TIMEOUT = 60.0 if IN_VM else 10.0        # the emulated daemon lags: let it process its queue


def expected_inputs(log: Path) -> int:
    return sum(1 for f in read_candump(log) if f.can_id in INPUT_IDS)


def save_artifacts(tmp: Path, name: str) -> None:
    """Copy a run's files to $CTE_VM_ARTIFACTS (the VM harness: the host's job directory) for inspection."""
    dest = os.environ.get("CTE_VM_ARTIFACTS")
    if dest:
        import shutil

        shutil.copytree(tmp, Path(dest) / name, dirs_exist_ok=True)


@dataclass
class LiveRun:
    broadcast: list
    recording: list
    replay_of_recording: list
    daemon_rc: int
    ready_s: float
    stderr: str
    played: int
    stats: dict = field(default_factory=dict)


def live_drive(tmp: Path, drive_log: Path, *daemon_args: str, frames: int | None = None,
               settle: float = 0.5, replay: bool = True) -> LiveRun:
    """Daemon up (READY=1) -> candump -L on our tx ids -> canplayer plays the log -> stop daemon -> stop
    candump -> `estimator replay` of the daemon's input recording."""
    tmp.mkdir(parents=True, exist_ok=True)
    d = start_daemon(tmp, *daemon_args)
    play_s = None
    try:
        ready = d.wait_ready(READY_TIMEOUT)
        log_iface = next(f for f in open(drive_log) if f.startswith("(")).split()[1]
        filt = ",".join(f"{i:03X}:7FF" for i in TX_IDS)
        dump = Background(["candump", "-L", f"{IFACE},{filt}"], stdout=tmp / "broadcast.log")
        try:
            time.sleep(0.5)
            src = drive_log
            if frames:  # this canplayer has no -n: play the first `frames` frames of a copy
                src = tmp / "drive-head.log"
                with open(drive_log) as fi, open(src, "w") as fo:
                    fo.writelines(line for _, line in zip(range(frames), fi))
            play = ["canplayer", "-I", str(src), f"{IFACE}={log_iface}"]
            t0 = time.monotonic()
            run_tool(*play, timeout=120)
            play_s = time.monotonic() - t0
            time.sleep(settle)
            d.extra["drain_s"] = d.wait_rx(expected_inputs(src), timeout=DRAIN_TIMEOUT)
            d.extra["cpu_s"] = round(proc_cpu_seconds(d.proc.pid), 2)
            assert d.alive(), f"daemon died while the log played:\n{d.stderr[-2000:]}"
        finally:
            rc = d.stop()
            time.sleep(0.3)
            dump.stop()
    finally:
        d.stop()
    played = expected_inputs(src)
    broadcast = read_candump(tmp / "broadcast.log")
    recording = read_candump(d.record) if d.record and d.record.exists() else []
    replayed = []
    if recording and replay:
        cfg = list(daemon_args[daemon_args.index("--config"):][:2]) if "--config" in daemon_args else []
        run_tool(PY, "-m", "estimator", "replay", str(d.record), *cfg, "--out",
                 str(tmp / "replay-of-record.log"), timeout=300)
        replayed = read_candump(tmp / "replay-of-record.log")
    save_artifacts(tmp, tmp.name)
    return LiveRun(broadcast, recording, replayed, rc, ready, d.stderr, played,
                   {"play_s": play_s, "cpu_s": d.extra.get("cpu_s"), **{k: v for k, v in d.extra.items()}})


def _rows(frames, t0: float) -> list[tuple[float, int, dict]]:
    return [(x.t - t0, x.signals["EstimateValid"], x.signals) for x in decode(frames, (CLUTCH_ID,))]


def _interp(rows, t):
    lo, hi = 0, len(rows) - 1
    if not rows or t < rows[0][0] or t > rows[-1][0]:
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if rows[mid][0] <= t:
            lo = mid
        else:
            hi = mid
    a, b = rows[lo], rows[hi]
    w = 0.0 if b[0] == a[0] else (t - a[0]) / (b[0] - a[0])
    return a, b, w


#: an input this many of its median periods old is overdue to the observers (LATE_FACTOR); after it is back
#: they re-converge within RECOVER_S (docs/observers.md "Validity": 30-80 ms measured, kalman ~300 ms)
OVERDUE_PERIODS = 3.0
RECOVER_S = 0.4


def overdue_windows(rec_in, t0: float) -> list[tuple[float, float]]:
    """Where the daemon's received input stream had a gap its observers rightly call overdue (canplayer
    starved in a loaded TCG guest: 116 ms gaps in a 10 ms stream measured), from OVERDUE_PERIODS after the
    last frame before the gap to RECOVER_S after the first one after it; times since t0."""
    stamps: dict[int, list[float]] = {}
    for f in rec_in:
        stamps.setdefault(f.can_id, []).append(f.t - t0)
    out = []
    for ts in stamps.values():
        gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
        if len(gaps) < 10:
            continue
        med = gaps[len(gaps) // 2]
        out += [(a + OVERDUE_PERIODS * med, b + RECOVER_S) for a, b in zip(ts, ts[1:]) if b - a > OVERDUE_PERIODS * med]
    return out


def agreement(run: LiveRun, drive_log: Path, ref_log: Path) -> dict:
    """Live estimates (their pipeline stamps from the recording) against the replay of the original log,
    both on time since the first input frame. EstimateValid is compared outside the windows where the
    received stream itself had an overdue input (the replay of the original log has none there; the
    identity covers those steps)."""
    rec_in = [f for f in run.recording if f.can_id in INPUT_IDS and f.direction != "T"]
    rec_out = [f for f in run.recording if f.can_id in TX_IDS and f.direction != "R"]
    drive_in = [f for f in read_candump(drive_log) if f.can_id in INPUT_IDS]
    live = _rows(rec_out, rec_in[0].t)
    ref = _rows(read_candump(ref_log), drive_in[0].t)
    windows = overdue_windows(rec_in, rec_in[0].t)
    errs, agree, n, excused = [], 0, 0, 0
    for t, valid, sig in live:
        hit = _interp(ref, t)
        if hit is None:
            continue
        if any(a <= t <= b for a, b in windows):
            excused += 1
            continue
        a, b, w = hit
        ref_valid = a[1] if w < 0.5 else b[1]
        n += 1
        agree += valid == ref_valid
        if valid and a[1] and b[1]:
            for name in ("ClutchTorqueLumpedEst", "Clutch1TorqueEst", "Clutch2TorqueEst"):
                errs.append(abs(sig[name] - (a[2][name] * (1 - w) + b[2][name] * w)))
    errs.sort()
    return {
        "compared": n, "excused_overdue": excused, "valid_agree": agree / n if n else 0.0, "torque_samples": len(errs),
        "rms_nm": math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else math.inf,
        "p95_nm": errs[int(0.95 * (len(errs) - 1))] if errs else math.inf,
        "max_nm": errs[-1] if errs else math.inf,
    }


def check_live(run: LiveRun, drive_log: Path, ref_log: Path) -> tuple[list[str], dict]:
    """Everything the live path must satisfy; returns (problems, numbers). Empty problems = pass."""
    problems: list[str] = []
    ours = [f for f in run.broadcast if f.can_id in TX_IDS]
    est = decode(ours, (CLUTCH_ID,))
    out = decode(ours, (OUTPUT_ID,))
    st = decode(ours, (STATUS_ID,))
    nums = {"broadcast_frames": len(ours), "clutch_est": len(est), "output_est": len(out), "status": len(st),
            "recorded": len(run.recording), "played_inputs": run.played, "daemon_rc": run.daemon_rc,
            "ready_s": round(run.ready_s, 2), **run.stats}
    if run.daemon_rc != 0:
        problems.append(f"daemon exit code {run.daemon_rc} after SIGTERM")
    if not est or not out:
        problems.append(f"no estimate frames on {IFACE} ({len(est)} ClutchTorqueEst, {len(out)} OutputTorqueEst)")
        return problems, nums
    if not st:
        problems.append("no EstimatorStatus frames")
    if not any(e.signals["EstimateValid"] for e in est):
        problems.append("no valid estimate in the broadcast")
    # frames of one observer step carry the same step counter
    steps_c = [e.signals["ClutchEstStep"] for e in est]
    steps_o = [o.signals["OutputEstStep"] for o in out]
    if steps_c[:len(steps_o)] != steps_o[:len(steps_c)]:
        problems.append("ClutchEstStep / OutputEstStep differ between the frames of one step")
    # the identity: replay of the daemon's own input recording reproduces its broadcast bit for bit
    bc = [(f.can_id, f.data) for f in ours]
    rp = [(f.can_id, f.data) for f in run.replay_of_recording if f.can_id in TX_IDS]
    nums["replay_of_recording_frames"] = len(rp)
    if bc != rp:
        first = next((i for i, (x, y) in enumerate(zip(bc, rp)) if x != y), min(len(bc), len(rp)))
        problems.append(f"identity broken: broadcast {len(bc)} frames vs replay of the recording {len(rp)}, "
                        f"first difference at frame {first}: "
                        f"broadcast {[(hex(i), d.hex()) for i, d in bc[first:first + 3]]} vs "
                        f"replay {[(hex(i), d.hex()) for i, d in rp[first:first + 3]]}")
    rec_rx = sum(1 for f in run.recording if f.can_id in INPUT_IDS and f.direction != "T")
    nums["recorded_inputs"] = rec_rx
    if rec_rx != run.played:
        problems.append(f"daemon recorded {rec_rx} input frames, canplayer played {run.played}")
    ag = agreement(run, drive_log, ref_log) if run.recording else {}
    nums.update({k: round(v, 3) if isinstance(v, float) else v for k, v in ag.items()})
    if ag:
        if ag["rms_nm"] > TOL_RMS_NM or ag["p95_nm"] > TOL_P95_NM:
            problems.append(f"live vs replay of the original log: RMS {ag['rms_nm']:.1f} N·m (tol {TOL_RMS_NM}), "
                            f"p95 {ag['p95_nm']:.1f} N·m (tol {TOL_P95_NM})")
        if ag["compared"] < 50:
            problems.append(f"only {ag['compared']} steps with timely inputs to compare ({ag['excused_overdue']} "
                            f"excused: the received stream had overdue inputs there)")
        elif ag["valid_agree"] < MIN_VALID_AGREE:
            problems.append(f"EstimateValid agrees with the replay on {ag['valid_agree']:.1%} of the steps "
                            f"(< {MIN_VALID_AGREE:.0%})")
    return problems, nums


def test_canplayer_daemon_candump_identity_and_agreement(tmp_path, drive_log, ref_log, service_config):
    run = live_drive(tmp_path / "live", drive_log, "--config", str(service_config))
    problems, nums = check_live(run, drive_log, ref_log)
    print("\nsocketcan live:", json.dumps(nums))
    assert not problems, "\n".join(problems) + f"\n{json.dumps(nums)}\ndaemon stderr:\n{run.stderr[-1500:]}"


def test_broken_daemon_fails_the_check(tmp_path, drive_log, ref_log, service_config):
    """The same check against a daemon that never transmits (--listen-only) must report failure."""
    run = live_drive(tmp_path / "broken", drive_log, "--config", str(service_config), "--listen-only", frames=300, settle=0.3,
                     replay=False)
    problems, nums = check_live(run, drive_log, ref_log)
    print("\nsocketcan listen-only:", json.dumps(nums), problems)
    assert nums["broadcast_frames"] == 0, "a --listen-only daemon transmitted"
    assert any("no estimate frames" in p for p in problems), problems
