"""Issue 3's accuracy targets on a smaller sample (slow: run with `pytest -m slow`).

The full evaluation is `antnav bench localization --runs 100`; these 30-run checks keep regressions from
slipping in between, with bounds loosened only by what 30 runs cannot resolve (one failure = 0.033).
"""

from __future__ import annotations

import pytest

from antnav.evaluation.bench import LocalizationRun, localization_run, summarize_localization
from antnav.evaluation.cluster import parallel_map

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("map_name", ["paper-map-1", "paper-map-2"])
def test_antnav_meets_the_targets(map_name):
    runs = [LocalizationRun(map_name, "antnav", 0.1, seed=100, index=i) for i in range(30)]
    summary = summarize_localization(
        parallel_map(localization_run, runs), map_name=map_name, method="antnav", noise=0.1, seed=100
    )
    assert summary["success_rate"] >= 0.96
    assert summary["false_confident_rate"] <= 0.034
    assert summary["localized"]["pos_err_mean"] <= 0.10
    assert summary["localized"]["heading_err_mean"] <= 0.04
    assert summary["first_estimate"]["heading_err_mean"] <= 0.25
    assert summary["localized"]["time_median"] <= 300.0
