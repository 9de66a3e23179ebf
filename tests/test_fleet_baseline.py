"""The reduced fleet (benchmarks/fleet.py --reduced: test cars 0-4 x every scenario class x every variant,
each through the real bus path) stays within its committed baseline, benchmarks/fleet_baseline.json.

Held: the p90 of the shift-window NRMSE per variant, scenario class and signal, and the number of
confidently-wrong intervals (T_c, T_c1, T_c2, T_o) per variant. The runs are deterministic (same seeds,
same frames), so the baseline is reproduced exactly at the commit that wrote it; the tolerance is for
estimator changes that move a figure a little: p90 <= 1.25 x baseline + 0.5 percentage points, and no
more confidently-wrong intervals than the baseline. A class whose baseline p90 is inf (some run had a
shift window without any valid estimate) is held only once it becomes finite (regenerate then:
`.venv/bin/python benchmarks/fleet.py --reduced --write-baseline`). About 1.5 min on 2 cores.
"""
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import fleet as fb  # noqa: E402

REL, ABS = 1.25, 0.005

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run():
    if not fb.BASELINE_PATH.exists():
        pytest.skip("no committed fleet baseline")
    base = fb.read_json(fb.BASELINE_PATH)
    rows = fb.run_jobs(fb.jobs_for(base["seeds"], base["classes"], base["variants"]), workers=2)
    return base, rows, fb.aggregate(rows, base["classes"], base["variants"])


def test_the_baseline_is_the_reduced_fleet_and_every_run_ran(run):
    base, rows, _ = run
    assert tuple(base["seeds"]) == fb.REDUCED_SEEDS
    assert len(rows) == len(base["seeds"]) * len(base["classes"]) * len(base["variants"])
    assert not [r["error"] for r in rows if r["error"]]
    assert not [(r["car"], r["class"], r["plant_problems"]) for r in rows if r["plant_problems"]]


def test_p90_within_baseline(run):
    base, _, agg = run
    worse = []
    for v, per_class in base["p90"].items():
        for c, sigs in per_class.items():
            for s, b in sigs.items():
                a = agg[v][c]["nrmse"]["shift"][s]["p90"]
                if b is None or not math.isfinite(b):
                    continue
                if a is None or a > REL * b + ABS:
                    worse.append(f"{v}/{c}/{s}: p90 {a} vs baseline {b:.4f}")
    assert not worse, "\n".join(worse)


def test_no_more_confidently_wrong_intervals_than_the_baseline(run):
    base, _, agg = run
    now = {v: sum(agg[v]["all"]["cw"][s] for s in fb.GOAL_SIGNALS) for v in base["confidently_wrong"]}
    worse = {v: (now[v], b) for v, b in base["confidently_wrong"].items() if now[v] > b}
    assert not worse, f"confidently-wrong intervals (now, baseline): {worse}"
