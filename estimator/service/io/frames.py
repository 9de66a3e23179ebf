"""`FrameArrays`: a log's frames as numpy columns (the batch engine's input/output), in log order.

Built by `estimator.service.io.candump_batch.read_candump_arrays` (candump, compiled scanner) or by
`FrameArrays.from_messages` from any python-can reader's messages; `message(i)` rebuilds frame i as the
per-message reader would have yielded it (a `LogMessage`).

Columns: ``ts_ns`` int64 (the message's ``timestamp_ns``; ``round(timestamp * 1e9)`` for messages without
it), ``timestamp`` float64 (the message's ``.timestamp`` exactly), ``arbitration_id`` int64 (no flag bits),
``is_extended``/``is_rx``/``is_error``/``is_remote``/``is_fd``/``brs``/``esi`` bool, ``dlc`` and ``length``
(``len(data)``) int64, ``data`` uint8 (n, W) with W = max(8, longest frame) and zeros beyond ``length``,
``channel`` int16 index into ``channels`` (names in order of first appearance; ``str(msg.channel)``,
None -> "").
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .base import LogMessage

_NS = 1_000_000_000
_BOOL_COLS = ("is_extended", "is_rx", "is_error", "is_remote", "is_fd", "brs", "esi")
_COLS = ("ts_ns", "timestamp", "arbitration_id") + _BOOL_COLS + ("dlc", "length", "data", "channel")
MAX_CHANNELS = int(np.iinfo(np.int16).max) + 1


@dataclass(eq=False)
class FrameArrays:
    ts_ns: np.ndarray
    timestamp: np.ndarray
    arbitration_id: np.ndarray
    is_extended: np.ndarray
    is_rx: np.ndarray
    is_error: np.ndarray
    is_remote: np.ndarray
    is_fd: np.ndarray
    brs: np.ndarray
    esi: np.ndarray
    dlc: np.ndarray
    length: np.ndarray
    data: np.ndarray
    channel: np.ndarray
    channels: list

    def __len__(self) -> int:
        return len(self.ts_ns)

    @classmethod
    def empty(cls, width: int = 8) -> FrameArrays:
        z = np.zeros(0, np.int64)
        b = np.zeros(0, bool)
        return cls(ts_ns=z, timestamp=np.zeros(0, np.float64), arbitration_id=z.copy(),
                   **{k: b.copy() for k in _BOOL_COLS}, dlc=z.copy(), length=z.copy(),
                   data=np.zeros((0, max(8, width)), np.uint8), channel=np.zeros(0, np.int16), channels=[])

    @classmethod
    def from_messages(cls, msgs: Iterable) -> FrameArrays:
        """Any python-can reader's messages (or `LogMessage`s) -> columns; one pass, plain Python."""
        ts_ns, ts, arb, dlc, length, chan = [], [], [], [], [], []
        flags = {k: [] for k in _BOOL_COLS}
        payloads = []
        names: dict[str, int] = {}
        for m in msgs:
            t = m.timestamp
            ns = getattr(m, "timestamp_ns", None)
            if ns is None:
                ns = round((t or 0.0) * _NS)
            ts_ns.append(ns)
            ts.append(t)
            arb.append(m.arbitration_id)
            flags["is_extended"].append(m.is_extended_id)
            flags["is_rx"].append(m.is_rx)
            flags["is_error"].append(m.is_error_frame)
            flags["is_remote"].append(m.is_remote_frame)
            flags["is_fd"].append(m.is_fd)
            flags["brs"].append(m.bitrate_switch)
            flags["esi"].append(m.error_state_indicator)
            dlc.append(m.dlc)
            d = bytes(m.data) if m.data is not None else b""
            payloads.append(d)
            length.append(len(d))
            c = "" if m.channel is None else str(m.channel)
            k = names.get(c)
            if k is None:
                k = names[c] = len(names)
                if k >= MAX_CHANNELS:
                    raise ValueError(f"more than {MAX_CHANNELS} channels in one log")
            chan.append(k)
        n = len(ts_ns)
        if not n:
            return cls.empty()
        try:
            ts_ns_a = np.array(ts_ns, dtype=np.int64)
        except OverflowError:
            raise ValueError("a timestamp beyond the int64 nanosecond range (year 2262)") from None
        length_a = np.array(length, dtype=np.int64)
        width = max(8, int(length_a.max()))
        data = np.zeros((n, width), np.uint8)
        if width == 8 and all(len(p) == 8 for p in payloads):
            data[:] = np.frombuffer(b"".join(payloads), np.uint8).reshape(n, 8)
        else:
            flat = np.frombuffer(b"".join(payloads), np.uint8)
            rows = np.repeat(np.arange(n), length_a)
            cols = np.arange(len(flat)) - np.repeat(np.cumsum(length_a) - length_a, length_a)
            data[rows, cols] = flat
        return cls(ts_ns=ts_ns_a, timestamp=np.array(ts, dtype=np.float64),
                   arbitration_id=np.array(arb, dtype=np.int64),
                   **{k: np.array(v, dtype=bool) for k, v in flags.items()},
                   dlc=np.array(dlc, dtype=np.int64), length=length_a, data=data,
                   channel=np.array(chan, dtype=np.int16), channels=list(names))

    @classmethod
    def concat(cls, parts: list[FrameArrays]) -> FrameArrays:
        """Parts back to back (channel names merged in order of first appearance, data widened)."""
        parts = list(parts)
        if not parts:
            return cls.empty()
        width = max(p.data.shape[1] for p in parts)
        names: dict[str, int] = {}
        chans = []
        for p in parts:
            remap = np.zeros(max(1, len(p.channels)), np.int16)
            for i, c in enumerate(p.channels):
                k = names.get(c)
                if k is None:
                    k = names[c] = len(names)
                    if k >= MAX_CHANNELS:
                        raise ValueError(f"more than {MAX_CHANNELS} channels in one log")
                remap[i] = k
            chans.append(remap[p.channel] if len(p) else np.zeros(0, np.int16))
        data = np.zeros((sum(len(p) for p in parts), width), np.uint8)
        pos = 0
        for p in parts:
            data[pos:pos + len(p), :p.data.shape[1]] = p.data
            pos += len(p)
        cols = {k: np.concatenate([getattr(p, k) for p in parts])
                for k in _COLS if k not in ("data", "channel")}
        return cls(**cols, data=data, channel=np.concatenate(chans).astype(np.int16), channels=list(names))

    def take(self, idx) -> FrameArrays:
        """The frames at `idx` (index array or boolean mask), channel list reduced to those used."""
        cols = {k: getattr(self, k)[idx] for k in _COLS}
        return _compact_channels(type(self)(**cols, channels=list(self.channels)))

    def message(self, i: int) -> LogMessage:
        """Frame i as a `LogMessage` (what the candump reader yields; python-can readers' fields kept)."""
        from .candump import _make

        n = int(self.length[i])
        remote = bool(self.is_remote[i])
        m = _make(int(self.ts_ns[i]), self.channels[int(self.channel[i])], int(self.arbitration_id[i]),
                  bool(self.is_extended[i]), bool(self.is_error[i]), self.data[i, :n].tobytes(),
                  fd=bool(self.is_fd[i]), brs=bool(self.brs[i]), esi=bool(self.esi[i]), remote=remote,
                  dlc=int(self.dlc[i]), is_rx=bool(self.is_rx[i]))
        m.timestamp = float(self.timestamp[i])
        return m

    def messages(self):
        for i in range(len(self)):
            yield self.message(i)


def _compact_channels(fa: FrameArrays) -> FrameArrays:
    """Channel names reduced to those the frames use, numbered in order of first appearance."""
    if not len(fa):
        fa.channels = []
        return fa
    used = np.flatnonzero(np.bincount(fa.channel, minlength=len(fa.channels)))
    if len(used) <= 64:                  # a few O(n) passes beat a sort of the whole column
        first = np.array([np.argmax(fa.channel == c) for c in used])
    else:
        used, first = np.unique(fa.channel, return_index=True)
    order = used[np.argsort(first)]
    if len(order) == len(fa.channels) and np.array_equal(order, np.arange(len(order))):
        return fa
    remap = np.zeros(len(fa.channels), np.int16)
    remap[order] = np.arange(len(order), dtype=np.int16)
    fa.channel = remap[fa.channel]
    fa.channels = [fa.channels[k] for k in order]
    return fa
