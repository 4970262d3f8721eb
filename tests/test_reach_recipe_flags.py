"""The reach recipe's package flags and training facts: `--name/--version/--author/--license` become the
manifest's fields (validated before anything trains, kept when the manifest is written again),
`training.method` and every training fact (steps, wall and CPU time, threads, load, hardware, versions,
evaluation) are written by the recipe, and the card's commands name the folder the recipe wrote. Tiny
smoke runs of the real recipe on the hand-written 7-DoF arm of tests/robots/gen3 (not a shipped arm)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from agentpkg.agents.low_reach import train as recipe
from agentpkg.agents.low_reach.manifest import rewrite_reach_manifest
from agentpkg.client.package import verify_path
from agentpkg.manifests.manifest import load_manifest
from agentpkg.runtime.robots import get_robot

torch.set_num_threads(1)

GEN3 = Path(__file__).resolve().parent / "robots" / "gen3" / "robot.toml"
SMOKE = ["--steps", "2048", "--envs", "64", "--physics-episodes", "2"]


def train(*args: str) -> None:
    recipe.main(["--robot", str(GEN3), *SMOKE, *args])


def test_flags_become_the_manifest_fields_and_survive_a_rewrite(tmp_path):
    out = tmp_path / "agent"
    train("--out", str(out), "--name", "gen3_reach", "--version", "0.3.0-rc.1", "--author", "Ada Lovelace",
          "--author", "Lab <lab@example.org>", "--license", "MIT")
    manifest = load_manifest(out)
    assert (manifest.name, manifest.version, manifest.authors, manifest.license) == \
        ("gen3_reach", "0.3.0-rc.1", ["Ada Lovelace", "Lab <lab@example.org>"], "MIT")
    assert manifest.embodiment.robot == "gen3" and manifest.embodiment.dof == 7
    verify_path(out)
    rewrite_reach_manifest(out, get_robot(str(GEN3)), None)  # from metrics.json, no retraining
    again = load_manifest(out)
    assert (again.name, again.version, again.authors, again.license) == \
        (manifest.name, manifest.version, manifest.authors, manifest.license)
    assert again.training == manifest.training
    rewrite_reach_manifest(out, get_robot(str(GEN3)), "0.3.1")  # a new version for the same weights
    assert (load_manifest(out).name, load_manifest(out).version) == ("gen3_reach", "0.3.1")


def test_without_flags_the_recipe_names_the_agent_after_the_robot(tmp_path):
    out = tmp_path / "agent"
    train("--out", str(out))
    manifest = load_manifest(out)
    assert (manifest.name, manifest.authors, manifest.license) == ("low_reach_gen3", ["agentpkg"], "Apache-2.0")


@pytest.mark.parametrize("flag, value, message", [
    ("--name", "Gen3-Reach", "'Gen3-Reach' is not a valid --name: use lowercase letters, digits and underscores, "
                             "starting with a letter"),
    ("--version", "1.0", "--version: '1.0' is not a semantic version: use MAJOR.MINOR.PATCH, e.g. 1.0.0"),
    ("--version", "1.0.0+build", "--version: '1.0.0+build' carries build metadata"),
    ("--author", "Ada\x1b[31m", "--author holds a control or invisible character ('\\x1b' at 3): remove it"),
    ("--license", "MIT\nevil", "--license holds a control or invisible character ('\\n' at 3): remove it"),
])
def test_bad_flags_are_refused_before_anything_is_trained(tmp_path, capsys, flag, value, message):
    out = tmp_path / "agent"
    with pytest.raises(SystemExit) as caught:
        train("--out", str(out), flag, value)
    assert caught.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert "fix the value and run the recipe again" in err
    assert not out.exists()


def test_the_recipe_writes_the_method_and_every_training_fact(tmp_path):
    out = tmp_path / "agent"
    train("--out", str(out), "--threads", "2")
    t = load_manifest(out).training
    metrics = json.loads((out / "metrics.json").read_text())
    assert (t.method, t.algorithm, t.library) == ("reward", "PPO", "stable-baselines3")
    assert "reward" in t.method_detail
    assert t.steps == metrics["steps"] and t.wall_time_s == metrics["wall_time_s"]
    assert t.cpu_time_s == metrics["cpu_time_s"] > 0
    assert metrics["threads"] == 2 and metrics["torch_threads"] == 1
    assert set(metrics["load_average"]) == {"start", "end"}
    assert "2 gradient-shard threads" in t.hardware and "torch intra-op threads 1" in t.hardware
    assert "PPO's update on 2 gradient-shard threads" in t.notes and "load average" in t.notes
    assert set(t.versions) >= {"python", "torch", "numpy", "stable-baselines3", "gymnasium"}
    assert {e.metric for e in load_manifest(out).evaluation} >= {"within_5mm", "within_10mm"}


def test_threads_must_be_positive(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train("--out", str(tmp_path / "agent"), "--threads", "0")
    assert "error: --threads must be positive, not 0" in capsys.readouterr().err


def test_the_card_names_the_folder_the_recipe_wrote(tmp_path, monkeypatch):
    """Trained from the working folder with the default --out (./low_reach_gen3): the card's commands
    use that path and the registry name, not agents/low_reach_gen3 (which does not exist)."""
    monkeypatch.chdir(tmp_path)
    recipe.main(["--robot", str(GEN3), *SMOKE])
    card = (tmp_path / "low_reach_gen3" / "README.md").read_text()
    assert "runtime reach --robot gen3 --low low_reach_gen3 --episodes 200 --report gen3.json" in card
    assert 'ReachPolicy("low_reach_gen3/policy.onnx", get_robot("gen3"))' in card
    assert "agents/low_reach_gen3" not in card
