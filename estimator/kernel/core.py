"""EstimatorCore: the one stepping path from timestamped measurements to torque estimates.

Pure and deterministic: time comes only from the samples' own timestamps.

* Fixed grid: steps at ``t_k = t0 + k*dt`` (k = 0, 1, ...), ``t0`` = timestamp of the first sample after
  construction / :meth:`reset`. ``t_k`` is always computed as ``t0 + k*dt`` (no accumulation), so the grid
  is the same however :meth:`advance` calls are split.
* Step k uses exactly the samples with timestamp ``<= t_k``; samples with ``t_{k-1} < ts <= t_k`` are
  handed to the observer as new with their own timestamps. A sample that arrives after its step has
  already been computed ("late", only possible if the caller advanced past it before updating) is applied
  at the next step and counted in ``counters["late"]``.
* Stretches without samples go through ``observer.coast`` (closed form / tight prediction).
* Validity, per output: every measurement the variant needs is fresh (a sample within ``timeout`` of the
  step time and no ``mark_invalid`` since), the observer has run ``settle_time`` since its start / reset,
  and the observer's own convergence says so (``ok_c`` / ``ok_o``: innovations, residuals, covariance;
  docs/observers.md "Validity").
* Stale inputs **hold**: the observer is not reset but keeps stepping (it predicts on its model and
  corrects on the inputs that still arrive), flagged invalid. Inputs back within ``hold_time``
  (``[validity] hold_time``) resume without re-settling; only a longer gap resets the observer (it then
  re-initialises from the next fresh samples and settles again). No stale estimate is ever marked valid.
* Availability (issue 11 item 4): the core runs on a bus (``bus``, estimator/kernel/busprofile.py; default
  our own DBC's, every measurement). Each output depends on exactly the inputs it needs (T_c: engine and
  turbine speed; T_o, T_L: output-shaft and driven wheel speeds; the split T_c1/T_c2: both plus gears).
  The variant's required inputs are those of its ``required`` the bus carries; an output the bus cannot
  give is *not available*: always 0 and never valid. Per output, valid = available and converged:
  ``valid_T_c`` (= ``valid_c``, the clutch frame's flag) = T_c available and ``ok_c``; ``valid_T_c12``
  (the split) = T_c1/T_c2 available, ``ok_c`` and ``ok_s``; ``valid_T_o`` (= ``valid_o``, the output frame's flag:
  T_o) = available and ``ok_o``; ``valid_T_L`` (the load torque: LoadEstValid) = ``valid_T_o`` and ``ok_L``;
  ``valid`` = every available output but T_L is valid (False when none is).

Two entry points over the same loop: ``advance_to(now)`` (the pipeline: returns the number of steps, the
last step's estimate in ``last_*``) and ``advance(now)`` (tests, evaluation: every step's `Estimate`).
Results are a pure function of the sample sequence (and ``mark_invalid`` calls): bit-identical across
runs and independent of how the advance calls are split (tests/test_obs_core.py).
"""
from __future__ import annotations

import math
from typing import NamedTuple

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / libc (_contract.pxd, core.pxd)
    from math import ceil, floor

    from estimator.kernel.contract import N_MEAS, QUEUE_CAPACITY, QUEUE_DROP
from estimator.kernel.busprofile import BusProfile
from estimator.kernel.contract import MEASUREMENT_INDEX, MEASUREMENT_NAMES
from estimator.kernel.observers.base import Measurements, observer_class

INF = math.inf


class Estimate(NamedTuple):
    step: int
    t: float
    T_c: float
    T_c1: float
    T_c2: float
    T_o: float
    T_L: float
    valid: bool
    omega_t_hat: float
    omega_o_hat: float
    omega_w_hat: float
    valid_T_c: bool = False      # per output: available on the bus and converged (valid_c of the observer)
    valid_T_c12: bool = False
    valid_T_o: bool = False      # T_o
    valid_c: bool = False        # the clutch frame's flag (= valid_T_c)
    valid_o: bool = False        # the output frame's flag (T_o; = valid_T_o)
    valid_T_L: bool = False      # T_L (its own flag, LoadEstValid: valid_T_o and the observer's ok_L)


class EstimatorCore:
    """See module docstring. ``variant`` in estimator.kernel.observers.base.VARIANTS."""

    def __init__(self, cal, variant: str = "improved", dt: float = 1e-3,
                 timeout: float | None = None, settle_time: float | None = None,
                 hold_time: float | None = None, bus=None):
        if not (isinstance(dt, (int, float)) and 0.0 < dt <= 0.1):
            raise ValueError(f"observer step dt must be in (0, 0.1] s, got {dt!r}")
        self.cal = cal
        self.dt = float(dt)
        self.variant = variant
        self.observer = observer_class(variant).from_calibration(cal, self.dt)
        self._configure(BusProfile.default(cal) if bus is None else bus)
        self.timeout = float(cal.validity.timeout if timeout is None else timeout)
        self.settle_time = float(max(self.observer.settle_time,
                                     cal.validity.settle_time if settle_time is None else settle_time))
        self.hold_time = float(cal.validity.hold_time if hold_time is None else hold_time)
        self.required = tuple(self.observer.required) or (0,)
        self.n_required = len(self.required)
        if not cython.compiled:
            self.req = [0] * N_MEAS
        for j in range(self.n_required):
            self.req[j] = self.required[j]
        self.samples = self.late = self.nonfinite = self.dropped = 0
        self.n_resets = 0           # observer resets after an input stale for longer than the hold
        if not cython.compiled:
            self.q_t = [0.0] * QUEUE_CAPACITY
            self.q_i = [0] * QUEUE_CAPACITY
            self.q_v = [0.0] * QUEUE_CAPACITY
        self.reset()

    def _configure(self, bus) -> None:
        """Which outputs the bus allows (busprofile.outputs_available); the observer adapts to the bus."""
        self.bus = bus
        outs = bus.outputs(self.cal.vehicle.driven_axle)
        self.has_T_c, self.has_T_c12, self.has_T_o = outs["T_c"], outs["T_c1/T_c2"], outs["T_o"]
        has_gears = MEASUREMENT_INDEX["gear_actual"] in bus.available and \
            MEASUREMENT_INDEX["gear_target"] in bus.available
        self.observer.configure(bus, self.has_T_o, has_gears)

    @property
    def counters(self) -> dict[str, int]:
        return {"samples": self.samples, "late": self.late, "nonfinite": self.nonfinite, "dropped": self.dropped,
                "steps": self.k}

    def reset(self) -> None:
        """Forget every sample and the grid anchor; the next sample starts a new grid."""
        self.observer.reset()
        self.meas = Measurements()
        for i in range(N_MEAS):         # not on the bus: never waited for (Measurements.late)
            self.meas.absent[i] = i not in self.bus.available
        self.q_pos = 0              # first unprocessed sample of the queue
        self.q_len = 0
        self.t_last = -math.inf     # latest timestamp put into the queue
        self.t_done = -math.inf     # time of the last computed step (a sample at or before it is late)
        self.anchored = False
        self.t0 = 0.0
        self.k = 0                  # index of the next step to compute
        self.fresh_state = False
        self.holding = False        # inputs stale, observer coasting (not reset) since stale_since
        self.stale_since = 0.0
        self.settle_start = 0.0
        self.tf_known = False       # cached freshness limit
        self.tf = 0.0
        self.last_k = -1            # the last computed step's estimate (see _keep)
        self._keep_invalid(-1, 0.0)

    # ------------------------------------------------------------------ inputs
    def update(self, name: str, t: float, value: float) -> None:
        """One measurement sample with its own timestamp (s)."""
        i = MEASUREMENT_INDEX.get(name, -1)
        if i < 0:
            raise ValueError(f"unknown measurement {name!r} (known: {', '.join(MEASUREMENT_NAMES)})")
        self.put(i, float(t), float(value))

    def put(self, i: int, t: float, value: float) -> None:
        """update() by measurement index (the pipeline's path)."""
        if t - t != 0.0 or value - value != 0.0:      # nan or inf
            self.nonfinite += 1
            return
        if t <= self.t_done:
            self.late += 1
        if self.q_len == QUEUE_CAPACITY:
            self._make_room()
        j = self.q_len
        if t < self.t_last:            # keep the unprocessed samples sorted by time (stable)
            while j > self.q_pos and self.q_t[j - 1] > t:
                self.q_t[j] = self.q_t[j - 1]
                self.q_i[j] = self.q_i[j - 1]
                self.q_v[j] = self.q_v[j - 1]
                j -= 1
        else:
            self.t_last = t
        self.q_t[j] = t
        self.q_i[j] = i
        self.q_v[j] = value
        self.q_len += 1

    def _make_room(self) -> None:
        """The queue is full: drop the processed samples; if none, step up to just before the latest one
        (samples arrive in time order, so no result changes; only the caller does not see those steps);
        if still none (a flood of samples without time moving on, or before the grid is anchored), drop the
        oldest eighth at once (counted): one at a time, a lasting flood shifted the whole queue per sample
        (16,384 moves: a fuzzed 20k-line log took > 5 min in plain Python)."""
        if self.q_pos == 0 and self.anchored:
            k = self._k_first_at_or_after(self.q_t[self.q_len - 1]) - 1
            if k >= self.k:
                self.advance_to(self.t0 + k * self.dt)
        if self.q_pos == 0:
            self.q_pos = QUEUE_DROP
            self.dropped += QUEUE_DROP
        n = self.q_len - self.q_pos
        for j in range(n):
            self.q_t[j] = self.q_t[self.q_pos + j]
            self.q_i[j] = self.q_i[self.q_pos + j]
            self.q_v[j] = self.q_v[self.q_pos + j]
        self.q_pos = 0
        self.q_len = n

    def mark_invalid(self, name: str) -> None:
        """The stream ``name`` timed out / failed its checks: invalid until its next sample."""
        i = MEASUREMENT_INDEX.get(name, -1)
        if i < 0:
            raise ValueError(f"unknown measurement {name!r}")
        self.invalidate(i)

    def invalidate(self, i: int) -> None:
        self.meas.valid[i] = False
        self.tf_known = False

    # ------------------------------------------------------------------ stepping
    def _fresh_until(self) -> float:
        """Latest step time at which all required inputs are still fresh (-inf if one is invalid)."""
        valid, stamp, req = self.meas.valid, self.meas.stamp, self.req
        lo = INF
        for j in range(self.n_required):
            i = req[j]
            if not valid[i]:
                return -INF
            ts = stamp[i]
            if ts < lo:
                lo = ts
        return lo + self.timeout

    def _k_last_at_or_before(self, x: float) -> int:
        """Largest k with t0 + k*dt <= x (exact in floating point)."""
        t0, dt = self.t0, self.dt
        if x == INF:
            return 1 << 62
        # (plain Python: math.floor is an int already; Cython's shadow cast() would cost ~2 % of a replay)
        k = cython.cast(cython.longlong, floor((x - t0) / dt)) if cython.compiled else floor((x - t0) / dt)
        while t0 + (k + 1) * dt <= x:
            k += 1
        while t0 + k * dt > x:
            k -= 1
        return k

    def _k_first_at_or_after(self, x: float) -> int:
        """Smallest k with t0 + k*dt >= x (exact in floating point)."""
        t0, dt = self.t0, self.dt
        k = cython.cast(cython.longlong, ceil((x - t0) / dt)) if cython.compiled else ceil((x - t0) / dt)
        while t0 + (k - 1) * dt >= x:
            k -= 1
        while t0 + k * dt < x:
            k += 1
        return k

    def advance(self, now: float) -> list:
        """Run every fixed step with ``t_k <= now``; return their estimates (in step order)."""
        out: list = []
        self._run(float(now), out)
        return out

    def advance_to(self, now: float) -> int:
        """Run every fixed step with ``t_k <= now``; the number of steps (the last one in ``last_*``)."""
        return self._run(now, None)

    def _run(self, now: float, record) -> int:
        if not self.anchored:
            if self.q_len == self.q_pos:
                return 0
            self.t0 = self.q_t[self.q_pos]          # anchor the grid on the first (earliest) sample
            self.k = 0
            self.meas.t0 = self.t0
            self.meas.dt = self.dt
            self.meas.timeout = self.timeout
            self.anchored = True
        if now != now:
            raise ValueError("advance(now): now must be a time in seconds, got nan")
        t0, dt, obs, meas = self.t0, self.dt, self.observer, self.meas
        if now < t0 + self.k * dt:
            return 0
        k_first = self.k
        k_now = self._k_last_at_or_before(now)
        q_t = self.q_t                  # the queue (no sample is put while it runs)
        q_i = self.q_i
        q_v = self.q_v
        q_len = self.q_len
        while True:
            k = self.k
            t_k = t0 + k * dt
            if t_k > now:
                break
            pos = self.q_pos
            if pos < q_len and q_t[pos] <= t_k:
                # ---- a step with new samples
                m_value = meas.value
                m_stamp = meas.stamp
                m_valid = meas.valid
                m_new = meas.new
                m_is_new = meas.is_new
                n_new = meas.n_new
                while pos < q_len and q_t[pos] <= t_k:
                    i = q_i[pos]
                    ts = q_t[pos]
                    meas.note_interval(i, ts)
                    m_value[i] = q_v[pos]
                    m_stamp[i] = ts
                    m_valid[i] = True
                    if n_new < 4 * N_MEAS:      # Measurements.add_new(i), inlined (a call less a sample)
                        m_new[n_new] = i
                        n_new += 1
                    m_is_new[i] = True
                    pos += 1
                meas.n_new = n_new
                self.samples += pos - self.q_pos
                self.q_pos = pos
                self.tf = self._fresh_until()
                self.tf_known = True
                self._one(k, t_k, t_k <= self.tf, record)
                self.k = k + 1
                continue
            # ---- a stretch without samples: steps k .. k+n-1
            n = k_now - k + 1
            if pos < q_len and t0 + (k + n - 1) * dt >= q_t[pos]:
                n_s = self._k_first_at_or_after(q_t[pos]) - k      # steps before the next sample
                if n_s < n:
                    n = n_s if n_s > 1 else 1
            if not self.tf_known:           # stamps unchanged since the last event step
                self.tf = self._fresh_until()
                self.tf_known = True
            t_fresh = self.tf
            if t_k > t_fresh or not self.fresh_state:
                self._one(k, t_k, t_k <= t_fresh, record)   # (in)validity transitions go one by one
                self.k = k + 1
                continue
            # fresh for steps with t <= t_fresh: coast those, leave the rest for the loop
            if t0 + (k + n - 1) * dt > t_fresh:
                n_f = self._k_last_at_or_before(t_fresh) - k + 1
                if n_f < n:
                    n = n_f
            if meas.n_new:              # (a call less: most stretches follow a step that cleared them)
                meas.clear_new()
            meas.k = k - 1
            meas.t = t0 + (k - 1) * dt
            if record is None:
                obs.coast(meas, dt, n)
                self._keep(k + n - 1, t0 + (k + n - 1) * dt, True)
            else:
                for j in range(n):
                    meas.k = k + j
                    meas.t = t0 + (k + j) * dt
                    obs.step(meas, dt)
                    self._keep(k + j, meas.t, True)
                    record.append(self.last_estimate())
            meas.k = k + n - 1
            meas.t = t0 + (k + n - 1) * dt
            self.k = k + n
        self.t_done = t0 + (self.k - 1) * dt
        return self.k - k_first

    def _one(self, k: int, t_k: float, fresh: bool, record) -> None:
        meas = self.meas
        meas.t = t_k
        meas.k = k
        if not fresh:
            if self.fresh_state:            # an input just went stale: hold, do not reset
                self.fresh_state = False
                self.holding = True
                self.stale_since = t_k
            if self.holding and t_k - self.stale_since > self.hold_time:
                self.observer.reset()       # stale for longer than the hold: start over when back
                self.n_resets += 1
                self.holding = False
            if self.holding:                # coast on the model (corrects on what still arrives)
                self.observer.step(meas, self.dt)
                if meas.n_new:
                    meas.clear_new()
                self._keep(k, t_k, False)
            else:
                if meas.n_new:
                    meas.clear_new()
                self._keep_invalid(k, t_k)
        else:
            if not self.fresh_state:
                self.fresh_state = True
                if not self.holding:        # a start or a reset: settle again
                    self.settle_start = t_k
                self.holding = False
            self.observer.step(meas, self.dt)
            if meas.n_new:
                meas.clear_new()
            self._keep(k, t_k, True)
        if record is not None:
            record.append(self.last_estimate())

    def _keep(self, k: int, t_k: float, fresh: bool) -> None:
        """The step just computed is the last one: its estimate. Valid per output: fresh inputs, the
        settling time since the start / reset, and the observer's own convergence (ok, ok_c, ok_o).
        Outputs the bus cannot give: 0, never valid; `last_valid` is that of the available ones."""
        o = self.observer
        self.last_k = k
        self.last_t = t_k
        base = fresh and o.ok and t_k - self.settle_start >= self.settle_time
        v_c = base and o.ok_c
        v_s = base and o.ok_c and o.ok_s        # the split: T_c's and its own (ok_s)
        v_o = base and o.ok_o
        v_l = base and o.ok_o and o.ok_L        # the load torque: T_o's and its own (ok_L)
        self.last_valid_s = v_s
        self.last_valid_l = v_l
        has_c, has_c12, has_o = self.has_T_c, self.has_T_c12, self.has_T_o
        self.T_c = o.T_c if has_c else 0.0
        if has_c12:
            self.T_c1, self.T_c2 = o.T_c1, o.T_c2
        else:
            self.T_c1 = self.T_c2 = 0.0
        self.omega_t_hat = o.omega_t_hat
        if has_o:
            self.T_o, self.T_L = o.T_o, o.T_L
            self.omega_o_hat, self.omega_w_hat = o.omega_o_hat, o.omega_w_hat
        else:
            self.T_o = self.T_L = 0.0
            self.omega_o_hat = self.omega_w_hat = 0.0
        v_c = v_c and has_c
        v_o = v_o and has_o
        self.valid_T_c = v_c
        self.valid_T_c12 = v_s and has_c12
        self.valid_T_o = v_o
        self.valid_T_L = v_l and has_o
        self.last_valid_c = v_c                 # the frames' flags: available and converged
        self.last_valid_o = v_o
        self.last_valid = (has_c or has_o) and (v_c or not has_c) and (v_o or not has_o)

    def _keep_invalid(self, k: int, t_k: float) -> None:
        """A step with a stale input beyond the hold: zeros, invalid (the observer was not stepped)."""
        self.last_k = k
        self.last_t = t_k
        self.last_valid = self.last_valid_c = self.last_valid_o = self.last_valid_s = self.last_valid_l = False
        self.valid_T_c = self.valid_T_c12 = self.valid_T_o = self.valid_T_L = False
        self.T_c = self.T_c1 = self.T_c2 = self.T_o = self.T_L = 0.0
        self.omega_t_hat = self.omega_o_hat = self.omega_w_hat = 0.0

    def last_estimate(self) -> Estimate | None:
        """The estimate of the last computed step (None before the first)."""
        if self.last_k < 0:
            return None
        return Estimate(self.last_k, self.last_t, self.T_c, self.T_c1, self.T_c2, self.T_o, self.T_L,
                        self.last_valid, self.omega_t_hat, self.omega_o_hat, self.omega_w_hat,
                        self.valid_T_c, self.valid_T_c12, self.valid_T_o, self.last_valid_c, self.last_valid_o,
                        self.valid_T_L)
