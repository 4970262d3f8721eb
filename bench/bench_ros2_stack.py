"""ROS 2 transport: a full-stack episode over ROS 2 against the same episode in process; start-up.

The same measurements as bench_zenoh's stack figures (`episodes_interleaved`,
`startup_interleaved`), with the coordinator on the ROS 2 bus: every node its own process and
ROS 2 node, in this run's own ROS_DOMAIN_ID with localhost-only discovery.
"""
from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

from bench.bench_zenoh import episodes_interleaved, startup_interleaved
from bench.common import Result, compare

ROOT = Path(__file__).resolve().parent.parent


def run() -> list[Result]:
    from agentpkg.client.registry import open_registry
    from agentpkg.runtime.trials import random_trials, trials_from_file

    os.environ.update({"ROS_DOMAIN_ID": str(random.SystemRandom().randrange(1, 101)),
                       "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    results = []
    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home  # a scratch registry for the shipped agents
        with open_registry() as registry:
            for agent in ("high_stacking", "low_reach_panda"):
                registry.publish(ROOT / "agents" / agent)
        demo = trials_from_file(ROOT / "examples" / "demo_trials.toml")
        for label, stack, trials, rounds in (
                ("grid stack episode", ROOT / "examples" / "grid_planner_stack.toml", random_trials(5, seed=0), 10),
                ("panda_ik_stack episode (5 processes)", ROOT / "examples" / "panda_ik_stack.toml", demo, 3),
                ("panda_stack episode (RL low level, 5 processes)", ROOT / "examples" / "panda_stack.toml", demo, 3)):
            ros2, local, agree = episodes_interleaved(stack, trials, rounds, bus="ros2")
            results.append(compare(f"{label}, ros2", ros2, local, "in-process", scale=1.0, unit="s",
                                   goal="<= 1.5x" if "panda" in label else "",
                                   note="same results" if agree else "RESULTS DIFFER"))
        subject, baseline = startup_interleaved(ROOT / "examples" / "panda_stack.toml", 3, bus="ros2")
        results.append(compare("panda_stack ready to run, ros2", subject, baseline,
                               "in-process load+check+scheduler", scale=1.0, unit="s",
                               note="prestarted launcher, 5 node processes, DDS discovery"))
    return results
