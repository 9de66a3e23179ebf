"""Helpers for the kernel tests (no tests here): the plain-Python copy of a compiled kernel module."""
from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def plain_module(name: str):
    """The module `name` (e.g. "dbc.layout") run from its .py source under an alias name, beside the
    compiled one (same package, so its relative imports resolve). Without a build it is the same code."""
    alias = name.rsplit(".", 1)[0] + "._plain_" + name.rsplit(".", 1)[1]
    if alias in sys.modules:
        return sys.modules[alias]
    importlib.import_module(name.rsplit(".", 1)[0])
    spec = importlib.util.spec_from_file_location(alias, ROOT.joinpath(*name.split(".")).with_suffix(".py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[alias] = mod
    spec.loader.exec_module(mod)
    return mod


def both(name: str):
    """[(label, module)]: the imported module and its plain-Python copy (one entry when not compiled)."""
    mod = importlib.import_module(name)
    plain = plain_module(name)
    return [("imported", mod)] + ([("plain", plain)] if mod.__file__ != plain.__file__ else [])


def compiled_and_plain(tmp_path: Path, body: str, timeout: float = 900) -> dict:
    """Run `body` (Python, with the checkout and tests/ on sys.path; its last output line one JSON object) in a
    subprocess compiled and in one with CTE_PURE_PYTHON=1: {"0": compiled result, "1": plain result}; each
    result's "status" is the build status (dbc._compiled.status())."""
    import json
    import os
    import subprocess

    script = tmp_path / "compiled_and_plain.py"
    script.write_text("import json, sys\n"
                      f"sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests')!r}]\n"
                      "from dbc import _compiled\n" + body)
    got = {}
    for pure in ("0", "1"):
        r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                           env=dict(os.environ, CTE_PURE_PYTHON=pure))
        assert r.returncode == 0, r.stderr[-2000:]
        got[pure] = json.loads(r.stdout.splitlines()[-1])
    assert got["0"]["status"].startswith("compiled") and got["1"]["status"].startswith("plain")
    return got
