"""Replay a candump log through the packaged setup (`improved`) with some calibration keys overridden (tests)."""
from dataclasses import replace


def replay_with(log, **sections):
    """(estimates, truth) of ``log`` replayed with ``sections`` = {section: {key: value}} over the packaged
    calibration (e.g. ``improved={"ecu_fusion_coast": False}, validity={"claim_sigmas": 0.0}``)."""
    from estimator.calibration import Section
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": "improved"}})
    cal = s.calibration
    for name, keys in sections.items():
        if keys:
            cal = replace(cal, **{name: Section(name, {**getattr(cal, name).as_dict(), **keys})})
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    res = run_replay([str(log)], p, collect=True)
    return res.estimates, res.truth
