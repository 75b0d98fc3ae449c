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
    address_min: int = bounded(128, 0, 253, doc="lowest address to move to when beaten")
    address_max: int = bounded(247, 0, 253, doc="highest address to move to when beaten")
    heartbeat: bool = flag(True, "send the ISO 11783-7 heartbeat (PGN 61668) every 100 ms")
    speed_period_ms: int = bounded(100, 20, 1000, "ms", "ground-based speed broadcast period")
    speed_stale_ms: int = bounded(300, 50, 2000, "ms",
                                  "received speeds (and our own input) older than this are invalid")

    @property
    def speed_period_s(self) -> float:
        """``speed_period_ms`` in s."""
        return self.speed_period_ms / 1000.0

    @property
    def speed_stale_s(self) -> float:
        """``speed_stale_ms`` in s: the one age limit of speeds, ours (the optical speed we
        broadcast, the ground-speed health) and received (wheel-based speed, GNSS SOG)."""
        return self.speed_stale_ms / 1000.0

    def cross_check(self) -> list[str]:
        if self.address_min > self.address_max:
            return [f"isobus.address_min: expected <= address_max ({self.address_max}), "
                    f"got {self.address_min}"]
        return []
