"""`estimator plot` streams its logs (issue 12 "bounded memory"): the logs are read in chunks into bounded
series (min/max envelopes, spans), so the memory does not grow with the log; on a short log the series
hold the whole log's samples (chunk boundaries change nothing), peaks are kept, and a time window is drawn
from its own samples."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from estimator import plot  # noqa: E402
from estimator.kernel.pipeline import Pipeline  # noqa: E402
from estimator.service.replay import TruthCollector, run_replay  # noqa: E402
from estimator.service.setup import load_setup  # noqa: E402
from vehicle_sim.cli import main as sim_main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    p = tmp_path_factory.mktemp("plot") / "launch.log"
    assert sim_main(["--scenario", "launch", "--seed", "4", "--log", str(p)]) == 0
    return p


def _whole(setup, log):
    """What the figures drew before: the whole log in arrays."""
    from estimator.service.replay import open_log

    rows = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in open_log(str(log))]
    fa = plot.FrameArrays(rows)
    tc = TruthCollector(setup.out_codec)
    for t, i, d in rows:
        tc.feed_frame(t, i, d)
    est = run_replay([str(log)], Pipeline.from_setup(setup), collect=True).estimates
    return est, tc.arrays(), plot.measured_from_frames(fa, setup.codec, setup.signal_map, setup.calibration)


def test_streamed_series_hold_the_whole_logs_samples_whatever_the_chunks(drive, monkeypatch):
    setup = load_setup()
    est, truth, measured = _whole(setup, drive)
    monkeypatch.setattr(plot, "CHUNK", 700)           # many chunk boundaries inside the 10 s drive
    data = plot.load_plot_data(setup, [drive])
    n = len(est["t"])
    assert data.count == (n, int(est["valid"].sum())) and n > 900
    for k in ("T_c", "T_c1", "T_c2", "T_o", "T_L"):
        for flag in (True, False):
            sel = data.est["valid"] == flag
            assert set(data.est[k][sel]) == set(est[k][est["valid"] == flag]), (k, flag)
        assert set(data.truth[k]) == set(truth[k]), k
    assert set(est["t"]) <= set(data.est["t"])          # (+ points a third into a bin of two: its extremes)
    for k in ("omega_t", "omega_o", "omega_w"):
        assert set(measured[k][0]) <= set(data.measured[k][0]), k
        assert set(data.measured[k][1]) == set(measured[k][1]), k
    # the spans are the whole log's: shift phases from the truth, invalid estimates, bus gear shifts
    assert data.spans["phase"] == {p: plot.spans(truth["t"], truth["phase"] == p) for p in (1, 2)}
    assert data.spans["invalid"] == plot.spans(est["t"], ~est["valid"])
    no_truth = plot.PlotData(None, None, measured)
    gears = plot.MeasuredStream(setup.codec, setup.signal_map, setup.calibration)
    for fa in plot._chunks([drive], None):
        gears.add(fa)
    gears.finish()
    assert gears.spans() == plot.shift_spans(no_truth) and gears.spans()["shift"]


def test_a_long_series_keeps_its_peaks_in_bounded_points():
    from estimator.envelope import Envelope

    rng = np.random.default_rng(1)
    t = np.arange(720_000) * 0.01                          # 2 h at 100 Hz
    x = np.cumsum(rng.normal(size=t.size))
    x[123_456] += 1e4                                      # one spike of one sample
    env = Envelope(("v",))
    for a in range(0, t.size, 16_384):
        env.add(t[a:a + 16_384], {"v": x[a:a + 16_384]})
    s = env.series()
    assert s["t"].size <= 4 * 4096 and s["v"].max() == x.max() and s["v"].min() == x.min()
    # every bin's extremes: the max over any 10 s stretch of the series is the raw one there
    for lo in (0.0, 1234.5, 5000.0):
        m, ms = (t >= lo) & (t < lo + 10), (s["t"] >= lo) & (s["t"] < lo + 10)
        assert s["v"][ms].max() <= x[m].max() + 1e-12


def test_a_window_is_drawn_from_its_own_samples(drive):
    setup = load_setup()
    whole = plot.load_plot_data(setup, [drive])
    data = plot.load_plot_data(setup, [drive], t_range=(3.0, 5.0))
    te = data.est["t"]
    assert te.min() >= 3.0 and te.max() <= 5.0 and data.count == whole.count
    assert data.truth["t"].min() >= 2.0 and data.truth["t"].max() <= 6.0      # interpolation edges: 1 s beyond
    assert data.t0() == whole.t0() == 0.0
    assert all(3.0 <= a <= b <= 5.0 for a, b in data.spans["invalid"])       # the window's own


def test_nothing_in_the_window_is_one_line(drive, tmp_path, capsys):
    from estimator.cli import main

    code = main(["plot", str(drive), "--from", "1000", "--to", "2000", "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert code == 3 and "between 1000 s and 2000 s (--from/--to)" in err and err.count("\n") == 1


@pytest.mark.slow
def test_plot_peak_rss_does_not_grow_with_the_log(tmp_path):
    """`estimator plot LOG --out page.png` as a process on 3 vs 18 minutes of production-rate log (an input
    log with truth: replayed, speeds from the bus): peak RSS within 1.2x. Before (the whole log read into
    arrays): 10 min 186 MB, 2 h see docs/service.md."""
    from benchmarks import memory

    rows, period = memory.drive_lines()
    rss = {}
    for minutes in (3, 18):
        log = tmp_path / f"d{minutes}.log"
        memory.tiled_log(log, minutes, rows, period)
        cmd = [sys.executable, "-m", "estimator", "plot", str(log), "--out", str(tmp_path / "page.png")]
        rss[minutes], code, tail = memory.peak_rss_mb(cmd)
        assert code == 0, tail
        assert (tmp_path / "page.png").stat().st_size > 20_000
        log.unlink()
    assert rss[18] <= 1.2 * rss[3], rss


def test_wheels_and_gears_of_separate_messages_across_chunks(monkeypatch):
    """Wheel speeds in messages of their own stamps (ω_w on the first wheel's instants, the others
    interpolated) and gears with their own instants: streamed in chunks, the whole log's values and spans."""
    setup = load_setup()
    cal = setup.calibration
    axle = ("v_w_fl", "v_w_fr") if cal.vehicle.driven_axle == "front" else ("v_w_rl", "v_w_rr")
    rng = np.random.default_rng(2)
    n = 3000                             # 30 s: bins of 10 ms, at most two samples a bin (no decimation)
    t1 = np.cumsum(rng.uniform(0.0051, 0.015, n))
    t2 = np.cumsum(rng.uniform(0.0051, 0.015, n)) + 0.003
    w1, w2 = rng.normal(10, 1, n), rng.normal(10, 1, n)
    ta, tt = np.cumsum(rng.uniform(0.05, 0.15, 600)), np.cumsum(rng.uniform(0.05, 0.15, 600)) + 0.02
    ga, gt = rng.integers(1, 4, 600).astype(float), rng.integers(1, 4, 600).astype(float)
    series = {axle[0]: (t1, w1), axle[1]: (t2, w2), "gear_actual": (ta, ga), "gear_target": (tt, gt)}
    edges = np.linspace(0, max(t1[-1], t2[-1], ta[-1], tt[-1]) + 1, 23)

    def chunk(bounds):                   # the samples of each signal in [lo, hi): what a chunk decodes
        lo, hi = bounds
        return {k: (t[(t >= lo) & (t < hi)], v[(t >= lo) & (t < hi)]) for k, (t, v) in series.items()
                if ((t >= lo) & (t < hi)).any()}

    monkeypatch.setattr(plot, "_bus_signals", lambda fa, codec, smap: chunk(fa))
    ms = plot.MeasuredStream(setup.codec, setup.signal_map, cal)
    for lo, hi in zip(edges, edges[1:]):
        ms.add((lo, hi))
    got = ms.finish()
    whole = plot.measured_from_frames((edges[0], edges[-1]), setup.codec, setup.signal_map, cal)
    assert set(got["omega_w"][1]) == set(whole["omega_w"][1]) and len(whole["omega_w"][1]) == n
    assert ms.spans() == plot.shift_spans(plot.PlotData(None, None, whole)) and ms.spans()["shift"]
