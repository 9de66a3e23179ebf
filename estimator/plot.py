"""Figures of the estimates: analogues of the paper's Figs. 2-8 plus the load torque T_L.

One set of figures for `estimator plot`, `estimator report`, `replay --report` and `estimator demo`:

    data = PlotData(est, truth=None, measured=None)        # arrays; see below
    paths = write_figures(data, out_dir, fmt="png")        # one file per figure: fig2_T_c.png ...
    fig = overview(data)                                   # every figure on one page (matplotlib Figure)
    data = load_plot_data(setup, logs, truth_logs=None)    # from logs of our frames (shell part)

`est`: the decoded estimate frames {"t", "valid", "T_c", "T_c1", "T_c2", "T_o", "T_L"} (what replay
collects). `truth`: the plant's {"t", "phase", "T_c", ...} (SimTruth frames, or the demo's plant, which
also has "omega_t", "omega_o", "omega_w"). `measured`: speeds and gears as the bus carried them
{"omega_t": (t, v), "omega_o": ..., "omega_w": ..., "gear_actual": ..., "gear_target": ...}.

Our frames carry torques only, so Figs. 3, 7, 8 (the paper's speed estimates) show the speed the
observers were fed (bus, through the signal map) against the plant's when it is known. Validity: valid
estimates solid, invalid ones thin grey with a grey strip along the time axis. Shift phases are shaded
with a legend: torque / inertia phase from the truth, else "shift" where the bus's target gear differs
from the actual gear. matplotlib (extra `plot`) is imported only when drawing (Agg unless --show).
"""
from __future__ import annotations

import gc
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# (figure number of the paper or "L", key, title, unit, kind); kind "torque": estimate vs truth,
# "speed": bus measurement (the observers' input) vs the plant's speed
FIGURES = (
    ("2", "T_c", "Lumped clutch torque T_c (eq. 14)", "N·m", "torque"),
    ("3", "omega_t", "Turbine speed ω_t", "rad/s", "speed"),
    ("4", "T_c1", "Clutch 1 torque T_c1 (eq. 16)", "N·m", "torque"),
    ("5", "T_c2", "Clutch 2 torque T_c2 (eq. 17)", "N·m", "torque"),
    ("6", "T_o", "Output shaft torque T_o (eq. 11)", "N·m", "torque"),
    ("7", "omega_o", "Output shaft speed ω_o (after the final drive)", "rad/s", "speed"),
    ("8", "omega_w", "Wheel speed ω_w", "rad/s", "speed"),
    ("L", "T_L", "Load torque T_L at the wheels (eq. 7 + brakes)", "N·m", "torque"),
)
PHASE_COLORS = {1: ("#f3d9a4", "torque phase"), 2: ("#c9def5", "inertia phase"),
                "shift": ("#dcdcdc", "shift (bus: target gear ≠ actual)")}
INVALID_COLOR = "#9a9a9a"
_EPOCH = 1e5     # stamps above this are wall-clock (a live recording): plotted from the first one


@dataclass
class PlotData:
    est: dict | None
    truth: dict | None = None
    measured: dict | None = None
    title: str = ""
    #: precomputed {"phase": {1: [(t0, t1)...], 2: [...]}, "invalid": [...]} where est/truth are bounded
    #: (decimated) series whose samples no longer give the spans (replay --report: estimator/envelope.py)
    spans: dict | None = None
    #: (estimates, valid ones) of the whole log where `est` is a bounded series (estimator plot)
    count: tuple | None = None
    #: the first stamp of the whole log where the series are a time window's (estimator plot --from/--to)
    start: float | None = None

    def t0(self) -> float:
        if self.start is not None:
            return self.start if self.start > _EPOCH else 0.0
        firsts = [a["t"][0] for a in (self.est, self.truth) if a is not None and len(a["t"])]
        firsts += [tv[0][0] for tv in (self.measured or {}).values() if len(tv[0])]
        t = min(firsts) if firsts else 0.0
        return t if t > _EPOCH else 0.0

    def has(self, key: str, kind: str) -> bool:
        """A figure needs the estimate (torques; an in-process run also has the observers' speeds) or,
        for a speed, the bus measurement; the truth alone is not a figure of the estimator."""
        if self.est is not None and key in self.est and len(self.est["t"]) > 0:
            return True
        return kind == "speed" and self.measured is not None and key in self.measured and \
            len(self.measured[key][0]) > 0


# ------------------------------------------------------------------------------------------ pieces
def spans(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of the runs of True in `on` (sampled at `t`; a run ends at its next sample)."""
    on = np.asarray(on, dtype=bool)
    if not on.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        out.append((float(t[a]), float(t[b] if b < len(t) else t[b - 1])))
    return out


def shift_spans(data: PlotData) -> dict:
    """{phase key: [(t0, t1), ...]} from the truth's phase, else from the bus's gear signals."""
    if data.spans is not None and "phase" in data.spans:
        return data.spans["phase"]
    if data.truth is not None and "phase" in data.truth and len(data.truth["t"]):
        t, ph = np.asarray(data.truth["t"], float), np.asarray(data.truth["phase"])
        return {p: spans(t, ph == p) for p in (1, 2)}
    m = data.measured or {}
    if "gear_actual" in m and "gear_target" in m and len(m["gear_actual"][0]) and len(m["gear_target"][0]):
        ta, ga = m["gear_actual"]
        tt, gt = m["gear_target"]
        # the target gear sampled at the actual gear's instants (both are sample-and-hold signals)
        idx = np.clip(np.searchsorted(tt, ta, side="right") - 1, 0, len(tt) - 1)
        return {"shift": spans(np.asarray(ta, float), np.asarray(gt)[idx] != np.asarray(ga))}
    return {}


def _bands(ax, sp, t0: float, y: tuple[float, float], **kw) -> None:
    """Vertical bands over the time spans `sp` from y[0] to y[1] (axes fraction) as one collection (as
    axvspan draws them, but one artist for thousands of shifts: a 2-hour log's figures stay small)."""
    if sp:
        ax.broken_barh([(a - t0, b - a) for a, b in sp], (y[0], y[1] - y[0]), transform=ax.get_xaxis_transform(),
                       **kw)


def _draw(ax, data: PlotData, key: str, kind: str, unit: str, t0: float, t_range, phases: dict) -> list:
    """One figure's content on `ax`; returns the legend handles drawn."""
    from matplotlib.patches import Patch

    lo, hi = t_range if t_range else (None, None)

    def sel(t):
        t = np.asarray(t, float)
        m = np.ones(t.shape, bool)
        if lo is not None:
            m &= t >= lo
        if hi is not None:
            m &= t <= hi
        return m

    handles = []
    for ph, sp in phases.items():
        color, label = PHASE_COLORS[ph]
        _bands(ax, [(a, b) for a, b in sp if (hi is None or a <= hi) and (lo is None or b >= lo)], t0,
               (0, 1), color=color, lw=0, zorder=0)
        if sp:
            handles.append(Patch(color=color, label=label))
    if data.truth is not None and key in data.truth:
        t = np.asarray(data.truth["t"], float)
        s = sel(t)
        (h,) = ax.plot(t[s] - t0, np.asarray(data.truth[key], float)[s], "k-", lw=1.1, zorder=3,
                       label="actual (plant)")
        handles.append(h)
    if data.est is not None and key in data.est and len(data.est["t"]):
        te = np.asarray(data.est["t"], float)
        x = np.asarray(data.est[key], float)
        valid = np.asarray(data.est.get("valid", np.ones(te.shape, bool)), bool)
        s = sel(te)
        if (~valid & s).any():
            (hi_,) = ax.step(te[s] - t0, np.where(valid, np.nan, x)[s], where="post", color=INVALID_COLOR,
                             lw=0.7, label="estimate, invalid")
            handles.append(hi_)
            inv = data.spans["invalid"] if data.spans is not None and "invalid" in data.spans else spans(te, ~valid)
            _bands(ax, inv, t0, (0, 0.025), color=INVALID_COLOR, lw=0, zorder=1)
        (hv,) = ax.step(te[s] - t0, np.where(valid, x, np.nan)[s], "r--", where="post", lw=1.0,
                        label="estimate")
        handles.append(hv)
    if kind == "speed" and data.measured is not None and key in data.measured:
        tm, vm = data.measured[key]
        tm = np.asarray(tm, float)
        s = sel(tm)
        (h,) = ax.step(tm[s] - t0, np.asarray(vm, float)[s], "b-", where="post", lw=0.8, alpha=0.8,
                       label="measured (bus: the observers' input)")
        handles.append(h)
    ax.set_ylabel(unit)
    ax.grid(alpha=0.3)
    return handles


def _xlabel(t0: float) -> str:
    if not t0:
        return "time (s)"
    from datetime import datetime, timezone

    return f"time (s from {datetime.fromtimestamp(t0, timezone.utc):%Y-%m-%d %H:%M:%S} UTC)"


def _pyplot(show: bool = False):
    import matplotlib

    if not show:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def available(data: PlotData) -> list[tuple]:
    """The FIGURES that `data` has something to draw for."""
    return [f for f in FIGURES if data.has(f[1], f[4])]


def write_figures(data: PlotData, out_dir, fmt: str = "png", prefix: str = "", t_range=None,
                  dpi: int = 110) -> list[Path]:
    """One file per figure, ``{prefix}fig{N}_{key}.{fmt}`` in `out_dir`; returns the paths."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = data.t0()
    phases = shift_spans(data)
    paths = []
    for num, key, title, unit, kind in available(data):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        handles = _draw(ax, data, key, kind, unit, t0, t_range, phases)
        ax.set_title(f"Fig. {num} analogue: {title}" if num != "L" else title)
        ax.set_xlabel(_xlabel(t0))
        ax.legend(handles=handles, loc="best", fontsize=7)
        fig.tight_layout()
        p = out_dir / f"{prefix}fig{num}_{key}.{fmt}"
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        gc.collect()        # a closed figure is a cycle: freed now, not ~10 MB a figure later (replay --report)
        paths.append(p)
    return paths


def overview(data: PlotData, t_range=None, show: bool = False):
    """Every available figure on one page (2 columns, shared time axis, one legend); a Figure."""
    plt = _pyplot(show)
    figs = available(data)
    if not figs:
        raise ValueError("nothing to plot")
    rows = (len(figs) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(13, 2.3 * rows + 0.9), sharex=True, squeeze=False)
    t0 = data.t0()
    phases = shift_spans(data)
    legend: dict = {}
    for ax, (num, key, title, unit, kind) in zip(axes.flat, figs):
        for h in _draw(ax, data, key, kind, unit, t0, t_range, phases):
            legend.setdefault(h.get_label(), h)
        ax.set_title(f"Fig. {num}: {title}" if num != "L" else title, fontsize=9)
    for ax in axes.flat[len(figs):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(_xlabel(t0))
    if len(figs) % 2:
        axes[-2][1].xaxis.set_tick_params(labelbottom=True)
        axes[-2][1].set_xlabel(_xlabel(t0))
    top = 1 - 0.55 / fig.get_figheight()           # room for the title and one legend row above the axes
    if data.title:
        fig.suptitle(data.title, y=0.998, fontsize=10, va="top")
    fig.legend(handles=list(legend.values()), loc="upper center", bbox_to_anchor=(0.5, top + 0.3 / fig.get_figheight()),
               ncol=min(7, len(legend)), fontsize=8, frameon=False)
    fig.tight_layout()
    fig.subplots_adjust(top=top - 0.3 / fig.get_figheight())
    return fig


# ------------------------------------------------------------------------------------- from logs
class FrameArrays:
    """The frames of a log as arrays (timestamp, arbitration_id, length, data (n, 64)) and as rows."""

    def __init__(self, rows: list):
        self.rows = rows
        n = len(rows)
        self.timestamp = np.array([r[0] for r in rows], dtype=float)
        self.arbitration_id = np.array([r[1] for r in rows], dtype=np.int64)
        self.length = np.array([len(r[2]) for r in rows], dtype=np.int64)
        self.data = np.zeros((n, 64), dtype=np.uint8)
        for j, r in enumerate(rows):
            self.data[j, :len(r[2])] = np.frombuffer(r[2], dtype=np.uint8)


def _bus_signals(fa, codec, smap) -> dict:
    """{measurement: (t, values)} of the speeds and gears of the signal map in FrameArrays `fa`."""
    aid = np.asarray(fa.arbitration_id, np.int64)
    ts = np.asarray(fa.timestamp, float)
    length = np.asarray(fa.length, np.int64)
    raw: dict = {}
    for m in smap.mappings.values():
        if m.measurement not in ("omega_t", "omega_out", "gear_actual", "gear_target") and \
                not m.measurement.startswith("v_w_"):
            continue
        try:
            spec = codec.message(m.message)
        except (KeyError, ValueError):
            continue
        rows = np.flatnonzero((aid == spec.frame_id) & (length >= spec.length))
        if not len(rows):
            continue
        try:
            v = np.asarray(codec.decode_many(m.message, np.asarray(fa.data)[rows, :spec.length])[m.signal], float)
        except (KeyError, ValueError):
            continue
        v = m.factor * v + m.offset
        ok = np.isfinite(v)
        if m.invalid:
            ok &= ~np.isin(np.round(v, 6), list(m.invalid))
        raw[m.measurement] = (ts[rows][ok], v[ok])
    return raw


def _axle_wheels(raw, calibration) -> list:
    """The wheel speeds averaged into ω_w: the driven axle's, else every wheel the bus gives."""
    axle = ("v_w_fl", "v_w_fr") if calibration.vehicle.driven_axle == "front" else ("v_w_rl", "v_w_rr")
    return [w for w in axle if w in raw] or [w for w in raw if w.startswith("v_w_")]


def measured_from_frames(fa, codec, smap, calibration) -> dict:
    """Speeds and gears the bus carried (FrameArrays of the input frames), through the signal map:
    {"omega_t" | "omega_o" | "omega_w" | "gear_actual" | "gear_target": (t, values)}."""
    raw = _bus_signals(fa, codec, smap)
    out = {}
    if "omega_t" in raw:
        out["omega_t"] = raw["omega_t"]
    if "omega_out" in raw:
        t, v = raw["omega_out"]
        out["omega_o"] = (t, v / calibration.driveline.i_f)
    wheels = _axle_wheels(raw, calibration)
    if wheels:
        t = raw[wheels[0]][0]
        v = np.mean([np.interp(t, *raw[w]) for w in wheels], axis=0)
        out["omega_w"] = (t, v / calibration.driveline.r_w)
    for g in ("gear_actual", "gear_target"):
        if g in raw:
            out[g] = (raw[g][0], np.round(raw[g][1]))
    return out


def _cat(a, b):
    return (np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]])) if a is not None else b


class MeasuredStream:
    """measured_from_frames over a log chunk by chunk, into bounded series: each speed a min/max envelope
    (estimator/envelope.py), the gears only as the shift spans they give (target ≠ actual). The same samples
    as the whole-log form: ω_w on the first wheel's instants, each waiting for every other wheel's sample
    after it (np.interp over the samples bracketing it); each actual-gear instant takes the latest target
    at or before it (one that comes first: the first target). The wheels averaged are those seen so far."""

    def __init__(self, codec, smap, calibration, keep=None):
        from estimator.envelope import Envelope, Spans

        self.codec, self.smap, self.cal = codec, smap, calibration
        self.keep = keep                              # t -> mask of the samples to draw (a time window)
        self.env = {k: Envelope(("v",)) for k in ("omega_t", "omega_o", "omega_w")}
        self.n = dict.fromkeys(self.env, 0)
        self.wheels: dict = {}                        # wheel -> (t, v) still needed
        self.gear: dict = {}                          # gear_actual pending, gear_target's latest
        self.shift = Spans()

    def _add(self, key, t, v) -> None:
        if self.keep is not None:
            m = self.keep(t)
            t, v = t[m], v[m]
        self.env[key].add(t, {"v": v})
        self.n[key] += int(t.size)

    def add(self, fa, final: bool = False) -> None:
        raw = _bus_signals(fa, self.codec, self.smap) if fa is not None else {}
        dl = self.cal.driveline
        if "omega_t" in raw:
            self._add("omega_t", *raw["omega_t"])
        if "omega_out" in raw:
            t, v = raw["omega_out"]
            self._add("omega_o", t, v / dl.i_f)
        for w, tv in raw.items():
            if w.startswith("v_w_"):
                self.wheels[w] = _cat(self.wheels.get(w), tv)
        self._omega_w(final)
        for g in ("gear_actual", "gear_target"):
            if g in raw:
                self.gear[g] = _cat(self.gear.get(g), (raw[g][0], np.round(raw[g][1])))
        self._gears(final)

    def _omega_w(self, final: bool) -> None:
        wheels = _axle_wheels(self.wheels, self.cal)
        if not wheels:
            return
        t = self.wheels[wheels[0]][0]
        k = t.size if final else int(np.searchsorted(t, min(self.wheels[w][0][-1] for w in wheels), side="right"))
        if k:
            tk = t[:k]
            v = np.mean([np.interp(tk, *self.wheels[w]) for w in wheels], axis=0)
            self._add("omega_w", tk, v / self.cal.driveline.r_w)
        t_next = t[k] if k < t.size else np.inf
        for w in list(self.wheels):
            tw, vw = self.wheels[w]
            if w == wheels[0]:
                self.wheels[w] = (tw[k:], vw[k:])
            elif w not in wheels:
                del self.wheels[w]
            else:               # keep the sample before the next instant and the later ones
                j = max(int(np.searchsorted(tw, t_next, side="right")) - 1, 0)
                self.wheels[w] = (tw[j:], vw[j:])

    def _gears(self, final: bool) -> None:
        if "gear_actual" not in self.gear or "gear_target" not in self.gear:
            return
        (ta, ga), (tt, gt) = self.gear["gear_actual"], self.gear["gear_target"]
        # instants a target of the same stamp may still follow wait for the next chunk
        k = ta.size if final else int(np.searchsorted(ta, tt[-1], side="left"))
        if k:
            idx = np.clip(np.searchsorted(tt, ta[:k], side="right") - 1, 0, len(tt) - 1)
            self.shift.add(ta[:k], gt[idx] != ga[:k])
        self.gear["gear_actual"] = (ta[k:], ga[k:])
        j = max(int(np.searchsorted(tt, ta[k] if k < ta.size else np.inf, side="right")) - 1, 0)
        self.gear["gear_target"] = (tt[j:], gt[j:])

    def finish(self) -> dict:
        """{"omega_t" | "omega_o" | "omega_w": (t, v)} of the envelopes (the speeds the bus carried)."""
        self.add(None, final=True)
        out = {}
        for k, env in self.env.items():
            if self.n[k]:
                s = env.series()
                out[k] = (s["t"], s["v"])
        return out

    def spans(self) -> dict:
        """{"shift": [(t0, t1), ...]} where the bus's target gear differs from the actual one (none: {})."""
        return {"shift": self.shift.spans()} if self.shift.t_last is not None else {}


#: frames read and handed on at a time: `estimator plot` streams its logs (bounded memory, issue 12)
CHUNK = 1 << 14


def _chunks(paths, channel):
    """The frames of `paths` as FrameArrays of at most CHUNK frames."""
    from estimator.service.replay import open_log

    rows = []
    for p in paths:
        for m in open_log(str(p), channel):
            rows.append((m.timestamp, m.arbitration_id, bytes(m.data)))
            if len(rows) >= CHUNK:
                yield FrameArrays(rows)
                rows = []
    if rows:
        yield FrameArrays(rows)


class _Window:
    """The samples a time window draws (all without one); the truth a little beyond its edges, so that
    its interpolation at the edges is the whole log's."""

    def __init__(self, t_range, pad: float = 0.0):
        self.lo, self.hi = t_range if t_range else (None, None)
        self.pad = pad

    def __call__(self, t):
        t = np.asarray(t, float)
        m = np.ones(t.shape, bool)
        if self.lo is not None:
            m &= t >= self.lo - self.pad
        if self.hi is not None:
            m &= t <= self.hi + self.pad
        return m

    @property
    def all(self) -> bool:
        return self.lo is None and self.hi is None


def load_plot_data(setup, logs, truth_logs=None, channel=None, progress=None, t_range=None) -> PlotData:
    """Estimates, truth and bus measurements of `logs` (+ SimTruth of `truth_logs`), read in chunks into
    bounded series (min/max envelopes of at most 2 x 2048 bins a series and the spans of the shift phases
    and of the invalid estimates: estimator/envelope.py, the figures' series of `replay --report`), so that
    the memory does not grow with the log. A log without our estimate frames but with inputs of the signal
    map is replayed first (a second pass). `t_range` (lo, hi): only the samples of that window are drawn,
    at full resolution there. `PlotData.count` = (estimates, valid ones)."""
    from estimator.errors import LogError
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import EstimateCollector, TruthCollector, run_replay
    from estimator.service.report_stream import ReportCollector

    window, near = _Window(t_range), _Window(t_range, pad=1.0)
    pipe = Pipeline.from_setup(setup)
    out_codec = pipe.out_codec
    truth = TruthCollector(out_codec)
    rc = ReportCollector(truth, metrics=False)
    count = [0, 0]
    first = []

    def row(r) -> None:
        if not count[0]:
            first.append(r[0])
        count[0] += 1
        count[1] += bool(r[2])
        if window.all or window(r[0]):
            rc.row(r)

    def estimates() -> EstimateCollector:
        return EstimateCollector(out_codec, pipe.tx_ids, (pipe.core.has_T_c, pipe.core.has_T_c12, pipe.core.has_T_o),
                                 sink=row, keep=False)

    def feed(fa, est, tc) -> None:
        keep = near(fa.timestamp) if not near.all else None
        for j, (t, i, d) in enumerate(fa.rows):
            if est is not None:
                est.feed_frame(t, i, d)
            if tc is not None and (keep is None or keep[j]):
                tc.feed_frame(t, i, d)
        rc.block()

    ec = estimates()
    measured = MeasuredStream(setup.codec, setup.signal_map, setup.calibration, None if window.all else window)
    input_ids = list(pipe.inputs.input_ids)
    has_inputs = False
    for fa in _chunks(logs, channel):
        if not first:
            first.append(float(fa.timestamp[0]))
        feed(fa, ec, None if truth_logs else truth)
        measured.add(fa)
        has_inputs = has_inputs or bool(np.isin(fa.arbitration_id, input_ids).any())
    replayed = False
    if not ec.n and has_inputs:
        ec = estimates()

        def frames(block) -> None:
            for t_us, aid, _ext, data in block:
                ec.feed_frame(t_us / 1e6, aid, data)
            rc.block()

        run_replay([str(p) for p in logs], pipe, channel=channel, collect=False, sink=frames)
        replayed = True
    speeds, gear_spans = measured.finish(), measured.spans()
    if truth_logs:
        also = MeasuredStream(setup.codec, setup.signal_map, setup.calibration, None if window.all else window)
        for fa in _chunks(truth_logs, channel):
            feed(fa, None, truth)
            if not speeds:
                also.add(fa)
        if not rc.has_truth:
            raise LogError(f"no SimTruth frames in {' '.join(map(str, truth_logs))} (--truth)")
        if not speeds:
            speeds, gear_spans = also.finish(), also.spans()
    rc.finish()
    data = rc.plot_data()
    est = data.est if ec.n and len(data.est["t"]) else None
    tr = data.truth if rc.has_truth else None
    spans = {"invalid": data.spans["invalid"]}
    if tr is not None:
        spans["phase"] = data.spans["phase"]
    elif gear_spans:
        spans["phase"] = gear_spans
    title = f"{', '.join(Path(str(p)).name for p in logs)} ({pipe.variant}{', replayed' if replayed else ''})"
    return PlotData(est, tr, speeds or None, title, spans=spans, count=tuple(count),
                    start=None if window.all or not first else min(first))


def _s(t, none: str) -> str:
    return none if t is None else f"{t:g} s"


def plot_command(setup, logs, *, truth_logs=None, out=None, out_dir=None, fmt="png", show=False,
                 t_range=(None, None), channel=None) -> int:
    """`estimator plot`: figures of `logs` to --out FILE (one page), --out-dir DIR (one file each), a window."""
    import sys

    from estimator.errors import LogError, UsageError

    if out:
        sfx = Path(out).suffix.lower().lstrip(".")
        if sfx not in ("png", "svg", "pdf"):
            raise UsageError(f"--out {out}: the figure format comes from the extension: .png, .svg or .pdf")
        if not Path(out).resolve().parent.is_dir():
            raise LogError(f"cannot write {out}: no such directory {Path(out).resolve().parent}")
    if out_dir and Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise LogError(f"cannot write figures to {out_dir}: not a directory")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UsageError("estimator plot needs matplotlib: pip install 'clutch-torque-estimator[plot]'") from None
    from estimator.progress import bar

    t_range = None if t_range == (None, None) else t_range
    with bar("plot: reading logs"):
        data = load_plot_data(setup, logs, truth_logs, channel, t_range=t_range)
    if t_range and data.count[0] + (data.truth is not None) + bool(data.measured) and not available(data):
        lo, hi = _s(t_range[0], "the start"), _s(t_range[1], "the end")
        raise LogError(f"nothing to plot in {' '.join(map(str, logs))} between {lo} and {hi} (--from/--to)")
    if data.est is None and data.truth is None and not data.measured:
        tx = setup.config.tx
        raise LogError(f"nothing to plot in {' '.join(map(str, logs))}: no estimate frames (IDs "
                       f"0x{tx.clutch_id:X}/0x{tx.output_id:X}), no input of the signal map "
                       f"{setup.signal_map.name}, no SimTruth frames")
    wrote = []
    if out_dir:
        wrote += write_figures(data, out_dir, fmt=fmt, t_range=t_range)
    if out or show:
        fig = overview(data, t_range=t_range, show=show)
        if out:
            fig.savefig(out, dpi=90)
            wrote.append(Path(out))
        if show:
            import matplotlib.pyplot as plt

            plt.show()
    n, n_valid = data.count
    what = (f"{n} estimates ({n_valid / n * 100:.1f} % valid)" if data.est is not None
            else "no estimates") + (", truth" if data.truth is not None else ", no truth")
    if wrote:
        where = ", ".join(map(str, wrote)) if len(wrote) < 4 else f"{len(wrote)} files in {out_dir}"
        print(f"estimator plot: {what} -> {where}", file=sys.stderr)
    return 0
