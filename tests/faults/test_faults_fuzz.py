"""Fault campaign, fuzz (issue 12 item 5) at CI size: >= 100 k mutated log lines through `estimator replay`
and mutated configs/calibrations through `estimator check-config` (+ a replay of whatever it accepts).
Goal, asserted: 0 internal errors (exit 1), 0 tracebacks, 0 hangs, every error one line; an accepted setup
replays with exit 0. The full campaign (>= 1 M lines, >= 500 setups): benchmarks/fuzz.py."""
from __future__ import annotations

import pytest

from conftest import ENGINES
from faultlib import ROOT, read_frames
from fuzzing import KINDS, fuzz_replays, fuzz_setups, kinds_of

ALL = kinds_of(*KINDS)


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    """20 s of city driving (launch, shifts): the windows the mutated logs are cut from."""
    from vehicle_sim.cli import main as sim_main

    p = tmp_path_factory.mktemp("city") / "city.log"
    assert sim_main(["--scenario", "city-cycle", "--duration", "20", "--seed", "7", "--log", str(p)]) == 0
    return p


def _report(tally):
    return tally.summary() + "".join(f"\n  {w}: {where}: {last}" for w, where, last in tally.bad[:10])


@pytest.mark.parametrize("extra,seed", [((), 11), (("--no-e2e",), 12)], ids=["e2e", "no-e2e"])
def test_fuzzed_log_lines_never_crash_or_hang_the_replay(tmp_path, city, extra, seed):
    """50 k lines each (100 k together), every mutation kind (frame, time incl. big jumps and outlier
    stamps, text), 5 % of the lines mutated, in logs of 5000 frames."""
    t = fuzz_replays(read_frames(city), tmp_path, seed=seed, kinds=ALL, lines=50_000, chunk=5000, rate=0.05,
                     extra=extra, timeout=60)
    assert t.lines >= 50_000 and t.ok, _report(t)
    assert set(t.codes) == {0}, _report(t)          # a log with bad lines is still a log


def test_fuzzed_log_lines_through_the_plain_python_kernel(tmp_path, city, clean, monkeypatch):
    """The other way the one source runs: plain Python (as a process, CTE_PURE_PYTHON=1), on 20 k lines
    (the candump reader then reads every line; compiled, the byte scanner hands it what it does not take)."""
    monkeypatch.setenv("CTE_PURE_PYTHON", "1")
    t = fuzz_replays(read_frames(city), tmp_path, seed=13, kinds=kinds_of("frame", "time", "text"),
                     lines=20_000, chunk=5000, rate=0.05, process=True, timeout=300)
    assert t.lines >= 20_000 and t.ok and set(t.codes) == {0}, _report(t)


def test_fuzzed_configs_and_calibrations_accepted_means_works(tmp_path, drive_log):
    """40 mutated (config, calibration) pairs: each refused in one line (exit 2) or accepted, and then a
    replay of a drive with it exits 0."""
    refused = __import__("collections").Counter()
    t = fuzz_setups(tmp_path, drive_log, seed=21, n=40,
                    default_config=(ROOT / "estimator/data/default_config.toml").read_text(),
                    default_calibration=(ROOT / "estimator/data/default_calibration.toml").read_text(),
                    refused=refused)
    assert t.ok, _report(t)
    assert t.codes[0] >= 5 and t.codes[2] >= 5, t.summary()     # both sides exercised
