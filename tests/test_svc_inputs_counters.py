"""The pipeline's input stage checks a production DBC's own alive counters named in its signal map."""
import cantools
import pytest

from dbc.codec import Codec
from estimator.kernel.inputs import InputStage
from estimator.service.signal_map import load_signal_map
from test_bus_shared import shared_file

HYUNDAI = shared_file("dbc", "hyundai_2015_ccan.dbc")


def test_hyundai_alive_counter_repeat_is_rejected_through_the_input_stage():
    db = cantools.database.load_file(str(HYUNDAI), strict=False)
    stage = InputStage(Codec(str(HYUNDAI)), load_signal_map("hyundai_2015_ccan"), no_e2e=False)
    msg = db.get_message_by_name("TCU11")

    def frame(counter):
        sig = {s.name: 0 for s in msg.signals}
        sig.update({"N_TC": 1500.0, "CF_Tcu_Alive1": counter})
        return msg.encode(sig, strict=False)

    ok = [stage.on_frame(msg.frame_id, frame(c), 0.01 * k) for k, c in enumerate([0, 1, 2])]
    assert all(o is not None for o in ok)
    assert any(m == "omega_t" and v == pytest.approx(1500.0 * 3.141592653589793 / 30) for m, v in ok[-1])
    assert stage.on_frame(msg.frame_id, frame(2), 0.03) is None      # repeated counter: rejected
    assert "TCU11" in stage.last_error
