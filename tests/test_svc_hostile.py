"""Hostile input that used to stop, hang or poison the service (issue 12 items 1, 2, 4; issue 14 item 1):
each test failed before its fix."""
from __future__ import annotations

import gzip
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from estimator.calibration import load_calibration
from estimator.cli import main as estimator_main
from estimator.config import load_config
from estimator.kernel.pipeline import Pipeline
from estimator.service.replay import run_replay

CODEC = Codec()
CAL = load_calibration()
ROOT = Path(__file__).resolve().parents[1]


def _frames(duration: float = 4.0, seed: int = 3) -> list[can.Message]:
    from vehicle_sim.cli import iter_messages
    from vehicle_sim.results import synthetic_result
    from vehicle_sim.sensors import bus_sample_arrays

    arr = bus_sample_arrays(synthetic_result(duration, shift_at=duration / 2), "production", seed=seed,
                            truth=False)
    return list(iter_messages(arr, CODEC))


FRAMES = _frames()


def _write(path: Path, frames) -> Path:
    with open(path, "w") as f:
        for m in frames:
            f.write(f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n")
    return path


def _pipe(variant="improved", **over) -> Pipeline:
    o = {"estimator": {"variant": variant}}
    o.update(over)
    return Pipeline(load_config(None, o), CAL, CODEC)


class _Counters:
    def __init__(self):
        self.c = {}

    def frame(self, t, name, signals):
        spec = CODEC.message(name)
        n = self.c.get(name, 0)
        self.c[name] = (n + 1) & 15
        return can.Message(timestamp=t, arbitration_id=spec.frame_id, data=CODEC.encode(name, signals, n),
                           is_extended_id=False)


# ------------------------------------------------------------------------- issue 12.1: two valid frames
@pytest.mark.parametrize("variant", ["improved", "paper", "kalman"])
def test_output_speed_minus_2000_then_0_while_initialising_does_not_crash(variant):
    """OutputShaftSpeed -2000 rpm then 0 rpm (valid CRC and counters) before the wheel speeds arrive: the
    improved observer initialised on an extrapolated speed > 5 rad/s and divided by the sample 0."""
    c = _Counters()
    p = _pipe(variant)
    out = []
    eng = {"EngineSpeed": 2000, "EngineTorqueActual": 100, "AcceleratorPedal": 20}
    trs = {"TurbineSpeed": 1900, "InputShaft1Speed": 1900, "InputShaft2Speed": 1100}
    for k in range(3):
        t = 0.010 * k
        out += p.on_frame(c.frame(t + 0.001, "EngineData", eng))
        out += p.on_frame(c.frame(t + 0.002, "TransmissionSpeeds", trs))
        out += p.on_frame(c.frame(t + 0.003, "TransmissionOutput", {
            "GearActual": 2, "GearTarget": 2, "OutputShaftSpeed": -2000.0 if k == 0 else 0.0}))
    wheels = {f"WheelSpeed{w}": 40.0 for w in ("FL", "FR", "RL", "RR")}
    for k in range(3, 60):
        t = 0.010 * k
        out += p.on_frame(c.frame(t + 0.001, "EngineData", eng))
        out += p.on_frame(c.frame(t + 0.002, "TransmissionSpeeds", trs))
        out += p.on_frame(c.frame(t + 0.003, "TransmissionOutput", {
            "GearActual": 2, "GearTarget": 2, "OutputShaftSpeed": 0.0}))
        if k % 2:
            out += p.on_frame(c.frame(t + 0.004, "WheelSpeeds", wheels))
    out += p.finish()
    assert p.stats["frames_input"] > 100 and any(m.arbitration_id == 0x300 for m in out)


# ------------------------------------------------------------------ issue 12.2: one bad timestamp
def _replay(path: Path, tmp: Path, name: str):
    p = _pipe()
    out = tmp / f"{name}.out.log"
    t0 = time.monotonic()
    res = run_replay([path], p, out_path=out)
    return res, p, out.read_bytes(), time.monotonic() - t0


def _stamp(m: can.Message, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False)


def test_one_epoch_stamp_in_a_sim_log_is_an_outlier(tmp_path):
    """A single line stamped at a Unix epoch time made the grid run for ever (both engines)."""
    clean = _replay(_write(tmp_path / "clean.log", FRAMES), tmp_path, "clean")
    bad = list(FRAMES)
    bad.insert(len(bad) // 2, _stamp(FRAMES[len(bad) // 2], 1797140510.945989))
    res, p, data, wall = _replay(_write(tmp_path / "epoch.log", bad), tmp_path, "epoch")
    assert wall < 30
    assert data == clean[2]                     # the outlier changed nothing else
    assert p.stats["time_outliers"] == 1 and p.stats["time_jumps"] == 0


def test_a_foreign_frame_stamped_6h_ahead_does_not_make_later_frames_late(tmp_path):
    clean = _replay(_write(tmp_path / "clean.log", FRAMES), tmp_path, "clean")
    bad = list(FRAMES)
    i = len(bad) // 3
    bad.insert(i, can.Message(timestamp=FRAMES[i].timestamp + 6 * 3600, arbitration_id=0x555, data=b"\x01\x02",
                              is_extended_id=False))
    res, p, data, _ = _replay(_write(tmp_path / "plus6h.log", bad), tmp_path, "plus6h")
    assert p.stats["late_frames"] == 0 and p.stats["time_outliers"] == 1
    assert data == clean[2]
    assert res.estimates["valid"].mean() == pytest.approx(clean[0].estimates["valid"].mean())


@pytest.mark.parametrize("jump", [3600.0, -3600.0])
def test_a_confirmed_jump_restarts_the_time_base(tmp_path, jump):
    """The second half of the drive an hour later (or earlier): a new time base, estimates valid again,
    no frame counted late."""
    half = len(FRAMES) // 2
    base = [_stamp(m, m.timestamp + 7200.0) for m in FRAMES]       # (candump stamps are not negative)
    frames = base[:half] + [_stamp(m, m.timestamp + jump) for m in base[half:]]
    res, p, data, wall = _replay(_write(tmp_path / "jump.log", frames), tmp_path, "jump")
    assert p.stats["time_jumps"] == 1 and p.stats["late_frames"] == 0 and wall < 30
    t, valid = res.estimates["t"], res.estimates["valid"]
    end = base[-1].timestamp + jump
    second = (t > end - 0.5) & (t <= end)
    assert second.sum() > 30 and valid[second].all()      # valid again by the end of the second half
    assert p.covered == pytest.approx(FRAMES[-1].timestamp - FRAMES[0].timestamp, abs=0.1)


def test_a_tick_far_ahead_returns_at_once():
    """Silent instants are skipped: a tick a day ahead (a suspended gateway) is one step, not 8.6 M."""
    p = _pipe()
    for m in FRAMES[:400]:
        p.on_frame(m)
    t0 = time.monotonic()
    out = p.on_tick(FRAMES[399].timestamp + 86400.0)
    assert time.monotonic() - t0 < 2.0 and p.silent
    assert sum(m.arbitration_id == 0x310 for m in out) >= 1       # the silent status went out


def test_horizon_must_exceed_silence():
    from estimator.config import ConfigError

    assert load_config(None, {"timeouts": {"horizon": 5.0}}).timeouts.horizon == 5.0
    with pytest.raises(ConfigError, match="must be longer than timeouts.silence"):
        load_config(None, {"timeouts": {"horizon": 1.5, "silence": 2.0}})


# ------------------------------------------------------------- issue 12.4 / 14.1: files, no lost data
def _cli(capsys, *argv):
    code = estimator_main([str(a) for a in argv])
    _, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, err


def test_out_equal_to_the_input_is_refused_and_the_input_kept(tmp_path, capsys):
    log = _write(tmp_path / "in.log", FRAMES[:500])
    before = log.read_bytes()
    for flag in ("--out", "--csv"):
        code, err = _cli(capsys, "replay", log, flag, tmp_path / "." / "in.log")
        assert code == 2 and "is an input" in err and log.read_bytes() == before
    os.link(log, tmp_path / "hard.log")          # the same inode under another name
    code, err = _cli(capsys, "replay", log, "--out", tmp_path / "hard.log")
    assert code == 2 and log.read_bytes() == before


def test_outputs_are_checked_before_the_work(tmp_path, capsys):
    log = _write(tmp_path / "in.log", FRAMES[:500])
    code, err = _cli(capsys, "replay", log, "--out", tmp_path / "x.log", "--csv", tmp_path / "nodir" / "x.csv")
    assert code == 3 and "does not exist" in err and not (tmp_path / "x.log").exists()
    code, err = _cli(capsys, "replay", log, "--out", tmp_path / "x.log", "--csv", tmp_path / "x.log")
    assert code == 2 and "twice" in err


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_full_disk_is_exit_3_not_an_internal_error(tmp_path, capsys):
    log = _write(tmp_path / "in.log", FRAMES[:2000])
    code, err = _cli(capsys, "replay", log, "--out", "/dev/full")
    assert code == 3 and "No space left" in err


@pytest.mark.parametrize("damage", ["truncated", "corrupt"])
def test_a_broken_gz_log_is_exit_3(tmp_path, capsys, damage):
    raw = "".join(f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}\n"
                  for m in FRAMES).encode() * 20
    z = bytearray(gzip.compress(raw))
    if damage == "truncated":
        z = z[: len(z) // 2]
    else:
        z[len(z) // 2: len(z) // 2 + 16] = bytes(16)
    log = tmp_path / "in.log.gz"
    log.write_bytes(bytes(z))
    code, err = _cli(capsys, "replay", log, "--out", tmp_path / "o.log")
    assert code == 3 and "compressed" in err, err


def test_sigterm_keeps_a_partial_output_and_the_old_file(tmp_path):
    """SIGTERM mid-replay: exit 143, the work done so far in OUT.partial, an existing OUT untouched."""
    frames = []
    for r in range(160):                      # 640 s of log: the first 1 MiB of output is flushed well
                                              # before the end (plain Python: tens of seconds in all)
        frames += [_stamp(m, m.timestamp + r * 4.0) for m in FRAMES]
    log = _write(tmp_path / "long.log", frames)
    out = tmp_path / "est.log"
    out.write_text("precious\n")
    proc = subprocess.Popen([sys.executable, "-m", "estimator", "replay", str(log), "--out", str(out)],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True, env=dict(os.environ, CTE_PURE_PYTHON="1"))
    deadline = time.monotonic() + 60          # (plain Python: slow enough to be stopped mid-way)
    while not any(p.stat().st_size > 0 for p in tmp_path.glob(".tmp-*")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "interrupted" in err and "est.log.partial" in err and "Traceback" not in err
    assert out.read_text() == "precious\n"
    part = (tmp_path / "est.log.partial").read_text().splitlines()
    assert len(part) > 100 and part[0].startswith("(")
    assert not list(tmp_path.glob(".tmp-*"))
