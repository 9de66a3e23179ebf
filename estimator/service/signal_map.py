"""Signal maps: which DBC message.signal feeds which canonical measurement, with unit conversion.

A map is a TOML file (format in docs/dbc.md, "Signal maps"; packaged maps in estimator/data/signal_maps/):

    [map]
    name = "hyundai_2015_ccan"
    dbc = "opendbc/hyundai_2015_ccan.dbc"  # the DBC it was written for: beside the map, or a packaged
                                            # DBC's name (dbc.resolve_dbc); the default of files.dbc

    [messages.TCU11]                        # optional per-message settings
    cycle_time = 0.010                      # s, when the DBC has no GenMsgCycleTime (timeouts need it)
    counter = "CF_Tcu_Alive1"               # the message's own alive counter (checked like ours); a split
                                            # counter as a list, LSB part first: ["Cnt_LSB", "Cnt_MSB"]

    [measurements.omega_e]
    signal = "EMS11.N"                      # Message.Signal of the DBC
    unit = "rpm"                            # named conversion to SI, or factor/offset below
    # factor = 0.10471975511965977          # SI = factor * value + offset (instead of unit)
    # offset = 0.0
    required = true                         # default: the estimator's own need (REQUIREMENTS below)
    invalid = [14]                          # DBC values meaning "no valid value" (dropped)

Pure: `load_signal_map(path_or_name)` reads TOML (the only I/O), `check_signal_map(map, db)` returns the
problems, `SignalMap.apply(message_name, signals) -> [(measurement, SI)]` converts decoded signals.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from estimator.errors import SignalMapError, located

MAPS_DIR = Path(__file__).resolve().parent.parent / "data" / "signal_maps"
DEFAULT_MAP = "ours"

# canonical measurement -> dimension (docs/architecture.md "Bus -> estimator")
MEASUREMENTS: dict[str, str] = {
    "omega_e": "angular_speed", "omega_t": "angular_speed", "omega_s1": "angular_speed",
    "omega_s2": "angular_speed", "omega_out": "angular_speed",
    "v_w_fl": "speed", "v_w_fr": "speed", "v_w_rl": "speed", "v_w_rr": "speed",
    "T_e_ecu": "torque", "pedal": "fraction", "gear_actual": "gear", "gear_target": "gear",
    "p_brake": "pressure", "a_x": "acceleration", "clutch_cmd1": "torque", "clutch_cmd2": "torque",
}
INTEGER_MEASUREMENTS = frozenset({"gear_actual", "gear_target"})
WHEELS = ("v_w_fl", "v_w_fr", "v_w_rl", "v_w_rr")

# named units: name -> (dimension, factor, offset) with SI = factor * value + offset
UNITS: dict[str, tuple[str, float, float]] = {
    "rpm": ("angular_speed", 2.0 * math.pi / 60.0, 0.0),
    "rad/s": ("angular_speed", 1.0, 0.0),
    "km/h": ("speed", 1.0 / 3.6, 0.0),
    "m/s": ("speed", 1.0, 0.0),
    "mph": ("speed", 0.44704, 0.0),
    "Nm": ("torque", 1.0, 0.0),
    "%": ("fraction", 0.01, 0.0),
    "fraction": ("fraction", 1.0, 0.0),
    "bar": ("pressure", 1e5, 0.0),
    "kPa": ("pressure", 1e3, 0.0),
    "Pa": ("pressure", 1.0, 0.0),
    "m/s2": ("acceleration", 1.0, 0.0),
    "g": ("acceleration", 9.80665, 0.0),
    "gear": ("gear", 1.0, 0.0),
}
UNITS["passthrough"] = ("*", 1.0, 0.0)
# spellings of DBC unit strings -> our unit names (for the DBC-unit consistency warning)
_DBC_UNIT_ALIASES = {
    "rpm": "rpm", "1/min": "rpm", "u/min": "rpm", "min-1": "rpm", "rad/s": "rad/s", "rad/sec": "rad/s",
    "km/h": "km/h", "kph": "km/h", "kmh": "km/h", "m/s": "m/s", "mph": "mph",
    "nm": "Nm", "n.m": "Nm", "n*m": "Nm", "newtonmeter": "Nm",
    "%": "%", "percent": "%", "pct": "%", "bar": "bar", "kpa": "kPa", "pa": "Pa",
    "m/s2": "m/s2", "m/s^2": "m/s2", "m/s/s": "m/s2", "m/s²": "m/s2", "g": "g",
}

# What each measurement gives the estimator and what is lost without it (check-config prints it).
REQUIREMENTS: dict[str, tuple[bool, str]] = {
    "omega_e": (True, "no engine speed: no converter pump/turbine torque (eq. 8), so no clutch-torque UIO (T_c)"),
    "omega_t": (True, "no turbine (clutch drum) speed: no clutch-torque UIO (T_c, eqs. 12-14) at all"),
    "omega_out": (False, "no output-shaft speed: no output-shaft SMO (T_o, eqs. 21-25) and so no per-clutch "
                  "split (eqs. 15-17 need T_o); T_c and the load side still run"),
    "omega_s1": (False, "no input-shaft-1 speed: clutch-1 slip only from gear ratio x output speed"),
    "omega_s2": (False, "no input-shaft-2 speed: clutch-2 slip only from gear ratio x output speed"),
    "v_w_fl": (False, "no front-left wheel speed"),
    "v_w_fr": (False, "no front-right wheel speed"),
    "v_w_rl": (False, "no rear-left wheel speed"),
    "v_w_rr": (False, "no rear-right wheel speed"),
    "T_e_ecu": (False, "no ECU engine torque: the improved variant loses its engine-torque input "
                "(calibration improved.use_engine_torque) and relies on the converter model"),
    "pedal": (False, "no pedal position (optional input; the observers run on the speeds)"),
    "gear_actual": (False, "no actual gear: no active gear pair, so no per-clutch split T_c1/T_c2 (eqs. 15-17)"),
    "gear_target": (False, "no target gear: the split pairs the current gear with its pre-selected neighbour"),
    "p_brake": (False, "no brake pressure: braking is not detected; brake torque ends up in the load estimate T_L"),
    "a_x": (False, "no longitudinal acceleration: the improved variant's grade term (improved.use_a_x) is off"),
}
#: optional inputs: not warned about when unmapped; check-config says what they enable
OPTIONAL = ("clutch_cmd1", "clutch_cmd2")


#: [delays] keys of a signal map: sensor latency of the powertrain speeds / the wheel speeds (s)
DELAYS = ("powertrain", "wheels")


@dataclass(frozen=True)
class Problem:
    severity: str        # "error" (check-config fails) | "warning" (runs, degraded) | "info"
    measurement: str     # canonical name, "" for map-wide problems
    message: str

    def __str__(self) -> str:
        where = f"{self.measurement}: " if self.measurement else ""
        return f"{self.severity}: {where}{self.message}"


@dataclass(frozen=True)
class Mapping:
    measurement: str
    message: str
    signal: str
    factor: float
    offset: float
    unit: str | None                  # the named unit, None with explicit factor/offset
    required: bool
    invalid: frozenset = frozenset()  # DBC values (rounded to 1e-6) meaning "no valid value"
    values: tuple = ()                # (DBC value, canonical value) remaps, integer measurements only


@dataclass
class SignalMap:
    name: str
    mappings: dict[str, Mapping]                      # measurement -> mapping
    cycle_times: dict[str, float] = field(default_factory=dict)   # message -> s (overrides the DBC)
    counters: dict = field(default_factory=dict)     # message -> its alive-counter signal (or parts, LSB first)
    delays: dict = field(default_factory=dict)       # "powertrain" / "wheels" -> sensor latency (s) of this bus
    dbc: str = ""
    path: str = ""

    @property
    def messages(self) -> list[str]:
        """Messages the map reads (the receive filter / rxcheck ids), in first-use order."""
        return list(dict.fromkeys(m.message for m in self.mappings.values()))

    def required(self) -> list[str]:
        return [k for k, m in self.mappings.items() if m.required]

    def capabilities(self, driven_axle: str | None = None) -> dict[str, bool]:
        """Which estimates the mapped measurements allow (docs/dbc.md): the same rule the core applies
        (estimator/kernel/busprofile.py), so check-config says what a replay then produces."""
        from estimator.kernel.busprofile import indices, outputs_available

        return outputs_available(indices(self.mappings), driven_axle)

    def apply(self, message_name: str, signals: dict) -> list[tuple[str, float]]:
        """Canonical SI values of one decoded message's signals (a dict of DBC values; absent or
        map-invalid signals skipped). For evaluation tools that hold decoded signals; the service's
        frames go through the pipeline kernel's input stage (estimator/kernel/inputs.py), same arithmetic."""
        out = []
        for m in self.mappings.values():
            if m.message != message_name:
                continue
            v = signals.get(m.signal)
            if v is None or (m.invalid and round(v, 6) in m.invalid):
                continue
            if m.measurement in INTEGER_MEASUREMENTS:
                v = int(round(m.factor * v + m.offset))
                out.append((m.measurement, dict(m.values).get(v, v) if m.values else v))
            else:
                out.append((m.measurement, m.factor * v + m.offset))
        return out


def _resolve(path_or_name: str | Path | None) -> Path:
    if path_or_name is None or str(path_or_name) == "":
        return MAPS_DIR / f"{DEFAULT_MAP}.toml"
    p = Path(path_or_name)
    if p.suffix != ".toml" and not p.exists() and (MAPS_DIR / f"{p.name}.toml").exists():
        return MAPS_DIR / f"{p.name}.toml"
    return p


def packaged_maps() -> list[str]:
    return sorted(p.stem for p in MAPS_DIR.glob("*.toml"))


def load_signal_map(path_or_name: str | Path | None = None) -> SignalMap:
    """Read a map (a path, a packaged map name such as "hyundai_2015_ccan", or None for ours)."""
    p = _resolve(path_or_name)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise SignalMapError(f"cannot read signal map {p}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise SignalMapError(f"signal map {p}: invalid TOML: {e}") from None
    try:
        smap = parse_signal_map(doc, str(p))
    except SignalMapError as e:       # "FILE, line N: ..." where the field is known
        raise located(e, p, p.read_text(encoding="utf-8")) from None
    if smap.dbc and not Path(smap.dbc).is_absolute() and (p.parent / smap.dbc).is_file():
        smap.dbc = str((p.parent / smap.dbc).resolve())    # a DBC beside the map; else a packaged name
    return smap


def parse_signal_map(doc: dict, path: str = "<map>") -> SignalMap:
    def err(msg, *field):
        return SignalMapError(f"signal map {path}: {msg}", field=field or None)

    unknown = set(doc) - {"map", "messages", "measurements", "delays"}
    if unknown:
        raise err(f"unknown section(s) {', '.join(sorted(unknown))}")
    head = doc.get("map", {})
    meas = doc.get("measurements")
    if not isinstance(meas, dict) or not meas:
        raise err("no [measurements.*] tables")
    mappings = {}
    for name, entry in meas.items():
        if not isinstance(entry, dict):
            raise err(f"measurements.{name} must be a table")
        bad = set(entry) - {"signal", "unit", "factor", "offset", "required", "invalid", "values"}
        if bad:
            raise err(f"measurements.{name}: unknown key(s) {', '.join(sorted(bad))}")
        sig = entry.get("signal")
        if not isinstance(sig, str) or sig.count(".") != 1 or "" in sig.split("."):
            raise err(f"measurements.{name}.signal must be \"Message.Signal\", got {sig!r}",
                      "measurements", name, "signal")
        msg, s = sig.split(".")
        unit = entry.get("unit")
        if unit is not None and ("factor" in entry or "offset" in entry):
            raise err(f"measurements.{name}: give either unit or factor/offset, not both",
                      "measurements", name, "unit")
        if unit is not None:
            if unit not in UNITS:
                raise err(f"measurements.{name}: unknown unit {unit!r} (known: {', '.join(UNITS)})",
                          "measurements", name, "unit")
            _, k, off = UNITS[unit]
        else:
            k, off = entry.get("factor", 1.0), entry.get("offset", 0.0)
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                       for x in (k, off)) or k == 0:
                raise err(f"measurements.{name}: factor/offset must be finite numbers, factor != 0",
                          "measurements", name, "factor")
        req = entry.get("required", REQUIREMENTS.get(name, (False, ""))[0])
        if not isinstance(req, bool):
            raise err(f"measurements.{name}.required must be true/false", "measurements", name, "required")
        inv = entry.get("invalid", [])
        if not isinstance(inv, list) or not all(isinstance(x, (int, float)) for x in inv):
            raise err(f"measurements.{name}.invalid must be a list of numbers",
                      "measurements", name, "invalid")
        vals = entry.get("values", {})
        try:
            vals = tuple((int(a), int(b)) for a, b in vals.items())
        except (AttributeError, TypeError, ValueError):
            raise err(f"measurements.{name}.values must be a table {{ \"dbc value\" = integer }}",
                      "measurements", name, "values") from None
        if vals and name not in INTEGER_MEASUREMENTS:
            raise err(f"measurements.{name}.values: only for {', '.join(sorted(INTEGER_MEASUREMENTS))}",
                      "measurements", name, "values")
        mappings[name] = Mapping(name, msg, s, float(k), float(off), unit, req,
                                 frozenset(round(float(x), 6) for x in inv), vals)
    cycles, counters = {}, {}
    for mname, mt in (doc.get("messages") or {}).items():
        if not isinstance(mt, dict) or not mt or set(mt) - {"cycle_time", "counter"}:
            raise err(f"messages.{mname} takes cycle_time and/or counter")
        if "cycle_time" in mt:
            ct = mt["cycle_time"]
            if not isinstance(ct, (int, float)) or isinstance(ct, bool) or not 0 < ct <= 10:
                raise err(f"messages.{mname}.cycle_time must be a number of seconds in (0, 10]",
                          "messages", mname, "cycle_time")
            cycles[mname] = float(ct)
        if "counter" in mt:
            cnt = mt["counter"]
            if isinstance(cnt, list) and cnt and all(isinstance(x, str) and x for x in cnt):
                cnt = tuple(cnt)
            elif not isinstance(cnt, str) or not cnt:
                raise err(f"messages.{mname}.counter must be a signal name or a list of them (LSB part first)",
                          "messages", mname, "counter")
            counters[mname] = cnt
    delays = doc.get("delays") or {}
    if not isinstance(delays, dict) or set(delays) - set(DELAYS):
        raise err(f"[delays] takes {' and/or '.join(DELAYS)} (sensor latencies in s)", "delays")
    for k, d in delays.items():
        if not isinstance(d, (int, float)) or isinstance(d, bool) or not 0.0 <= d <= 0.2:
            raise err(f"delays.{k} must be a number of seconds in [0, 0.2]", "delays", k)
    return SignalMap(str(head.get("name", Path(path).stem)), mappings, cycles, counters,
                     {k: float(d) for k, d in delays.items()}, str(head.get("dbc", "")), path)


def _db_messages(db):
    """name -> dbc.codec.MessageSpec of a Codec (a cantools Database is read into one): the specs only, so
    a codec built from its cache (dbc/codec_cache.py) is checked without cantools."""
    from dbc.codec import Codec

    codec = db if isinstance(db, Codec) else Codec(db)
    return {m.name: m for m in codec.messages}


def check_signal_map(smap: SignalMap, db, required=None, e2e: bool = True) -> list[Problem]:
    """Every problem of `smap` against a DBC (cantools Database or Codec), errors first.

    `required`: measurements the caller cannot run without (e.g. the chosen observer variant's
    ``required`` tuple); default: those REQUIREMENTS marks essential (omega_e, omega_t: the clutch UIO).
    `e2e`: whether the service will run the CRC/counter checks (the info about E2E-less messages is
    given only then).

    Errors: unknown measurement names, a mapped message/signal absent from the DBC, a unit of the wrong
    dimension, a required measurement not mapped (with what the estimator loses). Warnings: a DBC unit
    string that disagrees with the map's unit, a message with no cycle time (no timeout), multiplexed
    signals; optional measurements not mapped and what that costs. Info: messages without our E2E scheme.
    """
    probs: list[Problem] = []
    msgs = _db_messages(db)
    for name, m in smap.mappings.items():
        dim = MEASUREMENTS.get(name)
        if dim is None:
            probs.append(Problem("error", name, f"not a canonical measurement (known: {', '.join(MEASUREMENTS)})"))
            continue
        cm = msgs.get(m.message)
        if cm is None:
            probs.append(Problem("error", name, f"message {m.message} (for {m.message}.{m.signal}) not in the DBC"))
            continue
        cs = cm.by_name.get(m.signal)
        if cs is None:
            probs.append(Problem("error", name, f"signal {m.message}.{m.signal} not in the DBC"))
            continue
        if m.unit is not None:
            udim = UNITS[m.unit][0]
            if udim not in ("*", dim):
                probs.append(Problem("error", name, f"unit {m.unit!r} is a {udim}, {name} needs a {dim}"))
            dbc_u = _DBC_UNIT_ALIASES.get((cs.unit or "").strip().lower())
            if dbc_u is not None and dbc_u != m.unit and m.unit != "passthrough" and dim != "gear":
                probs.append(Problem("warning", name, f"map says {m.unit!r} but the DBC gives {m.message}.{m.signal} "
                                                     f"in {cs.unit!r}"))
        if cs.mux_ids:
            probs.append(Problem("warning", name, f"{m.message}.{m.signal} is multiplexed: present only in some frames"))
        if not cm.cycle_time and m.message not in smap.cycle_times:
            probs.append(Problem("warning", name, f"message {m.message} has no cycle time in the DBC or the map: "
                                                 "no timeout detection for it"))
    if not any(w in smap.mappings for w in WHEELS):
        probs.append(Problem("warning", "v_w_*", "no wheel speed mapped — no load-torque observer (T_L) and no "
                                                "output-shaft SMO (T_o): both need the wheel side of the shaft"))
    need = set(k for k, (r, _) in REQUIREMENTS.items() if r) if required is None else set(required)
    for name in sorted(need - set(REQUIREMENTS)):
        if name not in smap.mappings:
            probs.append(Problem("error", name, "not mapped — required"))
    for name, (_, loss) in REQUIREMENTS.items():
        req = name in need
        if name in smap.mappings or (not req and name in WHEELS and not any(w in smap.mappings for w in WHEELS)):
            continue
        probs.append(Problem("error" if req else "warning", name, f"not mapped — {loss}"))
    for name in set(smap.cycle_times) | set(smap.counters):
        if name not in msgs:
            probs.append(Problem("error", "", f"[messages.{name}] names a message not in the DBC"))
    for name, cnt in sorted(smap.counters.items()):
        cm = msgs.get(name)
        if cm is None:
            continue
        parts = (cnt,) if isinstance(cnt, str) else cnt
        by = {s.name: s for s in cm.signals}
        bad = [p for p in parts if p not in by or by[p].is_float or by[p].is_signed]
        if bad or sum(by[p].length for p in parts) > 16:
            probs.append(Problem("error", "", f"[messages.{name}] counter {', '.join(bad or parts)!s}: not an "
                                              "unsigned integer signal of the message (1..16 bits in all)"))
        elif name not in smap.messages:
            probs.append(Problem("warning", "", f"[messages.{name}] counter given, but no measurement reads "
                                                "the message"))
        elif _has_e2e(cm):
            probs.append(Problem("warning", "", f"[messages.{name}] counter ignored: the message carries our E2E "
                                                "CRC/counter"))
    plain = [n for n in smap.messages if n in msgs and not _has_e2e(msgs[n])]
    counted = [n for n in plain if n in smap.counters]
    bare = [n for n in plain if n not in smap.counters]
    if e2e and counted:
        probs.append(Problem("info", "", f"no E2E CRC on {', '.join(counted)}: their own alive counters are "
                                         "checked (from the map)"))
    if e2e and bare:
        probs.append(Problem("info", "", f"no E2E CRC/alive counter on {', '.join(bare)}: only DLC, range and "
                                         "timeout checks"))
    order = {"error": 0, "warning": 1, "info": 2}
    return sorted(probs, key=lambda p: order[p.severity])


def _has_e2e(spec) -> bool:
    return spec.e2e is not None       # (the codec gives E2EDataID messages their profile, or refuses the DBC)


def format_problems(smap: SignalMap, problems: list[Problem], driven_axle: str | None = None) -> str:
    """Human-readable check-config report: problems, then what the estimator can still do (the outputs
    not listed "yes" are sent as not available: 0, never valid)."""
    lines = [str(p) for p in problems]
    caps = smap.capabilities(driven_axle)
    lines.append("can estimate: " + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in caps.items()))
    if all(n in smap.mappings for n in OPTIONAL):
        lines.append("clutch friction law: can run (the TCU's clutch commands are mapped; [adaptation] enabled "
                     "learns them, ClutchFrictionEst)")
    else:
        lines.append("clutch friction law: cannot run (the map has no TCU clutch command: clutch_cmd1, "
                     "clutch_cmd2; optional)")
    return "\n".join(lines)
