"""The assistant example in PyBullet: a task sequencer drives the stacker composite
(examples/modules/{panda,ur5e}_stacker.toml, published as composites with the shipped reach agents)
through its exposed goal port, one `tower>table>back` sequence per robot; and the expansion keeps
every inner node's rate and trigger under its prefixed name. Swapping the robot swaps only the
composite (and the world's robot): the two assistant stacks differ in nothing else."""
from __future__ import annotations

from pathlib import Path

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.package_io.archive import read_archive
from agentpkg.runtime import session
from agentpkg.runtime.composite.pack import pack_stack
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.trials import parse_shapes, random_trials
from agentpkg.runtime.trials import episodes

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
STACKS = {"panda": EXAMPLES / "assistant_stack.toml", "ur5e": EXAMPLES / "assistant_ur5e_stack.toml"}


def _meaningful(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]


def test_the_two_assistants_differ_only_in_the_composite_and_the_robot():
    changed = [(a, b) for a, b in zip(_meaningful(STACKS["panda"]), _meaningful(STACKS["ur5e"])) if a != b]
    assert [a for a, _ in changed] == ['name = "assistant_stack"', changed[1][0], 'robot = "panda"',
                                       'agent = "panda_stacker@^1"']
    assert changed[1][0].startswith("description = ")


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_the_assistant_drives_the_stacker_composite_through_a_goal_sequence(robot):
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / f"low_reach_{robot}")
        packed = pack_stack(EXAMPLES / "modules" / f"{robot}_stacker.toml")
        registry.publish(packed)
    # reproducible, and nothing of this machine in it: the lock pins the robot description by digest only
    assert pack_stack(EXAMPLES / "modules" / f"{robot}_stacker.toml") == packed
    lock = read_archive(packed).files["stack.lock"].decode()
    assert f"[robots.{robot}]" in lock and str(ROOT) not in lock and "/" not in lock.split(f"[robots.{robot}]")[1]
    loaded = session.load(STACKS[robot])
    try:
        session.check(loaded)
        nodes = loaded.stack.nodes
        assert list(nodes) == ["sequencer", "stacker-perception", "stacker-high", "stacker-middle", "stacker-low"]
        assert (nodes["stacker-perception"].rate_hz, nodes["stacker-middle"].rate_hz, nodes["stacker-low"].rate_hz) \
            == (10.0, 40.0, 40.0)
        assert nodes["stacker-high"].trigger == "stacker-middle.step_done"
        assert loaded.agents["stacker-low"].name == f"low_reach_{robot}"
        assert loaded.lock[f"{robot}_stacker"]["kind"] == "stack"
        scheduler = Scheduler(loaded.built)
        for episode in episodes(random_trials(1, 3, parse_shapes("tower>table>back")), seed=3):
            result = scheduler.run_episode(episode)
            assert result.success, result.failure
            assert result.trial["shapes"] == "tower>table>tower" and result.high_steps >= 10
    finally:
        loaded.built.close()
