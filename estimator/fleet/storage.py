"""Files of the fleet through fsspec: local paths as they are, any URL (`memory://`, `s3://`, ...) staged
through a worker-local temporary file (streamed, hashed on the way: bounded memory)."""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile

from estimator.fleet.inputs import fs_of, is_url

CHUNK = 1 << 22


def hash_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(CHUNK)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


class Staged:
    """A log as a local file for the replay: the file itself, or a temporary copy of a URL (removed by
    close()). `sha256`: of its bytes."""

    def __init__(self, url: str, tmpdir: str):
        self.url, self.tmp = url, None
        if not is_url(url):
            self.path = url
            self.sha256 = hash_file(url)
            return
        fs, p = fs_of(url)
        name = os.path.basename(p.rstrip("/")) or "log"
        d = tempfile.mkdtemp(prefix="fleet-", dir=tmpdir)
        self.tmp = d
        self.path = os.path.join(d, name)
        h = hashlib.sha256()
        with fs.open(p, "rb") as src, open(self.path, "wb") as dst:
            while True:
                b = src.read(CHUNK)
                if not b:
                    break
                h.update(b)
                dst.write(b)
        self.sha256 = h.hexdigest()

    def close(self) -> None:
        if self.tmp:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


def local_copy(url: str, tmpdir: str) -> str:
    """A config or calibration file as a local path (a URL fetched once per process)."""
    if not url or not is_url(url):
        return url
    s = Staged(url, tmpdir)
    return s.path


def exists(url: str) -> bool:
    if not is_url(url):
        return os.path.exists(url)
    fs, p = fs_of(url)
    return fs.exists(p)


def join(base: str, *parts: str) -> str:
    if is_url(base):
        return "/".join([base.rstrip("/")] + [p.strip("/") for p in parts])
    return os.path.join(base, *parts)


def makedirs(url: str) -> None:
    if not is_url(url):
        os.makedirs(url, exist_ok=True)
        return
    fs, p = fs_of(url)
    fs.makedirs(p, exist_ok=True)


def out_partial(dest: str, tmpdir: str) -> str:
    """Where a replay writes an output before it is put at `dest` (beside it when local: one rename)."""
    if not is_url(dest):
        os.makedirs(os.path.dirname(dest), exist_ok=True)
        return dest + ".partial"
    return os.path.join(tempfile.mkdtemp(prefix="fleet-out-", dir=tmpdir), os.path.basename(dest))


def commit(partial: str, dest: str) -> None:
    """Put a finished output at `dest` (atomic rename locally; an upload for a URL)."""
    if not is_url(dest):
        os.replace(partial, dest)
        return
    fs, p = fs_of(dest)
    parent = p.rsplit("/", 1)[0]
    if parent:
        fs.makedirs(parent, exist_ok=True)
    fs.put_file(partial, p)
    shutil.rmtree(os.path.dirname(partial), ignore_errors=True)


def discard(partial: str, dest: str) -> None:
    try:
        if is_url(dest):
            shutil.rmtree(os.path.dirname(partial), ignore_errors=True)
        elif os.path.exists(partial):
            os.unlink(partial)
    except OSError:
        pass


def write_bytes(url: str, data: bytes) -> None:
    """A whole small file (the table, the figure) written atomically where the filesystem allows."""
    if not is_url(url):
        tmp = url + ".partial"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, url)
        return
    fs, p = fs_of(url)
    with fs.open(p, "wb") as f:
        f.write(data)


def read_bytes(url: str) -> bytes | None:
    try:
        if not is_url(url):
            with open(url, "rb") as f:
                return f.read()
        fs, p = fs_of(url)
        if not fs.exists(p):
            return None
        with fs.open(p, "rb") as f:
            return f.read()
    except FileNotFoundError:
        return None
