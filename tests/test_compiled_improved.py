"""estimator/compiled/improved_kernel.py reproduces ImprovedObserver bit for bit.

Real data: vehicle-sim logs replayed through the service Pipeline; the ImprovedObserver inside the core is
wrapped to record every step / coast / reset call (a snapshot of meas and the returned outputs), and the
kernel is driven with the same calls. Every output float is compared by its bits (nan == nan).
Hand-built edge sequences and a seeded fuzz drive reference and kernel side by side. The whole parity
check also runs in a subprocess with CTE_NO_NUMBA=1 (the kernels as plain Python).
"""
from __future__ import annotations

import hashlib
import math
import os
import struct
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from estimator.calibration import calibration_from_dict, default_calibration_path, load_calibration
from estimator.compiled import improved_kernel as K
from estimator.compiled._jit import HAVE_NUMBA, njit
from estimator.compiled.improved_kernel import imp_events, imp_output, imp_reset
from estimator.core import EstimatorCore
from estimator.observers.base import MEASUREMENT_NAMES, Measurements
from estimator.observers.improved import ImprovedObserver

IDX = {n: i for i, n in enumerate(MEASUREMENT_NAMES)}
DT = 1e-3

# (scenario, extra args): short logs, each its own seed
SCENARIOS = (
    ("city-cycle", ("--duration", "20", "--seed", "11")),
    ("upshift-1-2", ("--seed", "12")),
    ("downshift-2-1-coast", ("--seed", "13")),
    ("tip-out", ("--seed", "14")),
    ("braking", ("--seed", "15")),
    ("launch", ("--seed", "16")),
)
SMALL = ("upshift-1-2", "downshift-2-1-coast")     # what the pure-Python subprocess replays


# ------------------------------------------------------------------ calibrations
def _cal_dict():
    return tomllib.loads(default_calibration_path().read_text())


def perturbed_calibration():
    """Rear-driven, every improved-variant knob moved (slope filters < 1: the _Track filter path,
    zeta_c > 1: the real-pole branch of discrete_gains, frozen twist loop in shifts, other delays)."""
    d = _cal_dict()
    d["vehicle"]["driven_axle"] = "rear"
    dl = d["driveline"]
    dl.update(k_o=4600.0, b_o=71.0, r_w=0.307, J_s1=0.0031, J_s2=0.0012, J_t=0.057)
    d["torque_converter"]["K_factor"] = [k * 1.04 for k in d["torque_converter"]["K_factor"]]
    d["improved"].update(
        omega_n_c=240.0, zeta_c=1.3, omega_n_o=3.7, zeta_o=0.85, twist_error_clip=90.0,
        freeze_twist_loop_in_shift=True, omega_low=6.0, omega_n_beta=1.3, omega_n_L=3.1,
        slip_lock=2.2, scale_bias_limit=0.08, ecu_rate=0.9, kappa_limit=0.3, ecu_max_speed_ratio=0.9,
        map_uncertainty=0.08, map_uncertainty_coast=0.3, ecu_rate_coast=3.5, kappa_limit_coast=0.7,
        delay_powertrain=0.004, delay_wheels=0.021, slope_filter_powertrain=0.35,
        slope_filter_wheels=0.6)
    return calibration_from_dict(d, source="<perturbed>")


def coarse_coast_calibration():
    """Converter table with one coast node (SR nodes >= 1 continued at the last spacing), no ECU."""
    d = _cal_dict()
    tc = d["torque_converter"]
    keep = [i for i, s in enumerate(tc["speed_ratio"]) if s <= 1.05]
    for k in ("speed_ratio", "torque_ratio", "K_factor"):
        tc[k] = [tc[k][i] for i in keep]
    d["improved"].update(use_engine_torque=False, slope_filter_wheels=0.2)
    return calibration_from_dict(d, source="<coarse-coast>")


CALS = {"default": load_calibration, "perturbed": perturbed_calibration}


# ------------------------------------------------------------------ comparison
def _bits(x: float) -> bytes:
    return b"nan" if x != x else struct.pack("<d", x)


def _ref_row(o) -> list[float]:
    return [float(x) for x in o[:8]] + [1.0 if o[8] else 0.0]


def _assert_same(ref, out, where):
    r = _ref_row(ref)
    if [_bits(x) for x in r] != [_bits(float(x)) for x in out]:
        raise AssertionError(f"{where}: reference {r} != kernel {list(map(float, out))}")


class Kernel:
    """One kernel instance (P, S, I) with the calls ImprovedObserver.step / coast / reset make."""

    def __init__(self, cal):
        self.P = K.improved_params(cal, DT)
        self.S, self.I = K.new_state(self.P)
        self.out = np.zeros(K.N_OUT)
        self.stats = {"steps": 0, "events": 0, "mode3": 0, "coast3": 0, "low": 0, "init": 0}

    def reset(self):
        K.imp_reset(self.P, self.S, self.I)

    def step(self, value, stamp, new, t):
        if len(new):
            K.imp_events(self.P, self.S, self.I, np.asarray(value, dtype=np.float64),
                         np.asarray(stamp, dtype=np.float64), np.asarray(new, dtype=np.int64), len(new), t)
            self.stats["events"] += 1
        K.imp_output(self.P, self.S, self.I, t, self.out)
        self._count()
        return self.out

    def coast_times(self, k0, t0, dtg, n):
        return [t0 + (k0 + j) * dtg for j in range(1, n + 1)]

    def output(self, t):
        K.imp_output(self.P, self.S, self.I, t, self.out)
        self._count(coast=True)
        return self.out

    def _count(self, coast=False):
        st, I = self.stats, self.I
        st["steps"] += 1
        st["init"] += int(I[K.I_INIT])
        if I[K.I_INIT] and I[K.I_MODE_KIND] == 3:
            st["coast3" if coast else "mode3"] += 1
        st["low"] += int(I[K.I_INIT] and I[K.I_LOW])

    def assert_state(self, obs: ImprovedObserver, where):
        assert_state(self.S, self.I, obs, where)


def assert_state(S, I, obs: ImprovedObserver, where):
    """Internal state equal to the reference observer's (catches what outputs hide)."""
    assert bool(I[K.I_INIT]) == obs.init, where
    pairs = [(S[K.S_BETA], obs.beta), (S[K.S_DRIFT], obs.drift), (S[K.S_DTH], obs.dth),
             (S[K.S_KAPPA], obs.kappa), (S[K.S_KAPPA_ECU], obs.kappa_ecu), (S[K.S_KAPPA_C], obs.kappa_c),
             (S[K.S_KAPPA_ECU_C], obs.kappa_ecu_c), (S[K.S_T_L], obs.T_L), (S[K.S_T_T], obs.T_t),
             (S[K.S_UIO_TC], obs.uio.T_c_hat), (S[K.S_UIO_W], obs.uio.omega_t_hat),
             (S[K.S_J_O_NOW], obs._J_o_now), (S[K.S_T_BETA_LAST], obs._t_beta_last),
             (S[K.S_T_UIO], obs.t_uio), (S[K.S_T_A], obs.t_a), (S[K.S_A_O], obs.a_o), (S[K.S_B_OO], obs.b_oo),
             (S[K.S_A_W], obs.a_w), (S[K.S_B_WW], obs.b_ww), (S[K.S_TW_RATE], obs.tw_rate),
             (S[K.S_TW_SLOPE], obs.tw_slope), (S[K.S_T_REF_LAST], obs._t_ref_last),
             (S[K.S_T_L_LAST], obs._t_L_last)]
    pairs += list(zip(S[K.S_KN:], obs.kappa_ecu_cn))
    names = ("omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out", "omega_w")
    for k, nm in enumerate(names):
        tr = obs.tr[nm]
        b = K.S_TRACKS + 3 * k
        pairs += [(S[b], tr.ts), (S[b + 1], tr.y), (S[b + 2], tr.slope)]
        assert I[K.I_TRACK_N + k] == tr.n, (where, nm)
    assert len(S) - K.S_KN == len(obs.kappa_ecu_cn)
    bad = [(float(a), b) for a, b in pairs if _bits(float(a)) != _bits(b)]
    assert not bad, (where, bad)
    assert (I[K.I_MODE_KIND], S[K.S_MODE_IA], S[K.S_MODE_IB], bool(I[K.I_MODE_OK])) == obs.mode, where
    assert bool(I[K.I_SHIFTING]) == obs.shifting, where
    assert bool(I[K.I_LOW]) == obs.low and bool(I[K.I_UIO_INIT]) == obs.uio.initialised, where


# ------------------------------------------------------------------ real data: capture and replay
def capture(cal, path):
    """Replay a log through the service Pipeline; record every call of the ImprovedObserver(s) inside."""
    from estimator.service.io import open_log
    from estimator.service.pipeline import Pipeline
    from estimator.service.setup import load_setup

    rec, observers = [], []

    def factory(c, variant, dt):
        core = EstimatorCore(c, variant=variant, dt=dt)
        obs = core.observer
        assert isinstance(obs, ImprovedObserver)
        observers.append(obs)
        rec.append(("new",))
        step, coast, reset = obs.step, obs.coast, obs.reset

        def rec_step(meas, dt):
            snap = ([meas.value[n] for n in MEASUREMENT_NAMES], [meas.stamp[n] for n in MEASUREMENT_NAMES],
                    [IDX[n] for n in meas.new], meas.t)
            o = step(meas, dt)
            rec.append(("step",) + snap + (tuple(o),))
            return o

        def rec_coast(meas, dt, n):
            k0, t0, dtg = meas.k, meas.t0, meas.dt
            o = coast(meas, dt, n)
            rec.append(("coast", k0, t0, dtg, n, [tuple(x) for x in o]))
            return o

        def rec_reset():
            reset()
            rec.append(("reset",))

        obs.step, obs.coast, obs.reset = rec_step, rec_coast, rec_reset
        return core

    s = load_setup(None, {"estimator": {"variant": "improved"}})
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec, core_factory=factory)
    for msg in open_log(path):
        p.on_frame(msg)
    return rec, observers


def replay(cal, rec, observers, P=None):
    """Drive a kernel with a captured call sequence; assert every output equal. Returns the stats."""
    kern = None
    total = {}
    n_obs = 0
    for r in rec:
        op = r[0]
        if op == "new":
            if kern is not None:
                kern.assert_state(observers[n_obs - 1], "end of core")
                for k, v in kern.stats.items():
                    total[k] = total.get(k, 0) + v
            kern = Kernel(cal)
            if P is not None:
                kern.P = P
            n_obs += 1
        elif op == "reset":
            kern.reset()
            total["resets"] = total.get("resets", 0) + 1
        elif op == "step":
            _, value, stamp, new, t, ref = r
            _assert_same(ref, kern.step(value, stamp, new, t), f"step t={t!r}")
            if len(new) != len(set(new)):
                total["dup"] = total.get("dup", 0) + 1
        else:
            _, k0, t0, dtg, n, refs = r
            for t, ref in zip(kern.coast_times(k0, t0, dtg, n), refs, strict=True):
                _assert_same(ref, kern.output(t), f"coast t={t!r}")
            total["coast_calls"] = total.get("coast_calls", 0) + 1
    kern.assert_state(observers[-1], "end of log")
    for k, v in kern.stats.items():
        total[k] = total.get(k, 0) + v
    return total


def _sim_cmd(name, args, path):
    return [sys.executable, "-m", "vehicle_sim", "--scenario", name, *args, "--log", str(path)]


def start_logs(dirpath: Path, names=None, only_first=False):
    """Start vehicle-sim for the missing logs -> ({scenario: path}, [(process, part, path)]). Each log is
    written beside its final name and renamed when complete (the directory may be a persistent cache)."""
    procs, paths = [], {}
    for name, args in SCENARIOS:
        if names is not None and name not in names:
            continue
        path = dirpath / f"{name}.log"
        paths[name] = path
        if not path.exists() and not (only_first and procs):
            part = dirpath / f"{name}.part{os.getpid()}.log"
            procs.append((subprocess.Popen(_sim_cmd(name, args, part), stdout=subprocess.DEVNULL,
                                           stderr=subprocess.PIPE), part, path))
    return paths, procs


def finish_logs(procs):
    for pr, part, path in procs:
        _, err = pr.communicate(timeout=600)
        assert pr.returncode == 0, err.decode()
        part.replace(path)


def make_logs(dirpath: Path, names=None):
    paths, procs = start_logs(dirpath, names)
    finish_logs(procs)
    return paths


def _sim_key() -> str:
    """Logs depend on the simulator's sources and the scenario arguments only."""
    import vehicle_sim

    h = hashlib.sha256(repr(SCENARIOS).encode())
    for f in sorted(Path(vehicle_sim.__file__).resolve().parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def warm_up():
    """Compile the kernels (numba) with the argument types the tests use."""
    kern = Kernel(load_calibration())
    kern.step([100.0] * len(MEASUREMENT_NAMES), [0.0] * len(MEASUREMENT_NAMES), list(range(15)), 0.001)
    kern.output(0.002)
    kern.reset()


def _start_pure_python(log_dir: Path):
    env = dict(os.environ, CTE_NO_NUMBA="1")
    here = Path(__file__).resolve().parent
    code = ("import sys; sys.path.insert(0, %r); import test_compiled_improved as t; "
            "print(t.pure_python_selfcheck(%r))" % (str(here), str(log_dir)))
    return subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=str(here.parent))


@pytest.fixture(scope="module")
def logs(request, tmp_path_factory):
    """The scenarios' logs, kept in pytest's cache directory (keyed on the simulator's sources)."""
    pytest.importorskip("vehicle_sim")
    cache = getattr(request.config, "cache", None)
    d = cache.mkdir(f"cte_improved_logs_{_sim_key()}") if cache is not None else \
        tmp_path_factory.mktemp("cte_logs")
    # one simulator first (on a cold numba cache it compiles and caches the plant for the others), the
    # kernels compile meanwhile, then the rest in parallel
    _, first = start_logs(d, only_first=True)
    warm_up()
    finish_logs(first)
    paths, rest = start_logs(d)
    finish_logs(rest)
    return paths


@pytest.fixture(scope="module")
def pure_python_run(logs):
    """The CTE_NO_NUMBA=1 self-check, started as soon as the logs exist (runs beside the other tests)."""
    proc = _start_pure_python(next(iter(logs.values())).parent)
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.fixture(scope="module")
def captured(logs, pure_python_run):
    """{(cal name, scenario): (cal, rec, observers)}"""
    out = {}
    for cname, mk in CALS.items():
        cal = mk()
        for sname, path in logs.items():
            rec, observers = capture(cal, path)
            out[cname, sname] = (cal, rec, observers)
    return out


@pytest.mark.parametrize("cname", sorted(CALS))
def test_bitwise_equal_on_vehicle_sim_logs(captured, cname):
    total = {}
    for (cn, sname), (cal, rec, observers) in captured.items():
        if cn != cname:
            continue
        st = replay(cal, rec, observers)
        assert st["init"] > 1000, (sname, st)
        for k, v in st.items():
            total[k] = total.get(k, 0) + v
    # the data really exercise the paths (numbers for the default calibration in the comments)
    assert total["steps"] > 40000                      # ~47900
    assert total["events"] > 15000
    assert total["coast_calls"] > 1000
    assert total["mode3"] > 200                         # torque-phase steps (split of eqs. 16-17)
    # (resets: the logs have none; hand-built sequences and the fuzz below cover them)


def test_data_reach_the_ecu_paths(captured):
    """The logs move the converter scale, the coast nodes and the wheel-scale bias (else the parity
    above would not cover those branches)."""
    moved = {"kappa": 0, "coast_nodes": 0, "beta": 0, "low": 0}
    for (cn, sname), (cal, rec, observers) in captured.items():
        obs = observers[-1]
        moved["kappa"] += obs.kappa != 1.0
        moved["coast_nodes"] += any(k != 1.0 for k in obs.kappa_ecu_cn)
        moved["beta"] += obs.beta != 0.0
        moved["low"] += obs.low
    assert moved["kappa"] >= 4 and moved["coast_nodes"] >= 2 and moved["beta"] >= 6, moved


def pack(rec):
    """A captured call sequence as arrays for a compiled driver: op (0 step, 1 coasted output, 2 reset,
    3 new observer), t, value/stamp rows, new samples (CSR: offsets + flat indices); + reference rows."""
    ops, ts, vals, stamps, news, refs = [], [], [], [], [], []
    blank = [0.0] * len(MEASUREMENT_NAMES)
    for r in rec:
        if r[0] in ("new", "reset"):
            ops.append(3 if r[0] == "new" else 2)
            ts.append(0.0), vals.append(blank), stamps.append(blank), news.append([])
        elif r[0] == "step":
            ops.append(0)
            ts.append(r[4]), vals.append(r[1]), stamps.append(r[2]), news.append(r[3])
            refs.append(_ref_row(r[5]))
        else:
            _, k0, t0, dtg, n, outs = r
            for j in range(1, n + 1):
                ops.append(1)
                ts.append(t0 + (k0 + j) * dtg), vals.append(blank), stamps.append(blank), news.append([])
            refs += [_ref_row(o) for o in outs]
    off = np.zeros(len(ops) + 1, dtype=np.int64)
    off[1:] = np.cumsum([len(x) for x in news])
    flat = np.array([i for x in news for i in x], dtype=np.int64)
    return (np.array(ops, dtype=np.int64), np.array(ts), np.array(vals), np.array(stamps), off, flat,
            np.array(refs))


@njit
def drive(P, S, I, ops, ts, vals, stamps, off, flat, out_all):
    """The kernels called from compiled code, as the pipeline kernel does; one output row per step."""
    out = np.zeros(9)
    row = 0
    for i in range(len(ops)):
        op = ops[i]
        if op >= 2:
            imp_reset(P, S, I)
            continue
        n = off[i + 1] - off[i]
        if op == 0 and n > 0:
            imp_events(P, S, I, vals[i], stamps[i], flat[off[i]:off[i + 1]], n, ts[i])
        imp_output(P, S, I, ts[i], out)
        for j in range(9):
            out_all[row, j] = out[j]
        row += 1
    return row


def test_called_from_compiled_code(captured):
    for sname in ("upshift-1-2", "downshift-2-1-coast", "tip-out"):
        cal, rec, observers = captured["perturbed", sname]
        ops, ts, vals, stamps, off, flat, refs = pack(rec)
        P = K.improved_params(cal, DT)
        S, I = K.new_state(P)
        got = np.zeros_like(refs)
        assert drive(P, S, I, ops, ts, vals, stamps, off, flat, got) == len(refs) > 2000
        bad = [i for i, (a, b) in enumerate(zip(got.tolist(), refs.tolist()))
               if [_bits(x) for x in a] != [_bits(x) for x in b]]
        assert not bad, (sname, bad[:5], got[bad[0]].tolist(), refs[bad[0]].tolist())
        assert_state(S, I, observers[-1], sname)


def test_one_ulp_off_is_detected(captured):
    """The comparison is bitwise: k_o one ulp off makes the replay fail."""
    cal, rec, observers = captured["default", "upshift-1-2"]
    P = K.improved_params(cal, DT)
    P[K.P_K_O] = np.nextafter(P[K.P_K_O], np.inf)
    with pytest.raises(AssertionError):
        replay(cal, rec, observers, P=P)


def test_front_and_rear_use_their_axle():
    P_f = K.improved_params(load_calibration(), DT)
    P_r = K.improved_params(perturbed_calibration(), DT)
    assert (P_f[K.P_WHEEL_A], P_f[K.P_WHEEL_B]) == (IDX["v_w_fl"], IDX["v_w_fr"])
    assert (P_r[K.P_WHEEL_A], P_r[K.P_WHEEL_B]) == (IDX["v_w_rl"], IDX["v_w_rr"])


def test_meta():
    for mk in (load_calibration, perturbed_calibration):
        cal = mk()
        obs = ImprovedObserver(cal, DT)
        req, settle = K.improved_meta(cal, DT)
        assert tuple(MEASUREMENT_NAMES[i] for i in req) == obs.required
        assert settle == obs.settle_time


def _half_way_h(k):
    """An h with h * 1e5 == k + 0.5 exactly (round-half-even territory), or None."""
    h = (k + 0.5) * 1e-5
    for _ in range(8):
        x = h * 1e5
        if x == k + 0.5:
            return h
        h = np.nextafter(h, np.inf if x < k + 0.5 else -np.inf)
    return None


def test_uio_gains_equal_discrete_gains_incl_round_half_even():
    hs = [_half_way_h(k) for k in range(0, 4000, 3)]
    half = [float(h) for h in hs if h is not None]
    assert len(half) > 300
    rng = np.random.default_rng(5)
    hs = half + [1e-9, 4e-6, 5e-6, 6e-6, 1e-5, 1e-3, 0.25, 3.0] + list(rng.uniform(1e-6, 0.05, 500))
    for mk in (load_calibration, perturbed_calibration, coarse_coast_calibration):
        cal = mk()
        uio = ImprovedObserver(cal, DT).uio
        P = K.improved_params(cal, DT)
        for h in hs:
            k1, k2 = K._uio_gains(P, float(h))
            r1, r2 = uio.gains(float(h))
            assert (_bits(float(k1)), _bits(float(k2))) == (_bits(r1), _bits(r2)), (h, k1, r1)
    # half-way cases round to even: 2m + 0.5 -> 2m, not 2m + 1 (a round-half-up port fails here)
    from estimator.observers.uio import discrete_gains
    k, h = next((k, h) for k in range(2, 4000, 2) if (h := _half_way_h(k)) is not None)
    im = cal.improved
    g = K._uio_gains(P, float(h))
    assert g == discrete_gains(cal.driveline.J_t, im.omega_n_c, im.zeta_c, k * 1e-5)
    assert g != discrete_gains(cal.driveline.J_t, im.omega_n_c, im.zeta_c, (k + 1) * 1e-5)


# ------------------------------------------------------------------ hand-built sequences
class Twin:
    """Reference observer and kernel side by side on a hand-made sample sequence (grid t0 + k dt)."""

    def __init__(self, cal, t0=0.25):
        self.obs = ImprovedObserver(cal, DT)
        self.kern = Kernel(cal)
        self.meas = Measurements()
        self.meas.t0, self.meas.dt, self.meas.k = t0, DT, 0
        self.meas.t = t0
        self.k = 0
        self.n_out = 0

    def sample(self, name, value, lag=0.0):
        """A sample of `name` arriving during the next step (stamp = that step's time - lag)."""
        m = self.meas
        m.value[name] = value
        m.stamp[name] = m.t0 + (self.k + 1) * m.dt - lag
        m.new.append(name)

    def step(self):
        m = self.meas
        self.k += 1
        m.k = self.k
        m.t = m.t0 + self.k * m.dt
        v = [m.value[n] for n in MEASUREMENT_NAMES]
        s = [m.stamp[n] for n in MEASUREMENT_NAMES]
        new = [IDX[n] for n in m.new]
        ref = self.obs.step(m, DT)
        out = self.kern.step(v, s, new, m.t)
        _assert_same(ref, out, f"step {self.k}")
        m.new = []
        self.n_out += 1
        return ref

    def coast(self, n):
        m = self.meas
        k0, t0, dtg = m.k, m.t0, m.dt
        refs = self.obs.coast(m, DT, n)
        for t, ref in zip(self.kern.coast_times(k0, t0, dtg, n), refs, strict=True):
            _assert_same(ref, self.kern.output(t), f"coast from {k0}")
        assert m.k == k0 + n
        self.k = m.k
        self.n_out += n
        return refs

    def reset(self):
        self.obs.reset()
        self.kern.reset()

    def check_state(self, where=""):
        self.kern.assert_state(self.obs, where)

    # a full frame set at one operating point
    def frame(self, w_e=210.0, w_t=200.0, w_s1=200.0, w_s2=120.0, w_out=None, ga=1.0, gt=1.0,
              T_e=120.0, v=None, lag=2e-4):
        w_out = w_t / 3.78 if w_out is None else w_out
        v = w_out / 3.7 * 0.312 if v is None else v
        for nm, x in (("omega_e", w_e), ("omega_t", w_t), ("omega_s1", w_s1), ("omega_s2", w_s2),
                      ("omega_out", w_out)):
            self.sample(nm, x, lag)
        for nm in ("v_w_fl", "v_w_fr", "v_w_rl", "v_w_rr"):
            self.sample(nm, v, lag * 2)
        self.sample("gear_actual", ga)
        self.sample("gear_target", gt)
        self.sample("T_e_ecu", T_e)
        return self.step()


@pytest.fixture(params=["default", "perturbed", "coarse-coast"])
def hcal(request):
    return {"default": load_calibration, "perturbed": perturbed_calibration,
            "coarse-coast": coarse_coast_calibration}[request.param]()


def test_engine_only_frames_before_init(hcal):
    tw = Twin(hcal)
    for j in range(5):
        tw.sample("omega_e", 150.0 + j)
        tw.sample("T_e_ecu", 80.0)
        assert tw.step()[8] is False
    tw.step()                                   # a step without samples
    tw.coast(3)                                 # not initialised: zeros
    tw.sample("omega_t", 100.0)
    tw.sample("gear_actual", 1.0)
    tw.step()                                   # still missing speeds
    o = tw.frame()
    assert tw.obs.init and o[8] is True
    for j in range(20):                         # engine-only frames after init: trackers only
        tw.sample("omega_e", 211.0 + 0.3 * j)
        tw.sample("pedal", 0.3)
        tw.step()
        tw.check_state(f"engine-only {j}")
    tw.coast(7)
    tw.check_state()


def test_duplicate_samples_in_one_step(hcal):
    tw = Twin(hcal)
    tw.frame()
    for j in range(30):
        tw.sample("omega_t", 200.0 + j, lag=3e-4)
        tw.sample("omega_t", 200.5 + j, lag=1e-4)     # second sample of the same step: two adds
        tw.sample("omega_out", 53.0 + 0.2 * j)
        tw.sample("omega_out", 53.1 + 0.2 * j)
        tw.sample(tw.obs.wheels[0], 4.4 + 0.01 * j)
        tw.sample(tw.obs.wheels[0], 4.41 + 0.01 * j)
        tw.sample(tw.obs.wheels[1], 4.42 + 0.01 * j)
        tw.step()
        tw.check_state(f"dup {j}")
    assert tw.obs.tr["omega_t"].n > 60


def test_signed_zero_speeds(hcal):
    """Standstill samples 0.0 then -0.0: the first slope is 0.0 + s in the reference (-0.0 -> 0.0)."""
    tw = Twin(hcal)
    tw.frame(w_e=80.0, w_t=0.0, w_s1=0.0, w_s2=0.0, w_out=0.0, v=0.0)
    tw.frame(w_e=80.0, w_t=-0.0, w_s1=-0.0, w_s2=-0.0, w_out=-0.0, v=-0.0)
    tw.check_state("signed zero")
    for j in range(5):
        tw.frame(w_e=80.0, w_t=-0.0, w_s1=0.0, w_s2=-0.0, w_out=-0.0, v=0.0)
        tw.coast(2)
        tw.check_state(f"signed zero {j}")


@pytest.mark.parametrize("gears", [
    (math.nan, 2.0), (math.nan, math.nan), (0.0, 0.0), (0.0, 2.0), (7.0, 3.0), (9.0, 9.0),
    (2.5, 2.0), (-1.0, 1.0), (1e30, -1e30), (6.0, 5.0), (6.99, 6.0), (0.999, 1.0), (-0.5, 3.0),
])
def test_gear_values_nan_zero_out_of_range(hcal, gears):
    tw = Twin(hcal)
    ga, gt = gears
    tw.frame(ga=ga, gt=gt)                      # gear_actual nan: no init yet
    tw.frame(ga=1.0, gt=1.0)
    for j in range(8):
        tw.frame(w_t=200.0 + j, ga=ga, gt=gt)
        tw.coast(3)
        tw.check_state(f"gears {gears}")
    tw.frame(ga=1.0, gt=2.0, w_s2=201.0)
    tw.coast(2)


def test_reset_then_reinit(hcal):
    tw = Twin(hcal)
    for j in range(40):
        tw.frame(w_t=200.0 + 0.5 * j, w_e=215.0 + 0.4 * j, T_e=140.0)
        if j % 3 == 0:
            tw.coast(4)
    tw.check_state("before reset")
    tw.reset()
    tw.check_state("after reset")
    tw.step()
    tw.coast(5)
    tw.sample("omega_e", 200.0)
    tw.step()
    for j in range(20):
        tw.frame(w_t=150.0 + j, w_e=190.0, ga=2.0, gt=2.0, w_s2=150.0 + j, w_s1=90.0)
    tw.check_state("re-init")
    tw.reset()
    tw.reset()
    tw.frame(ga=3.0, gt=3.0)
    tw.check_state("second re-init")


def test_coast_in_the_torque_phase(hcal):
    """Mode 3 (both clutches can carry T_c in a 1-2 shift): coast uses _output, T_c split."""
    tw = Twin(hcal)
    for j in range(20):
        tw.frame(w_t=200.0 + j, w_s1=200.0 + j, w_s2=115.0, T_e=150.0)
    for j in range(40):
        w_t = 220.0 - j
        tw.frame(w_e=230.0 - j, w_t=w_t, w_s1=w_t + 0.5, w_s2=w_t - 1.0, ga=1.0, gt=2.0, T_e=160.0)
        assert tw.obs.mode[0] == 3
        refs = tw.coast(4)
        assert all(r[1] + r[2] == pytest.approx(r[0]) for r in refs)
    tw.check_state("torque phase")
    # inertia phase / downshift torque phase with negative T_c
    for j in range(20):
        tw.frame(w_e=150.0, w_t=180.0 - j, w_s1=250.0, w_s2=180.0 - j, ga=1.0, gt=2.0, T_e=-20.0)
        tw.coast(3)
    tw.check_state("inertia phase")


def test_coast_branch_kappa_nodes(hcal):
    """SR > 1 (turbine drives the pump) with negative ECU torque: the coast nodes learn."""
    tw = Twin(hcal)
    for j in range(60):
        tw.frame(w_e=150.0 - 0.2 * j, w_t=150.0 + 2.0 * j, w_s1=150.0 + 2.0 * j, T_e=-40.0 - j)
        tw.coast(5)
    tw.check_state("coast")
    if hcal.improved.use_engine_torque:
        assert any(k != 1.0 for k in tw.obs.kappa_ecu_cn)


def test_speed_ratio_exactly_on_table_nodes(hcal):
    """SR exactly on a converter / coast-scale node: the searches' equal-to-node path (bisect_right gives
    the node's own segment with weight 0)."""
    tw = Twin(hcal)
    tw.frame(w_e=150.0, w_t=120.0, w_s1=120.0)
    for j in range(40):                          # learn the coast nodes unevenly first
        tw.frame(w_e=100.0, w_t=104.0 + 1.7 * j, w_s1=104.0 + 1.7 * j, T_e=-30.0 - 2.0 * j)
    on_node = 0
    nodes = list(hcal.torque_converter.speed_ratio) + list(tw.obs.sr_c)
    for node in nodes:
        for w_e in (100.0, 160.0, 250.0):
            w_t = node * w_e
            if w_t / w_e != node:
                continue
            on_node += 1
            for _ in range(3):                   # constant speeds: the trackers give exactly w_t / w_e
                tw.frame(w_e=w_e, w_t=w_t, w_s1=w_t, T_e=-40.0 if node > 1.0 else 90.0)
            tw.coast(2)
    tw.check_state("on nodes")
    assert on_node > 20


def _fuzz(cal, seed, n_steps):
    """Random sample arrivals around moving operating points: gear changes and odd gear values, slips
    that give every mode, SR > 1, low speeds, duplicates, late stamps, coasts and resets."""
    rng = np.random.default_rng(seed)
    tw = Twin(cal, t0=float(rng.uniform(0.0, 3.0)))
    gear_vals = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0, 2.0, math.nan, 0.0, 7.0, 2.5, -1.0]
    w_e, w_t, w_out, v, ga, gt = 200.0, 190.0, 50.0, 4.0, 1.0, 1.0
    inits = mode3 = 0
    for i in range(n_steps):
        u = rng.random()
        if u < 0.02:
            tw.reset()
        elif u < 0.12:
            tw.coast(int(rng.integers(1, 30)))
            continue
        w_e = max(0.0, w_e + rng.normal(0.0, 4.0))
        w_t = max(0.0, w_t + rng.normal(0.0, 4.0)) if rng.random() < 0.8 else w_e * rng.uniform(0.8, 1.3)
        w_out = w_out + rng.normal(0.0, 1.0) if rng.random() < 0.97 else rng.uniform(0.0, 3.0)
        v = v + rng.normal(0.0, 0.1) if rng.random() < 0.97 else rng.uniform(0.0, 0.5)
        if rng.random() < 0.05:
            ga = gear_vals[int(rng.integers(len(gear_vals)))]
        if rng.random() < 0.08:
            gt = gear_vals[int(rng.integers(len(gear_vals)))]
        slip = [0.0, rng.normal(0.0, 3.0), rng.normal(0.0, 30.0)]
        names = list(MEASUREMENT_NAMES)
        rng.shuffle(names)
        for nm in names:
            if rng.random() > 0.35:
                continue
            x = {"omega_e": w_e, "omega_t": w_t, "omega_s1": w_t - slip[int(rng.integers(3))],
                 "omega_s2": w_t - slip[int(rng.integers(3))], "omega_out": w_out,
                 "gear_actual": ga, "gear_target": gt, "T_e_ecu": rng.normal(60.0, 80.0),
                 }.get(nm, v + rng.normal(0.0, 0.02))
            for _ in range(1 + (rng.random() < 0.1)):       # sometimes twice in one step
                tw.sample(nm, float(x), lag=float(rng.uniform(0.0, 1.5e-3)))
        tw.step()
        inits += tw.obs.init
        mode3 += tw.obs.init and tw.obs.mode[0] == 3
        if i % 97 == 0:
            tw.check_state(f"fuzz {seed} step {i}")
    tw.check_state(f"fuzz {seed} end")
    return tw.n_out, inits, mode3


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fuzz(hcal, seed):
    n, inits, mode3 = _fuzz(hcal, seed, 1500)
    assert n > 3000 and inits > 500 and mode3 > 5


# ------------------------------------------------------------------ pure-Python mode
def pure_python_selfcheck(log_dir: str) -> str:
    """What the CTE_NO_NUMBA=1 subprocess runs: real-data replay (short logs), fuzz, edge cases."""
    assert not HAVE_NUMBA and not hasattr(K.imp_events, "py_func"), "numba still active"
    paths = make_logs(Path(log_dir), SMALL)
    steps = 0
    for mk in (load_calibration, perturbed_calibration):
        cal = mk()
        for name in SMALL:
            rec, observers = capture(cal, paths[name])
            steps += replay(cal, rec, observers)["steps"]
        steps += _fuzz(cal, 7, 600)[0]
    tw = Twin(coarse_coast_calibration())
    for j in range(30):
        tw.frame(w_e=210.0 - j, w_t=200.0, w_s1=200.5, w_s2=199.0, ga=1.0, gt=2.0)
        tw.coast(3)
    return f"OK {steps}"


def test_pure_python_mode(pure_python_run):
    out, err = pure_python_run.communicate(timeout=300)
    assert pure_python_run.returncode == 0, err[-3000:]
    assert out.strip().startswith("OK"), out
    assert int(out.split()[-1]) > 10000


def test_numba_is_used_when_available():
    if not HAVE_NUMBA:
        pytest.skip("numba not installed / CTE_NO_NUMBA set")
    assert hasattr(K.imp_events, "py_func") and hasattr(K.imp_output, "py_func")
