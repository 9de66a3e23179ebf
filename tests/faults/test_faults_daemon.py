"""Fault campaign, the live daemon (issue 12 failure 1 and "Why"): `estimator run` on a python-can virtual
bus, fed a vehicle-sim drive in real time by a player in the same process, stopped by SIGTERM. The daemon
never exits on bus input, and SIGTERM with `--record` leaves a complete recording at once."""
from __future__ import annotations

import pytest

from faultlib import CLUTCH_EST, INPUT_IDS, recording, run_daemon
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
