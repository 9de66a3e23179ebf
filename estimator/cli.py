"""`estimator` command: run | monitor | replay | fleet | plot | report | demo | check-config.

Exit codes: 0 ok; 1 unexpected internal error (one line, `--debug` for the traceback); 2 bad usage,
config, DBC, signal map or calibration; 3 unreadable input log (or unwritable output); 4 CAN bus cannot
be opened; 130 interrupted (Ctrl-C). Every error is one line on stderr: `estimator: error: ...`.

Bus flags are python-can's own (`-i/--interface -c/--channel -b/--bitrate --fd --data-bitrate --timing
--bus-kwargs`, `can.cli.add_bus_arguments`); without them the config's [bus], then python-can's
configuration (estimator/canconfig.py). `--log-level` / `--debug` are accepted before or after the
subcommand. `-` is stdin for `replay`'s LOG and stdout for `--out`.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path


from estimator.errors import (EXIT_BUS, EXIT_CONFIG, EXIT_INTERNAL, EXIT_LOG, EXIT_OK,  # noqa: F401
                              EstimatorError)

log = logging.getLogger("estimator")


class CliError(EstimatorError):
    """A one-line error of a command, with its exit code."""

    def __init__(self, message: str, code: int = EXIT_CONFIG):
        super().__init__(message, code=code)

    @property
    def code(self) -> int:
        return self.exit_code


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("clutch-torque-estimator")
    except PackageNotFoundError:   # pragma: no cover - a source tree without an install
        return "unknown"


class _VersionAction(argparse.Action):
    """--version, looked up only when asked for (importlib.metadata costs ~0.1 s of every start-up)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog} {_version()}")
        parser.exit()


def _setup_logging(level: str) -> None:
    # under systemd (journald adds its own timestamps) log without one
    fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("JOURNAL_STREAM") else \
        "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=level.upper(), stream=sys.stderr, format=fmt)
    logging.getLogger("can").setLevel(logging.WARNING)


def _global(p: argparse.ArgumentParser, top: bool = False) -> None:
    """--log-level / --debug on the main parser and (SUPPRESS: a value given before is kept) after
    every subcommand."""
    d = None if top else argparse.SUPPRESS
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=d,
                   help="stderr log level")
    p.add_argument("--debug", action="store_true", default=False if top else argparse.SUPPRESS,
                   help="tracebacks on internal errors")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="service config TOML (merged over the default)")
    p.add_argument("--calibration", metavar="FILE", help="calibration TOML (default: packaged)")
    p.add_argument("--variant", choices=("paper", "improved", "kalman"), help="observer variant")
    p.add_argument("--no-e2e", action="store_true", help="skip CRC/alive-counter checks")
    _dbc_map(p)
    p.add_argument("--mode", choices=("period", "every_input"), help="estimate send mode")
    p.add_argument("--period", type=float, metavar="S", help="estimate period in s (0.001 .. 1)")
    _global(p)


def _secoc_args(p: argparse.ArgumentParser, what: str, required: bool = False) -> None:
    p.add_argument("--secoc-key", metavar="FILE", required=required, help=what)
    p.add_argument("--secoc-fv-start", type=int, default=1, metavar="N",
                   help="first freshness value (default 1; the daemon logs its own at start)")


def _dbc_map(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dbc", metavar="FILE|NAME",
                   help="input DBC: a file or a packaged name (opendbc/hyundai_2015_ccan.dbc); default: the "
                        "signal map's")
    p.add_argument("--signal-map", metavar="FILE|NAME", help="signal map TOML or packaged map name")


def _bus(p: argparse.ArgumentParser) -> None:
    import can.cli

    can.cli.add_bus_arguments(p, group_title="bus arguments (python-can's; default: --config [bus], "
                                             "then python-can's configuration)")
    for act in p._actions:      # an unknown interface: our one-line error (exit 4), not argparse's list
        if act.dest == "interface":
            act.choices, act.metavar = None, "INTERFACE"
            act.help = "python-can interface (socketcan, virtual, pcan, kvaser, vector, ...)"


def _out_dir(p: argparse.ArgumentParser, default: str, what: str) -> None:
    p.add_argument("--out-dir", default=None, metavar="DIR", help=f"{what} (default {default})")
    p.add_argument("--out", dest="out_dir_old", default=None, metavar="DIR", help=argparse.SUPPRESS)
    p.set_defaults(out_dir_default=default)


def _resolve_out_dir(a, cmd: str) -> str:
    if a.out_dir_old is not None:
        print(f"estimator {cmd}: note: --out DIR is deprecated here, use --out-dir DIR (--out is a file "
              "everywhere else)", file=sys.stderr)
        if a.out_dir is None:
            return a.out_dir_old
    return a.out_dir or a.out_dir_default


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command` (the one being run) the python-can bus arguments are only
    added where that command takes them (importing python-can costs ~0.3 s of a replay's start-up), and
    the fleet subcommand only when it is the one."""
    ap = argparse.ArgumentParser(prog="estimator", description="Clutch/output-shaft torque estimator "
                                 "for CAN buses (UIO + SMO after Han, Choi & Oh).")
    ap.add_argument("--version", action=_VersionAction, help="show the version and exit")
    _global(ap, top=True)
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("run", help="the daemon: estimate live on a CAN bus")
    if command in (None, "run"):
        _bus(r)
    r.add_argument("--tx-channel", help="separate channel to transmit on")
    r.add_argument("--listen-only", action="store_true", help="never transmit")
    r.add_argument("--record", metavar="FILE", help="record inputs + estimates to this candump log")
    r.add_argument("--metrics-port", type=int, help="enable the Prometheus endpoint on this port")
    _common(r)

    m = sub.add_parser("monitor", help="live terminal view of the estimates on a bus (or a log played back)")
    if command in (None, "monitor"):
        _bus(m)
    m.add_argument("--log", nargs="+", metavar="LOG", help="play these logs instead of listening to a bus")
    m.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="--log: X times real time (default 1; 0 = as fast as possible)")
    m.add_argument("--history", type=float, default=10.0, metavar="S", help="seconds of history per signal")
    m.add_argument("--config", metavar="FILE", help="config TOML: our IDs, DBCs and signal map (as for run)")
    _dbc_map(m)
    _global(m)

    p = sub.add_parser("replay", help="estimate from log files (candump, asc, blf, trc, csv, mf4)")
    p.add_argument("logs", nargs="+", metavar="LOG", help="log files; - = candump lines on stdin")
    p.add_argument("--out", metavar="OUT.log", help="candump log of the estimate + status frames (- = stdout)")
    p.add_argument("--csv", metavar="OUT.csv", help="CSV of the decoded estimates")
    p.add_argument("-c", "--channel", help="only frames of this channel (multi-channel logs)")
    p.add_argument("--report", metavar="DIR", help="accuracy report (needs SimTruth frames in the log)")
    p.add_argument("--engine", choices=("auto", "python", "compiled"), default=None,
                   help=argparse.SUPPRESS)   # accepted for old scripts: there is one engine now
    _secoc_args(p, "authenticate the output frames (SecOC, extra `secoc`) with the 128-bit key in FILE")
    _common(p)

    v = sub.add_parser("verify", help="check the SecOC authentication of our frames in a log")
    v.add_argument("logs", nargs="+", metavar="LOG")
    v.add_argument("-c", "--channel", help="only frames of this channel")
    _secoc_args(v, "the 128-bit key in FILE (16 bytes or 32 hex digits)", required=True)
    v.add_argument("--config", metavar="FILE", help="service config TOML: our IDs ([tx], secoc.auth_id)")
    _global(v)

    pl = sub.add_parser("plot", help="figures of an estimate log (Figs. 2-8 of the paper; truth optional)")
    pl.add_argument("logs", nargs="+", metavar="LOG",
                    help="logs with our estimate frames (replay --out, run --record); a log with only inputs "
                         "is replayed first")
    pl.add_argument("--truth", nargs="+", metavar="LOG", help="logs with SimTruth frames (vehicle-sim --log)")
    pl.add_argument("--out", metavar="FILE", help="one page of every figure: .png, .svg or .pdf")
    pl.add_argument("--out-dir", metavar="DIR", help="one file per figure (fig2_T_c.png ...)")
    pl.add_argument("--format", choices=("png", "svg", "pdf"), default="png", help="--out-dir file format")
    pl.add_argument("--show", action="store_true", help="open an interactive window")
    pl.add_argument("--from", dest="t_from", type=float, metavar="S", help="start time (s of log)")
    pl.add_argument("--to", dest="t_to", type=float, metavar="S", help="end time (s of log)")
    pl.add_argument("-c", "--channel", help="only frames of this channel")
    _common(pl)

    d = sub.add_parser("demo", help="sim + estimator on an in-process virtual bus; accuracy + plots")
    d.add_argument("--scenario", default=None, help="vehicle_sim scenario (default: the demo's)")
    d.add_argument("--duration", type=float, default=None, metavar="S")
    d.add_argument("--profile", choices=("production", "paper"), default="production")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--variant", choices=("paper", "improved", "kalman"), default="improved")
    _out_dir(d, "out/demo", "plots + metrics")
    d.add_argument("--no-plots", action="store_true")
    d.add_argument("--speed", type=float, default=0.0, metavar="X",
                   help="pace the sim at X times real time (0 = as fast as the estimator keeps up)")
    _global(d)

    rp = sub.add_parser("report", help="accuracy report of a log with SimTruth frames (vehicle-sim --log)")
    rp.add_argument("logs", nargs="+", metavar="LOG")
    _out_dir(rp, "out/report", "metrics.json + figures")
    rp.add_argument("-c", "--channel", help="only frames of this channel")
    rp.add_argument("--no-plots", action="store_true")
    _common(rp)

    if command in (None, "fleet"):      # (its module imports statistics etc.: only where it may run)
        from estimator.fleet.cli import add_parser as add_fleet

        add_fleet(sub)

    c = sub.add_parser("check-config", help="validate config, DBC, signal map and calibration")
    c.add_argument("file", nargs="?", metavar="FILE", help="config TOML (default: the packaged one)")
    c.add_argument("--calibration", metavar="FILE")
    _dbc_map(c)
    _global(c)
    return ap


def _overrides(a) -> dict:
    o: dict = {"files": {"dbc": getattr(a, "dbc", None), "signal_map": getattr(a, "signal_map", None)},
               "estimator": {"variant": getattr(a, "variant", None)},
               "tx": {"mode": getattr(a, "mode", None), "period": getattr(a, "period", None)}}
    if getattr(a, "no_e2e", False):
        o["estimator"]["e2e"] = False
    if a.cmd in ("run", "monitor"):
        from estimator.canconfig import bus_overrides

        o["bus"] = bus_overrides(a)
    if a.cmd == "run":
        o["bus"].update({"tx_channel": a.tx_channel, "listen_only": True if a.listen_only else None})
        if a.record:
            o["recording"] = {"enabled": True, "path": str(Path(a.record).resolve()), "max_bytes": 0}
        if a.metrics_port is not None:
            o["metrics"] = {"enabled": True, "port": a.metrics_port}
    if a.log_level:
        o["logging"] = {"level": a.log_level}
    return o


def _load(a):
    from estimator.service.setup import SetupError, load_setup

    try:
        return load_setup(a.config, _overrides(a), getattr(a, "calibration", None))
    except SetupError as e:
        raise CliError(str(e), EXIT_CONFIG) from None


def _bus_config(config, command: str):
    from estimator.canconfig import require_bus, with_python_can_fallback

    config = with_python_can_fallback(config)
    require_bus(config, command)
    return config


# ----------------------------------------------------------------------------------------- commands
def cmd_run(a) -> int:
    from estimator.service.daemon import BusSetupError, Daemon
    from estimator.service.setup import load_setup

    s = _load(a)
    config = _bus_config(s.config, "estimator run")
    _setup_logging(config.logging.level)
    for p in s.problems:
        if p.severity == "warning":
            log.warning("signal map: %s", p)
    overrides = _overrides(a)

    def loader(config_path, calibration_path):
        n = load_setup(config_path, overrides, calibration_path)
        from estimator.canconfig import with_python_can_fallback

        return with_python_can_fallback(n.config), n.calibration, n.codec

    try:
        d = Daemon(config, s.calibration, s.codec, config_path=a.config,
                   calibration_path=a.calibration, loader=loader)
        return d.run()
    except BusSetupError as e:
        raise CliError(str(e), EXIT_BUS) from None
    except Exception as e:  # metrics port taken, recording path not writable, ...
        from estimator.service.metrics import MetricsUnavailable

        if isinstance(e, (MetricsUnavailable, OSError)):
            raise CliError(str(e), EXIT_CONFIG) from None
        raise


def cmd_monitor(a) -> int:
    from estimator.monitor import run_monitor

    s = _load(a)
    config = s.config if a.log else _bus_config(s.config, "estimator monitor")
    _setup_logging(a.log_level or "warning")
    if a.speed < 0:
        raise CliError("--speed must be >= 0")
    return run_monitor(config, s, logs=a.log, speed=a.speed, history=a.history)


def _replay_progress(logs, pipe):
    """Progress of a replay: the pipeline's frame time (public, set per frame) over the logs' span."""
    from estimator.progress import polled
    from estimator.service.io.span import log_span

    span = log_span(logs)
    if span is None:
        return polled("replay", None, lambda: pipe.stats["frames_rx"], unit="frames")
    t0, t1 = span
    return polled("replay", max(t1 - t0, 1e-9), lambda: None if pipe.frame_time is None else pipe.frame_time - t0,
                  unit="s of log")


def cmd_replay(a) -> int:
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.outputs import OutputError
    from estimator.service.replay import LogError, report, run_replay

    s = _load(a)
    _setup_logging(s.config.logging.level if not a.log_level else a.log_level)
    for p in s.problems:
        if p.severity == "warning":
            log.debug("signal map: %s", p)
    pipe = Pipeline.from_setup(s)
    signer = None
    if a.secoc_key:
        from estimator.service.secoc import Signer, read_key

        signer = Signer(read_key(a.secoc_key), pipe.tx_ids, s.config.secoc.auth_id, fv_start=a.secoc_fv_start)
    if a.engine is not None:
        print("estimator replay: --engine is obsolete (one engine: the compiled kernel where it is built); "
              "ignored", file=sys.stderr)
    if a.out == "-":                # frames out as they are computed
        sys.stdout.reconfigure(line_buffering=True)
    plan = _output_plan(a.logs)
    out = _checked(plan.file, a.out, "--out")
    csv_path = _checked(plan.file, a.csv, "--csv")
    _checked(plan.directory, a.report, "--report")
    t0 = time.perf_counter()
    try:
        with _interruptible(plan, "replay"), plan.writing(out) as tmp, plan.writing(csv_path) as tmp_csv, \
                _replay_progress(a.logs, pipe):    # estimates held only for --report; --csv streams them
            res = run_replay(a.logs, pipe, out_path="-" if a.out == "-" else tmp, channel=a.channel,
                             collect=False, score=bool(a.report), csv_path=tmp_csv, signer=signer)
    except LogError as e:
        raise CliError(str(e) + _partial_note(plan), EXIT_LOG) from None
    except OutputError as e:
        raise CliError(str(e), EXIT_LOG) from None
    wall = time.perf_counter() - t0
    st = pipe.stats
    ids = ", ".join(f"0x{i:X}" for i in sorted(pipe.inputs.input_ids))
    if res.frames_in == 0:
        print(f"estimator replay: no frames in {' '.join(a.logs)}", file=sys.stderr)
    elif res.inputs == 0:
        print(f"estimator replay: {res.frames_in} frames read, none is an input of the signal map "
              f"({pipe.inputs.smap.name}: IDs {ids}); nothing estimated"
              + (f"; {st['frames_rejected']} input-ID frames rejected ({pipe.inputs.error_counts()})"
                 if st["frames_rejected"] else ""), file=sys.stderr)
    else:
        covered = pipe.covered
        speed = covered / wall if wall > 0 else float("inf")
        jumps = (f", {st['time_outliers']} time outliers dropped" if st["time_outliers"] else "") + \
            (f", {st['time_jumps']} time discontinuities" if st["time_jumps"] else "")
        print(f"estimator replay: {res.frames_in} frames ({res.inputs} inputs, {st['frames_rejected']} "
              f"rejected, {st['late_frames']} late{jumps}) over {covered:.3f} s of log -> "
              f"{res.frames_out} frames out, {pipe.n_estimates} estimates "
              f"({100 * pipe.n_valid_estimates / max(1, pipe.n_estimates):.1f} % valid); "
              f"{wall:.2f} s wall = {speed:.0f}x real time", file=sys.stderr)
        errs = pipe.inputs.error_counts()
        if errs:
            print(f"estimator replay: input check counts: {errs}", file=sys.stderr)
    skipped = {k: v for k, v in res.log_stats.items() if v and k not in ("frames", "lines")}
    if skipped:
        print(f"estimator replay: log reader counts: {dict(sorted(skipped.items()))}", file=sys.stderr)
    if a.report:
        if not res.has_truth:
            print("estimator replay: no SimTruth frames in the log: no accuracy report (`estimator plot` "
                  "still draws the estimates)", file=sys.stderr)
        elif pipe.n_estimates == 0:
            print("estimator replay: no estimates: no accuracy report", file=sys.stderr)
        else:
            try:
                print(report(res, a.report, title=f"replay {', '.join(a.logs)} ({pipe.variant})"),
                      file=sys.stderr if a.out == "-" else sys.stdout)
            except OSError as e:
                raise CliError(f"cannot write the report to {a.report}: {e.strerror or e}", EXIT_LOG) from None
    return EXIT_OK


def cmd_plot(a) -> int:
    from estimator.plot import plot_command

    s = _load(a)
    _setup_logging(a.log_level or "warning")
    if not (a.out or a.out_dir or a.show):
        raise CliError("say where the figures go: --out FILE.png|.svg|.pdf, --out-dir DIR or --show")
    plan = _output_plan(list(a.logs) + list(a.truth or []))
    _checked(plan.file, a.out, "--out")
    _checked(plan.directory, a.out_dir, "--out-dir")
    return plot_command(s, a.logs, truth_logs=a.truth, out=a.out, out_dir=a.out_dir, fmt=a.format,
                        show=a.show, t_range=(a.t_from, a.t_to), channel=a.channel)


def cmd_check_config(a) -> int:
    from estimator.service.signal_map import format_problems
    from estimator.service.setup import SetupError, load_setup

    a.cmd = "check-config"
    over = {"files": {"dbc": a.dbc, "signal_map": a.signal_map}}
    try:
        s = load_setup(a.file, over, a.calibration)
    except SetupError as e:
        # show the whole signal-map problem list, not just the first error
        _explain_signal_map(a, over)
        raise CliError(str(e), EXIT_CONFIG) from None
    c = s.config
    print(f"config {c.source}: ok")
    dbc_name = c.files.dbc or s.signal_map.dbc or "packaged clutch_torque.dbc"
    print(f"DBC {dbc_name}: ok ({len(s.codec.messages)} messages, DbcHash 0x{s.codec.dbc_hash8:02X})")
    print(f"signal map {s.signal_map.path}: ok")
    print(format_problems(s.signal_map, s.problems, s.calibration.vehicle.driven_axle))
    print(f"calibration {s.calibration.source}: ok (CalibrationHash 0x{s.calibration.hash[:2].upper()})")
    from estimator.service.checkconfig import TrialFailed, trial_run

    try:
        print("\n".join(trial_run(s)))
    except TrialFailed as e:
        raise CliError(str(e), EXIT_CONFIG) from None
    return EXIT_OK


def _explain_signal_map(a, over) -> None:
    """On a failing check-config, print the full signal-map report if the map itself can be read."""
    try:
        from dbc.codec import Codec
        from estimator.config import load_config
        from estimator.service.signal_map import check_signal_map, format_problems, load_signal_map

        c = load_config(a.file, over)
        smap = load_signal_map(c.files.signal_map or None)
        codec = Codec(c.files.dbc or smap.dbc or None)
        print(format_problems(smap, check_signal_map(smap, codec, e2e=c.estimator.e2e)), file=sys.stderr)
    except Exception:  # noqa: BLE001 - the one-line error below says what is wrong
        pass


def cmd_demo(a) -> int:
    from clutch_demo import DemoStalled, run_demo   # the only place estimator/ reaches the plant

    _setup_logging(a.log_level or "warning")
    try:
        run_demo(scenario=a.scenario, duration=a.duration, profile=a.profile, seed=a.seed,
                 variant=a.variant, out_dir=_resolve_out_dir(a, "demo"), plots=not a.no_plots, speed=a.speed)
    except ValueError as e:
        raise CliError(str(e), EXIT_CONFIG) from None
    except DemoStalled as e:
        raise CliError(str(e), EXIT_INTERNAL) from None
    return EXIT_OK


def _optional_tx_ids(c) -> dict:
    """The optional messages' IDs the pipeline sends with this config's DBCs (kernel/outputs.py,
    Pipeline.tx_ids): the same input and output codecs (service/setup.py), the same decisions."""
    from estimator.kernel.contract import PLAUS_MSG
    from estimator.kernel.outputs import extra_ids, plausibility_id
    from estimator.service.setup import input_codec, output_codec

    _smap, codec = input_codec(c)
    oc = output_codec(c, codec)
    from estimator.kernel.busprofile import BusProfile

    ids = extra_ids(codec, oc, (c.tx.clutch_id, c.tx.output_id, c.tx.status_id),
                    BusProfile.from_signal_map(_smap).available)
    pid = plausibility_id(oc, c.tx.plausibility_id)      # as OutputFrames sends it (issue 12)
    if pid >= 0:
        ids[PLAUS_MSG] = pid
    return ids


def cmd_verify(a) -> int:
    from estimator.config import load_config
    from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG
    from estimator.service.secoc import EXIT_VERIFY_FAILED, read_key, verify_log

    _setup_logging(a.log_level or "warning")
    c = load_config(a.config)
    tx = {CLUTCH_MSG: c.tx.clutch_id, OUTPUT_MSG: c.tx.output_id, STATUS_MSG: c.tx.status_id}
    tx.update(_optional_tx_ids(c))        # TorqueEstBounds, ClutchDiagnostics, EstimatorPlausibility (signed too)
    key = read_key(a.secoc_key)
    failed = 0
    for path in a.logs:
        r = verify_log(path, key, tx, c.secoc.auth_id, a.secoc_fv_start, a.channel)
        print(f"{path}: {r.line()}")
        failed += r.failed + (r.verified == 0)
    return EXIT_VERIFY_FAILED if failed else EXIT_OK


def cmd_report(a) -> int:
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import LogError, report, run_replay

    out_dir = _resolve_out_dir(a, "report")
    s = _load(a)
    _setup_logging(s.config.logging.level)
    pipe = Pipeline.from_setup(s)
    plan = _output_plan(a.logs)
    _checked(plan.directory, out_dir, "--out-dir")
    try:
        with _interruptible(plan, "report"), _replay_progress(a.logs, pipe):
            res = run_replay(a.logs, pipe, channel=a.channel, collect=False, score=True)
    except LogError as e:
        raise CliError(str(e), EXIT_LOG) from None
    if res.n_estimates == 0:
        raise CliError("no estimates (no input frames of the signal map?)", EXIT_CONFIG)
    if not res.has_truth:
        logs = " ".join(a.logs)
        raise CliError(f"no SimTruth frames in {logs}: no accuracy to score (a vehicle-sim --log without "
                       f"--no-truth has them); what it can still do: `estimator plot {logs} --out-dir DIR` "
                       "draws the estimates with their validity and the shifts the bus shows", EXIT_CONFIG)
    try:
        print(report(res, out_dir, title=f"{', '.join(a.logs)} ({pipe.variant})", plots=not a.no_plots))
    except OSError as e:
        raise CliError(f"cannot write the report to {out_dir}: {e.strerror or e}", EXIT_LOG) from None
    print(f"wrote {Path(out_dir) / 'metrics.json'}" + ("" if a.no_plots else f" and figures in {out_dir}/"))
    return EXIT_OK


# ------------------------------------------------------------------------------------ output files
EXIT_SIGINT, EXIT_SIGTERM = 130, 143     # 128 + signal number, as shells report a killed process


class Interrupted(Exception):
    """SIGINT / SIGTERM during a long command: stop, keep what was done, exit 128 + signal."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def _output_plan(inputs):
    from estimator.service.outputs import OutputPlan

    return OutputPlan(inputs)


def _checked(check, path, what: str):
    """An output path checked before any work (exit 2 if refused by rule, 3 if it cannot be written)."""
    from estimator.service.outputs import OutputError

    try:
        return check(path, what)
    except OutputError as e:
        raise CliError(str(e), EXIT_CONFIG if e.usage else EXIT_LOG) from None


def _partial_note(plan) -> str:
    return f"; what was done is kept in {', '.join(map(str, plan.partials))}" if plan.partials else ""


class _interruptible:
    """SIGINT (KeyboardInterrupt) and SIGTERM stop the command cleanly: outputs in progress are kept as
    NAME.partial (OutputPlan.writing), one line says so, the exit code is 130 / 143."""

    def __init__(self, plan, what: str):
        self.plan, self.what = plan, what

    def __enter__(self):
        import signal

        def on_term(signum, frame):
            raise Interrupted(EXIT_SIGTERM, "SIGTERM")

        try:
            self._old = signal.signal(signal.SIGTERM, on_term)
        except ValueError:          # not the main thread (tests calling main() from a thread)
            self._old = None
        return self

    def __exit__(self, et, ev, tb):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)
        if et is KeyboardInterrupt:
            ev = Interrupted(EXIT_SIGINT, "SIGINT")
        if isinstance(ev, Interrupted):
            raise Interrupted(ev.code, f"{self.what} interrupted ({ev}){_partial_note(self.plan)}"
                              + ("" if self.plan.partials else "; no output written")) from None
        return False


def cmd_fleet(a) -> int:
    from estimator.fleet.cli import cmd_fleet as fleet

    return fleet(a)


COMMANDS = {"run": cmd_run, "monitor": cmd_monitor, "replay": cmd_replay, "fleet": cmd_fleet, "verify": cmd_verify,
            "plot": cmd_plot, "demo": cmd_demo,
            "check-config": cmd_check_config, "report": cmd_report}


def _command_of(argv: list[str]) -> str | None:
    """The subcommand about to run when the first word that is no option names one, else None (all)."""
    word = next((w for w in argv if not w.startswith("-")), None)
    return word if word in COMMANDS and word not in ("run", "monitor") else None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = build_parser(_command_of(argv))
    a = ap.parse_args(argv)
    try:
        return COMMANDS[a.cmd](a)
    except EstimatorError as e:
        print(f"estimator: error: {e}", file=sys.stderr)
        return e.exit_code
    except Interrupted as e:
        print(f"estimator: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("estimator: interrupted", file=sys.stderr)
        return EXIT_SIGINT
    except BrokenPipeError:   # `estimator replay - --out - | head`: the reader left; no error at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except Exception as e:  # noqa: BLE001 - never a traceback for the user, unless --debug
        if a.debug:
            raise
        print(f"estimator: internal error: {type(e).__name__}: {e} (rerun with --debug)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
