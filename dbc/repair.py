"""Three quirks of real DBC files that cantools refuses or misreads, repaired in the DBC text.

Production DBCs (opendbc has 13 of 115 such files: GM powertrain, Toyota, Tesla, VW MEB, Hyundai
Palisade, ...) open in CANdb++ and in opendbc's own parser but not in cantools 45:

* **a standard frame ID above 11 bits** (``BO_ 316495015 ...`` without the DBC's extended flag, bit 31):
  cantools raises "Standard frame id 0x... is more than 11 bits". An ID of 12..29 bits can only be an
  extended (29-bit) identifier on the bus, so it is read as one: the flag is set on the ``BO_`` line and
  on every statement that names the message by its ID (``CM_ BO_/SG_``, ``BA_ ... BO_/SG_``, ``VAL_``,
  ``SIG_VALTYPE_``, ``BO_TX_BU_``, ``SG_MUL_VAL_``, ``SIG_GROUP_``).
* **a ``VAL_`` or ``SIG_VALTYPE_`` entry of a signal that no message has** (a value table left over from
  a deleted signal): cantools raises "unused VAL_ entries"; the entry describes nothing, so it is dropped.
* **a multiplexer switch written ``m`` instead of ``M``** (``SG_ MO2_Mp_Code m : ...`` beside ``m0``..``m3``
  signals, opendbc's vw_pq.dbc ``Motor_2``): cantools loads it as a plain signal and then drops every
  signal it selects from each decode, while a reader that follows the ``mN`` marks selects by its value.
  In a message with ``mN`` signals but no ``M`` switch, the one signal marked bare ``m`` can only be the
  switch, so it is read as ``M``; anything less clear-cut is left as written.

`repair(text)` (the first two, tried when cantools refuses a file) and `misreads(text)` (the third, applied to
every file, since cantools accepts it and misreads it) give the repaired text and one line per kind of repair
(for the codec's load warning); the text is unchanged when there is nothing to repair. Anything else cantools
refuses stays an error.
"""
from __future__ import annotations

import re

__all__ = ["misreads", "repair"]

_EXTENDED_FLAG = 0x80000000
_BO = re.compile(r"^BO_\s+(\d+)\s+(\w+)\s*:", re.M)
_SG = re.compile(r"^\s*SG_\s+(\w+)", re.M)
# a statement keyword followed by a message ID (`SG_ name` inside a BO_ block has no number: not matched)
_ID_REF = re.compile(r"\b(BO_|SG_|VAL_|SIG_VALTYPE_|BO_TX_BU_|SG_MUL_VAL_|SIG_GROUP_)(\s+)(\d+)\b")
_MUX_BARE = re.compile(r"^(\s*SG_\s+\w+\s+)m(\s*:)", re.M)        # `SG_ name m :`
_MUX_SELECTED = re.compile(r"^\s*SG_\s+\w+\s+m\d+M?\s*:", re.M)     # `SG_ name m3 :`
_MUX_SWITCH = re.compile(r"^\s*SG_\s+\w+\s+(?:m\d+)?M\s*:", re.M)  # `SG_ name M :` / `m3M`
_ENTRY = re.compile(r'^(VAL_|SIG_VALTYPE_)\s+(\d+)\s+(\w+)\b(?:[^;"]|"[^"]*")*;[ \t]*\n?', re.M)


def _blocks(text: str):
    """(frame ID as written, start, end of the block's signal lines) of every BO_ block."""
    heads = list(_BO.finditer(text))
    for k, m in enumerate(heads):
        end = heads[k + 1].start() if k + 1 < len(heads) else len(text)
        stop = re.compile(r"^\S", re.M).search(text, m.end(), end)   # the block ends at the first unindented line
        yield int(m.group(1)), m.end(), stop.start() if stop else end


def _signals_by_id(text: str) -> dict[int, set[str]]:
    """{frame ID as written: the names of its signals} of every BO_ block."""
    out: dict[int, set[str]] = {}
    for i, a, b in _blocks(text):
        out.setdefault(i, set()).update(s.group(1) for s in _SG.finditer(text, a, b))
    return out


def _mux_switches(text: str) -> tuple[str, list[str]]:
    """(text with a bare `m` switch read as `M` where it can only be the switch, names of those messages)."""
    parts, fixed, last = [], [], 0
    heads = {m.end(): m.group(2) for m in _BO.finditer(text)}
    for _, a, b in _blocks(text):
        bare = list(_MUX_BARE.finditer(text, a, b))
        if (len(bare) == 1 and _MUX_SELECTED.search(text, a, b) is not None
                and _MUX_SWITCH.search(text, a, b) is None):
            m = bare[0]
            parts += [text[last:m.start()], m.group(1), "M", m.group(2)]
            last = m.end()
            fixed.append(heads[a])
    parts.append(text[last:])
    return "".join(parts), fixed


def misreads(text: str) -> tuple[str, list[str]]:
    """(DBC text as its author meant it, one line per kind of repair): what cantools accepts but misreads."""
    text, switched = _mux_switches(text)
    if not switched:
        return text, []
    return text, [f"{len(switched)} multiplexer switch(es) marked 'm' read as 'M' (e.g. {switched[0]})"]


def repair(text: str) -> tuple[str, list[str]]:
    """(repaired DBC text, one line per kind of repair made)."""
    notes = []
    ids = {int(m.group(1)) for m in _BO.finditer(text)}
    wide = {i for i in ids if 0x7FF < i <= 0x1FFFFFFF}
    if wide:
        def flag(m):
            i = int(m.group(3))
            return f"{m.group(1)}{m.group(2)}{i | _EXTENDED_FLAG}" if i in wide else m.group(0)

        text = _ID_REF.sub(flag, text)
        notes.append(f"{len(wide)} frame IDs of 12-29 bits without the extended flag read as extended "
                     f"(e.g. 0x{min(wide):X})")
    signals = _signals_by_id(text)
    dropped = []

    def keep(m):
        if m.group(3) in signals.get(int(m.group(2)), ()):
            return m.group(0)
        dropped.append(f"{m.group(1)} {m.group(2)} {m.group(3)}")
        return ""

    text = _ENTRY.sub(keep, text)
    if dropped:
        notes.append(f"{len(dropped)} VAL_/SIG_VALTYPE_ entries of signals no message has dropped "
                     f"(e.g. {dropped[0]})")
    return text, notes
