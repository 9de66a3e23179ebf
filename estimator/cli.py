"""`estimator` command: run | replay | report | demo | check-config.

Exit codes: 0 ok; 1 unexpected internal error (one line, `--debug` for the traceback); 2 bad usage,
config, DBC, signal map or calibration; 3 unreadable input log; 4 CAN bus cannot be opened.
Every error is one line on stderr: `estimator: error: ...`.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_LOG, EXIT_BUS = 0, 1, 2, 3, 4

log = logging.getLogger("estimator")


class CliError(Exception):
    def __init__(self, message: str, code: int = EXIT_CONFIG):
        super().__init__(message)
        self.code = code


def _setup_logging(level: str) -> None:
    # under systemd (journald adds its own timestamps) log without one
    fmt = "%(levelname)s %(name)s: %(message)s" if os.environ.get("JOURNAL_STREAM") else \
        "%(asctime)s %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=level.upper(), stream=sys.stderr, format=fmt)
    logging.getLogger("can").setLevel(logging.WARNING)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="service config TOML (merged over the default)")
    p.add_argument("--calibration", metavar="FILE", help="calibration TOML (default: packaged)")
    p.add_argument("--variant", choices=("paper", "improved", "kalman"), help="observer variant")
    p.add_argument("--no-e2e", action="store_true", help="skip CRC/alive-counter checks")
    p.add_argument("--dbc", metavar="FILE", help="DBC (default: packaged clutch_torque.dbc)")
    p.add_argument("--signal-map", metavar="FILE|NAME", help="signal map TOML or packaged map name")
    p.add_argument("--mode", choices=("period", "every_input"), help="estimate send mode")
    p.add_argument("--period", type=float, metavar="S", help="estimate period in s (0.001 .. 1)")
    _log_level(p)


def _log_level(p: argparse.ArgumentParser) -> None:
    # also accepted after the subcommand; SUPPRESS keeps a value given before it
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=argparse.SUPPRESS,
                   help="stderr log level")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="estimator", description="Clutch/output-shaft torque estimator "
                                 "for CAN buses (UIO + SMO after Han, Choi & Oh).")
    ap.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="stderr log level")
    ap.add_argument("--debug", action="store_true", help="tracebacks on internal errors")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("run", help="the daemon: estimate live on a CAN bus")
    r.add_argument("--interface", help="python-can interface (socketcan, virtual, ...)")
    r.add_argument("--channel", help="CAN channel (e.g. can0, vcan0)")
    r.add_argument("--tx-channel", help="separate channel to transmit on")
    r.add_argument("--bitrate", type=int, help="expected bitrate (checked, never set)")
    r.add_argument("--listen-only", action="store_true", help="never transmit")
    r.add_argument("--record", metavar="FILE", help="record inputs + estimates to this candump log")
    r.add_argument("--metrics-port", type=int, help="enable the Prometheus endpoint on this port")
    _common(r)

    p = sub.add_parser("replay", help="estimate from log files (candump, asc, blf, trc, csv, mf4)")
    p.add_argument("logs", nargs="+", metavar="LOG")
    p.add_argument("--out", metavar="OUT.log", help="candump log of the estimate + status frames")
    p.add_argument("--csv", metavar="OUT.csv", help="CSV of the decoded estimates")
    p.add_argument("--channel", help="only frames of this channel (multi-channel logs)")
    p.add_argument("--report", metavar="DIR", help="accuracy report (needs SimTruth frames in the log)")
    p.add_argument("--engine", choices=("auto", "python", "compiled"), default="auto",
                   help="auto (default): the compiled engine where it applies (numba installed, variant "
                        "improved, candump logs; already compiled or logs >= 32 MB), else python; both give "
                        "the same frames bit for bit")
    _common(p)

    d = sub.add_parser("demo", help="sim + estimator on an in-process virtual bus; accuracy + plots")
    d.add_argument("--scenario", default=None, help="vehicle_sim scenario (default: the demo's)")
    d.add_argument("--duration", type=float, default=None, metavar="S")
    d.add_argument("--profile", choices=("production", "paper"), default="production")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--variant", choices=("paper", "improved", "kalman"), default="improved")
    d.add_argument("--out", default="out/demo", metavar="DIR", help="plots + metrics (default out/demo)")
    d.add_argument("--no-plots", action="store_true")
    d.add_argument("--speed", type=float, default=0.0, metavar="X",
                   help="pace the sim at X times real time (0 = as fast as the estimator keeps up)")
    _log_level(d)

    rp = sub.add_parser("report", help="accuracy report of a log with SimTruth frames (vehicle-sim --log)")
    rp.add_argument("logs", nargs="+", metavar="LOG")
    rp.add_argument("--out", default="out/report", metavar="DIR", help="metrics.json + figures (out/report)")
    rp.add_argument("--channel", help="only frames of this channel")
    rp.add_argument("--no-plots", action="store_true")
    _common(rp)

    c = sub.add_parser("check-config", help="validate config, DBC, signal map and calibration")
    c.add_argument("file", nargs="?", metavar="FILE", help="config TOML (default: the packaged one)")
    c.add_argument("--calibration", metavar="FILE")
    return ap


def _overrides(a) -> dict:
    o: dict = {"files": {"dbc": getattr(a, "dbc", None), "signal_map": getattr(a, "signal_map", None)},
               "estimator": {"variant": getattr(a, "variant", None)},
               "tx": {"mode": getattr(a, "mode", None), "period": getattr(a, "period", None)}}
    if getattr(a, "no_e2e", False):
        o["estimator"]["e2e"] = False
    if a.cmd == "run":
        o["bus"] = {"interface": a.interface, "channel": a.channel, "tx_channel": a.tx_channel,
                    "bitrate": a.bitrate, "listen_only": True if a.listen_only else None}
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


# ----------------------------------------------------------------------------------------- commands
def cmd_run(a) -> int:
    from estimator.service.daemon import BusSetupError, Daemon
    from estimator.service.setup import load_setup

    s = _load(a)
    _setup_logging(s.config.logging.level)
    for p in s.problems:
        if p.severity == "warning":
            log.warning("signal map: %s", p)
    overrides = _overrides(a)

    def loader(config_path, calibration_path):
        n = load_setup(config_path, overrides, calibration_path)
        return n.config, n.calibration, n.codec

    try:
        d = Daemon(s.config, s.calibration, s.codec, config_path=a.config,
                   calibration_path=a.calibration, loader=loader)
        return d.run()
    except BusSetupError as e:
        raise CliError(str(e), EXIT_BUS) from None
    except Exception as e:  # metrics port taken, recording path not writable, ...
        from estimator.service.metrics import MetricsUnavailable

        if isinstance(e, (MetricsUnavailable, OSError)):
            raise CliError(str(e), EXIT_CONFIG) from None
        raise


def cmd_replay(a) -> int:
    from estimator.service.pipeline import Pipeline
    from estimator.service.outputs import OutputError
    from estimator.service.replay import EngineError, LogError, compiled_unavailable, report, run_replay

    s = _load(a)
    _setup_logging(s.config.logging.level if not a.log_level else a.log_level)
    for p in s.problems:
        if p.severity == "warning":
            log.debug("signal map: %s", p)
    pipe = Pipeline(s.config, s.calibration, s.codec)
    if a.engine == "compiled":
        why = compiled_unavailable(pipe, a.logs)
        if why:
            raise CliError(f"--engine compiled: {why}", EXIT_CONFIG)
    plan = _output_plan(a.logs)
    out = _checked(plan.file, a.out, "--out")
    csv_path = _checked(plan.file, a.csv, "--csv")
    _checked(plan.directory, a.report, "--report")
    t0 = time.perf_counter()
    try:
        with _interruptible(plan, "replay"), plan.writing(out) as tmp:
            res = run_replay(a.logs, pipe, out_path=tmp, channel=a.channel, engine=a.engine)
    except LogError as e:
        raise CliError(str(e) + _partial_note(plan), EXIT_LOG) from None
    except EngineError as e:
        raise CliError(str(e), EXIT_CONFIG) from None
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
        covered = pipe.covered or res.duration     # (the compiled engine keeps its time base to itself)
        speed = covered / wall if wall > 0 else float("inf")
        jumps = (f", {st['time_outliers']} time outliers dropped" if st["time_outliers"] else "") + \
            (f", {st['time_jumps']} time discontinuities" if st["time_jumps"] else "")
        print(f"estimator replay: {res.frames_in} frames ({res.inputs} inputs, {st['frames_rejected']} "
              f"rejected, {st['late_frames']} late{jumps}) over {covered:.3f} s of log -> "
              f"{res.frames_out} frames out, {len(res.estimates['t'])} estimates "
              f"({np.mean(res.estimates['valid']) * 100 if len(res.estimates['t']) else 0:.1f} % valid); "
              f"{wall:.2f} s wall = {speed:.0f}x real time", file=sys.stderr)
        errs = pipe.inputs.error_counts()
        if errs:
            print(f"estimator replay: input check counts: {errs}", file=sys.stderr)
    skipped = {k: v for k, v in res.log_stats.items() if v and k not in ("frames", "lines")}
    if skipped:
        print(f"estimator replay: log reader counts: {dict(sorted(skipped.items()))}", file=sys.stderr)
    if csv_path:
        try:
            from estimator.compiled.outputs_batch import write_csv_arrays   # numpy only: write_csv's bytes, faster

            with plan.writing(csv_path) as tmp:
                write_csv_arrays(tmp, res.estimates)
        except OSError as e:
            raise CliError(f"cannot write {a.csv}: {e.strerror or e}", EXIT_LOG) from None
    if a.report:
        if res.truth is None:
            print("estimator replay: no SimTruth frames in the log: no accuracy report", file=sys.stderr)
        elif len(res.estimates["t"]) == 0:
            print("estimator replay: no estimates: no accuracy report", file=sys.stderr)
        else:
            try:
                print(report(res, a.report, title=f"replay {', '.join(a.logs)} ({pipe.variant})"))
            except OSError as e:
                raise CliError(f"cannot write the report to {a.report}: {e.strerror or e}", EXIT_LOG) from None
    return EXIT_OK


def cmd_check_config(a) -> int:
    from estimator.service.signal_map import format_problems
    from estimator.service.setup import SetupError, load_setup

    a.cmd = "check-config"
    try:
        s = load_setup(a.file, None, a.calibration)
    except SetupError as e:
        # show the whole signal-map problem list, not just the first error
        _explain_signal_map(a)
        raise CliError(str(e), EXIT_CONFIG) from None
    c = s.config
    print(f"config {c.source}: ok")
    print(f"DBC {c.files.dbc or 'packaged clutch_torque.dbc'}: ok ({len(s.codec.messages)} messages, "
          f"DbcHash 0x{s.codec.dbc_hash8:02X})")
    print(f"signal map {s.signal_map.path}: ok")
    print(format_problems(s.signal_map, s.problems))
    print(f"calibration {s.calibration.source}: ok (CalibrationHash 0x{s.calibration.hash[:2].upper()})")
    return EXIT_OK


def _explain_signal_map(a) -> None:
    """On a failing check-config, print the full signal-map report if the map itself can be read."""
    try:
        from dbc.codec import Codec
        from estimator.config import load_config
        from estimator.service.signal_map import check_signal_map, format_problems, load_signal_map

        c = load_config(a.file)
        smap = load_signal_map(c.files.signal_map or None)
        print(format_problems(smap, check_signal_map(smap, Codec(c.files.dbc or None), e2e=c.estimator.e2e)),
              file=sys.stderr)
    except Exception:  # noqa: BLE001 - the one-line error below says what is wrong
        pass


def cmd_demo(a) -> int:
    from clutch_demo import run_demo   # the only place estimator/ reaches the plant

    _setup_logging(a.log_level or "warning")
    try:
        run_demo(scenario=a.scenario, duration=a.duration, profile=a.profile, seed=a.seed,
                 variant=a.variant, out_dir=a.out, plots=not a.no_plots, speed=a.speed)
    except ValueError as e:
        raise CliError(str(e), EXIT_CONFIG) from None
    return EXIT_OK


def cmd_report(a) -> int:
    from estimator.service.pipeline import Pipeline
    from estimator.service.replay import LogError, report, run_replay

    s = _load(a)
    _setup_logging(s.config.logging.level)
    pipe = Pipeline(s.config, s.calibration, s.codec, out_codec=s.out_codec)
    plan = _output_plan(a.logs)
    _checked(plan.directory, a.out, "--out")
    try:
        with _interruptible(plan, "report"):
            res = run_replay(a.logs, pipe, channel=a.channel)
    except LogError as e:
        raise CliError(str(e), EXIT_LOG) from None
    if res.truth is None:
        raise CliError(f"no SimTruth frames in {' '.join(a.logs)}: nothing to score against "
                       "(write the log with vehicle-sim --log, without --no-truth)", EXIT_CONFIG)
    if len(res.estimates["t"]) == 0:
        raise CliError("no estimates (no input frames of the signal map?)", EXIT_CONFIG)
    try:
        print(report(res, a.out, title=f"{', '.join(a.logs)} ({pipe.variant})", plots=not a.no_plots))
    except OSError as e:
        raise CliError(f"cannot write the report to {a.out}: {e.strerror or e}", EXIT_LOG) from None
    print(f"wrote {Path(a.out) / 'metrics.json'}" + ("" if a.no_plots else f" and figures in {a.out}/"))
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


COMMANDS = {"run": cmd_run, "replay": cmd_replay, "demo": cmd_demo, "check-config": cmd_check_config,
            "report": cmd_report}


def main(argv=None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return COMMANDS[a.cmd](a)
    except CliError as e:
        print(f"estimator: error: {e}", file=sys.stderr)
        return e.code
    except Interrupted as e:
        print(f"estimator: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        return EXIT_SIGINT
    except Exception as e:  # noqa: BLE001 - never a traceback for the user, unless --debug
        if a.debug:
            raise
        print(f"estimator: internal error: {type(e).__name__}: {e} (rerun with --debug)", file=sys.stderr)
        return EXIT_INTERNAL




if __name__ == "__main__":
    sys.exit(main())
