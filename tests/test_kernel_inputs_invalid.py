"""The input stage's test of the signal map's not-available values (`invalid = [...]`): compiled, a C
comparison decides whether `round(v, 6) in invalid` needs to run at all (inputs._maybe_invalid); it must
never say "cannot match" where round() would match, so the verdicts stay those of round() alone."""
from __future__ import annotations

import math
import random

from dbc.codec import Codec
from estimator.kernel import inputs
from estimator.kernel.inputs import InputStage
from estimator.service.signal_map import load_signal_map

WS = (14.0, 0.0, -3.5, 0.1, 1e-7, 5e-7, -2.5e-7, 123456.789, 1e12, -2.5e15, 2.0 ** 60, 1e300, math.inf, -math.inf)


def _near_values(w: float, rng: random.Random):
    if math.isinf(w):
        yield from (w, -w, 0.0, 1e308, -1e308, math.nan)
        return
    yield w
    x = w
    for _ in range(4):                          # the neighbouring doubles
        x = math.nextafter(x, math.inf)
        yield x
    x = w
    for _ in range(4):
        x = math.nextafter(x, -math.inf)
        yield x
    for d in (5e-7, 4.9999999e-7, 5.0000001e-7, 1e-6, 1.5e-6, 1e-3, 1.0):
        for sgn in (1, -1):
            v = w + sgn * d
            yield v
            yield math.nextafter(v, math.inf)
            yield math.nextafter(v, -math.inf)
    span = max(1e-6, abs(w) * 1e-15)
    for _ in range(300):
        yield w + rng.uniform(-2 * span, 2 * span)


def test_prefilter_never_misses_a_match():
    rng = random.Random(7)
    n_match = n_filtered = 0
    for w in WS:
        inv = (round(w, 6),) if math.isfinite(w) else (w,)
        for v in _near_values(inv[0], rng):
            match = round(v, 6) in inv
            maybe = inputs._maybe_invalid(v, inv)
            assert maybe or not match, (v, inv)
            n_match += match
            n_filtered += not maybe
    assert n_match > 100 and n_filtered > 100          # both sides seen


def test_prefilter_with_several_values_and_nan():
    inv = (-1.0, 14.0, 255.0)
    assert inputs._maybe_invalid(14.0, inv) and inputs._maybe_invalid(-1.0000004, inv)
    assert not inputs._maybe_invalid(13.0, inv) and not inputs._maybe_invalid(14.01, inv)
    assert not inputs._maybe_invalid(math.nan, inv)
    assert not inputs._maybe_invalid(1.0, (math.nan,))      # a NaN never matches (nor did round(): new float)


def test_stage_drops_the_invalid_gear_only():
    codec = Codec()
    stage = InputStage(codec, load_signal_map())
    fid = codec.message("TransmissionOutput").frame_id

    def frame(gear, c):
        return codec.encode("TransmissionOutput", {"GearActual": gear, "OutputShaftSpeed": 60.0, "GearTarget": 2},
                            c)

    got = dict(stage.on_frame(fid, frame(14, 0), 0.0))
    assert got["gear_actual"] is None and got["gear_target"] == 2
    assert got["omega_out"] == 2 * math.pi
    got = dict(stage.on_frame(fid, frame(13, 1), 0.01))
    assert got["gear_actual"] == 13 and got["gear_target"] == 2
