"""`estimator fleet replay` on a real Dask LocalCluster (worker processes): output bytes equal to
`estimator replay` run as a process, one table row per log (a failing log is a row with its error),
rotated recordings only as the manifest names them, the same table whatever the worker count, resume by
(content hash, settings hash), fsspec URLs (file://, memory://), and the streamed accuracy equal to
estimator/evaluate.py's."""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")
pytest.importorskip("fsspec")

from estimator.fleet import table  # noqa: E402
from estimator.fleet.run import FleetOptions, fleet_replay  # noqa: E402
from vehicle_sim.cli import main as sim_main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ESTIMATOR = [sys.executable, "-m", "estimator"]
ENV = dict(os.environ, CTE_NO_PROGRESS="1")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Three short sim drives (with truth), one in a sub-directory, and a file that is no log."""
    d = tmp_path_factory.mktemp("fleet_in")
    (d / "sub").mkdir()
    for name, scen, seed in (("a.log", "upshift-1-2", 1), ("b.log", "tip-in", 2), ("sub/c.log", "launch", 3)):
        assert sim_main(["--scenario", scen, "--seed", str(seed), "--log", str(d / name)]) == 0
    (d / "bad.log").write_text("this is not a CAN log\n")
    (d / "notes.txt").write_text("a directory holds other files too\n")
    return d


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


def replay_bytes(tmp_path, *logs, extra=()) -> bytes:
    out = tmp_path / "ref.est.log"
    r = subprocess.run(ESTIMATOR + ["replay", *map(str, logs), "--out", str(out), *extra], cwd=ROOT, env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    data = out.read_bytes()
    out.unlink()
    return data


def rows_of(out_dir) -> list[dict]:
    return table.read_rows(Path(out_dir, table.TABLE).read_bytes())


def test_cli_process_same_bytes_as_replay_one_row_per_log(logs, tmp_path):
    out = tmp_path / "out"
    r = subprocess.run(ESTIMATOR + ["fleet", "replay", str(logs), str(tmp_path / "missing.log"), "--out-dir",
                                    str(out), "--workers", "2", "--no-plot"],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=240)
    assert r.returncode == 3, r.stderr          # the table is written; exit 3 says that some logs failed
    assert "Traceback" not in r.stderr + r.stdout
    assert "5 logs (3 replayed, 0 resumed, 2 failed) on 2 workers" in r.stdout
    rows = rows_of(out)
    assert [Path(x["path"]).name for x in rows] == ["a.log", "b.log", "bad.log", "c.log", "missing.log"]
    by = {Path(x["path"]).name: x for x in rows}
    assert by["bad.log"]["status"] == "error" and "not a candump log" in by["bad.log"]["error"]
    assert by["missing.log"]["status"] == "error" and "cannot read log" in by["missing.log"]["error"]
    assert not by["bad.log"]["out_log"]
    for name in ("a.log", "b.log", "c.log"):
        row = by[name]
        assert row["status"] == "ok" and row["error"] == ""
        assert Path(row["out_log"]).read_bytes() == replay_bytes(tmp_path, row["path"])
        assert row["has_truth"] and 0.0 < row["T_c_nrmse_shift"] < 0.2
        assert row["frames_in"] > row["rx_frames"] == row["frames_input"] > 1000     # + the SimTruth frames
        assert row["frames_rejected"] == 0 and row["rx_ok"] == row["frames_input"]
        assert 0.5 < row["valid_share"] <= 1.0 and row["estimates"] > 250
        assert row["T_c_min"] <= row["T_c_mean"] <= row["T_c_max"]
    # CSV = Parquet, row for row
    with open(out / table.CSV, newline="") as f:
        crows = list(csv.DictReader(f))
    assert [c["path"] for c in crows] == [x["path"] for x in rows]
    assert [float(c["T_c_mean"]) for c in crows if c["T_c_mean"]] == \
        [x["T_c_mean"] for x in rows if x["T_c_mean"] is not None]


def test_same_table_whatever_the_workers_and_resume(logs, tmp_path, cluster):
    out = str(tmp_path / "out")
    base = dict(inputs=[str(logs)], out_dir=out, plot=False, progress=False)
    one = fleet_replay(FleetOptions(workers=1, **base), say=lambda s: None)
    t1 = (Path(out) / table.CSV).read_bytes()
    two = fleet_replay(FleetOptions(scheduler=cluster.scheduler_address, rerun=True, **base), say=lambda s: None)
    assert (one.workers, two.workers) == (1, 2) and two.replayed == 4
    assert (Path(out) / table.CSV).read_bytes() == t1
    # a rerun resumes: nothing replayed but the failed log, the same table
    again = fleet_replay(FleetOptions(scheduler=cluster.scheduler_address, **base), say=lambda s: None)
    assert (again.resumed, again.replayed, again.failed) == (3, 1, 1)
    assert (Path(out) / table.CSV).read_bytes() == t1
    # a log whose content changed is replayed again, the others are kept
    b = tmp_path / "in"
    shutil.copytree(logs, b)
    with open(b / "a.log", "a") as f:
        f.write("(99.000000) vcan0 7FF#00\n")
    moved = fleet_replay(FleetOptions(scheduler=cluster.scheduler_address, inputs=[str(b)], out_dir=out,
                                      plot=False, progress=False), say=lambda s: None)
    assert (moved.resumed, moved.replayed) == (2, 2)
    # other settings (a variant) replay everything
    paper = fleet_replay(FleetOptions(scheduler=cluster.scheduler_address, overrides={"estimator": {"variant": "paper"}},
                                      **base), say=lambda s: None)
    assert paper.resumed == 0 and {r["variant"] for r in paper.rows} == {"paper"}


def test_manifest_recording_and_per_log_settings(logs, tmp_path, cluster):
    cal = tmp_path / "cal.toml"
    cal.write_text((ROOT / "estimator" / "data" / "default_calibration.toml").read_text())
    man = tmp_path / "fleet.csv"
    man.write_text("path,car,variant,calibration,recording,scenario\n"
                   f"{logs / 'a.log'},car-1,,,drive-7,upshift\n"
                   f"{logs / 'b.log'},car-1,,,drive-7,upshift\n"
                   f"{logs / 'sub' / 'c.log'},car-2,kalman,cal.toml,,launch\n")
    out = tmp_path / "out"
    res = fleet_replay(FleetOptions(inputs=[str(man)], out_dir=str(out), scheduler=cluster.scheduler_address,
                                    plot=False, progress=False), say=lambda s: None)
    assert res.failed == 0 and len(res.rows) == 2
    rec, c = res.rows
    assert rec["recording"] == "drive-7" and rec["files"] == 2 and rec["car"] == "car-1"
    assert rec["meta_scenario"] == "upshift"
    assert Path(rec["out_log"]).read_bytes() == replay_bytes(tmp_path, logs / "a.log", logs / "b.log")
    assert c["car"] == "car-2" and c["variant"] == "kalman" and c["calibration"] == str(cal)
    assert Path(c["out_log"]).read_bytes() == replay_bytes(tmp_path, logs / "sub" / "c.log",
                                                           extra=("--variant", "kalman", "--calibration", str(cal)))


def test_bad_manifest_is_one_line(tmp_path, logs):
    man = tmp_path / "m.csv"
    man.write_text(f"path,variant\n{logs / 'a.log'},nosuch\n")
    r = subprocess.run(ESTIMATOR + ["fleet", "replay", str(man), "--out-dir", str(tmp_path / "o")], cwd=ROOT,
                       env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"estimator: error: {man}, line 2: ")


def _put_memory(files: dict):
    import fsspec

    fs = fsspec.filesystem("memory")
    for p, data in files.items():
        with fs.open(p, "wb") as f:
            f.write(data)


def _get_memory(path):
    import fsspec

    fs = fsspec.filesystem("memory")
    return fs.cat_file(path) if fs.exists(path) else None


def test_fsspec_memory_and_file_urls(logs, tmp_path, cluster):
    from distributed import Client

    files = {f"/fleet/in/{n}": (logs / n).read_bytes() for n in ("a.log", "b.log")}
    _put_memory(files)                          # the client lists the inputs ...
    with Client(cluster) as client:             # ... each worker process reads them from its own memory://
        client.run(_put_memory, files)
        res = fleet_replay(FleetOptions(inputs=["memory://fleet/in"], out_dir="memory://fleet/out",
                                        scheduler=cluster.scheduler_address, plot=False, progress=False),
                           say=lambda s: None)
        assert res.failed == 0 and [r["path"] for r in res.rows] == ["memory:///fleet/in/a.log",
                                                                     "memory:///fleet/in/b.log"]
        rows = table.read_rows(_get_memory("/fleet/out/fleet.parquet"))
        assert [r["content_hash"] for r in rows] == [r["content_hash"] for r in res.rows]
        for r in rows:
            got = [v for v in client.run(_get_memory, r["out_log"].removeprefix("memory://")).values() if v]
            assert got == [replay_bytes(tmp_path, logs / Path(r["path"]).name)]
    out = tmp_path / "out"
    res2 = fleet_replay(FleetOptions(inputs=[f"file://{logs}/*.log"], out_dir=f"file://{out}",
                                     scheduler=cluster.scheduler_address, plot=False, progress=False),
                        say=lambda s: None)
    ok = [r for r in res2.rows if r["status"] == "ok"]
    assert [Path(r["path"]).name for r in res2.rows] == ["a.log", "b.log", "bad.log"] and len(ok) == 2
    assert Path(ok[0]["out_log"]).read_bytes() == replay_bytes(tmp_path, logs / "a.log")


def test_missing_extra_says_which_to_install(tmp_path, logs):
    code = ("import sys; sys.modules['distributed'] = None; from estimator.cli import main; "
            f"sys.exit(main(['fleet', 'replay', {str(logs)!r}, '--out-dir', {str(tmp_path)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == ("estimator: error: estimator fleet needs the `fleet` extra (distributed missing): "
                                "pip install 'clutch-torque-estimator[fleet]'")


def test_streamed_accuracy_equals_evaluate(logs, monkeypatch):
    """The table's accuracy columns are evaluate()'s numbers over the whole log, whatever the blocks."""
    import estimator.service.replay as replay
    from estimator.evaluate import evaluate
    from estimator.fleet.summary import LogSummary
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    s = load_setup()
    for block in (1 << 22, 1 << 12):
        monkeypatch.setattr(replay, "BLOCK", block)
        for log in (logs / "a.log", logs / "sub" / "c.log"):
            ref = replay.run_replay([log], Pipeline.from_setup(s), collect=True)
            m = evaluate(ref.truth, ref.estimates, lags=False)
            p = Pipeline.from_setup(s)
            sm = LogSummary(p)
            replay.run_replay([log], p, collect=False, sink=sm)
            sm.finish()
            col = sm.columns()
            e = ref.estimates
            assert col["estimates"] == len(e["t"]) and col["valid_share"] == pytest.approx(e["valid"].mean())
            assert col["T_c1_mean"] == pytest.approx(e["T_c1"][e["valid"]].mean(), rel=1e-12)
            assert col["T_o_std"] == pytest.approx(e["T_o"][e["valid"]].std(), rel=1e-9)
            assert col["truth_valid_share"] == pytest.approx(m["valid_fraction"], rel=1e-12)
            for sig in ("T_c", "T_c1", "T_c2", "T_o", "T_L"):
                w = m["signals"][sig]["windows"]
                for win in ("all", "shift", "steady"):
                    want = w[win]["nrmse"]
                    got = col[f"{sig}_nrmse_{win}"]
                    assert (got is None) == (want is None), (sig, win)
                    if want is not None:
                        assert got == pytest.approx(want, rel=1e-9), (log, block, sig, win)
                assert col[f"{sig}_max_err_all"] == pytest.approx(w["all"]["max_err"], rel=1e-12)


def test_the_records_sink_gives_the_columns_of_the_tuples_sink(logs, tmp_path):
    """run_replay hands the summary the compiled kernel's packed records (LogSummary.records, read with
    numpy); a sink without `records` gets (t, id, ext, data) tuples: the same columns bit for bit, and
    the same output log bytes as a replay without a sink (compiled or plain Python)."""
    from estimator.fleet.summary import LogSummary
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import _fast_scan, run_replay
    from estimator.service.setup import load_setup

    s = load_setup()
    for log in (logs / "a.log", logs / "sub" / "c.log"):
        run_replay([log], Pipeline.from_setup(s), out_path=tmp_path / "ref.log", collect=False)
        cols = {}
        for how in ("records", "tuples"):
            p = Pipeline.from_setup(s)
            sm = LogSummary(p)
            calls = []

            def tuples(frames, sm=sm, calls=calls):
                calls.append(-1)
                sm(frames)

            class Records:
                __call__ = staticmethod(tuples)     # (plain Python: tuples, whatever the sink)

                def records(self, records, n, sm=sm, calls=calls):
                    calls.append(n)
                    sm.records(records, n)

            run_replay([log], p, out_path=tmp_path / f"{how}.log", collect=False,
                       sink=Records() if how == "records" else tuples)
            sm.finish()
            cols[how] = sm.columns()
            assert (tmp_path / f"{how}.log").read_bytes() == (tmp_path / "ref.log").read_bytes()
            records = how == "records" and _fast_scan()
            assert calls and (all(n > 0 for n in calls) if records else set(calls) == {-1})
        assert cols["records"]["has_truth"] and cols["records"]["estimates"] > 200
        assert repr(cols["records"]) == repr(cols["tuples"])
        p = Pipeline.from_setup(s)                  # no estimate log (fleet --no-logs): records all the same
        sm = LogSummary(p)
        run_replay([log], p, collect=False, sink=sm)
        sm.finish()
        assert repr(sm.columns()) == repr(cols["tuples"])


def test_json_manifest_and_recording_needs_one_setting(tmp_path, logs):
    from estimator.fleet.inputs import InputError, read_manifest

    man = tmp_path / "m.json"
    man.write_text(json.dumps({"logs": [{"path": "x/a.log", "car": "k", "recording": "r"},
                                        {"path": str(logs / "b.log"), "car": "k", "recording": "r"}]}))
    (job,) = read_manifest(str(man))
    assert job.files == (str(tmp_path / "x" / "a.log"), str(logs / "b.log")) and job.recording == "r"
    man.write_text(json.dumps([{"path": "a.log", "recording": "r", "variant": "paper"},
                               {"path": "b.log", "recording": "r", "variant": "kalman"}]))
    with pytest.raises(InputError, match=r"log 2: recording 'r': variant 'kalman' differs"):
        read_manifest(str(man))


def test_unwritable_out_dir_and_unreachable_scheduler_are_one_line(logs, tmp_path):
    from estimator.errors import EXIT_CONFIG, EXIT_LOG, EstimatorError

    (tmp_path / "file").write_text("a file, not a directory\n")
    with pytest.raises(EstimatorError, match=r"^cannot write .*file/out: ") as e:
        fleet_replay(FleetOptions(inputs=[str(logs / "a.log")], out_dir=str(tmp_path / "file" / "out"),
                                  progress=False), say=lambda s: None)
    assert e.value.exit_code == EXIT_LOG
    with pytest.raises(EstimatorError, match=r"^cannot connect to the Dask scheduler at tcp://127.0.0.1:9: ") as e:
        fleet_replay(FleetOptions(inputs=[str(logs / "a.log")], out_dir=str(tmp_path / "o"),
                                  scheduler="tcp://127.0.0.1:9", progress=False), say=lambda s: None)
    assert e.value.exit_code == EXIT_CONFIG


def test_summary_holds_a_bounded_window_not_the_log(tmp_path, monkeypatch):
    """Bounded memory per worker: over a 40 s drive with truth, replayed in 16 KiB blocks, the streamed
    accuracy never holds more than its scoring block (256 here; 8192 instants by default) and a few seconds
    of estimates and truth, however long the log."""
    import estimator.service.replay as replay
    from estimator.fleet.summary import LogSummary
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    log = tmp_path / "city.log"
    assert sim_main(["--scenario", "city-cycle", "--duration", "40", "--log", str(log)]) == 0
    monkeypatch.setattr(replay, "BLOCK", 1 << 14)
    p = Pipeline.from_setup(load_setup())
    sm = LogSummary(p, block=256)
    held = []

    def sink(frames):
        sm(frames)
        held.append(sm.acc.held())

    replay.run_replay([log], p, collect=False, sink=sink)
    sm.finish()
    n = sm.columns()["estimates"]
    assert n > 3900 and sm.acc.n_clutch > 3900 and len(held) > 50       # 40 s at 100 Hz, many blocks
    assert max(held) < 400                                              # < 4 s of 100 Hz samples
    assert sm.columns()["T_c_nrmse_shift"] is not None


def test_a_log_without_truth_is_summarised_in_batches_with_the_same_statistics(tmp_path, monkeypatch):
    """A car's log (no SimTruth): the estimates are decoded in batches of LogSummary.BATCH frames, not per
    replay block — the same counts and the same moments (to rounding) as block by block."""
    import estimator.service.replay as replay
    from estimator.fleet.summary import LogSummary
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.setup import load_setup

    log = tmp_path / "car.log"
    assert sim_main(["--scenario", "city-cycle", "--duration", "20", "--log", str(log), "--no-truth"]) == 0
    monkeypatch.setattr(replay, "BLOCK", 1 << 14)
    setup = load_setup()
    cols, decodes = {}, {}
    for batch in (1, LogSummary.BATCH):
        p = Pipeline.from_setup(setup)
        sm = LogSummary(p)
        sm.BATCH = batch
        calls = []
        real = sm._estimates
        sm._estimates = lambda records, n, real=real, calls=calls: (calls.append(n), real(records, n))

        class Blocks:       # the plain-Python replay hands 16,384 frames a block: cut into replay-sized ones
            def __call__(self, frames, sm=sm):      # (after an OutputTorqueEst: a step is never split)
                a = 0
                for k, f in enumerate(frames):
                    if k - a >= 1024 and f[1] == sm.oid:
                        sm(frames[a:k + 1])
                        a = k + 1
                sm(frames[a:])

            records = sm.records

        replay.run_replay([log], p, collect=False, sink=Blocks())
        sm.finish()
        cols[batch], decodes[batch] = sm.columns(), calls
    per_block, batched = cols[1], cols[LogSummary.BATCH]
    assert per_block["has_truth"] is False and per_block["estimates"] > 1900
    assert len(decodes[LogSummary.BATCH]) < len(decodes[1]) / 4                    # far fewer decodes
    assert max(decodes[LogSummary.BATCH]) < LogSummary.BATCH + max(decodes[1]) + 1  # bounded: one batch
    assert batched["estimates"] == per_block["estimates"]
    assert batched["valid_share"] == per_block["valid_share"]
    for k, v in per_block.items():
        if isinstance(v, float):
            assert batched[k] == pytest.approx(v, rel=1e-9, abs=1e-9), k


def _worker_state():
    import dask

    from estimator.fleet import task

    return {"setups": len(task._SETUPS), "profile": dask.config.get("distributed.worker.profile.enabled"),
            "monitor": dask.config.get("distributed.worker.memory.monitor-interval")}


def test_own_cluster_workers_warm_before_the_first_task(logs, tmp_path):
    """The command's LocalCluster: workers with its quieter monitors, each warmed (setups loaded, a log's
    head replayed) by the fleet's start-up, before any task; a warm-up never fails the fleet."""
    from distributed import Client

    from estimator.fleet.run import LOCAL_CONFIG, _warm, local_cluster
    from estimator.fleet.settings import SetupSpec
    from estimator.fleet.task import warm_up

    with local_cluster(1) as lc, Client(lc) as c:
        (before,) = c.run(_worker_state).values()
        assert before == {"setups": 0, "profile": LOCAL_CONFIG["distributed.worker.profile.enabled"],
                          "monitor": LOCAL_CONFIG["distributed.worker.memory.monitor-interval"]}
        bad = SetupSpec(calibration=str(tmp_path / "no-such.toml"))
        (info,) = c.run(_warm, [SetupSpec(), bad], str(logs / "a.log")).values()
        assert info["warm_s"] >= info["import_s"] > 0 and info["compiled"] in (True, False)
        (after,) = c.run(_worker_state).values()
        assert after["setups"] == 1                        # the default setup; the bad one left to its task
        # (on the worker: a warm-up quiets the process's estimator loggers, as a worker wants)
        (imports,) = c.run(warm_up, [SetupSpec()], str(tmp_path / "missing.log")).values()
        assert imports >= 0.0


def test_largest_logs_are_submitted_first(tmp_path):
    from estimator.fleet.inputs import Job
    from estimator.fleet.run import _largest_first

    sizes = {"a.log": 10, "b.log": 3000, "c.log": 200}
    for name, n in sizes.items():
        (tmp_path / name).write_bytes(b"x" * n)
    work = [(Job(files=(str(tmp_path / n),)), None, "") for n in sorted(sizes)]
    work.append((Job(files=("memory://fleet/d.log",)), None, ""))
    assert _largest_first(work) == [1, 2, 0, 3]


def test_the_fleet_figure_groups_the_replayed_logs(logs, tmp_path, cluster):
    pytest.importorskip("matplotlib")
    from estimator.fleet.plot import fleet_figure

    out = str(tmp_path / "out")
    res = fleet_replay(FleetOptions(inputs=[str(logs)], out_dir=out, scheduler=cluster.scheduler_address,
                                    progress=False), say=lambda s: None)
    png = Path(res.files["figure"]).read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
    ok = [r for r in res.rows if r["status"] == "ok"]
    assert len(ok) == 3 and all(r["T_c_nrmse_shift"] is not None for r in ok)     # sim logs carry truth
    # grouped by a column of the table: one box per car value; only failed rows: no figure at all
    by_car = fleet_figure([dict(r, car=f"car{i % 2}") for i, r in enumerate(ok)], group_by="car")
    assert by_car is not None and by_car.startswith(b"\x89PNG") and by_car != png
    assert fleet_figure([r for r in res.rows if r["status"] != "ok"]) is None
