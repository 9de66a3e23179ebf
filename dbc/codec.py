"""The one codec of the project: DBC physical values <-> frame bytes, with E2E profile-2 protection.

`Codec(db=None)` is built from a DBC (the packaged `clutch_torque.dbc` by default; a path or a loaded
cantools Database work too, so production DBCs go through the same class).

* ``encode(name_or_id, signals, counter=0) -> bytes``: physical values (DBC units) in, frame bytes out.
  E2E messages get the alive counter (low nibble of byte 1) and the CRC (byte 0) set; their CRC and
  counter signals may be left out of `signals` (they are ignored if present).
  **Out-of-range values saturate** at the signal's DBC [min, max] (intersected with what the raw field can
  hold) — what a production sender does at full scale; every saturation is counted in
  ``Codec.saturations[signal]``. ``strict=True`` raises `EncodeError` instead. NaN/inf, missing signals and
  unknown signal names always raise `EncodeError`.
* ``decode(arbitration_id, data) -> dict``: every signal of the message in physical units, including the
  raw CRC and counter values; choices are not converted to strings (numbers only, like cantools'
  ``decode_choices=False``). Unknown IDs raise `UnknownMessage`, too-short data `DecodeError`.
* ``encode_many(name, columns, counters) -> numpy uint8 array (n, length)``: bulk encode for log generation;
  ``decode_many(name, frames) -> {signal: array}`` and ``e2e_ok_many(name, frames) -> bool array`` the
  bulk inverse (analysis of logs); each equal to the one-frame functions row by row.

Fast path: for every non-multiplexed message whose signals are integers (either byte order), a
specialised encode and decode function is generated from its spec on the message's first encode or
decode (shifts and masks over ``int.from_bytes``); its output is identical to cantools' (tests check
every message with random values).
Other messages (multiplexed, float signals) go through cantools.

Start-up without cantools: the specs derived from a DBC file (`MessageSpec`, `SignalSpec`: plain data)
are kept as a JSON record keyed by the DBC's content hash (dbc/codec_cache.py); a later `Codec` of the
same DBC builds from the record and imports cantools only when a message needs the slow path (`db`, the
cantools Database, is then loaded on first use from the DBC text read at construction). A missing,
stale, corrupt or unwritable cache only means the DBC is read by cantools as before.
"""
from __future__ import annotations

import hashlib
import math
import numbers
import re
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from . import DBC_PATH, missing_hint, resolve_dbc
from .e2e import Profile2, TABLE, INIT, XOR_OUT

__all__ = [
    "Codec", "CodecError", "EncodeError", "DecodeError", "UnknownMessage", "MessageSpec", "SignalSpec",
]

_INVALID_CHOICE = re.compile(r"^(invalid|sna|signal ?not ?available|not ?available|n/?a|error)$", re.I)


class CodecError(ValueError):
    """A DBC the codec cannot work with (one-line message)."""


class EncodeError(ValueError):
    pass


class DecodeError(ValueError):
    pass


class UnknownMessage(KeyError):
    def __str__(self) -> str:  # KeyError quotes its argument; keep one clean line
        return str(self.args[0]) if self.args else "unknown message"


@dataclass(frozen=True)
class SignalSpec:
    name: str
    start: int               # DBC start bit (Intel: LSB, Motorola: MSB in sawtooth numbering)
    length: int
    byte_order: str          # "little_endian" | "big_endian"
    is_signed: bool
    is_float: bool
    scale: float
    offset: float
    minimum: float | None    # DBC range (None when the DBC gives none, or [0|0])
    maximum: float | None
    unit: str
    lo: float                # effective physical limits: DBC range ∩ what the raw field can hold
    hi: float
    invalid_values: frozenset = frozenset()   # physical values whose DBC choice means "invalid"/"SNA"
    receivers: tuple[str, ...] = ()
    mux_signal: str | None = None            # the multiplexer selecting this signal (None: always present)
    mux_ids: tuple[int, ...] = ()            # ... and the multiplexer values that select it

    def in_range(self, value: float) -> bool:
        return self.lo <= value <= self.hi and value not in self.invalid_values


@dataclass
class MessageSpec:
    name: str
    frame_id: int
    is_extended: bool
    length: int
    cycle_time: float | None          # s (GenMsgCycleTime), None when the DBC gives none
    senders: tuple[str, ...]
    signals: tuple[SignalSpec, ...]
    e2e: Profile2 | None = None
    crc_signal: str | None = None
    counter_signal: str | None = None
    fast: bool = False
    payload_signals: tuple[str, ...] = ()   # signals the caller supplies on encode (all but CRC/counter)
    by_name: dict[str, SignalSpec] = field(default_factory=dict)
    _enc: Any = None
    _dec: Any = None
    _fix: Any = None           # saturation/validation of one out-of-range value (set by Codec)


def _limits(sig, raw_lo: int, raw_hi: int) -> tuple[float, float]:
    sc, off = sig.scale, sig.offset
    a, b = raw_lo * sc + off, raw_hi * sc + off
    lo, hi = (a, b) if a <= b else (b, a)
    mn, mx = sig.minimum, sig.maximum
    if mn is not None and mx is not None and mn == 0 and mx == 0:
        mn = mx = None
    if mn is not None:
        lo = max(lo, mn)
    if mx is not None:
        hi = min(hi, mx)
    return lo, hi


def _signal_spec(sig) -> SignalSpec:
    if sig.is_float:
        raw_lo, raw_hi = -math.inf, math.inf
        lo, hi = (sig.minimum if sig.minimum is not None else -math.inf,
                  sig.maximum if sig.maximum is not None else math.inf)
    else:
        if sig.is_signed:
            raw_lo, raw_hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
        else:
            raw_lo, raw_hi = 0, (1 << sig.length) - 1
        lo, hi = _limits(sig, raw_lo, raw_hi)
    mn, mx = sig.minimum, sig.maximum
    if mn == 0 and mx == 0:
        mn = mx = None
    invalid = frozenset(
        raw * sig.scale + sig.offset for raw, name in (sig.choices or {}).items()
        if _INVALID_CHOICE.match(str(name).strip())
    )
    return SignalSpec(sig.name, sig.start, sig.length, sig.byte_order, sig.is_signed, sig.is_float,
                      sig.scale, sig.offset, mn, mx, sig.unit or "", lo, hi, invalid,
                      tuple(sig.receivers or ()), getattr(sig, "multiplexer_signal", None),
                      tuple(sig.multiplexer_ids or ()))


def _attr(msg, name):
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    a = attrs.get(name)
    return None if a is None else a.value


def _message_spec(m) -> MessageSpec:
    """The spec of one cantools Message (plain data: what the codec, the layout and the cache hold)."""
    sigs = tuple(_signal_spec(s) for s in m.signals)
    cyc = m.cycle_time
    spec = MessageSpec(
        name=m.name, frame_id=m.frame_id, is_extended=bool(m.is_extended_frame), length=m.length,
        cycle_time=(cyc / 1000.0) if cyc else None, senders=tuple(m.senders or ()), signals=sigs,
        by_name={s.name: s for s in sigs},
    )
    did = _attr(m, "E2EDataID")
    if did is not None:
        crc = [s for s in sigs if s.byte_order == "little_endian" and s.start == 0 and s.length == 8
               and not s.is_signed]
        cnt = [s for s in sigs if s.byte_order == "little_endian" and s.start == 8 and s.length == 4
               and not s.is_signed]
        if not crc or not cnt or m.length < 2:
            raise CodecError(f"message {m.name} has E2EDataID but no 8-bit CRC at bit 0 and 4-bit "
                             "counter at bit 8")
        spec.e2e = Profile2(int(did))
        spec.crc_signal, spec.counter_signal = crc[0].name, cnt[0].name
    spec.payload_signals = tuple(s.name for s in sigs if s.name not in (spec.crc_signal, spec.counter_signal))
    spec.fast = bool(sigs) and not m.is_multiplexed() and not any(s.is_float for s in sigs) and not m.is_container
    return spec


def _bit_position(s: SignalSpec, length: int) -> int:
    """Shift of the signal's LSB in the frame integer (little-endian int for Intel, big-endian for Motorola)."""
    if s.byte_order == "little_endian":
        return s.start
    msb_lin = (s.start // 8) * 8 + (7 - s.start % 8)
    lsb_lin = msb_lin + s.length - 1
    return 8 * length - 1 - lsb_lin


def _raw_expr(s: SignalSpec, length: int, var: str) -> str:
    shift = _bit_position(s, length)
    e = f"(({var} >> {shift}) & {(1 << s.length) - 1})"
    if s.is_signed:
        sign = 1 << (s.length - 1)
        e = f"(({e} ^ {sign}) - {sign})"
    return e


def _is_identity(sig) -> bool:
    """Scale 1 and offset 0 as DBC integers (cantools then decodes to ints; `sig`: a SignalSpec, which
    keeps the DBC's int/float types of scale and offset, or a cantools Signal)."""
    return (type(sig.scale) is int and type(sig.offset) is int and sig.scale == 1 and sig.offset == 0)


def _gen_decoder(spec: MessageSpec) -> Any:
    lines = ["def _dec(data, _fb=int.from_bytes):"]
    if any(s.byte_order == "little_endian" for s in spec.signals):
        lines.append("    x = _fb(data, 'little')")
    if any(s.byte_order == "big_endian" for s in spec.signals):
        lines.append(f"    y = _fb(data[:{spec.length}], 'big')")
    items = []
    for s in spec.signals:
        raw = _raw_expr(s, spec.length, "x" if s.byte_order == "little_endian" else "y")
        val = raw if _is_identity(s) else f"{raw} * {s.scale!r} + {s.offset!r}"
        items.append(f"{s.name!r}: {val}")
    lines.append("    return {" + ", ".join(items) + "}")
    ns: dict = {}
    exec("\n".join(lines), ns)  # noqa: S102 - source built from the DBC's numbers only
    return ns["_dec"]


def _gen_encoder(spec: MessageSpec, fix) -> Any:
    """Encoder f(signals, counter, strict) -> bytes with the payload assembled as ints."""
    L = spec.length
    has_be = any(s.byte_order == "big_endian" for s in spec.signals)
    lines = ["def _enc(s, counter, strict):", "    x = 0"] + (["    y = 0"] if has_be else [])
    consts: dict[str, Any] = {"_fix": fix, "_T": TABLE}
    for i, s in enumerate(spec.signals):
        if s.name in (spec.crc_signal, spec.counter_signal):
            continue
        shift = _bit_position(s, L)
        mask = (1 << s.length) - 1
        tgt = "x" if s.byte_order == "little_endian" else "y"
        lines.append(f"    v = s[{s.name!r}]")
        lines.append(f"    if not ({s.lo!r} <= v <= {s.hi!r}): v = _fix({i}, v, strict)")
        if _is_identity(s):
            raw = "round(v)"
        elif type(s.scale) is int and type(s.offset) is int:
            # cantools' integer conversion: the exact quotient when (v - offset) is a multiple of scale
            lines.append(f"    q, r = divmod(v - {s.offset!r}, {s.scale!r})")
            raw = f"round(q if r == 0 else (v - {s.offset!r}) / {s.scale!r})"
        else:
            raw = f"round((v - {s.offset!r}) / {s.scale!r})" if s.offset else f"round(v / {s.scale!r})"
        lines.append(f"    {tgt} |= ({raw} & {mask}) << {shift}")
    if spec.e2e is not None:
        consts["_ids"] = spec.e2e.ids
        lines.append("    c = counter & 15")
        lines.append("    x |= c << 8")
    if has_be:
        lines.append(f"    x |= int.from_bytes(y.to_bytes({L}, 'big'), 'little')")
    lines.append(f"    b = x.to_bytes({L}, 'little')")
    if spec.e2e is not None:
        lines.append(f"    crc = {INIT}")
        lines.append("    for v in b[1:]:")
        lines.append("        crc = _T[crc ^ v]")
        lines.append(f"    crc = _T[crc ^ _ids[c]] ^ {XOR_OUT}")
        lines.append("    return bytes((crc,)) + b[1:]")
    else:
        lines.append("    return b")
    exec("\n".join(lines), consts)  # noqa: S102 - source built from the DBC's numbers only
    return consts["_enc"]


def _parse(text: str, strict: bool):
    import cantools

    return cantools.database.load_string(text, database_format="dbc", strict=strict)


def _first_line(e) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def _read_dbc(db) -> tuple[Path, bytes]:
    path = DBC_PATH if db is None else resolve_dbc(db)   # a path, or a packaged name ("opendbc/...")
    try:
        return path, path.read_bytes()
    except OSError as e:
        raise CodecError(f"cannot read DBC {path}: {e.strerror or e}{missing_hint(path)}") from None


def _dbc_text(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("cp1252", errors="replace")   # cantools' own default for DBC files


def _parse_lenient(text: str):
    """(Database, repair notes): non-strict, after dbc/repair.py's repairs of what cantools refuses even so."""
    from .repair import repair

    try:
        return _parse(text, False), []
    except Exception:
        fixed, notes = repair(text)
        if not notes:
            raise
        return _parse(fixed, False), notes


def _parse_checked(path, text: str):
    """(Database, strict, warnings): strict when cantools accepts it so, else non-strict with a warning;
    first what cantools would misread is read as meant (dbc/repair.py misreads: a warning says so)."""
    from .repair import misreads

    text, meant = misreads(text)
    said = [f"DBC {path}: {n}" for n in meant]
    try:
        return _parse(text, True), True, said
    except Exception as e:  # cantools raises many kinds; give one line
        try:  # real DBCs often have overlapping signals etc.: usable, but say so
            db, notes = _parse_lenient(text)
        except Exception:
            raise CodecError(f"invalid DBC {path}: {_first_line(e)}") from None
        how = f" after repairs ({'; '.join(notes)})" if notes else ""
        return db, False, [f"DBC {path} loaded non-strict{how}: {_first_line(e)}"] + said


# -- the cache record (dbc/codec_cache.py): the specs as JSON data ------------------------------------
_TUPLE_FIELDS = frozenset({"receivers", "mux_ids", "senders", "payload_signals"})
_NOT_RECORDED = frozenset({"signals", "e2e", "by_name", "_enc", "_dec", "_fix"})   # rebuilt, not data


def _record(specs, strict: bool, warnings: list[str]) -> dict:
    msgs = []
    for m in specs:
        d = {f.name: getattr(m, f.name) for f in fields(MessageSpec) if f.name not in _NOT_RECORDED}
        d["e2e_data_id"] = m.e2e.e2e_data_id if m.e2e is not None else None
        d["signals"] = [{f.name: getattr(s, f.name) for f in fields(SignalSpec)} for s in m.signals]
        for sd in d["signals"]:
            sd["invalid_values"] = sorted(sd["invalid_values"])
        msgs.append(d)
    return {"strict": strict, "warnings": list(warnings), "messages": msgs}


def _from_record(rec: dict) -> tuple[list[MessageSpec], bool, list[str]]:
    """The specs of a record (KeyError / TypeError / ValueError on a record of another shape)."""
    def tuples(d):
        return {k: tuple(v) if k in _TUPLE_FIELDS else v for k, v in d.items()}

    specs = []
    for d in rec["messages"]:
        d = dict(d)
        sigs = tuple(SignalSpec(**{**tuples(sd), "invalid_values": frozenset(sd["invalid_values"])})
                     for sd in d.pop("signals"))
        did = d.pop("e2e_data_id")
        specs.append(MessageSpec(**tuples(d), signals=sigs, by_name={s.name: s for s in sigs},
                                 e2e=None if did is None else Profile2(did)))
    if not isinstance(rec["strict"], bool) or not all(isinstance(w, str) for w in rec["warnings"]):
        raise ValueError("bad strict/warnings fields")
    return specs, rec["strict"], list(rec["warnings"])


def _cached_specs(path, data: bytes):
    """(specs, strict, warnings, Database or None) of a DBC file: from the cache record of its bytes when
    there is one (no cantools), else parsed by cantools (and the record written for the next time)."""
    from . import codec_cache

    try:
        key = codec_cache.cache_key(data)
    except OSError:          # codec.py unreadable (a zip import): no cache
        key = None
    hit = codec_cache.read(key, _from_record) if key else None
    if hit is not None:
        return (*hit, None)
    db, strict, warnings = _parse_checked(path, _dbc_text(data))
    specs = [_message_spec(m) for m in db.messages]
    if key:
        codec_cache.write(key, _record(specs, strict, warnings))
    return specs, strict, warnings, db


def _crc_many(b, ids):
    """Profile-2 CRCs of n frames (n, length) uint8, the data ID picked by each frame's counter."""
    import numpy as np

    table = np.asarray(TABLE, dtype=np.uint8)
    crc = np.full(b.shape[0], INIT, dtype=np.uint8)
    for j in range(1, b.shape[1]):
        crc = table[crc ^ b[:, j]]
    did = np.asarray(ids, dtype=np.uint8)[b[:, 1] & 0x0F]
    return table[crc ^ did] ^ XOR_OUT


class Codec:
    """DBC codec with E2E profile 2 (see module docstring)."""

    def __init__(self, db=None):
        self.saturations: Counter[str] = Counter()
        self._text = None
        if db is None or isinstance(db, (str, Path)):
            self._path, data = _read_dbc(db)
            specs, self._strict, self.warnings, self._db = _cached_specs(self._path, data)   # warnings: e.g.
            self.sha256 = hashlib.sha256(data).digest()                                     # loaded non-strict
            if self._db is None:
                self._text = _dbc_text(data)    # for `db` on first use (the bytes read here, not a re-read)
        else:                                   # a loaded cantools Database
            self._db, self.sha256, self.warnings, self._path = db, None, [], None
            specs = [_message_spec(m) for m in db.messages]
        self._by_id: dict[int, MessageSpec] = {}
        self._by_name: dict[str, MessageSpec] = {}
        for spec in specs:
            self._prepare(spec)
            self._by_id[spec.frame_id] = spec
            self._by_name[spec.name] = spec

    @property
    def db(self):
        """The cantools Database of the DBC (parsed on first use when the codec was built from its cache)."""
        if self._db is None:
            from .repair import misreads

            text = misreads(self._text)[0]
            self._db = _parse(text, True) if self._strict else _parse_lenient(text)[0]
            self._text = None
        return self._db

    # -- construction ---------------------------------------------------------------------------------
    def _prepare(self, spec: MessageSpec) -> None:
        """The saturation hook of one spec (its generated fast paths are made on first use: `_fast`)."""
        sigs, name = spec.signals, spec.name

        def fix(i, v, strict):
            s = sigs[i]
            if not isinstance(v, numbers.Real) or v != v or v in (math.inf, -math.inf):
                raise EncodeError(f"{name}.{s.name}: not a finite number: {v!r}")
            if strict:
                raise EncodeError(f"{name}.{s.name}={v!r} outside [{s.lo}, {s.hi}]")
            self.saturations[s.name] += 1
            return s.lo if v < s.lo else s.hi

        spec._fix = fix

    @staticmethod
    def _fast(spec: MessageSpec) -> MessageSpec:
        """`spec` with its generated encoder and decoder (from the spec's data alone), made once, on the
        first encode/decode of the message: a start-up builds none (the kernel reads dbc/layout.py's)."""
        if spec._dec is None:
            spec._enc = _gen_encoder(spec, spec._fix)
            spec._dec = _gen_decoder(spec)
        return spec

    # -- lookup ---------------------------------------------------------------------------------------
    @property
    def messages(self) -> list[MessageSpec]:
        return list(self._by_name.values())

    def message(self, name_or_id: str | int) -> MessageSpec:
        try:
            return self._by_name[name_or_id] if isinstance(name_or_id, str) else self._by_id[name_or_id]
        except KeyError:
            what = name_or_id if isinstance(name_or_id, str) else f"0x{name_or_id:X}"
            raise UnknownMessage(f"message {what} not in the DBC") from None

    def __contains__(self, name_or_id) -> bool:
        return name_or_id in (self._by_name if isinstance(name_or_id, str) else self._by_id)

    @property
    def dbc_hash8(self) -> int:
        """First byte of the SHA-256 of the loaded DBC file (0 when built from a Database object)."""
        return self.sha256[0] if self.sha256 else 0

    # -- encode ---------------------------------------------------------------------------------------
    def encode(self, name_or_id: str | int, signals: dict[str, float], counter: int = 0, *,
               strict: bool = False) -> bytes:
        spec = self.message(name_or_id)
        if len(signals) != len(spec.payload_signals):
            self._check_names(spec, signals)
        if spec.fast:
            enc = spec._enc if spec._enc is not None else self._fast(spec)._enc
            try:
                return enc(signals, counter, strict)
            except KeyError as e:
                raise EncodeError(f"{spec.name}: missing signal {e.args[0]}") from None
            except TypeError:
                bad = [k for k in spec.payload_signals if not isinstance(signals.get(k), numbers.Real)]
                raise EncodeError(f"{spec.name}: not a number: {', '.join(bad)}") from None
        return self._encode_slow(spec, signals, counter, strict)

    def _check_names(self, spec: MessageSpec, signals) -> None:
        extra = set(signals) - set(spec.by_name)
        if extra:
            raise EncodeError(f"{spec.name}: unknown signal(s) {', '.join(sorted(map(str, extra)))}")
        missing = [k for k in spec.payload_signals if k not in signals]
        if missing:
            raise EncodeError(f"{spec.name}: missing signal(s) {', '.join(missing)}")

    def _encode_slow(self, spec, signals, counter, strict) -> bytes:
        vals = {}
        for i, s in enumerate(spec.signals):
            if s.name in (spec.crc_signal, spec.counter_signal):
                vals[s.name] = 0
                continue
            v = signals[s.name]
            if not (s.lo <= v <= s.hi):
                v = spec._fix(i, v, strict)
            vals[s.name] = v
        msg = self.db.get_message_by_frame_id(spec.frame_id)
        try:
            data = bytearray(msg.encode(vals, scaling=True, strict=False))
        except Exception as e:
            raise EncodeError(f"{spec.name}: {e}") from None
        if spec.e2e is not None:
            spec.e2e.protect(data, counter)
        return bytes(data)

    def encode_many(self, name_or_id: str | int, columns: dict, counters) -> "Any":
        """Encode n frames of one message at once: columns[signal] -> array (n,), counters (n,) ints.

        Returns a numpy uint8 array of shape (n, length), byte for byte what `encode` gives for each row
        (saturation included, counted per frame). Intel-order messages of ≤ 8 bytes; others loop `encode`.
        """
        import numpy as np

        spec = self.message(name_or_id)
        counters = np.asarray(counters, dtype=np.int64)
        n = counters.shape[0]
        self._check_names(spec, columns)
        if not spec.fast or spec.length > 8 or any(s.byte_order != "little_endian" for s in spec.signals):
            rows = [self.encode(spec.name, {k: float(columns[k][j]) for k in spec.payload_signals},
                                int(counters[j])) for j in range(n)]
            return np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(n, spec.length).copy()
        x = np.zeros(n, dtype=np.uint64)
        for s in spec.signals:
            if s.name in (spec.crc_signal, spec.counter_signal):
                continue
            v = np.asarray(columns[s.name], dtype=np.float64)
            if v.shape != (n,):
                raise EncodeError(f"{spec.name}.{s.name}: expected shape ({n},), got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise EncodeError(f"{spec.name}.{s.name}: not a finite number in column")
            out = (v < s.lo) | (v > s.hi)
            if out.any():
                self.saturations[s.name] += int(out.sum())
                v = np.clip(v, s.lo, s.hi)
            raw = np.round((v - s.offset) / s.scale).astype(np.int64)
            x |= ((raw & ((1 << s.length) - 1)).astype(np.uint64) << np.uint64(s.start))
        if spec.e2e is not None:
            x |= ((counters & 15).astype(np.uint64) << np.uint64(8))
        b = x.astype("<u8").view(np.uint8).reshape(n, 8)[:, :spec.length].copy()
        if spec.e2e is not None:
            b[:, 0] = _crc_many(b, spec.e2e.ids)
        return b

    def decode_many(self, name_or_id: str | int, data) -> dict:
        """Decode n frames of one message at once: data (n, ≥ length) uint8 -> {signal: array (n,)}.

        Values equal `decode` row by row: int64 arrays for signals cantools returns as ints (scale 1,
        offset 0), float64 (raw * scale + offset) for the others. Intel-order messages of ≤ 8 bytes are
        vectorised; others loop `decode`.
        """
        import numpy as np

        spec = self.message(name_or_id)
        data = np.asarray(data, dtype=np.uint8)
        if data.ndim != 2 or data.shape[1] < spec.length:
            raise DecodeError(f"{spec.name}: expected frames of shape (n, {spec.length}), got {data.shape}")
        n = data.shape[0]
        if not spec.fast or spec.length > 8 or any(s.byte_order != "little_endian" for s in spec.signals):
            rows = [self.decode_spec(spec, bytes(r)) for r in data]
            return {s.name: np.asarray([r[s.name] for r in rows]) for s in spec.signals}
        buf = np.zeros((n, 8), dtype=np.uint8)
        buf[:, :spec.length] = data[:, :spec.length]
        x = buf.view("<u8").reshape(n)
        out = {}
        for s in spec.signals:
            raw = ((x >> np.uint64(s.start)) & np.uint64((1 << s.length) - 1)).astype(np.int64)
            if s.is_signed:
                sign = 1 << (s.length - 1)
                raw = (raw ^ sign) - sign
            out[s.name] = raw if _is_identity(s) else raw.astype(np.float64) * s.scale + s.offset
        return out

    def e2e_ok_many(self, name_or_id: str | int, data):
        """Boolean array: which of n frames (n, length) carry a correct profile-2 CRC (all True without E2E)."""
        import numpy as np

        spec = self.message(name_or_id)
        data = np.asarray(data, dtype=np.uint8)
        if spec.e2e is None:
            return np.ones(data.shape[0], dtype=bool)
        return data[:, 0] == _crc_many(data[:, :spec.length], spec.e2e.ids)

    # -- decode ---------------------------------------------------------------------------------------
    def decode(self, arbitration_id: int, data: bytes | bytearray) -> dict[str, float]:
        spec = self._by_id.get(arbitration_id)
        if spec is None:
            raise UnknownMessage(f"message 0x{arbitration_id:X} not in the DBC")
        return self.decode_spec(spec, data)

    def decode_spec(self, spec: MessageSpec, data: bytes | bytearray) -> dict[str, float]:
        if len(data) < spec.length:
            raise DecodeError(f"{spec.name}: {len(data)} data bytes, DBC length {spec.length}")
        if spec.fast:
            return (spec._dec if spec._dec is not None else self._fast(spec)._dec)(data)
        try:
            return self.db.decode_message(spec.frame_id, bytes(data), decode_choices=False, scaling=True)
        except Exception as e:
            raise DecodeError(f"{spec.name}: {e}") from None
