"""The `agentpkg` Python API: load from a folder, an archive or a requirement, and `act` on every input form.

Actions are compared with `PolicyRunner.act_one` / `act_batch` (the runtime's own path) on the same values; every wrong
input is checked for the message it gives (port, what it expects, what was passed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import agentpkg
from agentpkg.client.package import pack_folder
from agentpkg.manifests.errors import IntegrityError, InterfaceMismatch, NotFound, VerificationError
from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.onnx_policy import sample_inputs
from agentpkg.manifests.package_io.archive import read_archive
from agentpkg.manifests.policy_runner import PolicyRunner
from tests.factory import mlp_onnx, write_agent, write_high_agent
from tests.hostile import refused

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ["high_stacking", "low_reach_panda", "low_reach_ur5e"]


def reference(folder: Path) -> PolicyRunner:
    manifest = load_manifest(folder)
    return PolicyRunner(manifest, (folder / manifest.policy.file).read_bytes())


def one_sample(agent: agentpkg.Agent, seed: int = 0) -> dict[str, np.ndarray]:
    return {k: v[0] for k, v in sample_inputs(agent.manifest, 1, np.random.default_rng(seed)).items()}


# --- loading ------------------------------------------------------------------------------------------

def test_load_from_folder_archive_and_requirement_gives_one_agent(registry_env):
    folder = registry_env.agent()
    packed = pack_folder(folder, registry_env.tmp / "reach_test-1.0.0.agent")
    with registry_env.open() as registry:
        registry.publish(folder)
    from_folder = agentpkg.load(folder)
    from_archive = agentpkg.load(str(packed.path))
    from_registry = agentpkg.load("reach_test@^1")
    values = one_sample(from_folder)
    expected = reference(folder).act_one(values)
    for agent in (from_folder, from_archive, from_registry):
        assert (agent.name, agent.version, agent.rate_hz) == ("reach_test", "1.0.0", 40.0)
        assert list(agent.ports) == ["joint_positions", "goal"]
        assert agent.action_port.name == "joint_velocity_targets"
        np.testing.assert_allclose(agent.act(values), expected, rtol=1e-6)
        # the folder's digest is that of the archive `pack` writes; an install keeps the registry's
        assert agent.sha256 == packed.sha256
    assert Path(from_registry.source).is_relative_to(registry_env.data_dir.parent / "agentpkg_home")
    assert repr(from_folder) == ("<Agent reach_test 1.0.0 (low level, 40 Hz): joint_positions [2], goal [3] -> "
                                 "joint_velocity_targets [2]>")


def test_load_installs_only_once_then_uses_the_store(registry_env):
    with registry_env.open() as registry:
        registry.publish(registry_env.agent())
    first = agentpkg.load("reach_test")
    second = agentpkg.load("reach_test@1.0.0")
    assert first.source == second.source and Path(first.source).is_dir()


def test_load_refuses_a_missing_path_and_an_unknown_name(tmp_path):
    error = refused(lambda: agentpkg.load(tmp_path / "nope"), NotFound, r"no such agent folder or archive")
    assert "requirement like NAME@^1" in str(error)
    refused(lambda: agentpkg.load("./nope.agent"), NotFound, r"nope\.agent: no such agent folder")
    refused(lambda: agentpkg.load("Not A Name!"), NotFound,
            r"'Not A Name!' is neither a requirement \(NAME or NAME@REQ\) nor an agent path")


def test_load_by_name_hints_at_a_folder_of_that_name(tmp_path, monkeypatch, isolated_home):
    write_agent(tmp_path / "reach_test")
    monkeypatch.chdir(tmp_path)
    error = refused(lambda: agentpkg.load("reach_test"), NotFound)
    assert "load it as ./reach_test" in str(error)
    assert agentpkg.load("./reach_test").name == "reach_test"


def test_load_verifies_the_package_first(tmp_path):
    folder = write_agent(tmp_path / "bad", onnx_bytes=mlp_onnx(4, 2))  # the ports feed 5 values
    refused(lambda: agentpkg.load(folder), VerificationError, r"input 'obs' has shape \[batch, 4\]")


def test_load_refuses_an_archive_changed_after_packing(agent_dir, tmp_path):
    packed = pack_folder(agent_dir, tmp_path / "a.agent")
    data = bytearray(packed.path.read_bytes())
    contents = read_archive(bytes(data))
    assert contents.files  # a good archive first
    import gzip
    import io
    import tarfile

    raw = io.BytesIO(gzip.decompress(bytes(data)))
    out = io.BytesIO()
    with tarfile.open(fileobj=raw) as tar, tarfile.open(fileobj=out, mode="w") as changed:
        for member in tar:
            body = tar.extractfile(member).read()
            if member.name == "README.md":
                body = b"# changed\n"
                member.size = len(body)
            changed.addfile(member, io.BytesIO(body))
    (tmp_path / "changed.agent").write_bytes(gzip.compress(out.getvalue()))
    refused(lambda: agentpkg.load(tmp_path / "changed.agent"), IntegrityError, r"README\.md': sha256 .* does not match")


# --- act: the input forms ---------------------------------------------------------------------------

def test_act_single_batch_and_lists_match_the_runtime_policy(agent_dir):
    agent = agentpkg.load(agent_dir)
    policy = reference(agent_dir)
    batch = sample_inputs(agent.manifest, 7, np.random.default_rng(1))
    expected = policy.act_batch(batch)
    got = agent.act(batch)
    assert got.shape == (7, 2)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    for i in range(7):
        single = {k: v[i] for k, v in batch.items()}
        np.testing.assert_allclose(agent.act(single), expected[i], rtol=1e-6)
        as_lists = {k: v.astype(np.float64).tolist() for k, v in single.items()}
        np.testing.assert_allclose(agent.act(as_lists), expected[i], rtol=1e-6)
    assert np.all(np.abs(got) <= 2.0)  # clip to the declared action range


def test_act_takes_one_array_or_a_dict_for_a_single_input_agent(tmp_path):
    agent = agentpkg.load(write_high_agent(tmp_path / "high"))
    grids = sample_inputs(agent.manifest, 4, np.random.default_rng(2))["occupancy"]
    expected = reference(tmp_path / "high").act_batch({"occupancy": grids})
    assert agent.act(grids).shape == (4, 1) and agent.act(grids).dtype == np.int64
    np.testing.assert_array_equal(agent.act(grids), expected)
    np.testing.assert_array_equal(agent.act(grids.reshape(4, 81)), expected)  # flat per sample
    for i in range(4):
        for form in (grids[i], grids[i].reshape(81), grids[i].astype(bool), {"occupancy": grids[i]}):
            np.testing.assert_array_equal(agent.act(form), expected[i])


def test_act_accepts_a_scalar_for_a_size_one_port(tmp_path):
    manifest = {**_scalar_manifest()}
    folder = write_agent(tmp_path / "scalar", manifest, mlp_onnx(1, 1))
    agent = agentpkg.load(folder)
    np.testing.assert_allclose(agent.act(0.5), agent.act(np.array([0.5], np.float32)))
    np.testing.assert_allclose(agent.act([[0.5], [0.1]])[0], agent.act(0.5))


def _scalar_manifest() -> dict:
    return {"name": "scalar_test", "version": "1.0.0", "level": "low", "description": "one number in, one out",
            "license": "MIT", "authors": ["tests"], "files": ["README.md"], "rate": {"hz": 20.0},
            "environment": {"id": "Pendulum-v1"},
            "policy": {"file": "policy.onnx", "output": "action", "action": "action", "transform": "identity",
                       "inputs": [{"name": "obs", "ports": ["x"]}]},
            "ports": [{"name": "x", "type": "scalar", "shape": [1], "range": [-1.0, 1.0]},
                      {"name": "action", "role": "action", "type": "vector", "shape": [1]}]}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_agents_load_and_act(name):
    agent = agentpkg.load(ROOT / "agents" / name)
    action = agent.action_port
    batch = sample_inputs(agent.manifest, 3, np.random.default_rng(3))
    got = agent.act(batch)
    assert got.shape == (3, *action.shape)
    np.testing.assert_allclose(agent.act({k: v[0] for k, v in batch.items()}), got[0], rtol=1e-5, atol=1e-6)
    if action.n:
        assert np.all((0 <= got) & (got < action.n))
    elif action.range is not None:
        low, high = action.bounds()
        assert np.all(got >= low.reshape(action.shape) - 1e-6) and np.all(got <= high.reshape(action.shape) + 1e-6)
    agent.reset()  # stateless today: it must simply be callable


# --- act: every wrong input names the port, what it expects and what was passed ------------------------

@pytest.fixture
def reach(agent_dir):
    agent = agentpkg.load(agent_dir)
    return agent, one_sample(agent)


HEAD = r"reach_test 1\.0\.0: act\(\) got 1 wrong input:"
GOAL = r"'goal' \(position3d \[3\] float32 m @ base_link, range \[0\.2\.\.0\.9, -0\.5\.\.0\.5, 0\.\.0\.6\]\)"


def test_act_names_a_missing_port_with_a_suggestion(reach):
    agent, values = reach
    values["gaol"] = values.pop("goal")
    error = refused(lambda: agent.act(values), InterfaceMismatch, r"reach_test 1\.0\.0: act\(\) got 2 wrong inputs:")
    assert "input port 'goal' is missing (did you mean 'gaol'?)" in error.problems
    assert "'gaol' is not an input port of this agent (did you mean 'goal'?)" in error.problems
    assert "joint_positions [2], goal [3]" in error.hint


def test_act_names_an_extra_port(reach):
    agent, values = reach
    refused(lambda: agent.act({**values, "speed": 1.0}), InterfaceMismatch,
            HEAD + r"\n  - 'speed' is not an input port of this agent\n")


def test_act_names_a_wrong_shape(reach):
    agent, values = reach
    refused(lambda: agent.act({**values, "goal": [0.5, 0.0]}), InterfaceMismatch,
            HEAD + r"\n  - " + GOAL + r": got shape \[2\]; expected \[3\] for one sample or \[B, 3\] for a batch of B")


def test_act_names_a_non_numeric_value(reach):
    agent, values = reach
    refused(lambda: agent.act({**values, "goal": "0.5 0 0.3"}), InterfaceMismatch,
            GOAL + r": got str '0\.5 0 0\.3'; expected numbers \(float32\)")
    refused(lambda: agent.act({**values, "goal": [0.5, None, 0.3]}), InterfaceMismatch,
            GOAL + r": got list \[0\.5, None, 0\.3\]; expected numbers")
    refused(lambda: agent.act({**values, "goal": [[0.5], [0.1, 0.2]]}), InterfaceMismatch,
            GOAL + r": got list .*not an array of numbers")


@pytest.mark.parametrize("bad, shown", [(np.nan, "nan"), (np.inf, "inf"), (1e300, "inf")])
def test_act_refuses_non_finite_values(reach, bad, shown):
    agent, values = reach
    goal = values["goal"].astype(np.float64)
    goal[1] = bad
    refused(lambda: agent.act({**values, "goal": goal}), InterfaceMismatch,
            GOAL + rf": value at index \[1\] is {shown}; inputs must be finite numbers")
    batch = {k: np.stack([v, v]) for k, v in values.items()}
    batch["goal"][1, 2] = np.nan  # the fast path's dtype and shape, the checked path's diagnosis
    refused(lambda: agent.act(batch), InterfaceMismatch, GOAL + r": value at index \[1, 2\] is nan")
    values["goal"] = values["goal"].copy()
    values["goal"][0] = np.nan
    refused(lambda: agent.act(values), InterfaceMismatch, GOAL + r": value at index \[0\] is nan")


def test_act_refuses_ports_that_disagree_on_the_batch(reach):
    agent, values = reach
    values["goal"] = np.stack([values["goal"]] * 3)
    refused(lambda: agent.act(values), InterfaceMismatch,
            r"the ports disagree on the batch \(joint_positions: one sample, goal: a batch of 3\)")
    refused(lambda: agent.act({**values, "goal": np.zeros((0, 3))}), InterfaceMismatch, r"got an empty batch")


def test_act_wants_a_dict_for_several_ports(reach):
    agent, _ = reach
    refused(lambda: agent.act(np.zeros(5, np.float32)), InterfaceMismatch,
            r"got ndarray, but this agent has 2 input ports \(joint_positions, goal\): pass a dict")


def test_out_of_range_passes_by_default_and_is_refused_with_strict(agent_dir):
    lenient, strict = agentpkg.load(agent_dir), agentpkg.load(agent_dir, strict=True)
    values = one_sample(lenient)
    values["goal"] = np.array([1.5, 0.0, 0.3], np.float32)  # x beyond 0.9
    assert lenient.act(values).shape == (2,)
    refused(lambda: strict.act(values), InterfaceMismatch,
            GOAL + r": value 1\.5 at index \[0\] is outside the declared range \(1 value outside; strict=True")
    inside = one_sample(strict)
    np.testing.assert_allclose(strict.act(inside), lenient.act(inside))


def test_integer_ports_refuse_fractions(tmp_path):
    from onnx import TensorProto

    manifest = _scalar_manifest()
    manifest["ports"][0] = {"name": "x", "type": "index", "shape": [1], "dtype": "int64", "n": 5, "range": [0, 4]}
    folder = write_agent(tmp_path / "index", manifest, mlp_onnx(1, 1, in_type=TensorProto.INT64))
    agent = agentpkg.load(folder)
    np.testing.assert_allclose(agent.act(3), agent.act(np.array([3.0])))
    refused(lambda: agent.act(2.5), InterfaceMismatch,
            r"'x' \(index \[1\] int64 1, range \[0, 4\]\): got float 2\.5; expected integers \(int64\)")


def test_load_from_a_path_writes_nothing(agent_dir, tmp_path, isolated_home):
    from tests.hostile import assert_unchanged, snapshot

    packed = pack_folder(agent_dir, tmp_path / "a.agent")
    before = snapshot(tmp_path)
    for source in (agent_dir, packed.path):
        agent = agentpkg.load(source)
        agent.act(one_sample(agent))
        assert agent.sha256 == packed.sha256
    assert_unchanged(before, tmp_path)  # no store, cache or registry created; the folder untouched


def test_load_takes_a_registry_and_works_offline_from_the_store(registry_env, tmp_path, monkeypatch):
    with registry_env.open() as registry:
        registry.publish(registry_env.agent())
    monkeypatch.delenv("AGENTPKG_REGISTRY")
    monkeypatch.delenv("AGENTPKG_TOKEN", raising=False)
    refused(lambda: agentpkg.load("reach_test", offline=True), NotFound, r"offline: no installed or cached version")
    first = agentpkg.load("reach_test@^1", registry=registry_env.location)
    again = agentpkg.load("reach_test@^1", offline=True)
    assert again.source == first.source and again.sha256 == first.sha256


def test_strict_checks_integer_and_flag_ports_against_their_ranges(tmp_path):
    from onnx import TensorProto

    manifest = _scalar_manifest()
    manifest["ports"][0] = {"name": "x", "type": "index", "shape": [1], "dtype": "int64", "n": 5}  # no range
    agent = agentpkg.load(write_agent(tmp_path / "index", manifest, mlp_onnx(1, 1, in_type=TensorProto.INT64)),
                          strict=True)
    assert agent.act(np.array([4], np.int64)).shape == (1,)  # the fast path, with float64 bounds
    manifest["ports"][0] = {"name": "x", "type": "flag", "shape": [1], "dtype": "bool", "range": [0, 1]}
    agent = agentpkg.load(write_agent(tmp_path / "flag", manifest, mlp_onnx(1, 1, in_type=TensorProto.BOOL)),
                          strict=True)
    np.testing.assert_allclose(agent.act(np.array([False])), agent.act(0))
    assert not np.allclose(agent.act(np.array([True])), agent.act(np.array([False])))
