"""The work of one fleet task, in a worker process: stage the log(s), replay them exactly as `estimator
replay LOG... --out OUT` does, summarise on the fly, return one row. Never raises: a log that cannot be
read or replayed is a row with its error.

Worker processes stay warm: the compiled kernel is built ahead of time (no JIT), so a worker pays its
import once; each distinct setup (config + calibration + overrides) is loaded once per worker and
cached; only the Pipeline is new per log (its state is the log's).
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
import time

from estimator.fleet.inputs import Job
from estimator.fleet.settings import SetupSpec

_SETUPS: dict = {}
_QUIET = False


def _setup(spec: SetupSpec):
    s = _SETUPS.get(spec)
    if s is None:
        s = _SETUPS[spec] = spec.load()
    return s


def _quiet() -> None:
    """Warnings of 10,000 replays would bury the terminal: the table holds their counts."""
    global _QUIET
    if not _QUIET:
        logging.getLogger("estimator").setLevel(logging.ERROR)
        logging.getLogger("can").setLevel(logging.ERROR)
        _QUIET = True


#: bytes of a log's head replayed by warm_up
WARM_BYTES = 1 << 16


def warm_up(specs: list, sample: str | None) -> float:
    """Before a worker's first task: import the replay, load `specs` (kept for the tasks) and replay the
    first WARM_BYTES of the candump log `sample` to a scratch file (the first use of the scanner, the
    codecs, the output path and the summary). Never raises: a setup or log that fails here fails in its
    task, as a row. Returns the seconds the imports took."""
    t0 = time.perf_counter()
    import estimator.fleet.summary  # noqa: F401
    import estimator.kernel.pipeline  # noqa: F401
    import estimator.service.replay  # noqa: F401
    import estimator.service.setup  # noqa: F401

    imports = time.perf_counter() - t0
    _quiet()
    for spec in specs:
        try:
            _setup(spec)
        except Exception:  # noqa: BLE001 - the task says it
            pass
    if sample and specs:
        d = tempfile.mkdtemp(prefix="fleet-warm-")
        try:
            from estimator.fleet.inputs import fs_of, is_url

            if is_url(sample):
                fs, p = fs_of(sample)
                with fs.open(p, "rb") as f:
                    head = f.read(WARM_BYTES)
            else:
                with open(sample, "rb") as f:
                    head = f.read(WARM_BYTES)
            src = os.path.join(d, "warm.log")
            with open(src, "wb") as f:
                f.write(head[:head.rfind(b"\n") + 1])
            _replay(Job(files=(src,)), specs[0], [src], os.path.join(d, "warm.est.log"), {})
        except Exception:  # noqa: BLE001 - a warm-up only
            pass
        finally:
            import shutil

            shutil.rmtree(d, ignore_errors=True)
    return imports


def out_name(job: Job, content: str, settings: str) -> str:
    """est/<name>.<content hash 10>.<settings hash 6>.est.log: stable whatever else is in the fleet."""
    base = job.recording or os.path.basename(job.path.rstrip("/")) or "log"
    base = "".join(c if c.isalnum() or c in "-_.+" else "_" for c in base)
    return f"{base}.{content[:10]}.{settings[:6]}.est.log"


def content_hash(hashes: list[str]) -> str:
    if len(hashes) == 1:
        return hashes[0]
    import hashlib

    return hashlib.sha256("\n".join(hashes).encode()).hexdigest()


def run_job(job: Job, spec: SetupSpec, settings: str, out_dir: str | None, done=frozenset()) -> dict:
    """Replay one job; {"row": {...}, "timing": {...}} or {"skip": key, ...} when (content, settings)
    is in `done` (and its output log is there)."""
    _quiet()
    t0, c0 = time.time(), time.process_time()
    timing = {"start": t0, "worker": _worker_name(), "pid": os.getpid()}
    row = base_row(job, settings)
    staged = []
    try:
        try:
            from estimator.fleet.storage import Staged

            for f in job.files:
                staged.append(Staged(f, tempfile.gettempdir()))
        except (OSError, ValueError) as e:
            raise _Failed(f"cannot read log {f}: {getattr(e, 'strerror', None) or e}") from None
        row["content_hash"] = content = content_hash([s.sha256 for s in staged])
        row["bytes"] = sum(os.path.getsize(s.path) for s in staged)
        dest = None
        if out_dir is not None:
            from estimator.fleet.storage import join

            dest = join(out_dir, "est", out_name(job, content, settings))
        if (content, settings) in done:
            from estimator.fleet.storage import exists

            if dest is None or exists(dest):
                timing.update(stop=time.time(), cpu=time.process_time() - c0)
                return {"skip": (content, settings), "path": job.path, "timing": timing}
        _replay(job, spec, [s.path for s in staged], dest, row)
        row["status"], row["out_log"] = "ok", dest or ""
    except _Failed as e:
        row["status"], row["error"] = "error", str(e)
    except Exception as e:  # noqa: BLE001 - any failure of one log is its row, never the fleet's
        from estimator.errors import EstimatorError

        why = str(e).splitlines()[0] if str(e) else ""
        row["status"] = "error"
        row["error"] = why if isinstance(e, EstimatorError) else f"internal error: {type(e).__name__}: {why}"
    finally:
        for s in staged:
            s.close()
    timing.update(stop=time.time(), cpu=time.process_time() - c0, rss_mb=_peak_rss_mb())
    return {"row": row, "timing": timing}


class _Failed(Exception):
    pass


def base_row(job: Job, settings: str) -> dict:
    row = {"path": job.path, "recording": job.recording, "files": len(job.files),
           "file_list": ";".join(job.files) if len(job.files) > 1 else "", "car": job.car,
           "variant": job.variant, "config": job.config, "calibration": job.calibration,
           "settings_hash": settings, "status": "", "error": "", "note": "", "content_hash": "", "out_log": ""}
    for k, v in job.extra:
        row["meta_" + k] = v
    return row


def _replay(job: Job, spec: SetupSpec, paths: list[str], dest: str | None, row: dict) -> None:
    from estimator.fleet import storage
    from estimator.fleet.summary import LogSummary
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay

    setup = _setup(spec)
    pipe = Pipeline.from_setup(setup)
    row["variant"] = pipe.variant
    summary = LogSummary(pipe)
    partial = storage.out_partial(dest, tempfile.gettempdir()) if dest else None
    try:
        res = run_replay(paths, pipe, out_path=partial, channel=spec.channel or None, collect=False, sink=summary)
        if partial:
            storage.commit(partial, dest)
    except BaseException:
        if partial:
            storage.discard(partial, dest)
        raise
    summary.finish()
    st = pipe.stats
    row.update(duration_s=pipe.covered, frames_in=res.frames_in, frames_input=res.inputs,
               frames_rejected=st["frames_rejected"], frames_ignored=st["frames_ignored"],
               frames_own=st["frames_own"], late_frames=st["late_frames"], time_outliers=st["time_outliers"],
               time_jumps=st["time_jumps"], resumes=st["resumes"], resets=st["resets"], frames_out=res.frames_out)
    for k, v in pipe.inputs.counts().items():
        row["rx_" + k] = v
    row["rx_by_message"] = json.dumps(pipe.inputs.counts_by_message(), sort_keys=True)
    row["reader_counts"] = json.dumps({k: v for k, v in sorted(res.log_stats.items())
                                       if v and k not in ("frames", "lines")}, sort_keys=True)
    row["saturations"] = json.dumps(dict(sorted(pipe.saturations().items())), sort_keys=True)
    row.update(summary.columns())
    if res.frames_in == 0:
        row["note"] = "no frames"
    elif res.inputs == 0:
        row["note"] = f"no input of the signal map {pipe.inputs.smap.name}"


def _peak_rss_mb() -> float:
    """This worker process's peak resident memory so far (MiB): flat over a fleet = bounded per log."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return "local"
