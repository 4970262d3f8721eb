"""What an export writes about itself: the rate (never a placeholder), the TODOs it leaves (only on
placeholders), a torch module's `[training]` (what is known, nothing invented), and what an exported
agent learned from, as `agentpkg search`, `agentpkg info` and the registry's web pages show it.

Real SB3 models (untrained: the weights need only exist) and a real torch module, exported through
the real CLI or the Python API; the registry is a real uvicorn server on a loopback port.
"""
from __future__ import annotations

import json
import tomllib

import httpx
import pytest
from typer.testing import CliRunner

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from agentpkg.client.cli.app import _register, app  # noqa: E402
from agentpkg.client.export import ExportError, export_sb3, export_torch  # noqa: E402
from agentpkg.client.registry import open_registry  # noqa: E402
from agentpkg.manifests.manifest import load_manifest  # noqa: E402
from tests.factory import high_manifest_dict, write_high_agent  # noqa: E402
from tests.hostile import refused  # noqa: E402

torch.set_num_threads(1)
_register()
runner = CliRunner()


@pytest.fixture(scope="module")
def pendulum_zip(tmp_path_factory):
    path = tmp_path_factory.mktemp("ppo") / "ppo.zip"
    sb3.PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu", n_steps=64, batch_size=64).save(path)
    return path


class Policy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.net = torch.nn.Linear(3, 1)

    def forward(self, obs):
        return 2.0 * torch.tanh(self.net(obs))


# --- the rate ------------------------------------------------------------------------------------------

def test_the_rate_is_the_given_one_else_the_env_render_fps_said_so(pendulum_zip, tmp_path):
    given = runner.invoke(app, ["export", str(pendulum_zip), str(tmp_path / "given"), "--env", "Pendulum-v1",
                                "--rate", "12.5"])
    assert given.exit_code == 0, given.output
    assert load_manifest(tmp_path / "given").rate.hz == 12.5 and "render_fps" not in given.stderr
    fps = runner.invoke(app, ["export", str(pendulum_zip), str(tmp_path / "fps"), "--env", "Pendulum-v1"])
    assert fps.exit_code == 0, fps.output
    assert load_manifest(tmp_path / "fps").rate.hz == 30.0
    assert ("warning: the rate is 30 Hz, Pendulum-v1's metadata['render_fps']: check that the policy acts at that "
            "rate (--rate sets it)") in " ".join(fps.stderr.split())


def test_an_unknown_rate_is_refused_before_anything_is_written(pendulum_zip, tmp_path):
    error = refused(lambda: export_sb3(pendulum_zip, tmp_path / "out", env_id="NotHere-v3"), ExportError,
                    r"the control rate is unknown: NotHere-v3 could not be made here, and no --rate was given")
    assert "--rate HZ" in error.hint and not (tmp_path / "out").exists()
    # with --rate the same env is only a warning: it need not be installed where the export runs
    result = export_sb3(pendulum_zip, tmp_path / "out", env_id="NotHere-v3", rate_hz=20.0)
    assert any(w.startswith("could not make NotHere-v3 here, so its spaces were not checked") for w in result.warnings)
    error = refused(lambda: export_torch(Policy(), tmp_path / "high", input_names=["obs"], level="high",
                                         input_specs=["obs:3"], action="box:1:-2,2"), ExportError,
                    r"the control rate is unknown: no environment was named")
    assert not (tmp_path / "high").exists()


def test_an_init_folder_keeps_its_rate_without_a_warning(pendulum_zip, tmp_path):
    out = tmp_path / "mine"
    assert runner.invoke(app, ["init", str(out), "--env", "Pendulum-v1", "--rate", "15"]).exit_code == 0
    result = runner.invoke(app, ["export", str(pendulum_zip), str(out)])
    assert result.exit_code == 0, result.output
    assert load_manifest(out).rate.hz == 15.0 and "render_fps" not in result.stderr


# --- TODOs -----------------------------------------------------------------------------------------

def test_a_todo_goes_once_its_field_is_filled(pendulum_zip, tmp_path):
    out = tmp_path / "mine"
    assert runner.invoke(app, ["init", str(out), "--env", "Pendulum-v1"]).exit_code == 0
    text = (out / "agent.toml").read_text().replace('license = "UNLICENSED"', 'license = "MIT"')
    head, _, tail = text.rpartition('unit = "1"')  # the action's unit: a torque
    (out / "agent.toml").write_text(head + 'unit = "Nm"' + tail)
    result = runner.invoke(app, ["export", str(pendulum_zip), str(out)])
    assert result.exit_code == 0, result.output
    lines = (out / "agent.toml").read_text().splitlines()
    assert 'license = "MIT"' in lines and 'unit = "Nm"' in lines  # the author's, with no TODO left on them
    todos = [line for line in lines if "TODO" in line]
    assert todos == ['unit = "1"  # TODO: choose the unit ("1" = dimensionless)']  # the observation's, still open
    again = runner.invoke(app, ["export", str(pendulum_zip), str(out), "--force"])
    assert again.exit_code == 0 and [line for line in (out / "agent.toml").read_text().splitlines() if "TODO" in line] \
        == todos


# --- a torch module's [training] -------------------------------------------------------------------------

def test_a_torch_module_gets_the_training_facts_export_knows_and_no_others(tmp_path):
    export_torch(Policy(), tmp_path / "plain", env_id="Pendulum-v1")
    data = tomllib.loads((tmp_path / "plain" / "agent.toml").read_text())["training"]
    assert {k: data[k] for k in ("algorithm", "library", "library_version", "hardware")} == \
        {"algorithm": "unknown", "library": "torch", "library_version": torch.__version__, "hardware": "unknown"}
    assert not {"steps", "wall_time_s", "seed", "method", "versions"} & set(data)
    assert data["hyperparameters"]["export.parity_samples"] == 1000
    assert data["notes"].startswith("Exported with agentpkg export from a torch.nn.Module, which records nothing of "
                                    "its training") and "max |action difference|" in data["notes"]
    info = runner.invoke(app, ["info", str(tmp_path / "plain")])
    assert info.exit_code == 0, info.output
    assert "training: unknown (torch " in info.output and "unknown steps in unknown time" in info.output
    assert "learned from: not recorded" in info.output
    # the author's facts take the place of the unknowns; the parity measured is added to them
    export_torch(Policy(), tmp_path / "told", env_id="Pendulum-v1",
                 training={"algorithm": "CEM", "steps": 5000, "hardware": "a laptop", "method": "reward"})
    told = load_manifest(tmp_path / "told").training
    assert (told.algorithm, told.steps, told.hardware, told.method, told.library) == \
        ("CEM", 5000, "a laptop", "reward", "torch")
    assert told.hyperparameters["export.parity_samples"] == 1000


# --- what it learned from ---------------------------------------------------------------------------------

def test_search_and_the_web_pages_say_what_an_agent_learned_from_or_that_it_is_not_recorded(http_env, tmp_path):
    export_torch(Policy(), tmp_path / "torch_pendulum", env_id="Pendulum-v1")
    trained = high_manifest_dict(training={"algorithm": "DQN", "library": "stable-baselines3",
                                           "library_version": "2.9.2", "steps": 10, "hardware": "test",
                                           "method": "reward"})
    with open_registry() as registry:
        registry.publish(tmp_path / "torch_pendulum")
        registry.publish(write_high_agent(tmp_path / "high", trained))
    table = runner.invoke(app, ["search"]).output
    rows = {line.split("│")[1].strip(): line for line in table.splitlines() if line.startswith("│")}
    assert "not recorded" in rows["torch_pendulum"] and "reward" in rows["high_test"]
    hits = {h["name"]: h for h in json.loads(runner.invoke(app, ["search", "--json"]).output)}
    assert hits["torch_pendulum"]["training_method"] is None and hits["high_test"]["training_method"] == "reward"
    index = httpx.get(http_env.url + "/").text
    assert '<span class="learned">learned from reward</span>' in index
    assert '<span class="learned">learned from (not recorded)</span>' in index
    page = httpx.get(http_env.url + "/agents/torch_pendulum")
    assert page.status_code == 200 and "<dt>Steps</dt><dd>unknown</dd>" in page.text
