"""The fleet table's streamed accuracy (estimator/fleet/summary.py TruthAccuracy on StreamEval): what it
holds while no truth has come, and a time base that goes back."""
from __future__ import annotations

import numpy as np
import pytest

from estimator.evaluate import TORQUE_SIGNALS, evaluate
from estimator.fleet.summary import TruthAccuracy


def _drive(n=3000, dt=0.01, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    phase = np.zeros(n)
    phase[1000:1040] = 1
    phase[1040:1100] = 2
    clutch = {"phase": phase, "T_c": 200 * np.sin(t), "T_c1": 100 * np.cos(t), "T_c2": 50 + t}
    td = t[::2] + 0.003                                    # driveline truth at its own, slower instants
    drive = {"T_o": 900 * np.sin(0.5 * td), "T_L": 300 + 10 * td}
    te = t + 0.004                                         # estimates a little after the truth
    est = {k: np.interp(te, t if k in clutch else td, (clutch | drive)[k]) + rng.normal(0, 5, n)
           for k in TORQUE_SIGNALS}
    valid = rng.random(n) > 0.1
    return t, clutch, td, drive, te, valid, est


def _feed(acc, t, clutch, td, drive, te, valid, est, cuts):
    """Blocks as LogSummary hands them: truth of a block, then its estimates, then score."""
    edges = [0, *cuts, t.size]
    for a, b in zip(edges, edges[1:]):
        acc.add_clutch(t[a:b], {k: v[a:b] for k, v in clutch.items()})
        sel = (td >= (t[a] if a else -1)) & (td < (t[b] if b < t.size else 1e9))
        acc.add_driveline(td[sel], {k: v[sel] for k, v in drive.items()})
        acc.add_estimates(te[a:b], valid[a:b], {k: v[a:b] for k, v in est.items()})
        acc.score()
    acc.score(final=True)
    return acc.columns()


def test_columns_are_evaluate_on_the_aligned_truth_whatever_the_blocks():
    t, clutch, td, drive, te, valid, est = d = _drive()
    truth = {"t": t, **clutch, **{k: np.interp(t, td, v) for k, v in drive.items()}}
    m = evaluate(truth, {"t": te, "valid": valid, **est}, signals=TORQUE_SIGNALS, lags=False)
    for cuts in ([], [7, 500, 501, 2999], list(range(100, 3000, 100))):
        col = _feed(TruthAccuracy(), *d, cuts)
        assert col["truth_valid_share"] == pytest.approx(m["valid_fraction"], rel=1e-12)
        for sig in TORQUE_SIGNALS:
            w = m["signals"][sig]["windows"]
            for win in ("all", "shift", "steady"):
                assert col[f"{sig}_nrmse_{win}"] == pytest.approx(w[win]["nrmse"], rel=1e-12), (cuts, sig, win)
            assert col[f"{sig}_rmse_all"] == pytest.approx(w["all"]["rmse"], rel=1e-12)
            assert col[f"{sig}_max_err_all"] == pytest.approx(w["all"]["max_err"], rel=1e-12)


def test_no_truth_yet_holds_one_estimate_not_the_log():
    t, clutch, td, drive, te, valid, est = _drive()
    valid[-1] = True
    acc = TruthAccuracy()
    for a in range(0, t.size, 50):
        acc.add_estimates(te[a:a + 50], valid[a:a + 50], {k: v[a:a + 50] for k, v in est.items()})
        acc.score()
        assert acc.held() == 0 and acc.eval.et.size == 0
    assert not acc.available
    # truth that comes later is scored against the latest estimate before it (zero-order hold)
    acc.add_clutch(t[-10:] + 1.0, {name: v[-10:] for name, v in clutch.items()})
    acc.add_driveline(td[-5:] + 1.0, {name: v[-5:] for name, v in drive.items()})
    acc.score(final=True)
    col = acc.columns()
    err = est["T_c"][-1] - clutch["T_c"][-10:]
    assert col["truth_valid_share"] == 1.0
    assert col["T_c_rmse_all"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-12)


def test_without_truth_every_accuracy_column_is_none():
    acc = TruthAccuracy()
    acc.add_estimates(np.arange(5.0), np.ones(5, bool), {k: np.zeros(5) for k in TORQUE_SIGNALS})
    acc.score(final=True)
    col = acc.columns()
    assert list(col) == list(TruthAccuracy.COLUMNS) and all(v is None for v in col.values())
    assert len(col) == 1 + 5 * 5


@pytest.mark.parametrize("stream", ["est", "clutch", "driveline"])
def test_a_time_base_that_goes_back_gives_no_accuracy(stream):
    t, clutch, td, drive, te, valid, est = _drive()
    if stream == "est":
        te = np.concatenate([te[:1500], te[1500:] - 10.0])
    elif stream == "clutch":
        t = np.concatenate([t[:1500], t[1500:] - 10.0])
    else:
        td = np.concatenate([td[:700], td[700:] - 10.0])
    acc = TruthAccuracy()
    col = _feed(acc, t, clutch, td, drive, te, valid, est, [1000, 2000])
    assert acc.unordered and not acc.available
    assert all(v is None for v in col.values())


@pytest.mark.parametrize("lengths", [(8, 8, 8, 8), (8, 3, 8, 0, 12, 8), (0, 0), (5,)])
def test_records_read_back_as_the_frames_they_pack(lengths):
    """The kernel's output records (kernel/outputs.py RECORD_HEAD) read with numpy: the same times, IDs
    and bytes as the frames, one length (the strided view) or several (offsets one by one)."""
    from estimator.fleet.summary import Records, records_of

    rng = np.random.default_rng(len(lengths))
    frames = [(int(t), int(i), bool(i > 0x7FF), bytes(rng.integers(0, 256, n, dtype=np.uint8)))
              for t, i, n in zip(rng.integers(-2**40, 2**62, len(lengths)), (0x300, 0x301, 0x1ABCDEF, 0x300,
                                                                              0x310, 0x301), lengths)]
    f = Records(*records_of(frames))
    assert f.t.tolist() == [x[0] for x in frames] and f.ids.tolist() == [x[1] for x in frames]
    assert f.lens.tolist() == list(lengths)
    assert [bytes(row[:n]) for row, n in zip(f.data, lengths)] == [x[3] for x in frames]
    sel, t, rows = f.of_id(0x300, 8)
    want = [x for x in frames if x[1] == 0x300 and len(x[3]) >= 8]
    assert sel.sum() == len(want) and t.tolist() == [x[0] for x in want]
    assert rows.shape == (len(want), 8) and [bytes(r) for r in rows] == [x[3][:8] for x in want]
