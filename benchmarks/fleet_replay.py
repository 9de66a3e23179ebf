#!/usr/bin/env python3
"""Fleet replay on Dask, measured side by side in one run (issue 15 "Goals"):

1. sequential: the N logs replayed one after another in this one warm process, each exactly as a fleet
   task does it (estimator.fleet.task.run_job: hash, replay with the output log written, streamed
   summary), after a warm-up replay outside the timing;
2. parallel: the same logs through `fleet_replay` on a LocalCluster of W single-threaded worker processes
   (in-process client; workers warmed by the fleet itself before its clock starts);
3. the CLI as a user meets it: `estimator fleet replay DIR --out-dir OUT --workers W --rerun` as a
   process (cluster start and interpreter start included), and the same logs through `estimator
   replay LOG --out OUT`, one process per log, one after another (what a shell loop does);
4. the scheduler's overhead per task: T trivial tasks through the same LocalCluster;
5. a bare process pool (concurrent.futures, W warm spawned processes, the same run_job, no Dask) run
   alternately with 1 and 2: what this machine gives two processes at that moment, so that the loss of
   Dask itself shows apart from the machine's load; with the time every process waited for a core
   (/proc/PID/task/*/schedstat) and the CPU of the client process (scheduler, nannies, client);
6. the engine's share of a task: for --breakdown logs, the CPU of hashing, of run_replay alone (the
   candump scanner + kernel + the output log written) and of the whole task, and from it the engine's
   cost per frame and what 2,000x on W cores needs of it;

then parallel efficiency = T_seq / (W x T_par), aggregate x real time = hours of log / wall, the
workers' peak memory, and the scaling model of docs/fleet-replay.md evaluated with these numbers
(10,000 one-hour logs on N workers).

    nice -n 10 .venv/bin/python benchmarks/fleet_replay.py                 # 16 logs x 10 min, 2 workers
    .venv/bin/python benchmarks/fleet_replay.py --logs 4 --minutes 1 --repeat 1 --no-cli   # a quick look

Logs: production-rate drives (benchmarks/bench_service.make_log: one scenario repeated to --minutes,
no truth frames), one scenario per log (distinct content), cached in --cache. Timings on a shared machine
are noisy: --repeat runs sequential and parallel alternately and reports each run and the best; the load
average is printed before and after; the LocalCluster is the command's own (estimator.fleet.run.
local_cluster: its Dask settings). Goals: efficiency >= 0.9, aggregate >= 2,000x real time (2 cores).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

GOAL_EFFICIENCY = 0.9
GOAL_SPEED = 2000.0
ENV = dict(os.environ, CTE_NO_PROGRESS="1")


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def make_logs(cache: Path, n: int, minutes: float) -> list[Path]:
    """n production-rate drives of `minutes` each (one scenario per log), made once into `cache`."""
    from bench_service import make_log

    from vehicle_sim import scenarios

    names = sorted(scenarios.names())
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        scen = names[i % len(names)]
        p = cache / f"{i:03d}-{scen}.log"
        if not p.exists():
            tmp = p.with_suffix(".partial")
            t0 = time.perf_counter()
            make_log(tmp, minutes, scen)
            tmp.replace(p)
            print(f"  made {p.name} ({p.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s",
                  flush=True)
        out.append(p)
    return out


def sequential(logs: list[Path], out_dir: Path) -> dict:
    """Each log as a fleet task does it, one after another in this process (warm: a replay first)."""
    from estimator.fleet.run import FleetOptions, plan
    from estimator.fleet.task import run_job

    shutil.rmtree(out_dir, ignore_errors=True)
    work, _ = plan(FleetOptions(inputs=[str(p) for p in logs], out_dir=str(out_dir)))
    job, spec, settings = work[0]
    run_job(job, spec, settings, tempfile.mkdtemp(prefix="fleet-warm-"))            # warm-up, not timed
    rows, cpu = [], 0.0
    w0 = waits([os.getpid()])
    t0 = time.perf_counter()
    for job, spec, settings in work:
        out = run_job(job, spec, settings, str(out_dir))
        rows.append(out["row"])
        cpu += out["timing"]["cpu"]
    wall = time.perf_counter() - t0
    wait = waited(w0, [os.getpid()])
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"sequential: {bad[0]['path']}: {bad[0]['error']}")
    return {"wall": wall, "cpu": cpu, "rows": rows, "log_s": sum(r["duration_s"] for r in rows), "wait": wait}


def waits(pids: list[int]) -> dict:
    """Seconds each thread of these processes has waited for a core so far (the kernel's run-queue
    delay, /proc/PID/task/TID/schedstat field 2): what the machine's other load takes from them."""
    out = {}
    for pid in pids:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                    out[pid, tid] = int(f.read().split()[1]) / 1e9
            except (OSError, IndexError, ValueError):
                pass
    return out


def waited(before: dict, pids: list[int]) -> float:
    """Sum over the processes of the wait of their most-delayed thread since `before` (the replaying
    thread: a worker's event-loop threads wait at the same time, they are not added)."""
    now = waits(pids)
    return sum(max([now[k] - before.get(k, 0.0) for k in now if k[0] == pid] or [0.0]) for pid in pids)


def proc_cpu(pid: int) -> float:
    import psutil

    return sum(psutil.Process(pid).cpu_times()[:2])


def tree_cpu() -> float:
    """CPU seconds of this process (client + LocalCluster's scheduler thread) and all its children
    (nannies, workers) so far."""
    import psutil

    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for c in me.children(recursive=True):
        try:
            total += sum(c.cpu_times()[:2])
        except psutil.Error:
            pass
    return total


def parallel(logs: list[Path], out_dir: Path, address: str, pids: list[int]) -> dict:
    from estimator.fleet.run import FleetOptions, fleet_replay

    shutil.rmtree(out_dir, ignore_errors=True)
    w0, m0 = waits(pids), proc_cpu(os.getpid())
    cpu0 = tree_cpu()
    res = fleet_replay(FleetOptions(inputs=[str(p) for p in logs], out_dir=str(out_dir), scheduler=address,
                                    rerun=True, plot=False, progress=False), say=lambda s: None)
    if res.failed:
        bad = [r for r in res.rows if r["status"] != "ok"][0]
        raise SystemExit(f"parallel: {bad['path']}: {bad['error']}")
    busy = sum(t["stop"] - t["start"] for t in res.timings)
    return {"wall": res.wall_s, "tree_cpu": tree_cpu() - cpu0, "wait": waited(w0, pids),
            "client_cpu": proc_cpu(os.getpid()) - m0, "startup": res.startup_s, "warmup": res.warmup_s, "rows": res.rows,
            "busy": busy, "cpu": sum(t["cpu"] for t in res.timings),
            "rss_mb": max(t.get("rss_mb") or 0.0 for t in res.timings),
            "log_s": sum(r["duration_s"] for r in res.rows), "workers": res.workers}


def scheduler_overhead(address: str, n: int) -> dict:
    """n no-op tasks through the scheduler: wall per task (the scheduler's serial cost, both workers
    pulling) and the round trip of one task at a time."""
    from distributed import Client, as_completed

    with Client(address) as c:
        c.submit(_noop, -1, pure=False).result()
        t0 = time.perf_counter()
        futs = [c.submit(_noop, i, pure=False) for i in range(n)]
        for f in as_completed(futs):
            f.result()
        bulk = (time.perf_counter() - t0) / n
        del futs
        m = min(200, n)
        t0 = time.perf_counter()
        for i in range(m):
            c.submit(_noop, i, pure=False).result()
        one = (time.perf_counter() - t0) / m
    return {"per_task_bulk_s": bulk, "round_trip_s": one, "tasks": n}


def _noop(i):
    return i


def _pool_warm(specs, sample):
    from estimator.fleet.task import warm_up

    warm_up(specs, sample)


def make_pool(logs: list[Path], workers: int):
    """W spawned processes, each warmed as a fleet worker is (estimator.fleet.task.warm_up)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from estimator.fleet.run import FleetOptions, _sample, plan

    work, _ = plan(FleetOptions(inputs=[str(p) for p in logs], out_dir=tempfile.mkdtemp()))
    ex = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_pool_warm,
                             initargs=([work[0][1]], _sample(work)))
    for _ in range(20):                     # until all are started and warmed (each takes one of the sleeps)
        pids = set(ex.map(_pid_after, [0.5] * workers))
        if len(pids) == workers:
            break
    return ex, sorted(pids)


def _pid_after(s):
    time.sleep(s)
    return os.getpid()


def pool_run(ex, logs: list[Path], out_dir: Path, pids: list[int]) -> dict:
    """The same tasks through a bare process pool, largest first as the fleet submits them."""
    from estimator.fleet.run import FleetOptions, _largest_first, plan
    from estimator.fleet.task import run_job

    shutil.rmtree(out_dir, ignore_errors=True)
    work, _ = plan(FleetOptions(inputs=[str(p) for p in logs], out_dir=str(out_dir)))
    order = [work[i] for i in _largest_first(work)]
    w0 = waits(pids)
    t0 = time.perf_counter()
    outs = list(ex.map(run_job, *zip(*order), [str(out_dir)] * len(order)))
    wall = time.perf_counter() - t0
    return {"wall": wall, "wait": waited(w0, pids), "cpu": sum(o["timing"]["cpu"] for o in outs)}


def breakdown(logs: list[Path], out_dir: Path) -> dict:
    """CPU of a task's parts in this warm process (best of 2 per log): hashing, the engine (run_replay
    with the output log written, no summary), the whole task (run_job)."""
    from estimator.fleet import storage
    from estimator.fleet.run import FleetOptions, plan
    from estimator.fleet.task import _setup, run_job
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay

    work, _ = plan(FleetOptions(inputs=[str(p) for p in logs], out_dir=str(out_dir)))
    setup = _setup(work[0][1])
    out_dir.mkdir(parents=True, exist_ok=True)
    out = str(out_dir / "engine.est.log")
    tot = {"hash": 0.0, "engine": 0.0, "task": 0.0, "frames": 0, "log_s": 0.0}

    def best(f):
        b = None
        for _ in range(2):
            c = time.process_time()
            r = f()
            b = min(b, time.process_time() - c) if b is not None else time.process_time() - c
        return b, r

    import gc

    tot["gc"] = 0

    def count(phase, info):
        if phase == "start":
            tot["gc"] += 1

    for job, spec, settings in work:
        tot["hash"] += best(lambda: storage.hash_file(job.path))[0]
        c, res = best(lambda: run_replay([job.path], Pipeline.from_setup(setup), out_path=out, collect=False))
        tot["engine"] += c
        tot["frames"] += res.frames_in
        tot["log_s"] += res.duration
        gc.callbacks.append(count)          # the garbage collector's runs during the tasks (both tries)
        try:
            tot["task"] += best(lambda: run_job(job, spec, settings, str(out_dir)))[0]
        finally:
            gc.callbacks.remove(count)
    tot["logs"] = len(work)
    return tot


def cli_fleet(logs_dir: Path, out_dir: Path, workers: int) -> dict:
    shutil.rmtree(out_dir, ignore_errors=True)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "estimator", "fleet", "replay", str(logs_dir), "--out-dir",
                        str(out_dir), "--workers", str(workers), "--rerun", "--no-plot"], cwd=ROOT, env=ENV,
                       capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"estimator fleet replay exited {r.returncode}: {r.stderr.strip()[-400:]}")
    line = r.stdout.strip().splitlines()[0]
    m = re.search(r"in ([\d.]+) s wall = ([\d,]+)x real time aggregate \(\+ ([\d.]+) s cluster start", line)
    return {"wall": wall, "line": line, "tasks_wall": float(m.group(1)) if m else None,
            "startup": float(m.group(3)) if m else None}


def cli_replay_loop(logs: list[Path], out_dir: Path) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for p in logs:
        r = subprocess.run([sys.executable, "-m", "estimator", "replay", str(p), "--out",
                            str(out_dir / (p.name + ".est.log"))], cwd=ROOT, env=ENV, capture_output=True,
                           text=True, timeout=3600)
        if r.returncode != 0:
            raise SystemExit(f"estimator replay {p} exited {r.returncode}: {r.stderr.strip()[-300:]}")
    return {"wall": time.perf_counter() - t0}


def same_bytes(rows_a: list[dict], rows_b: list[dict]) -> bool:
    a = {r["path"]: Path(r["out_log"]).read_bytes() for r in rows_a}
    b = {r["path"]: Path(r["out_log"]).read_bytes() for r in rows_b}
    return a == b


def model(per_log_hour_s: float, overhead_s: float, startup_s: float, logs: int, hours: float,
          workers: int) -> float:
    """Wall seconds of `logs` logs of `hours` each on `workers` workers (docs/fleet-replay.md, "Scaling"):
    the workers' share of the work, or the scheduler's serial handling of the tasks, whichever is the
    longer, plus the cluster start."""
    import math

    per_task = per_log_hour_s * hours
    waves = math.ceil(logs / workers)
    return startup_s + max(waves * per_task, logs * overhead_s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", type=int, default=16)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2, help="sequential + parallel runs, alternately")
    ap.add_argument("--tasks", type=int, default=2000, help="no-op tasks for the scheduler overhead")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "cte-fleet-bench")
    ap.add_argument("--no-cli", action="store_true", help="skip the measurements of the CLI as a process")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--breakdown", type=int, default=4, help="logs of the engine-share measurement (0: none)")
    ap.add_argument("--no-pool", action="store_true", help="skip the bare process pool")
    a = ap.parse_args(argv)

    from distributed import Client

    from dbc import _compiled
    from estimator.fleet.run import local_cluster

    print(f"fleet replay benchmark: {a.logs} logs x {a.minutes:g} min, {a.workers} workers, compiled kernel "
          f"{_compiled.compiled()}, {os.cpu_count()} cores; load average {_load()}", flush=True)
    cache = a.cache / f"{a.logs}x{a.minutes:g}min"
    logs = make_logs(cache, a.logs, a.minutes)
    size = sum(p.stat().st_size for p in logs)
    work = Path(tempfile.mkdtemp(prefix="cte-fleet-bench-"))
    seqs, pars, pools = [], [], []
    ex, pool_pids = (None, []) if a.no_pool else make_pool(logs, a.workers)
    with local_cluster(a.workers) as cluster:
        with Client(cluster.scheduler_address) as c:
            pids = list(c.run(os.getpid).values())
        for i in range(a.repeat):
            s = sequential(logs, work / "seq")
            p = parallel(logs, work / "par", cluster.scheduler_address, pids)
            q = pool_run(ex, logs, work / "pool", pool_pids) if ex is not None else None
            if i == 0 and not same_bytes(s["rows"], p["rows"]):
                raise SystemExit("parallel output logs differ from the sequential ones")
            seqs.append(s)
            pars.append(p)
            if q:
                pools.append(q)
            qs = (f" | pool {q['wall']:.2f} s -> {s['wall'] / (a.workers * q['wall']):.3f}") if q else ""
            print(f"  run {i + 1}: sequential {s['wall']:.2f} s wall ({s['cpu']:.2f} s CPU, waited {s['wait']:.1f} s "
                  f"for a core) | {a.workers} workers {p['wall']:.2f} s wall, busy {p['busy']:.2f} s, CPU "
                  f"{p['cpu']:.2f} s, waited {p['wait']:.1f} s, client process {p['client_cpu']:.2f} s CPU -> "
                  f"efficiency {s['wall'] / (a.workers * p['wall']):.3f}{qs}; load {_load()}", flush=True)
        ov = scheduler_overhead(cluster.scheduler_address, a.tasks)
    if ex is not None:
        ex.shutdown()
    bd = breakdown(logs[:a.breakdown], work / "bd") if a.breakdown else None
    cli = loop = None
    if not a.no_cli:
        cli = cli_fleet(cache, work / "cli", a.workers)
        loop = cli_replay_loop(logs, work / "loop")
    log_s = seqs[0]["log_s"]
    frames = sum(r["frames_in"] for r in seqs[0]["rows"])
    s_best = min(seqs, key=lambda s: s["wall"])
    p_best = min(pars, key=lambda p: p["wall"])
    eff_best = s_best["wall"] / (a.workers * p_best["wall"])
    effs = [s["wall"] / (a.workers * p["wall"]) for s, p in zip(seqs, pars)]
    speed_par = log_s / p_best["wall"]
    per_log_hour = s_best["wall"] / (log_s / 3600)            # wall s of one worker per hour of log
    idle = (a.workers * p_best["wall"] - p_best["busy"]) / a.logs

    print()
    print(f"{a.logs} logs, {log_s / 3600:.2f} h of log, {frames:,} frames, {size / 1e6:.0f} MB "
          f"(output logs written; bytes of the {a.workers}-worker run == sequential: yes)")
    w = 44
    print(f"{'':{w}} {'wall s':>9} {'x real time':>12} {'per log s':>10}")
    print(f"{'sequential, one warm process (best)':{w}} {s_best['wall']:9.2f} {log_s / s_best['wall']:12,.0f} "
          f"{s_best['wall'] / a.logs:10.3f}")
    print(f"{f'LocalCluster {a.workers} workers, tasks (best)':{w}} {p_best['wall']:9.2f} {speed_par:12,.0f} "
          f"{p_best['wall'] / a.logs:10.3f}")
    if cli:
        print(f"{'estimator fleet replay (process, all in)':{w}} {cli['wall']:9.2f} {log_s / cli['wall']:12,.0f} "
              f"{cli['wall'] / a.logs:10.3f}   (cluster start {cli['startup']} s, tasks {cli['tasks_wall']} s)")
        print(f"{'estimator replay per log (processes)':{w}} {loop['wall']:9.2f} {log_s / loop['wall']:12,.0f} "
              f"{loop['wall'] / a.logs:10.3f}")
    print()
    print(f"parallel efficiency (best seq / {a.workers} x best parallel): {eff_best:.3f}  (runs: "
          f"{', '.join(f'{e:.3f}' for e in effs)})   goal >= {GOAL_EFFICIENCY}  "
          f"{'met' if eff_best >= GOAL_EFFICIENCY else 'NOT met'}")
    print(f"aggregate x real time ({a.workers} workers, tasks): {speed_par:,.0f}x   goal >= {GOAL_SPEED:,.0f}x  "
          f"{'met' if speed_par >= GOAL_SPEED else 'NOT met'}")
    print(f"CPU: sequential {s_best['cpu'] / s_best['wall'] * 100:.0f} % of its wall; workers "
          f"{p_best['cpu'] / (a.workers * p_best['wall']) * 100:.0f} % of theirs "
          f"(the rest: waiting for a core on a shared machine, or for the scheduler)")
    cpu_eff = s_best["cpu"] / p_best["tree_cpu"]
    print(f"CPU efficiency (load-independent): sequential tasks' CPU {s_best['cpu']:.2f} s / all CPU of the "
          f"parallel run {p_best['tree_cpu']:.2f} s (workers' tasks {p_best['cpu']:.2f} s + nannies, scheduler, "
          f"client) = {cpu_eff:.3f}; on an idle machine the wall efficiency can be at most about this")
    print(f"per-log cost: {per_log_hour:.2f} s of one worker per hour of log; worker idle per task in the fleet "
          f"{idle * 1e3:.1f} ms; scheduler {ov['per_task_bulk_s'] * 1e3:.2f} ms per task in bulk "
          f"({ov['tasks']} no-op tasks), {ov['round_trip_s'] * 1e3:.2f} ms one task round trip; "
          f"first run's worker warm-up (imports, setup, a 64 KiB replay) {pars[0]['warmup']:.2f} s")
    if pools:
        q_best = min(pools, key=lambda q: q["wall"])
        eq = s_best["wall"] / (a.workers * q_best["wall"])
        runs = ", ".join(f"{s_['wall'] / (a.workers * q_['wall']):.3f}" for s_, q_ in zip(seqs, pools))
        print(f"bare process pool ({a.workers} warm processes, same tasks, no Dask): best {q_best['wall']:.2f} s -> "
              f"efficiency {eq:.3f} (runs: {runs}); "
              f"Dask / bare pool wall: {p_best['wall'] / q_best['wall']:.3f}")
    print(f"waited for a core (other load): sequential {s_best['wait']:.1f} s of {s_best['wall']:.1f} s; workers "
          f"{p_best['wait']:.1f} s of {a.workers} x {p_best['wall']:.1f} s; client process (scheduler, nannies, client) "
          f"{p_best['client_cpu']:.2f} s CPU, workers outside their tasks {p_best['tree_cpu'] - p_best['cpu'] - p_best['client_cpu']:.2f} s")
    def corrected(seq, par):
        """T_seq / (W x T_par) with each replaying thread's waits for a core taken out (the client
        process's own CPU put back, shared by the W cores): an estimate for an idle machine."""
        ts = seq["wall"] - seq["wait"]
        tp = par["wall"] - par["wait"] / a.workers + par.get("client_cpu", 0.0) / a.workers
        return ts / (a.workers * tp)

    cor = [corrected(s_, p_) for s_, p_ in zip(seqs, pars)]
    print(f"efficiency with the waits for a core taken out (estimate for an idle machine): Dask "
          f"{', '.join(f'{c:.3f}' for c in cor)}"
          + (f"; bare pool {', '.join(f'{corrected(s_, q_):.3f}' for s_, q_ in zip(seqs, pools))}" if pools else ""))
    if bd:
        fpl = bd["frames"] / bd["logs"]
        eng_f = bd["engine"] / bd["frames"]
        rest = (bd["task"] - bd["engine"]) / bd["logs"]
        print(f"task breakdown ({bd['logs']} logs, CPU, this process): whole task {bd['task'] / bd['logs'] * 1e3:.0f} ms "
              f"per log = engine (run_replay: scanner + kernel + output log) {bd['engine'] / bd['logs'] * 1e3:.0f} ms "
              f"({bd['engine'] / bd['task'] * 100:.0f} %) + hash {bd['hash'] / bd['logs'] * 1e3:.0f} ms + summary/row "
              f"{(rest - bd['hash'] / bd['logs']) * 1e3:.0f} ms; engine {eng_f * 1e6:.2f} us per frame "
              f"({fpl:,.0f} frames per log); garbage collections {bd['gc'] / (2 * bd['logs']):.1f} per task")
        for e in (1.0, 0.9):
            budget = a.workers * e * (bd["log_s"] / bd["logs"]) / GOAL_SPEED - rest
            print(f"  {GOAL_SPEED:,.0f}x on {a.workers} cores at efficiency {e:.1f} needs <= "
                  f"{a.workers * e * (bd['log_s'] / bd['logs']) / GOAL_SPEED * 1e3:.0f} ms per log all in, i.e. the engine "
                  f"<= {budget / fpl * 1e6:.2f} us per frame (now {eng_f * 1e6:.2f})")
    print(f"worker peak RSS: {p_best['rss_mb']:.0f} MiB (logs of {size / a.logs / 1e6:.1f} MB each)")
    start = cli["startup"] if cli and cli["startup"] is not None else pars[0]["startup"]
    cpu_hour = s_best["cpu"] / (log_s / 3600)                  # CPU s per hour of log: an idle core's wall
    print(f"scaling model, 10,000 one-hour logs (docs/fleet-replay.md, \"Scaling model\"), cluster start "
          f"{start:.1f} s; per log-hour: {per_log_hour:.1f} s as measured here (wall, this load) | "
          f"{cpu_hour:.1f} s on an idle core (CPU):")
    goal_hour = a.workers * 3600 / GOAL_SPEED                # a worker's s per log-hour at the 2,000x goal
    print(f"  (third column: a task at the goal's cost, {goal_hour:.1f} s per log-hour = {GOAL_SPEED:,.0f}x on "
          f"{a.workers} workers)")
    for n in (2, 16, 64, 256, 1024):
        t = model(per_log_hour + idle, ov["per_task_bulk_s"], start, 10_000, 1.0, n)
        ti = model(cpu_hour, ov["per_task_bulk_s"], start, 10_000, 1.0, n)
        tg = model(goal_hour, ov["per_task_bulk_s"], start, 10_000, 1.0, n)
        print(f"  {n:5d} workers: {t / 3600:7.2f} h ({10_000 * 3600 / t:9,.0f}x real time) | "
              f"{ti / 3600:7.2f} h ({10_000 * 3600 / ti:9,.0f}x) | {tg / 3600:7.2f} h ({10_000 * 3600 / tg:9,.0f}x)")
    print(f"load average {_load()}")
    if a.json:
        doc = {"logs": a.logs, "minutes": a.minutes, "workers": a.workers, "log_s": log_s, "frames": frames,
               "sequential_wall": [s["wall"] for s in seqs], "parallel_wall": [p["wall"] for p in pars],
               "efficiency": effs, "cpu_efficiency": cpu_eff, "speed": speed_par, "per_log_hour_s": per_log_hour, "cpu_per_log_hour_s": s_best["cpu"] / (log_s / 3600), "idle_per_task_s": idle,
               "scheduler": ov, "rss_mb": p_best["rss_mb"], "startup_s": p_best["startup"],
               "cli": cli, "replay_loop": loop, "load": os.getloadavg(),
               "pool_wall": [q["wall"] for q in pools], "pool_wait": [q["wait"] for q in pools],
               "pool_cpu": [q["cpu"] for q in pools], "seq_wait": [x["wait"] for x in seqs],
               "par_wait": [x["wait"] for x in pars], "client_cpu": [x["client_cpu"] for x in pars],
               "tree_cpu": [x["tree_cpu"] for x in pars], "task_cpu": [x["cpu"] for x in pars],
               "seq_cpu": [x["cpu"] for x in seqs], "breakdown": bd, "corrected_efficiency": cor}
        a.json.write_text(json.dumps(doc, indent=1, default=str))
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
