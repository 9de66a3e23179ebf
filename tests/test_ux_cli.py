"""Issue 14 CLI conventions: python-can's flags and configuration, --version, global options after the
subcommand, `-` for stdin/stdout, --out-dir, plot, report without truth, errors with file and line,
packaged production DBCs, progress bars only on a terminal."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ttyutil import pty_run

from estimator.cli import main as est_main
from vehicle_sim.cli import main as sim_main

ROOT = Path(__file__).resolve().parents[1]
ESTIMATOR = [sys.executable, "-m", "estimator"]


def run(capsys, *argv):
    code = est_main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("ux") / "up.log"
    assert sim_main(["--scenario", "upshift-1-2", "--log", str(p)]) == 0
    return p


@pytest.fixture
def no_pycan_config(monkeypatch, tmp_path):
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    import can

    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "none.conf")])


# --------------------------------------------------------------------------- flags and configuration
def test_version_and_global_options_after_the_subcommand(capsys, sim_log, tmp_path):
    with pytest.raises(SystemExit) as e:
        est_main(["--version"])
    out, _ = capsys.readouterr()
    assert e.value.code == 0 and out.startswith("estimator 0.")
    # --debug / --log-level after the subcommand as before it
    code, _o, err = run(capsys, "replay", sim_log, "--out", tmp_path / "a.log", "--log-level", "error",
                        "--debug")
    assert code == 0
    code, _o, _e = run(capsys, "--debug", "--log-level", "error", "replay", sim_log, "--out", tmp_path / "b.log")
    assert code == 0 and (tmp_path / "a.log").read_bytes() == (tmp_path / "b.log").read_bytes()


def test_bare_run_says_what_to_pass_instead_of_waiting(capsys, no_pycan_config):
    t0 = time.monotonic()
    code, _o, err = run(capsys, "run")
    assert code == 2 and time.monotonic() - t0 < 10
    assert "no CAN interface and channel configured" in err and "-i socketcan -c can0" in err
    assert err.count("\n") == 1


def test_python_can_configuration_is_the_fallback_below_flags_and_toml(no_pycan_config, monkeypatch, tmp_path):
    from estimator.canconfig import require_bus, with_python_can_fallback
    from estimator.config import load_config

    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    c = with_python_can_fallback(load_config())
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("virtual", "from-env", 250000)
    require_bus(c)
    toml = tmp_path / "c.toml"
    toml.write_text('[bus]\ninterface = "virtual"\nchannel = "from-toml"\n')
    c = with_python_can_fallback(load_config(toml))
    assert c.bus.channel == "from-toml" and c.bus.bitrate == 250000      # TOML wins, bitrate from env
    c = with_python_can_fallback(load_config(toml, {"bus": {"channel": "from-flag"}}))
    assert c.bus.channel == "from-flag"
    # ~/.canrc (python-can's file) with an extra key: into bus.kwargs
    rc = tmp_path / "canrc"
    rc.write_text("[default]\ninterface = virtual\nchannel = from-file\nreceive_own_messages = True\n")
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE"):
        monkeypatch.delenv(k)
    import can

    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(rc)])
    c = with_python_can_fallback(load_config())
    assert c.bus.channel == "from-file" and c.bus.kwargs == {"receive_own_messages": True}


def test_python_can_bus_flags_reach_the_bus(monkeypatch, capsys):
    """-i/-c/-b/--fd/--data-bitrate/--bus-kwargs as python-can's tools take them, passed to can.Bus."""
    import can

    from estimator.service import daemon

    seen = {}

    def fake_bus(**kw):
        seen.update(kw)
        raise can.CanError("stop here")

    monkeypatch.setattr(daemon.can, "Bus", fake_bus)
    code, _o, err = run(capsys, "run", "-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--fd",
                        "--data-bitrate", "2000000", "--bus-kwargs", "app_name=cte", "serial=1234")
    assert code == 4 and "stop here" in err
    assert seen["interface"] == "pcan" and seen["channel"] == "PCAN_USBBUS1" and seen["bitrate"] == 500000
    assert seen["fd"] is True and seen["data_bitrate"] == 2000000
    assert seen["app_name"] == "cte" and seen["serial"] == 1234


def test_vehicle_sim_interface_with_log_is_an_error(capsys, tmp_path):
    code = sim_main(["--scenario", "launch", "--log", str(tmp_path / "x.log"), "-i", "virtual"])
    _o, err = capsys.readouterr()
    assert code == 2 and "--interface is for a bus" in err and not (tmp_path / "x.log").exists()


# ------------------------------------------------------------------------------ stdin / stdout, --out
def test_replay_stdin_to_stdout_streams_estimates_as_computed(sim_log, tmp_path):
    """candump lines piped in slowly; estimate frames come out before the input ends."""
    ref = tmp_path / "ref.log"
    assert est_main(["replay", str(sim_log), "--out", str(ref)]) == 0
    p = subprocess.Popen(ESTIMATOR + ["replay", "-", "--out", "-"], cwd=ROOT, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = sim_log.read_text().splitlines(keepends=True)
    half = len(lines) // 2
    p.stdin.write("".join(lines[:half]))
    p.stdin.flush()
    first = p.stdout.readline()            # output while the input is still open
    assert first.startswith("(") and "#" in first
    p.stdin.write("".join(lines[half:]))
    p.stdin.close()
    rest = p.stdout.read()
    assert p.wait(60) == 0
    assert first + rest == ref.read_text()     # the same frames as the file replay
    assert "estimator replay:" in p.stderr.read()


def test_out_dir_and_the_deprecated_out_alias(capsys, sim_log, tmp_path):
    code, out, err = run(capsys, "report", sim_log, "--out-dir", tmp_path / "r1", "--no-plots")
    assert code == 0 and (tmp_path / "r1" / "metrics.json").exists() and "deprecated" not in err
    code, out, err = run(capsys, "report", sim_log, "--out", tmp_path / "r2", "--no-plots")
    assert code == 0 and (tmp_path / "r2" / "metrics.json").exists()
    assert "--out DIR is deprecated here, use --out-dir DIR" in err and err.count("deprecated") == 1


def test_report_without_truth_says_it_can_still_plot(capsys, tmp_path):
    p = tmp_path / "nt.log"
    assert sim_main(["--scenario", "launch", "--duration", "2", "--no-truth", "--log", str(p)]) == 0
    capsys.readouterr()
    code, _o, err = run(capsys, "report", p, "--no-plots")
    assert code == 2 and "no SimTruth frames" in err and f"estimator plot {p}" in err
    assert err.count("\n") == 1


# ------------------------------------------------------------------------------------------- plot
def test_plot_estimate_log_with_and_without_truth(capsys, sim_log, tmp_path):
    pytest.importorskip("matplotlib")
    est = tmp_path / "est.log"
    assert est_main(["replay", str(sim_log), "--out", str(est)]) == 0
    code, _o, err = run(capsys, "plot", est, "--out-dir", tmp_path / "f", "--out", tmp_path / "page.svg")
    assert code == 0, err
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    # torques from the estimate frames; the estimate log has no inputs, so no speed figures
    assert names == ["fig2_T_c.png", "fig4_T_c1.png", "fig5_T_c2.png", "fig6_T_o.png", "figL_T_L.png"]
    svg = (tmp_path / "page.svg").read_text()
    assert "estimate, invalid" in svg and "torque phase" not in svg        # no truth: no phases from it
    code, _o, err = run(capsys, "plot", est, "--truth", sim_log, "--out", tmp_path / "t.svg")
    svg = (tmp_path / "t.svg").read_text()
    assert code == 0 and "actual (plant)" in svg and "torque phase" in svg and "inertia phase" in svg
    # an input-only log is replayed first: speeds from the bus, shifts from the gear signals
    code, _o, err = run(capsys, "plot", sim_log, "--out-dir", tmp_path / "g", "--format", "pdf")
    assert code == 0 and len(list((tmp_path / "g").glob("fig*.pdf"))) == 8


def test_plot_errors_are_one_line(capsys, sim_log, tmp_path):
    code, _o, err = run(capsys, "plot", sim_log)
    assert code == 2 and "--out FILE" in err
    code, _o, err = run(capsys, "plot", sim_log, "--out", tmp_path / "x.jpg")
    assert code == 2 and ".png, .svg or .pdf" in err
    empty = tmp_path / "other.log"
    empty.write_text("(0.000000) can0 7FF#00\n")
    code, _o, err = run(capsys, "plot", empty, "--out", tmp_path / "x.png")
    assert code == 3 and "nothing to plot" in err and err.count("\n") == 1


# ------------------------------------------------------------------------------------------ errors
def test_errors_name_file_line_and_field(capsys, tmp_path):
    from estimator import errors
    from estimator.calibration import CalibrationError, default_calibration_path, load_calibration
    from estimator.config import ConfigError
    from estimator.service.io import LogError as IoLogError
    from estimator.service.replay import LogError as ReplayLogError
    from estimator.service.setup import SetupError
    from estimator.service.signal_map import SignalMapError, load_signal_map

    assert IoLogError is ReplayLogError is errors.LogError                 # one LogError
    for cls in (ConfigError, CalibrationError, SignalMapError, SetupError, errors.LogError, errors.BusError):
        assert issubclass(cls, errors.EstimatorError)
    cfg = tmp_path / "c.toml"
    cfg.write_text('# comment\n[bus]\nchannel = "can0"\n\n[tx]\nmode = "period"\nperiod = 5.0\n')
    code, _o, err = run(capsys, "check-config", cfg)
    assert code == 2 and f"{cfg}, line 7: tx.period must be in [0.001, 1], got 5" in err
    cal = tmp_path / "cal.toml"
    cal.write_text(default_calibration_path().read_text().replace("J_e = ", "J_e = -", 1))
    line = next(i for i, ln in enumerate(cal.read_text().splitlines(), 1) if ln.startswith("J_e = -"))
    with pytest.raises(CalibrationError, match=rf"{cal}, line {line}: calibration \[driveline\] J_e = -0.2: outside its range"):
        load_calibration(cal)
    smap = tmp_path / "m.toml"
    smap.write_text('[map]\nname = "x"\n\n[measurements.omega_e]\nsignal = "EngineData.EngineSpeed"\n'
                    'unit = "furlong"\n')
    with pytest.raises(SignalMapError, match=rf"signal map {smap}, line 6: measurements.omega_e: unknown unit"):
        load_signal_map(smap)


# -------------------------------------------------------------------------------- packaged DBCs
def test_production_dbcs_are_packaged_and_maps_find_them(capsys):
    from dbc import packaged_dbcs, resolve_dbc

    assert packaged_dbcs() == ["clutch_torque.dbc", "opendbc/ford_lincoln_base_pt.dbc",
                               "opendbc/hyundai_2015_ccan.dbc"]
    assert (resolve_dbc("opendbc/hyundai_2015_ccan.dbc").parent / "LICENSE-opendbc").is_file()
    # the call the Hyundai map's comment documents
    code, out, err = run(capsys, "check-config", "--signal-map", "hyundai_2015_ccan")
    assert code == 0 and "DBC opendbc/hyundai_2015_ccan.dbc: ok" in out and "T_c yes" in out
    code, out, err = run(capsys, "check-config", "--signal-map", "ford_lincoln_base_pt")
    assert code == 2 and "omega_t: not mapped" in err
    for m in (ROOT / "estimator" / "data" / "signal_maps").glob("*.toml"):
        assert "/work/" not in m.read_text()
    code, _o, err = run(capsys, "check-config", "--dbc", "nope.dbc")
    assert code == 2 and "packaged DBCs: clutch_torque.dbc, opendbc/" in err


def test_config_names_a_packaged_dbc(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[files]\ndbc = "opendbc/hyundai_2015_ccan.dbc"\nsignal_map = "hyundai_2015_ccan"\n')
    code, out, _e = run(capsys, "check-config", cfg)
    assert code == 0 and "T_c yes" in out


# ------------------------------------------------------------------------------------------ progress
def test_progress_only_on_a_terminal_and_never_under_systemd(monkeypatch):
    pytest.importorskip("rich")
    from estimator import progress

    class Tty:
        def isatty(self):
            return True

        def write(self, s):
            pass

        def flush(self):
            pass

    for k in ("JOURNAL_STREAM", "INVOCATION_ID", "CTE_NO_PROGRESS"):
        monkeypatch.delenv(k, raising=False)
    assert progress.enabled(Tty())
    assert not progress.enabled(open(os.devnull, "w"))
    monkeypatch.setenv("INVOCATION_ID", "x")
    assert not progress.enabled(Tty())
    monkeypatch.delenv("INVOCATION_ID")
    monkeypatch.setenv("JOURNAL_STREAM", "8:1")
    assert not progress.enabled(Tty())


def test_replay_progress_bar_in_a_pseudo_terminal(sim_log, tmp_path):
    """On a terminal the replay shows a bar (rate + ETA) on stderr; through a pipe none."""
    pytest.importorskip("rich")
    big = tmp_path / "big.log"
    assert sim_main(["--scenario", "city-cycle", "--duration", "60", "--log", str(big)]) == 0
    env = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "INVOCATION_ID")}
    code, text = pty_run(ESTIMATOR + ["replay", str(big), "--out", str(tmp_path / "o.log")], env, ROOT, 120)
    assert code == 0
    assert "replay" in text and "s of log" in text and "ETA" in text and "real time" in text
    r = subprocess.run(ESTIMATOR + ["replay", str(sim_log), "--out", str(tmp_path / "p.log")], cwd=ROOT,
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0 and "ETA" not in r.stderr and r.stderr.count("\n") == 1
