"""Conformance sweep: the project's codec (dbc/codec.py) and the kernel's bit layout (dbc/layout.py)
against cantools on every message of every DBC below a directory, with random payloads.

Real DBCs to sweep: the opendbc wheel from the registry (115 production DBC files):

    pip download opendbc --no-deps -d /tmp/odbc && unzip -q /tmp/odbc/opendbc-*.whl -d /tmp/odbc/x
    PYTHONPATH=$PWD .venv/bin/python benchmarks/dbc_sweep.py /tmp/odbc/x/opendbc/dbc
    CTE_PURE_PYTHON=1 PYTHONPATH=$PWD .venv/bin/python benchmarks/dbc_sweep.py /tmp/odbc/x/opendbc/dbc

Prints the DBCs refused (with the one-line reason), the counts, and every disagreement (at most two
lines per DBC and kind). Exit status 1 when a value disagrees.
"""
from __future__ import annotations

import argparse
import math
import random
import sys
from collections import Counter
from pathlib import Path

from dbc import layout
from dbc.codec import Codec


def _same(a, b) -> bool:
    a, b = float(a), float(b)
    return a == b or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(1.0, abs(b))


def sweep_message(codec, spec, rng, frames: int, stats: Counter, bad: list) -> None:
    lay = layout.MessageLayout(spec)
    for _ in range(frames):
        data = bytes(rng.getrandbits(8) for _ in range(spec.length))
        try:
            ref = codec.db.decode_message(spec.frame_id, data, decode_choices=False, scaling=True)
        except Exception:                       # e.g. a multiplexer value the DBC does not define
            stats["frames cantools refuses"] += 1
            continue
        stats["frames"] += 1
        layout.decode_bytes(lay, data)
        ours = {s.name: s.value for s in lay.signals if s.present}
        dec = codec.decode_spec(spec, data)
        for what, got in (("layout", ours), ("codec", dec)):
            wrong = [n for n, v in ref.items() if n not in got or not _same(got[n], v)]
            if wrong:
                n = wrong[0]
                bad.append((spec.name, what, f"{n}: ours {got.get(n)} cantools {ref[n]} data {data.hex()}"))
                return
        extra = sorted(set(ours) - set(ref))
        if extra:                               # present in the layout, absent in cantools' decode
            stats["layout extra signals"] += 1
            bad.append((spec.name, "layout extra", ", ".join(extra)))
            return


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="directory searched recursively for *.dbc")
    ap.add_argument("--frames", type=int, default=60, help="random payloads per message")
    ap.add_argument("--seed", type=int, default=1218)
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    stats: Counter = Counter()
    wrong_values = 0
    for path in sorted(a.root.rglob("*.dbc")):
        try:
            codec = Codec(path)
        except Exception as e:
            stats["DBCs refused"] += 1
            print(f"refused  {path.relative_to(a.root)}: {str(e).splitlines()[0][:160]}")
            continue
        stats["DBCs"] += 1
        stats["repaired"] += any("after repairs" in w for w in codec.warnings)
        bad: list = []
        for spec in codec.messages:
            stats["messages"] += 1
            sweep_message(codec, spec, rng, a.frames, stats, bad)
        seen: Counter = Counter()
        for name, what, detail in bad:
            wrong_values += what != "layout extra"
            seen[what] += 1
            if seen[what] <= 2:
                print(f"differs  {path.relative_to(a.root)} {name} [{what}] {detail}")
    print(", ".join(f"{k} {v}" for k, v in stats.items()))
    print(f"layout: {'compiled' if not layout.__file__.endswith('.py') else 'plain Python'}; "
          f"messages with a differing value: {wrong_values}")
    return 1 if wrong_values else 0


if __name__ == "__main__":
    sys.exit(main())
