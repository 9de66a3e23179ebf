"""The fleet's distribution in one figure (extra `plot`; none without matplotlib):

- left: T_c NRMSE in the shift windows per group (logs with truth), else the valid share per group;
- right: the share of valid estimates per group.

Groups: the column `group_by` (a manifest column such as `scenario`, or `car`), default the manifest's
`scenario` (meta_scenario) if there is one, else `car`, else all logs as one group.
"""
from __future__ import annotations

import io


def _group_key(rows: list[dict], group_by: str | None) -> str | None:
    if group_by:
        return group_by if group_by in rows[0] else "meta_" + group_by
    if any(r.get("meta_scenario") for r in rows):
        return "meta_scenario"
    if any(r.get("car") for r in rows):
        return "car"
    return None


def fleet_figure(rows: list[dict], group_by: str | None = None) -> bytes | None:
    """PNG bytes, or None without matplotlib or without a replayed log."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    ok = [r for r in rows if r.get("status") == "ok" and r.get("estimates")]
    if not ok:
        return None
    key = _group_key(ok, group_by)
    groups: dict[str, list] = {}
    for r in ok:
        groups.setdefault(str(r.get(key) or "-") if key else "all logs", []).append(r)
    names = sorted(groups)
    truth = any(r.get("T_c_nrmse_shift") is not None for r in ok)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    label = key.removeprefix("meta_") if key else ""

    def box(ax, col, scale, title, ylabel):
        data = [[r[col] * scale for r in groups[n] if r.get(col) is not None] for n in names]
        keep = [i for i, d in enumerate(data) if d]
        if keep:
            ax.boxplot([data[i] for i in keep], tick_labels=[f"{names[i]}\n(n={len(data[i])})" for i in keep],
                       showmeans=True)
        ax.set_title(title)
        ax.set_ylabel(ylabel)
        ax.set_xlabel(label)
        ax.grid(True, axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=30 if len(keep) > 4 else 0)

    if truth:
        box(axes[0], "T_c_nrmse_shift", 100.0, "T_c NRMSE in shift windows (logs with truth)", "NRMSE %")
    else:
        box(axes[0], "T_c_mean", 1.0, "mean T_c over valid estimates", "N·m")
    box(axes[1], "valid_share", 100.0, "valid estimates", "%")
    fig.suptitle(f"fleet replay: {len(ok)} logs" + (f" by {label}" if label else ""))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()
