"""agentpkg's Python API: load a packaged agent and call it.

    import agentpkg
    agent = agentpkg.load("low_reach_ur5e@^1")      # from the configured registry (installed if needed)
    agent = agentpkg.load("./my_agent")             # or a folder / .agent archive, verified first
    action = agent.act({"goal": goal, ...})         # a batch works too: a leading axis on every port
    policy = agentpkg.as_gymnasium_policy(agent, env)   # obs -> action in the env's own format

This module is the public surface only: it re-exports from `client` and `manifests`, where the
code lives. See docs/python-api.md.
"""
from __future__ import annotations

from agentpkg.client.agent import Agent, load
from agentpkg.client.evaluate import EvalResult, evaluate
from agentpkg.client.gym_policy import as_gymnasium_policy
from agentpkg.manifests.errors import (
                              AgentpkgError,
                              ArchiveError,
                              IntegrityError,
                              InterfaceMismatch,
                              ManifestError,
                              NotFound,
                              VerificationError,
)
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.ports import Port

__all__ = [
    "Agent", "AgentManifest", "AgentpkgError", "ArchiveError", "EvalResult", "IntegrityError", "InterfaceMismatch",
    "ManifestError", "NotFound", "Port", "VerificationError",
    "as_gymnasium_policy", "evaluate", "load",
]
