"""Shared fixtures: virtual CAN buses that fail the test when leaked."""

from __future__ import annotations

import itertools
import uuid

import can
import pytest

_counter = itertools.count()


@pytest.fixture
def channel() -> str:
    """A fresh python-can virtual channel name, private to this test."""
    return f"test-{uuid.uuid4().hex[:8]}-{next(_counter)}"


@pytest.fixture
def bus_factory(channel):
    """Open virtual buses on one private channel; fail the test if one is left open."""
    opened: list[can.BusABC] = []

    def make(**kwargs) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=kwargs.pop("channel", channel),
                      receive_own_messages=kwargs.pop("receive_own_messages", False), **kwargs)
        opened.append(bus)
        return bus

    yield make
    leaked = [b for b in opened if not getattr(b, "_is_shutdown", True)]
    for b in opened:
        b.shutdown()
    if leaked:
        pytest.fail(f"{len(leaked)} virtual bus(es) not shut down by the test")
