"""Every shell block of README.md and docs/*.md marked runnable (```sh runnable) runs and exits 0.

The blocks run one by one with bash -euo pipefail in a fresh directory, the venv's bin first on PATH
(the commands a user types: estimator, vehicle-sim), no progress bars, python-can's configuration
cleared; a block may use the files an earlier block of the same document wrote."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
BLOCK = re.compile(r"^```sh runnable[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


def runnable_blocks(path: Path) -> list[str]:
    return [m.group(1) for m in BLOCK.finditer(path.read_text(encoding="utf-8"))]


def test_some_blocks_are_marked():
    marked = {p.name: len(runnable_blocks(p)) for p in DOCS}
    assert marked["README.md"] >= 1 and marked["service.md"] >= 1 and marked["dbc.md"] >= 1, marked


@pytest.mark.parametrize("doc", [p for p in DOCS if runnable_blocks(p)], ids=lambda p: p.name)
def test_runnable_blocks_run(doc, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update(PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}", CTE_NO_PROGRESS="1",
               HOME=str(tmp_path), MPLBACKEND="Agg")
    for i, block in enumerate(runnable_blocks(doc)):
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, f"{doc.name} block {i + 1} exited {r.returncode}:\n{block}\n{r.stdout}\n{r.stderr}"
