"""dbc/codec_cache.py: a Codec built from the cache record of a DBC (no cantools) is the Codec cantools
builds — the same specs, the same bytes encoded and values decoded (generated fast paths and the kernel's
layout) — for every packaged DBC; a DBC edited since is parsed again; a corrupt record costs one warning
line and is replaced; an unwritable cache is no error; a replay with the cache imports no cantools
(nor python-can)."""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

import dbc
from dbc import codec as codec_mod, codec_cache, layout
from dbc.codec import Codec, MessageSpec

ROOT = Path(__file__).resolve().parents[1]
PACKAGED = dbc.packaged_dbcs()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("CTE_CACHE_DIR", str(d))
    return d / "codec"


def _no_cantools(monkeypatch):
    """Make any parse of a DBC by cantools fail the test (the codec must be built from the record)."""
    def refuse(text, strict):
        raise AssertionError("the DBC was parsed by cantools")

    monkeypatch.setattr(codec_mod, "_parse", refuse)


def _data(spec: MessageSpec) -> dict:
    d = {f.name: getattr(spec, f.name) for f in dataclasses.fields(MessageSpec)
         if f.name not in ("_enc", "_dec", "_fix")}
    d["e2e"] = None if spec.e2e is None else (spec.e2e.e2e_data_id, spec.e2e.ids)   # (no __eq__)
    return d


def _payload(spec, rng) -> dict:
    """Random physical values inside each payload signal's range (on its raw grid), a few outside."""
    out = {}
    for s in spec.signals:
        if s.name not in spec.payload_signals:
            continue
        lo, hi = max(s.lo, -1e12), min(s.hi, 1e12)
        v = lo + (hi - lo) * rng.random()
        if rng.random() < 0.1:
            v = hi + abs(s.scale) * rng.randint(1, 5)           # saturates
        out[s.name] = round((v - s.offset) / s.scale) * s.scale + s.offset if not s.is_float else v
    return out


@pytest.mark.parametrize("name", PACKAGED)
def test_cached_codec_is_the_cantools_codec(name, cache, monkeypatch):
    parsed = Codec(name)                    # cache empty: cantools parses, the record is written
    assert parsed._db is not None and len(list(cache.glob("*.json"))) == 1
    with monkeypatch.context() as m:
        _no_cantools(m)
        cached = Codec(name)                # from the record
    assert cached._db is None               # (cantools not even imported for it)
    assert [_data(s) for s in cached.messages] == [_data(s) for s in parsed.messages]
    assert cached.sha256 == parsed.sha256 and cached.warnings == parsed.warnings
    for a, b in zip(cached.messages, parsed.messages):  # types kept (int scale -> int values decoded)
        assert [(type(x.scale), type(x.offset)) for x in a.signals] == \
            [(type(x.scale), type(x.offset)) for x in b.signals]

    rng = random.Random(len(name))
    n_enc = 0
    for spec_c, spec_p in zip(cached.messages, parsed.messages):
        lay_c, lay_p = layout.MessageLayout(spec_c), layout.MessageLayout(spec_p)
        for _ in range(8):
            data = bytes(rng.getrandbits(8) for _ in range(spec_c.length))
            if spec_c.fast:                 # (the slow path is cantools itself, parsed from the same text)
                got, want = cached.decode(spec_c.frame_id, data), parsed.decode(spec_p.frame_id, data)
                assert got == want and [type(v) for v in got.values()] == [type(v) for v in want.values()]
            layout.decode_bytes(lay_c, data)
            layout.decode_bytes(lay_p, data)
            assert [(s.present, s.raw, s.value) for s in lay_c.signals] == \
                [(s.present, s.raw, s.value) for s in lay_p.signals], spec_c.name
            if not spec_c.fast or any(s.length > 53 for s in spec_c.signals):
                continue
            vals, counter = _payload(spec_c, rng), rng.randrange(16)
            assert cached.encode(spec_c.name, vals, counter) == parsed.encode(spec_p.name, vals, counter)
            for sc, sp in zip(lay_c.payload, lay_p.payload):
                sc.value = sp.value = vals[sc.name]
            assert layout.encode_bytes(lay_c, counter) == layout.encode_bytes(lay_p, counter)
            n_enc += 1
    assert n_enc > 0
    assert cached.saturations == parsed.saturations
    # the slow path and `db` still work: cantools parses the text read at construction, on first use
    assert [m.name for m in cached.db.messages] == [m.name for m in parsed.db.messages]


def test_edited_dbc_is_parsed_again(cache, tmp_path):
    p = tmp_path / "ours.dbc"
    text = dbc.DBC_PATH.read_text()
    p.write_text(text)
    before = Codec(p).message("EngineData").by_name["EngineSpeed"]
    assert Codec(p)._db is None                             # the record is used while the DBC is unchanged
    old = f'SG_ EngineSpeed : 16|16@1+ ({before.scale:g},'
    assert old in text, "the test's DBC edit no longer applies"
    p.write_text(text.replace(old, 'SG_ EngineSpeed : 16|16@1+ (0.5,'))
    edited = Codec(p)
    assert edited._db is not None                           # not the stale record: parsed again
    assert edited.message("EngineData").by_name["EngineSpeed"].scale == 0.5 != before.scale
    assert edited.decode(0x100, bytes([0, 0, 2, 0, 0, 0, 0, 0]))["EngineSpeed"] == 1.0
    assert len(list(cache.glob("*.json"))) == 2             # one record per content


@pytest.mark.parametrize("garbage", [
    b"{not json",
    b"\xff\xfe\x00binary",
    b"[]",
    None,                                   # valid JSON of the right key, a message lacking a field
])
def test_corrupt_record_warns_once_and_is_replaced(garbage, cache, caplog):
    Codec()
    (rec,) = cache.glob("*.json")
    if garbage is None:
        doc = json.loads(rec.read_text())
        del doc["messages"][0]["frame_id"]
        garbage = json.dumps(doc).encode()
    rec.write_bytes(garbage)
    with caplog.at_level(logging.WARNING):
        c = Codec()
    warnings = [r for r in caplog.records if r.name == "dbc.codec_cache"]
    assert len(warnings) == 1 and "\n" not in warnings[0].getMessage()
    assert "codec cache" in warnings[0].getMessage() and str(rec) in warnings[0].getMessage()
    assert c._db is not None and c.encode("EngineData", {"EngineSpeed": 800.0, "EngineTorqueActual": 10.0,
                                                         "AcceleratorPedal": 5.0}, 3) == \
        Codec(dbc.DBC_PATH).encode("EngineData", {"EngineSpeed": 800.0, "EngineTorqueActual": 10.0,
                                                  "AcceleratorPedal": 5.0}, 3)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        again = Codec()                     # the record was rewritten by the fallback: used, no warning
    assert again._db is None and not [r for r in caplog.records if r.name == "dbc.codec_cache"]


def test_unwritable_or_disabled_cache_is_no_error(tmp_path, monkeypatch, caplog):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("CTE_CACHE_DIR", str(blocker / "sub"))     # mkdir under a file fails
    with caplog.at_level(logging.WARNING):
        assert "EngineData" in Codec() and Codec()._db is not None
    assert not caplog.records
    monkeypatch.setenv("CTE_CACHE_DIR", "")                       # off
    assert codec_cache.cache_dir() is None and Codec()._db is not None


def test_cache_place(monkeypatch, tmp_path):
    monkeypatch.delenv("CTE_CACHE_DIR", raising=False)
    monkeypatch.setenv("CACHE_DIRECTORY", f"{tmp_path}/svc:{tmp_path}/other")    # systemd CacheDirectory=
    assert codec_cache.cache_dir() == tmp_path / "svc" / "codec"
    monkeypatch.delenv("CACHE_DIRECTORY")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert codec_cache.cache_dir() == tmp_path / "xdg" / "clutch-torque-estimator" / "codec"


def test_key_changes_with_the_dbc_bytes():
    data = dbc.DBC_PATH.read_bytes()
    assert codec_cache.cache_key(data) == codec_cache.cache_key(bytes(data))
    assert codec_cache.cache_key(data) != codec_cache.cache_key(data + b"\n")


_PROBE = r"""
import sys
from estimator.cli import main
rc = main(sys.argv[1:])
print(*(m in sys.modules for m in ("cantools", "can", "numpy")), file=sys.stderr)
sys.exit(rc)
"""


def test_replay_with_the_cache_imports_no_cantools(tmp_path):
    """The default path as a user runs it: the first replay parses the DBC (cantools, which imports
    python-can) and writes the record; the next ones import neither cantools nor python-can (a candump log
    on the byte scanner makes no can.Message) nor numpy, and write the same bytes."""
    from vehicle_sim.cli import main as sim_main

    log = tmp_path / "drive.log"
    assert sim_main(["--scenario", "upshift-1-2", "--seed", "1", "--no-truth", "--log", str(log)]) == 0
    env = {**os.environ, "CTE_CACHE_DIR": str(tmp_path / "cache")}
    outs, flags = [], []
    for i in range(2):
        out = tmp_path / f"out{i}.log"
        r = subprocess.run([sys.executable, "-c", _PROBE, "replay", str(log), "--out", str(out)], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        flags.append(r.stderr.strip().splitlines()[-1])
        outs.append(out.read_bytes())
    from dbc import _compiled

    second = "False False False" if _compiled.compiled() else "False True False"   # (plain Python reads
    assert flags == ["True True False", second]                                    # candump as messages)
    assert outs[0] == outs[1] and outs[0]


def test_the_cache_keeps_the_most_recently_used_records_only(cache, monkeypatch):
    monkeypatch.setattr(codec_cache, "MAX_RECORDS", 3)
    d = codec_cache.cache_dir()
    keys = [f"{i}" * 64 for i in range(5)]
    monkeypatch.setattr(codec_cache, "prune", lambda *a, **k: 0)     # five records written long ago ...
    for i, k in enumerate(keys):
        codec_cache.write(k, {"n": i})
        os.utime(codec_cache._path(k), (1000.0 + i, 1000.0 + i))
    monkeypatch.undo()
    monkeypatch.setenv("CTE_CACHE_DIR", str(d.parent))
    monkeypatch.setattr(codec_cache, "MAX_RECORDS", 3)
    # a read marks a record used: record 0 (the oldest) survives the next write, 1 and 2 do not
    assert codec_cache.read(keys[0], lambda r: r["n"]) == 0
    codec_cache.write("9" * 64, {"n": 9})
    left = sorted(p.name for p in d.glob("*.json"))
    assert len(left) == 3
    assert codec_cache._path(keys[0]).name in left and codec_cache._path("9" * 64).name in left
    assert codec_cache._path(keys[1]).name not in left and codec_cache._path(keys[2]).name not in left


def test_a_dead_writers_temporary_file_is_removed(cache):
    d = codec_cache.cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    dead, live = d / ".abc.json.1.2.tmp", d / ".abc.json.3.4.tmp"
    dead.write_bytes(b"{")
    live.write_bytes(b"{")
    os.utime(dead, (1.0, 1.0))
    codec_cache.write("1" * 64, {"n": 1})
    assert not dead.exists() and live.exists()
