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

    def t0(self) -> float:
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


def measured_from_frames(fa, codec, smap, calibration) -> dict:
    """Speeds and gears the bus carried (FrameArrays of the input frames), through the signal map:
    {"omega_t" | "omega_o" | "omega_w" | "gear_actual" | "gear_target": (t, values)}."""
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
    out = {}
    if "omega_t" in raw:
        out["omega_t"] = raw["omega_t"]
    if "omega_out" in raw:
        t, v = raw["omega_out"]
        out["omega_o"] = (t, v / calibration.driveline.i_f)
    axle = ("v_w_fl", "v_w_fr") if calibration.vehicle.driven_axle == "front" else ("v_w_rl", "v_w_rr")
    wheels = [w for w in axle if w in raw] or [w for w in raw if w.startswith("v_w_")]
    if wheels:
        t = raw[wheels[0]][0]
        v = np.mean([np.interp(t, *raw[w]) for w in wheels], axis=0)
        out["omega_w"] = (t, v / calibration.driveline.r_w)
    for g in ("gear_actual", "gear_target"):
        if g in raw:
            out[g] = (raw[g][0], np.round(raw[g][1]))
    return out


def load_plot_data(setup, logs, truth_logs=None, channel=None, progress=None) -> PlotData:
    """Estimates, truth and bus measurements of `logs` (+ SimTruth of `truth_logs`). A log without our
    estimate frames but with inputs of the signal map is replayed first (the reference engine)."""
    from estimator.errors import LogError
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import EstimateCollector, TruthCollector, open_log

    def read(paths) -> FrameArrays:
        rows = []
        for p in paths:
            rows += [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in open_log(str(p), channel)]
        return FrameArrays(rows)

    def truth_of(fa):
        tc = TruthCollector(out_codec)
        for t, i, d in fa.rows:
            tc.feed_frame(t, i, d)
        return tc.arrays() if tc else None

    pipe = Pipeline.from_setup(setup)
    fa = read(logs)
    out_codec = pipe.out_codec
    ec = EstimateCollector(out_codec, pipe.tx_ids, (pipe.core.has_T_c, pipe.core.has_T_c12, pipe.core.has_T_o))
    for t, i, d in fa.rows:
        ec.feed_frame(t, i, d)
    est = ec.arrays()
    replayed = False
    if not len(est["t"]) and np.isin(fa.arbitration_id, list(pipe.inputs.input_ids)).any():
        from estimator.service.replay import run_replay

        res = run_replay([str(p) for p in logs], pipe, channel=channel)
        est, replayed = res.estimates, True
    truth = truth_of(fa)
    if truth_logs:
        truth = truth_of(read(truth_logs))
        if truth is None:            raise LogError(f"no SimTruth frames in {' '.join(map(str, truth_logs))} (--truth)")
    measured = measured_from_frames(fa, setup.codec, setup.signal_map, setup.calibration)
    if truth_logs and not measured:
        measured = measured_from_frames(read(truth_logs), setup.codec, setup.signal_map, setup.calibration)
    title = f"{', '.join(Path(str(p)).name for p in logs)} ({pipe.variant}{', replayed' if replayed else ''})"
    return PlotData(est if len(est["t"]) else None, truth, measured or None, title)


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

    with bar("plot: reading logs"):
        data = load_plot_data(setup, logs, truth_logs, channel)
    if data.est is None and data.truth is None and not data.measured:
        tx = setup.config.tx
        raise LogError(f"nothing to plot in {' '.join(map(str, logs))}: no estimate frames (IDs "
                       f"0x{tx.clutch_id:X}/0x{tx.output_id:X}), no input of the signal map "
                       f"{setup.signal_map.name}, no SimTruth frames")
    t_range = None if t_range == (None, None) else t_range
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
    est = data.est
    what = (f"{len(est['t'])} estimates ({np.mean(est['valid']) * 100:.1f} % valid)" if est is not None
            else "no estimates") + (", truth" if data.truth is not None else ", no truth")
    if wrote:
        where = ", ".join(map(str, wrote)) if len(wrote) < 4 else f"{len(wrote)} files in {out_dir}"
        print(f"estimator plot: {what} -> {where}", file=sys.stderr)
    return 0
