"""Fixtures of the fault campaign: a vehicle-sim drive (made once per session with `vehicle-sim`) and its
clean replay, the reference every faulted replay is compared with."""
from __future__ import annotations

import importlib.util

import pytest

from faultlib import read_frames, replay

# a replay case runs on the one engine, the kernel (compiled where it is built; compiled == plain Python is
# tests/test_kernel_replay.py's)
ENGINES = ["kernel"]


@pytest.fixture(scope="session")
def drive_log(tmp_path_factory):
    """upshift-1-2, production profile, 3 s: 1799 frames, inputs of all five messages + truth."""
    from vehicle_sim.cli import main as sim_main

    p = tmp_path_factory.mktemp("drive") / "upshift.log"
    assert sim_main(["--scenario", "upshift-1-2", "--seed", "2", "--log", str(p)]) == 0
    return p


@pytest.fixture(scope="session")
def drive(drive_log):
    return read_frames(drive_log)


@pytest.fixture(scope="session")
def clean(drive_log, tmp_path_factory):
    """The clean drive's replay per engine: {engine: Run}."""
    tmp = tmp_path_factory.mktemp("clean")
    runs = {e: replay(drive_log, tmp, name=f"clean-{e}", engine=e, timeout=120) for e in ENGINES}
    for r in runs.values():
        r.assert_clean()
        assert r.code == 0 and r.estimates()
    return runs
