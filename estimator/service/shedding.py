"""Load shedding of the live receive path: how far behind the reader is, and which frames of a backlog go.

    meter = BacklogMeter()
    lag = meter.lag(stamp, mono)           # s the frame waited in the queue before we read it
    meter.ahead(stamp, mono)               # s the stamp is later than any arrival could be (clock jump)
    res = shed(frames, inputs)             # the newest data frame of each input message, in order

The rule (docs/service.md, "Frames lost on a slow CPU"): when a frame is read more than `bus.max_lag`
after it arrived, the daemon drains the socket's queue up to the first frame that waited less than
max_lag / 2 and keeps, of every input message, only its newest data frame (oldest frames go first, whole frames, no message is left out); error frames stay (they are
counted), remote and foreign frames go. The kept frames keep their order and their own receive stamps.

Lag = (monotonic time read - frame stamp) above its smallest value seen: the stamps may be on any clock
that runs at real-time rate (an adapter's clock), only their difference to the monotonic clock matters;
where the stamp clock is known (SocketCAN: CLOCK_REALTIME) the floor starts at the clocks' offset, so a
daemon already behind with its first frames is measured too. The floor creeps up by `creep` s per s so that a
clock running slightly slower than the monotonic one (NTP slewing: <= 500 ppm) never reads as lag.
Pure: the caller passes both times.
"""
from __future__ import annotations

from collections import Counter
from typing import NamedTuple

CREEP = 1e-3        # s per s: above the largest rate difference of two clocks NTP keeps (500 ppm)


class BacklogMeter:
    def __init__(self, creep: float = CREEP):
        self.creep = creep
        self._floor: float | None = None      # smallest (mono - stamp) seen
        self._floor_mono = 0.0

    def reset(self, floor: float | None = None, mono: float = 0.0) -> None:
        """Forget the floor (a new bus, a re-anchored clock), or start from a known one: (monotonic -
        stamp clock) when the stamp clock is known (SocketCAN: CLOCK_REALTIME), so that a backlog at
        the very start is measured too."""
        self._floor, self._floor_mono = floor, mono

    def ahead(self, stamp: float, mono: float) -> float:
        """How much later the stamp is than any arrival could be (> 0: the frame clock jumped forward)."""
        return 0.0 if self._floor is None else self._floor - (mono - stamp)

    def lag(self, stamp: float, mono: float) -> float:
        d = mono - stamp
        if self._floor is not None:
            floor = self._floor + self.creep * (mono - self._floor_mono)
            if d > floor:
                return d - floor
        self._floor, self._floor_mono = d, mono
        return 0.0


class Shed(NamedTuple):
    kept: list               # frames to process, in their order
    lost: Counter            # (arbitration_id, is_extended_id) of an input -> data frames dropped
    other: int               # remote frames and frames of no input dropped


def shed(frames: list, inputs) -> Shed:
    """Keep the newest data frame of each input (`inputs`: a set of (arbitration_id, is_extended_id)) and
    every error frame; drop the rest, counted."""
    newest: dict = {}
    other = 0
    for i, m in enumerate(frames):
        if m.is_error_frame:
            continue
        key = (m.arbitration_id, m.is_extended_id)
        if m.is_remote_frame or key not in inputs:
            other += 1
        else:
            newest[key] = i
    keep = set(newest.values())
    kept, lost = [], Counter()
    for i, m in enumerate(frames):
        if i in keep or m.is_error_frame:
            kept.append(m)
        elif not m.is_remote_frame and (m.arbitration_id, m.is_extended_id) in inputs:
            lost[(m.arbitration_id, m.is_extended_id)] += 1
    return Shed(kept, lost, other)
