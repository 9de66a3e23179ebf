"""Fault campaign, files (issue 12 "Why" and failure 4): broken log files and outputs that cannot be
written, through `estimator replay`. Exit codes as documented (docs/service.md, CLI reference and "Output
files"): 0 a log read (bad lines counted), 2 a refused output, 3 an unreadable log or an unwritable output,
130/143 interrupted; every error one line; no input ever overwritten, no half-written output file."""
from __future__ import annotations

import gzip
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from faultlib import EXIT_CONFIG, EXIT_LOG, EXIT_OK, ROOT, estimator, replay, write_lines

EXIT_SIGINT, EXIT_SIGTERM = 130, 143


def run(tmp_path, log, *extra, engine="kernel"):
    r = replay(log, tmp_path, *extra, engine=engine)
    r.assert_clean() if r.code not in (EXIT_SIGINT, EXIT_SIGTERM) else None
    return r


# ------------------------------------------------------------------- bad lines inside a readable log
def _insert(drive, *bad):
    i = len(drive) // 3
    return drive[:i] + list(bad) + drive[i:]


@pytest.mark.parametrize("bad,counts", [
    (["hello world", "(1.0) vcan0 zzz#00", "####"], {"garbage": 3}),
    ([bytes(range(32, 256))], {"garbage": 1}),                    # binary (no line break inside)
    ([b"\x00" * 100, b"(1.5) vcan0 100#\x00\x00"], {"garbage": 2}),  # NUL bytes
    (["A" * 10_000_000], {"garbage": 1}),                          # one 10 MB line
    (["(1.500000) vcan0 100#0102030"], {"truncated": 1}),          # an odd number of hex digits
], ids=["garbage", "binary", "NUL", "10MB-line", "truncated-line"])
def test_bad_lines_are_counted_and_change_nothing_else(tmp_path, drive, clean, bad, counts):
    r = run(tmp_path, write_lines(tmp_path / "bad.log", _insert(drive, *bad)))
    assert r.code == EXIT_OK and r.reader_counts() == counts
    assert r.frames == clean["kernel"].frames


def test_a_last_line_cut_in_the_middle_is_counted(tmp_path, drive, clean):
    p = write_lines(tmp_path / "cut.log", drive)
    p.write_bytes(p.read_bytes()[:-4])         # the file ends inside the last frame's data (odd digits)
    r = run(tmp_path, p)
    assert r.code == EXIT_OK and r.reader_counts() == {"truncated": 1} and r.estimates()


@pytest.mark.parametrize("text,code,frag", [
    ("", EXIT_OK, "no frames"),
    ("\n\n   \n", EXIT_OK, "no frames"),
    ("# a comment\n# another\n", EXIT_LOG, "not a candump log"),
], ids=["empty", "blank-lines", "comments-only"])
def test_empty_and_comment_only_logs(tmp_path, text, code, frag):
    p = tmp_path / "x.log"
    p.write_text(text)
    r = run(tmp_path, p)
    assert r.code == code and frag in r.stderr
    assert not r.estimates()


@pytest.mark.parametrize("what", ["directory", "missing", "unreadable-bytes"])
def test_a_log_that_is_no_file_is_exit_3(tmp_path, what):
    p = {"directory": tmp_path, "missing": tmp_path / "nope.log", "unreadable-bytes": tmp_path / "b.log"}[what]
    if what == "unreadable-bytes":
        p.write_bytes(bytes(range(256)) * 100)
    r = run(tmp_path, p)
    assert r.code == EXIT_LOG and r.stderr.strip().splitlines()[-1].startswith("estimator: error: ")


# ---------------------------------------------------------------------------------------- .gz logs
def _long_gz(drive, copies=4) -> bytes:
    """270 kB of candump (the drive repeated), gzipped: damage at 3/4 lands past what opening reads."""
    frames = [replace(f, us=f.us + k * 3_000_000) for k in range(copies) for f in drive]
    return gzip.compress("".join(f.line() + "\n" for f in frames).encode())


@pytest.mark.parametrize("engine", ["kernel"])
@pytest.mark.parametrize("damage", ["truncated", "zeroed-block", "bit-flip", "not-gzip"])
def test_a_broken_gz_log_is_exit_3(tmp_path, drive, engine, damage):
    """Issue 12.4: a truncated or corrupt .gz ended with exit 1 (EOFError / zlib.error)."""
    z = bytearray(_long_gz(drive))
    if damage == "truncated":
        z = z[: len(z) * 3 // 4]
    elif damage == "zeroed-block":
        z[len(z) * 3 // 4: len(z) * 3 // 4 + 64] = bytes(64)
    elif damage == "bit-flip":
        z[len(z) * 3 // 4] ^= 0x01
    else:
        z = bytearray(b"(0.000000) vcan0 100#00\n" * 100)
    p = tmp_path / "drive.log.gz"
    p.write_bytes(bytes(z))
    r = run(tmp_path, p, engine=engine)
    assert r.code == EXIT_LOG, r.stderr


def test_a_good_gz_log_replays_as_the_plain_one(tmp_path, drive_log, clean):
    p = tmp_path / "drive.log.gz"
    p.write_bytes(gzip.compress(drive_log.read_bytes()))
    r = run(tmp_path, p)
    assert r.code == EXIT_OK and r.frames == clean["kernel"].frames


# ------------------------------------------------------------------------------------------ outputs
@pytest.mark.parametrize("flag", ["--out", "--csv"])
def test_an_output_equal_to_the_input_is_refused_and_the_input_kept(tmp_path, drive_log, flag):
    """Issue 12.4: `--out` equal to the input truncated the input."""
    p = tmp_path / "in.log"
    p.write_bytes(drive_log.read_bytes())
    before = p.read_bytes()
    for target in (p, tmp_path / "." / "in.log"):
        r = estimator("replay", p, flag, target)
        r.assert_clean()
        assert r.code == EXIT_CONFIG and p.read_bytes() == before


@pytest.mark.parametrize("flag", ["--out", "--csv"])
def test_an_output_in_a_missing_directory_is_exit_3_before_any_work(tmp_path, drive_log, flag):
    r = estimator("replay", drive_log, flag, tmp_path / "no" / "such" / "x.log")
    r.assert_clean()
    assert r.code == EXIT_LOG and not (tmp_path / "no").exists()


def test_a_report_directory_under_a_file_is_exit_3(tmp_path, drive_log):
    (tmp_path / "a").write_text("a file\n")
    r = estimator("replay", drive_log, "--report", tmp_path / "a" / "rep")
    r.assert_clean()
    assert r.code == EXIT_LOG and (tmp_path / "a").read_text() == "a file\n"


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
@pytest.mark.parametrize("flag", ["--out", "--csv"])
def test_a_full_disk_is_exit_3(tmp_path, drive_log, flag):
    """Issue 12.4: ENOSPC on --out was an internal error (exit 1)."""
    r = estimator("replay", drive_log, flag, "/dev/full")
    r.assert_clean()
    assert r.code == EXIT_LOG and "No space left" in r.stderr


def test_a_failed_replay_leaves_an_existing_output_untouched(tmp_path, drive):
    """Outputs are written beside and renamed on success: a log that breaks half-way (truncated .gz)
    leaves the old file as it was."""
    out = tmp_path / "est.log"
    out.write_text("precious\n")
    p = tmp_path / "drive.log.gz"
    z = _long_gz(drive)
    p.write_bytes(z[: len(z) * 3 // 4])
    r = estimator("replay", p, "--out", out)
    r.assert_clean()
    assert r.code == EXIT_LOG and out.read_text() == "precious\n"
    assert not list(tmp_path.glob(".tmp-*"))


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, EXIT_SIGINT), (signal.SIGTERM, EXIT_SIGTERM)],
                         ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_replay_keeps_a_partial_output(tmp_path, drive, sig, code):
    """A long replay (as a process) interrupted: exit 128 + signal, one line, the work done in
    NAME.partial (a candump log), an existing NAME untouched."""
    frames = [replace(f, us=f.us + k * 3_000_000) for k in range(60) for f in drive]
    log = write_lines(tmp_path / "long.log", frames)
    out = tmp_path / "est.log"
    out.write_text("precious\n")
    proc = subprocess.Popen([sys.executable, "-m", "estimator", "replay", str(log), "--out", str(out)],
                            cwd=ROOT, stderr=subprocess.PIPE, text=True,     # (plain Python: slow enough)
                            env={**os.environ, "PYTHONPATH": str(ROOT), "CTE_PURE_PYTHON": "1"})
    t0 = time.monotonic()                      # signal once the replay writes (its temporary output)
    while not any(p.stat().st_size for p in tmp_path.glob(".tmp-*")) and time.monotonic() - t0 < 120:
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and len([ln for ln in err.splitlines() if ln.startswith("estimator: ")]) == 1
    assert out.read_text() == "precious\n"
    part = (tmp_path / "est.log.partial").read_text().splitlines()
    assert len(part) > 100 and all(ln.startswith("(") for ln in part[:-1])
