"""`estimator demo` path: plant -> sim thread -> virtual bus -> daemon thread -> listener, vs truth."""
from __future__ import annotations

import time

import pytest

from clutch_demo import run_demo


def test_demo_short_run_decodes_estimates_from_the_bus_and_scores_them(tmp_path, capsys):
    r = run_demo(scenario="upshift-1-2", duration=3.0, variant="improved", out_dir=tmp_path, plots=False)
    out = capsys.readouterr().out
    st = r["daemon"].pipeline.stats
    # receive filters: only input frames reach the daemon, all of them (~400 frames/s for 3 s)
    assert st["frames_rx"] == st["frames_input"] > 1100 and st["frames_rejected"] == 0
    # every estimate pair the pipeline emitted was decoded by the listener from the bus
    assert len(r["estimates"]["t"]) == st["estimates"] > 250
    sig = r["metrics"]["signals"]
    # achieved: T_c 2.3 %, T_o 2.0 % (replay of the same scenario); the demo runs the same pipeline
    assert sig["T_c"]["windows"]["all"]["nrmse"] < 0.06 and sig["T_o"]["windows"]["all"]["nrmse"] < 0.06
    assert (tmp_path / "metrics.json").is_file() and "NRMSE" in out and "listener decoded" in out


def test_demo_writes_the_figures(tmp_path):
    pytest.importorskip("matplotlib")
    run_demo(scenario="upshift-1-2", duration=1.5, out_dir=tmp_path, quiet=True)
    pngs = {p.name for p in tmp_path.glob("*.png")}
    assert "overview.png" in pngs and len(pngs) >= 3, pngs


def test_demo_whose_daemon_stops_taking_frames_ends_with_an_error_instead_of_waiting(tmp_path, monkeypatch):
    """Frames lost between the sim node and the daemon once hung the demo for hours (the sender waited
    for a count that never came): now no progress for STALL_S ends it with a one-line error."""
    import clutch_demo
    from estimator.service.daemon import Daemon

    monkeypatch.setattr(clutch_demo, "STALL_S", 0.5)
    seen = {"n": 0}
    process = Daemon._process

    def lossy(self, msg, mono):
        seen["n"] += 1
        if seen["n"] < 100:            # then every frame is lost before the pipeline counts it
            process(self, msg, mono)

    monkeypatch.setattr(Daemon, "_process", lossy)
    t0 = time.monotonic()
    with pytest.raises(clutch_demo.DemoStalled, match="took no frame for 0.5 s"):
        run_demo(scenario="upshift-1-2", duration=3.0, out_dir=tmp_path, plots=False, quiet=True)
    assert time.monotonic() - t0 < 30


def test_demo_cli_reports_a_stalled_daemon_in_one_line(tmp_path, monkeypatch, capsys):
    import clutch_demo
    from estimator import cli

    def stalled(**kw):
        raise clutch_demo.DemoStalled("demo: the daemon took no frame for 5 s (received 99)")

    monkeypatch.setattr(clutch_demo, "run_demo", stalled)
    assert cli.main(["demo", "--out-dir", str(tmp_path), "--no-plots"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "took no frame" in err[0], err
