"""Every DBC loads strictly as J1939; every isobus.dbc message matches known byte vectors."""

from __future__ import annotations

import math

import cantools
import pytest

from ecu import dbc

DBC_FILES = sorted(dbc.dbc_dir().glob("*.dbc"))


def test_there_are_dbc_files():
    assert any(p.stem == "isobus" for p in DBC_FILES)


@pytest.mark.parametrize("path", DBC_FILES, ids=lambda p: p.name)
def test_every_dbc_loads_strict_and_is_j1939(path):
    db = cantools.database.load_file(str(path), strict=True)
    assert db.messages, f"{path.name} has no messages"
    for msg in db.messages:
        assert msg.is_extended_frame, f"{msg.name}: not a 29-bit id"
        attr = msg.dbc.attributes.get("VFrameFormat")
        fmt = attr.value if attr is not None else db.dbc.attribute_definitions["VFrameFormat"].default_value
        assert fmt in (3, "J1939PG"), f"{msg.name}: VFrameFormat {fmt!r}"
        assert msg.protocol == "j1939"
        assert msg.comment, f"{msg.name}: no comment"
        for sig in msg.signals:
            assert sig.byte_order == "little_endian", f"{msg.name}.{sig.name}"
    j = dbc.J1939Db(db)  # our access layer accepts it (little endian, unique PGNs)
    assert len({dbc.pgn_of(m.frame_id) for m in j.messages}) == len(j.messages)


DB = dbc.load("isobus")

# (message, signals, source, destination, frame id, payload hex)
ENCODE_VECTORS = [
    ("GroundBasedSpeedAndDistance",
     {"GroundBasedSpeed": 1.0, "GroundBasedDistance": 10.0, "GroundBasedDirection": 1},
     0x80, 0xFF, 0x0CFE4980, "e803102700" "00fffd"),
    ("GroundBasedSpeedAndDistance",
     {"GroundBasedSpeed": 0.0, "GroundBasedDistance": 0.0, "GroundBasedDirection": 0},
     0x80, 0xFF, 0x0CFE4980, "0000000000" "00fffc"),
    ("GroundBasedSpeedAndDistance",
     {"GroundBasedSpeed": 64.255, "GroundBasedDistance": 4211081.215, "GroundBasedDirection": 1},
     0x81, 0xFF, 0x0CFE4981, "fffaffffff" "fafffd"),
    ("GroundBasedSpeedAndDistance",
     {"GroundBasedSpeed": "NotAvailable", "GroundBasedDistance": "NotAvailable",
      "GroundBasedDirection": "NotAvailable"},
     0x80, 0xFF, 0x0CFE4980, "ffffffffffffffff"),
    ("GroundBasedSpeedAndDistance",
     {"GroundBasedSpeed": "Error", "GroundBasedDistance": "Error", "GroundBasedDirection": "Error"},
     0x80, 0xFF, 0x0CFE4980, "00fe000000fefffe"),
    ("WheelBasedSpeedAndDistance",
     {"WheelBasedSpeed": 2.5, "WheelBasedDistance": 1.234, "MaxTimeOfTractorPower": 120,
      "WheelBasedDirection": 1, "KeySwitchState": 1, "ImplementStartStopPermitted": 1,
      "OperatorDirectionReversed": 0},
     0xF0, 0xFF, 0x0CFE48F0, "c409d204000002" "15"),
    ("WheelBasedSpeedAndDistance",
     {"WheelBasedSpeed": "NotAvailable", "WheelBasedDistance": "NotAvailable",
      "MaxTimeOfTractorPower": "NotAvailable", "WheelBasedDirection": 3, "KeySwitchState": 3,
      "ImplementStartStopPermitted": 3, "OperatorDirectionReversed": 3},
     0xF0, 0xFF, 0x0CFE48F0, "ffffffffffffffff"),
    ("WheelBasedSpeedAndDistance",
     {"WheelBasedSpeed": "Error", "WheelBasedDistance": "Error",
      "MaxTimeOfTractorPower": "Error", "WheelBasedDirection": 2, "KeySwitchState": 2,
      "ImplementStartStopPermitted": 2, "OperatorDirectionReversed": 2},
     0xF0, 0xFF, 0x0CFE48F0, "00fe000000fefeaa"),
    ("MachineSelectedSpeed",
     {"MachineSelectedSpeed": 3.0, "MachineSelectedDistance": 100.0, "ExitReasonCode": 63,
      "MachineSelectedDirection": 1, "SpeedSource": 1, "LimitStatus": 0},
     0x80, 0xFF, 0x0CF02280, "b80ba0860100ff05"),
    ("MachineSelectedSpeed",
     {"MachineSelectedSpeed": "NotAvailable", "MachineSelectedDistance": "Error",
      "ExitReasonCode": "NotAvailable", "MachineSelectedDirection": 3, "SpeedSource": 7,
      "LimitStatus": 7},
     0x80, 0xFF, 0x0CF02280, "ffff000000feffff"),
    ("AddressClaimed",
     {"IdentityNumber": 1, "ManufacturerCode": 1407, "EcuInstance": 0, "FunctionInstance": 0,
      "Function": 129, "NameReserved": 0, "DeviceClass": 17, "DeviceClassInstance": 0,
      "IndustryGroup": 2, "SelfConfigurableAddress": 1},
     0x80, 0xFF, 0x18EEFF80, "0100e0af008122a0"),
    ("AddressClaimed",
     {"IdentityNumber": 2**21 - 1, "ManufacturerCode": 2047, "EcuInstance": 7,
      "FunctionInstance": 31, "Function": 255, "NameReserved": 1, "DeviceClass": 127,
      "DeviceClassInstance": 15, "IndustryGroup": 7, "SelfConfigurableAddress": 1},
     0xFE, 0xFF, 0x18EEFFFE, "ffffffffffffffff"),
    ("AddressClaimed",
     {"IdentityNumber": 0x12345, "ManufacturerCode": 0, "EcuInstance": 5, "FunctionInstance": 2,
      "Function": 0, "NameReserved": 0, "DeviceClass": 1, "DeviceClassInstance": 3,
      "IndustryGroup": 2, "SelfConfigurableAddress": 0},
     0xF0, 0xFF, 0x18EEFFF0, "4523010015000223"),
    ("Request", {"RequestedPGN": 60928}, 0xFE, 0xFF, 0x18EAFFFE, "00ee00"),
    ("Request", {"RequestedPGN": 65097}, 0xF0, 0x80, 0x18EA80F0, "49fe00"),
    ("Request", {"RequestedPGN": 129026}, 0xF0, 0xFF, 0x18EAFFF0, "02f801"),
    ("Acknowledgement",
     {"ControlByte": 1, "GroupFunctionValue": 255, "AddressAcknowledged": 0xF0,
      "AcknowledgedPGN": 65093},
     0x80, 0xFF, 0x18E8FF80, "01fffffff045fe00"),
    ("Acknowledgement",
     {"ControlByte": 0, "GroupFunctionValue": 255, "AddressAcknowledged": 0x10,
      "AcknowledgedPGN": 0},
     0x80, 0xFF, 0x18E8FF80, "00ffffff10000000"),
    ("Heartbeat", {"HeartbeatSequenceNumber": 251}, 0x80, 0xFF, 0x0CF0E480, "fbffffffffffffff"),
    ("Heartbeat", {"HeartbeatSequenceNumber": 0}, 0x80, 0xFF, 0x0CF0E480, "00ffffffffffffff"),
    ("Heartbeat", {"HeartbeatSequenceNumber": "Shutdown"}, 0x80, 0xFF, 0x0CF0E480,
     "ffffffffffffffff"),
    ("Heartbeat", {"HeartbeatSequenceNumber": "SenderError"}, 0x80, 0xFF, 0x0CF0E480,
     "feffffffffffffff"),
    ("CogSogRapidUpdate",
     {"SequenceId": 7, "CogReference": 0, "CourseOverGround": 1.5708, "SpeedOverGround": 2.5},
     0x1C, 0xFF, 0x09F8021C, "07fc5c3dfa00ffff"),
    ("CogSogRapidUpdate",
     {"SequenceId": 255, "CogReference": 3, "CourseOverGround": "NotAvailable",
      "SpeedOverGround": "NotAvailable"},
     0x1C, 0xFF, 0x09F8021C, "ffffffffffffffff"),
    ("CogSogRapidUpdate",
     {"SequenceId": 0, "CogReference": 2, "CourseOverGround": "Error", "SpeedOverGround": "Error"},
     0x1C, 0xFF, 0x09F8021C, "00fe00fe00feffff"),
]


def test_every_isobus_message_has_a_vector():
    assert {v[0] for v in ENCODE_VECTORS} == {m.name for m in DB.messages}


@pytest.mark.parametrize("name,signals,source,dest,frame_id,payload", ENCODE_VECTORS,
                         ids=[f"{v[0]}-{i}" for i, v in enumerate(ENCODE_VECTORS)])
def test_encode_vectors(name, signals, source, dest, frame_id, payload):
    frame = DB.encode(name, signals, source=source, destination=dest)
    assert frame.arbitration_id == frame_id
    assert frame.is_extended_id
    assert bytes(frame.data).hex() == payload


@pytest.mark.parametrize("name,signals,source,dest,frame_id,payload", ENCODE_VECTORS,
                         ids=[f"{v[0]}-{i}" for i, v in enumerate(ENCODE_VECTORS)])
def test_decode_vectors_roundtrip(name, signals, source, dest, frame_id, payload):
    frame = DB.encode(name, signals, source=source, destination=dest)
    dec = DB.decode(frame)
    assert dec.name == name and dec.source == source and dec.destination == dest
    msg = DB.message(name)
    for sig, value in signals.items():
        if isinstance(value, str):
            choices = {str(v): k for k, v in msg.get_signal_by_name(sig).choices.items()}
            raw = dbc.raw_value(DB, name, sig, frame)
            assert raw == choices[value], sig
        else:
            assert math.isclose(dec.signals[sig], value, abs_tol=1e-9), sig


def test_decode_matches_any_priority_and_source():
    frame = DB.encode("GroundBasedSpeedAndDistance", {"GroundBasedSpeed": 1.0,
                      "GroundBasedDistance": 0.0, "GroundBasedDirection": 1}, source=0x33,
                      priority=6)
    dec = DB.decode(frame)
    assert (dec.name, dec.priority, dec.source) == ("GroundBasedSpeedAndDistance", 6, 0x33)


@pytest.mark.parametrize("name,signal,value", [
    ("GroundBasedSpeedAndDistance", "GroundBasedSpeed", 64.256),
    ("GroundBasedSpeedAndDistance", "GroundBasedDistance", 4211081.216),
    ("GroundBasedSpeedAndDistance", "GroundBasedSpeed", -0.001),
    ("CogSogRapidUpdate", "SpeedOverGround", 642.56),
])
def test_strict_encoding_rejects_values_just_outside_the_valid_range(name, signal, value):
    msg = DB.message(name)
    signals = {s.name: (s.minimum or 0) for s in msg.signals}
    signals[signal] = value
    with pytest.raises(dbc.ProtocolError):
        DB.encode_data(name, signals)


def test_pgn_of_is_cantools_pgn_from_frame_id():
    from cantools.j1939 import pgn_from_frame_id
    from hypothesis import given, strategies as st

    from ecu.dbc import pgn_of

    @given(st.integers(0, 0x1FFFFFFF))
    def same(fid: int) -> None:
        assert pgn_of(fid) == pgn_from_frame_id(fid)

    same()


def test_frame_id_template_is_cantools_frame_id_pack():
    from cantools.j1939 import frame_id_pack, frame_id_unpack
    from hypothesis import given, strategies as st

    from ecu.dbc import load

    dbs = [load("isobus"), load("hitch")]
    msgs = [(db, m) for db in dbs for m in db.messages]

    @given(st.sampled_from(msgs), st.integers(0, 7), st.integers(0, 255), st.integers(0, 255))
    def same(dm, prio, src, dst) -> None:
        db, m = dm
        f = frame_id_unpack(m.frame_id)
        pdu1 = f.pdu_format < 240
        want = frame_id_pack(prio, f.reserved, f.data_page, f.pdu_format,
                             dst if pdu1 else f.pdu_specific, src)
        assert db.frame_id(m.name, src, prio, dst if pdu1 else 255) == want

    same()
