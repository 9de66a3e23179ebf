"""SocketCAN + systemd suites: run directly where vcan0 exists, in the VM harness elsewhere
(`python -m tools.vm suites`), and skip with a one-line reason where neither is available."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from cte_fixtures import make_fixtures
from cte_vcan import vcan_skip_reason


@pytest.fixture(scope="session")
def fixtures_dir(tmp_path_factory) -> Path:
    """Directory with drive.log + ref.log (made on the host by tools.vm, or here)."""
    reason = vcan_skip_reason()
    if reason:
        pytest.skip(reason)
    env = os.environ.get("CTE_SOCKETCAN_FIXTURES")
    d = Path(env) if env else tmp_path_factory.mktemp("socketcan-fixtures")
    if not env:
        make_fixtures(d)
    err = d / "error.txt"
    if err.exists():
        pytest.skip(f"cannot make the drive log: {err.read_text().strip()}")
    if not (d / "drive.log").exists() or not (d / "ref.log").exists():
        pytest.skip(f"no drive.log/ref.log in {d}")
    return d


@pytest.fixture(scope="session")
def drive_log(fixtures_dir) -> Path:
    return fixtures_dir / "drive.log"


@pytest.fixture(scope="session")
def steady_log(fixtures_dir) -> Path:
    return fixtures_dir / "steady.log"


@pytest.fixture(scope="session")
def ref_log(fixtures_dir) -> Path:
    return fixtures_dir / "ref.log"


@pytest.fixture(scope="session")
def service_config(fixtures_dir) -> Path:
    """The config drive.log's reference replay was made with; the live daemons use it too."""
    return fixtures_dir / "config.toml"


@pytest.fixture(scope="session")
def faults_config(fixtures_dir) -> Path:
    """service_config + timeouts.silence = 60 s (estimates keep coming, invalid, while inputs are gone)."""
    return fixtures_dir / "config-faults.toml"


@pytest.fixture(scope="session")
def shed_config(fixtures_dir) -> Path:
    """service_config with the production default bus.max_lag (load shedding on)."""
    return fixtures_dir / "config-shed.toml"
