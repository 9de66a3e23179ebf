"""The monitor's screen (rich renderables) from a MonitorState; no I/O."""
from __future__ import annotations

from rich.console import Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from estimator.monitor.state import SIGNALS, sparkline

STATE_STYLE = {"ok": "bold green", "init": "yellow", "degraded": "bold yellow", "fault": "bold red",
               "silent": "dim"}
UNITS = "N·m"


def render(st, source: str, quiet_for: float | None, ended: bool, history: float, width: int = 100):
    """The whole screen: header (source, estimator state, gear/phase, timeouts, errors, rates), one row
    per estimate with its validity and history, footer with the keys."""
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold")
    head.add_column()
    s = st.status
    state = s.get("state", "—")
    head.add_row("source", source + ("   [bold]end of log[/]" if ended else ""))
    if quiet_for is not None and quiet_for >= 1.0:
        head.add_row("bus", Text(f"quiet: no frame for {quiet_for:.1f} s", style="bold red"))
    head.add_row("estimator", Text.assemble((state, STATE_STYLE.get(state, "")),
                                            f"   variant {s.get('variant', '—')}"
                                            + (f"   DbcHash 0x{s['dbc_hash']:02X}  CalibrationHash 0x{s['cal_hash']:02X}"
                                               if s else "")
                                            + (f"   step {st.step}" if st.step is not None else "")))
    ga, gt = st.gear.get("gear_actual"), st.gear.get("gear_target")
    head.add_row("gear", f"actual {'—' if ga is None else ga}   target {'—' if gt is None else gt}   "
                         f"shift phase: {st.phase_text()}")
    to = st.timeouts()
    head.add_row("input timeouts", Text(", ".join(to), style="bold red") if to else Text("none", style="green"))
    c = st.counts
    head.add_row("errors", f"E2EErrorCount {s.get('e2e_errors', '—')} (estimator's inputs)   our frames: "
                           f"CRC {c['crc_errors']}, unpaired {c['unpaired']}, short {c['undecodable']}")
    r = st.rates()
    head.add_row("rates", f"estimates {r['estimates']:.0f}/s   status {r['status']:.0f}/s   "
                          f"inputs {r['inputs']:.0f}/s   all {r['all']:.0f}/s   "
                          f"(totals: {c['estimates']} estimates, {c['status']} status)")

    spark_w = max(10, min(60, width - 50))
    tab = Table(expand=False, box=None, padding=(0, 1))
    tab.add_column("signal", style="bold")
    tab.add_column(f"value ({UNITS})", justify="right")
    tab.add_column("valid")
    tab.add_column(f"last {history:g} s", no_wrap=True)
    tab.add_column("min … max", justify="right")
    for name, _sig in SIGNALS:
        tr = st.signals[name]
        vals = [v for _t, v, ok in tr.history if ok]
        rng = f"{min(vals):.0f} … {max(vals):.0f}" if vals else "—"
        val = "—" if tr.value is None else f"{tr.value:9.1f}"
        ok = Text("—") if tr.value is None else (Text("yes", style="green") if tr.valid else Text("no", style="red"))
        tab.add_row(name, val, ok, Text(sparkline(tr.history, spark_w, st.t_last, history), style="cyan"), rng)
    foot = Text("q quit   ·  '·' = invalid estimate", style="dim")
    return Group(Panel(head, title="estimator monitor", title_align="left"), tab, foot)
