"""agentpkg's Python API: load a packaged agent and call it.

    import agentpkg
    agent = agentpkg.load("low_reach_ur5e@^1")      # from the configured registry (installed if needed)
    agent = agentpkg.load("./my_agent")             # or a folder / .agent archive, verified first
    action = agent.act({"goal": goal, ...})         # a batch works too: a leading axis on every port
    policy = agentpkg.as_gymnasium_policy(agent, env)   # obs -> action in the env's own format

This module is the public surface only: it re-exports from `agentpkg.client` and
`agentpkg.manifests`, where the code lives, each name imported when first used. See docs/python-api.md.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Each public name and the module it lives in, imported on first use (PEP 562): every module of the
# project is `agentpkg.<part>...`, so importing any of them imports this package first, and an eager
# import here would load the client, the registry and the exporters into every process.
_WHERE = {
    "Agent": "agentpkg.client.agent", "load": "agentpkg.client.agent",
    "EvalResult": "agentpkg.client.evaluate", "evaluate": "agentpkg.client.evaluate",
    "as_gymnasium_policy": "agentpkg.client.gym_policy",
    "AgentManifest": "agentpkg.manifests.manifest", "Port": "agentpkg.manifests.ports",
    **{name: "agentpkg.manifests.errors" for name in (
        "AgentpkgError", "ArchiveError", "IntegrityError", "InterfaceMismatch", "ManifestError", "NotFound",
        "VerificationError")},
}

__all__ = [
    "Agent", "AgentManifest", "AgentpkgError", "ArchiveError", "EvalResult", "IntegrityError", "InterfaceMismatch",
    "ManifestError", "NotFound", "Port", "VerificationError",
    "as_gymnasium_policy", "evaluate", "load",
]

if TYPE_CHECKING:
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


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'agentpkg' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value  # found once; later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
