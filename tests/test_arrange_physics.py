"""The arrange task in PyBullet: one episode per goal shape with each robot's shipped reach agent,
and the reuse claim (the arrange stacks lock the same reach agent and middle level as the tower's).

The high level is the shipped `high_arrange` agent when `agents/high_arrange/policy.onnx` exists,
otherwise the planner logic node in its place (same ports). Trials are the shortest of each shape
(5-10 grid actions) to keep these slow tests short; `runtime run --trials examples/arrange_trials.toml`
does longer ones.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.stack import load_stack
from agentpkg.runtime import session
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.trials import episodes

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
ARRANGE_SHIPPED = (ROOT / "agents" / "high_arrange" / "policy.onnx").is_file()
AGENT_LINE = 'agent = "high_arrange@^1"'
SHORTEST = {  # per shape, the shortest standard start's plan (planner.optimum_summary: min 10 / 5 / 5)
    "tower": Trial(cubes=((0, 0), (0, 1), (0, 2)), goal_cells=((0, 1, 0), (0, 1, 1), (0, 1, 2))),
    "column": Trial(cubes=((0, 0), (0, 1), (0, 2)), goal_cells=((0, 0, 0), (0, 0, 1), (0, 2, 0))),
    "table": Trial(cubes=((0, 0), (0, 1), (0, 2)), goal_cells=((0, 0, 0), (0, 1, 0), (1, 1, 0))),
}


@pytest.fixture
def shipped_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_panda", "low_reach_ur5e") + (("high_arrange",) if ARRANGE_SHIPPED else ()):
            registry.publish(ROOT / "agents" / name)


def arrange_stack(name: str, folder: Path) -> Path:
    """The example, or (until high_arrange ships) the example with the planner as its high level."""
    text = (EXAMPLES / f"{name}.toml").read_text()
    assert text.count(AGENT_LINE) == 1
    if not ARRANGE_SHIPPED:
        text = text.replace(AGENT_LINE, 'logic = "planner"')
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_physics_arrange_stack_fills_the_goal_cells_of_every_shape(shipped_agents, tmp_path, robot):
    loaded = session.load(arrange_stack(f"{robot}_arrange_stack", tmp_path))
    session.check(loaded)
    try:
        for episode in episodes(list(SHORTEST.values()), seed=0):
            result = Scheduler(loaded.built).run_episode(episode)
            assert result.success, (episode.trial.shape, result.failure)
            assert result.trial["shape"] == episode.trial.shape and result.high_steps >= 5
    finally:
        loaded.built.close()


def test_arrange_stacks_lock_the_same_reach_agent_and_middle_level_as_the_tower_stacks(shipped_agents, tmp_path):
    for robot in ("panda", "ur5e"):
        tower_path = tmp_path / f"{robot}_stack.toml"
        tower_path.write_text((EXAMPLES / f"{robot}_stack.toml").read_text())
        arrange_path = arrange_stack(f"{robot}_arrange_stack", tmp_path)
        tower, tower_text = load_stack(tower_path)
        arrange, arrange_text = load_stack(arrange_path)
        locked = {path: session.resolve_all(stack, text, path)
                  for path, stack, text in ((tower_path, tower, tower_text), (arrange_path, arrange, arrange_text))}
        low = [(a["low"].name, a["low"].version, a["low"].sha256) for a in locked.values()]
        assert low[0] == low[1] and low[0][0] == f"low_reach_{robot}"
        # everything but the high node is the same stack: middle, perception, world, workspace, wires
        assert {k: v for k, v in tower.nodes.items() if k != "high"} == {k: v for k, v in arrange.nodes.items()
                                                                        if k != "high"}
        assert (tower.world, tower.workspace, tower.wires) == (arrange.world, arrange.workspace, arrange.wires)
        assert tower.nodes["high"].agent == "high_stacking@^1"


def test_every_arrange_example_differs_from_its_tower_stack_only_in_the_high_node():
    for tower, arrange in [("grid_stack", "grid_arrange_stack"), ("panda_stack", "panda_arrange_stack"),
                           ("ur5e_stack", "ur5e_arrange_stack"), ("panda_ik_stack", "panda_arrange_ik_stack"),
                           ("ur5e_ik_stack", "ur5e_arrange_ik_stack")]:
        a, _ = load_stack(EXAMPLES / f"{tower}.toml")
        b, _ = load_stack(EXAMPLES / f"{arrange}.toml")
        assert b.name == arrange and b.nodes["high"].agent == "high_arrange@^1"
        assert a.model_dump(exclude={"name", "description", "nodes"}) == b.model_dump(exclude={"name", "description", "nodes"})
        assert {k: v for k, v in a.nodes.items() if k != "high"} == {k: v for k, v in b.nodes.items() if k != "high"}
        assert a.nodes["high"].model_dump(exclude={"agent"}) == b.nodes["high"].model_dump(exclude={"agent"})
