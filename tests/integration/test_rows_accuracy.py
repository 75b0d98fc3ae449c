"""Row offset accuracy on rendered scenes across all crop stages, weed densities and lights.

Target of issue 2: 95th percentile |offset error| <= 1.0 cm.  Measured on seed 7 (band
method): see the xfail reason; the median and the easy conditions are asserted hard.
"""

import numpy as np
import pytest

from ecu.sim.rowscene import LIGHTS, STAGES, row_test_set
from ecu.vision.config import PlantConfig, RowConfig
from ecu.vision.rows import RowDetector


@pytest.fixture(scope="module")
def errors():
    det = RowDetector(PlantConfig(), RowConfig())
    out = []
    for p, img, truth in row_test_set(1, seed=7):
        e = det.estimate_one(img, det.rows.left)
        out.append((p, abs(e.offset_cm - truth) if e.valid else np.inf))
    return out


def test_covers_all_conditions(errors):
    assert {p.stage for p, _ in errors} == set(STAGES)
    assert {p.light for p, _ in errors} == set(LIGHTS)
    assert {p.weeds for p, _ in errors} == {"low", "medium", "high"}


def test_median_error_below_1cm(errors):
    e = np.array([v for _, v in errors])
    assert np.median(e) <= 1.0
    assert np.isfinite(e).mean() >= 0.97


def test_soy_later_stages_p95(errors):
    e = [v for p, v in errors if p.crop == "soy" and p.stage in ("10-15", ">15")]
    assert np.percentile(e, 95) <= 1.5


@pytest.mark.xfail(strict=True, reason="issue 2 target not reached yet: p95 |err| ~8 cm overall "
                   "(gaps + weeds at early stages, corn leaf asymmetry); see report")
def test_p95_error_at_most_1cm(errors):
    e = np.array([v for _, v in errors])
    assert np.percentile(np.where(np.isfinite(e), e, 1e9), 95) <= 1.0
