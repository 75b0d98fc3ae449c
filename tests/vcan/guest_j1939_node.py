"""An independent J1939 node built on python-can-j1939 (``import j1939``), run in its own
process on vcan0 by guest_ecu_tractor.py.  It shares no code with the ECU: it decodes the
ground-based speed (PGN 65097) from the raw bytes per ISO 11783-7 itself.

1. listens: records every Address Claimed and every 65097 frame (source, speed, direction);
2. once the camera ECU (NAME function 129) has claimed and sent ``speed_frames`` speeds, it
   claims *that* address with a lower NAME (not self-configurable): the ECU must move;
3. once it holds the address, it requests 65097 from the ECU's new address ``requests`` times
   (each ~35 ms after a periodic frame, so an answer shows as an extra frame) and sends a
   destination-specific request for a PGN the ECU does not produce (expects a NACK), then one
   for Address Claimed (expects the ECU's claim).

Its ``duration_s`` (a give-up limit: the scenario stops it with SIGTERM once the ECU ended)
starts when the camera ECU's first claim is heard (it waits up to ``START_WAIT_S`` for it): a
loaded guest takes many seconds to start the ECU, and that time is not the scenario's.  Everything it sees or does is one JSON line on stdout (``wall`` = epoch s,
as candump).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

PGN_GROUND_SPEED = 65097
PGN_ADDRESS_CLAIMED = 60928
PGN_ACK = 59392
UNSUPPORTED_PGN = 65262  # engine temperature 1: nothing an implement camera sends
CAMERA_FUNCTION = 129
START_WAIT_S = 90.0      # for the camera ECU's first claim (a loaded TCG guest starts it slowly)

_lock = threading.Lock()


def emit(event: str, **fields) -> None:
    rec = {"wall": time.time(), "event": event, **fields}
    with _lock:
        sys.stdout.write(json.dumps(rec) + "\n")
        sys.stdout.flush()


def name_fields(data: bytes) -> dict:
    v = int.from_bytes(bytes(data[:8]), "little")
    return {"value": v, "identity": v & 0x1FFFFF, "manufacturer": (v >> 21) & 0x7FF,
            "function": (v >> 40) & 0xFF, "device_class": (v >> 49) & 0x7F,
            "industry_group": (v >> 60) & 0x7, "self_configurable": bool(v >> 63)}


def decode_ground_speed(data: bytes) -> dict:
    """ISO 11783-7 ground-based speed and distance, decoded here from the bytes."""
    raw_speed = data[0] | data[1] << 8
    raw_dist = int.from_bytes(bytes(data[2:6]), "little")
    return {"speed_mps": raw_speed * 0.001 if raw_speed <= 0xFAFF else None,
            "raw_speed": raw_speed,
            "distance_m": raw_dist * 0.001 if raw_dist <= 0xFAFFFFFF else None,
            "direction": data[7] & 0x3, "byte6": data[6], "byte7_high": data[7] >> 2}


def run(channel: str = "vcan0", duration_s: float = 14.0, speed_frames: int = 15,
        requests: int = 5) -> int:
    import j1939

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    state = {"ecu_addr": None, "ecu_name": None, "speeds_from_ecu": 0, "last_speed_at": None,
             "moved_to": None}
    speed_event = threading.Event()

    def on_message(priority, pgn, sa, timestamp, data):
        data = bytes(data)
        pdu_format = (pgn >> 8) & 0xFF
        base = pgn & 0x3FF00 if pdu_format < 240 else pgn
        if base == PGN_GROUND_SPEED:
            emit("ground_speed", sa=sa, t=timestamp, priority=priority, **decode_ground_speed(data))
            if sa == state["ecu_addr"]:
                state["speeds_from_ecu"] += 1
                state["last_speed_at"] = time.monotonic()
                speed_event.set()
        elif base == PGN_ACK:
            emit("ack", sa=sa, t=timestamp, control=data[0], group=data[1],
                 address=data[4], pgn=int.from_bytes(data[5:8], "little"))

    def on_claim(sa, data, timestamp):
        nf = name_fields(data)
        emit("claim", sa=sa, t=timestamp, name=nf)
        if nf["function"] == CAMERA_FUNCTION and sa != 254:
            if state["ecu_addr"] is not None and sa != state["ecu_addr"]:
                state["moved_to"] = sa
            state["ecu_addr"], state["ecu_name"] = sa, nf["value"]

    class Ecu(j1939.ElectronicControlUnit):
        """The library hands Address Claimed only to its own CAs: watch the claims here."""

        def notify(self, can_id, data, timestamp):
            if (can_id >> 16) & 0xFF == 0xEE:
                on_claim(can_id & 0xFF, bytes(data), timestamp)
            return super().notify(can_id, data, timestamp)

    ecu = Ecu()
    ecu.connect(interface="socketcan", channel=channel)
    ecu.subscribe(on_message)
    emit("start", channel=channel)
    t_start = time.monotonic() + START_WAIT_S
    while not stop.is_set() and time.monotonic() < t_start and state["ecu_addr"] is None:
        time.sleep(0.02)
    t_end = time.monotonic() + duration_s
    ca = None
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            if state["speeds_from_ecu"] >= speed_frames:
                break
            time.sleep(0.02)
        if stop.is_set() or state["ecu_addr"] is None:
            emit("gave_up", reason="no camera ECU speed seen", **state)
            return 1
        target = state["ecu_addr"]
        # lower NAME than the camera ECU: not self-configurable (bit 63 = 0), same group
        name = j1939.Name(arbitrary_address_capable=0, industry_group=2,
                          vehicle_system_instance=0, vehicle_system=0, function=130,
                          function_instance=0, ecu_instance=0, manufacturer_code=1407,
                          identity_number=0x1939)
        ca = j1939.ControllerApplication(name, target)
        ecu.add_ca(controller_application=ca)
        ca.start()
        emit("contend", address=target, name=name_fields(name.bytes), ecu_name=state["ecu_name"])
        while not stop.is_set() and time.monotonic() < t_end and \
                ca.state != j1939.ControllerApplication.State.NORMAL:
            time.sleep(0.01)
        emit("ca_state", state=ca.state, address=ca.device_address)
        if ca.state != j1939.ControllerApplication.State.NORMAL:
            return 1
        # wait for the ECU's claim at its new address and its speed from there
        while not stop.is_set() and time.monotonic() < t_end and state["moved_to"] is None:
            time.sleep(0.01)
        new = state["moved_to"]
        if new is None:
            emit("gave_up", reason="the ECU did not move")
            return 1
        time.sleep(0.5)
        for _ in range(requests):
            speed_event.clear()
            if not speed_event.wait(1.0):
                break
            time.sleep(0.035)
            ca.send_request(0, PGN_GROUND_SPEED, new)
            emit("request", pgn=PGN_GROUND_SPEED, destination=new)
            time.sleep(0.25)
        ca.send_request(0, UNSUPPORTED_PGN, new)
        emit("request", pgn=UNSUPPORTED_PGN, destination=new)
        time.sleep(0.3)
        ca.send_request(0, PGN_ADDRESS_CLAIMED, new)
        emit("request", pgn=PGN_ADDRESS_CLAIMED, destination=new)
        while not stop.is_set() and time.monotonic() < t_end:
            time.sleep(0.05)
        return 0
    finally:
        emit("stop", ca_address=ca.device_address if ca is not None else None, **state)
        ecu.disconnect()
