"""tools/vcan-vm returns the command's exit status and output faithfully, runs
it in the caller's cwd and environment with the host read-only (writes vanish)
except --rw dirs, and gives it a working SocketCAN vcan0 (python-can socketcan
send/receive, kernel filters, BCM periodic sends).

Each VM boot costs a few seconds, so the SocketCAN checks share one boot.
"""

from __future__ import annotations

import json
import os
import random
import select
import signal
import statistics
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from vcan_support import PYTHON, VCAN_VM

pytestmark = pytest.mark.vcan
HERE = Path(__file__).resolve().parent

UNICODE = "ünïcødé ✓ — 拖拉机 🚜\n"


def payload(seed: int) -> bytes:
    """Binary-ish test output: every byte value, UTF-8, 1 MiB of noise, no final newline."""
    rnd = random.Random(seed)
    return bytes(range(256)) + UNICODE.encode() + rnd.randbytes(1 << 20) + b"\r\n\0end"


WRITER = (
    "import random, sys\n"
    "def payload(seed):\n"
    "    rnd = random.Random(seed)\n"
    "    return bytes(range(256)) + %r.encode() + rnd.randbytes(1 << 20) + b'\\r\\n\\0end'\n"
    "sys.stdout.buffer.write(payload(1)); sys.stdout.flush()\n"
    "sys.stderr.buffer.write(payload(2)); sys.stderr.flush()\n"
) % UNICODE


def test_success_output_is_exact(vcan_vm):
    p = vcan_vm.run([PYTHON, "-c", WRITER])
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == payload(1)
    assert p.stderr == payload(2)


def test_failure_exit_status_and_output(vcan_vm):
    p = vcan_vm.run(["sh", "-c", "printf 'to stdout'; printf 'to stderr\\n' >&2; exit 3"])
    assert (p.returncode, p.stdout, p.stderr) == (3, b"to stdout", b"to stderr\n")


def test_timeout_exits_124_and_keeps_earlier_output(vcan_vm):
    t0 = time.monotonic()
    p = vcan_vm.run(["sh", "-c", "echo started; echo on stderr >&2; sleep 120; echo never"], timeout=3)
    elapsed = time.monotonic() - t0
    assert p.returncode == 124
    assert p.stdout == b"started\n"
    assert p.stderr.startswith(b"on stderr\n")
    assert b"timed out" in p.stderr
    assert elapsed < 60


def test_rw_dir_must_exist(vcan_vm, tmp_path):
    p = vcan_vm.run(["true"], rw=[tmp_path / "missing"])
    if vcan_vm.mode == "vm":
        assert p.returncode == 125
        assert b"not a directory" in p.stderr


def test_boot_watchdog_retries_once_then_fails(vm_only):
    env = dict(os.environ, VCAN_VM_BOOT_TIMEOUT="0.2")  # no guest boots that fast
    p = vm_only.run(["true"], env=env)
    assert p.returncode == 125
    assert b"retrying once" in p.stderr and b"did not boot" in p.stderr


def test_cwd_env_and_filesystem(vm_only, tmp_path):
    work, ro, rw = tmp_path / "work dir", tmp_path / "ro", tmp_path / "rw"
    for d in (work, ro, rw):
        d.mkdir()
    (ro / "existing.txt").write_text("host content\n")
    (rw / "existing.txt").write_text("host rw content\n")
    (rw / "remove-me.txt").write_text("x\n")
    leak = "/etc/vcan-vm-leak-%s" % uuid.uuid4().hex
    env = dict(os.environ)
    env.update({
        "VCAN_TEST_QUOTES": "it's \"quoted\" $HOME `id` \\ ; | & * ?",
        "VCAN_TEST_NEWLINES": "line 1\nline 2\n",
        "VCAN_TEST_UNICODE": "ünïcødé 🚜",
        "VCAN_TEST_EMPTY": "",
        "VCAN.TEST-NAME": "not a shell identifier",
    })
    p = vm_only.run([PYTHON, HERE / "guest_runner_checks.py", ro, rw, leak], rw=[rw], cwd=work, env=env)
    assert p.returncode == 0, p.stderr.decode(errors="replace")[-3000:]
    report = json.loads(p.stdout)

    assert report["cwd"] == str(work)
    assert report["uid"] == 0
    guest_env = report["env"]
    assert guest_env.pop("VCAN_VM") == "1"
    assert guest_env == env

    # Every write succeeds inside the VM...
    assert all(v is True for v in report["writes"].values()), report["writes"]
    assert report["ro_existing_before"] == "host content\n"
    # ...but only --rw writes reach the host.
    assert (ro / "existing.txt").read_text() == "host content\n"
    assert not (ro / "new.txt").exists()
    assert not os.path.exists(leak)
    assert (rw / "new.txt").read_text() == "written in the VM\n"
    assert (rw / "a" / "b" / "c.txt").read_text() == "nested\n"
    assert (rw / "existing.txt").read_text() == "rewritten in the VM\n"
    assert report["rw_removed"] is True and not (rw / "remove-me.txt").exists()


def _children(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open("/proc/%s/stat" % entry) as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(entry))
    return kids


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_the_vm(vm_only, sig):
    runner = subprocess.Popen([sys.executable, str(VCAN_VM), "--", "sh", "-c", "echo ready; sleep 120"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        ready, _, _ = select.select([runner.stdout], [], [], 120)
        assert ready and runner.stdout.readline() == b"ready\n"
        qemu = [pid for pid in _children(runner.pid) if b"qemu" in Path("/proc/%d/cmdline" % pid).read_bytes()]
        assert qemu, "no qemu child found"
        runner.send_signal(sig)
        assert runner.wait(timeout=15) != 0
        for pid in qemu:
            assert not os.path.exists("/proc/%d" % pid), "qemu %d still running" % pid
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        runner.stdout.close()
        runner.stderr.close()


# --------------------------------------------------------------------------
# SocketCAN inside the VM: one boot, several tests on its report
# --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def socketcan_report(vcan_vm):
    p = vcan_vm.run([PYTHON, HERE / "guest_socketcan_checks.py"], timeout=180)
    assert p.returncode == 0, p.stderr.decode(errors="replace")[-3000:]
    return json.loads(p.stdout)


def _ok(report, name):
    result = report[name]
    assert "error" not in result, result.get("error")
    return result


def test_vcan0_is_up(socketcan_report, vcan_vm):
    iface = _ok(socketcan_report, "interface")
    assert iface["up"]
    assert iface["arptype"] == 280  # ARPHRD_CAN
    assert iface["mtu"] in (16, 72)  # CAN or CAN FD MTU
    assert iface["in_vm"] == (vcan_vm.mode == "vm")


def test_python_can_send_receive(socketcan_report):
    r = _ok(socketcan_report, "send_receive")
    sent = [{k: f[k] for k in ("id", "ext", "data")} for f in r["sent"]]
    assert [{k: f[k] for k in ("id", "ext", "data")} for f in r["b"]] == sent
    assert [{k: f[k] for k in ("id", "ext", "data")} for f in r["own"]] == sent
    assert all(f["t"] > 0 for f in r["b"])  # kernel receive timestamps
    assert r["a_sees_own"] is False  # receive_own_messages=False is the default
    assert r["own_echo"]["id"] == 0x7FF and r["own_echo"]["data"] == "42"


def test_kernel_filters(socketcan_report):
    r = _ok(socketcan_report, "kernel_filters")
    assert r["kernel_filtered"] is True
    # The raw socket itself only got the matching frames: the kernel filtered them.
    assert r["raw"] == [{"id": 0x18FEF1AA, "ext": True}, {"id": 0x105, "ext": False},
                        {"id": 0x18FEF117, "ext": True}]
    assert r["after_set_filters"] == [{"id": 0x120, "ext": False}]


def test_periodic_send_through_bcm(socketcan_report):
    r = _ok(socketcan_report, "periodic")
    assert r["task_type"].startswith("can.interfaces.socketcan"), r["task_type"]
    period, frames = r["period"], r["frames"]
    expected = r["duration"] / period
    # TCG timing on a shared 2-core host jitters: check the count and period roughly.
    assert 0.5 * expected <= len(frames) <= expected + 2, len(frames)
    gaps = [b["t"] - a["t"] for a, b in zip(frames, frames[1:])]
    assert 0.7 * period <= statistics.median(gaps) <= 2.0 * period, gaps
    assert all(f["id"] == 0x18FE48FE and f["ext"] for f in frames)
    data = [f["data"] for f in frames]
    assert data[0] == "00" * 8 and data[-1] == "11" * 8  # modify_data took effect
    assert data == sorted(data)  # ... once, with no old frame after a new one
    assert r["after_stop"] == []
    # The kernel kept sending while the Python process was busy and not reading.
    assert len(r["busy_backlog"]) >= 3, r["busy_backlog"]


def test_candump_records_the_bus(socketcan_report):
    r = socketcan_report["candump"]
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert "error" not in r, r["error"]
    assert r["rc"] == 0
    lines = r["lines"]
    assert len(lines) == 3, lines
    for line in lines:
        ts, iface, frame = line.split()
        assert ts.startswith("(") and ts.endswith(")") and iface == "vcan0"
    # Sent in a fixed cycle; candump started somewhere in it.
    cycle = ["123#0102", "18FEF1FE#", "0CF00400#0001020304050607"]
    frames = [l.split()[2] for l in lines]
    start = cycle.index(frames[0])
    assert frames == [cycle[(start + i) % 3] for i in range(3)]
