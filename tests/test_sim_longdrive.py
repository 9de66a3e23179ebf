"""Long drives (issue 14 item 6): the drive run in pieces is the drive run whole, bit for bit (plant,
sensor model, frames, log); --duration composes a varied drive; --list-scenarios; vehicle-sim streams
to its log with memory that does not grow with the drive; progress only on a terminal."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ttyutil import pty_run

from vehicle_sim import drives, scenarios, sensors, simulate
from vehicle_sim.bus_model import BusStream, drive_pieces, grid_step
from vehicle_sim.sim import PlantRun, concat

ROOT = Path(__file__).resolve().parents[1]
VSIM = str(Path(sys.executable).parent / "vehicle-sim")
KMH = 1 / 3.6


@pytest.fixture(scope="module")
def mixed():
    """30 s of a long tip-in drive: the tip-in open loop, the stop, the hand-over to the speed driver,
    shifts — and the whole run of it."""
    sc = drives.drive("tip-in", 30.0, seed=1)
    return sc, simulate(sc)


def _same(a, b):
    assert np.array_equal(a.t, b.t)
    assert a.names == b.names
    for n in a.names:
        assert np.array_equal(a[n], b[n]), n


# ------------------------------------------------------------------ pieces == whole
@pytest.mark.parametrize("seconds", [0.7, 3.3])
def test_plant_in_pieces_is_the_one_piece_run(mixed, seconds):
    sc, whole = mixed
    pieces = list(PlantRun(sc).chunks(seconds))
    assert len(pieces) >= 9
    _same(concat(pieces), whole)
    assert pieces[-1].meta["final_state"] == whole.meta["final_state"]


def _jittery():
    """Production sensors with 3 ms receive-stamp jitter: frames stamped past a piece's end are common."""
    import dataclasses

    return dataclasses.replace(sensors.PRODUCTION, stamp_jitter=3e-3)


@pytest.mark.parametrize("profile,seed,seconds", [("production", 5, 1.3), ("paper", 2, 0.45),
                                                  (_jittery(), 1, 0.6)])
def test_sensor_model_in_pieces_is_the_whole_record(mixed, profile, seed, seconds):
    sc, whole = mixed
    ref = sensors.bus_sample_arrays(whole, profile, seed)
    got = [arr for _p, arr in drive_pieces(sc, profile, seed, seconds=seconds)]
    assert len(got) >= 20
    for m, ms in ref.messages.items():
        assert np.array_equal(np.concatenate([g.messages[m].t for g in got]), ms.t), m
        for s, v in ms.signals.items():
            assert np.array_equal(np.concatenate([g.messages[m].signals[s] for g in got]), v), (m, s)
    if not isinstance(profile, str):        # frames stamped past a piece's end did wait for the next
        run = PlantRun(sc)
        st = BusStream(run.meta, profile, seed, t0=0.0, t_end=run.t_end,
                       dt=grid_step(run.n_rows, run.save_dt))
        held = 0
        for piece in run.chunks(seconds):
            st.feed(piece, final=False)
            held += len(st._held)
        assert held >= 10


def test_streamed_log_is_the_one_piece_log(monkeypatch, tmp_path):
    """vehicle-sim --log in pieces of 0.9 s: byte for byte the log of the whole drive encoded at once
    (counters continue across pieces, frames in the same order)."""
    from dbc.codec import Codec
    from vehicle_sim import cli

    monkeypatch.setattr(cli, "PIECE_S", 0.9)
    p = tmp_path / "pieces.log"
    assert cli.main(["--scenario", "city-cycle", "--duration", "12", "--seed", "4", "-q", "--log", str(p)]) == 0
    arrays, _ = cli.simulate_arrays("city-cycle", "production", 4, 12.0, True)
    cli.write_log(arrays, Codec(), tmp_path / "whole.log")
    a, b = p.read_bytes(), (tmp_path / "whole.log").read_bytes()
    assert a.count(b"\n") > 7000 and a == b


# ------------------------------------------------------------------ composed drives
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index ranges where mask is true."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def test_short_duration_is_the_scenario_cut_short_and_own_duration_is_it():
    assert drives.drive("city-cycle", 30.0) == scenarios.get("city-cycle", duration=30.0)
    assert drives.drive("launch") == scenarios.get("launch")
    assert drives.drive("launch", 10.0) == scenarios.get("launch", duration=10.0)
    with pytest.raises(scenarios.ScenarioError, match="unknown scenario"):
        drives.drive("warp-drive", 100.0)
    with pytest.raises(scenarios.ScenarioError, match="duration"):
        drives.drive("city-cycle", 9000.0)
    with pytest.raises(scenarios.ScenarioError, match="seed"):
        drives.drive("city-cycle", 900.0, seed=-1)


def test_an_hour_of_city_cycle_is_a_drive_not_a_cruise():
    sc = drives.drive("city-cycle", 3600.0, seed=0)
    assert sc.duration == 3600.0 and sc.name == "city-cycle"
    t = np.arange(0.0, 3600.0, 0.1)
    v = sc.sample(t)["v_ref"]
    city = scenarios.get("city-cycle")
    assert np.array_equal(v[t <= 80.0], city.sample(t[t <= 80.0])["v_ref"])   # starts as the cycle
    assert not np.isnan(v).any()
    stops = [r for r in _runs(v < 0.05) if r[1] - r[0] >= 20]                 # ≥ 2 s at rest
    assert len(stops) >= 30                                                   # achieved 41
    assert 0.05 < np.mean(v < 0.05) < 0.4                                     # achieved 0.20
    assert v.max() > 100 * KMH and np.percentile(v, 50) > 25 * KMH           # 126, 46 km/h
    flat = _runs(np.abs(np.diff(v)) < 1e-9)
    assert max(e - s for s, e in flat) * 0.1 < 120.0           # no long constant cruise; achieved 81 s
    # the repeats vary: cycle peaks differ
    peaks = [float(v[s:e].max()) for s, e in _runs(v > 0.05) if e - s < 1500]
    assert len(set(np.round(peaks, 2))) > 20                   # achieved 32
    assert drives.drive("city-cycle", 3600.0, seed=0) == sc
    assert not np.array_equal(drives.drive("city-cycle", 3600.0, seed=1).sample(t)["v_ref"], v)


@pytest.mark.parametrize("name", ["launch", "upshift-1-2", "downshift-2-1-coast", "tip-in", "grade-5pct",
                                  "braking"])
def test_a_long_manoeuvre_drive_repeats_the_manoeuvre_with_variation(name):
    base = scenarios.get(name)
    sc = drives.drive(name, 1800.0, seed=3)
    t = np.arange(0.0, 1800.0, 0.01)
    s = sc.sample(t)
    stretches = _runs(np.isnan(s["v_ref"]))
    assert len(stretches) >= 12                            # repeats, open loop; achieved 15-29
    assert stretches[0][0] == 0 and (sc.v0, sc.gear0) == (base.v0, base.gear0)
    own = base.sample(t[t < base.duration])                 # the first is the manoeuvre as it is
    for k in ("pedal", "brake", "grade", "gear_cmd"):
        assert np.allclose(s[k][t < base.duration], own[k]), k
    peak = [float(s["pedal"][a:b].max()) for a, b in stretches]
    if base.throttle[-1][1] > 0:
        assert len(set(np.round(peak, 3))) >= 10            # varied throttle
    if base.gear_cmd:
        assert np.count_nonzero(np.diff(s["gear_cmd"]) != 0) >= 2 * len(stretches)
    assert np.nanmax(s["v_ref"]) > 60 * KMH                 # and real driving between the repeats
    assert abs(float(s["grade"].max()) - float(s["grade"].min())) > 0.02


def test_a_long_steady_drive_holds_its_gear_and_wanders_in_speed():
    base = scenarios.get("steady-4")
    sc = drives.drive("steady-4", 1200.0, seed=0)
    s = sc.sample(np.arange(0.0, 1200.0, 0.1))
    assert (s["gear_cmd"] == 4).all()
    assert np.all(np.abs(s["v_ref"] / base.v0 - 1) <= 0.15 + 1e-9)
    assert np.std(s["v_ref"]) > 0.03 * base.v0 and np.ptp(s["grade"]) > 0.02


def test_a_composed_drive_is_driven_on_the_plant():
    """4 minutes of a random drive on the plant: the speed driver follows its legs, every manoeuvre ends
    at rest before the speed driver takes over again, the gearbox goes through its gears."""
    sc = drives.drive("random-drive", 240.0, seed=6)       # 2 city legs, 3 manoeuvres
    t, v, gear = [], [], []
    for piece in PlantRun(sc).chunks(20.0):
        t.append(piece.t[::50])
        v.append(piece["v"][::50])
        gear.append(piece["gear_actual"][::50])
    t, v, gear = np.concatenate(t), np.concatenate(v), np.concatenate(gear)
    ref = sc.sample(t)["v_ref"]
    ok = ~np.isnan(ref)
    assert ok.mean() < 0.97                                 # has open-loop manoeuvres
    err = np.abs(v - ref)[ok]
    assert np.median(err) < 0.1 and np.percentile(err, 99) < 2.0     # achieved 0.015 / 1.4 m/s
    for a, b in _runs(~ok):
        if b < len(t):
            assert v[b] < 0.5, f"not at rest when the speed driver takes over at {t[b]:.1f} s"
    assert len(np.unique(gear)) >= 4 and v.max() > 50 * KMH


# ------------------------------------------------------------------ the CLI
def test_list_scenarios_shows_name_duration_and_one_line(capsys):
    from vehicle_sim.cli import main

    assert main(["--list-scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name, dur, text in drives.catalogue():
        row = [ln for ln in lines if ln.split()[:1] == [name]]
        assert len(row) == 1 and f" {dur:g} s " in row[0] and row[0].rstrip().endswith(text) and text, name
    assert drives.RANDOM in {ln.split()[0] for ln in lines if ln.strip()}
    assert any("--duration" in ln for ln in lines)


def test_duration_beyond_the_scenario_composes_and_logs_it(tmp_path, capsys):
    from estimator.service.io import open_log
    from vehicle_sim.cli import main

    p = tmp_path / "long.log"
    assert main(["--scenario", "launch", "--duration", "75", "--log", str(p)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "over 75.00 s" in err
    frames = list(open_log(p))
    assert frames[-1].timestamp > 74.9 and len(frames) > 40000
    assert main(["--scenario", "random-drive", "--duration", "0.5", "-q", "--log", str(p)]) == 0
    assert capsys.readouterr().err == ""


def _pty_run(argv, env):
    return pty_run(argv, env, ROOT)


def test_progress_on_a_terminal_only_and_not_with_quiet(tmp_path):
    pytest.importorskip("rich")
    env = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "INVOCATION_ID", "CTE_NO_PROGRESS")}
    argv = [VSIM, "--scenario", "city-cycle", "--duration", "40", "--log", str(tmp_path / "a.log")]
    code, text = _pty_run(argv, env)
    assert code == 0 and "s of drive" in text and "ETA" in text and "real time" in text, text
    code, text = _pty_run(argv + ["--quiet"], env)
    assert code == 0 and text.strip() == "", text
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0 and "ETA" not in r.stderr and r.stderr.count("\n") == 1


def test_interrupted_run_keeps_a_partial_log_and_says_so(tmp_path):
    import signal
    import time

    out = tmp_path / "drive.log"
    p = subprocess.Popen([VSIM, "--scenario", "city-cycle", "--duration", "3600", "--log", str(out)],
                         cwd=ROOT, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".tmp-{}-drive.log".format(p.pid)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (partial.exists() and partial.stat().st_size > 1 << 20):
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 143, err
    kept = tmp_path / "drive.log.partial"
    assert not out.exists() and kept.exists() and kept.stat().st_size > 1 << 20
    assert err.count("\n") == 1 and "interrupted (SIGTERM) at" in err and str(kept) in err
    last = kept.read_text().splitlines()[-1]
    assert last.startswith("(") and "#" in last                    # whole lines up to the stop


def _peak_rss_mb(argv) -> float:
    """Peak RSS of one child process alone, MB (benchmarks/bench_longdrive.peak_rss: through a small
    wrapper, since a child exec'd from this big pytest process would report at least its RSS)."""
    sys.path.insert(0, str(ROOT))
    from benchmarks.bench_longdrive import peak_rss

    m = peak_rss(argv)
    assert m["code"] == 0, m["stderr"]
    return m["peak_rss_mb"]


def test_memory_does_not_grow_with_the_drive(tmp_path):
    """vehicle-sim as a process: peak RSS of a 5-minute drive within a few MB of a 1-minute one (the
    whole-record path grew ≈1.1 MB per s of drive: 4.1 GB for an hour). The hour: docs/sensors.md."""
    base = [VSIM, "--scenario", "city-cycle", "-q", "--log", str(tmp_path / "m.log"), "--duration"]
    _peak_rss_mb(base + ["1"])                              # a warm numba cache for both
    short = _peak_rss_mb(base + ["60"])
    long_ = _peak_rss_mb(base + ["300"])
    assert long_ - short < 15.0, (short, long_)             # achieved: 187.2 vs 187.8 MB
    assert long_ < 300.0, (short, long_)


def test_demo_duration_beyond_the_scenario_is_the_long_drive(tmp_path):
    """`estimator demo --scenario upshift-1-2 --duration 12`: 12 s of the composed drive (the upshift,
    the stop, the next leg), not 3 s of upshift held for 9 s."""
    from clutch_demo import run_demo

    r = run_demo(scenario="upshift-1-2", duration=12.0, plots=False, quiet=True, out_dir=tmp_path)
    t = r["truth"]["t"]
    assert t[-1] > 11.9 and r["frames"] > 6000
    sc = drives.drive("upshift-1-2", 12.0, seed=0)
    assert np.isnan(sc.sample(np.array([2.0]))["v_ref"][0]) and not np.isnan(sc.sample(np.array([11.9]))["v_ref"][0])
