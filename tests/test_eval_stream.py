"""The streamed report (estimator/evaluate_stream.py, estimator/envelope.py, service/report_stream.py) gives
evaluate()'s numbers in bounded memory: synthetic series in any blocking, and replays of sim drives with
shifts (`run_replay(score=True)` vs the collected arrays through evaluate()).

Tolerance: 1e-9 relative on every float of the metrics (counts exactly). What differs is summation order
(blocks vs numpy's pairwise sums: ~1e-15) and the lag's correlation curves from running sums instead of
FFTs (seen: <= 3e-13 relative on the lag)."""
import math

import numpy as np
import pytest

from estimator.envelope import Envelope, Spans
from estimator.evaluate import evaluate
from estimator.evaluate_stream import IntervalMedian, StreamEval
from estimator.plot import spans
from vehicle_sim.cli import main as sim_main

REL = 1e-9


def mismatches(a, b, path=""):
    """Paths where the two metric nests differ (floats beyond REL relative, anything else at all)."""
    if isinstance(a, dict):
        if set(a) != set(b):
            return [(path, sorted(set(a) ^ set(b)))]
        return [m for k in a for m in mismatches(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if a == b or abs(a - b) <= REL * max(abs(a), abs(b)) else [(path, a, b)]
    return [] if a == b else [(path, a, b)]


def _synthetic(seed=1, T=12.0, dt=1e-3):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T, dt)
    x = 200.0 * np.sin(2 * np.pi * 0.6 * t) + 80.0 * np.sin(2 * np.pi * 2.1 * t + 0.3)
    phase = np.zeros(t.size)
    phase[(t >= 5.0) & (t < 5.4)] = 1
    phase[(t >= 5.4) & (t < 6.0)] = 2
    phase[(t >= 9.0) & (t < 9.3)] = 1
    truth = {"t": t, "phase": phase, "T_c": x, "T_o": 4 * x + 1000.0}
    te = np.sort(rng.uniform(0.05, T, int(0.8 * t.size)))
    est = {"t": te, "T_c": np.interp(te - 0.0123, t, x) + rng.normal(0, 3, te.size),
           "T_o": np.interp(te + 0.004, t, truth["T_o"]), "valid": rng.uniform(size=te.size) > 0.1}
    est["T_c"][rng.uniform(size=te.size) < 0.01] = np.nan
    return truth, est


def _stream(truth, est, signals, blk, **kw):
    s = StreamEval(signals, **kw)
    t, te = truth["t"], est["t"]
    done = 0
    for i in range(0, t.size, blk):                # the estimates a block behind the truth, as in a replay
        s.add_truth(t[i:i + blk], truth["phase"][i:i + blk], {k: truth[k][i:i + blk] for k in signals})
        j = int(np.searchsorted(te, t[i]))
        s.add_estimates(te[done:j], est["valid"][done:j], {k: est[k][done:j] for k in signals})
        done = j
    s.add_estimates(te[done:], est["valid"][done:], {k: est[k][done:] for k in signals})
    return s.finish()


@pytest.mark.parametrize("blk", [97, 4096, 10 ** 6])
def test_stream_equals_evaluate_in_any_blocking(blk):
    truth, est = _synthetic()
    ref = evaluate(truth, est, signals=["T_c", "T_o"])
    got = _stream(truth, est, ["T_c", "T_o"], blk)
    assert not mismatches(ref, got)
    # (the hold of estimates at random instants adds about half their mean interval, 0.6 ms)
    assert got["signals"]["T_c"]["windows"]["all"]["lag_s"] == pytest.approx(0.0123, abs=2e-3)
    assert got["signals"]["T_o"]["windows"]["shift"]["lag_s"] == pytest.approx(-0.004, abs=2e-3)


def test_stream_without_lags_and_with_no_estimates():
    truth, est = _synthetic(T=3.0)
    assert not mismatches(evaluate(truth, est, ["T_c"], lags=False), _stream(truth, est, ["T_c"], 500, lags=False))
    none = {"t": np.zeros(0), "T_c": np.zeros(0), "valid": np.zeros(0, bool)}
    m = _stream(truth, none, ["T_c"], 500)
    assert not mismatches(evaluate(truth, none, ["T_c"]), m)
    assert m["valid_fraction"] == 0.0 and m["signals"]["T_c"]["windows"]["all"]["nrmse"] is None


def test_stream_rejects_what_evaluate_rejects():
    s = StreamEval(["T_c"])
    s.add_estimates([1.0, 2.0], [True, True], {"T_c": [0.0, 0.0]})
    with pytest.raises(ValueError, match="non-decreasing"):
        s.add_estimates([1.5], [True], {"T_c": [0.0]})
    with pytest.raises(ValueError, match="at least 2 samples"):
        StreamEval(["T_c"]).finish()


def test_interval_median_is_numpys_median_and_bounded():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.choice([0.009998, 0.01, 0.010003], 20001)) + 4000.0
    m = IntervalMedian()
    for i in range(0, t.size, 777):
        m.add(np.diff(t[max(i - 1, 0):i + 777]))
    assert m.median() == float(np.median(np.diff(t))) and m.keys.size < 200
    m = IntervalMedian(max_bins=64)                 # many distinct intervals: rounded to 1 ns, bounded
    d = rng.uniform(0.009, 0.011, 5000)
    m.add(d)
    assert m.rounded and m.keys.size <= 5000 and m.median() == pytest.approx(np.median(d), abs=1e-9)


def test_envelope_keeps_every_extreme_in_bounded_bins():
    t = np.arange(0.0, 3600.0, 0.01)
    x = np.sin(t) + (t % 97 < 0.01) * 50.0           # narrow spikes must survive decimation
    env = Envelope(("x",), n_bins=512)
    for i in range(0, t.size, 10007):
        env.add(t[i:i + 10007], {"x": x[i:i + 10007]})
    s = env.series()
    assert s["t"].size <= 4 * 2 * 512 and np.all(np.diff(s["t"]) >= 0)
    assert s["x"].max() == x.max() and s["x"].min() == x.min()
    assert s["t"][0] == t[0] and s["t"][-1] == t[-1] and s["x"][0] == x[0] and s["x"][-1] == x[-1]
    # every bin's extremes are the raw series' extremes over the bin's time span
    for j in range(0, s["t"].size, 4 * 37):
        raw = x[(t >= s["t"][j]) & (t <= s["t"][j + 3])]
        assert s["x"][j:j + 4].max() == raw.max() and s["x"][j:j + 4].min() == raw.min()


def test_spans_stream_like_plot_spans_and_stay_bounded():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 100.0, 0.01)
    on = rng.uniform(size=t.size) < 0.02
    on[-3:] = True                                    # a run to the end
    sp = Spans()
    for i in range(0, t.size, 333):
        sp.add(t[i:i + 333], on[i:i + 333])
    assert sp.spans() == spans(t, on)
    small = Spans(cap=50)
    small.add(t, on)
    got = small.spans()
    assert len(got) <= 51 and got[0][0] == spans(t, on)[0][0] and got[-1][1] == t[-1]


# ------------------------------------------------------------------------------------ replays
@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    d = tmp_path_factory.mktemp("drives")
    out = []
    for sc, extra in (("upshift-1-2", []), ("braking", []), ("random-drive", ["--duration", "60"])):
        p = d / f"{sc}.log"
        assert sim_main(["--scenario", sc, "--seed", "4", "-q", "--log", str(p), *extra]) == 0
        out.append(p)
    return out


@pytest.mark.parametrize("block", [1 << 22, 1 << 13])
def test_streamed_report_equals_evaluate_of_the_collected_series(drives, monkeypatch, block):
    import estimator.service.replay as replay
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    monkeypatch.setattr(replay, "BLOCK", block)
    s = load_setup()
    for log in drives:
        ref = replay.run_replay([log], Pipeline.from_setup(s), collect=True)
        res = replay.run_replay([log], Pipeline.from_setup(s), collect=False, score=True)
        assert res.estimates is None and res.truth is None and res.has_truth
        assert res.n_estimates == len(ref.estimates["t"]) > 250
        want, got = evaluate(ref.truth, ref.estimates), res.scored.metrics()
        assert not mismatches(want, got), log.name
        assert got["windows"]["shift"]["n"] > 0 and got["windows"]["torque"]["n"] > 0, log.name
        lags = [w["lag_s"] for sig in got["signals"].values() for w in sig["windows"].values()]
        assert sum(x is not None for x in lags) >= 10, log.name


def test_report_figures_from_bounded_series(drives, tmp_path):
    pytest.importorskip("matplotlib")
    import estimator.service.replay as replay
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    res = replay.run_replay([drives[-1]], Pipeline.from_setup(load_setup()), collect=False, score=True)
    data = res.scored.plot_data()
    assert data.est["t"].size <= 2 * 4 * 4096 and data.truth["t"].size <= 4 * 4096
    assert set(data.spans["phase"]) == {1, 2} and data.spans["phase"][1]
    table = replay.report(res, tmp_path)
    assert "T_c" in table and (tmp_path / "metrics.json").is_file()
    assert sorted(p.name for p in tmp_path.glob("fig*.png")) == [
        "fig2_T_c.png", "fig4_T_c1.png", "fig5_T_c2.png", "fig6_T_o.png", "figL_T_L.png"]
    assert not math.isnan(res.metrics["dt"])
