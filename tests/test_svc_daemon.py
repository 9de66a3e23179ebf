"""Daemon shell paths with scripted buses: wall-clock jumps, ENOBUFS, rotating recording, metrics."""
from __future__ import annotations

import errno
import socket
import threading
import time
import urllib.request

import can
import pytest

from estimator.service.daemon import Daemon
from estimator.service.setup import load_setup

OURS = (0x300, 0x301, 0x310, 0x302, 0x312, 0x314)     # + bounds, diagnostics, plausibility


def input_frames(duration):
    from test_svc_pipeline import synthetic_frames

    return synthetic_frames(duration)


class FakeTime:
    """The daemon's `time` module with a monotonic clock the scripted bus drives (deterministic)."""

    def __init__(self):
        self.mono = 1000.0

    def monotonic(self):
        return self.mono

    def __getattr__(self, name):
        return getattr(time, name)


class ScriptedBus:
    """Plays `frames` on a virtual clock: recv(timeout) advances the daemon's monotonic clock to the next
    frame (or by `timeout`); stamps = a wall clock (epoch) + relative frame time + jump(t)."""

    WALL0 = 1.8e9

    def __init__(self, frames, clock: FakeTime, jump=lambda t: 0.0, send_error=None):
        self.frames = list(frames)
        self.clock = clock
        self.mono0 = clock.mono
        self.i = 0
        self.jump = jump
        self.send_error = send_error
        self.sent: list[can.Message] = []
        self.done = threading.Event()

    def __call__(self, channel, filters):      # the daemon's bus_factory
        return self

    def recv(self, timeout=None):
        timeout = timeout or 0.0
        if self.i >= len(self.frames):
            self.done.set()
            self.clock.mono += timeout
            time.sleep(0.0005)                 # let the test thread run
            return None
        m = self.frames[self.i]
        rel = m.timestamp - self.frames[0].timestamp
        due = self.mono0 + rel
        if due > self.clock.mono + timeout:
            self.clock.mono += timeout
            return None
        self.clock.mono = max(self.clock.mono, due)
        self.i += 1
        return can.Message(timestamp=self.WALL0 + rel + self.jump(rel), arbitration_id=m.arbitration_id,
                           data=m.data, is_extended_id=False)

    def send(self, msg, timeout=None):
        if self.send_error is not None and len(self.sent) % 3 == 0:
            self.sent.append(None)
            raise self.send_error
        self.sent.append(msg)

    def shutdown(self):
        pass


@pytest.fixture
def clock(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr("estimator.service.daemon.time", fake)
    return fake


def run_daemon(scripted, tmp_path=None, clock="monotonic", **over):
    o = {"bus": {"interface": "virtual", "channel": "scripted"}, "estimator": {"variant": "paper"}}
    if tmp_path is not None:
        o["recording"] = {"enabled": True, "path": str(tmp_path / "rec.log"), "max_bytes": over.pop("max_bytes", 0)}
    for k, v in over.items():
        o.setdefault(k, {}).update(v)
    s = load_setup(None, o)
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False, bus_factory=scripted, clock=clock)
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    return s, d, th


def stop(d, th):
    d.request_stop()
    th.join(2)
    assert not th.is_alive()


@pytest.mark.parametrize("jump", [3600.0, -3600.0])
def test_wall_clock_jump_is_re_anchored_time_base_stays_continuous(tmp_path, clock, jump):
    frames = input_frames(1.2)
    bus = ScriptedBus(frames, clock, jump=lambda t: jump if t > 0.6 else 0.0)
    s, d, th = run_daemon(bus, tmp_path)
    assert bus.done.wait(10)
    time.sleep(0.05)
    stop(d, th)
    assert d.clock_jumps == 1
    assert d.pipeline.stats["resumes"] == 0 and d.pipeline.stats["late_frames"] == 0
    from estimator.service.io import open_log

    rx = [m.timestamp for m in open_log(tmp_path / "rec.log") if m.arbitration_id not in OURS]
    gaps = [b - a for a, b in zip(rx, rx[1:])]
    orig = [b.timestamp - a.timestamp for a, b in zip(frames, frames[1:])]
    assert len(rx) == len(frames) and max(abs(g - o) for g, o in zip(gaps, orig)) < 2e-6
    ref_bus = ScriptedBus(frames, clock)                     # the same drive without a jump
    s2, d2, th2 = run_daemon(ref_bus)
    assert ref_bus.done.wait(10)
    stop(d2, th2)
    # re-anchored to the monotonic prediction, the jumped run's stamps are the undisturbed ones: the
    # very same frames go out, bit for bit, up to the end of the input
    end = ScriptedBus.WALL0 + frames[-1].timestamp - frames[0].timestamp
    sent = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in bus.sent if m.timestamp <= end]
    ref = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in ref_bus.sent if m.timestamp <= end]
    assert len(sent) > 200 and sent == ref
    valid = [s.codec.decode(0x300, d)["EstimateValid"] for _t, i, d in sent if i == 0x300]
    assert sum(valid[len(valid) // 2:]) > 0.8 * (len(valid) - len(valid) // 2)   # valid after the jump


def test_enobufs_on_send_is_counted_not_fatal(clock):
    frames = input_frames(0.6)
    bus = ScriptedBus(frames, clock, send_error=can.CanOperationError("Failed to transmit", errno.ENOBUFS))
    s, d, th = run_daemon(bus)
    assert bus.done.wait(10)
    stop(d, th)
    n_fail = sum(m is None for m in bus.sent)
    assert n_fail > 10 and d.errors["tx_enobufs"] == n_fail
    assert d.frames_sent == len(bus.sent) - n_fail > 10


def test_rotating_recording_replays_across_files_bit_identical(tmp_path, clock):
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay

    frames = input_frames(1.0)
    bus = ScriptedBus(frames, clock)
    s, d, th = run_daemon(bus, tmp_path, max_bytes=8000)
    assert bus.done.wait(10)
    time.sleep(0.05)
    stop(d, th)
    rotated = sorted(tmp_path.glob("rec_*#*.log"), key=lambda p: p.name.split("#")[-1])
    assert len(rotated) >= 2
    files = rotated + [tmp_path / "rec.log"]
    p = Pipeline(s.config, s.calibration, s.codec)
    res = run_replay(files, p, out_path=tmp_path / "rep.log")
    sent = [(m.arbitration_id, bytes(m.data)) for m in bus.sent]
    rep = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(tmp_path / "rep.log"))]
    assert res.frames_out == len(sent) > 100 and rep == sent


def test_metrics_endpoint_on_localhost(tmp_path, clock):
    pytest.importorskip("prometheus_client")
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    frames = input_frames(1.3)
    bus = ScriptedBus(frames, clock)
    s, d, th = run_daemon(bus, metrics={"enabled": True, "port": port})
    try:
        assert bus.done.wait(10)
        time.sleep(0.1)
        body = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    finally:
        stop(d, th)
    lines = {ln.split(" ")[0]: ln.split(" ")[-1] for ln in body.splitlines() if not ln.startswith("#")}
    assert float(lines["cte_frames_received_total"]) > 100
    assert float(lines["cte_frames_sent_total"]) > 50
    assert float(lines["cte_observer_steps_total"]) > 100
    assert 'cte_state{state="ok"}' in lines and "cte_observer_step_seconds_total" in lines


def test_bitrate_is_checked_never_set(monkeypatch, caplog):
    from estimator.config import load_config
    from estimator.service import daemon as dm

    bus = load_config(None, {"bus": {"interface": "socketcan", "channel": "can0", "bitrate": 500000}}).bus
    monkeypatch.setattr(dm, "socketcan_bitrate", lambda ch: 500000)
    dm.check_bitrate(bus, "can0")                                   # match: fine
    monkeypatch.setattr(dm, "socketcan_bitrate", lambda ch: 250000)
    with caplog.at_level("WARNING"):
        dm.check_bitrate(bus, "can0")
    assert "is 250000 bit/s, configured 500000" in caplog.text
    strict = load_config(None, {"bus": {"interface": "socketcan", "channel": "can0", "bitrate": 500000,
                                        "bitrate_check": "error"}}).bus
    with pytest.raises(dm.BusSetupError, match="never sets it"):
        dm.check_bitrate(strict, "can0")
    monkeypatch.setattr(dm, "socketcan_bitrate", lambda ch: None)  # vcan: unknown -> warning only
    caplog.clear()
    with caplog.at_level("WARNING"):
        dm.check_bitrate(strict, "can0")
    assert "bitrate of can0 is unknown" in caplog.text


def test_rate_limited_warnings_carry_the_count_of_suppressed_ones(caplog):
    import logging

    from estimator.service.ratelog import RateLimitedLog

    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("t.rl"), interval=10.0, clock=lambda: now[0])
    with caplog.at_level("WARNING", logger="t.rl"):
        for i in range(50):
            now[0] = i * 0.1                   # 50 bad frames in 5 s
            rl.warn("crc", f"bad crc {i}")
        now[0] = 10.5
        rl.warn("crc", "bad crc again")
        rl.warn("dlc", "short frame")
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["bad crc 0", "bad crc again (+49 more crc since last report)", "short frame"]
    assert rl.counts["crc"] == 51


# ------------------------------------------------------------------------ frames lost on a slow CPU
class StallBus(ScriptedBus):
    """The daemon is busy for `stall` s before it reads frame `at` (the frames due meanwhile queue up);
    or the receive path loses the frames `drop` (counted in `overflows` like the kernel's SO_RXQ_OVFL
    when count=True, silently otherwise)."""

    def __init__(self, frames, clock, at=None, stall=0.0, drop=(), count=True):
        super().__init__(frames, clock)
        self.at, self.stall, self.drop, self.count = at, stall, set(drop), count
        self.overflows = 0

    def recv(self, timeout=None):
        if self.i == self.at:
            self.clock.mono += self.stall
            self.at = None
        while self.i in self.drop:
            self.i += 1
            self.overflows += self.count
        return super().recv(timeout)


def status_frames(s, bus):
    return [s.codec.decode(0x310, m.data) for m in bus.sent if m is not None and m.arbitration_id == 0x310]


def test_a_backlog_is_shed_oldest_first_counted_and_explained(clock):
    frames = input_frames(2.0)
    at = next(i for i, m in enumerate(frames) if m.timestamp - frames[0].timestamp >= 1.0)
    bus = StallBus(frames, clock, at=at, stall=0.5)
    s, d, th = run_daemon(bus)
    assert bus.done.wait(10)
    time.sleep(0.05)
    stop(d, th)
    rel = [m.timestamp - frames[0].timestamp for m in frames]
    # drained at once: the queued frames up to the first that waited <= max_lag / 2 (0.125 s; the floor
    # of the lag crept 1 ms/s over the 0.5 s stall); of each input only its newest frame went on
    queued = []
    for m, r in zip(frames[at:], rel[at:]):
        queued.append(m)
        if rel[at - 1] + 0.5 - 0.0005 - r <= 0.125:
            break
    ids = {m.arbitration_id for m in queued}
    assert len(queued) > 100 and len(ids) == 5
    assert d.sheds == 1 and d.rx_shed == len(queued) - len(ids) and d.rx_overflow == 0
    assert d.rx_read == len(frames) and d.pipeline.stats["frames_rx"] == len(frames) - d.rx_shed
    assert sum(d.shed_by_message.values()) == d.rx_shed and len(d.shed_by_message) == 5
    # the counter gaps of the shed frames are ours: no E2E error, and the status frame says how many
    assert d.pipeline.inputs.e2e_errors == 0
    st = status_frames(s, bus)
    assert st[0]["RxDropCount"] == 0 and st[-1]["RxDropCount"] == min(127, d.rx_shed)
    assert st[-1]["E2EErrorCount"] == 0
    assert f"read={len(frames)} overflow=0 shed={d.rx_shed}" in d.status_text()
    snap = d.snapshot()
    assert snap["rx_dropped"] == {"overflow": 0, "shed": d.rx_shed, "shed_other": 0}
    # and it recovers by itself: back to every frame and, once the observer re-converged, valid estimates
    # until the input ends (the paper variant: ~0.26 s after inputs return)
    valid = [s.codec.decode(0x300, m.data)["EstimateValid"] for m in bus.sent
             if m is not None and m.arbitration_id == 0x300 and 1.8 < m.timestamp - ScriptedBus.WALL0 <= 2.0]
    assert len(valid) > 15 and all(valid)


def test_max_lag_zero_never_sheds(clock):
    frames = input_frames(1.5)
    bus = StallBus(frames, clock, at=len(frames) // 2, stall=0.5)
    s, d, th = run_daemon(bus, bus={"max_lag": 0.0})
    assert bus.done.wait(10)
    stop(d, th)
    assert d.sheds == d.rx_shed == 0 and d.pipeline.stats["frames_rx"] == len(frames)
    assert d.pipeline.inputs.e2e_errors == 0


@pytest.mark.parametrize("count", [True, False])
def test_kernel_overflow_counts_explain_the_counter_gaps(clock, count):
    """Frames lost at the socket: counted (SO_RXQ_OVFL) -> the pipeline resynchronises its counters and
    no sender is blamed; lost silently (what python-can's bus did) -> counter errors out of nowhere."""
    frames = input_frames(1.5)
    drop = range(len(frames) // 2, len(frames) // 2 + 8)
    bus = StallBus(frames, clock, drop=drop, count=count)
    s, d, th = run_daemon(bus)
    assert bus.done.wait(10)
    time.sleep(0.05)
    stop(d, th)
    e2e = d.pipeline.inputs.e2e_errors
    assert d.rx_read == len(frames) - len(drop) == d.pipeline.stats["frames_rx"]
    if count:
        assert d.rx_overflow == len(drop) and e2e == 0
        assert status_frames(s, bus)[-1]["RxDropCount"] == len(drop)
        assert f"overflow={len(drop)} shed=0" in d.status_text()
    else:               # blamed on the senders (a message that lost >= 3 periods times out instead)
        assert d.rx_overflow == 0 and e2e >= 3
        assert status_frames(s, bus)[-1]["RxDropCount"] == 0
