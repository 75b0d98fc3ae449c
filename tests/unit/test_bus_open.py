"""Opening a CAN bus: one line with a hint instead of a traceback (Errno 97 = no SocketCAN in
this kernel), and `--external-tractor` / `--external-hitch` refused on the private virtual bus."""

from __future__ import annotations

import errno

import can
import pytest

from ecu.cli import main
from ecu.errors import BusError
from ecu.isobus.runner import open_bus


@pytest.fixture
def no_socketcan(monkeypatch):
    """can.Bus as on a kernel without SocketCAN (what socket(PF_CAN, ...) raises there)."""
    def bus(*args, **kwargs):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", bus)


@pytest.mark.parametrize("argv", [
    ["simulate", "-i", "socketcan", "-c", "vcan0", "--duration", "1", "--vision", "truth"],
    ["tractor", "-i", "socketcan", "-c", "vcan0", "--duration", "1"],
    ["monitor", "-i", "socketcan", "-c", "vcan0", "--duration", "1"],
    ["emulate", "valve", "-i", "socketcan", "-c", "vcan0", "--duration", "1"],
], ids=lambda a: a[0])
def test_errno_97_is_one_line_with_the_hint(no_socketcan, capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "cannot open CAN bus socketcan vcan0" in err
    assert "no SocketCAN" in err and "-i virtual" in err and "tools/vcan-vm" in err


def test_ecu_run_on_socketcan_without_it_says_so(no_socketcan, tmp_path, capsys):
    p = tmp_path / "c.toml"
    p.write_text('[isobus.bus]\ninterface = "socketcan"\nchannel = "can0"\n'
                 '[hitch]\noutput = "j1939"\n')
    assert main(["run", "--config", str(p), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "cannot open CAN bus socketcan can0" in err and "no SocketCAN" in err


def test_no_such_interface_names_it(monkeypatch):
    def bus(*args, **kwargs):
        raise OSError(errno.ENODEV, "No such device")
    monkeypatch.setattr(can, "Bus", bus)
    with pytest.raises(BusError, match=r"no network interface 'can7' \(for a virtual one: ip "
                                       r"link add dev can7 type vcan"):
        open_bus("socketcan", "can7")


@pytest.mark.parametrize("argv", [["--external-tractor"],
                                  ["--external-hitch", "--hitch", "j1939"]],
                         ids=["tractor", "hitch"])
def test_external_nodes_are_refused_on_the_private_virtual_bus(capsys, argv):
    assert main(["simulate", "--duration", "1", "--vision", "truth", *argv]) == 2
    err = capsys.readouterr().err
    assert f"{argv[0]}: expected a bus other processes share" in err
    assert "got -i virtual, which lives inside this process" in err


def test_external_tractor_that_never_speaks_is_warned(monkeypatch, capsys):
    """On a shared bus (here python-can's virtual bus under another name, so that it is not
    refused) with no tractor on it, the run says that no tractor was heard."""
    import can.interfaces
    import can.util

    monkeypatch.setitem(can.interfaces.BACKENDS, "shared-test",
                        ("can.interfaces.virtual", "VirtualBus"))
    monkeypatch.setattr(can.util, "VALID_INTERFACES",
                        frozenset(can.util.VALID_INTERFACES) | {"shared-test"})
    assert main(["simulate", "--external-tractor", "-i", "shared-test", "-c", "nobody-here",
                 "--vision", "truth", "--duration", "2", "--json"]) == 0
    err = capsys.readouterr().err
    assert "warning: --external-tractor: no tractor was heard on shared-test nobody-here (no " \
           "GNSS speed reached the ECU); start one first, e.g. `ecu tractor -i shared-test -c " \
           "nobody-here`" in err
