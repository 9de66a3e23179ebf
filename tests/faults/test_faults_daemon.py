"""Fault campaign, the live daemon (issue 12 failure 1 and "Why"): `estimator run` on a python-can virtual
bus, fed a vehicle-sim drive in real time by a player in the same process, stopped by SIGTERM. The daemon
never exits on bus input, and SIGTERM with `--record` leaves a complete recording at once."""
from __future__ import annotations

import pytest

from faultlib import CLUTCH_EST, INPUT_IDS, TRANS_SPEEDS, Frame, recording, run_daemon
from test_faults_frames import _output_minus_2000_then_0

pytestmark = pytest.mark.slow


def _check(run, frames):
    assert not run.timed_out and "Traceback" not in run.stderr, run.stderr[-3000:]
    assert run.code == 0, run.stderr[-3000:]
    rx, tx = recording(run)
    sent = sum(f.can_id in INPUT_IDS for f in frames)
    assert sum(f.can_id in INPUT_IDS for f in rx) == sent            # every input frame recorded
    return rx, tx


def test_sigterm_with_record_exits_at_once_with_a_complete_recording(tmp_path, drive):
    frames = [f for f in drive if f.t < 1.5]
    run = run_daemon(frames, tmp_path)
    rx, tx = _check(run, frames)
    stopped = float(run.stdout.split("stopped ")[1].split()[0])
    assert 0 <= stopped < 1.0, run.stdout
    assert sum(f.can_id == CLUTCH_EST for f in tx) > 100


def test_output_speed_minus_2000_then_0_does_not_stop_the_daemon(tmp_path, drive):
    """Issue 12.1: `estimator run` exited 1 (ZeroDivisionError) on two valid frames."""
    frames = _output_minus_2000_then_0(drive)
    run = run_daemon(frames, tmp_path)
    rx, tx = _check(run, frames)
    end = max(f.t for f in rx if f.can_id in INPUT_IDS)
    late = [f for f in tx if f.can_id == CLUTCH_EST and end - 0.3 < f.t < end - 0.02]
    assert len(late) > 20 and all(f.data[1] & 0x10 for f in late)    # EstimateValid (bit 12) at the end


class _RaisingPipeline:
    """The daemon's pipeline, except that `on_frame` raises (an internal error) on the input frames whose
    data start with `marker` (one frame made for it), as a bug triggered by bus input would."""

    def __init__(self, pipeline, marker: bytes):
        object.__setattr__(self, "_p", pipeline)
        object.__setattr__(self, "_marker", marker)
        object.__setattr__(self, "raised", 0)

    def on_frame(self, msg):
        if bytes(msg.data[:len(self._marker)]) == self._marker:
            object.__setattr__(self, "raised", self.raised + 1)
            raise ZeroDivisionError("float division by zero")
        return self._p.on_frame(msg)

    def __getattr__(self, name):
        return getattr(self._p, name)

    def __setattr__(self, name, value):
        setattr(self._p, name, value)


def test_an_internal_error_on_one_frame_is_counted_and_the_daemon_goes_on(drive, caplog):
    """Goal of issue 12: the live daemon never exits on bus input. A frame whose processing raises is
    counted (`internal_error`), logged in one line, the observers restart, and the daemon keeps estimating:
    on a python-can virtual bus, in real time, the daemon thread in this process."""
    import logging
    import os
    import threading
    import time

    import can

    from estimator.service.daemon import Daemon
    from estimator.service.setup import load_setup

    channel = f"faults-guard-{os.getpid()}"
    s = load_setup(None, {"bus": {"interface": "virtual", "channel": channel}})
    d = Daemon(s.config, s.calibration, s.codec, install_signals=False)
    marker = b"\xde\xad\xbe\xef"
    d.pipeline = guarded = _RaisingPipeline(d.pipeline, marker)
    frames = [f for f in drive if f.t < 2.9]
    bad_at = next(i for i, f in enumerate(frames) if f.can_id == TRANS_SPEEDS and f.t > 1.0)
    frames[bad_at:bad_at] = [Frame(frames[bad_at].us, TRANS_SPEEDS, marker + bytes(4))] * 3
    out = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    listener = can.Bus(interface="virtual", channel=channel)
    caplog.set_level(logging.WARNING, logger="estimator.daemon")
    th = threading.Thread(target=d.run, daemon=True)
    th.start()
    try:
        assert d.ready.wait(10)
        t0 = time.monotonic() - frames[0].t
        for i, f in enumerate(frames):                      # paced in real time
            dt = t0 + f.t - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            if i == bad_at:
                wall_bad = time.time()
            out.send(can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=f.extended))
        wall_end = time.time()
        time.sleep(0.2)
        assert th.is_alive()
    finally:
        d.request_stop()
        th.join(5)
        out.shutdown()
    assert not th.is_alive()
    got = []
    while (m := listener.recv(0)) is not None:
        if m.arbitration_id == CLUTCH_EST:
            got.append(m)
    listener.shutdown()
    assert guarded.raised == 3 and d.errors.get("internal_error") == 3
    lines = [r.getMessage() for r in caplog.records if "internal" in r.getMessage()]
    assert lines[0].startswith("internal error while processing frame 0x110: ZeroDivisionError")
    assert lines[1:] == [lines[1]] and lines[1].startswith("2 more internal_error")   # rate-limited, summed up
    assert all("\n" not in ln and "Traceback" not in ln for ln in lines)
    # every other input frame processed (or, on a loaded machine, counted as shed), estimates going on,
    # and the observers (reset at the bad frames) valid again (EstimateValid, bit 12)
    st = d.pipeline.stats
    assert st["frames_input"] + d.rx_shed == sum(f.can_id in INPUT_IDS for f in frames) - 3
    after = [m for m in got if wall_bad + 0.05 < m.timestamp < wall_end - 0.05]
    assert len(after) > 50 and any(m.data[1] & 0x10 for m in after)
