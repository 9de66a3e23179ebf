"""The settings a log is replayed with, and their hash (half of the resume key: content + settings).

A `SetupSpec` is what `estimator replay` takes on its command line (--config, --calibration and the
overrides: variant, DBC, signal map, E2E, send mode and period; --channel). `settings_hash` covers what
decides the output bytes and the table: the merged configuration (minus logging, metrics, recording and
bus), the calibration file's hash, the input and output DBCs' hashes, the signal map, the channel, the
package version, the kernel's source hashes and the table's schema version — so a new observer, a new
calibration or a new column reruns every log, and nothing else does.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
from dataclasses import dataclass

#: bump when a column's meaning changes (a rerun then recomputes every row)
TABLE_VERSION = 1


@dataclass(frozen=True)
class SetupSpec:
    config: str = ""            # path or URL ("" = packaged default)
    calibration: str = ""
    overrides: str = "{}"       # JSON of load_setup's overrides (hashable)
    channel: str = ""

    def load(self, tmpdir: str | None = None):
        """load_setup() of this spec (URLs fetched to local files first); raises SetupError."""
        from estimator.fleet.storage import local_copy
        from estimator.service.setup import load_setup

        tmpdir = tmpdir or tempfile.gettempdir()
        return load_setup(local_copy(self.config, tmpdir) or None, json.loads(self.overrides),
                          local_copy(self.calibration, tmpdir) or None)


def _jsonable(o):
    if isinstance(o, (set, frozenset)):
        return sorted(o, key=repr)
    if isinstance(o, bytes):
        return o.hex()
    return repr(o)


def _kernel_sources() -> dict:
    try:
        from dbc import _compiled

        return _compiled.source_hashes()
    except Exception:  # noqa: BLE001 - an installed package without sources: its version stands in
        return {}


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("clutch-torque-estimator")
    except PackageNotFoundError:
        return "unknown"


def code_identity() -> str:
    """Package version + kernel source hashes: what the workers must share with the client."""
    doc = {"version": package_version(), "kernel": _kernel_sources()}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def settings_hash(setup, spec: SetupSpec) -> str:
    c = setup.config
    cfg = {k: dataclasses.asdict(getattr(c, k)) for k in ("files", "estimator", "tx", "timeouts")}
    sm = setup.signal_map
    doc = {
        "config": cfg,
        "calibration": setup.calibration.hash,
        "dbc": bytes(setup.codec.sha256 or b"").hex(),
        "out_dbc": bytes(setup.out_codec.sha256 or b"").hex(),
        "signal_map": [sm.name, dataclasses.asdict(sm)["mappings"], sm.cycle_times, sm.counters],
        "channel": spec.channel,
        "code": code_identity(),
        "table": TABLE_VERSION,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=_jsonable).encode()).hexdigest()
