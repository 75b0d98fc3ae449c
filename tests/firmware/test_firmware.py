"""Firmware tests: AVR build, host unit tests (gcc + sanitizers), the real ELF in simavr.

These drive ``make -C firmware`` targets into a private build folder and assert on
their output. They skip (with the reason) when the AVR toolchain or simavr is missing;
``make test`` installs both first via ``tools/install-avr-toolchain`` when run as root.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.firmware

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
GOLDEN = FW / "protocol-golden.txt"

FLASH_BYTES = 32768 - 512  # ATmega328P minus the optiboot bootloader
RAM_BYTES = 2048
PWM_HZ = 16e6 / 128 / 256


def _missing_tools() -> list[str]:
    missing = [t for t in ("make", "gcc", "avr-gcc", "avr-objcopy", "avr-size", "pkg-config")
               if shutil.which(t) is None]
    if not Path("/usr/lib/avr/include/avr/io.h").exists():
        missing.append("avr-libc")
    if shutil.which("pkg-config") and subprocess.run(
            ["pkg-config", "--exists", "simavr"], check=False).returncode != 0:
        missing.append("simavr (pkg-config)")
    return missing


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory) -> Path:
    missing = _missing_tools()
    if missing:
        pytest.skip("AVR toolchain missing (" + ", ".join(missing)
                    + "): run tools/install-avr-toolchain as root")
    return tmp_path_factory.mktemp("fwbuild")


def make(build: Path, *targets: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "-C", str(FW), f"BUILD={build}", *targets],
                          capture_output=True, text=True, timeout=timeout, check=False)


def _explain(p: subprocess.CompletedProcess[str]) -> str:
    return f"exit {p.returncode}\n--- stdout\n{p.stdout[-6000:]}\n--- stderr\n{p.stderr[-4000:]}"


@pytest.fixture(scope="module")
def built(build_dir: Path) -> subprocess.CompletedProcess[str]:
    p = make(build_dir, "all")
    assert p.returncode == 0, _explain(p)
    return p


@pytest.fixture(scope="module")
def sim_run(build_dir: Path, built) -> subprocess.CompletedProcess[str]:
    p = make(build_dir, "sim-test")
    assert p.returncode == 0, _explain(p)
    return p


def _golden_replies() -> int:
    return sum(1 for line in GOLDEN.read_text().splitlines() if line.startswith("< "))


def test_avr_build_fits_and_reports_size(build_dir: Path, built) -> None:
    elf, hex_ = build_dir / "rowsight-pwm.elf", build_dir / "rowsight-pwm.hex"
    assert elf.read_bytes()[:4] == b"\x7fELF"
    lines = hex_.read_text().split()
    assert lines and all(re.fullmatch(r":[0-9A-F]+", ln) for ln in lines), "not Intel HEX"
    assert lines[-1] == ":00000001FF"
    flash = re.search(r"Program:\s+(\d+) bytes", built.stdout)
    ram = re.search(r"Data:\s+(\d+) bytes", built.stdout)
    assert flash and ram, f"avr-size output missing:\n{built.stdout}"
    assert 500 < int(flash.group(1)) < FLASH_BYTES
    assert int(ram.group(1)) < RAM_BYTES // 2, "leave half the RAM for the stack"


def test_host_unit_tests_pass(build_dir: Path) -> None:
    p = make(build_dir, "host-test")
    assert p.returncode == 0, _explain(p)
    assert "-fsanitize=address,undefined" in p.stdout
    m = re.search(r"^(\d+) passed, (\d+) failed$", p.stdout, re.M)
    assert m, _explain(p)
    assert int(m.group(2)) == 0 and int(m.group(1)) > 1000, _explain(p)
    g = re.search(r"golden: (\d+) exchanges checked", p.stdout)
    assert g and int(g.group(1)) == _golden_replies(), _explain(p)


def _mutated_golden(tmp_path: Path) -> Path:
    """The golden file with one expected reply changed (ACK,254 -> ACK,253)."""
    text = GOLDEN.read_text()
    bad = text.replace("< $ACK,254*56", "< $ACK,253*51", 1)
    assert bad != text
    path = tmp_path / "golden-bad.txt"
    path.write_text(bad)
    return path


def test_host_tests_catch_a_wrong_golden_reply(build_dir: Path, tmp_path: Path) -> None:
    assert make(build_dir, "host-test").returncode == 0
    p = subprocess.run([str(build_dir / "host_test"), str(_mutated_golden(tmp_path))],
                       capture_output=True, text=True, timeout=30, check=False)
    assert p.returncode != 0
    assert "want '$ACK,253*51'" in p.stderr


def test_sim_every_golden_exchange_through_real_elf(sim_run) -> None:
    out = sim_run.stdout
    section = out.split("golden exchanges", 1)[1].split("PWM on PD3", 1)[0]
    ok = re.findall(r"^  ok    (.+?)\s+-> (\S*)$", section, re.M)
    assert len(ok) == _golden_replies(), section
    assert "FAIL" not in section
    assert re.search(r"^(\d+) passed, 0 failed$", out, re.M), out


def test_sim_harness_catches_a_wrong_golden_reply(build_dir: Path, sim_run,
                                                  tmp_path: Path) -> None:
    p = subprocess.run([str(build_dir / "sim_harness"), str(build_dir / "rowsight-pwm.elf"),
                        str(_mutated_golden(tmp_path))],
                       capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode != 0
    assert re.search(r"FAIL\s+\$PWM,254\*55\s+-> \$ACK,254\*56\s+expected \$ACK,253\*51",
                     p.stdout), p.stdout


@pytest.mark.parametrize("duty", [0, 1, 128, 254, 255])
def test_sim_duty_on_pin(sim_run, duty: int) -> None:
    found = re.findall(rf"duty\s+{duty}: measured (-?[\d.]+) %", sim_run.stdout)
    assert found, sim_run.stdout
    for measured in map(float, found):
        assert abs(measured - 100.0 * duty / 255) <= 0.5
    if duty in (0, 255):
        level = "high" if duty else "low"
        assert re.search(rf"duty\s+{duty}: pin constantly {level}, 0 edges", sim_run.stdout)
    else:
        freqs = re.findall(rf"duty\s+{duty}: frequency ([\d.]+) Hz \(each period "
                           r"([\d.]+)\.\.([\d.]+) Hz", sim_run.stdout)
        assert freqs, sim_run.stdout
        for f in freqs:
            for hz in map(float, f):
                assert abs(hz / PWM_HZ - 1) <= 0.01


def test_sim_command_watchdog_timing(sim_run) -> None:
    out = sim_run.stdout
    m = re.search(r"neutral 128 on the pin after ([\d.]+) ms", out)
    assert m and 250.0 <= float(m.group(1)) <= 260.0, out
    m = re.search(r"neutral 60 after ([\d.]+) ms", out)
    assert m and 100.0 <= float(m.group(1)) <= 110.0, out
    m = re.search(r"polling does not feed the watchdog: neutral after ([\d.]+) ms", out)
    assert m and 250.0 <= float(m.group(1)) <= 260.0, out
    for text in ("no timeout counted (disarmed)", "one timeout counted",
                 "once per expiry", "second timeout counted"):
        assert re.search(rf"^  ok .*{re.escape(text)}", out, re.M), text


def test_sim_hardware_watchdog_enabled_and_fed(sim_run) -> None:
    out = sim_run.stdout
    assert re.search(r"^  ok    WDT enabled by the firmware", out, re.M), out
    m = re.search(r"no WDT reset during 1 s idle: .*\(uptime (\d+) ms\)", out)
    assert m and int(m.group(1)) >= 1000, out
