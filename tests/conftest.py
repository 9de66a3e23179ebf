"""Every test, and every process a test starts (`python -m estimator ...`, whatever its working directory),
runs the sources of this checkout, not another copy of the package the venv may have installed (an editable
install pointing at another worktree, a wheel): the checkout goes first on PYTHONPATH, which child
processes inherit. The VM suites (tools/vm) run pytest from the checkout too, so the guest does the same."""
import os
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
_rest = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != ROOT]
os.environ["PYTHONPATH"] = os.pathsep.join([ROOT, *_rest])
