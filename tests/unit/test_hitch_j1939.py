"""hitch.dbc codec: byte vectors, the checksum rule, rolling counter, corrupt frames."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ecu.control.j1939_hitch import (HitchFault, HitchMode, build_hitch_command,
                                     build_hitch_status, hitch_db, parse_hitch_command,
                                     parse_hitch_status)
from ecu.dbc import frame_checksum
from ecu.errors import ProtocolError

DB = hitch_db()


def test_pgns_and_addressing():
    assert DB.pgn("HitchCommand") == 0xEF00
    assert DB.pgn("HitchStatus") == 0xFF48
    f = build_hitch_command(DB, -12.5, HitchMode.LATERAL_SETPOINT, 3, source=0x80, destination=0x90)
    assert f.arbitration_id == 0x18EF9080  # priority 6, PF 0xEF, PS = destination, SA


@pytest.mark.parametrize("pct,mode,counter,sa,data", [
    # setpoint -1250 = 0xFB1E; mode 1 | reserved nibble 0xF0; bytes 3-5 reserved 0xFF;
    # counter 3 | 0xF0; checksum = (0x1E+0xFB+0xF1+0xFF*3+0xF3+0x80) & 0xFF
    (-12.5, HitchMode.LATERAL_SETPOINT, 3, 0x80, "1efbf1fffffff3" + "%02x" % (
        (0x1E + 0xFB + 0xF1 + 0xFF * 3 + 0xF3 + 0x80) & 0xFF)),
    (0.0, HitchMode.NEUTRAL, 0, 0x80, "0000f0fffffff0" + "%02x" % (
        (0xF0 + 0xFF * 3 + 0xF0 + 0x80) & 0xFF)),
    (100.0, HitchMode.VALVE_COMMAND, 15, 0x01, "1027f2ffffffff" + "%02x" % (
        (0x10 + 0x27 + 0xF2 + 0xFF * 4 + 0x01) & 0xFF)),
])
def test_command_vectors(pct, mode, counter, sa, data):
    f = build_hitch_command(DB, pct, mode, counter, source=sa, destination=0x90)
    assert bytes(f.data).hex() == data
    back = parse_hitch_command(DB, f)
    assert (back.setpoint_pct, back.mode, back.counter, back.source, back.destination) == \
        (pct, mode, counter, sa, 0x90)



def test_a_command_frame_is_one_encode_with_the_checksum_patched_in(monkeypatch):
    """Precomputed frames (issue 12): one cantools encode per frame (checksum 0, then the
    checksum byte patched), the id from the message's template."""
    msg = DB.message("HitchCommand")
    calls = []
    real = msg.encode
    monkeypatch.setattr(msg, "encode", lambda *a, **k: calls.append(1) or real(*a, **k))
    f = build_hitch_command(DB, 12.0, HitchMode.LATERAL_SETPOINT, 5, source=0x80,
                            destination=0x90)
    assert len(calls) == 1
    back = parse_hitch_command(DB, f)                # the patched checksum verifies
    assert (back.setpoint_pct, back.counter, back.source, back.destination) == \
        (12.0, 5, 0x80, 0x90)

def test_status_vector():
    f = build_hitch_status(DB, 25.0, HitchMode.NEUTRAL, HitchFault.COMMAND_TIMEOUT, -50.0, 7, 0x90)
    d = bytes(f.data)
    assert d[:2] == (2500).to_bytes(2, "little") and d[2] == 0x10
    assert d[3:5] == (-5000 & 0xFFFF).to_bytes(2, "little") and d[5] == 0xFF and d[6] == 0xF7
    assert d[7] == frame_checksum(d, 0x90)
    st_ = parse_hitch_status(DB, f)
    assert st_.fault is HitchFault.COMMAND_TIMEOUT and st_.position_pct == 25.0


@pytest.mark.parametrize("byte", range(8))
def test_any_corrupted_byte_fails_checksum(byte):
    f = build_hitch_command(DB, 33.3, HitchMode.LATERAL_SETPOINT, 5, 0x80, 0x90)
    data = bytearray(f.data)
    data[byte] ^= 0x04
    f.data = data
    with pytest.raises(ProtocolError):
        parse_hitch_command(DB, f)


def test_checksum_binds_the_source_address():
    f = build_hitch_command(DB, 10.0, HitchMode.LATERAL_SETPOINT, 1, 0x80, 0x90)
    f.arbitration_id = (f.arbitration_id & ~0xFF) | 0x81  # same bytes, other sender
    with pytest.raises(ProtocolError, match="checksum"):
        parse_hitch_command(DB, f)


@pytest.mark.parametrize("pct", [100.01, -100.01, 1e3])
def test_setpoint_out_of_range_rejected(pct):
    with pytest.raises(ProtocolError, match="HitchCommand: cannot encode"):
        build_hitch_command(DB, pct, HitchMode.LATERAL_SETPOINT, 0, 0x80, 0x90)


def test_wrong_length_rejected():
    f = build_hitch_command(DB, 1.0, HitchMode.LATERAL_SETPOINT, 0, 0x80, 0x90)
    f.data = bytes(f.data)[:7]
    f.dlc = 7
    with pytest.raises(ProtocolError):
        parse_hitch_command(DB, f)


def test_other_pgn_is_none():
    f = build_hitch_status(DB, 0.0, HitchMode.NEUTRAL, HitchFault.NONE, 0.0, 0, 0x90)
    assert parse_hitch_command(DB, f) is None


@given(st.integers(-10000, 10000), st.sampled_from(list(HitchMode)), st.integers(0, 15),
       st.integers(0, 253))
def test_command_round_trip(raw, mode, counter, sa):
    f = build_hitch_command(DB, raw / 100, mode, counter, sa, 0x90)
    back = parse_hitch_command(DB, f)
    assert round(back.setpoint_pct * 100) == raw and back.mode is mode and back.counter == counter


def test_controller_address_is_looked_up_again_only_when_the_address_table_changes():
    from ecu.control.config import HitchConfig
    from ecu.control.j1939_hitch import J1939HitchOutput
    from ecu.isobus.name import Name
    from ecu.isobus.node import AddressTable

    class Node:
        address, claimed = 128, True

        def __init__(self):
            self.address_table = AddressTable()

        def subscribe(self, pgn, fn):
            pass

    node = Node()
    out = J1939HitchOutput(HitchConfig(output="j1939"), node)
    assert out.controller_address is None
    node.address_table[40] = Name(identity_number=1, manufacturer_code=7, function=130, industry_group=2)
    assert out.controller_address == 40
    del node.address_table[40]
    node.address_table[41] = Name(identity_number=1, manufacturer_code=7, function=130, industry_group=2)
    assert out.controller_address == 41
    node.address_table.clear()
    assert out.controller_address is None
