"""Calibration TOML: fixed car keys, the packaged file as the one source of default gains, a physical
range per key (stated in the packaged file, enforced, one-line errors naming key and range), warnings
for misspelt keys, hash."""
import hashlib
import re
import tomllib

import pytest

import estimator.calibration as calmod
from estimator.calibration import (CAR_SECTIONS, GAIN_SECTIONS, SCHEMA, CalibrationError, calibration_from_dict,
                                   default_calibration_path, load_calibration)

BASE = default_calibration_path().read_text()


def _write(tmp_path, text, name="cal.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _base() -> dict:
    return tomllib.loads(BASE)


def _toml(d: dict) -> str:
    """A calibration dict as TOML (flat tables of numbers, bools, strings and lists)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return "inf" if v == float("inf") else repr(v)
    return "\n".join(f"[{sec}]\n" + "\n".join(f"{k} = {val(v)}" for k, v in tab.items()) + "\n"
                     for sec, tab in d.items())


def fixed_keys_only() -> str:
    """The packaged car with only its fixed keys: [driveline], [vehicle], [torque_converter]."""
    d = _base()
    return _toml({sec: d[sec] for sec in CAR_SECTIONS})


def test_default_loads_with_nominal_car_and_hash():
    cal = load_calibration()
    assert cal.driveline.gear_ratios == [3.78, 2.18, 1.43, 1.03, 0.935, 0.84]
    assert cal.driveline.i_f == 3.7 and cal.vehicle.m_v == 1600.0
    assert cal.hash == hashlib.sha256(default_calibration_path().read_bytes()).hexdigest()
    assert cal.J_v == pytest.approx(cal.driveline.J_w + 1600.0 * 0.312 ** 2)
    # gear-dependent J_o: input shaft 1 through 1st gear, (3.78*3.7)^2 * 0.0023 ~ 0.45 kg m^2
    assert cal.J_o_gear(1) - cal.J_o_gear(3) == pytest.approx(0.0023 * 3.7 ** 2 * (3.78 ** 2 - 1.43 ** 2))
    assert cal.clutch_of(1) == 1 and cal.clutch_of(4) == 2
    assert cal.warnings == ()


# ---------------------------------------------------------------- one source of default gains (issue 11.1)
def test_fixed_keys_only_file_gets_exactly_the_packaged_gains(tmp_path):
    cal = load_calibration(_write(tmp_path, fixed_keys_only()))
    ref = load_calibration()
    for sec in SCHEMA:
        assert getattr(cal, sec).as_dict() == getattr(ref, sec).as_dict(), sec
    assert cal.improved.omega_n_c == ref.improved.omega_n_c == _base()["improved"]["omega_n_c"]
    assert cal.warnings == () and cal.hash != ref.hash      # the hash stays that of the file given


@pytest.mark.parametrize("variant", ("paper", "improved", "kalman"))
def test_fixed_keys_only_file_behaves_exactly_as_the_packaged_one(tmp_path, variant):
    """Not only the same numbers: the same estimates, bit for bit, on a drive with a shift (issue 11 cause 1)."""
    from estimator.kernel.core import EstimatorCore
    from test_obs_model import bus, run_core, simulate

    samples = bus(simulate(T_end=2.2, t_shift=1.2), profile="production", seed=1)
    mine = load_calibration(_write(tmp_path, fixed_keys_only()))
    a = run_core(EstimatorCore(mine, variant), samples)
    b = run_core(EstimatorCore(load_calibration(), variant), samples)
    assert len(a) == len(b) > 2000 and any(e.valid for e in a)
    assert [tuple(e) for e in a] == [tuple(e) for e in b]
    # and a gain the file does give changes them (the comparison can fail)
    other = load_calibration(_write(tmp_path, fixed_keys_only() + "\n[validity]\nsettle_time = 1.0\n", "o.toml"))
    c = run_core(EstimatorCore(other, variant), samples)
    assert [e.valid for e in c] != [e.valid for e in b]


def test_a_given_gain_overrides_only_itself(tmp_path):
    cal = load_calibration(_write(tmp_path, fixed_keys_only() + "\n[improved]\nzeta_c = 0.8\n"))
    ref = load_calibration().improved.as_dict()
    assert cal.improved.zeta_c == 0.8
    assert {k: v for k, v in cal.improved.as_dict().items() if k != "zeta_c"} == \
        {k: v for k, v in ref.items() if k != "zeta_c"}


def test_optional_car_keys_mean_what_they_say_when_left_out(tmp_path):
    d = _base()
    del d["driveline"]["J_s1"], d["driveline"]["J_s2"]
    cal = load_calibration(_write(tmp_path, _toml({sec: d[sec] for sec in CAR_SECTIONS})))
    assert cal.driveline.J_s1 == 0.0 and cal.J_o_gear(1) == cal.driveline.J_o


def test_schema_holds_no_default_gains_and_the_packaged_file_holds_every_one():
    """The packaged file is the only place a default gain is written down."""
    packaged = _base()
    for sec in GAIN_SECTIONS:
        assert {k.name for k in SCHEMA[sec]} == set(packaged[sec]), sec
        assert all(k.absent is None and not k.optional for k in SCHEMA[sec]), sec


def test_packaged_file_lacking_a_gain_is_a_packaging_error(tmp_path, monkeypatch):
    broken = BASE.replace("zeta_c = 0.7", "")
    p = _write(tmp_path, broken, "default_calibration.toml")
    monkeypatch.setattr(calmod, "default_calibration_path", lambda: p)
    calmod._packaged.cache_clear()
    try:
        with pytest.raises(CalibrationError, match=r"packaged calibration \[improved\] lacks zeta_c"):
            load_calibration()
    finally:
        monkeypatch.undo()
        calmod._packaged.cache_clear()


# ---------------------------------------------------------------- physical ranges (issue 12 item 6)
def _comment_of(section: str, key: str) -> str:
    sec = None
    for ln in BASE.splitlines():
        m = re.match(r"^\[(\w+)\]", ln)
        if m:
            sec = m.group(1)
        m = re.match(rf"^{re.escape(key)}\s*=[^#]*#\s*(.*)$", ln)
        if sec == section and m:
            return m.group(1)
    return ""


@pytest.mark.parametrize("section,key", [(s, k) for s in SCHEMA for k in SCHEMA[s]],
                         ids=lambda x: getattr(x, "name", x))
def test_packaged_file_documents_the_enforced_range_of_every_key(section, key):
    if section == "torque_converter":       # the arrays share one comment block above them
        block = BASE.split("\n[torque_converter]\n")[1].split("\n[uio]\n")[0]
        assert f"{key.name}: {key.range_text()}" in block
    else:
        assert _comment_of(section, key.name).startswith(key.range_text()), (section, key.name)


NUMERIC = [(s, k) for s in SCHEMA for k in SCHEMA[s] if k.kind == "num"]


@pytest.mark.parametrize("section,key", NUMERIC, ids=lambda x: getattr(x, "name", x))
def test_every_number_outside_its_range_is_refused_naming_key_and_range(section, key):
    d = _base()
    for bad in (key.hi * 1.5 + 1.0, key.lo - 1.0 if key.lo > 0 else -1.0, 1e308, float("inf")):
        d[section][key.name] = bad
        with pytest.raises(CalibrationError) as ei:
            calibration_from_dict(d)
        msg = str(ei.value)
        assert f"[{section}] {key.name}" in msg and key.range_text() in msg and "\n" not in msg
    d[section][key.name] = key.hi                # the limits themselves are inside
    assert getattr(getattr(calibration_from_dict(d), section), key.name) == key.hi
    if not key.lo_open:
        d[section][key.name] = key.lo
        assert getattr(getattr(calibration_from_dict(d), section), key.name) == key.lo


@pytest.mark.parametrize("section,key,value,frag", [
    ("driveline", "r_w", 1e308, r"\[driveline\] r_w = 1e308: outside its range \[0.1, 2\] m"),
    ("driveline", "i_f", 1e308, r"\[driveline\] i_f = 1e308: outside its range \[1, 20\]"),
    ("improved", "slope_filter_powertrain", 1.1, r"slope_filter_powertrain = 1.1: outside its range \(0, 1\]"),
    ("improved", "slope_filter_wheels", 0.0, r"slope_filter_wheels = 0: outside its range \(0, 1\]"),
    ("driveline", "gear_ratios", [3.0] + [1.0] * 0, r"gear_ratios: 1 entries, expected 2 to 13"),
    ("driveline", "gear_ratios", [3.0, 1e308], r"gear_ratios\[1\] = 1e308: outside its range \[0.2, 20\]"),
    ("torque_converter", "K_factor", [5.0] * 13, r"K_factor\[0\] = 5: outside its range \[10, 100000\]"),
    ("torque_converter", "torque_ratio", [1e308] * 13, r"torque_ratio\[0\] = 1e308: outside"),
])
def test_issue_12_examples_refused(tmp_path, section, key, value, frag):
    d = _base()
    d[section][key] = value
    with pytest.raises(CalibrationError, match=frag):
        load_calibration(_write(tmp_path, _toml(d)))


def test_misspelt_keys_and_sections_warn_with_the_nearest_known_one(tmp_path):
    text = fixed_keys_only() + "\n[improved]\nomega_nc = 250.0\nzeta_c = 0.8\n\n[validty]\ntimeout = 0.2\n" \
        "\n[kalman]\n"
    cal = load_calibration(_write(tmp_path, text))
    assert cal.warnings == (
        "calibration [improved] omega_nc: unknown key, ignored (did you mean omega_n_c?)",
        "calibration [validty]: unknown section, ignored (did you mean [validity]?)")
    assert cal.improved.omega_n_c == load_calibration().improved.omega_n_c    # not taken
    assert cal.validity.timeout == load_calibration().validity.timeout
    assert "kalman" in cal.extra                          # read by the kalman variant: no warning


def test_capacity_factor_alternative(tmp_path):
    text = BASE.replace("K_factor     =", "capacity_factor =").replace("inf, 304.4", "0.0, -1e-5")
    text = re.sub(r"capacity_factor = \[[^\]]*\]",
                  "capacity_factor = [4.8e-5, 4.6e-5, 4.3e-5, 3.8e-5, 3.3e-5, 2.6e-5, 2.2e-5, 1.9e-5, "
                  "1.1e-5, 0.0, -1.1e-5, -1.9e-5, -3e-5]", text)
    cal = load_calibration(_write(tmp_path, text))
    assert cal.torque_converter.capacity[0] == 4.8e-5


@pytest.mark.parametrize("edit,msg", [
    (lambda s: s.replace("J_t = 0.05 ", ""), r"\[driveline\] J_t: missing \(required key, \[0.001, 5\] kg m\^2\)"),
    (lambda s: s.replace("J_t = 0.05 ", 'J_t = "heavy"'), r"\[driveline\] J_t: expected a number"),
    (lambda s: s.replace("J_t = 0.05 ", "J_t = -0.05"), r"\[driveline\] J_t = -0.05: outside its range"),
    (lambda s: s.replace("[3.78, 2.18,", "[2.18, 3.78,"), r"gear_ratios: must be strictly decreasing"),
    (lambda s: s.replace("[0.0,   0.2,   0.4", "[0.0,   0.4,   0.2"), r"speed_ratio: must be strictly increasing"),
    (lambda s: s.replace("[2.0,   1.778,", "[2.0,"), r"torque_ratio: 12 points, speed_ratio has 13"),
    (lambda s: s.replace('driven_axle = "front"', 'driven_axle = "middle"'), r"driven_axle: expected one of"),
    (lambda s: s.replace("use_engine_torque = true", "use_engine_torque = 1"),
     r"\[improved\] use_engine_torque: expected true/false"),
    (lambda s: s.replace("m_v = 1600.0", "m_v = nan"), r"\[vehicle\] m_v: nan"),
    (lambda s: "improved = 3\n" + s.replace("\n[improved]\n", "\n[x]\n"), r"\[improved\]: must be a table"),
    (lambda s: s + "\n[driveline\n", r"TOML syntax error"),
])
def test_bad_files_give_one_line_errors_naming_the_key(tmp_path, edit, msg):
    with pytest.raises(CalibrationError, match=msg) as ei:
        load_calibration(_write(tmp_path, edit(BASE)))
    assert "\n" not in str(ei.value)


def test_unreadable_file(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CalibrationError, match="not UTF-8"):
        load_calibration(tmp_path / "bin.toml")


# ---------------------------------------------------------------- issue 11.1 end to end: the CLI on a drive
def test_fixed_keys_only_calibration_gives_bit_identical_estimates_on_a_replay(tmp_path, capsys):
    """`estimator replay --calibration` with only the car's keys == the packaged calibration, frame for frame
    (the estimate frames byte for byte; the status frames differ only in CalibrationHash and their CRC)."""
    from estimator.cli import main as estimator_main
    from vehicle_sim.cli import main as sim_main

    log = tmp_path / "drive.log"
    assert sim_main(["--scenario", "upshift-1-2", "--seed", "3", "--log", str(log)]) == 0
    cal = _write(tmp_path, fixed_keys_only(), "car_only.toml")
    outs = {}
    for name, extra in (("packaged", []), ("car_only", ["--calibration", str(cal)])):
        out, csv = tmp_path / f"{name}.log", tmp_path / f"{name}.csv"
        assert estimator_main(["replay", str(log), "--out", str(out), "--csv", str(csv), "--engine", "python",
                               *extra]) == 0
        outs[name] = (out.read_text().splitlines(), csv.read_bytes())
    capsys.readouterr()
    (a, csv_a), (b, csv_b) = outs["packaged"], outs["car_only"]
    assert csv_a == csv_b and len(a) == len(b) > 500
    est = [(x, y) for x, y in zip(a, b) if " 310#" not in x]
    assert est and all(x == y for x, y in est)
    status = [(x, y) for x, y in zip(a, b) if " 310#" in x]
    # same stamp and ID, bytes 1..6 equal (state, variant, timeout mask, E2E count, DbcHash)
    assert status and all(x.split("#")[0] == y.split("#")[0] and x[-14:-2] == y[-14:-2] for x, y in status)
