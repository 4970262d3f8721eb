"""Claims against certified figures: does what a registry measured support what a manifest claims?

Pure functions on a manifest and a certificate's fields (no I/O, no signature checks: the caller
has checked the certificate, or, on the registry's own pages, signed it). Moved here from
`client.certificates` so the registry's web pages and the client judge a claim by one rule.
"""
from __future__ import annotations

import math

from agentpkg.manifests.evaluators import METRICS
from agentpkg.manifests.manifest import AgentManifest

RELATIVE_TOLERANCE = 0.2  # for times and ratios, which have no binomial noise model, at REFERENCE_EPISODES
REFERENCE_EPISODES = 50  # a registry's default certification; fewer episodes, a noisier median


def higher_is_better(metric: str) -> bool:
    """A fraction of episodes that reach or solve (`manifests.evaluators`); the rest are better lower."""
    known = METRICS.get(metric)
    return known is not None and known.higher_is_better


def tolerance(metric: str, claimed: float, episodes: int) -> float:
    """How far a certified figure may fall short of a claim and still support it (sampling noise).

    Fractions: three binomial standard errors at the claimed rate, at least two episodes' worth
    (a claim of 1.00 on 50 goals is supported by 0.96). Times and ratios: 20 % of the claim (plus one
    40 Hz control tick for median_time_s) at 50 episodes or more, widening as 1/sqrt(episodes) below
    (a median of 6 episodes of random goals is about three times as noisy as one of 50).
    """
    n = max(episodes, 1)
    if higher_is_better(metric):
        p = min(max(claimed, 0.0), 1.0)
        return max(2.0 / n, 3.0 * math.sqrt(p * (1 - p) / n))
    known = METRICS.get(metric)
    widening = max(1.0, math.sqrt(REFERENCE_EPISODES / n))
    return RELATIVE_TOLERANCE * widening * abs(claimed) + (known.resolution if known is not None else 0.0)


def compare_claims(manifest: AgentManifest, fields: dict | None) -> list[dict]:
    """One row per claim: evaluator, metric, claimed, certified (None: not measured), supported."""
    measured = {e["evaluator"]: e for e in (fields or {}).get("evaluations", []) if e["status"] == "measured"}
    rows = []
    for entry in manifest.evaluation:
        if entry.evaluator is None:
            continue
        run = measured.get(entry.evaluator)
        certified = None if run is None else run["metrics"].get(entry.metric)
        supported = None
        if run is not None and certified is not None:  # certified comes from run
            slack = tolerance(entry.metric, entry.value, run["episodes"])
            supported = certified >= entry.value - slack if higher_is_better(entry.metric) \
                else certified <= entry.value + slack
        elif fields is not None:
            supported = False
        rows.append({"evaluator": entry.evaluator, "metric": entry.metric, "claimed": entry.value,
                     "certified": certified, "episodes": None if run is None else run["episodes"],
                     "supported": supported})
    return rows
