"""`python -m tools.vm` command line."""

from __future__ import annotations

import argparse
import signal
import sys

from .prepare import VMUnavailable, log, prepare
from .harness import RC_HARNESS, console_tail, format_summary, run

RC_UNAVAILABLE = 77  # the harness cannot run here (reason printed); test.sh turns this into a skip


def _sigterm(signum, frame):
    raise SystemExit(128 + signum)  # run the finally blocks that kill qemu


def _env_pairs(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep:
            raise SystemExit(f"--env wants K=V, got {it!r}")
        out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.vm", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prepare", help="install host packages, fetch the kernel, build the initramfs")
    p.add_argument("--refresh", action="store_true", help="re-fetch the kernel and rebuild")
    p.add_argument("--no-install", action="store_true", help="never apt-get install (report what is missing)")
    sub.add_parser("check", help="exit 0 if the harness can run here, else 77 with the reason")
    for name in ("run", "suites"):
        r = sub.add_parser(name)
        r.add_argument("--timeout", type=float, default=300.0 if name == "run" else 1800.0,
                       help="job timeout inside the guest, seconds")
        r.add_argument("--mem", type=int, default=2048, help="guest memory, MiB")
        r.add_argument("--smp", type=int, default=2, help="guest vCPUs (one host thread each under TCG)")
        r.add_argument("-e", "--env", action="append", default=[], metavar="K=V")
        r.add_argument("--keep", action="store_true", help="keep the job directory (console log, output)")
        r.add_argument("-q", "--quiet", action="store_true", help="don't stream the job's output")
        if name == "run":
            r.add_argument("--systemd", action="store_true", help="boot the host's systemd as PID 1")
            r.add_argument("--cwd", default=None, help="working directory in the guest (default: current)")
            r.add_argument("--no-vcan", action="store_true", help="don't create vcan0")
            r.add_argument("command", nargs=argparse.REMAINDER)
        else:
            r.add_argument("--chroot", action="store_true",
                           help="run only the socketcan suite in the chroot mode (no systemd, faster boot)")
            r.add_argument("pytest_args", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, _sigterm)
    signal.signal(signal.SIGHUP, _sigterm)
    try:
        if a.cmd == "prepare":
            prep = prepare(refresh=a.refresh, install=not a.no_install)
            print(f"kernel {prep.kernel}\ninitramfs {prep.initramfs}\nmodules {len(prep.modules)}")
            return 0
        if a.cmd == "check":
            prepare()
            print("vm: harness available")
            return 0
        if a.cmd == "run":
            cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
            if not cmd:
                ap.error("run: no command (use: run [options] -- CMD...)")
            res = run(cmd, systemd=a.systemd, timeout=a.timeout, env=_env_pairs(a.env), cwd=a.cwd,
                      memory_mb=a.mem, smp=a.smp, stream=None if a.quiet else sys.stdout, keep=a.keep,
                      vcan=not a.no_vcan)
            systemd = a.systemd
        else:
            from .suites import run_suites
            extra = a.pytest_args[1:] if a.pytest_args[:1] == ["--"] else a.pytest_args
            res = run_suites(extra, systemd=not a.chroot, timeout=a.timeout, env=_env_pairs(a.env),
                             memory_mb=a.mem, smp=a.smp, stream=None if a.quiet else sys.stdout, keep=a.keep)
            systemd = not a.chroot
    except VMUnavailable as e:
        print(f"vm: unavailable: {e}", file=sys.stderr)
        return RC_UNAVAILABLE
    if a.quiet:
        sys.stdout.write(res.output)
    if res.rc == RC_HARNESS or res.timed_out:
        log("guest console (tail):\n" + console_tail(res))
        if res.job_dir:
            log(f"job directory kept: {res.job_dir}")
    log(format_summary(res, systemd))
    return res.rc
