"""ASAM MDF4 (.mf4) logs through python-can's MF4Reader/MF4Writer (optional extra `mf4` = asammdf):
vehicle-sim writes them, open_log reads them back as the candump log of the same run, `estimator replay`
gives the same estimates, and a corrupt or truncated file is a one-line error, exit 3.

What MF4 keeps (python-can's writer): float64 seconds relative to the header start time, which python-can
takes from the wall clock at writer open (~1.8e9 s). Epoch timestamps (real captures) come back bit for
bit; timestamps from 0 (vehicle-sim) within half a float64 ulp at the wall clock, 2**-23 s = 119 ns
(writer clock between 2004 and 2038), i.e. finer than candump's 1 us. The bus channel is kept as a
number only (vcan0 -> 0).
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from itertools import pairwise
from pathlib import Path

import pytest

pytest.importorskip("asammdf")

import can

from estimator.cli import main as estimator_main
from estimator.service.io import LogError, open_log, open_writer
from vehicle_sim.cli import main as sim_main

ROOT = Path(__file__).resolve().parents[1]
HALF_ULP = math.ulp(time.time()) / 2          # 2**-23 s until 2038: what a time-from-0 stamp may move


def key(m):
    return (m.arbitration_id, m.is_extended_id, m.is_fd, m.bitrate_switch, m.error_state_indicator,
            m.is_remote_frame, m.is_error_frame, m.dlc, bytes(m.data), m.is_rx)


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert len(lines) == 1 and lines[0].startswith("estimator: error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One vehicle-sim run (upshift-1-2, seed 0) written as candump .log and as .mf4."""
    d = tmp_path_factory.mktemp("mf4")
    for ext in ("log", "mf4"):
        assert sim_main(["--scenario", "upshift-1-2", "--log", str(d / f"x.{ext}")]) == 0
    return d


def test_sim_mf4_reads_back_as_the_candump_log(run):
    from dbc.codec import Codec
    from vehicle_sim.cli import encoded_frames, simulate_arrays

    src, ref_src = open_log(run / "x.mf4"), open_log(run / "x.log")
    got, ref = list(src), list(ref_src)
    assert src.format == "mf4" and len(got) == len(ref) == 1799
    assert [key(m) for m in got] == [key(m) for m in ref]
    assert src.stats == {"frames": 1799} and ref_src.stats["frames"] == 1799
    # the channel survives as a number only; a filter by name matches that number
    assert src.channels == {"0": 1799} and ref_src.channels == {"vcan0": 1799}
    assert sum(1 for _ in open_log(run / "x.mf4", channel="vcan0")) == 1799
    assert sum(1 for _ in open_log(run / "x.mf4", channel="vcan1")) == 0
    # timestamps: the sim's exact times within 2**-23 s in mf4, rounded to the microsecond in candump
    arrays, _ = simulate_arrays("upshift-1-2", "production", 0, None, True)
    t_sim = encoded_frames(arrays, Codec())[0].tolist()
    dm = [abs(m.timestamp - t) for m, t in zip(got, t_sim)]
    dc = [abs(m.timestamp - t) for m, t in zip(ref, t_sim)]
    assert max(dm) <= HALF_ULP and max(dc) <= 0.5e-6 + 1e-12
    assert max(dm) > 0                                    # not bit exact: relative to a ~1.8e9 s start
    assert max(abs(a.timestamp - b.timestamp) for a, b in zip(got, ref)) <= 0.5e-6 + HALF_ULP
    assert all(a.timestamp <= b.timestamp for a, b in pairwise(got))


def test_open_writer_mf4_keeps_candump_and_epoch_timestamps(run, tmp_path):
    ref = list(open_log(run / "x.log"))
    out = tmp_path / "y.mf4"
    with open_writer(out) as w:                           # microsecond stamps from 0
        for m in ref:
            w.write(m)
    got = list(open_log(out))
    assert [key(m) for m in got] == [key(m) for m in ref]
    assert all(abs(a.timestamp - b.timestamp) <= HALF_ULP for a, b in zip(got, ref))
    assert [round(m.timestamp, 6) for m in got] == [m.timestamp for m in ref]     # to the us: exact
    t0 = 1797140510.123456                                # epoch stamps: bit for bit
    ep = tmp_path / "epoch.mf4"
    with open_writer(ep) as w:
        for m in ref:
            w.write_frame(t0 + m.timestamp, m.arbitration_id, bytes(m.data))
    assert [m.timestamp for m in open_log(ep)] == [t0 + m.timestamp for m in ref]


def test_mf4_special_frames(tmp_path):
    """Error, remote, extended, empty and CAN FD frames (MF4 keeps them in three channel groups)."""
    kinds = [{"is_error_frame": True, "data": bytes(8)}, {"arbitration_id": 0x5AA, "is_remote_frame": True, "dlc": 3},
             {"arbitration_id": 0x1ABCDEF0, "is_extended_id": True, "data": b"\x01\x02"}, {"arbitration_id": 0x0C0},
             {"arbitration_id": 0x124, "is_fd": True, "bitrate_switch": True, "error_state_indicator": True,
              "data": b"\x11"},
             {"arbitration_id": 0x0C1, "data": bytes(range(20)), "is_fd": True}]
    msgs = [can.Message(timestamp=1.0 + k / 10, **{"is_extended_id": False, **kw}) for k, kw in enumerate(kinds)]
    out = tmp_path / "special.mf4"
    with open_writer(out) as w:
        for m in msgs:
            w.write(m)
    src = open_log(out)
    assert [key(m) for m in src] == [key(m) for m in msgs]
    assert src.stats == {"frames": 6, "fd_frames": 2, "error_frames": 1, "remote_frames": 1}


def test_mf4_timestamps_do_not_depend_on_the_readers_time_zone(tmp_path, monkeypatch):
    """python-can's MF4Writer stores its start time as naive local time; our writer stores it in UTC,
    so a log written in one zone reads the same in another (python-can's own files shift by the zone
    difference)."""
    if not hasattr(time, "tzset"):
        pytest.skip("no time.tzset")
    out = tmp_path / "tz.mf4"
    stamps = [1797140510.123456, 1.5]
    try:
        monkeypatch.setenv("TZ", "America/New_York")
        time.tzset()
        with open_writer(out) as w:
            for t in stamps:
                w.write_frame(t, 0x100, b"\x01")
        monkeypatch.setenv("TZ", "Asia/Kolkata")
        time.tzset()
        assert [m.timestamp for m in open_log(out)] == stamps
    finally:
        monkeypatch.undo()
        time.tzset()


def _replay(capsys, log, out):
    code = estimator_main(["replay", str(log), "--out", str(out)])
    _o, err = capsys.readouterr()
    assert code == 0, err
    return out.read_text().splitlines(), err.splitlines()[-1]


def test_replay_mf4_gives_the_candump_estimates(run, tmp_path, capsys):
    """Same estimate frames, bit for bit, timestamps included (they are written to the microsecond, and
    the sub-us moves of the input stamps change no estimate). The one difference: the output channel
    (mf4 keeps no channel name: replay writes its default can0 instead of the input's vcan0)."""
    est_log, sum_log = _replay(capsys, run / "x.log", tmp_path / "a.log")
    est_mf4, sum_mf4 = _replay(capsys, run / "x.mf4", tmp_path / "b.log")
    assert len(est_log) == len(est_mf4) == 627
    assert all(" vcan0 " in ln for ln in est_log) and all(" can0 " in ln for ln in est_mf4)
    assert [ln.replace(" vcan0 ", " can0 ") for ln in est_log] == est_mf4
    assert sum_log.split(";")[0] == sum_mf4.split(";")[0]  # frames/inputs/estimates counts alike
    assert "1799 frames (1199 inputs, 0 rejected, 0 late)" in sum_mf4


def _damaged(run, tmp_path, how):
    raw = bytearray((run / "x.mf4").read_bytes())
    p = tmp_path / f"{how}.mf4"
    if how == "corrupt":                                  # 200 bytes in the middle: the deflated CAN data
        mid = len(raw) // 2
        raw[mid:mid + 200] = b"\xff" * 200
    elif how == "truncated":
        raw = raw[:len(raw) // 2]
    elif how == "header-only":
        raw = raw[:100]
    elif how == "empty":
        raw = b""
    elif how == "not-mdf":
        raw = bytes(range(256)) * 20
    p.write_bytes(bytes(raw))
    return p


@pytest.mark.parametrize("how,frag", [("corrupt", "corrupt mf4"), ("truncated", "cannot open log"),
                                      ("header-only", "cannot open log"), ("empty", "not a valid ASAM MDF"),
                                      ("not-mdf", "not a valid ASAM MDF")])
def test_bad_mf4_is_one_line_exit_3(run, tmp_path, capsys, how, frag):
    p = _damaged(run, tmp_path, how)
    code = estimator_main(["replay", str(p), "--out", str(tmp_path / "o.log")])
    _o, err = capsys.readouterr()
    line = one_line_error(err)
    assert code == 3 and p.name in line and frag in line
    with pytest.raises(LogError, match=frag):
        list(open_log(p))


@pytest.mark.parametrize("how", ["corrupt", "truncated"])
def test_bad_mf4_as_a_process_prints_one_line(run, tmp_path, how):
    """Also nothing from asammdf's own stderr handler or a half-built MDF4's __del__ at exit."""
    p = _damaged(run, tmp_path, how)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "estimator", "replay", str(p)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 3 and r.stderr.count("\n") == 1, r.stderr
    one_line_error(r.stderr)


def test_read_error_while_iterating_mf4_is_a_log_error(run, monkeypatch):
    """A decode error after the open (asammdf reads chunk by chunk) is a LogError too, not a silent stop."""
    orig = can.io.mf4.MF4Reader.__iter__

    def broken(self):
        for k, m in enumerate(orig(self)):
            if k == 1000:
                raise ValueError("array-shape mismatch\nmore")
            yield m

    monkeypatch.setattr(can.io.mf4.MF4Reader, "__iter__", broken)
    src = open_log(run / "x.mf4")
    with pytest.raises(LogError, match=r"^cannot read log .*x\.mf4: corrupt mf4 after 1000 frames: "
                                       r"array-shape mismatch$"):
        list(src)
