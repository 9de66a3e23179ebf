"""What a car's bus gives the estimator: which measurements it carries, and their sensor latencies.

One source for "which output needs which inputs" (issue 11 item 4), used by the core (its required-input
set and which outputs it reports as available) and by ``check-config`` (``SignalMap.capabilities``):

* ``T_c`` (lumped clutch torque, UIO eq. 14): engine and turbine speed (+ the calibration's converter map);
* ``T_o`` and ``T_L`` (output-shaft SMO / twist, eqs. 21-25, 7, 22): output-shaft speed and the driven
  axle's two wheel speeds;
* ``T_c1/T_c2`` (split, eqs. 15-17): both of the above plus the gear state (actual and target gear).

An output whose inputs the bus does not carry is *not available*: the core reports it as 0, never valid
(docs/conventions.md, "Outputs not available"). The sensor latencies (``delay_powertrain`` on the
powertrain speeds, ``delay_wheels`` on the wheel speeds; the ``improved`` variant compensates them) are a
property of the bus too: the signal map's ``[delays]`` table gives them (docs/dbc.md).

Plain Python (not compiled): read once when a core is built.
"""
from __future__ import annotations

from dataclasses import dataclass

from estimator.kernel.contract import (GEAR_ACTUAL, GEAR_TARGET, MEASUREMENT_INDEX, N_MEAS, OMEGA_E,
                                       OMEGA_OUT, OMEGA_T, V_W_FL, V_W_FR, V_W_RL, V_W_RR)

#: the outputs in the order check-config prints them
OUTPUTS = ("T_c", "T_c1/T_c2", "T_o", "T_L")
ALL = frozenset(range(N_MEAS))


def driven_wheels(driven_axle: str | None) -> tuple[tuple[int, int], ...]:
    """The wheel-speed pairs that may serve as the driven axle (both axles when it is not known)."""
    if driven_axle == "front":
        return ((V_W_FL, V_W_FR),)
    if driven_axle == "rear":
        return ((V_W_RL, V_W_RR),)
    return ((V_W_FL, V_W_FR), (V_W_RL, V_W_RR))


def outputs_available(available, driven_axle: str | None = None) -> dict[str, bool]:
    """{output: can be estimated} for a set of available measurement indices (see the module docstring)."""
    has = frozenset(available)
    tc = OMEGA_E in has and OMEGA_T in has
    to = OMEGA_OUT in has and any(a in has and b in has for a, b in driven_wheels(driven_axle))
    split = tc and to and GEAR_ACTUAL in has and GEAR_TARGET in has
    return {"T_c": tc, "T_c1/T_c2": split, "T_o": to, "T_L": to}


def indices(names) -> frozenset:
    """Measurement indices of canonical names (unknown names ignored)."""
    return frozenset(MEASUREMENT_INDEX[n] for n in names if n in MEASUREMENT_INDEX)


@dataclass(frozen=True)
class BusProfile:
    """The measurements a bus carries (indices of estimator/kernel/contract.py) and its sensor latencies (s)."""

    available: frozenset = ALL
    delay_powertrain: float = 0.0
    delay_wheels: float = 0.0

    def outputs(self, driven_axle: str | None = None) -> dict[str, bool]:
        return outputs_available(self.available, driven_axle)

    @classmethod
    def from_signal_map(cls, smap, cal=None) -> "BusProfile":
        """The profile of a loaded signal map; a latency the map does not give is the calibration's
        deprecated ``[improved] delay_*`` key if it still has one (calibration.py warns), else 0."""
        legacy = getattr(cal, "legacy", None) or {}
        delays = getattr(smap, "delays", None) or {}
        return cls(indices(smap.mappings),
                   float(delays.get("powertrain", legacy.get("delay_powertrain", 0.0))),
                   float(delays.get("wheels", legacy.get("delay_wheels", 0.0))))

    @classmethod
    def default(cls, cal=None) -> "BusProfile":
        """The bus of our own DBC (the packaged ``ours`` signal map): every measurement, its latencies."""
        return cls.from_signal_map(_ours(), cal)


_OURS: list = []


def _ours():
    """The packaged ``ours`` signal map (read once)."""
    if not _OURS:
        from estimator.service.signal_map import load_signal_map

        _OURS.append(load_signal_map(None))
    return _OURS[0]
