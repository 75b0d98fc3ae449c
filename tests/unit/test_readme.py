"""The README's commands parse with today's `ecu` parser, and what it says a new user needs to
know holds: `ecu` is `.venv/bin/ecu` after `make`, `make -C firmware flash` needs avrdude,
`tools/vcan-vm` drops what CMD writes unless the directory is given with `--rw`."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from ecu.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _first_alternative(text: str) -> str:
    """``--method default|flow`` -> ``--method default``."""
    return " ".join(tok.split("|")[0] for tok in text.split())


def readme_commands() -> list[str]:
    """Every `ecu ...` line of the README's sh blocks and every inline `ecu ...` with
    arguments, each twice: optional ``[...]`` parts left out and put in."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", README, re.S):
        for line in block.splitlines():
            line = line.split(" #")[0].strip()
            if line.startswith("ecu "):
                lines.append(line)
    for span in re.findall(r"`(ecu [^`]+)`", README):
        if len(span.split()) > 2 and not re.search(r"\.\.\.|\bCOMMAND\b", span):
            lines.append(span)          # `ecu speed` alone names a command, it is no command
    out = []
    for line in lines:
        out.append(re.sub(r"\s*\[[^\]]*\]", "", line))
        out.append(re.sub(r"\[([^\]]*)\]", lambda m: _first_alternative(m.group(1)), line))
    return sorted(set(out))


def test_the_readme_has_commands_to_check():
    cmds = readme_commands()
    assert len(cmds) > 40
    assert "ecu firmware ping --port /dev/ttyUSB0" in cmds


@pytest.mark.parametrize("line", readme_commands())
def test_every_readme_command_parses(line):
    parser = build_parser()
    try:
        parser.parse_args(shlex.split(line)[1:])
    except SystemExit as e:             # argparse: exit 2 and a usage line
        pytest.fail(f"README command does not parse (exit {e.code}): {line}")


def test_readme_says_where_ecu_is_and_the_venv_is_where_make_puts_it():
    assert "`.venv/bin/ecu`" in README and "source .venv/bin/activate" in README
    make = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert re.search(r"^VENV\s*:?=\s*\.venv$", make, re.M)
    assert "pip install" in make and "-e" in make
    assert "[project.scripts]" in (ROOT / "pyproject.toml").read_text(encoding="utf-8")


def test_readme_says_flash_needs_avrdude_as_the_makefile_does():
    fw = (ROOT / "firmware" / "Makefile").read_text(encoding="utf-8")
    flash = fw[fw.index("\nflash:"):]
    assert "command -v avrdude" in flash.split("\n\n")[0]
    assert re.search(r"`make -C firmware flash[^`]*` needs `avrdude`", README)
    for tool in ("tools/install-avr-toolchain", "tools/install-test-tools", "Makefile"):
        assert "avrdude" not in (ROOT / tool).read_text(encoding="utf-8")   # as it says


def test_readme_says_vcan_vm_drops_writes_without_rw():
    vm = (ROOT / "tools" / "vcan-vm").read_text(encoding="utf-8")
    assert "writes succeed and vanish with the VM" in vm and '"--rw"' in vm
    assert re.search(r"vanish with the VM\s+unless[^.]*`--rw DIR`", README)
