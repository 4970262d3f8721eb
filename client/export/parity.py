"""Parity: the exported ONNX graph against the original model on sampled observations.

Observations are drawn from the observation space with a seeded generator: bounded Box elements
uniformly inside their bounds, unbounded ones from a standard normal (shifted past a one-sided
bound), Discrete / MultiDiscrete / MultiBinary uniformly over their values. Continuous actions must
agree within `atol + rtol * |reference|`; discrete ones exactly, except where the graph's two best
scores are closer than `TIE` (a float rounding can flip a near-tie; such cases are counted).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from agentpkg.client.export.base import ExportError
from agentpkg.client.spaces import UNBOUNDED

ATOL = 1e-4
RTOL = 1e-4
TIE = 1e-5
MAX_SAMPLES = 100_000


def _sample_box(space: spaces.Box, n: int, rng: np.random.Generator) -> np.ndarray:
    low = np.broadcast_to(space.low, space.shape).astype(np.float64)
    high = np.broadcast_to(space.high, space.shape).astype(np.float64)
    has_low, has_high = np.abs(low) < UNBOUNDED, np.abs(high) < UNBOUNDED  # also False for inf
    normal = rng.standard_normal((n, *space.shape))
    uniform = rng.uniform(np.where(has_low & has_high, low, 0.0), np.where(has_low & has_high, high, 1.0),
                          (n, *space.shape))
    x = np.where(has_low & has_high, uniform,
                 np.where(has_low, low + np.abs(normal), np.where(has_high, high - np.abs(normal), normal)))
    return x.astype(space.dtype)


def sample_space(space: object, n: int, rng: np.random.Generator):
    """A batch of n observations of `space` (a dict of batches for a Dict)."""
    if isinstance(space, spaces.Dict):
        return {key: sample_space(sub, n, rng) for key, sub in space.spaces.items()}
    if isinstance(space, spaces.Box):
        return _sample_box(space, n, rng)
    if isinstance(space, spaces.Discrete):
        return rng.integers(0, int(space.n), size=n).astype(np.int64)
    if isinstance(space, spaces.MultiDiscrete):
        return rng.integers(0, np.asarray(space.nvec), size=(n, len(space.nvec))).astype(space.dtype)
    if isinstance(space, spaces.MultiBinary):
        return rng.integers(0, 2, size=(n, *np.atleast_1d(space.shape))).astype(space.dtype)
    raise ExportError(f"cannot sample observations of {space}")


def onnx_feeds(observations, observation_space: object, inputs: list[dict], ports: list[dict]) -> dict:
    """Sampled observations -> the ONNX inputs, built as the installed agent's will be: by the policy
    runner's input layouts (`manifests.policy_runner.InputLayout`; each port's dtype and shape, batch first)."""
    from agentpkg.manifests.policy_runner import InputLayout
    from agentpkg.manifests.ports import Port

    by_name = {p["name"]: Port.model_validate(p) for p in ports}
    values = observations if isinstance(observation_space, spaces.Dict) else {inputs[0]["ports"][0]: observations}
    rows = len(next(iter(values.values())))
    return {i["name"]: InputLayout.of(i["name"], [by_name[p] for p in i["ports"]], i.get("mean"), i.get("std"))
            .feed(values, rows) for i in inputs}


MAX_CHOICE_MISMATCH = 0.01  # whole-number actions chosen in the graph: a float rounding may flip a near-tie


@dataclass
class Parity:
    samples: int
    max_abs_diff: float
    mismatches: int = 0
    near_ties: int = 0
    discrete: bool = False  # whole-number actions: compared by count, not by difference
    source: str = "sampled from the observation space, seeded"

    def note(self) -> str:
        if self.discrete:
            text = (f"Parity with the original model on {self.samples} observations ({self.source}): "
                    f"{self.mismatches} of {self.samples} actions differ")
        else:
            text = (f"Parity with the original model on {self.samples} observations ({self.source}): max |action "
                    f"difference| = {self.max_abs_diff:.3g}")
        if self.near_ties:
            text += f"; {self.near_ties} near-ties between the two best scores (< {TIE:g}) chose differently"
        return text


def compare(onnx_out: np.ndarray, reference: np.ndarray, discrete: bool, what: str) -> Parity:
    """Refuses (ExportError) when the graph does not reproduce the model's actions."""
    n = len(reference)
    if discrete:
        scores = onnx_out.reshape(n, -1)
        chosen = scores.argmax(axis=1)
        expected = np.asarray(reference).reshape(n).astype(np.int64)
        differ = chosen != expected
        gap = scores[np.arange(n), chosen] - scores[np.arange(n), np.clip(expected, 0, scores.shape[1] - 1)]
        near = differ & (gap < TIE)
        bad = int(np.sum(differ & ~near))
        if bad:
            i = int(np.argmax(differ & ~near))
            raise ExportError(f"{what}: the exported graph chose a different action on {bad} of {n} sampled "
                              f"observations (e.g. #{i}: {int(chosen[i])} vs the model's {int(expected[i])}); not written",
                              hint="This is a bug in the exporter for this model: report it with the model's policy "
                                   "class and spaces.")
        return Parity(samples=n, max_abs_diff=0.0, mismatches=bad, near_ties=int(np.sum(near)), discrete=True)
    out = onnx_out.reshape(n, -1).astype(np.float64)
    ref = np.asarray(reference, dtype=np.float64).reshape(n, -1)
    if out.shape != ref.shape:
        raise ExportError(f"{what}: the exported graph returns {out.shape[1]} values per action, the model "
                          f"{ref.shape[1]}; not written")
    diff = np.abs(out - ref)
    worst = float(diff.max()) if diff.size else 0.0
    if not np.all(np.isfinite(out)) or np.any(diff > ATOL + RTOL * np.abs(ref)):
        raise ExportError(f"{what}: the exported graph's actions differ from the model's by up to {worst:.3g} "
                          f"(tolerance {ATOL:g} + {RTOL:g}·|action|) on {n} sampled observations; not written",
                          hint="This is a bug in the exporter for this model: report it with the model's policy "
                               "class and spaces.")
    return Parity(samples=n, max_abs_diff=worst)


def compare_choices(onnx_out: np.ndarray, reference: np.ndarray, what: str) -> Parity:
    """Whole-number actions the graph chose itself (MultiDiscrete, MultiBinary): the count of samples whose
    action differs; refused over MAX_CHOICE_MISMATCH of them (a rounding flips a near-tie now and then)."""
    n = len(reference)
    got = np.asarray(onnx_out).reshape(n, -1).astype(np.int64)
    ref = np.asarray(reference).reshape(n, -1).astype(np.int64)
    if got.shape != ref.shape:
        raise ExportError(f"{what}: the exported graph returns {got.shape[1]} values per action, the model "
                          f"{ref.shape[1]}; not written")
    differ = int(np.sum(np.any(got != ref, axis=1)))
    if differ > MAX_CHOICE_MISMATCH * n:
        i = int(np.argmax(np.any(got != ref, axis=1)))
        raise ExportError(f"{what}: the exported graph chose a different action on {differ} of {n} observations "
                          f"(e.g. #{i}: {got[i].tolist()} vs the model's {ref[i].tolist()}); not written",
                          hint="This is a bug in the exporter for this model: report it with the model's policy "
                               "class and spaces.")
    return Parity(samples=n, max_abs_diff=0.0, mismatches=differ, discrete=True)
