"""Canopy height from speed (thesis appendix D eq. D.1): estimator, message, rendered canopy."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from ecu import dbc
from ecu.errors import InputError
from ecu.isobus.canopy import PGN_CANOPY_HEIGHT, CanopyHeightSender, build_canopy_height
from ecu.isobus.stats import Decoder
from ecu.vision.canopy import CanopyEstimator, CanopyState
from ecu.vision.depth import scale_factor


def _drive(est, h_cm, t0, t1, gnss=True, v=lambda t: 2.0, seed=0, dt=0.04):
    rng = np.random.default_rng(seed)
    f = scale_factor(h_cm, est.depth_cm)
    out = []
    for t in np.arange(t0, t1, dt):
        vt = v(t)
        ref = vt + rng.normal(0, 0.05) if gnss else None
        out.append((t, vt, est.update(float(t), vt * f + rng.normal(0, 0.015), ref)))
    return out


@pytest.mark.parametrize("h", [0.0, 15.0, 35.0, 60.0])
def test_height_from_noisy_speeds_within_3_cm_after_10_m_and_held_after_gnss_loss(h):
    est = CanopyEstimator(100.0)
    run = _drive(est, h, 0.0, 10.0)
    learning = [e for t, _, e in run if t < 2.4]  # < 5 m at 2 m/s
    assert all(e.state is CanopyState.LEARNING and e.height_cm is None for e in learning)
    late = [e for t, _, e in run if t >= 5.0]  # >= 10 m
    assert all(abs(e.height_cm - h) <= 3.0 and e.state is CanopyState.ESTIMATING for e in late)
    lost = _drive(est, h, 10.0, 70.0, gnss=False, seed=1)
    assert all(e.state is CanopyState.HELD for _, _, e in lost)
    err = np.array([e.speed_mps - v for _, v, e in lost])
    assert np.percentile(np.abs(err), 95) <= 0.05 and abs(err.mean()) <= 0.01


def test_only_steady_driving_above_the_minimum_speed_counts():
    est = CanopyEstimator(100.0)
    _drive(est, 30.0, 0.0, 5.0, v=lambda t: 0.3)  # too slow
    assert est.height_cm is None and est.update(5.0, 1.0, 1.0).distance_m == 0.0
    _drive(est, 30.0, 5.0, 8.0, v=lambda t: 1.0 + 1.5 * (t - 5.0))  # accelerating hard
    assert est.height_cm is None
    with pytest.raises(InputError, match="exponent"):
        CanopyEstimator(100.0, exponent=1.0918)


def test_canopy_message_vectors_and_monitor_decoding():
    db = dbc.load("canopy")
    m = build_canopy_height(db, 35.2, 1.4567, 12.3, CanopyState.ESTIMATING, 0x80)
    assert m.arbitration_id == 0x18FF5080 and m.data.hex() == "6001e7387b00f0ff"
    na = build_canopy_height(db, None, None, None, CanopyState.NOT_AVAILABLE, 0x80)
    assert na.data.hex() == "ffffffffffffffff"
    name, pgn, sig = Decoder().describe(m)
    assert (name, pgn) == ("CanopyHeight", PGN_CANOPY_HEIGHT)
    assert sig["CanopyHeight"] == "0.352 m" and sig["CanopyHeightState"] == "Estimating"
    assert Decoder().describe(na)[2]["CanopyHeight"] == "NotAvailable"


def test_sender_broadcasts_every_500_ms_once_claimed():
    class FakeNode:
        address = 0x80
        claimed = True

        def __init__(self):
            self.sent = []

        def produce(self, pgn, fn):
            self.pgn = pgn

        def transmit(self, frame, now):
            self.sent.append((now, frame))
            return True

    node = FakeNode()
    tx = CanopyHeightSender(node)
    est = CanopyEstimator(100.0)
    for k in range(30):
        now = k * 0.1
        tx.update(est.update(now, 2.2, 2.0))
        tx.tick(now)
    times = [t for t, _ in node.sent]
    assert node.pgn == PGN_CANOPY_HEIGHT and len(times) == 6
    assert np.allclose(np.diff(times), 0.5)
    last = dbc.load("canopy").decode(node.sent[-1][1])
    assert last.signals["CanopyHeightState"] in (CanopyState.LEARNING, CanopyState.ESTIMATING)
    assert isinstance(node.sent[0][1], can.Message)


def test_rendered_canopy_height_from_the_default_tracker():
    from ecu.commands.evaluate import evaluate_canopy

    res = evaluate_canopy((0.0, 45.0), gnss_s=6.5, lost_s=0.5, texture_px=1024)
    for h, r in res["heights"].items():
        assert r["height_p95_cm"] <= 3.0, (h, r)
        assert r["speed_max_after_loss_mps"] <= 0.05, (h, r)
    assert math.isfinite(res["height_p95_cm"])
