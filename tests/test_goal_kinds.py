"""Goal kinds declared: a high-level manifest's `goal_kinds` (validated), the shipped high levels' declarations
(written by their packaging code), and `runtime run` / `runtime check` keeping a stack's episodes to the kinds
its high level solves: `--episodes` draws only those, `--shapes`, `--trials` and `--from-report` outside them
are refused naming the node, the agent and the kind. The grid-world stacks run the real CLI on the real
shipped agents (published to the test's embedded registry), no physics."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentpkg.agents import grid_package
from agentpkg.client.registry import open_registry
from agentpkg.manifests.compat import breaking_changes
from agentpkg.manifests.errors import ConfigError, InterfaceMismatch, ManifestError
from agentpkg.manifests.manifest import AgentManifest, load_manifest, parse_manifest
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.tasks.stacking import grid
from tests.factory import manifest_dict

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
HIGH_STACKING = ROOT / "agents" / "high_stacking"
HIGH_ARRANGE = ROOT / "agents" / "high_arrange"
_register()
runner = CliRunner()


def high_manifest(**changes) -> dict:
    """The shipped high_stacking manifest as data, with `changes`."""
    data = load_manifest(HIGH_STACKING).model_dump(mode="json", exclude_none=True)
    data.update(changes)
    return data


def refusal(data: dict) -> str:
    with pytest.raises(ManifestError) as caught:
        parse_manifest(AgentManifest.model_validate(high_manifest()).to_toml().replace(
            'goal_kinds = [\n    "tower",\n]', data))
    return str(caught.value)


# -- the manifest field ------------------------------------------------------------------------


def test_goal_kinds_are_validated_against_the_known_kinds_with_did_you_mean():
    assert "goal_kinds: unknown goal kind 'towr' (did you mean 'tower'?); known: tower, column, table" in \
        refusal('goal_kinds = ["towr"]')
    assert "goal_kinds names tower more than once" in refusal('goal_kinds = ["tower", "column", "tower"]')
    assert "goal_kinds is empty: name the goal kinds the agent solves (tower, column, table), or leave the field out" \
        in refusal("goal_kinds = []")


def test_only_a_high_level_declares_goal_kinds_and_old_manifests_without_them_still_load():
    low = manifest_dict()
    with pytest.raises(ValueError, match="goal_kinds: only a high-level agent declares the goal kinds it solves; "
                                         "this one is low-level"):
        AgentManifest.model_validate({**low, "goal_kinds": ["tower"]})
    old = high_manifest()
    del old["goal_kinds"]
    assert AgentManifest.model_validate(old).goal_kinds is None
    assert grid.SHAPES == ("tower", "column", "table")  # the one list the manifest validates against


def test_dropping_a_declared_goal_kind_is_a_breaking_change_declaring_them_first_is_not():
    every = AgentManifest.model_validate(high_manifest(goal_kinds=["tower", "column", "table"]))
    tower = AgentManifest.model_validate(high_manifest(goal_kinds=["tower"], version="1.1.0"))
    undeclared = high_manifest(version="0.9.0")
    del undeclared["goal_kinds"]
    assert breaking_changes(every, tower) == ["goal_kinds narrowed: column, table no longer solved "
                                              "(tower, column, table -> tower)"]
    assert breaking_changes(tower, every) == []
    assert breaking_changes(AgentManifest.model_validate(undeclared), tower) == []


# -- the shipped high levels -------------------------------------------------------------------


def test_high_stacking_declares_towers_only_and_high_arrange_every_kind_in_new_versions():
    stacking, arrange = load_manifest(HIGH_STACKING), load_manifest(HIGH_ARRANGE)
    assert (stacking.version, stacking.goal_kinds) == ("1.0.2", ["tower"])
    assert (arrange.version, arrange.goal_kinds) == ("1.0.1", ["tower", "column", "table"])
    # what high_stacking was evaluated on: the 756 tower starts, nothing else
    assert {e.episodes for e in stacking.evaluation if e.metric == "success_rate"} == {len(grid.standard_starts())}


@pytest.mark.parametrize("folder", [HIGH_STACKING, HIGH_ARRANGE], ids=lambda p: p.name)
def test_the_shipped_manifests_are_what_their_packaging_code_writes(tmp_path, folder):
    """`train.py --repackage` writes the package fields again and keeps the recorded training facts:
    the shipped agent.toml is its output byte for byte (nobody typed goal_kinds or the version), less
    the `kind` line every writer puts first since kinds exist (the shipped files predate it and are
    left as published: a manifest without `kind` is an agent)."""
    from importlib import import_module

    train = import_module(f"agents.{folder.name}.train")
    copy = tmp_path / folder.name
    copy.mkdir()
    old = load_manifest(folder).model_dump(mode="json", exclude_none=True)
    del old["goal_kinds"]  # as the previous version was
    (copy / "agent.toml").write_text(AgentManifest.model_validate({**old, "version": "1.0.0"}).to_toml())
    grid_package.repackage(copy, train.package_fields())
    assert (copy / "agent.toml").read_text() == 'kind = "agent"\n' + (folder / "agent.toml").read_text()
    assert load_manifest(copy).training == load_manifest(folder).training


# -- runtime run and check on the grid stacks --------------------------------------------------


@pytest.fixture
def published():
    with open_registry() as registry:
        registry.publish(HIGH_STACKING)
        registry.publish(HIGH_ARRANGE)


def test_run_episodes_on_a_tower_stack_draws_towers_only(published):
    result = runner.invoke(app, ["run", str(EXAMPLES / "grid_stack.toml"), "--episodes", "9", "--seed", "2", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert Counter(e["trial"]["shape"] for e in report["episodes"]) == {"tower": 9}
    assert report["summary"]["success_rate"] == 1.0


def test_run_episodes_on_the_arrange_stack_still_draws_every_kind(published):
    result = runner.invoke(app, ["run", str(EXAMPLES / "grid_arrange_stack.toml"), "--episodes", "9", "--seed", "2",
                                 "--json"])
    assert result.exit_code == 0, result.output
    assert {e["trial"]["shape"] for e in json.loads(result.stdout)["episodes"]} == {"tower", "column", "table"}


def test_shapes_outside_the_declared_kinds_are_refused_naming_the_agent_and_the_kind(published):
    result = runner.invoke(app, ["run", str(EXAMPLES / "grid_stack.toml"), "--episodes", "2",
                                 "--shapes", "tower,column"])
    assert result.exit_code == 1 and isinstance(result.exception, ConfigError), result.output
    assert str(result.exception) == (
        "--shapes names goal kinds the stack's high level does not solve:\n"
        "  - --shapes column: high (high_stacking 1.0.2) solves tower goals only (goal_kinds in its manifest)\n"
        "Leave --shapes out to draw tower goals, or use a high level whose manifest declares those kinds "
        "(`agentpkg info NAME` shows its goal kinds; high_arrange solves tower, column and table goals).")


@pytest.mark.parametrize("command", ["run", "check"])
def test_a_trials_file_with_other_kinds_is_refused_by_run_and_check_naming_every_trial(published, command):
    trials = EXAMPLES / "arrange_trials.toml"
    result = runner.invoke(app, [command, str(EXAMPLES / "grid_stack.toml"), "--trials", str(trials)])
    assert result.exit_code == 1 and isinstance(result.exception, InterfaceMismatch), result.output
    error = result.exception
    assert error.message == f"{trials}: 4 trials of goal kinds the stack's high level does not solve:"
    assert error.problems[0] == ("trial[2]: a column goal ([0, 1, 0] [2, 2, 0] [2, 2, 1]), but high (high_stacking "
                                 "1.0.2) solves tower goals only (goal_kinds in its manifest)")
    assert [p.split(":")[0] for p in error.problems] == ["trial[2]", "trial[3]", "trial[4]", "trial[5]"]
    assert error.hint.startswith("Nothing was started. Keep to tower goals, or use a high level")


def test_check_accepts_trials_of_the_declared_kinds(published):
    result = runner.invoke(app, ["check", str(EXAMPLES / "grid_stack.toml"), "--trials",
                                 str(EXAMPLES / "demo_trials.toml")])
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())  # rich wraps lines at the terminal's width
    assert "3 trials in" in said and "every goal of a kind the stack solves (tower)" in said
    as_json = runner.invoke(app, ["check", str(EXAMPLES / "grid_stack.toml"), "--json"])
    assert json.loads(as_json.stdout)["goal_kinds"] == ["tower"]


def test_a_report_with_other_kinds_is_refused_by_check_and_run_from_report(published, tmp_path):
    """A report of the same stack name (the planner in the high node's place, so every kind) run again
    with high_stacking: refused before anything moves."""
    planner = tmp_path / "grid_stack.toml"
    planner.write_text((EXAMPLES / "grid_stack.toml").read_text().replace('agent = "high_stacking@^1"',
                                                                         'logic = "planner"'))
    report = tmp_path / "report.json"
    made = runner.invoke(app, ["run", str(planner), "--episodes", "6", "--seed", "1", "--report", str(report)])
    assert made.exit_code == 0, made.output
    kinds = Counter(e["trial"]["shape"] for e in json.loads(report.read_text())["episodes"])
    assert set(kinds) > {"tower"}
    for command in ("check", "run"):
        result = runner.invoke(app, [command, str(EXAMPLES / "grid_stack.toml"), "--from-report", str(report)])
        assert result.exit_code == 1 and isinstance(result.exception, InterfaceMismatch), result.output
        assert len(result.exception.problems) == 6 - kinds["tower"]
        assert "but high (high_stacking 1.0.2) solves tower goals only" in result.exception.problems[0]


def test_shapes_with_a_trials_file_is_refused():
    result = runner.invoke(app, ["run", str(EXAMPLES / "grid_stack.toml"), "--trials",
                                 str(EXAMPLES / "demo_trials.toml"), "--shapes", "tower"])
    assert result.exit_code == 1 and isinstance(result.exception, ConfigError)
    assert "leave out --shapes" in str(result.exception)
