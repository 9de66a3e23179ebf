"""Output files that never destroy data: checked before the work starts, written beside their final name,
renamed into place only when the work succeeded (docs/service.md, "Output files").

    plan = OutputPlan(inputs=[log1, log2])
    out = plan.file(args.out, "--out")          # refuses an input (same inode), a directory, an unwritable dir
    with plan.writing(out) as tmp:              # tmp: a file in the same directory, same name ending
        write(tmp)
    # success: tmp renamed to out; failure or interrupt: tmp kept as OUT.partial (when not empty)
    # (a device or FIFO, e.g. /dev/null, is written as it is)

Pure shell code (files only); the CLI maps `OutputError` to exit 2 (an output that is an input: a usage
error) or 3 (cannot be written).
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

PARTIAL_SUFFIX = ".partial"


class OutputError(OSError):
    """An output path that must not or cannot be written (one line). `usage` = refused by rule (exit 2)."""

    def __init__(self, message: str, usage: bool = False):
        super().__init__(message)
        self.usage = usage

    def __str__(self) -> str:
        return self.args[0]


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


class OutputPlan:
    """The output paths of one command, checked against its inputs and each other before any work."""

    def __init__(self, inputs=()):
        self.inputs = [Path(p) for p in inputs if p not in (None, "-")]
        self.outputs: list[Path] = []
        self.partials: list[Path] = []      # kept after a failure (the command names them)

    def file(self, path, what: str = "output") -> Path | None:
        """Check one output file path (None/"-" pass through as None: no file)."""
        if path is None or str(path) == "-":
            return None
        p = Path(path)
        for q in self.inputs:
            if _same_file(p, q) or p.resolve() == q.resolve():
                raise OutputError(f"{what} {p} is an input of this command: refusing to overwrite it", usage=True)
        for q in self.outputs:
            if _same_file(p, q) or p.resolve() == q.resolve():
                raise OutputError(f"{what} {p} is given twice as an output", usage=True)
        if p.is_dir():
            raise OutputError(f"{what} {p} is a directory (a file name is expected)", usage=True)
        parent = p.resolve().parent
        if not parent.is_dir():
            raise OutputError(f"cannot write {what} {p}: directory {parent} does not exist")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write {what} {p}: directory {parent} is not writable")
        if p.exists() and not os.access(p, os.W_OK):
            raise OutputError(f"cannot write {what} {p}: file is not writable")
        self.outputs.append(p)
        return p

    def directory(self, path, what: str = "output directory") -> Path | None:
        """Check an output directory (created later if missing): not an input, creatable or writable."""
        if path is None:
            return None
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise OutputError(f"{what} {p} exists and is not a directory", usage=True)
        for q in self.inputs:
            if p.resolve() == q.resolve():
                raise OutputError(f"{what} {p} is an input of this command", usage=True)
        probe = p
        while not probe.exists():
            probe = probe.parent
        if not os.access(probe, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write {what} {p}: {probe} is not writable")
        return p

    @contextmanager
    def writing(self, path: Path | None) -> Iterator[Path | None]:
        """A temporary file beside `path` (same name ending, so writers pick the same format); renamed to
        `path` on success; on an exception kept as ``path + .partial`` when it holds anything, else removed."""
        if path is None:
            yield None
            return
        if path.exists() and not path.is_file():    # a device or FIFO (/dev/null, a pipe): write to it as is
            yield path
            return
        tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
        try:
            yield tmp
        except BaseException:
            self._keep_partial(tmp, path)
            raise
        try:
            os.replace(tmp, path)
        except FileNotFoundError:       # nothing was written (no frames): an empty output, as before
            path.write_bytes(b"")
        except OSError as e:
            self._keep_partial(tmp, path)
            raise OutputError(f"cannot write {path}: {e.strerror or e}") from None

    def _keep_partial(self, tmp: Path, path: Path) -> None:
        try:
            if tmp.exists() and tmp.stat().st_size > 0:
                part = path.with_name(path.name + PARTIAL_SUFFIX)
                os.replace(tmp, part)
                self.partials.append(part)
            elif tmp.exists():
                tmp.unlink()
        except OSError:
            pass
