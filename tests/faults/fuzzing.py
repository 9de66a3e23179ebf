"""Seeded mutators of the fault campaign (issue 12 item 5) and the loops that drive the CLI with them.

* `LineMutator(seed, kinds, rate)`: turns the frames of a vehicle-sim log into mutated candump lines:
  every line is mutated with probability `rate` by one of `kinds` (groups in `KINDS`): frame faults with
  a good line syntax (CRC, DLC, IDs, counters, duplicates, drops, reordering, new values with a *valid*
  CRC and counter, remote/FD/error/empty frames), time faults (jitter, late frames, big jumps and single
  outlier stamps) and text faults (garbage, binary, NUL, truncation, character flips, long lines, CRLF).
* `fuzz_replays(...)`: chunks of mutated lines, each written as a log and replayed through
  `estimator replay` (in-process with a watchdog, or as a process); every outcome counted.
* `mutate_config(rng, text)` / `mutate_calibration(rng, text)` and `fuzz_setups(...)`: mutated TOML
  through `estimator check-config`; whatever it accepts is replayed, which must exit 0.

Deterministic for a seed. Used by tests/faults/test_faults_fuzz.py (CI sizes) and benchmarks/fuzz.py
(>= 1 M lines, >= 500 configs). Black-box: only the CLI and the bus contract.
"""
from __future__ import annotations

import random
import re
import tomllib
import zlib
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

from faultlib import INPUT_IDS, Frame, estimator, fix_crc, write_lines

H_US = 3_600_000_000
OWN_IDS = (0x300, 0x301, 0x310)
TRUTH_IDS = (0x7A0, 0x7A1)

KINDS = {
    "frame": ("crc", "dlc", "id", "counter", "dup", "drop", "swap", "value", "value_edge", "special"),
    "time": ("jitter", "late"),
    "time_big": ("jump", "outlier", "stampflip"),
    "text": ("garbage", "binary", "truncate", "charflip", "long", "crlf", "space"),
}


def kinds_of(*groups: str) -> tuple[str, ...]:
    return tuple(k for g in groups for k in KINDS[g])


@dataclass
class LineMutator:
    seed: int
    kinds: tuple[str, ...]
    rate: float = 0.1
    long_line: int = 100_000          # characters of a "long" line (the benchmark also makes 10 MB ones)
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self):
        self.rng = random.Random(self.seed)

    # every mutator: (frame, previous output lines) -> lines to write instead of the frame
    def lines(self, frames: list[Frame]) -> list:
        rng, out = self.rng, []
        offset = 0                           # a "jump" shifts every later stamp
        skip_next = False
        for i, fr in enumerate(frames):
            if skip_next:
                skip_next = False
                continue
            fr = replace(fr, us=max(fr.us + offset, 0))
            if rng.random() >= self.rate:
                out.append(fr)
                continue
            kind = rng.choice(self.kinds)
            self.counts[kind] += 1
            if kind == "jump":
                offset += rng.choice((H_US, -H_US, 60_000_000, -60_000_000))
                out.append(replace(fr, us=max(fr.us + offset, 0)))
            elif kind == "swap" and i + 1 < len(frames):
                out.append(replace(frames[i + 1], us=frames[i + 1].us + offset))
                out.append(fr)
                skip_next = True
            else:
                out.extend(getattr(self, "_" + kind)(fr))
        return out

    # ---- frame faults (the line stays a valid candump frame)
    def _crc(self, fr):
        b = bytearray(fr.data)
        if b:
            b[self.rng.randrange(len(b))] ^= 1 << self.rng.randrange(8)
        return [replace(fr, data=bytes(b))]

    def _dlc(self, fr):
        n = self.rng.choice([0, 1, 2, 7, 8]) if len(fr.data) == 8 else 8
        return [replace(fr, data=(fr.data + bytes(8))[:n])]

    def _id(self, fr):
        r = self.rng
        cid, ext = r.choice((
            (r.randrange(0x800), False), (r.randrange(0x20000000), True), (r.choice(INPUT_IDS), False),
            (r.choice(INPUT_IDS), True), (r.choice(OWN_IDS), False), (r.choice(TRUTH_IDS), False)))
        return [replace(fr, can_id=cid, extended=ext)]

    def _counter(self, fr):
        if fr.can_id not in INPUT_IDS or len(fr.data) < 2:
            return [fr]
        b = bytearray(fr.data)
        b[1] = (b[1] & 0xF0) | self.rng.randrange(16)
        return [fix_crc(replace(fr, data=bytes(b)))]

    def _dup(self, fr):
        return [fr] * self.rng.choice((2, 2, 3, 10))

    def _drop(self, fr):
        return []

    def _value(self, fr):
        """New payload with a valid CRC and the frame's own counter: values no sensor would send."""
        if fr.can_id not in INPUT_IDS:
            return [fr]
        b = bytearray(fr.data[:1]) + bytearray([(fr.data[1] & 0x0F) | (self.rng.randrange(16) << 4)]) + \
            bytearray(self.rng.randrange(256) for _ in range(len(fr.data) - 2))
        return [fix_crc(replace(fr, data=bytes(b)))]

    def _value_edge(self, fr):
        """One 16-bit field (a speed or torque) set to an edge pattern: 0, -1 (0xFFFF), +-max, 1, -8000 rpm."""
        if fr.can_id not in INPUT_IDS or len(fr.data) < 4:
            return [fr]
        b = bytearray(fr.data)
        pos = self.rng.randrange(2, len(b) - 1)
        raw = self.rng.choice((0x0000, 0xFFFF, 0x7FFF, 0x8000, 0x0001, (-8000 & 0xFFFF), (-2000 * 4) & 0xFFFF))
        b[pos:pos + 2] = raw.to_bytes(2, "little")
        return [fix_crc(replace(fr, data=bytes(b)))]

    def _special(self, fr):
        r = self.rng
        stamp = f"({fr.us // 1_000_000}.{fr.us % 1_000_000:06d}) {fr.chan} "
        cid = f"{fr.can_id:03X}"
        return [r.choice((
            stamp + f"{cid}#R", stamp + f"{cid}#R{r.randrange(9)}",                 # remote frames
            stamp + f"{cid}##{r.randrange(16):X}{fr.data.hex().upper()}",            # CAN FD
            stamp + f"{cid}##1" + "00" * r.choice((12, 16, 64)),
            stamp + "20000080#0000000000000000",                                    # error frame
            stamp + f"{cid}#",                                                      # zero length
            stamp + f"{cid}#{fr.data.hex().upper()}_{r.randrange(9, 16):X}",        # raw DLC > 8
        ))]

    # ---- time faults
    def _jitter(self, fr):
        return [replace(fr, us=max(fr.us + self.rng.randint(-5000, 5000), 0))]

    def _late(self, fr):
        return [replace(fr, us=max(fr.us - self.rng.randint(1, 1_000_000), 0))]

    def _outlier(self, fr):
        us = self.rng.choice((1_700_000_000_000_000, fr.us + 6 * H_US, fr.us + 1_000 * H_US, 0,
                              fr.us + 10_000_000))
        return [replace(fr, us=us)]

    # ---- text faults (the line is no longer a frame, or not quite)
    def _garbage(self, fr):
        r = self.rng
        return ["".join(r.choice("0123456789abcdefABCDEF#().- RTx\t") for _ in range(r.randrange(1, 60)))]

    def _binary(self, fr):
        return [bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 80)))]

    def _truncate(self, fr):
        ln = fr.line()
        return [ln[:self.rng.randrange(len(ln))]]

    def _charflip(self, fr, in_stamp: bool = False):
        """One character replaced, after the timestamp (`in_stamp`: inside it, a time fault)."""
        ln = list(fr.line())
        end = ln.index(")")
        i = self.rng.randrange(1, end) if in_stamp else self.rng.randrange(end + 1, len(ln))
        ln[i] = self.rng.choice("0123456789" if in_stamp else "0123456789ABCDEF#()._ xZ\x00")
        return ["".join(ln)]

    def _stampflip(self, fr):
        return self._charflip(fr, in_stamp=True)

    def _long(self, fr):
        return [self.rng.choice(("A", "0", "#", " ")) * self.long_line]

    def _crlf(self, fr):
        return [fr.line() + "\r"]

    def _space(self, fr):
        return [fr.line().replace(" ", self.rng.choice(("  ", "\t", " \t ")), 1)]


# --------------------------------------------------------------------------------------- log campaign
@dataclass
class Tally:
    """Outcomes of a campaign: exit codes, internal errors, tracebacks, hangs, and examples of each."""
    runs: int = 0
    lines: int = 0
    codes: Counter = field(default_factory=Counter)
    internal: int = 0
    tracebacks: int = 0
    hangs: int = 0
    bad: list = field(default_factory=list)        # (what, path or case, last stderr line)
    kinds: Counter = field(default_factory=Counter)   # mutations made, by kind
    notes: Counter = field(default_factory=Counter)   # other outcomes worth a count (not failures)

    def add(self, run, where, lines: int = 0) -> None:
        self.runs += 1
        self.lines += lines
        self.codes[run.code] += 1
        last = ([ln for ln in run.stderr.splitlines() if ln.strip()] or [""])[-1][:300]
        what = None
        if run.timed_out:
            self.hangs += 1
            what = "hang"
        elif "Traceback" in run.stderr:
            self.tracebacks += 1
            what = "traceback"
        elif run.code == 1:
            self.internal += 1
            what = "internal error"
        elif run.code != 0 and not last.startswith("estimator: error: "):
            what = "error not on one line"
        if what:
            self.bad.append((what, str(where), last))

    @property
    def ok(self) -> bool:
        return not self.bad

    def summary(self) -> str:
        return (f"{self.runs} runs, {self.lines} lines: exit codes {dict(sorted(self.codes.items()))}, "
                f"{self.internal} internal errors, {self.tracebacks} tracebacks, {self.hangs} hangs")


def fuzz_replays(base: list[Frame], tmp: Path, *, seed: int, kinds, lines: int, chunk: int = 5000,
                 rate: float = 0.1, extra=(), engine: str = "kernel", process: bool = False,
                 timeout: float = 60.0, keep: bool = False, tally: Tally | None = None) -> Tally:
    """`lines` mutated lines in logs of `chunk` frames (windows of `base`, wrapping), each replayed."""
    tally = tally or Tally()
    rng = random.Random(seed)
    made = 0
    k = 0
    while made < lines:
        start = rng.randrange(max(1, len(base) - chunk))
        frames = base[start:start + chunk]
        mut = LineMutator(seed * 1_000_003 + k, tuple(kinds), rate)
        out = mut.lines(frames)
        name = f"fuzz-{seed}-{zlib.crc32(','.join(kinds).encode()) & 0xFFFF:04x}-{k}"
        log = write_lines(Path(tmp) / f"{name}.log", out)
        est = Path(tmp) / f"{name}.out.log"
        run = estimator("replay", log, "--out", est, *extra, timeout=timeout, process=process)
        tally.add(run, f"{log} (seed {seed}, chunk {k}, kinds {','.join(sorted(set(mut.counts)))})", len(out))
        tally.kinds.update(mut.counts)
        if not keep and not (tally.bad and tally.bad[-1][1].startswith(str(log))):
            log.unlink()
        est.unlink(missing_ok=True)
        made += len(out)
        k += 1
    return tally


# ------------------------------------------------------------------------------- config campaign
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, float):
        return "inf" if v == float("inf") else "-inf" if v == float("-inf") else "nan" if v != v else repr(v)
    return str(v)


def to_toml(d: dict) -> str:
    top = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    tabs = [f"[{k}]\n" + "\n".join(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items() if not isinstance(vv, dict))
            for k, v in d.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n\n".join(tabs) + "\n"


def _number_like(rng: random.Random, v):
    """A value near, far from or unlike `v`: mostly scaled (often still inside its range, so that the
    setup is accepted and has to run), else signed, extreme or of another type."""
    num = isinstance(v, (int, float)) and not isinstance(v, bool)
    r = rng.random()
    if num and r < 0.35:
        return type(v)(v * rng.choice((1.1, 0.9, 2, 0.5, 1.0000001, 3, 0.3))) if isinstance(v, float) else \
            v + rng.choice((-1, 1, 2, 16))
    if num and r < 0.55:
        return v * 10 ** rng.uniform(-6, 6)
    if r < 0.65:
        return -v if num else -1
    if r < 0.8:
        return rng.choice((0, 0.0, 1, -1, 1e308, -1e308, 1e-308, float("inf"), float("nan"), 2 ** 63 - 1))
    if r < 0.9 and isinstance(v, float) and abs(v) < 1e18:
        return round(v)
    return rng.choice(("", "x", "1.0", "vcan0", True, False, [], [1, 2], {"a": 1}))


def _scaled(rng: random.Random, v):
    """`v` (a number or list of numbers) scaled by 0.3 ... 3: a plausible value, often inside its range."""
    if isinstance(v, list):
        return [_scaled(rng, x) for x in v]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return v
    f = 10 ** rng.uniform(-0.5, 0.5)
    return v * f if isinstance(v, float) else max(0, round(v * f))


def _mutate_table(rng, d: dict, extra_keys, n: int, gentle: bool = False) -> dict:
    """`n` random mutations of a {section: {key: value}} document; `gentle`: only numbers, scaled."""
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()}
    if gentle:
        pairs = [(sec, key) for sec, tab in d.items() if isinstance(tab, dict) for key, v in tab.items()
                 if not isinstance(v, (bool, str))]
        for sec, key in rng.sample(pairs, min(n, len(pairs))):
            d[sec][key] = _scaled(rng, d[sec][key])
        return d
    for _ in range(n):
        pairs = [(sec, key) for sec, tab in d.items() if isinstance(tab, dict) for key in tab]
        if not pairs or rng.random() < 0.04:          # a whole section left out or of the wrong type
            if not d:
                return d
            sec = rng.choice(list(d))
            if rng.random() < 0.5:
                d.pop(sec)
            else:
                d[sec] = _number_like(rng, 1)
            continue
        sec, key = rng.choice(pairs)
        v = d[sec][key]
        r = rng.random()
        if r < 0.08:
            d[sec].pop(key)
        elif r < 0.14:                   # misspelt
            d[sec][key[:-1] + rng.choice("xs_") if len(key) > 1 else key + "x"] = d[sec].pop(key)
        elif r < 0.2 and extra_keys:                   # a value known to have broken a setup
            s2, k, val = rng.choice(extra_keys)
            if not isinstance(d.get(s2), dict):
                d[s2] = {}
            d[s2][k] = val
        elif isinstance(v, list) and v:
            op = rng.randrange(5)
            v = list(v)
            if op == 0:
                v.pop(rng.randrange(len(v)))
            elif op == 1:
                rng.shuffle(v)
            elif op == 2:
                i = rng.randrange(len(v))
                v[i] = _number_like(rng, v[i])
            elif op == 3:
                v = v + v[-1:]
            else:
                v = [_number_like(rng, x) for x in v]
            d[sec][key] = v
        else:
            d[sec][key] = _number_like(rng, v)
    return d


# values known to have broken a setup (issue 12 failure 6), mixed into the random mutations
_CONFIG_EXTRAS = [("tx", key, i) for key in ("clutch_id", "output_id", "status_id") for i in INPUT_IDS] + [
    ("tx", "status_id", 0x7A0), ("estimator", "variant", "kalman"), ("estimator", "variant", "paper"),
    ("tx", "mode", "every_input"), ("estimator", "e2e", False), ("tx", "period", 0.001), ("estimator", "dt", 0.1),
    ("timeouts", "factor", 1.0), ("timeouts", "silence", 0.05)]
_CALIBRATION_EXTRAS = [("driveline", "r_w", 1e308), ("driveline", "i_f", 1e308), ("driveline", "J_t", 1e-300),
                       ("improved", "slope_filter_powertrain", 1.1), ("improved", "slope_filter_wheels", 1.1),
                       ("improved", "omega_nc", 100.0), ("validity", "timeout", 1e-9), ("kalman", "log_q_Tc", 400.0),
                       ("kalman", "nosuchkey", 1.0)]


def mutate_config(rng: random.Random, text: str, gentle: bool = False) -> str:
    """A mutated service config (mostly 1-3 changes, sometimes many)."""
    d = tomllib.loads(text)
    n = rng.choice((1, 1, 1, 2, 3, 8))
    d = _mutate_table(rng, d, _CONFIG_EXTRAS, n, gentle)
    for sec in ("files",):               # file paths stay the packaged ones unless emptied
        if isinstance(d.get(sec), dict):
            for k, v in list(d[sec].items()):
                if isinstance(v, str) and v and not Path(v).exists():
                    d[sec][k] = ""
    return to_toml(d)


def mutate_calibration(rng: random.Random, text: str, gentle: bool = False) -> str:
    d = tomllib.loads(text)
    n = rng.choice((1, 1, 1, 2, 3, 10))
    return to_toml(_mutate_table(rng, d, _CALIBRATION_EXTRAS, n, gentle))


def _reason(msg: str) -> str:
    """An error message without paths, values and numbers: what kind of refusal it is."""
    msg = re.sub(r"(?:^|(?<=\s))/\S+", "FILE", msg)
    msg = re.sub(r"(got|=) .*", r"\1 ...", msg)
    return re.sub(r"\b0x[0-9A-Fa-f]+\b|-?\d[\d.e+-]*", "N", msg)[:70]


def fuzz_setups(tmp: Path, log: Path, *, seed: int, n: int, default_config: str, default_calibration: str,
                replay_extra=(), tally: Tally | None = None, refused: Counter | None = None) -> Tally:
    """`n` mutated (config, calibration) pairs through `check-config`; each accepted one replays `log`,
    which must exit 0. Counts: tally (check-config + replays), `refused` (first words of the errors)."""
    tally = tally or Tally()
    rng = random.Random(seed)
    tmp = Path(tmp)
    for k in range(n):
        which = rng.choice(("config", "calibration", "both"))
        gentle = rng.random() < 0.5          # half the setups: plausible numbers only (mostly accepted)
        cfg = mutate_config(rng, default_config, gentle) if which in ("config", "both") else default_config
        cal = mutate_calibration(rng, default_calibration, gentle) if which in ("calibration", "both") \
            else default_calibration
        cp, kp = tmp / f"cfg-{seed}-{k}.toml", tmp / f"cal-{seed}-{k}.toml"
        cp.write_text(cfg)
        kp.write_text(cal)
        chk = estimator("check-config", cp, "--calibration", kp, timeout=60)
        tally.add(chk, f"check-config {cp} --calibration {kp}")
        if chk.code == 0:
            out = tmp / f"est-{seed}-{k}.log"
            run = estimator("replay", log, "--out", out, "--config", cp, "--calibration", kp,
                            *replay_extra, timeout=60)
            m = re.search(r"\(([\d.]+) % valid\)", run.stderr)
            if run.code == 0 and (m is None or float(m.group(1)) == 0.0):
                tally.notes["accepted, replay 0 % valid"] += 1
            if run.code != 0 and not run.timed_out:        # accepted means works: a replay exits 0
                tally.bad.append((f"accepted by check-config, replay exit {run.code}", f"{cp} {kp}",
                                  (run.stderr.strip().splitlines() or [""])[-1][:300]))
            tally.add(run, f"replay --config {cp} --calibration {kp}")
            out.unlink(missing_ok=True)
        elif refused is not None:
            msg = ([ln for ln in chk.stderr.splitlines() if ln.startswith("estimator: error: ")] or ["?"])[-1]
            refused[_reason(msg[len("estimator: error: "):])] += 1
        if not any(b[1].find(str(cp)) >= 0 for b in tally.bad):
            cp.unlink()
            kp.unlink()
    return tally


# ------------------------------------------------------------------------------- range corners
def corner_calibrations(text: str, schema) -> list[tuple[str, str]]:
    """(label, calibration TOML) with one numeric key at an end of its range (the lower end of an open
    range just inside it), for every key and both ends; plus all keys at their lower / upper ends at once."""
    base = tomllib.loads(text)

    def end(key, hi: bool) -> float:
        return key.hi if hi else (key.lo + 1e-9 * max(1.0, abs(key.hi)) if key.lo_open else key.lo)

    out = []
    for hi in (False, True):
        d = {sec: dict(tab) if isinstance(tab, dict) else tab for sec, tab in base.items()}
        for sec, keys in schema.items():
            for key in keys:
                if key.kind == "num":
                    d[sec][key.name] = end(key, hi)
        out.append((f"every key at its {'upper' if hi else 'lower'} end", to_toml(d)))
    for sec, keys in schema.items():
        for key in keys:
            if key.kind != "num":
                continue
            for hi in (False, True):
                d = {s: dict(tab) if isinstance(tab, dict) else tab for s, tab in base.items()}
                d[sec][key.name] = end(key, hi)
                out.append((f"[{sec}] {key.name} = {end(key, hi):g}", to_toml(d)))
    return out
