"""Issue 3's accuracy targets on a smaller sample (slow: run with `pytest -m slow`).

The full evaluation is `antnav bench localization --runs 100`; these 30-run checks keep regressions from
slipping in between, with bounds loosened only by what 30 runs cannot resolve (one failure = 0.033).
"""

from __future__ import annotations

import pytest

from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import LocalizationRun, localization_run, summarize_localization
from antnav.evaluation.cluster import parallel_map
from antnav.evaluation.tracking import summarize_kidnap, summarize_tracking
from antnav.firmware_mock.profiles import world_profile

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


def test_a_kidnapped_create2_relocalizes_and_is_seldom_confidently_wrong():
    """Issue 10's kidnap target on a smaller sample: lifted 60 s after localizing, set down at random in
    the create2 world (paper-map-1), it relocalizes within the target's 600 s after the kidnap (the bench's
    default --track of kidnap + 600 s; target 0.95 on 100 runs; main before the wall follower's homing and
    the evidence test: 0.75 on 40, in 540 s) and is declared localized but wrong for at most 5 % of the
    tracked time."""
    world = world_profile("create2")
    runs = [
        LocalizationRun(
            "paper-map-1",
            "antnav",
            0.1,
            seed=100,
            index=i,
            sensor_offset=CLIFF_SENSOR_POSITIONS["front-right"],
            world=world,
            kidnap=60.0,
        )
        for i in range(20)
    ]
    results = parallel_map(localization_run, runs)
    kidnap = summarize_kidnap([r.kidnap for r in results], len(results))
    tracking = summarize_tracking([r.tracking for r in results])
    assert kidnap["relocalized_rate"] >= 0.85
    assert tracking["time_fraction_false_confident"] <= 0.05
