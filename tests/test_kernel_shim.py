"""The stand-in for `cython` (dbc/_cython_shim.py, used where Cython is not installed: a wheel install, CI's
venv) has every `cython.NAME` the kernel's .py files use, and behaves as Cython's pure-Python mode does.
A name missing there broke the plain-Python kernel only on machines without Cython (seen in CI: `cython.int`)."""
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _shim():
    spec = importlib.util.spec_from_file_location("_cte_cython_shim", ROOT / "dbc" / "_cython_shim.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _kernel_sources():
    import dbc._compiled as c

    return [ROOT.joinpath(*m.split(".")).with_suffix(".py") for m in c.KERNEL_MODULES]


def test_the_shim_has_every_cython_name_the_kernel_uses():
    shim = _shim()
    used = {}
    for p in _kernel_sources():
        for name in re.findall(r"\bcython\.([A-Za-z_]\w*)", p.read_text()):
            used.setdefault(name, p.name)
    assert used, "no cython.NAME found: the pattern or the module list is wrong"
    missing = {n: f for n, f in used.items() if not hasattr(shim, n)}
    assert not missing, f"dbc/_cython_shim.py lacks {missing}"


@pytest.mark.parametrize("value,expected", [(2.7, 2), (-2.7, -2), (3, 3)])
def test_the_shims_cast_truncates_like_cython(value, expected):
    shim = _shim()
    assert shim.cast(shim.int, value) == expected and shim.cast(shim.longlong, value) == expected
    if importlib.util.find_spec("cython") is not None:     # the real one's pure-Python mode agrees
        import cython

        if not cython.compiled:
            assert cython.cast(cython.int, value) == expected
