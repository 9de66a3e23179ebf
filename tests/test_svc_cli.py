"""CLI contract: error paths (one line, exit != 0, no traceback), replay of real candump output,
vehicle-sim logs, check-config of the production DBCs, and the estimator/vehicle_sim import wall."""
from __future__ import annotations

import ast
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from estimator.cli import main as estimator_main
from vehicle_sim.cli import main as sim_main
from test_bus_shared import SHARED

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = SHARED / "candump-samples"
SHARED_DBC = ROOT / "dbc" / "opendbc"      # the production DBCs, packaged
SAMPLE_LOGS = sorted(p for p in SAMPLES.glob("*") if p.name not in ("README.md", "candump-help.txt")) \
    if SAMPLES.is_dir() else []


def run(capsys, fn, *argv):
    code = fn(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, prog: str = "estimator") -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert lines and lines[-1].startswith(f"{prog}: error: "), err
    return lines[-1]


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("sim") / "upshift.log"
    assert sim_main(["--scenario", "upshift-1-2", "--seed", "2", "--log", str(p)]) == 0
    return p


# ------------------------------------------------------------------------------------- vehicle-sim
def test_list_scenarios(capsys):
    code, out, _ = run(capsys, sim_main, "--list-scenarios")
    names = out.split()
    assert code == 0 and "upshift-1-2" in names and len(names) >= 5


def test_sim_log_is_candump_from_zero_with_right_crcs_and_truth(sim_log, tmp_path):
    from dbc.codec import Codec
    from estimator.service.io import open_log
    frames = list(open_log(sim_log))
    assert 0 <= frames[0].timestamp < 0.02 and frames[-1].timestamp > 2.5
    codec = Codec()
    specs = [codec.message(m.arbitration_id) for m in frames]
    assert all(len(m.data) == s.length and s.e2e.check(m.data) for m, s in zip(frames, specs))
    names = {s.name for s in specs}
    assert {"SimTruthClutch", "SimTruthDriveline", "EngineData", "WheelSpeeds"} <= names
    no_truth = tmp_path / "nt.log"
    assert sim_main(["--scenario", "upshift-1-2", "--log", str(no_truth), "--no-truth"]) == 0
    assert not {m.arbitration_id for m in open_log(no_truth)} & {0x7A0, 0x7A1}


def test_sim_other_format_by_extension(tmp_path):
    import can

    p = tmp_path / "x.asc"
    assert sim_main(["--scenario", "upshift-1-2", "--duration", "0.5", "--log", str(p)]) == 0
    assert sum(1 for _ in can.LogReader(str(p))) > 200


@pytest.mark.parametrize("argv,frag", [
    (["--scenario", "nope", "--log", "/tmp/x.log"], "unknown scenario"),
    (["--scenario", "launch"], "give --log FILE, or a bus: -i/--interface"),
    (["--scenario", "launch", "--log", "/tmp/x.log", "--interface", "virtual"], "--interface is for a bus"),
    (["--scenario", "launch", "--log", "/no/such/dir/x.log"], "no such directory"),
    (["--scenario", "launch", "--interface", "nosuchbus", "--channel", "x"], "cannot open"),
])
def test_sim_errors_one_line(capsys, monkeypatch, tmp_path, argv, frag):
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))          # no ~/.canrc of the machine
    code, _out, err = run(capsys, sim_main, *argv)
    assert code != 0 and frag in one_line_error(err, "vehicle-sim")


# ------------------------------------------------------------------------------------------ replay
def test_replay_writes_candump_csv_and_report(capsys, sim_log, tmp_path):
    out, csvp, rep = tmp_path / "est.log", tmp_path / "est.csv", tmp_path / "rep"
    code, stdout, err = run(capsys, estimator_main, "replay", sim_log, "--out", out, "--csv", csvp,
                            "--report", rep, "--variant", "paper")
    assert code == 0, err
    from estimator.service.io import open_log

    frames = list(open_log(out))
    ids = {m.arbitration_id for m in frames}
    assert ids == {0x300, 0x301, 0x310, 0x302, 0x312, 0x314}  # + bounds, diagnostics, plausibility
    assert frames[0].timestamp < 0.1 and frames[-1].timestamp < 3.1          # input log's time base
    assert all(line.count("#") == 1 and line.startswith("(") for line in out.read_text().splitlines())
    rows = list(csv.DictReader(csvp.open()))
    assert len(rows) == sum(m.arbitration_id == 0x300 for m in frames) > 250
    assert "T_c" in stdout and (rep / "metrics.json").is_file()
    assert "x real time" in err


@pytest.mark.skipif(not SAMPLE_LOGS, reason="no /work/shared/data/candump-samples")
@pytest.mark.parametrize("log", SAMPLE_LOGS, ids=lambda p: p.name)
def test_every_candump_sample_replays_and_says_no_frames_of_ours(capsys, tmp_path, log):
    code, _out, err = run(capsys, estimator_main, "replay", log, "--out", tmp_path / "o.log",
                          "--variant", "paper")
    assert code == 0 and "Traceback" not in err
    assert "none is an input of the signal map" in err
    assert (tmp_path / "o.log").read_text() == ""


def test_replay_multi_channel_choice(capsys, tmp_path):
    log = SAMPLES / "dash-l-any.log"
    if not log.exists():
        pytest.skip("no samples")
    code, _o, err = run(capsys, estimator_main, "replay", log, "--channel", "vcan1", "--variant", "paper")
    assert code == 0 and "1 frames read" in err


@pytest.mark.parametrize("what", ["missing", "directory", "binary"])
def test_unreadable_log_is_exit_3(capsys, tmp_path, what):
    p = tmp_path / "x.log"
    if what == "directory":
        p.mkdir()
    elif what == "binary":
        p.write_bytes(bytes(range(256)) * 50)
    code, _o, err = run(capsys, estimator_main, "replay", p)
    assert code == 3 and "x.log" in one_line_error(err)


# ------------------------------------------------------------------------------- config / check-config
def _cfg(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,frag", [
    ('[files]\ndbc = "/no/such.dbc"\n', "cannot read DBC"),
    ('[files]\ndbc = "garbage.dbc"\n', "invalid DBC"),
    ('[files]\nsignal_map = "bad_map.toml"\n', "not in the DBC"),
    ('[tx]\nperiod = 5\n', "tx.period"),
    ('[tx]\nmode = 3\n', "tx.mode"),
    ('[bus]\nbitrate_chek = "warn"\n', "unknown key 'bitrate_chek'"),
    ('[estimator\n', "invalid TOML"),
    ('[files]\ncalibration = "/no/cal.toml"\n', "calibration"),
])
def test_check_config_errors(capsys, tmp_path, text, frag):
    (tmp_path / "garbage.dbc").write_text("BO_ this is not a dbc\n\x00\x01")
    (tmp_path / "bad_map.toml").write_text(
        '[measurements.omega_e]\nsignal = "EngineData.NoSuchSignal"\nunit = "rpm"\n'
        '[measurements.omega_t]\nsignal = "TransmissionSpeeds.TurbineSpeed"\nunit = "rpm"\n')
    code, _o, err = run(capsys, estimator_main, "check-config", _cfg(tmp_path, text))
    assert code == 2 and frag in one_line_error(err)


def test_check_config_default_and_examples(capsys):
    for f in [None, ROOT / "deploy/examples/gateway.toml", ROOT / "deploy/examples/vcan0.toml"]:
        code, out, err = run(capsys, estimator_main, "check-config", *([f] if f else []))
        assert code == 0, err
        assert "can estimate: T_c yes, T_c1/T_c2 yes, T_o yes, T_L yes" in out


@pytest.mark.skipif(not SHARED_DBC.is_dir(), reason="no production DBCs")
def test_check_config_production_dbcs(capsys, tmp_path):
    hy = _cfg(tmp_path, f'[files]\ndbc = "{SHARED_DBC}/hyundai_2015_ccan.dbc"\n'
                        'signal_map = "hyundai_2015_ccan"\n[estimator]\ne2e = false\n')
    code, out, err = run(capsys, estimator_main, "check-config", hy)
    assert code == 0, err
    assert "T_c yes" in out and "omega_out: not mapped" in out       # says what is missing
    ford = tmp_path / "ford.toml"
    ford.write_text(f'[files]\ndbc = "{SHARED_DBC}/ford_lincoln_base_pt.dbc"\n'
                    'signal_map = "ford_lincoln_base_pt"\n[estimator]\ne2e = false\n')
    code, out, err = run(capsys, estimator_main, "check-config", ford)
    assert code == 2 and "omega_t: not mapped" in err and "T_c no" in err   # the clear list
    one_line_error(err)


def test_run_unknown_interface_and_bad_values(capsys):
    code, _o, err = run(capsys, estimator_main, "run", "--interface", "nosuchbus", "--channel", "x",
                        "--variant", "paper")
    assert code == 4 and "unknown CAN interface" in one_line_error(err)
    code, _o, err = run(capsys, estimator_main, "run", "--interface", "virtual", "--period", "0.0001")
    assert code == 2 and "tx.period" in one_line_error(err)


def test_entry_points_as_processes(sim_log):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "estimator", "replay", "/no/such.log"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "vehicle_sim", "--list-scenarios"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "upshift-1-2" in r.stdout


# ------------------------------------------------------------------------------------- import wall
def test_estimator_never_imports_vehicle_sim():
    offenders = []
    for py in (ROOT / "estimator").rglob("*.py"):
        for node in ast.walk(ast.parse(py.read_text(), str(py))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{py.relative_to(ROOT)}:{node.lineno} {n}" for n in names
                          if n == "vehicle_sim" or n.startswith("vehicle_sim.")]
    assert offenders == []


def test_sim_sends_on_a_bus(capsys):
    import can

    rx = can.Bus(interface="virtual", channel="sim-cli-bus")
    try:
        code, _o, err = run(capsys, sim_main, "--scenario", "upshift-1-2", "--duration", "0.5",
                            "--interface", "virtual", "--channel", "sim-cli-bus", "--speed", "0")
        got = []
        while (m := rx.recv(0.05)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    assert code == 0 and "sent" in err
    assert len(got) > 200 and {0x100, 0x110, 0x111, 0x120, 0x7A0} <= {m.arbitration_id for m in got}


@pytest.mark.parametrize("opt", ["--out", "--csv"])
def test_unwritable_outputs_are_exit_3(capsys, sim_log, tmp_path, opt):
    code, _o, err = run(capsys, estimator_main, "replay", sim_log, opt, tmp_path / "no" / "dir" / "x",
                        "--variant", "paper")
    assert code == 3 and "cannot write" in one_line_error(err)


def test_extended_id_twin_of_an_input_is_not_an_input():
    import can

    from test_svc_pipeline import FRAMES, make

    p = make()
    m = FRAMES[0]
    p.on_frame(can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, data=m.data,
                           is_extended_id=True))
    assert p.stats["frames_ignored"] == 1 and p.stats["frames_input"] == 0


def test_replay_survives_garbage_truncated_and_corrupt_lines(capsys, sim_log, tmp_path):
    lines = sim_log.read_text().splitlines(keepends=True)
    bad = lines[:300] + ["garbage that is no frame\n", "(12.5) vcan0 10", "\x00\xff\n",
                         "DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 3)\n"]
    for i, ln in enumerate(lines[300:600]):         # flip a data byte of every 7th frame: CRC errors
        if i % 7 == 0 and "#" in ln:
            head, data = ln.rstrip("\n").split("#")
            ln = f"{head}#{data[:4]}{(int(data[4:6], 16) ^ 0x5A):02X}{data[6:]}\n"
        bad.append(ln)
    p = tmp_path / "bad.log"
    p.write_text("".join(bad + lines[600:]))
    code, _o, err = run(capsys, estimator_main, "replay", p, "--out", tmp_path / "o.log", "--variant", "paper")
    assert code == 0 and "Traceback" not in err
    assert "rejected" in err and "'crc':" in err and "dropcount_lines" in err


def test_pipeline_never_raises_on_random_frames():
    import random

    import can

    from test_svc_pipeline import make

    rnd = random.Random(7)
    p = make()
    ids = sorted(p.inputs.input_ids) + [0x300, 0x7A0, 0x123]
    t = 0.0
    for _ in range(5000):
        t += rnd.random() * 0.004 - 0.0005          # mostly forward, sometimes a little back
        n = rnd.choice([0, 1, 7, 8, 8, 8, 12, 64])
        p.on_frame(can.Message(timestamp=t, arbitration_id=rnd.choice(ids), is_extended_id=False,
                               data=bytes(rnd.getrandbits(8) for _ in range(n)), is_fd=n > 8))
        if rnd.random() < 0.05:
            p.on_tick(t + rnd.random() * 0.1)
    assert p.stats["frames_rejected"] > 1000 and p.stats["late_frames"] > 0


def test_report_command(capsys, sim_log, tmp_path):
    code, out, err = run(capsys, estimator_main, "report", sim_log, "--out", tmp_path / "r", "--no-plots")
    assert code == 0, err
    assert "T_c1" in out and (tmp_path / "r" / "metrics.json").is_file()
    nt = tmp_path / "nt.log"
    assert sim_main(["--scenario", "upshift-1-2", "--duration", "1", "--log", str(nt), "--no-truth"]) == 0
    code, _o, err = run(capsys, estimator_main, "report", nt)
    assert code == 2 and "no SimTruth frames" in one_line_error(err)
