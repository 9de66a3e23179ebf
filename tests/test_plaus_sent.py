"""Whether EstimatorPlausibility (0x314) is sent is decided once (estimator/kernel/outputs.py
plausibility_id): the pipeline sends by it and `estimator verify` (cli._optional_tx_ids) expects by it.
Both agree for output DBCs with and without the message, a moved tx.plausibility_id, and an input DBC
that carries our messages (then it is the output DBC)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from dbc.codec import Codec
from estimator.cli import _optional_tx_ids
from estimator.kernel.contract import PLAUS_MSG
from estimator.kernel.outputs import plausibility_id
from estimator.kernel.pipeline import Pipeline
from estimator.service.replay import run_replay
from estimator.service.setup import load_setup
from vehicle_sim.cli import main as sim_main

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "clutch_torque.dbc"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("plaus")
    text = DBC.read_text()
    block = re.search(r"^BO_ 788 EstimatorPlausibility:.*?\n\n", text, flags=re.S | re.M)
    assert block is not None
    older = text.replace(block.group(0), "")
    older = "\n".join(ln for ln in older.splitlines() if not re.match(r"^(CM_|BA_) (BO_|SG_) 788 ", ln)) + "\n"
    (d / "older.dbc").write_text(older)
    assert PLAUS_MSG not in Codec(str(d / "older.dbc")) and PLAUS_MSG in Codec(str(DBC))
    assert sim_main(["--scenario", "upshift-1-2", "--seed", "1", "--duration", "2", "--log", str(d / "drive.log")]) == 0
    return d


CASES = {   # name: (overrides, is 0x314 sent, its ID)
    "packaged": ({}, True, 0x314),
    "moved id": ({"tx": {"plausibility_id": 0x403}}, True, 0x403),
    "older output dbc": ({"files": {"output_dbc": "{d}/older.dbc"}}, False, None),
    "older output dbc, moved id": ({"files": {"output_dbc": "{d}/older.dbc"}, "tx": {"plausibility_id": 0x403}},
                                   False, None),
    "input dbc with our messages, no plausibility": ({"files": {"dbc": "{d}/older.dbc"}}, False, None),
    "input dbc without, output dbc with": ({"files": {"dbc": "{d}/older.dbc", "output_dbc": str(DBC)}}, True, 0x314),
}


def _overrides(over, d):
    return {sec: {k: (v.format(d=d) if isinstance(v, str) else v) for k, v in keys.items()}
            for sec, keys in over.items()}


@pytest.mark.parametrize("case", CASES)
def test_pipeline_and_verify_agree_and_the_frames_show_it(files, case):
    over, sent, fid = CASES[case]
    setup = load_setup(None, _overrides(over, files))
    pipe = Pipeline.from_setup(setup)
    expected = _optional_tx_ids(setup.config)
    assert pipe.tx_ids.get(PLAUS_MSG) == expected.get(PLAUS_MSG) == fid
    assert (pipe.out.plaus is not None) == sent and pipe.plaus_id == (fid if sent else -1)
    out = files / f"{case.replace(' ', '_').replace(',', '')}.est.log"
    run_replay([str(files / "drive.log")], pipe, out_path=str(out), collect=False)
    ids = {int(ln.split()[2].split("#")[0], 16) for ln in out.read_text().splitlines()}
    assert (fid in ids) == sent and (0x314 in ids) == (fid == 0x314)
    assert set(expected.values()) <= ids | {fid}          # every optional message verify expects was sent


def test_plausibility_id_needs_the_message_and_an_id():
    with_it = Codec(str(DBC))
    assert plausibility_id(with_it, 0x314) == 0x314 and plausibility_id(with_it, 0x403) == 0x403
    assert plausibility_id(with_it, -1) == -1


def test_an_output_dbc_without_the_message_sends_none(files):
    assert plausibility_id(Codec(str(files / "older.dbc")), 0x314) == -1
