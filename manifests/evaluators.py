"""The evaluations a registry can run itself, and what each metric is: one registry with metadata.

An `[[evaluation]]` entry that names an evaluator claims that the registry's run of it gives its
value (docs/certificates.md). Everything that needs to know an evaluator or a metric reads it
here: the manifest's claims and their ranges (`manifests.manifest.metric_range`), the registry's
evaluation reports (`registry_server.certify`), a stack's certified bars (`manifests.stack`), the
claim comparisons (`manifests.claims`) and the certifier's worker (`runtime.certify_eval`, which
runs each by name). A new evaluator is one `register_evaluator` call here and its runner there,
not a new list in each of them (docs/architecture.md).
"""
from __future__ import annotations

from dataclasses import dataclass

MAX_METRIC = 1e15  # the largest magnitude any claimed metric may have


@dataclass(frozen=True)
class Metric:
    """One measured quantity: its range, whether it is a fraction of episodes (0 .. 1, higher is
    better: a fraction that reaches or solves; the others, times and ratios, are better lower) and the
    step it is counted in (`resolution`, added to a claim's tolerance: `manifests.claims`)."""

    name: str
    summary: str
    fraction: bool = False
    low: float = 0.0
    high: float = MAX_METRIC
    resolution: float = 0.0

    @property
    def higher_is_better(self) -> bool:
        return self.fraction

    def __post_init__(self):
        if self.fraction and (self.low, self.high) != (0.0, 1.0):
            raise ValueError(f"metric '{self.name}' is a fraction: its range is 0 .. 1")


@dataclass(frozen=True)
class Evaluator:
    """One evaluation the registry runs: what it runs the agent on, and the metrics it measures."""

    name: str
    summary: str
    metrics: tuple[str, ...]
    task: str | None = None  # the task (`runtime.tasks`) whose starts it runs, None for none (reach)


METRICS: dict[str, Metric] = {}
EVALUATOR_INFO: dict[str, Evaluator] = {}
# Views the rest reads (in registration order): each evaluator's metrics, and the fraction metrics
# (kept up to date in place, so a module that imported them sees a later registration)
EVALUATORS: dict[str, tuple[str, ...]] = {}
FRACTION_METRICS: list[str] = []
MAX_MEASURED = 1e6  # the largest figure a registry's evaluation reports (seconds, ratios) where a metric has no lower high


def measured_range(name: str) -> tuple[float, float]:
    """The range a registry's certified figure for metric `name` lies in: the metric's own, at most
    MAX_MEASURED; for a metric this version does not know (a newer registry's), 0 .. MAX_MEASURED."""
    metric = METRICS.get(name)
    return (0.0, MAX_MEASURED) if metric is None else (metric.low, min(metric.high, MAX_MEASURED))


def register_metric(metric: Metric) -> Metric:
    _add(METRICS, "metric", metric.name, metric)
    return metric


def register_evaluator(evaluator: Evaluator) -> Evaluator:
    """Makes `evaluator` known; its metrics must be registered, and a name once registered keeps its metadata."""
    unknown = [m for m in evaluator.metrics if m not in METRICS]
    if unknown:
        raise ValueError(f"evaluator '{evaluator.name}' measures unregistered metrics: {', '.join(unknown)}")
    _add(EVALUATOR_INFO, "evaluator", evaluator.name, evaluator)
    return evaluator


def _add(table: dict, what: str, name: str, entry: object) -> None:
    """Registers `entry` under `name`; a name once registered keeps its metadata."""
    known = table.get(name)
    if known is not None and known != entry:
        raise ValueError(f"{what} '{name}' is registered already, as {known}")
    table[name] = entry
    _refresh()


def _refresh() -> None:
    EVALUATORS.clear()
    EVALUATORS.update({name: e.metrics for name, e in EVALUATOR_INFO.items()})
    measured = dict.fromkeys(m for e in EVALUATOR_INFO.values() for m in e.metrics)
    FRACTION_METRICS[:] = [m for m in measured if METRICS[m].fraction]


for _metric in (
    Metric("within_5mm", "fraction of reach episodes that end within 5 mm of the goal", fraction=True, high=1.0),
    Metric("within_10mm", "fraction of reach episodes that end within 10 mm of the goal", fraction=True, high=1.0),
    Metric("median_time_s", "median time to reach the goal (s), in 40 Hz control ticks", resolution=1 / 40),
    Metric("success_rate", "fraction of episodes solved", fraction=True, high=1.0),
    Metric("plan_length_ratio", "summed episode lengths over summed shortest plans, solved starts only"),
):
    register_metric(_metric)

register_evaluator(Evaluator("reach_pybullet", "the embodiment's robot in PyBullet, random goals in the stacking "
                             "region", ("within_5mm", "within_10mm", "median_time_s")))
register_evaluator(Evaluator("grid_standard_starts", "a high level on all 756 standard starts of the grid world",
                             ("success_rate", "plan_length_ratio"), task="stacking"))
register_evaluator(Evaluator("grid_arrange_starts", "a high level on all 13,776 arrange starts of the grid world",
                             ("success_rate", "plan_length_ratio"), task="stacking"))
