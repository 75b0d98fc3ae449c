"""SocketCAN checks run *inside* the vcan-vm guest (or on a host with vcan0).

Run by tests/vcan/test_runner.py through tools/vcan-vm in one VM boot, because
boots cost seconds.  Prints one JSON object with the observations on stdout;
the host-side test makes the assertions, so a failure shows all the numbers.
"""

import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import time

import can

CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")
results = {}


def check(name):
    """Record each check's result (or its exception) under `name`."""
    def wrap(fn):
        try:
            results[name] = fn()
        except Exception as e:  # reported, not raised: the other checks still run
            results[name] = {"error": "%s: %s" % (type(e).__name__, e)}
        return fn
    return wrap


def drain(bus, timeout=0.05):
    while bus.recv(timeout) is not None:
        pass


def frame(msg):
    return {"id": msg.arbitration_id, "ext": msg.is_extended_id, "data": bytes(msg.data).hex(),
            "t": msg.timestamp}


@check("interface")
def _():
    base = "/sys/class/net/%s/" % CHANNEL
    with open(base + "flags") as f:
        flags = int(f.read(), 16)
    with open(base + "type") as f:
        arptype = int(f.read())
    with open(base + "mtu") as f:
        mtu = int(f.read())
    return {"up": bool(flags & 0x1), "running": bool(flags & 0x40), "arptype": arptype, "mtu": mtu,
            "in_vm": os.environ.get("VCAN_VM") == "1", "uid": os.getuid()}


@check("send_receive")
def _():
    # python-can only: two Bus objects on vcan0 see each other's frames; a Bus
    # does not see its own frames unless receive_own_messages=True.
    with can.Bus(interface="socketcan", channel=CHANNEL) as a, \
            can.Bus(interface="socketcan", channel=CHANNEL) as b, \
            can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=True) as own:
        sent = [can.Message(arbitration_id=0x18FEF1FE, data=bytes([1, 2, 3, 4, 5, 6, 7, 8]), is_extended_id=True),
                can.Message(arbitration_id=0x123, data=b"\x00\xff", is_extended_id=False),
                can.Message(arbitration_id=0x0CFE49FE, data=b"", is_extended_id=True)]
        for m in sent:
            a.send(m)
        got_b = [b.recv(2.0) for _ in sent]
        got_own = [own.recv(2.0) for _ in sent]
        a_own = a.recv(0.2)
        own.send(can.Message(arbitration_id=0x7FF, data=b"\x42", is_extended_id=False))
        own_echo = own.recv(2.0)
        return {"sent": [frame(m) for m in sent],
                "b": [frame(m) if m else None for m in got_b],
                "own": [frame(m) if m else None for m in got_own],
                "a_sees_own": a_own is not None,
                "own_echo": frame(own_echo) if own_echo else None,
                "channel_info": a.channel_info}


@check("kernel_filters")
def _():
    # Filters given to python-can's socketcan Bus are installed in the kernel
    # (CAN_RAW_FILTER), so the raw socket itself only receives matching frames.
    filters = [{"can_id": 0x18FEF100, "can_mask": 0x1FFFFF00, "extended": True},  # PGN 65265 from anyone
               {"can_id": 0x100, "can_mask": 0x7F0, "extended": False}]          # 0x100..0x10F standard
    with can.Bus(interface="socketcan", channel=CHANNEL) as tx, \
            can.Bus(interface="socketcan", channel=CHANNEL, can_filters=filters) as rx:
        rx_kernel_filtered = bool(getattr(rx, "_is_filtered", False))
        ids = [(0x18FEF1AA, True),   # match
               (0x18FEF2AA, True),   # other PGN
               (0x105, False),       # match
               (0x105, True),        # extended 0x105: filter 2 is standard-only
               (0x120, False),       # outside the standard range
               (0x18FEF117, True)]   # match
        for arb, ext in ids:
            tx.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=b"\x01"))
        time.sleep(0.2)
        # Read the raw socket directly, bypassing python-can's software filter.
        rx.socket.settimeout(0.5)
        raw = []
        while True:
            try:
                data = rx.socket.recv(72)
            except socket.timeout:
                break
            can_id, = struct.unpack_from("=I", data)
            raw.append({"id": can_id & 0x1FFFFFFF, "ext": bool(can_id & 0x80000000)})
        # Filters changed at run time go to the kernel too.
        rx.set_filters([{"can_id": 0x120, "can_mask": 0x7FF, "extended": False}])
        for arb, ext in ids:
            tx.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=b"\x02"))
        got = []
        while True:
            m = rx.recv(0.5)
            if m is None:
                break
            got.append({"id": m.arbitration_id, "ext": m.is_extended_id})
        return {"kernel_filtered": rx_kernel_filtered, "raw": raw, "after_set_filters": got}


@check("periodic")
def _():
    # bus.send_periodic goes through the kernel's broadcast manager (CAN_BCM):
    # the kernel keeps sending while Python is busy or slow.
    period, duration = 0.1, 1.5
    with can.Bus(interface="socketcan", channel=CHANNEL) as tx, \
            can.Bus(interface="socketcan", channel=CHANNEL) as rx:
        msg = can.Message(arbitration_id=0x18FE48FE, data=bytes(8), is_extended_id=True)
        drain(rx)
        task = tx.send_periodic(msg, period)
        task_type = "%s.%s" % (type(task).__module__, type(task).__qualname__)
        frames = []
        t_end = time.monotonic() + duration
        modified = False
        while time.monotonic() < t_end:
            m = rx.recv(0.3)
            if m is not None:
                frames.append(frame(m))
            if not modified and time.monotonic() > t_end - duration / 2:
                task.modify_data(can.Message(arbitration_id=0x18FE48FE, data=b"\x11" * 8, is_extended_id=True))
                modified = True
        task.stop()
        time.sleep(0.05)
        drain(rx, 0.05)
        after_stop = []
        t_stop = time.monotonic()
        while time.monotonic() - t_stop < 4 * period:
            m = rx.recv(0.05)
            if m is not None:
                after_stop.append(frame(m))
        # A busy Python process does not delay the kernel's timer.
        task2 = tx.send_periodic(msg, period)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:
            pass  # spin without reading
        task2.stop()
        backlog = []
        while True:
            m = rx.recv(0.2)
            if m is None:
                break
            backlog.append(frame(m))
        return {"task_type": task_type, "period": period, "duration": duration, "frames": frames,
                "after_stop": after_stop, "busy_backlog": backlog}


@check("candump")
def _():
    # can-utils from the host (visible through 9p) records the bus: the vcan
    # tests read their bus logs from `candump -L`.
    if not shutil.which("candump"):
        return {"skipped": "candump not installed (apt-get install can-utils)"}
    dump = subprocess.Popen(["candump", "-L", "-n", "3", CHANNEL], stdout=subprocess.PIPE, text=True)
    try:
        with can.Bus(interface="socketcan", channel=CHANNEL) as tx:
            deadline = time.monotonic() + 10
            # candump needs a moment to open its socket: resend until it has seen three frames.
            while dump.poll() is None and time.monotonic() < deadline:
                for arb, ext, data in ((0x123, False, b"\x01\x02"), (0x18FEF1FE, True, b""),
                                       (0x0CF00400, True, bytes(range(8)))):
                    tx.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=data))
                time.sleep(0.3)
        out, _ = dump.communicate(timeout=5)
    finally:
        if dump.poll() is None:
            dump.kill()
            dump.wait()
    return {"lines": out.splitlines(), "rc": dump.returncode}


json.dump(results, sys.stdout)
sys.stdout.write("\n")
