"""`training.method`: what a policy learned from, validated in the manifest, shown by `agentpkg
info` and `agentpkg search`, and stated in the first lines of high_stacking's card."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentpkg.client.cli.app import _register, app
from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import AgentManifest, parse_manifest
from tests.factory import high_manifest_dict, write_high_agent

ROOT = Path(__file__).resolve().parent.parent
_register()
runner = CliRunner()

TRAINING = {"algorithm": "DQN", "library": "stable-baselines3", "library_version": "2.9.2", "steps": 10,
            "hardware": "test"}


def with_training(**training) -> dict:
    return high_manifest_dict(training={**TRAINING, **training})


def test_an_unknown_method_is_refused_with_the_known_ones_and_a_suggestion(tmp_path):
    folder = write_high_agent(tmp_path / "agent", with_training(method="computed-value"))
    with pytest.raises(ManifestError) as caught:
        parse_manifest((folder / "agent.toml").read_text(), "agent.toml")
    assert ("training.method: unknown training method 'computed-value' (did you mean 'computed-values'?); "
            "known: reward, demonstrations, computed-values") in str(caught.value)


def test_method_is_optional_for_older_manifests_and_info_says_so(tmp_path):
    assert AgentManifest.model_validate(with_training()).training.method is None
    folder = write_high_agent(tmp_path / "agent", with_training())
    result = runner.invoke(app, ["info", str(folder)])
    assert result.exit_code == 0, result.output
    assert "learned from: not recorded" in result.output


def test_info_shows_high_stacking_learned_from_computed_values():
    result = runner.invoke(app, ["info", str(ROOT / "agents" / "high_stacking")])
    assert result.exit_code == 0, result.output
    assert "learned from: computed-values: supervised warm start on exact Q-values" in " ".join(result.output.split())
    data = json.loads(runner.invoke(app, ["info", str(ROOT / "agents" / "high_stacking"), "--json"]).output)
    assert data["manifest"]["training"]["method"] == "computed-values"


def test_high_stacking_card_states_what_it_learned_from_in_its_first_lines():
    head = "\n".join((ROOT / "agents" / "high_stacking" / "README.md").read_text().splitlines()[:4])
    assert "**Learned from: computed values**" in head and 'training.method = "computed-values"' in head


@pytest.mark.parametrize("where", ["embedded", "http"])
def test_search_shows_the_method_and_nothing_for_older_manifests(request, tmp_path, where):
    if where == "http":
        request.getfixturevalue("http_env")  # a real uvicorn registry; AGENTPKG_REGISTRY points at it
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "new", with_training(method="reward")))
        old = with_training()
        old["name"] = "high_old"
        registry.publish(write_high_agent(tmp_path / "old", old))
    hits = {h["name"]: h for h in json.loads(runner.invoke(app, ["search", "--json"]).output)}
    assert hits["high_test"]["training_method"] == "reward" and hits["high_old"]["training_method"] is None
    table = runner.invoke(app, ["search"]).output
    assert "learned from" in table and "reward" in table
