"""IsobusStack: config-driven node + speed sender + receivers, and config checks."""

from __future__ import annotations

import random

import pytest

from ecu import dbc
from ecu.errors import ConfigError
from ecu.health import State
from ecu.isobus.config import IsobusConfig, NameConfig
from ecu.isobus.stack import IsobusStack

DB = dbc.load("isobus")


def test_stack_from_config_claims_and_sends_speed_and_mss():
    cfg = IsobusConfig(preferred_address=150, send_machine_selected_speed=True,
                       name=NameConfig(identity_number=77))
    out: list = []
    st = IsobusStack(cfg, out.append, random.Random(2))
    assert st.health().state is State.DEGRADED
    t = 0.0
    while t < 1.5:
        t = round(t + 0.005, 6)
        st.update_speed(1.5, now=t)
        st.tick(t)
    assert st.address == 150 and st.health().ok
    names = [DB.decode(f).name for f in out]
    assert "GroundBasedSpeedAndDistance" in names and "MachineSelectedSpeed" in names
    claim = next(f for f in out if DB.decode(f).name == "AddressClaimed")
    assert DB.decode(claim).signals["IdentityNumber"] == 77


def test_stack_health_fails_when_no_address_is_left():
    cfg = IsobusConfig(address_min=128, address_max=128,
                       name=NameConfig(self_configurable=True))
    out: list = []
    st = IsobusStack(cfg, out.append, random.Random(2))
    st.tick(0.0)
    other = DB.encode("AddressClaimed", {"IdentityNumber": 1, "ManufacturerCode": 0,
                                         "EcuInstance": 0, "FunctionInstance": 0, "Function": 0,
                                         "NameReserved": 0, "DeviceClass": 0,
                                         "DeviceClassInstance": 0, "IndustryGroup": 0,
                                         "SelfConfigurableAddress": 0}, source=128)
    st.on_frame(other, 0.01)
    for i in range(100):
        st.tick(0.01 * i)
    assert st.health().state is State.FAILED and "cannot claim" in st.health().reason


def test_config_rejects_inverted_address_range():
    with pytest.raises(ConfigError, match="address_min"):
        IsobusConfig.from_dict({"address_min": 200, "address_max": 150})
