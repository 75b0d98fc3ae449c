"""Config loading: bounds, unknown keys, all problems at once, round trip through TOML."""

from __future__ import annotations


import pytest

from ecu.config import EcuConfig, load_config
from ecu.configlib import to_toml
from ecu.control.config import PwmConfig
from ecu.errors import ConfigError, EcuError


def test_defaults_are_valid_and_round_trip_through_toml(tmp_path):
    cfg = EcuConfig()
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg.to_dict()))
    assert load_config(path) == cfg
    assert load_config(None) == cfg


def test_all_problems_reported_together_with_field_value_and_range():
    data = {"hitch": {"pwm": {"min_voltage": -1.0, "bogus": 3}, "pid": {"n_integral": 0}},
            "rows": {"travel_axis": "z"}, "nonsense": {}}
    with pytest.raises(ConfigError) as ei:
        EcuConfig.from_dict(data)
    msgs = ei.value.problems
    assert "hitch.pwm.min_voltage: expected 0..30 V, got -1.0" in msgs
    assert any(m.startswith("hitch.pwm.bogus: unknown key") for m in msgs)
    assert "hitch.pid.n_integral: expected 1..1000, got 0" in msgs
    assert "rows.travel_axis: expected one of x, y, got 'z'" in msgs
    assert any(m.startswith("nonsense: unknown key") for m in msgs)
    assert len(msgs) == 5
    assert isinstance(ei.value, EcuError)


@pytest.mark.parametrize("value,ok", [(0.0, True), (30.0, True), (30.0001, False),
                                      (-0.0001, False), (float("nan"), False), ("1", False),
                                      (True, False)])
def test_number_bounds_at_and_just_outside_the_edges(value, ok):
    data = {"supply_voltage": 30.0, "min_voltage": 0.0, "centre_voltage": 0.0,
            "max_voltage": value}
    if ok and value == 0.0:
        data["max_voltage"] = 0.0
    if ok:
        assert PwmConfig.from_dict(data).max_voltage == value
    else:
        with pytest.raises(ConfigError, match=r"max_voltage: expected"):
            PwmConfig.from_dict(data)


def test_integer_field_rejects_fraction():
    with pytest.raises(ConfigError, match=r"hitch.pid.n_integral: expected an integer 1..1000, got 2.5"):
        EcuConfig.from_dict({"hitch": {"pid": {"n_integral": 2.5}}})


def test_cross_field_check_and_code_construction_checked():
    with pytest.raises(ConfigError, match="centre_voltage: expected 0.1..8 V, got 9"):
        PwmConfig(centre_voltage=9.0)


def test_gain_schedule_array_of_tables(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[[hitch.pid.schedule]]\nspeed_mps = 0.0\nkp = 1.0\n"
                    "[[hitch.pid.schedule]]\nspeed_mps = 3.0\nkp = 2.0\nki = 1e3\n")
    with pytest.raises(ConfigError, match=r"hitch.pid.schedule\[1\].ki: expected 0..100, got 1000.0"):
        load_config(path)


def test_bad_toml_and_missing_file_are_config_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[hitch\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "none.toml")


def test_config_rejects_inverted_address_range():
    from ecu.isobus.config import IsobusConfig

    with pytest.raises(ConfigError, match="address_min"):
        IsobusConfig.from_dict({"address_min": 200, "address_max": 150})
