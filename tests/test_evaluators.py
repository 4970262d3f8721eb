"""The evaluators and their metrics are one registry with metadata (manifests/evaluators.py).

A manifest's claim ranges, a stack's certified bars, the claim comparisons and the certifier's
worker read it; these tests check the views they read follow the registry, and the refusals.
"""
from __future__ import annotations

import pytest

from agentpkg.manifests import evaluators
from agentpkg.manifests.claims import higher_is_better, tolerance
from agentpkg.manifests.evaluators import (
    EVALUATORS,
    FRACTION_METRICS,
    METRICS,
    Evaluator,
    Metric,
)
from agentpkg.manifests.manifest import metric_range
from agentpkg.runtime.certify_eval import RUNNERS


def test_the_shipped_evaluators_and_their_metrics():
    assert EVALUATORS == {"reach_pybullet": ("within_5mm", "within_10mm", "median_time_s"),
                          "grid_standard_starts": ("success_rate", "plan_length_ratio"),
                          "grid_arrange_starts": ("success_rate", "plan_length_ratio")}
    assert list(FRACTION_METRICS) == ["within_5mm", "within_10mm", "success_rate"]
    assert metric_range("success_rate") == (0.0, 1.0) and metric_range("median_time_s") == (0.0, 1e15)
    assert metric_range("mean_reward") == (-1e15, 1e15)  # the publisher's own metric
    assert higher_is_better("within_5mm") and not higher_is_better("plan_length_ratio")
    assert tolerance("median_time_s", 2.0, 50) == pytest.approx(0.2 * 2.0 + 1 / 40)
    assert set(RUNNERS) == set(EVALUATORS)  # the worker runs every evaluator the manifests may name


def test_a_registered_evaluator_shows_in_every_view_and_a_clash_is_refused():
    try:
        evaluators.register_metric(Metric("lift_rate", "fraction of lifts that hold", fraction=True, high=1.0))
        evaluators.register_evaluator(Evaluator("lift_bench", "lifts", ("lift_rate",)))
        assert EVALUATORS["lift_bench"] == ("lift_rate",) and "lift_rate" in FRACTION_METRICS
        assert metric_range("lift_rate") == (0.0, 1.0)
        with pytest.raises(ValueError, match="evaluator 'lift_bench' is registered already"):
            evaluators.register_evaluator(Evaluator("lift_bench", "other", ("lift_rate",)))
    finally:
        evaluators.EVALUATOR_INFO.pop("lift_bench", None)
        METRICS.pop("lift_rate", None)
        evaluators._refresh()
    assert "lift_bench" not in EVALUATORS and "lift_rate" not in FRACTION_METRICS


def test_an_evaluator_of_unregistered_metrics_and_a_fraction_with_another_range_are_refused():
    with pytest.raises(ValueError, match="measures unregistered metrics: nope"):
        evaluators.register_evaluator(Evaluator("bad", "bad", ("nope",)))
    with pytest.raises(ValueError, match="metric 'share' is a fraction: its range is 0 .. 1"):
        Metric("share", "a share", fraction=True, high=100.0)
