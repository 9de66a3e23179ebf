"""The one stepping source runs the same compiled and as plain Python: replays through the compiled kernel
(batch front end: candump bytes scanned straight into the kernel) equal, bit for bit, replays of the same
logs by the plain-Python kernel (scalar front end: python-can messages, in a subprocess with
CTE_PURE_PYTHON=1): output log bytes, the pipeline's stats, every receive-check count (global, per message,
per signal), the reader's counts, estimates and truth.

Logs: vehicle-sim drives, and copies with every fault the receive checks and the pipeline handle (CRC,
DLC, repeated / stuck / skipped / out-of-sequence counters, out-of-range values, a message timing out, all
inputs silent then back, late frames, own / foreign / 29-bit frames), two logs back to back, a channel
choice, a production DBC's bus (Hyundai: own alive counters, a multiplexed message), every shared candump
sample. Configs: period 10 / 1 / 20 ms, every_input, --no-e2e, a short silence; all three variants.
(Until the one source replaced it, the same suite held it equal to the former reference pipeline.)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dbc import _compiled
import kernel_cases as K

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return K.make_cases(tmp_path_factory.mktemp("kernel_cases"))


@pytest.fixture(scope="module")
def plain(cases, tmp_path_factory):
    """Every case replayed by the plain-Python kernel in one subprocess."""
    out = tmp_path_factory.mktemp("plain")
    spec = out / "cases.json"
    spec.write_text(json.dumps(cases))
    env = dict(os.environ, CTE_PURE_PYTHON="1", PYTHONPATH=str(ROOT / "tests"))
    r = subprocess.run([sys.executable, "-m", "kernel_cases", str(spec), str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=3000)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "plain Python" in r.stdout, r.stdout
    return out


@pytest.mark.skipif(not _compiled.compiled(), reason=f"kernel not compiled: {_compiled.status()}")
def test_compiled_equals_plain_python(cases, plain, tmp_path):
    assert len(cases) >= 20
    for i, case in enumerate(cases):
        got = K.run_case(case, tmp_path / f"{i}.log")
        want = json.loads((plain / f"{i}.json").read_text())
        ref = (plain / f"{i}.log").read_bytes()
        mine = (tmp_path / f"{i}.log").read_bytes()
        if mine != ref:
            a, b = ref.decode().splitlines(), mine.decode().splitlines()
            first = next((j for j, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            pytest.fail(f"case {case['name']}: output logs differ from line {first}: plain {a[first:first + 1]} "
                        f"compiled {b[first:first + 1]} ({len(a)} vs {len(b)} lines)")
        assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True), case["name"]


def test_the_faults_really_happen(cases, tmp_path):
    """The fault-laden copies exercise every receive-check kind (else the equality above proves little)."""
    case = next(c for c in cases if c["name"] == "faulty")
    got = K.run_case(case, tmp_path / "f.log")
    c = got["counts"]
    for kind in ("crc", "dlc", "counter_repeated", "counter_skipped", "counter_sequence", "range", "timeout",
                 "not_available"):
        assert c[kind] > 0, kind
    s = got["stats"]
    assert s["late_frames"] > 0 and s["frames_own"] > 0 and s["resumes"] > 0 and s["frames_ignored"] > 0
    h = K.run_case(next(c for c in cases if c["name"] == "hyundai"), tmp_path / "h.log")
    assert h["counts"]["counter_skipped"] > 0 and h["counts"]["counter_repeated"] > 0 and h["counts"]["timeout"] > 0
    assert h["stats"]["frames_input"] > 1000 and h["stats"]["resumes"] > 0
