"""Reports of `estimator.evaluate.evaluate` metrics: terminal/markdown tables, JSON, figures.

API used by `estimator replay --report`, `estimator demo` and benchmarks/accuracy.py::

    format_table(metrics, title=None) -> str          # one scenario: signal x window
    write_json(metrics, path) -> Path                 # NaN -> null, sorted keys, trailing newline
    plot_figures(truth, est, out_dir, prefix="") -> list[Path]   # analogues of the paper's Figs. 2-8
    markdown_results(rows, window="shift", signals=...) -> str   # many runs (variant x profile x scenario)

matplotlib is imported lazily (Agg backend) only by `plot_figures` (estimator/plot.py draws); the rest is
the standard library and numpy.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Mapping, Sequence

__all__ = ["format_table", "write_json", "plot_figures", "markdown_results", "FIGURES", "pct"]

from estimator.plot import FIGURES  # noqa: E402 - (number, signal, title, unit, kind); matplotlib-free

_WINDOWS = ("all", "steady", "shift", "torque", "inertia")


def pct(x: float | None, digits: int = 2) -> str:
    """A ratio as a percentage string; '—' for missing."""
    return "—" if x is None or not math.isfinite(x) else f"{100.0 * x:.{digits}f}"


def _ms(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{1000.0 * x:.1f}"


def _num(x: float | None, digits: int = 1) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def format_table(metrics: Mapping, title: str | None = None,
                 windows: Sequence[str] = _WINDOWS) -> str:
    """Terminal table of one evaluation: per signal NRMSE % per window, max error and lag (shift)."""
    wins = [w for w in windows if w in metrics.get("windows", {})]
    head = ["signal", "scale"] + [f"NRMSE% {w}" for w in wins] + ["max err shift", "lag ms all",
                                                                   "lag ms shift"]
    rows = []
    for name, sig in metrics.get("signals", {}).items():
        w = sig["windows"]
        rows.append([name, _num(sig["scale"])] + [pct(w[x]["nrmse"]) for x in wins]
                    + [_num(w.get("shift", {}).get("max_err")),
                       _ms(w.get("all", {}).get("lag_s")), _ms(w.get("shift", {}).get("lag_s"))])
    widths = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
    lines = []
    if title:
        lines.append(title)
    lines.append("  ".join(h.rjust(widths[i]) if i else h.ljust(widths[i]) for i, h in enumerate(head)))
    lines.append("  ".join("-" * wd for wd in widths))
    for r in rows:
        lines.append("  ".join(str(c).rjust(widths[i]) if i else str(c).ljust(widths[i])
                               for i, c in enumerate(r)))
    wsum = metrics.get("windows", {})
    lines.append("windows: " + ", ".join(
        f"{w} {wsum[w]['duration_s']:.2f} s (valid {pct(wsum[w]['valid_fraction'], 1)} %)"
        for w in wins))
    return "\n".join(lines)


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return _clean(obj.item())
    return obj


def write_json(metrics: Mapping, path: str | Path) -> Path:
    """Write metrics (or any nest of them) as strict JSON (NaN/inf -> null)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(metrics), indent=1, sort_keys=True, allow_nan=False) + "\n")
    return path


def markdown_results(rows: Iterable[Mapping], window: str = "shift",
                     signals: Sequence[str] = ("T_c", "T_c1", "T_c2", "T_o"),
                     lag_signal: str = "T_c") -> str:
    """Markdown table of many runs. Each row: {"variant", "profile", "scenario", "metrics"}.

    Columns: NRMSE % of each signal in ``window`` and the lag (ms) of ``lag_signal`` there.
    """
    head = ["variant", "profile", "scenario"] + [f"{s} %" for s in signals] + [f"lag {lag_signal} ms",
                                                                                "valid %"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        m = r["metrics"]
        cells = [r["variant"], r["profile"], r["scenario"]]
        for s in signals:
            cells.append(pct(m["signals"].get(s, {}).get("windows", {}).get(window, {}).get("nrmse")))
        cells.append(_ms(m["signals"].get(lag_signal, {}).get("windows", {}).get(window, {})
                         .get("lag_s")))
        cells.append(pct(m.get("windows", {}).get(window, {}).get("valid_fraction"), 1))
        out.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(out)


def plot_figures(truth: Mapping | None, est: Mapping, out_dir: str | Path, prefix: str = "",
                 t_range: tuple[float, float] | None = None, dpi: int = 110, measured: Mapping | None = None,
                 fmt: str = "png") -> list[Path]:
    """Figures analogous to the paper's Figs. 2-8 + T_L (estimator/plot.py: the one set of figures),
    truth vs estimate, shift phases shaded with a legend, validity visible.

    Writes ``{prefix}fig{N}_{signal}.{fmt}`` for each signal the estimate has; returns the paths."""
    from estimator.plot import PlotData, write_figures

    return write_figures(PlotData(dict(est), None if truth is None else dict(truth),
                                  None if measured is None else dict(measured)),
                         out_dir, fmt=fmt, prefix=prefix, t_range=t_range, dpi=dpi)
