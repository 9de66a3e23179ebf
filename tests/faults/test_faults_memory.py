"""Bounded memory (issue 12 item 4) in CI time: `estimator replay` as a process on a short and a 6x longer
log (peak RSS), and the live daemon on a virtual bus (RSS after warm-up vs at the end). The 10 min / 2 h
replay and the 1-hour soak are benchmarks/memory.py's (docs/service.md, "Memory")."""
from __future__ import annotations

import sys

import pytest

from faultlib import ROOT

sys.path.insert(0, str(ROOT))
from benchmarks import memory  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def drive():
    return memory.drive_lines()


@pytest.mark.parametrize("extra", ["out", "csv", "report"])
def test_replay_peak_rss_does_not_grow_with_the_log(tmp_path, drive, extra):
    """5 vs 30 minutes of production-rate log (both several read blocks long): the 6x longer log adds at most
    12 MB of peak RSS (measured +9.3 MB on c106041, +9.6 MB on startup10, whose start-up footprint is 11.6 MB
    smaller without cantools and python-can: 51.1 -> 39.5 MB, so the former bound, 1.2x the short log's peak,
    measured the imports). Before the fix the estimates (and SimTruth frames as dicts) were kept for the whole
    log: 2 vs 12 min gave 2.6x; `--report` kept the whole series until it streamed its metrics and figures:
    10 min vs 2 h gave 3.6x."""
    rows, period = drive
    rss = {}
    for minutes in (5, 30):
        log = tmp_path / f"d{minutes}.log"
        memory.tiled_log(log, minutes, rows, period)
        args = {"out": [], "csv": ["--csv", str(tmp_path / "e.csv")],
                "report": ["--report", str(tmp_path / "rep")]}[extra]
        cmd = [sys.executable, "-m", "estimator", "replay", str(log), "--out", str(tmp_path / "e.log"), *args]
        rss[minutes], code, tail = memory.peak_rss_mb(cmd)
        assert code == 0, tail
        log.unlink()
    assert rss[30] - rss[5] <= 12.0, rss


def test_daemon_rss_after_warm_up_stays_within_1_mb(drive):
    """The daemon on a virtual bus, 5 minutes of drive time as fast as it keeps up (clock "frames"):
    RSS at the end within 1 MB of RSS after 60 s of drive (the goal's hour: benchmarks/memory.py)."""
    r = memory.soak(300.0, warmup=60.0, every=60.0, drive=drive)
    assert r["frames"] > 100_000 and r["estimates"] > 25_000 and r["internal_errors"] == 0
    assert r["growth_mb"] < 1.0, r["samples"]
