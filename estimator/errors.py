"""One exception tree for everything the estimator reports as a one-line error.

    EstimatorError                  exit_code 1 (internal; subclasses say what went wrong)
    ├── UsageError                  2  bad command line
    ├── ConfigError                 2  service config (estimator.config)
    │   ├── SetupError              2  config + DBC + signal map + calibration (estimator.service.setup)
    │   ├── CalibrationError        2  calibration file (estimator.calibration)
    │   └── SignalMapError          2  signal map file (estimator.service.signal_map)
    ├── LogError                    3  unreadable input log / unwritable output (estimator.service.io)
    └── BusError                    4  the CAN bus cannot be opened (estimator.service.daemon)

The classes are defined here and imported where they are raised (their old import paths keep working).
The config-like ones stay ValueErrors, as before. `dbc.codec.CodecError` stays apart: `dbc/` is shared
with the plant and imports nothing of the estimator; `load_setup` turns it into a SetupError.

`located(exc, path, text)`: the same error with "FILE, line N: " in front when the exception names a
TOML field (`exc.field = ("section", "key")`) that the file's text sets; python-can's and TOML's own
messages already carry their line.
"""
from __future__ import annotations

import re

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_LOG, EXIT_BUS = 0, 1, 2, 3, 4


class EstimatorError(Exception):
    """Root of the estimator's errors: `str(e)` is one line fit for stderr; `exit_code` for the CLI."""

    exit_code = EXIT_INTERNAL

    def __init__(self, message: str = "", *, field: tuple[str, ...] | None = None, code: int | None = None):
        super().__init__(message)
        self.field = field          # ("section", "key") of a TOML file, when the error is about one
        if code is not None:
            self.exit_code = code


class UsageError(EstimatorError):
    exit_code = EXIT_CONFIG


class ConfigError(EstimatorError, ValueError):
    """A configuration problem, with a message fit for one line on stderr."""

    exit_code = EXIT_CONFIG


class SetupError(ConfigError):
    """Config, DBC, signal map or calibration cannot be used together (one line)."""


class CalibrationError(ConfigError):
    """A calibration file is unreadable or a key is missing / mistyped / out of range."""


class SignalMapError(ConfigError):
    """An unreadable or malformed signal map (one-line message)."""


class LogError(EstimatorError):
    """A log that cannot be read at all (missing, unreadable, not a log) or an output that cannot be
    written: one line."""

    exit_code = EXIT_LOG


class BusError(EstimatorError):
    """The configured CAN bus cannot be opened (unknown interface, bad channel, bitrate): one line."""

    exit_code = EXIT_BUS


_TABLE = re.compile(r"^\s*\[+\s*([^\]]+?)\s*\]+\s*(#.*)?$")


def toml_line(text: str, section: str, key: str) -> int | None:
    """1-based line of `key = ...` inside table `[section]` (dotted sections as written), or None."""
    cur = ""
    key_re = re.compile(r"^\s*[\"']?" + re.escape(key) + r"[\"']?\s*=")
    for n, line in enumerate(text.splitlines(), 1):
        m = _TABLE.match(line)
        if m:
            cur = m.group(1).replace('"', "").replace("'", "").replace(" ", "")
            continue
        if cur == section and key_re.match(line):
            return n
    return None


def located(exc: EstimatorError, path, text: str | None) -> EstimatorError:
    """`exc` with "PATH, line N: " prefixed when it names a field that `text` (the file) sets."""
    if text is None or not getattr(exc, "field", None) or len(exc.field) < 2:
        return exc
    line = toml_line(text, ".".join(exc.field[:-1]), exc.field[-1])
    if line is None:
        return exc
    msg, head = str(exc), f"{path}: "
    msg = msg.replace(head, f"{path}, line {line}: ", 1) if head in msg else f"{path}, line {line}: {msg}"
    new = type(exc)(msg, field=exc.field)
    new.exit_code = exc.exit_code
    return new
