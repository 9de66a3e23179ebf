"""dbc/repair.py: the two quirks of real DBCs that cantools refuses even non-strict are repaired on load
(a warning says so); everything else cantools refuses stays a one-line CodecError."""
import pytest

from dbc import layout
from dbc.codec import Codec, CodecError
from dbc.repair import repair

_HEAD = 'VERSION ""\nBU_: A B\n'
# a 29-bit ID written without the DBC's extended flag (bit 31), as in opendbc's vw_meb.dbc
_WIDE = (_HEAD + 'BO_ 316495015 Cam: 8 A\n SG_ Speed : 0|16@1+ (0.01,0) [0|655.35] "km/h" B\n'
         ' SG_ Mode : 16|4@1+ (1,0) [0|15] "" B\n\n'
         'BO_ 100 Std: 2 A\n SG_ Temp : 0|8@1+ (1,-40) [-40|215] "" B\n\n'
         'CM_ BO_ 316495015 "camera";\nCM_ SG_ 316495015 Speed "vehicle speed";\n'
         'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;\nBA_ "GenMsgCycleTime" BO_ 316495015 20;\n'
         'VAL_ 316495015 Mode 15 "SNA" 1 "on; really" 0 "off" ;\n')
# a value table of a signal that no message has (left over from a deleted one), as in tesla_can.dbc
_UNUSED = (_HEAD + 'BO_ 200 M: 2 A\n SG_ Gear : 0|4@1+ (1,0) [0|15] "" B\n\n'
           'VAL_ 200 Gear 15 "invalid" 1 "first" ;\nVAL_ 200 OldSignal 1 "x; y" 0 "z" ;\n'
           'VAL_ 999 Gone 0 "q" ;\n')


def _write(tmp_path, text, name="car.dbc"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_repair_leaves_a_clean_dbc_alone():
    text = _HEAD + 'BO_ 100 Std: 2 A\n SG_ Temp : 0|8@1+ (1,-40) [-40|215] "" B\n'
    assert repair(text) == (text, [])


def test_wide_standard_id_is_read_as_extended_everywhere(tmp_path):
    c = Codec(_write(tmp_path, _WIDE))
    assert c.warnings and "after repairs" in c.warnings[0] and "read as extended" in c.warnings[0]
    spec = c.message("Cam")
    assert (spec.frame_id, spec.is_extended) == (316495015, True)
    assert (c.message("Std").frame_id, c.message("Std").is_extended) == (100, False)
    assert spec.cycle_time == pytest.approx(0.020)             # BA_ ... BO_ id followed the flag
    assert spec.by_name["Mode"].invalid_values == {15.0}        # VAL_ id too ("SNA" means invalid)
    data = c.encode("Cam", {"Speed": 88.5, "Mode": 1})
    assert c.decode(316495015, data) == {"Speed": 88.5, "Mode": 1}
    lay = layout.MessageLayout(spec)                            # the kernel's bit layout agrees
    layout.decode_bytes(lay, data)
    assert [s.value for s in lay.signals] == [88.5, 1.0]
    assert c.db.get_message_by_name("Cam").comment == "camera"  # the lazily parsed Database too


def test_unused_value_tables_are_dropped_used_ones_kept(tmp_path):
    c = Codec(_write(tmp_path, _UNUSED))
    assert "2 VAL_/SIG_VALTYPE_ entries" in c.warnings[0]
    assert c.message("M").by_name["Gear"].invalid_values == {15.0}
    assert c.decode(200, b"\x01\x00") == {"Gear": 1}


def test_repaired_dbc_from_the_cache_parses_its_database_again(tmp_path, monkeypatch):
    p = _write(tmp_path, _UNUSED)
    Codec(p)                                                    # writes the cache record
    c = Codec(p)                                                # built from it, no Database yet
    assert c.db.get_message_by_name("M").signals[0].choices[1] == "first"


@pytest.mark.parametrize("text, why", [
    (_HEAD + 'BO_ 1075054137 Big: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n', "more than 11 bits"),
    (_HEAD + 'BO_ 1275 2017_5: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" B\n', "Invalid syntax"),
])
def test_what_cannot_be_repaired_stays_a_one_line_error(tmp_path, text, why):
    with pytest.raises(CodecError) as e:
        Codec(_write(tmp_path, text))
    msg = str(e.value)
    assert why in msg and "\n" not in msg and msg.startswith("invalid DBC ")


# a multiplexer switch marked `m` instead of `M` beside m0/m1 signals, as in opendbc's vw_pq.dbc Motor_2
_BARE_M = (_HEAD + 'BO_ 648 Mot: 2 A\n SG_ Code m : 6|2@1+ (1,0) [0|3] "" B\n'
           ' SG_ Vers m0 : 0|6@1+ (1,0) [0|63] "" B\n SG_ MaxMo m1 : 0|6@1+ (10,0) [0|630] "Nm" B\n'
           ' SG_ Temp : 8|8@1+ (1,-40) [-40|215] "" B\n')


def test_bare_m_switch_is_read_as_the_multiplexer_by_codec_layout_and_cantools(tmp_path):
    from dbc.repair import misreads
    fixed, notes = misreads(_BARE_M)
    assert notes and "read as 'M'" in notes[0] and "Mot" in notes[0]
    assert " SG_ Code M : " in fixed and fixed.count("\n") == _BARE_M.count("\n")
    for _ in range(2):                                          # parsed, then from the cache record
        c = Codec(_write(tmp_path, _BARE_M))
        assert any("read as 'M'" in w for w in c.warnings)
        data = bytes([0x40 | 5, 60])                            # Code 1 -> MaxMo = 5 x 10 Nm
        assert c.decode(648, data) == {"Code": 1, "MaxMo": 50, "Temp": 20}
        assert c.db.decode_message(648, data, decode_choices=False) == {"Code": 1, "MaxMo": 50, "Temp": 20}
        lay = layout.MessageLayout(c.message("Mot"))
        layout.decode_bytes(lay, data)
        assert {s.name: s.value for s in lay.signals if s.present} == {"Code": 1.0, "MaxMo": 50.0, "Temp": 20.0}


@pytest.mark.parametrize("text", [
    _BARE_M.replace(" SG_ Vers m0 :", " SG_ Vers :").replace(" SG_ MaxMo m1 :", " SG_ MaxMo :"),  # no mN
    _BARE_M.replace(" SG_ Temp :", " SG_ Temp m :"),                                             # two bare m
    _BARE_M.replace(" SG_ Temp :", " SG_ Temp M :"),                                             # an M exists
])
def test_bare_m_is_left_alone_where_it_is_not_clearly_the_switch(text):
    from dbc.repair import misreads
    assert misreads(text) == (text, [])
