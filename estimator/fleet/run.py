"""The client side of `estimator fleet replay`: inputs -> jobs -> Dask -> one table.

    result = fleet_replay(FleetOptions(inputs=["logs/"], out_dir="out/fleet"))

Jobs run on a `distributed.LocalCluster` sized to the machine (one single-threaded worker process per
core) or on the cluster at `scheduler`. Each finished task is one row; the table is checkpointed while
the fleet runs and written sorted by path at the end, so it is the same whatever the number of workers
or the order in which they finish. A rerun into the same directory reuses every row whose (content
hash, settings hash) is already there with status ok (and whose estimate log exists).
"""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

from estimator.errors import EXIT_LOG, EstimatorError
from estimator.fleet import table
from estimator.fleet.inputs import InputError, Job, expand, is_url, normalize
from estimator.fleet.settings import SetupSpec, code_identity, settings_hash
from estimator.fleet.task import base_row, run_job

#: distinct setups each worker loads before the first task (more are loaded by the first task needing them)
WARM_SETUPS = 8
#: how long --scheduler ADDRESS may take to answer
CONNECT_TIMEOUT = "10s"
#: how long --scheduler ADDRESS --workers N waits for N workers (s)
WORKERS_TIMEOUT = 300
EXTRA = "pip install 'clutch-torque-estimator[fleet]'"
log = logging.getLogger("estimator.fleet")


class MissingExtra(InputError):
    pass


def require_extra() -> None:
    missing = []
    for mod in ("dask", "distributed", "pyarrow", "fsspec"):
        try:
            __import__(mod)
        except ImportError:
            missing.append(mod)
    if missing:
        raise MissingExtra(f"estimator fleet needs the `fleet` extra ({', '.join(missing)} missing): {EXTRA}")


@dataclass
class FleetOptions:
    inputs: list
    out_dir: str
    manifests: list = field(default_factory=list)
    scheduler: str | None = None
    workers: int | None = None
    write_logs: bool = True
    rerun: bool = False
    config: str = ""
    calibration: str = ""
    overrides: dict = field(default_factory=dict)
    channel: str = ""
    plot: bool = True
    group_by: str | None = None
    checkpoint_s: float = 30.0
    progress: bool = True


@dataclass
class FleetResult:
    rows: list
    timings: list
    replayed: int = 0
    resumed: int = 0
    failed: int = 0
    wall_s: float = 0.0
    warmup_s: float | None = None         # the slowest worker's warm-up (imports, setups, a short replay)
    startup_s: float = 0.0                # cluster start (or connect) + that warm-up
    workers: int = 0
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _spec_of(job: Job, opts: FleetOptions) -> SetupSpec:
    over = json.loads(json.dumps(opts.overrides))
    if job.variant:
        over.setdefault("estimator", {})["variant"] = job.variant
    return SetupSpec(job.config or opts.config, job.calibration or opts.calibration,
                     json.dumps(over, sort_keys=True), opts.channel)


def plan(opts: FleetOptions) -> tuple[list, list]:
    """[(job, spec, settings_hash)] sorted by path, and the notes; a bad setup is an InputError."""
    from estimator.service.setup import SetupError

    jobs, notes = expand(opts.inputs, opts.manifests, exclude=opts.out_dir)
    if not jobs:
        raise InputError("no logs in " + " ".join(list(opts.inputs) + list(opts.manifests))
                         + (f" ({'; '.join(notes)})" if notes else ""))
    hashes: dict = {}
    out = []
    for job in jobs:
        spec = _spec_of(job, opts)
        if spec not in hashes:
            try:
                hashes[spec] = settings_hash(spec.load(), spec)
            except SetupError as e:
                where = f"{job.source}: " if job.source and (job.config or job.calibration or job.variant) else ""
                raise InputError(f"{where}{e}") from None
        out.append((job, spec, hashes[spec]))
    return out, notes


#: Dask settings of the LocalCluster this command starts (a cluster at --scheduler keeps its own): the
#: monitors' rates, whose callbacks share the two cores with the workers. Measured on 16 x 10-min logs:
#: the client process (scheduler, nannies, client) took 2.1 s CPU per fleet with Dask's defaults (system
#: monitor 500 ms, nanny memory monitor 100 ms, event-loop tick 20 ms, worker profiler 10 ms) and 0.8 s
#: with these; the workers' CPU outside the tasks fell from 0.2-0.4 s to 0.1 s (docs/fleet-replay.md).
LOCAL_CONFIG = {
    "distributed.admin.system-monitor.interval": "2s",       # dashboard's CPU/memory/IO plots
    "distributed.worker.memory.monitor-interval": "1s",      # the nanny's memory-limit check
    "distributed.admin.tick.interval": "500ms",              # event-loop blocked detection
    "distributed.worker.profile.enabled": False,             # the statistical task profiler
}


@contextmanager
def local_cluster(workers: int | None = None):
    """A LocalCluster of single-threaded worker processes (default one per core) with LOCAL_CONFIG, kept
    for the cluster's life (the scheduler runs in this process)."""
    import dask
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    with dask.config.set(LOCAL_CONFIG):
        # any free port (the scheduler's HTTP server; the dashboard there needs bokeh)
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                          silence_logs=logging.ERROR) as cluster:
            yield cluster


class _Cluster:
    """`local_cluster` (default: one worker per core), or a Client of the cluster at `address`."""

    def __init__(self, address: str | None, workers: int | None):
        self.address, self.n = address, workers
        self.local = self.client = None

    def __enter__(self):
        from distributed import Client

        if self.address:
            try:
                self.client = Client(self.address, timeout=CONNECT_TIMEOUT)
            except OSError as e:                # refused, unreachable, timed out (TimeoutError)
                raise InputError(f"cannot connect to the Dask scheduler at {self.address}: {e}") from None
            if self.n:
                try:
                    self.client.wait_for_workers(self.n, timeout=WORKERS_TIMEOUT)
                except TimeoutError:
                    have = len(self.client.scheduler_info().get("workers", {}))
                    self.client.close()
                    raise InputError(f"the Dask cluster at {self.address} has {have} workers, not the {self.n} "
                                     f"asked for with --workers, after {WORKERS_TIMEOUT} s") from None
        else:
            self.local = local_cluster(self.n)
            self.client = Client(self.local.__enter__())
        return self.client

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.local is not None:
            self.local.__exit__(None, None, None)
        return False


def _warm(specs: list, sample: str | None) -> dict:
    """On a worker, before any task: import what a replay needs (the compiled kernel, AOT-built), load
    each distinct setup of the fleet, and replay the head of one of its logs (lazy imports, first use of
    the codecs and the output path), so that no task pays a first-use cost the sequential reference does
    not; say how long it took."""
    t0 = time.perf_counter()
    from estimator.fleet.task import warm_up
    from dbc import _compiled

    imports = warm_up(specs, sample)
    return {"import_s": imports, "warm_s": time.perf_counter() - t0, "compiled": _compiled.compiled(),
            "code": code_identity()}


def _has_bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def _row_of_failure(job: Job, settings: str, exc: BaseException) -> dict:
    row = base_row(job, settings)
    why = str(exc).splitlines()[0] if str(exc) else ""
    row.update(status="error", error=f"task failed on the cluster: {type(exc).__name__}: {why}")
    return row


def fleet_replay(opts: FleetOptions, say=None) -> FleetResult:
    require_extra()
    say = say or (lambda s: print(s, file=sys.stderr))
    opts.out_dir = normalize(opts.out_dir)
    work, notes = plan(opts)
    for n in notes:
        say(f"estimator fleet replay: note: {n}")
    from estimator.fleet import storage

    with _writing(opts.out_dir):
        storage.makedirs(opts.out_dir)
    tpath = storage.join(opts.out_dir, table.TABLE)
    prior: dict = {}
    if not opts.rerun:
        data = storage.read_bytes(tpath)
        if data:
            try:
                for r in table.read_rows(data):
                    if r.get("status") == "ok":
                        prior[(r["content_hash"], r["settings_hash"])] = r
            except Exception as e:  # noqa: BLE001 - a damaged table: everything is replayed again
                say(f"estimator fleet replay: note: cannot read the previous table {tpath} ({e}); replaying all")
    res = FleetResult(rows=[], timings=[], notes=notes)
    t_start = time.perf_counter()
    with _Cluster(opts.scheduler, opts.workers) as client:
        specs = list(dict.fromkeys(spec for _job, spec, _s in work))[:WARM_SETUPS]
        info = client.run(_warm, specs, _sample(work))
        res.workers = len(info)
        if not info:
            raise InputError(f"no workers at {opts.scheduler}")
        mine = code_identity()
        for w, i in info.items():
            if i["code"] != mine:
                raise InputError(f"worker {w} runs another build of clutch-torque-estimator than this client "
                                 "(version or kernel sources differ): install the same package on the workers")
        res.warmup_s = max(i["warm_s"] for i in info.values())
        link = getattr(client, "dashboard_link", None) if _has_bokeh() else None
        if link and opts.progress and not opts.scheduler:
            say(f"estimator fleet replay: {len(work)} jobs on {res.workers} workers; Dask dashboard {link}")
        res.startup_s = time.perf_counter() - t_start
        t0 = time.perf_counter()
        _run(client, work, opts, prior, res, say, tpath)
        res.wall_s = time.perf_counter() - t0
    res.rows = table.sort_rows(res.rows)
    with _writing(opts.out_dir):
        _write(res, opts, tpath)
    return res


@contextmanager
def _writing(out_dir: str):
    """An out directory that cannot be written is the command's one-line error (exit 3)."""
    try:
        yield
    except OSError as e:
        where = getattr(e, "filename", None) or out_dir
        raise EstimatorError(f"cannot write {where}: {e.strerror or e}", code=EXIT_LOG) from None


def _run(client, work, opts, prior, res, say, tpath) -> None:
    from distributed import as_completed

    from estimator.progress import bar

    done = client.scatter([frozenset(prior)], broadcast=True)[0] if prior else frozenset()
    out_dir = opts.out_dir if opts.write_logs else None
    futs = {}
    for i in _largest_first(work):
        job, spec, settings = work[i]
        f = client.submit(run_job, job, spec, settings, out_dir, done, pure=False, key=f"fleet-replay-{i}")
        futs[f] = (job, settings)
    last = time.monotonic()
    every = opts.checkpoint_s
    covered = 0.0
    t0 = time.perf_counter()
    old = _sigterm_as_interrupt()
    try:
        with bar("fleet replay", total=len(work), unit="logs") as b:
            for f in as_completed(futs):
                job, settings = futs.pop(f)
                try:
                    out = f.result()
                except Exception as e:  # noqa: BLE001 - a worker died under it, ...: its row
                    out = {"row": _row_of_failure(job, settings, e), "timing": {}}
                f.release()
                row = _accept(out, job, settings, prior, res)
                covered += row.get("duration_s") or 0.0
                b.advance(1)
                wall = time.perf_counter() - t0
                b.describe(f"fleet replay ({covered / wall:,.0f}x real time)" if wall > 0 else "fleet replay")
                if time.monotonic() - last > every:
                    c0 = time.monotonic()
                    with _writing(opts.out_dir):
                        _checkpoint(res, prior, tpath)
                    last = time.monotonic()
                    # a big table: at most ~5 % of the client's time goes into checkpoints
                    every = max(opts.checkpoint_s, 20 * (last - c0))
    except KeyboardInterrupt:
        for f in futs:
            f.cancel()
        with _writing(opts.out_dir):
            _checkpoint(res, prior, tpath)
        say(f"estimator fleet replay: interrupted; {len(res.rows)} rows kept in {tpath} (a rerun resumes)")
        raise
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _largest_first(work) -> list[int]:
    """Submission order: the largest logs first (local files by size; URLs after them in plan order),
    so that the fleet does not end waiting for one long log started last. Rows are sorted by path
    afterwards: the order changes nothing in the table."""
    def size(i: int) -> int:
        try:
            return sum(os.path.getsize(f) for f in work[i][0].files if not is_url(f))
        except OSError:
            return 0

    return sorted(range(len(work)), key=lambda i: -size(i))


def _sample(work) -> str | None:
    """A log of the fleet whose head the workers replay to warm up (the first plain candump one)."""
    for job, _spec, _settings in work:
        f = job.files[0]
        if f.lower().endswith((".log", ".candump")):
            return f
    return None


def _accept(out: dict, job: Job, settings: str, prior: dict, res: FleetResult) -> dict:
    t = dict(out.get("timing") or {}, path=job.path)
    if "skip" in out:       # the previous row, under this job's names (the log may have moved)
        row = dict(prior[out["skip"]])
        ident = base_row(job, settings)
        row.update({k: v for k, v in ident.items() if k in IDENTITY or k.startswith("meta_")})
        t["skipped"] = True
        res.resumed += 1
    else:
        row = out["row"]
        res.replayed += 1
        if row["status"] != "ok":
            res.failed += 1
    res.rows.append(row)
    res.timings.append(t)
    return row


#: what a resumed row takes from this run's job (the rest is the previous result)
IDENTITY = ("path", "recording", "files", "file_list", "car", "config", "calibration")


def _checkpoint(res: FleetResult, prior: dict, tpath: str) -> None:
    from estimator.fleet import storage

    have = {(r.get("content_hash"), r.get("settings_hash")) for r in res.rows}
    rows = res.rows + [r for k, r in prior.items() if k not in have]
    storage.write_bytes(tpath, table.parquet_bytes(table.sort_rows(rows)))


def _write(res: FleetResult, opts: FleetOptions, tpath: str) -> None:
    from estimator.fleet import storage

    storage.write_bytes(tpath, table.parquet_bytes(res.rows))
    cpath = storage.join(opts.out_dir, table.CSV)
    storage.write_bytes(cpath, table.csv_bytes(res.rows))
    tim = storage.join(opts.out_dir, table.TIMINGS)
    storage.write_bytes(tim, table.timings_bytes(res.timings))
    res.files = {"table": tpath, "csv": cpath, "timings": tim}
    if opts.write_logs:
        res.files["logs"] = storage.join(opts.out_dir, "est")
    if opts.plot:
        from estimator.fleet.plot import fleet_figure

        png = fleet_figure(res.rows, group_by=opts.group_by)
        if png is not None:
            fig = storage.join(opts.out_dir, "fleet.png")
            storage.write_bytes(fig, png)
            res.files["figure"] = fig


def _sigterm_as_interrupt():
    def on_term(signum, frame):
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGTERM, on_term)
    except ValueError:          # not the main thread
        return None
