"""The runner's plan: made from a manifest, kept in an installed agent's record, read back checked.

A plan read back from its record must be the plan of the manifest, and a runner built from it must
act exactly as one built from the manifest (the record is the start-up path of every installed
agent, `client/verified_record.py`). A record is read as data from outside: every way of putting a
wrong value into it is refused with ManifestError, which makes the load verify in full instead.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agentpkg.client import agent as client_agent
from agentpkg.client import package as client_package
from agentpkg.manifests import identifiers, manifest, ports, runner_plan
from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.manifests.runner_plan import RunnerPlan
from tests.test_policy_runner import image_manifest, image_onnx, state_manifest, state_onnx, write

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted(p.parent.name for p in (ROOT / "agents").glob("*/agent.toml"))


def test_the_plan_repeats_the_manifest_rules_exactly():
    assert runner_plan._NAME is identifiers.IDENTIFIER_RE
    assert runner_plan.TRANSFORMS is manifest.TRANSFORMS
    assert (runner_plan.MAX_NDIM, runner_plan.MAX_DIM) == (ports.MAX_NDIM, ports.MAX_DIM)
    assert client_agent.ARCHIVE_SUFFIX is client_package.ARCHIVE_SUFFIX == ".agent"


def _folders(tmp_path: Path) -> list[Path]:
    return [ROOT / "agents" / name for name in SHIPPED] + [
        write(tmp_path / "image", image_manifest(), image_onnx()),
        write(tmp_path / "state", state_manifest(initial=0.5, reset="never"), state_onnx())]


def test_a_plan_read_back_from_its_record_is_the_manifests_plan(tmp_path):
    for folder in _folders(tmp_path):
        plan = RunnerPlan.of(load_manifest(folder))
        assert RunnerPlan.from_record(json.loads(json.dumps(plan.to_record()))) == plan, folder.name


def test_a_runner_from_the_record_acts_as_one_from_the_manifest(tmp_path):
    rng = np.random.default_rng(0)
    for folder in _folders(tmp_path):
        loaded = load_manifest(folder)
        model = (folder / loaded.policy.file).read_bytes()
        recorded = RunnerPlan.from_record(json.loads(json.dumps(RunnerPlan.of(loaded).to_record())))
        direct, kept = PolicyRunner(loaded, model), PolicyRunner(recorded, model)
        for _ in range(5):
            sample = {}
            for port in loaded.input_ports:
                low, high = port.bounds() if port.range is not None else (np.full(port.size, -1.0), np.ones(port.size))
                sample[port.name] = rng.uniform(low, high).reshape(port.shape).astype(port.dtype)
            np.testing.assert_array_equal(direct.act(sample), kept.act(sample), err_msg=folder.name)


def _record(tmp_path: Path) -> dict:
    return json.loads(json.dumps(RunnerPlan.of(load_manifest(ROOT / "agents" / "low_reach_ur5e")).to_record()))


def _port(record: dict, **change) -> dict:
    return {**record, "ports": [{**record["ports"][0], **change}, *record["ports"][1:]]}


BAD = {
    "not_a_table": lambda r: [r],
    "format": lambda r: {**r, "format": 2},
    "no_ports": lambda r: {**r, "ports": []},
    "too_many_ports": lambda r: {**r, "ports": r["ports"] * 100},
    "a_port_twice": lambda r: {**r, "ports": [r["ports"][0], *r["ports"]]},
    "name_with_a_newline": lambda r: _port(r, name="joint_positions\n"),
    "name_too_long": lambda r: _port(r, name="x" * 129),
    "shape_too_big": lambda r: _port(r, shape=[2**20, 2**20]),
    "shape_zero": lambda r: _port(r, shape=[0]),
    "shape_as_text": lambda r: _port(r, shape="6"),
    "shape_bool": lambda r: _port(r, shape=[True]),
    "dtype": lambda r: _port(r, dtype="float16"),
    "range_nan": lambda r: _port(r, range=[math.nan, 1.0]),
    "range_inf": lambda r: _port(r, range=[-1.0, math.inf]),
    "range_huge": lambda r: _port(r, range=[-1e10, 1.0]),
    "range_bool": lambda r: _port(r, range=[False, True]),
    "range_wrong_length": lambda r: _port(r, range=[[0.0] * 5, 1.0]),
    "range_of_three": lambda r: _port(r, range=[0.0, 1.0, 2.0]),
    "n_negative": lambda r: _port(r, n=-1),
    "resets_not_a_switch": lambda r: _port(r, resets_each_episode="yes"),
    "summary_with_control_characters": lambda r: _port(r, summary_text="vector [6]\x1b[2J"),
    "input_of_an_unknown_port": lambda r: {**r, "inputs": [{"name": "obs", "ports": ["nope"]}]},
    "no_inputs": lambda r: {**r, "inputs": []},
    "mean_of_the_wrong_length": lambda r: {**r, "inputs": [{**r["inputs"][0], "mean": [0.0], "std": [1.0]}]},
    "std_zero": lambda r: {**r, "inputs": [{**r["inputs"][0], "mean": [0.0] * 22, "std": [0.0] * 22}]},
    "mean_without_std": lambda r: {**r, "inputs": [{**r["inputs"][0], "mean": [0.0] * 22}]},
    "unknown_action": lambda r: {**r, "action": "nope"},
    "unknown_transform": lambda r: {**r, "transform": "exec"},
    "scale_nan": lambda r: {**r, "scale": [math.nan]},
    "state_of_an_unknown_port": lambda r: {**r, "states": [{"port": "nope", "input": "h", "output": "h2"}]},
    "version_not_text": lambda r: {**r, "version": 1},
}


@pytest.mark.parametrize("bad", sorted(BAD))
def test_a_record_with_a_wrong_value_is_refused(tmp_path, bad):
    with pytest.raises(ManifestError, match="the plan"):
        RunnerPlan.from_record(BAD[bad](_record(tmp_path)))
