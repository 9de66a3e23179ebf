"""Long drives: a named scenario repeated with variation, or a random drive (issue 14 item 6).

    drive(name, duration, seed=0) -> Scenario      catalogue() -> [(name, duration, description), ...]

`drive(name, D)` with D up to the scenario's own duration is `scenarios.get(name, duration=D)` (the
scenario cut short, as before). Longer, it is one continuous drive of D seconds that starts with the
named scenario as it is and goes on with varied copies of it between stretches of ordinary driving:

  city-cycle    the cycle again and again, each time with other speeds (x0.8-1.25), ramps (x0.85-1.3)
                and stops (3-25 s), now and then an extra-urban or motorway leg;
  steady-N      gear N held, the speed wandering within +-15 % of its 2000 rpm speed, changing grades;
  manoeuvres    (launch, upshift-*, downshift-*, tip-in/out, grade-5pct, braking) the manoeuvre again
                from its own start speed, throttle and brake x0.75-1.25, start speed x0.85-1.15,
                another grade, each followed by braking to a stop, between city and extra-urban legs;
  random-drive  (only here) city, extra-urban and motorway legs and every manoeuvre, at random.

Every leg starts and ends at rest; a manoeuvre is driven open loop (its own throttle, brake and gear
requests, NaN reference speed: the kernel's bumpless hand-over), everything else by the speed driver.
Grades change between legs (ramped over 30 s). Same (name, duration, seed): same drive. Pure data:
the kernel samples it piece by piece (sim.PlantRun), so an hour's drive costs the memory of a piece.
"""
from __future__ import annotations

import math
import zlib

import numpy as np

from . import scenarios as _sc
from .scenarios import Scenario, ScenarioError

__all__ = ["drive", "catalogue", "names", "RANDOM", "RANDOM_DURATION"]

RANDOM = "random-drive"
RANDOM_DURATION = 600.0     # s, its length without --duration
KMH = 1 / 3.6
_MANOEUVRES = ("launch", "upshift-1-2", "upshift-1-2-30", "upshift-1-2-100", "downshift-2-1",
               "downshift-2-1-coast", "tip-in", "tip-out", "grade-5pct", "braking")
_BRAKE_STOP = 35.0          # bar: ≈ 0.35 g, the stop after a manoeuvre
_DECEL_STOP = 3.0           # m/s², what _BRAKE_STOP gives at least (for the stop's length)


def names() -> list[str]:
    """Names `drive` accepts: the named scenarios and the random drive."""
    return _sc.names() + [RANDOM]


def catalogue() -> list[tuple[str, float, str]]:
    """(name, own duration in s, one-line description) of every name `drive` accepts."""
    out = [(n, float(s.duration), s.description) for n, s in ((n, _sc.get(n)) for n in _sc.names())]
    out.append((RANDOM, RANDOM_DURATION, "seeded random drive: city, extra-urban and motorway legs, "
                                         "launches, shifts, tip-ins and stops (any --duration)"))
    return out


def drive(name: str, duration: float | None = None, seed: int = 0) -> Scenario:
    """The drive ``name`` over ``duration`` s (None: its own duration); see the module doc."""
    if name != RANDOM and name not in _sc.names():
        raise ScenarioError(f"unknown scenario {name!r} (known: {', '.join(names())})")
    if duration is not None and not (isinstance(duration, (int, float)) and 0.0 < duration <= 7200.0):
        raise ScenarioError(f"duration must be in (0, 7200] s, got {duration!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed must be a non-negative integer, got {seed!r}")
    if name != RANDOM:
        base = _sc.get(name)
        if duration is None or duration <= base.duration:
            return base if duration is None else _sc.get(name, duration=float(duration))
    D = RANDOM_DURATION if duration is None else float(duration)
    rng = np.random.default_rng([int(seed), _name_key(name)])
    b = _Builder(rng)
    v0, gear0 = 0.0, 1
    if name == RANDOM:
        kinds = {"city": 0.35, "extra": 0.25, "motorway": 0.2, "manoeuvre": 0.2}
        pool = _MANOEUVRES
        b.dwell(2.0)
    elif name.startswith("steady-"):
        return _steady_long(_sc.get(name), D, rng)
    elif name == "city-cycle":
        kinds = {"city": 0.65, "extra": 0.2, "motorway": 0.15}
        pool = ()
        b.trace(_sc.get(name).speed)
    else:
        kinds = {"manoeuvre": 0.45, "city": 0.35, "extra": 0.2}
        pool = (name,)
        b.manoeuvre(base, first=True)
        v0, gear0 = base.v0, base.gear0
    counts: dict[str, int] = {}
    spent = dict.fromkeys(kinds, 0.0)
    keys, share = list(kinds), np.array(list(kinds.values())) / sum(kinds.values())
    while b.t < D:
        if rng.random() < 0.7:      # mostly the kind furthest below its share of the time so far
            kind = keys[int(np.argmax(share * (b.t + 60.0) - np.array([spent[k] for k in keys])))]
        else:
            kind = str(rng.choice(keys, p=share))
        counts[kind] = counts.get(kind, 0) + 1
        t_leg = b.t
        if kind != "manoeuvre":     # a manoeuvre brings its own grade
            b.grade_to(float(rng.uniform(-0.02, 0.02) if kind == "city" else rng.uniform(-0.03, 0.045)))
        if kind == "city":
            b.city(_sc.get("city-cycle").speed)
        elif kind == "extra":
            b.extra_urban()
        elif kind == "motorway":
            b.motorway()
        else:
            b.manoeuvre(_sc.get(str(rng.choice(pool))))
        spent[kind] += b.t - t_leg
    first = _sc.get(name) if name != RANDOM else None
    legs = ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
    what = (f"{name} ({first.duration:g} s) then repeated with variation" if first is not None
            else "random drive")
    return b.scenario(name, D, f"{what}: {legs} legs over {D:g} s (seed {seed})", v0=v0, gear0=gear0)


def _name_key(name: str) -> int:
    return zlib.crc32(name.encode())


class _Builder:
    """Breakpoints of one drive, appended leg by leg from time ``t``; speed NaN = open loop."""

    def __init__(self, rng):
        self.rng = rng
        self.t = 0.0
        self.v = 0.0
        self.speed: list[tuple[float, float]] = [(0.0, 0.0)]
        self.thr: list[tuple[float, float]] = [(0.0, 0.0)]
        self.brk: list[tuple[float, float]] = [(0.0, 0.0)]
        self.grade: list[tuple[float, float]] = [(0.0, 0.0)]
        self.gear: list[tuple[float, int]] = []
        self._g = 0.0

    def u(self, lo, hi) -> float:
        return float(self.rng.uniform(lo, hi))

    # ------------------------------------------------------------ speed-driven legs
    def to(self, v: float, a: float) -> None:
        """Ramp the reference speed to v at a (m/s²)."""
        dt = abs(v - self.v) / a
        self.t += dt
        self.v = v
        self.speed.append((self.t, v))

    def hold(self, T: float) -> None:
        self.t += T
        self.speed.append((self.t, self.v))

    def dwell(self, T: float) -> None:
        if self.v != 0.0:
            raise AssertionError("dwell while moving")      # pragma: no cover - builder misuse
        self.hold(T)

    def trace(self, pts) -> None:
        """A speed trace ((t, v), ...) as it is, from now."""
        t0 = self.t
        for t, v in pts[1:]:
            self.speed.append((t0 + t, v))
        self.t, self.v = t0 + pts[-1][0], pts[-1][1]

    def city(self, pts) -> None:
        """The city cycle once more: speeds x0.8-1.25 (≤ 60 km/h), ramps x0.85-1.3, stops 3-25 s."""
        k, s = self.u(0.8, 1.25), self.u(0.85, 1.3)
        for (ta, va), (tb, vb) in zip(pts, pts[1:]):
            if va == 0.0 and vb == 0.0:
                self.t += self.u(3.0, 25.0)
            else:
                self.t += (tb - ta) * s
            self.v = min(vb * k, 60 * KMH)
            self.speed.append((self.t, self.v))

    def extra_urban(self) -> None:
        self.to(self.u(60, 90) * KMH, self.u(0.9, 1.4))
        for _ in range(int(self.rng.integers(2, 5))):
            self.hold(self.u(15, 60))
            self.to(self.u(50, 90) * KMH, self.u(0.4, 0.8))
        self.hold(self.u(10, 40))
        self.to(0.0, self.u(1.0, 1.8))
        self.dwell(self.u(5, 30))

    def motorway(self) -> None:
        self.to(self.u(50, 70) * KMH, self.u(1.0, 1.4))
        self.to(self.u(100, 130) * KMH, self.u(0.5, 0.8))
        for _ in range(int(self.rng.integers(3, 7))):
            self.hold(self.u(30, 90))
            self.to(self.u(90, 130) * KMH, self.u(0.3, 0.6))
        self.to(self.u(60, 80) * KMH, self.u(0.6, 1.0))
        self.hold(self.u(10, 30))
        self.to(0.0, self.u(1.0, 1.5))
        self.dwell(self.u(5, 30))

    def grade_to(self, g: float, over: float = 30.0) -> None:
        self.add_grade(self.t, self._g)
        self.add_grade(self.t + over, g)

    def add_grade(self, t: float, g: float) -> None:
        """A grade breakpoint, never before the last one (a ramp still running is cut short)."""
        self.grade.append((max(t, self.grade[-1][0]), g))
        self._g = g

    # ------------------------------------------------------------ a manoeuvre, open loop
    def manoeuvre(self, sc: Scenario, first: bool = False) -> None:
        """``sc`` from its start speed (reached and held by the speed driver), driven open loop with its
        own profiles (varied unless ``first``), then braked to a stop."""
        k_thr, k_brk = (1.0, 1.0) if first else (self.u(0.75, 1.25), self.u(0.8, 1.2))
        v0 = sc.v0 if first else sc.v0 * self.u(0.85, 1.15)
        if not first:
            if v0 > 0.0:
                self.to(v0, self.u(1.0, 1.5))
                g_hold = self.t
                self.hold(self.u(3.0, 6.0))
            else:
                g_hold = self.t
                self.dwell(self.u(2.0, 6.0))
            dg = self.u(-0.02, 0.02)
            g_man = [(t, min(max(g + dg, -0.3), 0.3)) for t, g in sc.grade]
            self.add_grade(g_hold, self._g)
        else:           # the drive starts with it: its own values at t = 0 (no breakpoints before)
            g_hold, g_man = 0.0, list(sc.grade)
            self.speed, self.thr, self.brk, self.grade = [], [], [], [(0.0, g_man[0][1])]
        t0 = self.t
        if sc.gear_cmd:
            self.gear.append((g_hold, int(sc.gear_cmd[0][1])))
            self.gear.extend((t0 + t, int(g)) for t, g in sc.gear_cmd)
        self.speed.append((t0, math.nan))
        if not first:
            self.thr.append((t0, 0.0))
            self.brk.append((t0, 0.0))
        self.thr.extend((t0 + t, min(max(v * k_thr, 0.0), 1.0)) for t, v in sc.throttle)
        self.brk.extend((t0 + t, v * k_brk) for t, v in sc.brake)
        for t, g in g_man:
            self.add_grade(t0 + t, g)
        t1 = t0 + sc.duration
        if sc.gear_cmd:
            self.gear.append((t1, 0))                        # back to the shift schedule
        # stop: lift off, brake (long enough from the fastest the manoeuvre can have got)
        v_hi = min(v0 + 3.0 * sc.duration * max(v for _, v in sc.throttle), 60.0)
        t_stop = v_hi / _DECEL_STOP + 3.0
        self.thr.extend([(t1, self.thr[-1][1]), (t1 + 0.2, 0.0)])
        self.brk.extend([(t1, self.brk[-1][1]), (t1 + 0.4, _BRAKE_STOP), (t1 + t_stop, _BRAKE_STOP)])
        self.t = t1 + t_stop
        self.speed.append((self.t, math.nan))
        self.speed.append((self.t, 0.0))                    # the speed driver again, at rest
        self.v = 0.0
        self.dwell(self.u(2.0, 10.0))

    def scenario(self, name: str, duration: float, description: str, v0: float, gear0: int) -> Scenario:
        return Scenario(name, duration, throttle=tuple(self.thr), brake=tuple(self.brk),
                        grade=tuple(self.grade), v0=v0, gear0=gear0, gear_cmd=tuple(self.gear),
                        speed=tuple(self.speed), description=description, tags=("long",))


def _steady_long(sc: Scenario, D: float, rng) -> Scenario:
    """steady-N for D s: gear N held, the speed within ±15 % of its own, legs of 20-90 s, grades."""
    v_n = sc.v0
    pts = [(0.0, v_n), (sc.duration, v_n)]
    grade = [(0.0, 0.0)]
    t, v, g = sc.duration, v_n, 0.0
    n = 0
    while t < D:
        v_to = v_n * float(rng.uniform(0.85, 1.15))
        t += abs(v_to - v) / float(rng.uniform(0.2, 0.5))
        pts.append((t, v_to))
        grade.append((t, g))
        g = float(rng.uniform(-0.03, 0.03))
        t += float(rng.uniform(20.0, 90.0))
        pts.append((t, v_to))
        grade.append((min(t, pts[-2][0] + 30.0), g))
        v = v_to
        n += 1
    return Scenario(sc.name, D, speed=tuple(pts), grade=tuple(grade), v0=v_n, gear0=sc.gear0,
                    gear_cmd=sc.gear_cmd, description=f"{sc.name} ({sc.duration:g} s) then {n} legs of "
                    f"{v_n * 0.85 * 3.6:.0f}-{v_n * 1.15 * 3.6:.0f} km/h in gear {sc.gear0}, changing "
                    f"grades, over {D:g} s", tags=("long",))
