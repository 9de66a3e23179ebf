"""`estimator fleet replay INPUTS... --out-dir DIR`: the subcommand (registered by estimator/cli.py)."""
from __future__ import annotations

import statistics
import sys


def add_parser(sub) -> None:
    from estimator.cli import _common

    f = sub.add_parser("fleet", help="replay many logs on Dask into one result table (extra `fleet`)")
    fsub = f.add_subparsers(dest="fleet_cmd", metavar="COMMAND")
    fsub.required = True
    r = fsub.add_parser("replay", help="replay logs, directories, globs or a manifest on a Dask cluster",
                        description="Each log is replayed exactly as `estimator replay LOG --out OUT` would "
                                    "(the same output bytes) on a Dask cluster; one row per log in "
                                    "DIR/fleet.parquet and DIR/fleet.csv. See docs/fleet-replay.md.")
    r.add_argument("inputs", nargs="*", metavar="INPUT",
                   help="log files, directories (recursive), globs, manifests (.csv/.json with a path column); "
                        "paths or fsspec URLs (file://, memory://, s3://, ...)")
    r.add_argument("--out-dir", required=True, metavar="DIR", help="table, figure and estimate logs (path or URL)")
    r.add_argument("--manifest", action="append", default=[], metavar="FILE",
                   help="CSV/JSON: path, car, variant, config, calibration, recording (+ any column) per log")
    r.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (default: a LocalCluster)")
    r.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default: one per core)")
    r.add_argument("--no-logs", action="store_true", help="only the table: no estimate log per input")
    r.add_argument("--rerun", action="store_true", help="replay every log again (default: resume)")
    r.add_argument("-c", "--channel", help="only frames of this channel (multi-channel logs)")
    r.add_argument("--group-by", metavar="COLUMN", help="the figure's groups (default: scenario, else car)")
    r.add_argument("--no-plot", action="store_true", help="no DIR/fleet.png")
    _common(r)


def cmd_fleet(a) -> int:
    from estimator.cli import CliError, _overrides
    from estimator.errors import EXIT_CONFIG, EXIT_LOG, EXIT_OK
    from estimator.fleet.run import FleetOptions, fleet_replay

    if a.workers is not None and a.workers < 1:
        raise CliError("--workers must be >= 1", EXIT_CONFIG)
    if a.workers and a.scheduler:
        print("estimator fleet replay: note: --workers waits for N workers of the --scheduler cluster",
              file=sys.stderr)
    if not a.inputs and not a.manifest:
        raise CliError("say which logs: INPUT... (files, directories, globs, manifests) or --manifest FILE",
                       EXIT_CONFIG)
    over = _overrides(a)
    over.pop("logging", None)
    over = {k: {kk: vv for kk, vv in v.items() if vv is not None} for k, v in over.items()}
    over = {k: v for k, v in over.items() if v}
    opts = FleetOptions(inputs=a.inputs, out_dir=a.out_dir, manifests=a.manifest, scheduler=a.scheduler,
                        workers=a.workers, write_logs=not a.no_logs, rerun=a.rerun, config=a.config or "",
                        calibration=a.calibration or "", overrides=over, channel=a.channel or "",
                        plot=not a.no_plot, group_by=a.group_by)
    res = fleet_replay(opts)
    print(summary(res))
    # every log has its row (the failed ones with their error); the exit code tells a script that some
    # failed, as `estimator replay` exits 3 for an unreadable log
    return EXIT_LOG if res.failed else EXIT_OK


def _span(s: float) -> str:
    return f"{s:.1f} s" if s < 60 else f"{s / 60:.1f} min" if s < 3600 else f"{s / 3600:.2f} h"


def _pct(x) -> str:
    return "-" if x is None else f"{x * 100:.1f} %"


def summary(res) -> str:
    rows = res.rows
    ok = [r for r in rows if r.get("status") == "ok"]
    covered = sum(r.get("duration_s") or 0.0 for r in ok)
    frames = sum(r.get("frames_in") or 0 for r in ok)
    speed = covered / res.wall_s if res.wall_s > 0 else 0.0
    lines = [f"estimator fleet replay: {len(rows)} logs ({res.replayed - res.failed} replayed, {res.resumed} "
             f"resumed, {res.failed} failed) on {res.workers} workers: {_span(covered)} of log, {frames:,} frames "
             f"in {res.wall_s:.1f} s wall = {speed:,.0f}x real time aggregate (+ {res.startup_s:.1f} s cluster start"
             + (f", worker warm-up {res.warmup_s:.2f} s)" if res.warmup_s is not None else ")")]
    vs = [r["valid_share"] for r in ok if r.get("valid_share") is not None]
    if vs:
        lines.append(f"  valid estimates per log: median {_pct(statistics.median(vs))}, min {_pct(min(vs))}; "
                     f"rejected input frames {sum(r.get('frames_rejected') or 0 for r in ok):,}, late "
                     f"{sum(r.get('late_frames') or 0 for r in ok):,}")
    acc = [r["T_c_nrmse_shift"] for r in ok if r.get("T_c_nrmse_shift") is not None]
    if acc:
        acc.sort()
        lines.append(f"  accuracy ({len(acc)} logs with truth): T_c NRMSE in shift windows median "
                     f"{_pct(statistics.median(acc))}, worst {_pct(acc[-1])}")
    notes = [r for r in ok if r.get("note")]
    if notes:
        lines.append(f"  {len(notes)} logs with a note, e.g. {notes[0]['path']}: {notes[0]['note']}")
    bad = [r for r in rows if r.get("status") != "ok"]
    for r in bad[:10]:
        lines.append(f"  failed: {r['path']}: {r['error']}")
    if len(bad) > 10:
        lines.append(f"  ... {len(bad) - 10} more failed (status/error columns of the table)")
    f = res.files
    lines.append(f"  table {f.get('table')} (+ {f.get('csv')})" + (f", estimate logs in {f['logs']}/" if "logs" in f
                                                                      else "")
                 + (f", figure {f['figure']}" if "figure" in f else ""))
    return "\n".join(lines)
