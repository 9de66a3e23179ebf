"""vehicle-sim --log FILE.mf4: a one-line error without asammdf; with it, time-zone independent stamps."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


def test_mf4_without_asammdf_is_a_one_line_error(tmp_path):
    # in a subprocess: python-can remembers a failed asammdf import for the rest of the process
    code = ("import sys; sys.modules['asammdf'] = None\n"
            "from vehicle_sim.cli import main\n"
            f"sys.exit(main(['--scenario', 'tip-out', '--duration', '0.5', '--log', {str(tmp_path / 'x.mf4')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 3 and len(err) == 1 and "asammdf" in err[0], r.stderr


def test_mf4_written_in_another_time_zone_reads_back_from_zero(tmp_path):
    pytest.importorskip("asammdf")
    from estimator.service.io import open_log

    out = tmp_path / "ny.mf4"
    env = dict(os.environ, TZ="America/New_York")
    subprocess.run([str(Path(sys.executable).parent / "vehicle-sim"), "--scenario", "tip-out", "--duration",
                    "0.5", "--log", str(out)], check=True, capture_output=True, env=env)
    stamps = [m.timestamp for m in open_log(out)]
    assert len(stamps) > 100
    assert 0.0 <= stamps[0] < 0.02 and stamps[-1] < 0.6       # sim time from 0, not shifted by hours
