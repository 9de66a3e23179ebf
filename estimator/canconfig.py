"""Which CAN bus to open: our flags, then our TOML, then python-can's own configuration.

    overrides = bus_overrides(namespace)      # -i/-c/-b/--fd/--data-bitrate/--timing/--bus-kwargs -> [bus]
    config = with_python_can_fallback(config) # empty [bus] keys filled from can.util.load_config()
    require_bus(config, command)              # UsageError saying what to pass when none is configured

The flags are python-can's own (`can.cli.add_bus_arguments`, as `can.logger` / `can.player` take them);
python-can's configuration is `can.util.load_config()`: CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE /
CAN_CONFIG, /etc/can.conf, ~/can.conf, ~/.can, ~/.canrc ([default] section). Every key it gives beyond
interface, channel, bitrate, fd and data_bitrate goes into `bus.kwargs` (unless our config sets it).
"""
from __future__ import annotations

import dataclasses

from estimator.errors import UsageError

_OURS = ("interface", "channel", "bitrate", "fd", "data_bitrate")


def bus_overrides(a) -> dict:
    """[bus] overrides from python-can's bus flags in an argparse namespace (absent flags: None)."""
    kw = dict(getattr(a, "bus_kwargs", None) or {})
    if getattr(a, "timing", None) is not None:
        kw["timing"] = a.timing
    return {"interface": getattr(a, "interface", None), "channel": getattr(a, "channel", None),
            "bitrate": getattr(a, "bitrate", None), "fd": True if getattr(a, "fd", False) else None,
            "data_bitrate": getattr(a, "data_bitrate", None), "kwargs": kw or None}


def python_can_config() -> dict:
    """python-can's configuration (can.util.load_config), {} when it configures no interface."""
    import can

    try:
        cfg = can.util.load_config()
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError):
        return {}
    except Exception:  # noqa: BLE001 - a broken ~/.canrc must not stop a bus given another way
        return {}
    return {k: v for k, v in cfg.items() if v is not None}


def with_python_can_fallback(config, pycan: dict | None = None):
    """`config` with the [bus] keys it leaves empty (interface, channel, bitrate 0, ...) taken from
    python-can's configuration. Flags and our TOML are already merged into `config`: they win."""
    b = config.bus
    if b.interface and b.channel and b.bitrate and b.data_bitrate:
        return config
    pc = python_can_config() if pycan is None else pycan
    if not pc:
        return config
    # python-can's keys apply only to the interface they were written for
    if b.interface and pc.get("interface") not in (None, b.interface):
        return config
    new = {}
    if not b.interface and pc.get("interface"):
        new["interface"] = str(pc["interface"])
    if not b.channel and pc.get("channel") is not None:
        new["channel"] = str(pc["channel"])
    if not b.bitrate and isinstance(pc.get("bitrate"), int):
        new["bitrate"] = pc["bitrate"]
    if not b.fd and pc.get("fd"):
        new["fd"] = True
    if not b.data_bitrate and isinstance(pc.get("data_bitrate"), int):
        new["data_bitrate"] = pc["data_bitrate"]
    extra = {k: v for k, v in pc.items() if k not in _OURS and k not in b.kwargs}
    if extra:
        new["kwargs"] = {**extra, **b.kwargs}
    if not new:
        return config
    return dataclasses.replace(config, bus=dataclasses.replace(b, **new))


def require_bus(config, command: str = "estimator run") -> None:
    """UsageError naming what to pass when no interface or channel is configured anywhere."""
    b = config.bus
    missing = [n for n, v in (("interface", b.interface), ("channel", b.channel)) if not v]
    if not missing:
        return
    raise UsageError(f"no CAN {' and '.join(missing)} configured: pass e.g. `{command} -i socketcan -c can0` "
                     "(-i/--interface, -c/--channel), or set [bus] interface/channel in --config FILE, or "
                     "python-can's CAN_INTERFACE/CAN_CHANNEL or ~/.canrc")
