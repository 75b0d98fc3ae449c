"""The ISO 11783-5 / J1939-81 NAME: 64 bits that identify a control function.

Packing and unpacking go through the ``AddressClaimed`` message of ``dbc/isobus.dbc`` (the NAME
is its payload), so the bit layout is written down once.  A lower NAME (as an unsigned 64-bit
little-endian integer) wins address contention.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property

from ecu import dbc
from ecu.errors import InputError, ProtocolError
from ecu.isobus.config import NameConfig

_SIGNALS = {
    "identity_number": "IdentityNumber",
    "manufacturer_code": "ManufacturerCode",
    "ecu_instance": "EcuInstance",
    "function_instance": "FunctionInstance",
    "function": "Function",
    "reserved": "NameReserved",
    "device_class": "DeviceClass",
    "device_class_instance": "DeviceClassInstance",
    "industry_group": "IndustryGroup",
    "self_configurable": "SelfConfigurableAddress",
}

_LIMITS = {"identity_number": 2**21 - 1, "manufacturer_code": 2**11 - 1, "ecu_instance": 7,
           "function_instance": 31, "function": 255, "reserved": 1, "device_class": 127,
           "device_class_instance": 15, "industry_group": 7}


@dataclass(frozen=True, order=False)
class Name:
    """Every NAME field. Compare NAMEs with :attr:`value` (lower wins)."""

    identity_number: int
    manufacturer_code: int
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    device_class: int = 0
    device_class_instance: int = 0
    industry_group: int = 0
    self_configurable: bool = False
    reserved: int = 0

    def __post_init__(self) -> None:
        for field, hi in _LIMITS.items():
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= hi:
                raise InputError(f"name.{field}: expected 0..{hi}, got {v!r}")

    @staticmethod
    def from_config(cfg: NameConfig) -> "Name":
        """The NAME described by a :class:`NameConfig`."""
        return Name(**{f.name: getattr(cfg, f.name) for f in fields(NameConfig)})

    def to_bytes(self) -> bytes:
        """The 8 payload bytes of an Address Claimed message (byte 0 least significant)."""
        sig = {s: int(getattr(self, f)) for f, s in _SIGNALS.items()}
        return dbc.load("isobus").encode_data("AddressClaimed", sig)

    @staticmethod
    def from_bytes(data: bytes) -> "Name":
        """Unpack 8 NAME bytes (raises :class:`ProtocolError` on a wrong length)."""
        if len(data) != 8:
            raise ProtocolError(f"NAME: expected 8 bytes, got {len(data)}")
        msg = dbc.load("isobus").message("AddressClaimed")
        raw = msg.decode(bytes(data), decode_choices=False, scaling=False)
        kw = {f: int(raw[s]) for f, s in _SIGNALS.items()}
        kw["self_configurable"] = bool(kw["self_configurable"])
        name = Name(**kw)
        name.__dict__["value"] = int.from_bytes(data, "little")  # known: no re-encode
        return name

    @cached_property
    def value(self) -> int:
        """The NAME as a 64-bit unsigned integer (the arbitration value), computed once."""
        return int.from_bytes(self.to_bytes(), "little")

    @staticmethod
    def from_value(value: int) -> "Name":
        if not 0 <= value < 2**64:
            raise InputError(f"name: expected 0..2^64-1, got {value!r}")
        return Name.from_bytes(value.to_bytes(8, "little"))

    def __lt__(self, other: "Name") -> bool:
        return self.value < other.value

    def __str__(self) -> str:
        return f"NAME 0x{self.value:016X}"
