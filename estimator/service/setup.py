"""Load and cross-check everything a pipeline needs: config, DBC (codec), signal map, calibration.

`load_setup(config_path, overrides, calibration_path) -> Setup` raises `SetupError` with a one-line
message (the CLI prints it and exits 2). Used by `run` (start and SIGHUP), `replay`, `check-config`.
Besides each part's own checks, what only shows where they meet: our transmit IDs must not be the ID of
an input message (our frames would hide it: the pipeline skips its own IDs), and the configured
variant's observer must build from the calibration (e.g. a calibration's own `[kalman]` table).
Warnings (a misspelt calibration key, a transmit ID another node of the car's DBC uses) are logged
and kept in `Setup.warnings`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

from estimator.config import Config, ConfigError, load_config
from estimator.errors import SetupError  # noqa: F401 - raised here, imported from here by callers


@dataclass
class Setup:
    config: Config
    calibration: object
    codec: object
    signal_map: object
    problems: list          # signal-map problems (warnings/info; errors raise)
    out_codec: object = None  # codec of our output frames (the input codec when its DBC has them)
    warnings: list = field(default_factory=list)   # one line each, also logged


OUR_MESSAGES = ("ClutchTorqueEst", "OutputTorqueEst", "EstimatorStatus")
TX_KEYS = {"clutch_id": "ClutchTorqueEst", "output_id": "OutputTorqueEst", "status_id": "EstimatorStatus",
           "plausibility_id": "EstimatorPlausibility"}
log = logging.getLogger("estimator.setup")


def _check_tx_ids(config, codec, smap) -> list[str]:
    """SetupError when a transmit ID is an input's ID; warnings when another message of the DBC has it."""
    inputs = {codec.message(m).frame_id: m for m in smap.messages}
    warnings = []
    for key, ours in TX_KEYS.items():
        tid = getattr(config.tx, key)
        if tid in inputs:
            raise SetupError(f"tx.{key} = 0x{tid:X} is the ID of the input message {inputs[tid]}: our frames "
                             "would hide it (the pipeline never takes its own IDs as input); choose a free ID")
        if tid in codec and codec.message(tid).name != ours:
            warnings.append(f"tx.{key} = 0x{tid:X} is also the ID of {codec.message(tid).name} in the input DBC "
                            "(another node's message): two senders on one ID")
    return warnings


def input_codec(config):
    """(signal map, codec of the input DBC) of a config: files.dbc, else the DBC the map names (a packaged
    name such as "opendbc/hyundai_2015_ccan.dbc"); SetupError."""
    from dbc.codec import Codec, CodecError
    from estimator.service.signal_map import SignalMapError, load_signal_map

    try:
        smap = load_signal_map(config.files.signal_map or None)
    except SignalMapError as e:
        raise SetupError(str(e)) from None
    try:
        return smap, Codec(config.files.dbc or smap.dbc or None)
    except CodecError as e:
        via = "" if config.files.dbc or not smap.dbc else f"signal map {smap.path} [map] dbc: "
        raise SetupError(f"{via}{e}") from None


def output_codec(config, codec):
    """The codec of our output frames: the input DBC's when it has them and no files.output_dbc is given,
    else files.output_dbc (the packaged DBC by default); SetupError."""
    from dbc.codec import Codec, CodecError

    if not config.files.output_dbc and "ClutchTorqueEst" in codec:
        return codec
    try:
        return Codec(config.files.output_dbc or None)
    except CodecError as e:
        raise SetupError(f"output DBC: {e}") from None


def load_setup(config_path=None, overrides: dict | None = None, calibration_path=None) -> Setup:
    from estimator.calibration import CalibrationError, load_calibration
    from estimator.service.signal_map import check_signal_map

    try:
        config = load_config(config_path, overrides)
    except ConfigError as e:
        raise SetupError(str(e)) from None
    smap, codec = input_codec(config)
    problems = check_signal_map(smap, codec, e2e=config.estimator.e2e)
    errors = [p for p in problems if p.severity == "error"]
    if errors:
        more = f" (+{len(errors) - 1} more: run `estimator check-config`)" if len(errors) > 1 else ""
        raise SetupError(f"signal map {smap.path}: {errors[0]}{more}")
    out_codec = output_codec(config, codec)
    warnings = _check_tx_ids(config, codec, smap)
    for name in OUR_MESSAGES:
        if name not in out_codec:
            raise SetupError(f"output DBC {config.files.output_dbc or 'packaged'} lacks our message {name}")
    from estimator.kernel.observers.base import UnknownVariant, observer_class

    try:
        observer = observer_class(config.estimator.variant)
    except UnknownVariant as e:
        raise SetupError(str(e)) from None
    cal_path = calibration_path or config.files.calibration or None
    try:
        calibration = load_calibration(cal_path)
    except CalibrationError as e:
        raise SetupError(str(e)) from None      # names the calibration and the key
    except OSError as e:
        raise SetupError(f"cannot read calibration {cal_path}: {e.strerror or e}") from None
    try:
        observer.from_calibration(calibration, config.estimator.dt)   # what the core builds: fail here, in one line
    except (CalibrationError, ValueError, ArithmeticError) as e:
        raise SetupError(f"calibration {calibration.source} for the {config.estimator.variant} variant: {e}") \
            from None
    warnings += calibration.warnings
    for w in warnings:
        log.warning("%s", w)
    return Setup(config, calibration, codec, smap, problems, out_codec, warnings)
