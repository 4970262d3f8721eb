"""Resolving a stack's agents through the client, and the lock file that pins them.

`runtime lock stack.toml` resolves every agent requirement (embedded registry by default, or
`AGENTPKG_REGISTRY`), installs what is missing and writes `stack.lock` beside the stack: exact
versions, archive sha256 and signer (the trusted key id, or `unsigned`), plus the digest of the
stack text. `runtime run` and `check` use the lock when it is current (same stack text), install
exactly the locked versions, and refuse an archive whose digest differs from the lock. With
`--require-signed` every agent must be signed by a trusted key (checked at each install).

The lock also records the digest of the world's robot description (`[robots.NAME]`,
runtime/pins.py): `runtime lock` refuses a robot that changed since an agent was trained on it,
unless `--repin` accepts the change for this stack, which the lock then records.
"""
from __future__ import annotations

from pathlib import Path

import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import AgentpkgError, IntegrityError, RegistryUnavailable, StackError
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.manifests.stack import LockedAgent, LockedRobot, LockFile, StackFile
from agentpkg.manifests.toml_safe import load_toml_file
from agentpkg.runtime.nodes.agent_node import ResolvedAgent


def lock_path(stack_path: Path) -> Path:
    return Path(stack_path).with_suffix(".lock")


def read_lock(path: Path) -> LockFile | None:
    if not path.is_file():
        return None
    data, _ = load_toml_file(path, "lock file", StackError)
    return validate_or_raise(LockFile, data, str(path), "lock file", StackError)


def lock_is_current(lock: LockFile | None, stack: StackFile, text: str) -> bool:
    if lock is None or lock.stack_sha256 != sha256_hex(text.encode()):
        return False
    wanted = {name: spec.agent for name, spec in stack.agent_nodes().items()}
    return wanted == {name: entry.requirement for name, entry in lock.agents.items()}


def resolve_agents(stack: StackFile, text: str, stack_path: Path, *, use_lock: bool = True,
                   progress=None, problems: list[tuple[str, AgentpkgError]] | None = None,
                   registry: str | None = None, require_signed: bool = False) -> tuple[dict[str, ResolvedAgent], bool]:
    """Every agent node's installed agent; True as the second value when the lock was used.

    `require_signed` (or AGENTPKG_REQUIRE_SIGNED): an agent no trusted key signed is a problem.

    With `problems`, every node is tried: a node whose agent cannot be had is left out and
    `(node, error)` appended, so a stack with two missing agents names both.
    """
    lock = read_lock(lock_path(stack_path)) if use_lock else None
    locked = lock_is_current(lock, stack, text)
    agents = {}
    with open_registry(registry=registry) as opened:  # `registry`: from `--registry`, else the usual order
        for name, spec in stack.agent_nodes().items():
            try:
                requirement = f"{spec.requirement.name}@{lock.agents[name].version}" if locked else spec.agent
                # a node's package is an agent or a composite (runtime/composite/expand.py expands it)
                installed = opened.install(requirement, progress, require_signed=require_signed or None,
                                           kinds=("agent", "stack"))
                if locked and installed.sha256 != lock.agents[name].sha256:
                    raise IntegrityError(
                        f"{name}: {installed.name} {installed.version} has sha256 {installed.sha256[:12]}..., but "
                        f"{lock_path(stack_path)} pins {lock.agents[name].sha256[:12]}...",
                        hint="The registry holds different bytes than when the stack was locked. Check where "
                             "AGENTPKG_REGISTRY points; run `runtime lock` again only if you trust the new bytes.",
                    )
                agents[name] = ResolvedAgent(requirement=spec.agent, name=installed.name, version=installed.version,
                                             sha256=installed.sha256, path=Path(installed.path),
                                             signer=installed.signer, kind=installed.kind)
            except AgentpkgError as error:
                if problems is None or isinstance(error, RegistryUnavailable):  # no use asking again per node
                    raise
                problems.append((name, error))
    return agents, locked


def write_lock(stack_path: Path, text: str, agents: dict[str, ResolvedAgent],
               robots: dict[str, LockedRobot] | None = None) -> Path:
    lock = LockFile(stack_sha256=sha256_hex(text.encode()),
                    agents={n: LockedAgent(requirement=a.requirement, version=a.version, sha256=a.sha256,
                                           signer=a.signer, kind=a.kind) for n, a in agents.items()},
                    robots=robots or {})
    path = lock_path(stack_path)
    header = ("# Written by `runtime lock`: exact agent versions, archive digests and signers, and the digest of "
              "the robot description. Do not edit.\n")
    write_atomic(path, (header + tomli_w.dumps(lock.model_dump())).encode())
    return path


def lock_summary(agents: dict[str, ResolvedAgent]) -> dict[str, dict]:
    """The report's `lock` field: {agent name: {version, sha256}}."""
    return {a.name: {"version": a.version, "sha256": a.sha256} for a in agents.values()}
