"""Fault campaign, configuration (issue 12 failure 6, item 6): setups that passed `check-config` and then
failed. Now `check-config` refuses them in one line (exit 2), and what it accepts runs: it replays a short
synthetic drive through the setup itself (every variant) before it says ok."""
from __future__ import annotations

import tomllib

import pytest

from faultlib import EXIT_CONFIG, EXIT_OK, INPUT_IDS, ROOT, estimator, replay

CAL = ROOT / "estimator" / "data" / "default_calibration.toml"
SHARED_DBC = ROOT / "dbc" / "opendbc"      # the production DBCs ship with the package


def _file(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def _cal_with(tmp_path, section, key, value):
    text = CAL.read_text()
    lines = text.splitlines()
    sec, out, done = None, [], False
    for ln in lines:
        if ln.startswith("["):
            sec = ln.strip("[] ")
        if sec == section and ln.split("=")[0].strip() == key:
            ln, done = f"{key} = {value}", True
        out.append(ln)
    assert done, (section, key)
    return _file(tmp_path, "cal.toml", "\n".join(out) + "\n")


def check(*argv):
    r = estimator("check-config", *argv)
    r.assert_clean()
    return r


def error_line(r) -> str:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("estimator: error: ")][-1]


@pytest.mark.parametrize("key", ["clutch_id", "output_id", "status_id"])
@pytest.mark.parametrize("can_id", INPUT_IDS, ids=lambda i: f"0x{i:X}")
def test_a_transmit_id_equal_to_an_input_id_is_refused(tmp_path, drive_log, key, can_id):
    """Issue 12.6: 16 of 280 fuzzed configs had a [tx] ID equal to an input: 0 % valid estimates after."""
    cfg = _file(tmp_path, "c.toml", f"[tx]\n{key} = {can_id}\n")
    r = check(cfg)
    assert r.code == EXIT_CONFIG and f"tx.{key} = 0x{can_id:X} is the ID of the input message" in error_line(r)
    r = replay(drive_log, tmp_path, "--config", cfg)
    assert r.code == EXIT_CONFIG and f"tx.{key}" in error_line(r)


@pytest.mark.parametrize("section,key,value,frag", [
    ("driveline", "r_w", "1e308", "[driveline] r_w = 1e308: outside its range [0.1, 2] m"),
    ("driveline", "i_f", "1e308", "[driveline] i_f = 1e308: outside its range [1, 20]"),
    ("improved", "slope_filter_powertrain", "1.1", "slope_filter_powertrain = 1.1: outside its range (0, 1]"),
    ("improved", "slope_filter_wheels", "1.1", "slope_filter_wheels = 1.1: outside its range (0, 1]"),
    ("improved", "slope_filter_powertrain", "463.9", "outside its range (0, 1]"),   # was an IndexError
    ("driveline", "J_t", "1e-300", "[driveline] J_t = 1e-300: outside its range [0.001, 5] kg m^2"),
    ("validity", "timeout", "1e-9", "[validity] timeout = 1e-9: outside its range"),
])
def test_calibrations_that_overflowed_are_refused_naming_key_and_range(tmp_path, drive_log, section, key,
                                                                        value, frag):
    """Issue 12.6: i_f or r_w = 1e308 were accepted, then replay exited 1 with OverflowError."""
    cal = _cal_with(tmp_path, section, key, value)
    r = check("--calibration", cal)
    assert r.code == EXIT_CONFIG and frag in error_line(r)
    r = replay(drive_log, tmp_path, "--calibration", cal)
    assert r.code == EXIT_CONFIG and frag in error_line(r)


def test_a_misspelt_calibration_key_is_a_warning_naming_the_nearest_key(tmp_path, drive_log):
    text = CAL.read_text().replace("omega_n_c = 300.0", "omega_nc = 250.0")
    cal = _file(tmp_path, "cal.toml", text)
    r = check("--calibration", cal)
    assert r.code == EXIT_OK
    assert "calibration [improved] omega_nc: unknown key, ignored (did you mean omega_n_c?)" in r.stderr
    r = replay(drive_log, tmp_path, "--calibration", cal)
    assert r.code == EXIT_OK and "did you mean omega_n_c?" in r.stderr


def test_a_bad_kalman_table_in_a_calibration_is_refused_before_the_work(tmp_path, drive_log):
    """A calibration's own [kalman] table is read by the kalman variant: check-config runs every variant,
    and replay --variant kalman refuses it in one line (it was an internal error at the pipeline's start)."""
    cal = _file(tmp_path, "cal.toml", CAL.read_text() + "\n[kalman]\nno_such_tuning = 1.0\n")
    r = check("--calibration", cal)
    assert r.code == EXIT_CONFIG and "trial (kalman)" in error_line(r) and "no_such_tuning" in error_line(r)
    r = replay(drive_log, tmp_path, "--calibration", cal, "--variant", "kalman")
    assert r.code == EXIT_CONFIG and "no_such_tuning" in error_line(r)
    assert replay(drive_log, tmp_path, "--calibration", cal).code == EXIT_OK       # improved does not read it


def test_check_config_runs_a_trial_of_every_variant(tmp_path):
    r = check()
    assert r.code == EXIT_OK
    for v in ("improved (configured)", "paper", "kalman"):
        line = next(ln for ln in r.stdout.splitlines() if ln.startswith(f"trial {v}:"))
        assert "0 rejected" in line and "% valid" in line and "state ok" in line, line


def test_a_car_only_calibration_passes_check_config_and_replays_as_the_packaged_one(tmp_path, drive_log, clean):
    """Issue 11.1 through the CLI: only [driveline], [vehicle], [torque_converter] given."""
    d = tomllib.loads(CAL.read_text())
    text = CAL.read_text().split("\n[uio]\n")[0]
    assert set(tomllib.loads(text)) == {"driveline", "vehicle", "torque_converter"} <= set(d)
    cal = _file(tmp_path, "car.toml", text)
    assert check("--calibration", cal).code == EXIT_OK
    r = replay(drive_log, tmp_path, "--calibration", cal)
    assert r.code == EXIT_OK
    assert [f for f in r.frames if f.can_id != 0x310] == [f for f in clean["kernel"].frames if f.can_id != 0x310]


@pytest.mark.skipif(not (SHARED_DBC / "hyundai_2015_ccan.dbc").exists(), reason="no production DBCs")
def test_a_production_dbc_setup_runs_its_trial_and_says_what_is_not_valid(tmp_path):
    """Hyundai C-CAN through its map: the trial runs (frames encoded on that DBC, its own alive counters),
    T_c becomes valid and the outputs that bus cannot give are said to be not available (issue 11.4/11.6:
    no output-shaft speed on that bus)."""
    cfg = _file(tmp_path, "hy.toml", f'[files]\ndbc = "{SHARED_DBC}/hyundai_2015_ccan.dbc"\n'
                                     'signal_map = "hyundai_2015_ccan"\n')
    r = check(cfg)
    assert r.code == EXIT_OK, r.stderr
    trial = next(ln for ln in r.stdout.splitlines() if ln.startswith("trial improved (configured):"))
    assert "0 rejected" in trial
    assert "no estimate became valid" not in r.stdout
    assert "(T_c " in trial and "T_c1/T_c2 not available, T_o not available" in trial
    assert " 0 % valid" not in trial


@pytest.mark.parametrize("which", [0, 1], ids=["all-keys-at-lower-end", "all-keys-at-upper-end"])
def test_a_calibration_at_the_ends_of_every_range_is_accepted_and_runs(tmp_path, drive_log, which):
    """The ranges are narrow enough that a calibration inside them runs: every numeric key at once at
    the lower (upper) end of its range passes check-config's trial of every variant and replays
    (single keys at each end: benchmarks/fuzz.py)."""
    from estimator.calibration import SCHEMA
    from fuzzing import corner_calibrations

    label, text = corner_calibrations(CAL.read_text(), SCHEMA)[which]
    cal = _file(tmp_path, "corner.toml", text)
    r = check("--calibration", cal)
    assert r.code == EXIT_OK, (label, r.stderr)
    assert replay(drive_log, tmp_path, "--calibration", cal).code == EXIT_OK
