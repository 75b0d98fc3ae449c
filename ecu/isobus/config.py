"""Config sections of the ISOBUS / J1939 layer."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, flag, section, text


@dataclass(frozen=True)
class NameConfig(Section):
    """ISO 11783-5 NAME fields. Defaults: camera system in the agricultural industry group."""

    identity_number: int = bounded(1, 0, 2**21 - 1)
    manufacturer_code: int = bounded(1407, 0, 2**11 - 1)
    ecu_instance: int = bounded(0, 0, 7)
    function_instance: int = bounded(0, 0, 31)
    function: int = bounded(129, 0, 255)
    device_class: int = bounded(17, 0, 127)
    device_class_instance: int = bounded(0, 0, 15)
    industry_group: int = bounded(2, 0, 7)
    self_configurable: bool = flag(True)


@dataclass(frozen=True)
class BusConfig(Section):
    """Which python-can bus to open (python-can `interface` and `channel`)."""

    interface: str = text("virtual", "python-can interface: socketcan, virtual, pcan, ...")
    channel: str = text("vcan0", "python-can channel, e.g. can0 or vcan0")
    bitrate: int = bounded(250_000, 10_000, 1_000_000, "bit/s")
    log_file: str = text("", "bus log in can-utils .log format ('' = none)")


@dataclass(frozen=True)
class IsobusConfig(Section):
    """Network management and speed broadcast settings."""

    preferred_address: int = bounded(128, 0, 253)
    name: NameConfig = section(NameConfig)
    bus: BusConfig = section(BusConfig)
    send_machine_selected_speed: bool = flag(False)
