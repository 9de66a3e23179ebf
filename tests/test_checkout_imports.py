"""A process a test starts runs this checkout's sources (tests/conftest.py), from any working directory."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_a_child_process_imports_the_package_of_this_checkout(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import estimator, dbc; print(estimator.__file__); print(dbc.__file__)"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for line in r.stdout.split():
        assert Path(line).resolve().is_relative_to(ROOT), f"child imported {line}, not this checkout ({ROOT})"
