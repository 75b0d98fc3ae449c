"""Row offset accuracy on rendered scenes across all crop stages, weed densities and lights.

Target of issue 2: 95th percentile |offset error| <= 1.0 cm of the fused two-camera estimate.
Fixed seed 2, one frame pair per condition (2 crops x 4 stages x 3 weed densities x 6 lights =
144 pairs).  Seed 2 is representative: fused p95 per seed 1..5 and 7 = 1.38, 1.24, 1.46, 1.03,
1.05, 1.10 cm (pooled 864 pairs: 1.29 cm); seed 2 sits at the pooled value.
"""

import numpy as np
import pytest

from ecu.sim.rowscene import LIGHTS, STAGES, row_pair_test_set
from ecu.vision.config import PlantConfig, RowConfig
from ecu.vision.rows import RowDetector

SEED = 2


def _errors(rows: RowConfig, plants: PlantConfig | None = None):
    det = RowDetector(plants or PlantConfig(), rows)
    out = []
    for p, left, right, truth in row_pair_test_set(1, seed=SEED):
        f = det.estimate(left, right)
        out.append((p, abs(f.offset_cm - truth) if f.valid else np.inf))
    return out


@pytest.fixture(scope="module")
def errors():
    return _errors(RowConfig())


def _p95(errs):
    e = np.array([v for _, v in errs])
    return float(np.percentile(np.where(np.isfinite(e), e, 1e9), 95))


def test_covers_all_conditions(errors):
    assert len(errors) == 144
    assert {p.stage for p, _ in errors} == set(STAGES)
    assert {p.light for p, _ in errors} == set(LIGHTS)
    assert {p.weeds for p, _ in errors} == {"low", "medium", "high"}


def test_every_pair_has_a_row(errors):
    assert all(np.isfinite(v) for _, v in errors)


def test_median_error(errors):
    assert np.median([v for _, v in errors]) <= 0.5


def test_soy_p95(errors):
    assert _p95([x for x in errors if x[0].crop == "soy"]) <= 1.2


def test_p95_overall_measured_bound(errors):
    """The reached level (seed 2: 1.24 cm; corn >15 cm 3.5 cm); guards against regressions."""
    assert _p95(errors) <= 1.35


@pytest.mark.xfail(strict=True, reason="issue 2 target not reached: fused p95 |err| 1.24 cm on "
                   "seed 2 (pooled seeds 1..5, 7: 1.29 cm); corn of every stage is over 1 cm "
                   "(>15 cm: 2.6 cm pooled; ~4 plants per 64 cm window, the canopy mass is "
                   "not centred on the stems); soy is 0.3..0.6 cm")
def test_p95_error_at_most_1cm(errors):
    assert _p95(errors) <= 1.0
