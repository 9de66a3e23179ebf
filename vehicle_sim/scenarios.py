"""Named, parameterised driving scenarios and a seeded random generator (issue 2 item 5).

A `Scenario` is pure data. Profiles are breakpoint tuples ``((t, value), ...)`` interpolated linearly
(throttle 0…1, brake pressure in bar, grade in rad, speed in m/s) or held (gear requests). With a
``speed`` profile a PI driver follows it (pedal and brake); otherwise throttle/brake are open loop.
``gear_cmd`` empty → the TCU's shift schedule decides; otherwise the TCU shifts (one gear at a time)
to the requested gear.

    get(name, **overrides) -> Scenario        names() -> list[str]        random_scenario(seed)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .params import MW_RATIOS, RPM

__all__ = ["Scenario", "ScenarioError", "get", "names", "random_scenario"]


class ScenarioError(ValueError):
    """Unknown scenario name or bad override."""


def _profile(value, what: str) -> tuple:
    """Normalise a scalar or breakpoint sequence to ``((t, v), ...)`` with increasing t."""
    if isinstance(value, (int, float)):
        return ((0.0, float(value)),)
    try:
        pts = tuple((float(t), float(v)) for t, v in value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{what}: expected a number or ((t, value), ...), got {value!r}") from None
    if any(b[0] < a[0] for a, b in zip(pts, pts[1:])):
        raise ScenarioError(f"{what}: breakpoint times must not decrease")
    return pts


@dataclass(frozen=True)
class Scenario:
    """One drive: what the driver and the road do. All fields can be overridden by ``get``."""

    name: str
    duration: float                          # s
    throttle: tuple = ((0.0, 0.0),)          # pedal 0…1
    brake: tuple = ((0.0, 0.0),)             # brake pressure, bar
    grade: tuple = ((0.0, 0.0),)             # road grade, rad (positive uphill)
    mass: float | None = None                # kg; None → the params' m_v
    v0: float = 0.0                          # initial speed, m/s
    road_mu: float | None = None             # tyre-road friction; None → params
    gear0: int = 1
    gear_cmd: tuple = ()                     # ((t, gear), ...) held; empty → shift schedule
    speed: tuple = ()                        # ((t, m/s), ...) → PI driver instead of throttle/brake
    max_gear: int = 0                        # 0 → all gears of the car
    lockup: bool | None = None               # override the params' lock-up option
    twist0: float = 0.0                      # N·m: drive shafts wound up beyond the equilibrium preload at
                                             # t = 0 (a drive or log that starts mid-oscillation)
    description: str = ""
    tags: tuple = field(default=())

    def __post_init__(self):
        if not (isinstance(self.duration, (int, float)) and 0.0 < self.duration <= 7200.0):
            raise ScenarioError(f"duration must be in (0, 7200] s, got {self.duration!r}")
        for name in ("throttle", "brake", "grade"):
            object.__setattr__(self, name, _profile(getattr(self, name), name))
        if self.speed:
            object.__setattr__(self, "speed", _profile(self.speed, "speed"))
        if self.gear_cmd:
            if isinstance(self.gear_cmd, (int, float)):
                object.__setattr__(self, "gear_cmd", ((0.0, int(self.gear_cmd)),))
            else:
                object.__setattr__(self, "gear_cmd", tuple((float(t), int(g)) for t, g in self.gear_cmd))
        if any(not 0.0 <= v <= 1.0 for _, v in self.throttle):
            raise ScenarioError("throttle must be within 0…1")
        if any(v < 0.0 for _, v in self.brake):
            raise ScenarioError("brake pressure must be ≥ 0 bar")
        if any(abs(v) > 0.35 for _, v in self.grade):
            raise ScenarioError("grade must be within ±0.35 rad (±36 %)")
        if self.mass is not None and not 500.0 <= self.mass <= 5000.0:
            raise ScenarioError(f"mass must be within 500…5000 kg, got {self.mass}")
        if self.road_mu is not None and not 0.05 <= self.road_mu <= 1.5:
            raise ScenarioError(f"road_mu must be within 0.05…1.5, got {self.road_mu}")
        if self.v0 < 0.0 or self.v0 > 70.0:
            raise ScenarioError(f"v0 must be within 0…70 m/s, got {self.v0}")
        if not (isinstance(self.twist0, (int, float)) and abs(self.twist0) <= 5000.0):
            raise ScenarioError(f"twist0 must be within ±5000 N·m, got {self.twist0!r}")
        if int(self.gear0) < 1:
            raise ScenarioError("gear0 must be ≥ 1")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    # ---- sampled inputs for the kernel
    def sample(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Profiles on the time grid ``t``: pedal, brake (bar), grade (rad), gear_cmd (0 = schedule),
        v_ref (m/s, NaN-free; zeros when open loop)."""
        def lin(pts):
            ts = np.array([a for a, _ in pts])
            vs = np.array([b for _, b in pts])
            return np.interp(t, ts, vs)

        out = {"pedal": lin(self.throttle), "brake": lin(self.brake), "grade": lin(self.grade),
               "v_ref": lin(self.speed) if self.speed else np.zeros_like(t)}
        g = np.zeros(t.shape, dtype=np.int64)
        for t0, gear in self.gear_cmd:
            g[t >= t0] = gear
        out["gear_cmd"] = g
        return out


# ------------------------------------------------------------------ named scenarios
def _v_at(rpm: float, gear: int, ratios=MW_RATIOS, i_f=3.7, r_w=0.312) -> float:
    return rpm * RPM * r_w / (ratios[gear - 1] * i_f)


def _launch(**_):
    return Scenario("launch", 10.0, throttle=((0.0, 0.0), (1.0, 0.0), (1.3, 0.6)),
                    brake=((0.0, 30.0), (0.9, 30.0), (1.0, 0.0)),
                    description="standstill on the brake, release, 60 % throttle: launch through the "
                                "converter and the first upshifts")


def _upshift(pedal):
    def make(**_):
        v0 = {0.3: 3.0, 0.6: 3.5, 1.0: 3.5}.get(pedal, 3.5)
        return Scenario(f"upshift-1-2-{int(round(pedal * 100))}" if pedal != 0.6 else "upshift-1-2", 3.0,
                        throttle=pedal, v0=v0, gear0=1, gear_cmd=((0.0, 1), (1.0, 2)), max_gear=2,
                        description=f"power-on 1→2 upshift at {pedal:.0%} throttle, requested at 1.0 s")
    return make


def _downshift(**_):
    return Scenario("downshift-2-1", 3.0, throttle=0.5, v0=5.0, gear0=2, gear_cmd=((0.0, 2), (1.0, 1)),
                    max_gear=2, description="power-on 2→1 downshift (kick-down) at 50 % throttle")


def _downshift_coast(**_):
    return Scenario("downshift-2-1-coast", 3.0, throttle=0.0, v0=5.0, gear0=2,
                    gear_cmd=((0.0, 2), (1.0, 1)), max_gear=2,
                    description="coast 2→1 downshift, closed throttle")


def _tip_in(**_):
    return Scenario("tip-in", 6.0, throttle=((0.0, 0.1), (1.0, 0.1), (1.1, 0.8)), v0=10.0, gear0=3,
                    description="3rd gear at 36 km/h, tip-in to 80 % (driveline shuffle, kick-down)")


def _tip_out(**_):
    return Scenario("tip-out", 5.0, throttle=((0.0, 0.6), (1.0, 0.6), (1.1, 0.0)), v0=12.0, gear0=3,
                    description="3rd gear, 60 % throttle, tip-out to closed throttle")


def _grade(**_):
    return Scenario("grade-5pct", 10.0, throttle=((0.0, 0.0), (1.0, 0.0), (1.3, 0.5)),
                    brake=((0.0, 40.0), (0.9, 40.0), (1.0, 0.0)), grade=math.atan(0.05),
                    description="hill start on a 5 % grade at 50 % throttle")


def _braking(**_):
    return Scenario("braking", 7.0, throttle=0.0, brake=((0.0, 0.0), (0.5, 0.0), (0.8, 40.0)),
                    v0=20.0, gear0=4, description="lift-off at 72 km/h, then braking (≈0.4 g) to a stop "
                                                  "with coast downshifts")


def _city(**_):
    kmh = 1 / 3.6
    sp = ((0.0, 0.0), (2.0, 0.0), (12.0, 50 * kmh), (25.0, 50 * kmh), (35.0, 0.0), (40.0, 0.0),
          (47.0, 30 * kmh), (55.0, 30 * kmh), (60.0, 45 * kmh), (68.0, 45 * kmh), (76.0, 0.0), (80.0, 0.0))
    return Scenario("city-cycle", 80.0, speed=sp, description="urban speed trace: stops, 30-50 km/h, "
                                                              "several up- and downshifts")


def _steady(n):
    def make(**_):
        v = _v_at(2000.0, n)
        return Scenario(f"steady-{n}", 5.0, speed=((0.0, v),), v0=v, gear0=n, gear_cmd=((0.0, n),),
                        description=f"constant speed {v * 3.6:.0f} km/h in gear {n} (≈2000 rpm)")
    return make


_REGISTRY = {
    "launch": _launch,
    "upshift-1-2": _upshift(0.6),
    "upshift-1-2-30": _upshift(0.3),
    "upshift-1-2-60": _upshift(0.6),
    "upshift-1-2-100": _upshift(1.0),
    "downshift-2-1": _downshift,
    "downshift-2-1-coast": _downshift_coast,
    "tip-in": _tip_in,
    "tip-out": _tip_out,
    "grade-5pct": _grade,
    "braking": _braking,
    "city-cycle": _city,
}
for _n in range(1, 7):
    _REGISTRY[f"steady-{_n}"] = _steady(_n)


def names() -> list[str]:
    """Names accepted by `get`."""
    return list(_REGISTRY)


def get(name: str, **overrides) -> Scenario:
    """The named scenario with field overrides (e.g. ``get("upshift-1-2", throttle=1.0)``)."""
    try:
        sc = _REGISTRY[name]()
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(names())})") from None
    if overrides:
        valid = {f.name for f in fields(Scenario)}
        bad = sorted(set(overrides) - valid)
        if bad:
            raise ScenarioError(f"unknown scenario field(s) {', '.join(bad)} (valid: {', '.join(sorted(valid))})")
        sc = replace(sc, **overrides)
    return sc


def random_scenario(seed: int, duration: float = 30.0) -> Scenario:
    """A seeded random drive for held-out testing: throttle steps and ramps, brake events, grade, mass,
    road μ, initial speed/gear — same seed, same scenario."""
    rng = np.random.default_rng(seed)
    t = 0.0
    thr = [(0.0, float(rng.uniform(0.1, 0.5)))]
    brk = [(0.0, 0.0)]
    while t < duration:
        dt = float(rng.uniform(1.5, 5.0))
        t += dt
        if rng.random() < 0.2:  # brake event
            thr.append((t, thr[-1][1]))
            thr.append((t + 0.2, 0.0))
            p = float(rng.uniform(5.0, 35.0))
            brk.append((t, 0.0))
            brk.append((t + 0.3, p))
            brk.append((t + 0.3 + float(rng.uniform(0.5, 2.0)), p))
            t = brk[-1][0]
            brk.append((t + 0.2, 0.0))
            thr.append((t + 0.2, 0.0))
        else:
            ramp = float(rng.uniform(0.05, 1.0))
            thr.append((t, thr[-1][1]))
            thr.append((t + ramp, float(rng.choice([0.0, rng.uniform(0.05, 1.0)]))))
            t += ramp
    v0 = float(rng.uniform(0.0, 20.0))
    # a gear that runs the (default car's) engine between 1200 and 4000 rpm at v0; 1st from standstill
    fits = [g for g in range(1, len(MW_RATIOS) + 1)
            if 1200.0 <= v0 / 0.312 * MW_RATIOS[g - 1] * 3.7 / RPM <= 4000.0]
    gear0 = int(rng.choice(fits)) if fits else 1
    return Scenario(f"random-{seed}", float(duration), throttle=tuple(thr), brake=tuple(brk),
                    grade=float(rng.uniform(-0.04, 0.06)), mass=float(rng.uniform(1450.0, 1950.0)),
                    v0=v0, road_mu=float(rng.uniform(0.6, 1.0)), gear0=gear0,
                    description=f"random held-out drive, seed {seed}", tags=("random",))
