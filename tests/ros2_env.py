"""A ROS 2 world of its own for each test: its own `ROS_DOMAIN_ID`, discovery on localhost only.

Every test that starts rclpy (in this process or in the processes it starts) takes the `ros_domain`
fixture: the test's environment gets a domain id no other test of this run uses and that a
concurrent run on the same host is unlikely to pick (a random start, then a step per test), and
`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, so DDS discovery never leaves the machine. Child
processes inherit both. Domain ids 1-100 keep Fast DDS's ports (7400 + 250 * id + ...) below the
ephemeral range on Linux.
"""
from __future__ import annotations

import itertools
import os
import random

import pytest

_FIRST = random.SystemRandom().randrange(100)
_NEXT = itertools.count()


def next_domain() -> int:
    """A domain id in 1..100, different for each call in this run (until 100 have been taken)."""
    return 1 + (_FIRST + next(_NEXT)) % 100


def ros_env(domain: int) -> dict[str, str]:
    return {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}


@pytest.fixture
def ros_domain(monkeypatch) -> int:
    """This test's ROS_DOMAIN_ID, set (with localhost-only discovery) in its environment."""
    domain = next_domain()
    for key, value in ros_env(domain).items():
        monkeypatch.setenv(key, value)
    return domain


def child_env(domain: int) -> dict[str, str]:
    """os.environ for a child process in `domain` (what `subprocess` is given as `env`)."""
    return {**os.environ, **ros_env(domain)}
