"""Service configuration: the packaged default TOML merged with a user TOML, validated.

`load_config(path=None, overrides=None) -> Config` (raises `ConfigError` with a one-line message).
Pure apart from reading the files. Reference of every key: estimator/data/default_config.toml and
docs/service.md.
"""
from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from estimator.errors import ConfigError, located

DEFAULT_CONFIG_PATH = Path(__file__).with_name("data") / "default_config.toml"

VARIANTS = ("paper", "improved", "kalman")
SEND_MODES = ("period", "every_input")
BITRATE_CHECKS = ("warn", "error", "off")
LOG_LEVELS = ("debug", "info", "warning", "error")


@dataclass(frozen=True)
class BusConfig:
    interface: str
    channel: str
    tx_channel: str
    bitrate: int
    bitrate_check: str
    listen_only: bool
    receive_filters: bool
    fd: bool
    max_lag: float = 0.25
    data_bitrate: int = 0
    kwargs: dict = field(default_factory=dict)   # extra python-can Bus arguments (--bus-kwargs)


@dataclass(frozen=True)
class FilesConfig:
    dbc: str
    output_dbc: str
    signal_map: str
    calibration: str


@dataclass(frozen=True)
class EstimatorConfig:
    variant: str
    dt: float
    e2e: bool


@dataclass(frozen=True)
class TxConfig:
    mode: str
    period: float
    status_period: float
    clutch_id: int
    output_id: int
    status_id: int
    plausibility_id: int


@dataclass(frozen=True)
class TimeoutConfig:
    factor: float
    silence: float
    tick_margin: float
    horizon: float


@dataclass(frozen=True)
class MetricsConfig:
    enabled: bool
    address: str
    port: int


@dataclass(frozen=True)
class RecordingConfig:
    enabled: bool
    path: str
    max_bytes: int


@dataclass(frozen=True)
class LoggingConfig:
    level: str
    warn_interval: float


@dataclass(frozen=True)
class SecocConfig:
    enabled: bool = False
    auth_id: int = 0x311
    key_credential: str = "secoc-key"
    freshness_file: str = ""


@dataclass(frozen=True)
class Config:
    bus: BusConfig
    files: FilesConfig
    estimator: EstimatorConfig
    tx: TxConfig
    timeouts: TimeoutConfig
    metrics: MetricsConfig
    recording: RecordingConfig
    logging: LoggingConfig
    secoc: SecocConfig = SecocConfig()
    source: str = "<default>"
    raw: dict = field(default_factory=dict, compare=False, repr=False)


_SECTIONS = {
    "bus": BusConfig, "files": FilesConfig, "estimator": EstimatorConfig, "tx": TxConfig,
    "timeouts": TimeoutConfig, "metrics": MetricsConfig, "recording": RecordingConfig,
    "logging": LoggingConfig, "secoc": SecocConfig,
}


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"config path is a directory: {path}") from None
    except PermissionError:
        raise ConfigError(f"config file not readable: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None


def _merge(base: dict, over: dict, where: str, at: tuple = ()) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if key not in base:
            raise ConfigError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(base))})",
                              field=at + (key,))
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: '{key}' must be a table [{key}]", field=at + (key,))
            # an empty default table is free-form (bus.kwargs: extra python-can bus arguments)
            out[key] = dict(value) if not base[key] else _merge(base[key], value, f"{where} [{key}]", at + (key,))
        else:
            out[key] = value
    return out


def _field(name: str) -> tuple[str, ...]:
    return tuple(name.split("."))


def _typed(section: str, key: str, value: Any, default: Any) -> Any:
    name = f"{section}.{key}"
    f = (section, key)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}", field=f)
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {value!r}", field=f)
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}", field=f)
        value = float(value)
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}", field=f)
    elif isinstance(default, dict):   # a free-form table (bus.kwargs: passed to python-can as it is)
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a table [{name}]", field=f)
    return value


def _choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}; got {value!r}", field=_field(name))


def _between(name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ConfigError(f"{name} must be in [{lo:g}, {hi:g}], got {value:g}", field=_field(name))


def _validate(c: Config) -> None:
    _choice("bus.bitrate_check", c.bus.bitrate_check, BITRATE_CHECKS)
    if c.bus.bitrate < 0:
        raise ConfigError(f"bus.bitrate must be >= 0, got {c.bus.bitrate}", field=("bus", "bitrate"))
    if c.bus.data_bitrate < 0:
        raise ConfigError(f"bus.data_bitrate must be >= 0, got {c.bus.data_bitrate}", field=("bus", "data_bitrate"))
    if c.bus.max_lag != 0:
        _between("bus.max_lag", c.bus.max_lag, 0.01, 3600.0)
    _choice("estimator.variant", c.estimator.variant, VARIANTS)
    _between("estimator.dt", c.estimator.dt, 1e-4, 0.1)
    _choice("tx.mode", c.tx.mode, SEND_MODES)
    _between("tx.period", c.tx.period, 0.001, 1.0)
    _between("tx.status_period", c.tx.status_period, 0.01, 10.0)
    # the tick grid is whole microseconds: periods must be too
    for name, v in (("tx.period", c.tx.period), ("tx.status_period", c.tx.status_period)):
        if abs(v * 1e6 - round(v * 1e6)) > 1e-6:
            raise ConfigError(f"{name} must be a whole number of microseconds, got {v!r}", field=_field(name))
    if round(c.tx.status_period * 1e6) % round(c.tx.period * 1e6):
        raise ConfigError("tx.status_period must be a multiple of tx.period", field=("tx", "status_period"))
    ids = (c.tx.clutch_id, c.tx.output_id, c.tx.status_id, c.tx.plausibility_id)
    for name, v in zip(("tx.clutch_id", "tx.output_id", "tx.status_id", "tx.plausibility_id"), ids):
        _between(name, v, 0, 0x1FFFFFFF)
    if len(set(ids)) != 4:
        raise ConfigError("tx.clutch_id, tx.output_id, tx.status_id and tx.plausibility_id must differ")
    _between("timeouts.factor", c.timeouts.factor, 1.0, 100.0)
    _between("timeouts.silence", c.timeouts.silence, 0.05, 3600.0)
    _between("timeouts.tick_margin", c.timeouts.tick_margin, 0.0, 0.1)
    _between("timeouts.horizon", c.timeouts.horizon, 1.0, 86400.0)
    if not c.timeouts.horizon > c.timeouts.silence:
        raise ConfigError(f"timeouts.horizon ({c.timeouts.horizon:g} s) must be longer than timeouts.silence "
                          f"({c.timeouts.silence:g} s)")
    _between("metrics.port", c.metrics.port, 1, 65535)
    if c.recording.max_bytes < 0:
        raise ConfigError(f"recording.max_bytes must be >= 0, got {c.recording.max_bytes}",
                          field=("recording", "max_bytes"))
    if c.recording.enabled and not c.recording.path:
        raise ConfigError("recording.path must be set when recording.enabled = true", field=("recording", "path"))
    _between("secoc.auth_id", c.secoc.auth_id, 0, 0x7FF)
    if c.secoc.auth_id in ids:
        raise ConfigError("secoc.auth_id must differ from the tx IDs", field=("secoc", "auth_id"))
    if c.secoc.enabled and any(i > 0x7FF for i in ids):
        raise ConfigError("secoc.enabled needs standard (11-bit) tx IDs", field=("secoc", "enabled"))
    if c.secoc.enabled and not c.secoc.key_credential:
        raise ConfigError("secoc.key_credential must name the systemd credential holding the key",
                          field=("secoc", "key_credential"))
    _choice("logging.level", c.logging.level, LOG_LEVELS)
    _between("logging.warn_interval", c.logging.warn_interval, 0.0, 86400.0)


def build_config(data: dict, source: str = "<dict>") -> Config:
    """Validate a merged dict (same layout as the default TOML) into a Config."""
    base = _read_toml(DEFAULT_CONFIG_PATH)
    sec = data.get("secoc")
    if isinstance(sec, dict) and "key" in sec:
        raise ConfigError(f"{source}: secoc.key: the key is never read from a config file; give it as a "
                          f"systemd credential (LoadCredential=secoc-key:FILE) or --secoc-key FILE",
                          field=("secoc", "key"))
    merged = _merge(base, data, source)
    sections = {}
    for sec, cls in _SECTIONS.items():
        vals = {k: _typed(sec, k, v, base[sec][k]) for k, v in merged[sec].items()}
        sections[sec] = cls(**vals)
    cfg = Config(**sections, source=source, raw=merged)
    _validate(cfg)
    return cfg


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Default config, merged with the TOML at `path` (if any), then with `overrides` (CLI flags).

    `overrides` is {"section": {"key": value}}; keys whose value is None are ignored.
    Relative file paths in [files] and [recording] resolve against the config file's directory.
    """
    data: dict = {}
    source = "<default>"
    text = None
    if path is not None:
        p = Path(path)
        data = _read_toml(p)
        source = str(p)
        text = p.read_text(encoding="utf-8")
        for sec, keys in (("files", ("dbc", "output_dbc", "signal_map", "calibration")), ("recording", ("path",)),
                          ("secoc", ("freshness_file",))):
            for k in keys:
                v = data.get(sec, {}).get(k) if isinstance(data.get(sec), dict) else None
                if isinstance(v, str) and v and not Path(v).is_absolute():
                    near = (p.parent / v).resolve()
                    # a DBC name that is not beside the config stays a name: a packaged DBC
                    # ("opendbc/hyundai_2015_ccan.dbc", dbc.resolve_dbc)
                    if near.exists() or k not in ("dbc", "output_dbc"):
                        data[sec][k] = str(near)
    overridden = set()
    for sec, kv in (overrides or {}).items():
        for k, v in kv.items():
            if v is not None:
                data.setdefault(sec, {})[k] = v
                overridden.add((sec, k))
    try:
        return build_config(data, source)
    except ConfigError as e:   # name the file and line of the field (not when a CLI flag set it)
        if e.field and tuple(e.field[:2]) not in overridden:
            raise located(e, source, text) from None
        raise
