"""The observer step interface shared by every variant (``paper``, ``improved``, ``kalman``).

Pure: no I/O, no wall clock. Time only enters through ``Measurements.t`` (the step time, a multiple of
``dt`` anchored on the first sample) and the per-signal sample timestamps ``Measurements.stamp``.

The core (``estimator.kernel.core.EstimatorCore``) owns one :class:`Measurements` object, keeps it up to
date with the latest sample of each canonical measurement (indices of estimator/kernel/contract.py), and
calls, once per fixed step,

    observer.step(meas, dt)          # outputs in observer.T_c, .T_c1, .T_c2, .T_o, .T_L, .omega_*_hat, .ok

``meas.new[0:meas.n_new]`` lists the measurements whose sample arrived since the previous step (stamp
``t - dt < stamp[i] <= t``), in arrival order (``meas.is_new[i]`` flags them): correct on those, with each
sample's own timestamp; between samples the observer only predicts. For speed an observer may override

    observer.coast(meas, dt, n)      # n steps without any new sample, outputs of the last one

which must leave exactly what ``n`` calls of ``step`` with no new sample would leave (the default is that
loop). On entry ``meas.t`` / ``meas.k`` are the step *before* the first coasted one, on return the last.

``ok`` is the observer's own opinion (e.g. gear state usable), ``ok_c`` / ``ok_o`` its convergence per
output (T_c and the split / T_o and T_L: innovations, residuals, covariance), ``ok_s`` the split's own on
top of ``ok_c`` (T_c1/T_c2 consistent with their constraint), ``ok_L`` the load torque's on top of ``ok_o``; the core combines them with
input freshness and settling time into ``Estimate.valid_c`` / ``valid_o``. While an input is stale the core
keeps stepping the observer (it must predict, and correct only on what arrives), flagged invalid.

Registry: ``VARIANTS`` maps a variant name to ``"module:Class"``; :func:`observer_class` imports lazily.
"""
from __future__ import annotations

import importlib
import math
from typing import NamedTuple

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import N_MEAS
from estimator.kernel.contract import MEASUREMENT_NAMES

#: a sample is overdue after this many of its usual intervals (Measurements.late)
LATE_FACTOR = 3.0
#: this many intervals in a row longer than LATE_FACTOR usual ones, and the usual interval is learnt afresh
#: (the rate changed, or the first intervals were a burst)
RELEARN_AFTER = 3

__all__ = ["MEASUREMENT_NAMES", "Measurements", "Observer", "ObserverOutput", "VARIANTS", "UnknownVariant",
           "observer_class"]


class Measurements:
    """Latest value, timestamp, validity and "arrived this step" flag of every canonical measurement.

    ``t`` is the time of the current observer step (s), always ``t0 + k*dt``; observers that compute times
    use ``t0 + k*dt`` so that results do not depend on how the core splits its work. ``value[i]`` is nan
    and ``stamp[i]`` -inf before the first sample; ``valid[i]`` is False before it and after a
    ``mark_invalid`` until the next sample.
    """

    def __init__(self):
        self.t = 0.0
        self.k = 0          # index of the current step: t == t0 + k*dt exactly
        self.t0 = 0.0       # grid anchor and step (set by the core)
        self.dt = 1e-3
        self.timeout = 0.1  # a sample older than this is stale (the core's [validity] timeout)
        self.n_new = 0
        if not cython.compiled:
            self.value = [0.0] * N_MEAS
            self.stamp = [0.0] * N_MEAS
            self.valid = [False] * N_MEAS
            self.is_new = [False] * N_MEAS
            self.h_avg = [0.0] * N_MEAS
            self.n_odd = [0] * N_MEAS           # intervals in a row longer than LATE_FACTOR usual ones
            self.absent = [False] * N_MEAS      # not on the bus (the core sets it): never late
            self.new = [0] * (4 * N_MEAS)
        for i in range(N_MEAS):
            self.value[i] = math.nan
            self.stamp[i] = -math.inf
            self.valid[i] = False
            self.is_new[i] = False
            self.h_avg[i] = 0.0
            self.n_odd[i] = 0
            self.absent[i] = False

    def add_new(self, i: int) -> None:
        """Measurement i arrived during this step (a name may come twice: two frames in one step)."""
        if self.n_new < 4 * N_MEAS:
            self.new[self.n_new] = i
            self.n_new += 1
        self.is_new[i] = True

    def note_interval(self, i: int, ts: float) -> None:
        """Before a sample of i stamped ts is taken: learn its usual interval ``h_avg`` (a low-pass of the
        intervals). One interval more than LATE_FACTOR times the usual (a gap) is not learnt; RELEARN_AFTER
        of them in a row are the new rate and are learnt afresh. Without that, a burst at the start (a sender
        catching up, a receive backlog) fixed a usual interval of a few ms for good: every later sample then
        counted as overdue and the estimates never became valid (VM fault suite, 4x decimated input)."""
        h = ts - self.stamp[i]
        a = self.h_avg[i]
        if h <= 0.0 or h >= 1.0:
            return
        if a == 0.0:
            self.h_avg[i] = h
            self.n_odd[i] = 0
        elif h >= LATE_FACTOR * a:
            self.n_odd[i] += 1
            if self.n_odd[i] >= RELEARN_AFTER:
                self.h_avg[i] = h
                self.n_odd[i] = 0
        else:
            self.h_avg[i] = a + 0.1 * (h - a)
            self.n_odd[i] = 0

    def late(self, i: int, factor: float = LATE_FACTOR) -> bool:
        """Measurement i is overdue at the current step: invalid, or older than ``factor`` (LATE_FACTOR) of
        its usual intervals plus one step (the core's timeout before the interval is known), as the
        pipeline's input timeouts (an observer stops relying on it). A measurement the bus does not carry is
        never late (not waited for)."""
        if self.absent[i]:
            return False
        if not self.valid[i]:
            return True
        a = self.h_avg[i]
        lim = factor * a + self.dt if a > 0.0 else self.timeout
        return self.t - self.stamp[i] > lim

    def late_by(self, i: int, factor: float) -> bool:
        """late() by ``factor`` of the usual intervals."""
        return self.late(i, factor)

    def clear_new(self) -> None:
        if self.n_new == 0:             # (most steps: plain Python then makes no range object)
            return
        for j in range(self.n_new):
            self.is_new[self.new[j]] = False
        self.n_new = 0

    # ---- Python-side access by name (tests, tools; the kernel indexes the arrays)
    def get(self, name: str) -> float:
        return self.value[MEASUREMENT_NAMES.index(name)]

    def is_valid(self, name: str) -> bool:
        return self.valid[MEASUREMENT_NAMES.index(name)]

    def set(self, name: str, value: float, stamp: float | None = None, new: bool = False) -> None:
        """A sample of `name` (valid; stamped `stamp`, default the step time; `new`: arrived this step)."""
        i = MEASUREMENT_NAMES.index(name)
        self.value[i] = value
        self.stamp[i] = self.t if stamp is None else stamp
        self.valid[i] = True
        if new:
            self.add_new(i)

    def new_names(self) -> list[str]:
        return [MEASUREMENT_NAMES[self.new[j]] for j in range(self.n_new)]

    def fresh(self, i: int, timeout: float) -> bool:
        return self.valid[i] and (self.t - self.stamp[i]) <= timeout


class Observer:
    """Base of the variants: the output fields, `required`/`settle_time`, and the default `coast`."""

    variant = "base"

    def __init__(self):
        self.required = ()          # measurement indices that must be fresh for an estimate to be valid
        self.settle_time = 0.0      # designed settling time (s) after start / reset / an invalid period
        # what the bus carries (configure): the output side (omega_out + driven wheels), the gear state
        self.has_out = self.has_gears = True
        self.clear_output()

    def configure(self, bus, has_out: bool, has_gears: bool) -> None:
        """The bus this observer runs on (estimator/kernel/busprofile.py), before the first step: `required`
        keeps only the measurements the bus carries; without the output side (`has_out`) or the gear state
        (`has_gears`) a variant estimates what it still can (T_c) and leaves the rest at 0. A variant with
        more to adapt (delays, settling) overrides this and calls it."""
        self.has_out, self.has_gears = has_out, has_gears
        self.required = tuple(i for i in self.required if i in bus.available)

    def clear_output(self) -> None:
        self.T_c = self.T_c1 = self.T_c2 = self.T_o = self.T_L = 0.0
        self.omega_t_hat = self.omega_o_hat = self.omega_w_hat = 0.0
        self.ok = False
        self.ok_c = self.ok_o = True    # no opinion per output unless the variant has one
        self.ok_s = True                # the split T_c1/T_c2 on top of ok_c (improved: its constraint)
        self.ok_L = True                # the load torque T_L on top of ok_o (improved: its mass term)

    def reset(self) -> None:
        """Forget all state; the next ``step`` re-initialises from the measurements."""

    def step(self, meas: Measurements, dt: float) -> None:
        raise NotImplementedError

    def coast(self, meas: Measurements, dt: float, n: int) -> None:
        k0 = meas.k
        for j in range(1, n + 1):
            meas.k = k0 + j
            meas.t = meas.t0 + (k0 + j) * meas.dt
            self.step(meas, dt)

    def output(self) -> "ObserverOutput":
        """The outputs of the last step."""
        return ObserverOutput(self.T_c, self.T_c1, self.T_c2, self.T_o, self.T_L, self.omega_t_hat,
                              self.omega_o_hat, self.omega_w_hat, self.ok)


class ObserverOutput(NamedTuple):
    """One observer step's estimates (SI, signs of docs/conventions.md); `ok`: the observer's own opinion."""

    T_c: float
    T_c1: float
    T_c2: float
    T_o: float
    T_L: float
    omega_t_hat: float
    omega_o_hat: float
    omega_w_hat: float
    ok: bool = True


#: variant name -> "module:Class" (imported lazily)
VARIANTS: dict[str, str] = {
    "paper": "estimator.kernel.observers.paper:PaperObserver",
    "improved": "estimator.kernel.observers.improved:ImprovedObserver",
    "kalman": "estimator.kernel.observers.kalman:KalmanObserver",
}


class UnknownVariant(ValueError):
    pass


def observer_class(variant: str):
    """Import and return the observer class registered for ``variant``."""
    try:
        spec = VARIANTS[variant]
    except KeyError:
        raise UnknownVariant(
            f"unknown estimator variant {variant!r} (known: {', '.join(sorted(VARIANTS))})") from None
    mod_name, cls_name = spec.split(":")
    return getattr(importlib.import_module(mod_name), cls_name)
