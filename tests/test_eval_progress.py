"""`agentpkg eval` progress on stderr: a plain line per episode (every Nth past 100) where stderr is no
terminal (a log, CI), rich's bar where it is one (a real pseudo-terminal), nothing with --json."""
from __future__ import annotations

import os
import pty
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces
from typer.testing import CliRunner

from agentpkg.client.cli import app as cli_app
from agentpkg.client.spaces import ports_for_spaces
from tests.factory import mlp_onnx, write_agent

cli_app._register()
RUNNER = CliRunner()


class OneStepEnv(gymnasium.Env):
    """Every episode ends after one step: many episodes cost almost nothing."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), float(action), True, False, {}


gymnasium.register("agentpkg_tests/OneStep-v0", entry_point=OneStepEnv)


def one_step_agent(folder: Path) -> Path:
    ports, inputs, transform = ports_for_spaces(OneStepEnv.observation_space, OneStepEnv.action_space)
    manifest = {"name": "one_step", "version": "1.0.0", "level": "low", "description": "a test policy",
                "license": "MIT", "authors": ["tests"], "files": ["README.md"], "rate": {"hz": 10.0},
                "environment": {"id": "agentpkg_tests/OneStep-v0"}, "ports": ports,
                "policy": {"file": "policy.onnx", "output": "action", "action": "action", "transform": transform,
                           "inputs": inputs}}
    return write_agent(folder, manifest, mlp_onnx(2, 2))


def progress_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("one_step in agentpkg_tests/OneStep-v0: episode ")]


def test_eval_prints_a_line_per_episode_when_stderr_is_no_terminal(tmp_path):
    result = RUNNER.invoke(cli_app.app, ["eval", str(one_step_agent(tmp_path / "a")), "-n", "4"])
    assert result.exit_code == 0, result.output
    lines = progress_lines(result.stderr)
    assert [line.split(" (")[0].rsplit(" ", 1)[1] for line in lines] == ["1/4", "2/4", "3/4", "4/4"]
    assert all(line.endswith(" s)") for line in lines)
    assert "mean return" in result.stdout and progress_lines(result.stdout) == []  # never mixed with the results


def test_eval_prints_every_nth_episode_past_a_hundred(tmp_path):
    result = RUNNER.invoke(cli_app.app, ["eval", str(one_step_agent(tmp_path / "a")), "-n", "250"])
    assert result.exit_code == 0, result.output
    done = [int(line.split("episode ")[1].split("/")[0]) for line in progress_lines(result.stderr)]
    assert done == [*range(3, 250, 3), 250]  # every 3rd (250 / 100, rounded up) and the last


def test_eval_json_prints_no_progress(tmp_path):
    result = RUNNER.invoke(cli_app.app, ["eval", str(one_step_agent(tmp_path / "a")), "-n", "3", "--json"])
    assert result.exit_code == 0, result.output
    assert progress_lines(result.stderr) == [] and '"episodes": 3' in result.stdout


def test_eval_draws_a_bar_on_a_terminal(tmp_path):
    folder = one_step_agent(tmp_path / "a")
    code = ("import gymnasium, sys; sys.argv = ['agentpkg', 'eval', sys.argv[1], '-n', '3'];"
            "from tests.test_eval_progress import OneStepEnv;"  # registers the env in this process
            "from agentpkg.client.cli.app import main; main()")
    leader, follower = pty.openpty()
    env = {**os.environ, "TERM": "xterm", "COLUMNS": "100"}
    with subprocess.Popen([sys.executable, "-c", code, str(folder)], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=follower, cwd=Path(__file__).resolve().parent.parent, env=env) as proc:
        os.close(follower)
        err = b""
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the child closed its end
                break
            if not chunk:
                break
            err += chunk
        out = proc.stdout.read().decode()
    os.close(leader)
    assert proc.returncode == 0, err.decode(errors="replace")
    shown = err.decode(errors="replace")
    assert progress_lines(shown) == [] and "one_step in agentpkg_tests/OneStep-v0" in shown and "episodes" in shown
    assert "mean return" in out
