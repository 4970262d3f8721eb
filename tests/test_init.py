"""`agentpkg init`, the spaces <-> ports mapping (`client/spaces.py`) and the `[environment]` section."""
from __future__ import annotations

import copy
import json

import gymnasium as gym
import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.client.cli.app import _register, app
from agentpkg.client.registry import open_registry
from agentpkg.client.spaces import UnsupportedSpace, check_spaces, ports_for_spaces
from agentpkg.manifests.errors import InterfaceMismatch, ManifestError
from agentpkg.manifests.manifest import AgentManifest, load_manifest, parse_manifest
from agentpkg.runtime import session
from tests.factory import manifest_dict, write_agent, write_high_agent

_register()
runner = CliRunner()


def init(*args: str):
    return runner.invoke(app, ["init", *args])


def error_of(result) -> str:
    assert result.exit_code != 0, result.output
    return str(result.exception) if result.exception is not None else result.output


def test_init_from_env_reads_spaces_rate_and_version(tmp_path):
    folder = tmp_path / "My-Pendulum"
    result = init(str(folder), "--env", "Pendulum-v1")
    assert result.exit_code == 0, result.output
    text = (folder / "agent.toml").read_text()
    manifest = parse_manifest(text)
    assert manifest.name == "my_pendulum" and manifest.version == "0.1.0" and manifest.level == "low"
    assert manifest.environment.id == "Pendulum-v1" and manifest.environment.version == "1"
    assert manifest.embodiment is None and manifest.rate.hz == 30.0
    obs, act = manifest.port("observation"), manifest.action_port
    assert obs.shape == [3] and obs.range == ([-1.0, -1.0, -8.0], [1.0, 1.0, 8.0])
    assert act.range == (-2.0, 2.0) and manifest.policy.transform == "identity"
    assert text.count("# TODO: choose the unit") == 2 and "# TODO: choose a license" in text
    assert "# the environment's metadata['render_fps']" in text
    card = (folder / "README.md").read_text()
    assert card.startswith("# my_pendulum 0.1.0") and "agentpkg eval DIR --env Pendulum-v1" in card


def test_init_folder_is_complete_but_for_the_policy(tmp_path):
    init(str(tmp_path / "a"), "--env", "CartPole-v1")
    result = runner.invoke(app, ["verify", str(tmp_path / "a")])
    assert "'policy.onnx' is declared in agent.toml but missing" in "\n".join(result.exception.problems)
    assert len(result.exception.problems) == 1


def test_init_marks_unbounded_ports_and_discrete_actions(tmp_path):
    init(str(tmp_path / "cart"), "--env", "CartPole-v1")
    text = (tmp_path / "cart" / "agent.toml").read_text()
    manifest = parse_manifest(text)
    assert manifest.port("observation").range is None
    assert "# unbounded in the environment: add range = [low, high] where you know it" in text
    assert manifest.action_port.type == "discrete_action" and manifest.action_port.n == 2
    assert manifest.policy.transform == "argmax" and manifest.policy.output == "logits"


@pytest.mark.parametrize("spec, port", [
    ("box:3", {"type": "vector", "shape": [3], "range": None}),
    ("box:2x3:-1,1", {"type": "vector", "shape": [2, 3], "range": (-1.0, 1.0)}),
    ("discrete:5", {"type": "index", "shape": [1], "n": 5, "dtype": "int64"}),
    ("multibinary:4", {"type": "vector", "shape": [4], "range": (0.0, 1.0)}),
    ("multidiscrete:3,4", {"type": "vector", "shape": [2], "range": ([0.0, 0.0], [2.0, 3.0])}),
])
def test_init_from_explicit_spaces_for_each_kind(tmp_path, spec, port):
    result = init(str(tmp_path / "x"), "--observation", spec, "--action", "box:1", "--range", "-2,2",
                  "--env", "MyEnv-v2")
    assert result.exit_code == 0, result.output
    manifest = load_manifest(tmp_path / "x")
    obs = manifest.port("observation")
    for key, value in port.items():
        assert getattr(obs, key) == value, key
    assert manifest.action_port.range == (-2.0, 2.0) and manifest.environment.version == "2"
    assert "# recorded as given" in (tmp_path / "x" / "agent.toml").read_text()


def test_named_observations_make_a_dict_with_one_input_per_key(tmp_path):
    result = init(str(tmp_path / "d"), "--observation", "pos=box:3:-1,1", "--observation", "cell=discrete:9",
                  "--action", "discrete:4", "--env", "Grid-v0", "--rate", "5", "--json")
    assert result.exit_code == 0, result.output
    assert [p["name"] for p in json.loads(result.output)["ports"]] == ["cell", "pos", "action"]
    manifest = load_manifest(tmp_path / "d")
    assert [(i.name, i.ports) for i in manifest.policy.inputs] == [("cell", ["cell"]), ("pos", ["pos"])]
    assert manifest.rate.hz == 5.0 and manifest.policy.transform == "argmax"


def test_robot_agents_declare_an_embodiment(tmp_path):
    result = init(str(tmp_path / "arm"), "--observation", "box:6", "--action", "box:2:-1,1", "--robot", "toy",
                  "--joints", "j1,j2")
    assert result.exit_code == 0, result.output
    manifest = load_manifest(tmp_path / "arm")
    assert manifest.embodiment.robot == "toy" and manifest.embodiment.dof == 2 and manifest.environment is None


def test_init_refuses_to_overwrite_without_force(tmp_path):
    init(str(tmp_path / "p"), "--env", "Pendulum-v1")
    (tmp_path / "p" / "README.md").write_text("my card")
    before = (tmp_path / "p" / "agent.toml").read_text()
    result = init(str(tmp_path / "p"), "--env", "CartPole-v1")
    assert "agent.toml already exists; init does not overwrite it" in error_of(result)
    assert "--force" in error_of(result)
    assert (tmp_path / "p" / "agent.toml").read_text() == before
    assert init(str(tmp_path / "p"), "--env", "CartPole-v1", "--force").exit_code == 0
    assert load_manifest(tmp_path / "p").environment.id == "CartPole-v1"
    assert (tmp_path / "p" / "README.md").read_text() != "my card"


def test_init_keeps_an_existing_card(tmp_path):
    (tmp_path / "k").mkdir()
    (tmp_path / "k" / "README.md").write_text("my card")
    result = init(str(tmp_path / "k"), "--env", "Pendulum-v1")
    assert result.exit_code == 0 and "kept the existing" in result.output
    assert (tmp_path / "k" / "README.md").read_text() == "my card"


@pytest.mark.parametrize("args, message", [
    (["--observation", "bx:3", "--action", "box:1", "--env", "E-v0"], "'bx:3' is not a space (did you mean 'box'?)"),
    (["--observation", "box:0", "--action", "box:1", "--env", "E-v0"], "the shape must be >= 1"),
    (["--observation", "box:3:2,1", "--action", "box:1", "--env", "E-v0"], "not LOW,HIGH with LOW <= HIGH"),
    (["--observation", "box:3", "--action", "box:1", "--range", "1", "--env", "E-v0"], "bounds are LOW,HIGH"),
    (["--observation", "discrete:", "--action", "box:1", "--env", "E-v0"], "give the discrete space its size"),
    (["--observation", "box:3", "--action", "discrete:3", "--range", "0,1", "--env", "E-v0"],
     "a range applies to box spaces only"),
    (["--observation", "box:3"], "give both --observation and --action"),
    ([], "give --env ENV_ID (e.g. Pendulum-v1) or the spaces"),
    (["--env", "Pendulum-v1", "--range", "-1,1"], "--range bounds an explicit --action box"),
    (["--observation", "box:3", "--action", "box:1"], "a low-level agent acts in an environment or drives a robot"),
    (["--observation", "a=box:3", "--observation", "box:2", "--action", "box:1", "--env", "E-v0"],
     "name each one"),
    (["--observation", "a=box:3", "--observation", "a=box:2", "--action", "box:1", "--env", "E-v0"],
     "--observation names repeat: a"),
    (["--observation", "box:3", "--action", "box:1", "--robot", "ur5e"], "--robot and --joints go together"),
    (["--env", "NoSuchEnv-v3"], "gymnasium cannot make it"),
    (["--env", "Blackjack-v1"], "Tuple(Discrete(32), Discrete(11), Discrete(2)) is not supported"),
    (["--env", "some.module:Env-v0"], "environment some.module:Env-v0: No module named 'some'"),
    (["--env-entry-point", "some/path.py:Env"], "--env-entry-point 'some/path.py:Env' is not MODULE:Class"),
    (["--env", "Pendulum-v1", "--level", "middle"], "--level middle: choose low or high"),
    (["--observation", "box:1000x1000x2", "--action", "box:1", "--env", "E-v0"], "over the limit of 1,000,000"),
])
def test_init_refusals_say_what_is_wrong(tmp_path, args, message):
    result = init(str(tmp_path / "bad"), *args)
    assert message in error_of(result)
    assert not (tmp_path / "bad" / "agent.toml").exists()


# --- spaces <-> ports ----------------------------------------------------------------------------

def _manifest_for(obs_space, act_space) -> AgentManifest:
    ports, inputs, transform = ports_for_spaces(obs_space, act_space)
    return AgentManifest.model_validate({
        "name": "m", "version": "1.0.0", "level": "low", "description": "", "license": "MIT", "authors": ["t"],
        "rate": {"hz": 10}, "environment": {"id": "E-v0"}, "ports": ports,
        "policy": {"file": "policy.onnx", "inputs": inputs, "output": "o", "action": ports[-1]["name"],
                   "transform": transform},
    })


DICT = gym.spaces.Dict({"pos": gym.spaces.Box(-1, 1, (2,), np.float32), "cell": gym.spaces.Discrete(4)})


def test_check_spaces_accepts_the_spaces_a_manifest_came_from():
    for obs, act in [(DICT, gym.spaces.Discrete(3)),
                     (gym.spaces.Box(-np.inf, np.inf, (4,), np.float64), gym.spaces.Box(-2, 2, (1,), np.float32))]:
        assert check_spaces(_manifest_for(obs, act), obs, act) == []


def test_check_spaces_lists_every_mismatch():
    manifest = _manifest_for(DICT, gym.spaces.Discrete(3))
    other = gym.spaces.Dict({"pos": gym.spaces.Box(-2, 2, (3,), np.float32), "cell": gym.spaces.Discrete(5),
                             "extra": gym.spaces.Box(0, 1, (1,), np.float32)})
    problems = check_spaces(manifest, other, gym.spaces.Box(-1, 1, (1,), np.float32))
    text = "\n".join(problems)
    assert "observation['extra']: the environment observes it, but m has no port 'extra'" in text
    assert "port 'pos' (vector [2] float32 1) vs the environment's Box(-2.0, 2.0, (3,), float32): shape differs: [2] vs [3]" in text
    assert "port 'cell'" in text and "n differs: 4 vs 5" in text
    assert "action port 'action'" in text and "type differs: discrete_action (integers in [0, 3)) vs a continuous vector" in text
    assert len(problems) == 4


def test_check_spaces_names_missing_keys_and_bounds():
    box = gym.spaces.Box(-1, 1, (2,), np.float32)
    manifest = _manifest_for(DICT, gym.spaces.Box(-1, 1, (1,), np.float32))
    problems = check_spaces(manifest, gym.spaces.Dict({"pos": box}), gym.spaces.Box(-3, 3, (1,), np.float32))
    assert any("port 'cell': m needs it, but the environment's Dict observation has no key 'cell'" in p for p in problems)
    assert any("range differs: [-1.0, 1.0] vs [-3.0, 3.0]" in p for p in problems)
    flat = check_spaces(manifest, box, gym.spaces.Box(-1, 1, (1,), np.float32))
    assert "has 2 input ports (cell, pos)" in flat[0]


def test_float_max_bounds_count_as_unbounded():
    big = np.finfo(np.float32).max
    ports, _, _ = ports_for_spaces(gym.spaces.Box(-big, big, (2,), np.float32), gym.spaces.Discrete(2))
    assert "range" not in ports[0]


def test_multidiscrete_and_multibinary_actions_are_whole_number_ports():
    ports, _, transform = ports_for_spaces(gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.MultiDiscrete([2, 3]))
    assert (ports[-1]["type"], ports[-1]["dtype"], ports[-1]["range"], transform) == \
        ("multi_discrete_action", "int64", [0.0, [1.0, 2.0]], "identity")
    ports, _, _ = ports_for_spaces(gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.MultiBinary(4))
    assert (ports[-1]["type"], ports[-1]["shape"], ports[-1]["range"]) == ("multi_binary_action", [4], [0.0, 1.0])
    assert _manifest_for(gym.spaces.Box(-1, 1, (3,), np.float32), gym.spaces.MultiBinary(4)).action_port.n is None


@pytest.mark.parametrize("space, message", [
    (gym.spaces.Tuple((gym.spaces.Discrete(2),)), "no port type for this space"),
    (gym.spaces.Dict({"a": gym.spaces.Dict({"b": gym.spaces.Discrete(2)})}), "a Dict inside a Dict"),
    (gym.spaces.Box(0, 255, (8, 8, 5), np.uint8), "an 8-bit image has 1, 3 or 4 channels"),
    (gym.spaces.Box(0, 9, (2,), np.int64), "only float32 / float64 boxes map to ports"),
    (gym.spaces.Discrete(3, start=1), "starting at 1"),
    (gym.spaces.Text(5), "no port type for this space"),
    (gym.spaces.Sequence(gym.spaces.Discrete(2)), "no port type for this space"),
])
def test_unsupported_spaces_are_refused_clearly(space, message):
    with pytest.raises(UnsupportedSpace) as caught:
        ports_for_spaces(space, gym.spaces.Discrete(2))
    assert message in str(caught.value) and "Supported: Box (float, or uint8 images), Discrete" in str(caught.value)


# --- the [environment] section --------------------------------------------------------------------

def _env_agent_dict(**environment) -> dict:
    data = manifest_dict(environment=environment or {"id": "Pendulum-v1", "version": "1"})
    del data["embodiment"]
    return data


def test_a_low_level_agent_needs_an_embodiment_or_an_environment():
    data = _env_agent_dict()
    assert AgentManifest.model_validate(data).environment.id == "Pendulum-v1"
    del data["environment"]
    with pytest.raises(ManifestError) as caught:
        parse_manifest(tomli_w.dumps(data))
    assert "must declare the robot it drives ([embodiment]) or the environment it acts in" in str(caught.value)


@pytest.mark.parametrize("environment, message", [
    ({"id": "gym.envs.classic:PendulumEnv"}, "a module to import goes in `module`, a class to make it from in "
                                             "`entry_point`"),
    ({"id": "Pendulum-v1", "version": "2"}, "version = '2' but the id 'Pendulum-v1' says v1"),
    ({"id": "Corridor", "version": "one"}, "version = 'one' is not a version number"),
    ({"id": "Corridor-v0", "module": "../my_envs"}, "module = '../my_envs' is not a Python module name"),
    ({"id": "Corridor-v0", "module": "my envs"}, "module = 'my envs' is not a Python module name"),
    ({"id": "Corridor", "entry_point": "my_envs"}, "entry_point = 'my_envs' is not module:Class"),
    ({"id": "Corridor", "entry_point": "my_envs:Corridor.make"}, "is not module:Class"),
    ({"id": "Corridor", "module": "my_envs", "entry_point": "my_envs:Corridor"}, "not both"),
    ({"id": "Corridor-v0", "module": "m" * 201}, "at most 200 characters"),
    ({"id": "Pendulum-v1", "kwargs": {"g": 9.81}}, "unknown field 'kwargs'"),
])
def test_environment_is_an_id_never_code(environment, message):
    with pytest.raises(ManifestError) as caught:
        parse_manifest(tomli_w.dumps(_env_agent_dict(**environment)))
    assert message in str(caught.value)


def test_info_shows_the_environment(tmp_path):
    folder = write_agent(tmp_path / "env_agent", _env_agent_dict())
    result = runner.invoke(app, ["info", str(folder)])
    assert result.exit_code == 0, result.output
    assert "environment: Pendulum-v1 (version 1)" in result.output


def test_runtime_refuses_an_environment_agent_as_a_robots_low_level(tmp_path):
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
        registry.publish(write_agent(tmp_path / "reach_test", _env_agent_dict()))
    stack = {
        "name": "grid_test", "world": {"kind": "grid", "physics_hz": 1.0},
        "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"},
                  "low": {"agent": "reach_test@^1", "rate_hz": 1.0}},
        "wires": [{"from": "world.occupancy", "to": "high.occupancy"}, {"from": "high.action", "to": "world.action"}],
    }
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(copy.deepcopy(stack)))
    with pytest.raises(InterfaceMismatch) as caught:
        session.check(session.load(path))
    assert ("low (reach_test 1.0.0) is an agent for the environment Pendulum-v1, not for a robot: it cannot be a "
            "robot's low level") in str(caught.value)
