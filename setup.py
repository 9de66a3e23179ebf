"""Build of the compiled kernel (docs/architecture.md, "Compiled kernel").

The kernel modules (KERNEL_MODULES in dbc/_compiled.py) are plain Python files; where Cython and a C
compiler are available, `pip install` compiles them ahead of time, with the types of their `.pxd` files,
into extension modules beside the sources. Nothing is compiled at run time (no JIT: the gateway's unit
forbids writable+executable memory). Where the build cannot run, the package installs as plain Python
with a one-line notice, and runs the same code, slower. All modules are compiled or none: they call each
other through their C interfaces.

The build records a hash of every compiled source (dbc/_build_info.json); at import a module whose
source no longer matches (an edited checkout) makes the whole kernel fall back to the .py files with a
warning, so a stale build can never run instead of the code you see.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "dbc"))
import _compiled as _kernel_list  # noqa: E402  (dbc/_compiled.py: stdlib only, no package import)

sys.path.pop(0)
NOTICE = "clutch-torque-estimator: compiled kernel not built ({}); installing plain Python (same results, slower)"
SOURCE_HASHES: dict[str, str] = {}      # taken before cythonize (_extensions), written after a good build


def _extensions():
    if os.environ.get("CTE_NO_COMPILE") == "1":
        print(NOTICE.format("CTE_NO_COMPILE=1"), file=sys.stderr)
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        print(NOTICE.format("Cython not available"), file=sys.stderr)
        return []
    _kernel_list.write_generated_pxd(ROOT)
    # the sources as Cython reads them now: a source edited while the build runs then no longer matches the
    # record, and the package runs the .py files (hashing after the build recorded the edit as built)
    SOURCE_HASHES.update(_kernel_list.source_hashes(ROOT))
    from setuptools import Extension

    exts = [Extension(mod, [str(Path(*mod.split(".")).with_suffix(".py"))],
                      extra_compile_args=["-O2", "-g0", "-ffp-contract=off"])   # no FMA: bit for bit the .py
            for mod in _kernel_list.KERNEL_MODULES]
    try:
        return cythonize(exts, language_level=3, quiet=True, nthreads=0,
                         # Python semantics kept: index checks, negative indices, division by zero
                         compiler_directives={"infer_types": True, "annotation_typing": False,
                                              "cdivision": False, "embedsignature": False,
                                              "auto_pickle": False, "binding": False})
    except Exception as e:  # noqa: BLE001 - any Cython failure: plain Python
        print(NOTICE.format(f"Cython: {str(e).splitlines()[0] if str(e) else type(e).__name__}"), file=sys.stderr)
        return []


class OptionalBuildExt(build_ext):
    """All kernel extensions or none; a failing compiler is a notice, not a failed install."""

    def finalize_options(self):
        super().finalize_options()
        if self.parallel is None:           # one compiler per core
            self.parallel = os.cpu_count() or 1

    def run(self):
        if not self.extensions:
            return
        try:
            super().run()
        except Exception as e:  # noqa: BLE001 - no compiler, missing headers, ...
            self._undo(f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            return
        info = SOURCE_HASHES or _kernel_list.source_hashes(ROOT)
        for base in {Path(self.build_lib), ROOT} if self.inplace else {Path(self.build_lib)}:
            target = base / "dbc" / _kernel_list.BUILD_INFO
            if target.parent.is_dir():
                target.write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")

    def _undo(self, why: str) -> None:
        for ext in self.extensions:
            for base in (Path(self.build_lib), ROOT):
                p = base / self.get_ext_filename(ext.name)
                if p.exists():
                    p.unlink()
        print(NOTICE.format(why), file=sys.stderr)


setup(ext_modules=_extensions(), cmdclass={"build_ext": OptionalBuildExt})
