"""Your own environment: `--env module:EnvId` and `--env-entry-point module:Class` for init, export and eval.

A small env module is written to tmp_path and put on PYTHONPATH; the real CLI runs as a fresh
subprocess for each step, so nothing registered in one process helps the next: what `export`
records in `[environment]` must be enough for `eval --write` and a later `eval` (no --env) to
make the same env and get the same returns. The rate comes from --rate, else the env's
render_fps (said so), else the export is refused; never a placeholder.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import gymnasium
import pytest
from typer.testing import CliRunner

import agentpkg
from agentpkg.client.cli.app import _register, app
from agentpkg.client.environments import env_facts, environment_option, make_env
from agentpkg.manifests.errors import ConfigError, NotFound, RuntimeFailure
from tests.hostile import refused

BIN = Path(sys.executable).parent
_register()
ENV_MODULE = '''
"""Two envs of a user's own: Corridor-v0 registered on import, Drift registered nowhere."""
import gymnasium as gym
import numpy as np


class Corridor(gym.Env):
    """Walk from a seeded start to x = 3: action 1 steps right, 0 left."""

    metadata = {"render_fps": 20, "render_modes": []}

    def __init__(self):
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.integers(-3, 3))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += 1.0 if action == 1 else -1.0
        done = self.x >= 3
        return np.array([self.x], np.float32), 1.0 if done else -0.1, done, False, {}


class Drift(gym.Env):
    """A point pushed by a continuous action; no render_fps, so an export needs --rate."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p, self.t = self.np_random.uniform(-1, 1, 2).astype(np.float32), 0
        return self.p.copy(), {}

    def step(self, action):
        self.p = np.clip(self.p + np.float32(0.1) * float(action[0]), -5, 5).astype(np.float32)
        self.t += 1
        return self.p.copy(), -float(np.abs(self.p).sum()), False, self.t >= 15, {}


class Broken(gym.Env):
    def __init__(self):
        raise ValueError("the simulator is not running")


gym.register("Corridor-v0", entry_point=Corridor, max_episode_steps=30)
'''


@pytest.fixture
def env_module(tmp_path, monkeypatch):
    """corridor_envs.py in its own folder, on PYTHONPATH (for subprocesses) and sys.path (for this one)."""
    folder = tmp_path / "user_code"
    folder.mkdir()
    (folder / "corridor_envs.py").write_text(ENV_MODULE)
    (folder / "bad_envs.py").write_text("raise RuntimeError('boom at import')\n")
    monkeypatch.syspath_prepend(str(folder))
    return folder


def agentpkg_cli(*args, pythonpath: Path | None, cwd: Path) -> subprocess.CompletedProcess:
    """The installed console script in a fresh process (its stderr is a pipe: no terminal)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([str(BIN / "agentpkg"), *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=300)


def _model_zip(tmp_path: Path, env: gymnasium.Env) -> Path:
    torch = pytest.importorskip("torch")
    sb3 = pytest.importorskip("stable_baselines3")
    torch.set_num_threads(1)
    path = tmp_path / f"{type(env.unwrapped).__name__.lower()}.zip"
    sb3.PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=64, batch_size=64).save(path)
    return path


def test_an_env_a_module_registers_is_recorded_whole_and_evaluated_again_in_a_fresh_process(env_module, tmp_path):
    import corridor_envs

    model = _model_zip(tmp_path, corridor_envs.Corridor())
    done = agentpkg_cli("export", model, "corridor", "--env", "corridor_envs:Corridor-v0", pythonpath=env_module,
                        cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert ("warning: the rate is 20 Hz, corridor_envs:Corridor-v0's metadata['render_fps']: check that the policy "
            "acts at that rate (--rate sets it)") in " ".join(done.stderr.split())
    data = tomllib.loads((tmp_path / "corridor" / "agent.toml").read_text())
    assert data["environment"] == {"id": "Corridor-v0", "version": "0", "module": "corridor_envs"}
    assert data["rate"]["hz"] == 20.0

    written = agentpkg_cli("eval", "corridor", "-n", 4, "--seed", 3, "--write", pythonpath=env_module, cwd=tmp_path)
    assert written.returncode == 0, written.stderr
    assert f"in corridor_envs:Corridor-v0 (gymnasium {gymnasium.__version__}), 4 episodes" in written.stdout
    assert "importing corridor_envs (installed here), which corridor's [environment] names, to make Corridor-v0" \
        in written.stderr
    entry = tomllib.loads((tmp_path / "corridor" / "agent.toml").read_text())["evaluation"][-1]
    assert entry["where"] == f"corridor_envs:Corridor-v0 (gymnasium {gymnasium.__version__})"
    assert (entry["details"]["env_id"], entry["details"]["env_module"]) == ("Corridor-v0", "corridor_envs")

    again = agentpkg_cli("eval", "corridor", "-n", 4, "--seed", 3, "--json", pythonpath=env_module, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    result = json.loads(again.stdout)
    assert result["mean_return"] == pytest.approx(entry["value"]) and result["env_module"] == "corridor_envs"
    assert result["returns"] == agentpkg.evaluate(agentpkg.load(tmp_path / "corridor"), "corridor_envs:Corridor-v0",
                                                  episodes=4, seed=3).returns


def test_an_env_registered_nowhere_is_made_from_its_entry_point_in_a_fresh_process(env_module, tmp_path):
    import corridor_envs

    model = _model_zip(tmp_path, corridor_envs.Drift())
    no_rate = agentpkg_cli("export", model, "drift", "--env-entry-point", "corridor_envs:Drift", pythonpath=env_module,
                           cwd=tmp_path)
    assert no_rate.returncode == 1 and "Traceback" not in no_rate.stderr
    assert ("error: the control rate is unknown: corridor_envs:Drift gives no metadata['render_fps'], and no --rate "
            "was given") in " ".join(no_rate.stderr.split())
    assert "with --rate HZ" in no_rate.stderr and not (tmp_path / "drift").exists()

    done = agentpkg_cli("export", model, "drift", "--env-entry-point", "corridor_envs:Drift", "--rate", 25,
                        pythonpath=env_module, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = tomllib.loads((tmp_path / "drift" / "agent.toml").read_text())
    assert data["environment"] == {"id": "Drift", "entry_point": "corridor_envs:Drift"} and data["rate"]["hz"] == 25.0

    written = agentpkg_cli("eval", "drift", "-n", 3, "--write", pythonpath=env_module, cwd=tmp_path)
    assert written.returncode == 0, written.stderr
    entry = tomllib.loads((tmp_path / "drift" / "agent.toml").read_text())["evaluation"][-1]
    assert entry["details"]["env_entry_point"] == "corridor_envs:Drift" and entry["details"]["mean_length"] == 15
    again = json.loads(agentpkg_cli("eval", "drift", "-n", 3, "--json", pythonpath=env_module, cwd=tmp_path).stdout)
    assert again["mean_return"] == pytest.approx(entry["value"]) and again["env_entry_point"] == "corridor_envs:Drift"

    # where the module is not installed, eval says what is missing and how to provide it
    missing = agentpkg_cli("eval", "drift", "-n", 1, pythonpath=None, cwd=tmp_path)
    assert missing.returncode == 1 and "Traceback" not in missing.stderr
    text = " ".join(missing.stderr.split())
    assert "error: environment corridor_envs:Drift: No module named 'corridor_envs'" in text
    assert "put the folder holding it on PYTHONPATH" in text


def test_init_records_either_kind_of_own_environment(env_module, tmp_path):
    for args, table in [(["--env", "corridor_envs:Corridor-v0"],
                         {"id": "Corridor-v0", "version": "0", "module": "corridor_envs"}),
                        (["--env-entry-point", "corridor_envs:Drift"],
                         {"id": "Drift", "entry_point": "corridor_envs:Drift"})]:
        folder = tmp_path / table["id"].lower()
        done = agentpkg_cli("init", folder, *args, pythonpath=env_module, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        assert tomllib.loads((folder / "agent.toml").read_text())["environment"] == table
        card = (folder / "README.md").read_text()
        assert f"agentpkg eval DIR {' '.join(args)} --episodes 20 --write" in card
        made = ("registered by the module `corridor_envs`" if "module" in table else
                "made by the class `corridor_envs:Drift`")
        assert f"Acts in the Gymnasium environment `{table['id']}`" in card and made in card
        info = CliRunner().invoke(app, ["info", str(folder)])
        shown = ("made by importing corridor_envs" if "module" in table else "made by calling corridor_envs:Drift")
        assert f"environment: {table['id']}" in info.output and shown in info.output


# --- client/environments.py in this process ---------------------------------------------------------

def test_env_facts_give_the_table_to_record_the_spaces_and_the_rate(env_module):
    facts = env_facts(environment_option("corridor_envs:Corridor-v0"))
    assert facts.environment.model_dump(exclude_none=True) == {"id": "Corridor-v0", "version": "0",
                                                                "module": "corridor_envs"}
    assert facts.render_fps == 20.0 and facts.action_space == gymnasium.spaces.Discrete(2)
    drift = env_facts(environment_option(None, "corridor_envs:Drift"))
    assert drift.id == "Drift" and drift.version is None and drift.render_fps is None


@pytest.mark.parametrize("env, entry_point, error, message", [
    ("corridor_envs:Nope-v0", None, NotFound, r"environment corridor_envs:Nope-v0: gymnasium cannot make it \(importing "
                                              r"corridor_envs did not register it\): Environment `Nope` doesn't exist"),
    (None, "corridor_envs:Nope", NotFound, r"environment corridor_envs:Nope: the module corridor_envs has no "
                                           r"attribute 'Nope'"),
    (None, "corridor_envs:Broken", RuntimeFailure, r"environment corridor_envs:Broken: making it failed: ValueError: "
                                                   r"the simulator is not running"),
    ("bad_envs:Env-v0", None, RuntimeFailure, r"importing bad_envs failed: RuntimeError: boom at import\n.*python -c "
                                              r"'import bad_envs'"),
    ("no_such_envs:Env-v0", None, NotFound, r"No module named 'no_such_envs'\nInstall the package that provides "
                                            r"no_such_envs, or put the folder holding it on PYTHONPATH"),
])
def test_making_an_own_environment_says_what_failed(env_module, env, entry_point, error, message):
    refused(lambda: make_env(environment_option(env, entry_point)), error, message)


@pytest.mark.parametrize("env, entry_point, message", [
    ("../envs:Corridor-v0", None, r"--env '../envs:Corridor-v0': '../envs' is not a Python module name"),
    ("corridor_envs:", None, r"'' is not a Gymnasium environment id"),
    ("a:b:c", None, r"'b:c' is not a Gymnasium environment id"),
    (None, "corridor_envs.Drift", r"--env-entry-point 'corridor_envs.Drift' is not MODULE:Class"),
    ("Corridor-v0", "corridor_envs:Drift", r"both name the environment: give one"),
    ("x" * 201, None, r"is longer than 200 characters"),
])
def test_a_badly_written_environment_is_refused_before_anything_is_imported(env, entry_point, message):
    refused(lambda: environment_option(env, entry_point), ConfigError, message)


# --- agentpkg.evaluate's env argument -----------------------------------------------------------------

@pytest.fixture
def corridor_agent(env_module, tmp_path):
    import corridor_envs

    from agentpkg.client.export import export_sb3

    export_sb3(_model_zip(tmp_path, corridor_envs.Corridor()), tmp_path / "agent", env_id="corridor_envs:Corridor-v0")
    return agentpkg.load(tmp_path / "agent")


def test_evaluate_takes_an_env_object_or_a_callable_making_one(corridor_agent):
    import corridor_envs

    by_id = agentpkg.evaluate(corridor_agent, "corridor_envs:Corridor-v0", episodes=3, seed=1)
    env = gymnasium.make("Corridor-v0")
    given = agentpkg.evaluate(corridor_agent, env, episodes=3, seed=1)
    env.reset(seed=0)  # the caller's env stays open
    made = agentpkg.evaluate(corridor_agent, lambda: gymnasium.make("Corridor-v0"), episodes=3, seed=1)
    assert by_id.returns == given.returns == made.returns
    assert (given.env_id, given.env_module) == ("Corridor-v0", None) and by_id.env_module == "corridor_envs"
    bare = agentpkg.evaluate(corridor_agent, corridor_envs.Corridor(), episodes=2, seed=1, max_steps=4)
    assert bare.env_id == "Corridor" and max(bare.lengths) <= 4


def test_evaluate_refuses_what_is_not_an_env_saying_what_it_takes(corridor_agent):
    from stable_baselines3.common.vec_env import DummyVecEnv

    refused(lambda: agentpkg.evaluate(corridor_agent, 42, episodes=1), ConfigError,
            r"evaluate\(\) got a int as its env\nGive an environment id \('Pendulum-v1', or 'my_envs:Corridor-v0'")
    refused(lambda: agentpkg.evaluate(corridor_agent, lambda: "CartPole-v1", episodes=1), ConfigError,
            r"the callable given as env \(.*<lambda>\) returned a str, not a gymnasium.Env")
    vec_env = DummyVecEnv([lambda: gymnasium.make("Corridor-v0")] * 2)
    refused(lambda: agentpkg.evaluate(corridor_agent, vec_env, episodes=1), ConfigError,
            r"(?s)got a vectorized environment \(DummyVecEnv\).*evaluate_policy\(agent, vec_env\) runs agent.predict")

    def broken():
        raise OSError("no display")
    refused(lambda: agentpkg.evaluate(corridor_agent, broken, episodes=1), RuntimeFailure,
            r"the callable given as env \(.*broken\) raised OSError: no display")

