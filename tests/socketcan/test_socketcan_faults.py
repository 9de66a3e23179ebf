"""One daemon on vcan0, fed by a Python sender that survives link loss (canplayer exits on a send error),
watched by a raw-socket receiver; the tests run in file order against it:

bad frames (cansend: bad CRC, wrong DLC, repeated counter, unknown IDs, error frames) -> counted in the
status frame's E2EErrorCount, estimates stay valid; sustained faults (stuck counter, CRC) -> the input's
timeout bit + EstimateValid = 0, then back; `ip link set vcan0 down/up` and delete + re-create -> the
daemon survives, sends invalid estimates while inputs are gone, resumes by itself; a cangen flood of
unrelated IDs -> kernel filters keep it away: CPU cost and lost frames (counter gaps, recording vs sent,
the daemon's own socket overflow count and shed count) are reported and bounded.
"""

from __future__ import annotations

import json
import os
import time

import pytest

from test_socketcan_live import save_artifacts

from cte_vcan import (CLUTCH_ID, IFACE, INPUT_IDS, STATUS_ID, Background, Receiver,
                      Sender, decode, fast_fields, ensure_vcan, iface_stats, ip, link_admin_skip_reason,
                      proc_cpu_seconds, read_candump, run_tool, start_daemon)

pytestmark = pytest.mark.socketcan

IN_VM = os.environ.get("CTE_VM_GUEST") == "1"
SLOW = 4.0 if IN_VM else 1.0                    # emulated guest: everything takes longer
READY_TIMEOUT = 90.0 if IN_VM else 30.0
DECIMATE = 4 if IN_VM else 1   # every 4th frame per message under TCG (timeouts allow it: factor 10)
WAIT = 60.0 if IN_VM else 10.0
FLOOD_CPU_PP = 5.0   # the flood may cost the daemon at most 5 % of a core (percentage points)
REPORT: dict = {}    # numbers for the summary line (printed at the end)


class Live:
    def __init__(self, daemon, sender, receiver):
        self.d, self.sender, self.rx = daemon, sender, receiver
        self._seen = 0
        self._st: list[dict] = []
        self._est: list[dict] = []

    def _update(self) -> None:
        """Decode the frames received since the last call (once each, by hand: cheap under TCG)."""
        frames = self.rx.frames
        n = len(frames)
        for f in frames[self._seen:n]:
            d = fast_fields(f.can_id, f.data)
            if d is not None:
                d["t"] = f.t
                (self._st if f.can_id == STATUS_ID else self._est).append(d)
        self._seen = n

    def status(self, since: float) -> list[dict]:
        self._update()
        return [x for x in self._st if x["t"] >= since]

    def est(self, since: float) -> list[dict]:
        self._update()
        return [x for x in self._est if x["t"] >= since]

    def fault_for(self, mode: str, can_id: int, frames: int, until, timeout: float) -> bool:
        """Turn a sender fault on for at least `frames` frames of can_id and until `until()` is true."""
        n0 = self.sender.sent_by_id.get(can_id, 0)
        setattr(self.sender, f"{mode}_id", can_id)
        end = time.monotonic() + timeout
        ok = False
        try:
            while time.monotonic() < end:
                if self.sender.sent_by_id.get(can_id, 0) - n0 >= frames and until():
                    ok = True
                    break
                time.sleep(0.1)
        finally:
            setattr(self.sender, f"{mode}_id", None)
        return ok

    def e2e(self) -> int:
        st = self.status(0)
        return st[-1]["E2EErrorCount"] if st else -1

    def wait_valid(self, timeout: float, since: float | None = None) -> float | None:
        """Seconds until a valid estimate arrives after `since` (default now), None on timeout."""
        t0 = time.monotonic() if since is None else since
        while time.monotonic() - t0 < timeout:
            if any(e["EstimateValid"] for e in self.est(t0)):
                return round(time.monotonic() - t0, 2)
            time.sleep(0.1)
        return None

    def wait_for(self, pred, timeout: float, since: float) -> bool:
        """Poll until pred(status_frames_since, estimate_frames_since) is true. The emulated daemon may
        lag its input by seconds: wait on what it reports, not on the wall clock."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self.status(since), self.est(since)):
                return True
            time.sleep(0.1)
        return False

    def settle_status(self) -> int:
        """E2EErrorCount once a fresh status frame has arrived (status every 100 ms)."""
        t = time.monotonic()
        deadline = t + 3 * SLOW
        while time.monotonic() < deadline:
            st = self.status(t)
            if st:
                return st[-1]["E2EErrorCount"]
            time.sleep(0.05)
        return self.e2e()


@pytest.fixture(scope="module")
def live(tmp_path_factory, steady_log, faults_config):
    reason = link_admin_skip_reason()
    if reason:
        pytest.skip(reason)
    tmp = tmp_path_factory.mktemp("faults")
    frames = [f for f in read_candump(steady_log) if f.can_id in INPUT_IDS]
    d = start_daemon(tmp, "--config", str(faults_config))
    rx = sender = None
    try:
        REPORT["ready_s"] = round(d.wait_ready(READY_TIMEOUT), 1)
        rx = Receiver(ids=(CLUTCH_ID, STATUS_ID))
        sender = Sender(frames, decimate=DECIMATE)
        lv = Live(d, sender, rx)
        REPORT["first_valid_s"] = lv.wait_valid(30 * SLOW)
        yield lv
    finally:
        for x in (sender, rx):
            if x is not None:
                x.stop()
        rc = d.stop()
        REPORT["daemon_rc"] = rc
        REPORT["stop_s"] = d.extra.get("stop_s")
        (tmp / "daemon.stderr.txt").write_text(d.stderr)
        REPORT["error_frame_logged"] = "error frame" in d.stderr
        REPORT["daemon_stderr_tail"] = d.stderr[-600:]
        ensure_vcan()
        if rx is not None:
            with open(tmp / "received.log", "w") as f:
                f.writelines(f"({x.t:.6f}) {IFACE} {x.can_id:03X}#{x.data.hex().upper()}\n" for x in rx.frames)
        save_artifacts(tmp, "faults")


def test_daemon_estimates_from_the_python_sender(live):
    assert REPORT.get("first_valid_s") is not None, "no valid estimate within the start-up window"
    assert live.d.alive()
    # the hand decoder the waits use agrees with cantools on what was received
    sample = [f for f in list(live.rx.frames)[-60:]]
    by_cantools = {(d.t, d.name): d.signals for d in decode(sample, (CLUTCH_ID, STATUS_ID))}
    for f in sample:
        name = "ClutchTorqueEst" if f.can_id == CLUTCH_ID else "EstimatorStatus"
        mine = fast_fields(f.can_id, f.data)
        assert mine == {k: by_cantools[(f.t, name)][k] for k in mine}


def test_unknown_ids_and_error_frames_are_harmless(live, steady_log):
    """Unknown 11-bit IDs, a 29-bit frame with our 0x100's number and CAN error frames are no E2E errors;
    a bad-CRC frame sent after them marks when the daemon has processed them (exactly +1)."""
    good = next(f for f in read_candump(steady_log) if f.can_id == 0x100)
    before = live.settle_status()
    t0 = time.monotonic()
    for frame in ("123#1122334455667788", "7FF#00", "1ABCDEF0#0102030405060708", "00000100#0000000000000000",
                  "20000004#0000000000000000", "20000040#0000000000000000"):   # last two: CAN error frames
        run_tool("cansend", IFACE, frame)
    run_tool("cansend", IFACE, f"100#{bytes([good.data[0] ^ 0x5A]).hex()}{good.data[1:].hex()}")
    assert live.wait_for(lambda st, _: st and st[-1]["E2EErrorCount"] > before, WAIT, t0), \
        "the marker (bad CRC) was never counted"
    time.sleep(0.3)
    after = live.settle_status()
    assert live.d.alive()
    assert after - before == 1, f"E2EErrorCount {before} -> {after}: unknown IDs / error frames counted"


def test_bad_frames_are_counted_and_estimates_stay_valid(live, steady_log):
    good = next(f for f in read_candump(steady_log) if f.can_id == 0x110)   # TransmissionSpeeds
    bad_crc = bytes([good.data[0] ^ 0x5A]) + good.data[1:]
    before = live.settle_status()
    t0 = time.monotonic()
    run_tool("cansend", IFACE, f"110#{bad_crc.hex()}")          # bad CRC
    run_tool("cansend", IFACE, f"111#{bad_crc.hex()}")          # bad CRC (0x110's payload under 0x111)
    run_tool("cansend", IFACE, "100#0102")                     # wrong DLC
    run_tool("cansend", IFACE, f"110#{good.data[:7].hex()}")     # wrong DLC
    for _ in range(3):                                          # the same counter again and again
        run_tool("cansend", IFACE, f"110#{good.data.hex()}")
    ok = live.wait_for(lambda st, _: st and st[-1]["E2EErrorCount"] - before >= 6, WAIT, t0)
    after = live.settle_status()
    REPORT["bad_frames_counted"] = after - before
    assert live.d.alive()
    # 2 CRC + 2 DLC + >= 2 counter errors (the first copy may land as skipped/sequence, the next repeated)
    assert ok, f"E2EErrorCount {before} -> {after} after 7 bad frames"
    # A stale copy of a frame (the repeated counter) makes its counter the reference (counter_sequence,
    # as AUTOSAR's WRONGSEQUENCE), so the next stream frame may be rejected too: an input can time out
    # briefly (with every 4th frame under TCG one rejected frame is already > the timeout). What must
    # hold: inputs come back by themselves, estimates valid again.
    t1 = time.monotonic()
    back = live.wait_for(lambda st, est: st and st[-1]["InputTimeoutMask"] == 0 and est
                         and est[-1]["EstimateValid"], WAIT, t1)
    st = live.status(t0)
    REPORT["single_bad_frames_masks"] = sorted({x["InputTimeoutMask"] for x in st})
    assert back, f"inputs/estimates did not recover after single bad frames: {REPORT['single_bad_frames_masks']}"


@pytest.mark.parametrize("mode,can_id,bit", [("freeze", 0x110, 1), ("corrupt", 0x100, 0)])
def test_sustained_fault_times_the_input_out_and_recovers(live, mode, can_id, bit):
    """A stuck alive counter (frozen sender) / a CRC fault for longer than the timeout: that input's bit
    in InputTimeoutMask and EstimateValid = 0; the fault gone: mask clear and valid again."""
    before = live.settle_status()
    t0 = time.monotonic()
    seen = live.fault_for(mode, can_id, 30, lambda: any(x["InputTimeoutMask"] & (1 << bit) for x in live.status(t0))
                          and any(not e["EstimateValid"] for e in live.est(t0)), WAIT)
    t1 = time.monotonic()
    back = live.wait_for(lambda st, est: any(x["InputTimeoutMask"] == 0 for x in st)
                         and any(e["EstimateValid"] for e in est), WAIT, t1)
    assert live.d.alive()
    assert seen, f"{mode} 0x{can_id:X}: timeout bit {bit} / invalid estimates never seen: " \
                 f"{sorted({x['InputTimeoutMask'] for x in live.status(t0)})}"
    assert back, f"no valid estimate + clear mask within {WAIT:.0f} s after the {mode} fault ended"
    after = live.settle_status()
    assert after > before, f"E2EErrorCount {before} -> {after} across the {mode} fault: " \
                           f"{[x['E2EErrorCount'] for x in live.status(t0)][::5]}"
    REPORT[f"{mode}_recovery_s"] = round(time.monotonic() - t1, 1)


def _gap(live, break_link, restore_link, name: str):
    """Inputs stop, the link breaks for 1 s and comes back; inputs stay away until the daemon has said
    on the bus that they are gone (invalid estimates, all 5 timeout bits), then return."""
    live.sender.paused.set()
    time.sleep(0.2)
    break_link()
    time.sleep(1.0)
    restore_link()
    t_up = time.monotonic()
    said = live.wait_for(lambda st, est: est and not est[-1]["EstimateValid"]
                         and st and st[-1]["InputTimeoutMask"] == 0x1F, WAIT, t_up)
    t_resume = time.monotonic()
    live.sender.paused.clear()
    back = live.wait_for(lambda st, est: any(e["EstimateValid"] for e in est), WAIT, t_resume)
    assert live.d.alive(), f"daemon died across the {name}"
    between = [e for e in live.est(t_up) if e["t"] < t_resume]
    REPORT[f"{name}_invalid_frames_while_inputs_gone"] = sum(not e["EstimateValid"] for e in between)
    REPORT[f"{name}_resume_s"] = round(time.monotonic() - t_resume, 1) if back else None
    assert said, f"after the {name} the daemon never sent invalid estimates with all 5 inputs timed out"
    assert not any(e["EstimateValid"] for e in between[-5:]), "valid estimates while all inputs were gone"
    assert back, f"estimates did not become valid again within {WAIT:.0f} s after the {name}"


def test_link_down_up(live):
    _gap(live, lambda: ip("link", "set", IFACE, "down"), lambda: ip("link", "set", IFACE, "up"), "link_down_up")


def test_interface_deleted_and_recreated(live):
    _gap(live, lambda: ip("link", "del", IFACE), ensure_vcan, "delete_recreate")
    assert live.rx.reopens > 0


def _rx_settled(live, timeout: float = 30.0 * SLOW) -> int:
    """The daemon's rx count once it stopped moving for two sd_notify STATUS periods (1 s each)."""
    last, since = -2, time.monotonic()
    end = since + timeout
    while time.monotonic() < end:
        rx = int(live.d.status().get("rx", -1))
        if rx != last:
            last, since = rx, time.monotonic()
        elif time.monotonic() - since >= 2.2:
            return rx
        time.sleep(0.2)
    return last


def _lost(live) -> tuple[int, int]:
    """(frames lost at the daemon's socket, frames it shed) from its sd_notify STATUS."""
    st = live.d.status()
    return int(st.get("overflow", -1)), int(st.get("shed", -1))


def _cpu_window(live, seconds: float) -> float:
    pid = live.d.proc.pid
    c0, t0 = proc_cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return 100.0 * (proc_cpu_seconds(pid) - c0) / (time.monotonic() - t0)


def test_flood_of_unrelated_ids(live):
    """cangen at full rate (random 29-bit IDs): the daemon's kernel filters drop them."""
    assert live.wait_valid(WAIT) is not None
    window = 3.0
    REPORT["cpu_no_flood_pct"] = round(_cpu_window(live, window), 1)
    e2e0 = live.settle_status()
    lost0 = _lost(live)
    stats0 = iface_stats()
    live.sender.sent_log = []
    with Background(["cangen", IFACE, "-g", "0", "-i", "-e", "-I", "r", "-L", "8", "-D", "r"]) as flood:
        t0 = time.monotonic()
        cpu = _cpu_window(live, window)
        dt = time.monotonic() - t0
        assert flood.proc.poll() is None, "cangen stopped"
    sent = live.sender.sent_log
    live.sender.sent_log = None
    stats1 = iface_stats()
    time.sleep(0.5 * SLOW)
    e2e1 = live.settle_status()
    time.sleep(1.5)                           # a fresh sd_notify STATUS (every 1 s)
    lost1 = _lost(live)
    REPORT.update({
        "cpu_flood_pct": round(cpu, 1),
        "flood_frames_per_s": round((stats1["rx_packets"] - stats0["rx_packets"] - len(sent)) / dt),
        "our_frames_sent_in_flood": len(sent),
        "e2e_errors_in_flood": e2e1 - e2e0,
        "daemon_socket_overflow": lost1[0] - lost0[0], "daemon_shed": lost1[1] - lost0[1],
        "iface_rx_dropped": stats1["rx_dropped"] - stats0["rx_dropped"],
    })
    live.flood_sent = sent
    assert live.d.alive()
    assert e2e1 - e2e0 == 0, f"{e2e1 - e2e0} E2E errors (counter gaps = lost frames) during the flood"
    assert lost1 == lost0, f"the daemon's socket overflowed / it shed frames in the flood: {lost0} -> {lost1}"
    # The kernel filter itself: with our sender paused, not one flood frame may reach the daemon's socket
    # (its sd_notify STATUS rx= count stays put). Independent of CPU accounting under emulation.
    live.sender.paused.set()
    rx0 = _rx_settled(live)                   # the lagging daemon has processed its queue
    with Background(["cangen", IFACE, "-g", "0", "-i", "-e", "-I", "r", "-L", "8", "-D", "r"]):
        time.sleep(2.5)
    rx1 = _rx_settled(live)
    live.sender.paused.clear()
    REPORT["daemon_rx_during_idle_flood"] = rx1 - rx0
    assert rx0 >= 0 and rx1 == rx0, f"flood frames reached the daemon: rx {rx0} -> {rx1}"
    if IN_VM:
        # guest CPU time under TCG follows the host's contention (cangen's vCPU competes with the daemon's
        # on a shared host): reported, asserted only natively
        print(f"\nflood CPU (emulated): {REPORT['cpu_no_flood_pct']} % -> {REPORT['cpu_flood_pct']} %")
        return
    assert REPORT["cpu_flood_pct"] - REPORT["cpu_no_flood_pct"] <= FLOOD_CPU_PP, REPORT


def test_daemon_stops_cleanly_and_lost_nothing(live):
    """Stop it (SIGTERM) and compare its input recording with what the sender sent during the flood."""
    live.sender.stop()
    live.rx.stop()
    rc = live.d.stop()
    assert rc == 0, f"daemon exit code {rc} after SIGTERM"
    rec = [(f.can_id, f.data) for f in read_candump(live.d.record) if f.can_id in INPUT_IDS and f.direction != "T"]
    have = {}
    for k in rec:
        have[k] = have.get(k, 0) + 1
    missing = 0
    for k in getattr(live, "flood_sent", []):
        if have.get(k, 0) > 0:
            have[k] -= 1
        else:
            missing += 1
    REPORT["lost_in_flood_recording_vs_sent"] = missing
    assert "error frame" in live.d.stderr, "the daemon did not log the CAN error frames it received"
    print("\nsocketcan faults:", json.dumps({k: v for k, v in REPORT.items() if k != "daemon_stderr_tail"}))
    assert missing == 0, f"{missing} of our frames sent during the flood are missing from the daemon's recording"
