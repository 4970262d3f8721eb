"""Semver from interfaces: what makes a new version of an agent a breaking change.

`breaking_changes(old, new)` lists every way `new` could break a stack that was wired for `old`.
The registry refuses to publish such a version without a major-version bump (for 0.x versions,
cargo's rule: the minor number is the compatibility line, so 0.2 -> 0.3 may break).

What counts as breaking, and why:
- the level changes (a high-level agent cannot take a low-level slot);
- the embodiment changes: robot, joint names or order, DOF (the agent would drive another arm);
- the control rate or its mode changes, or its tolerance narrows (the stack's rates no longer fit);
- a declared goal kind is dropped (`goal_kinds`: a stack's episodes of that kind would be refused);
  declaring goal kinds where an older version declared none is not breaking (none meant unknown);
- an input port (observation or goal) is removed, or changes type, shape, dtype, unit, frame,
  joints or n, or accepts a narrower range than before (what fed it may now be refused);
- an input port is added, even one a user might call "optional": the policy's ONNX inputs are
  the concatenation of its ports, so the stack must wire the new port or the policy cannot run;
- the action port is renamed, changes any field, or may produce values outside its old range.
Descriptions, training facts, evaluations, the policy weights and widened input ranges are not.

Pure functions on manifests: no I/O.
"""
from __future__ import annotations

from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.ports import Port, port_differences
from agentpkg.manifests.semver import parse_version


def compatibility_line(version: str) -> tuple[int, ...]:
    """Versions on the same line must keep their interfaces: (major,) or, for 0.x, (0, minor)."""
    parsed = parse_version(version)
    return (0, parsed.minor) if parsed.major == 0 else (parsed.major,)


def breaking_changes(old, new) -> list[str]:
    """Every interface change from `old` to `new` that can break a stack wired for `old`: an agent's
    ports, rate and embodiment; a composite's exposed ports (the same rules), their rates and its robot."""
    if old.kind != new.kind:
        return [f"kind changed: {old.kind} -> {new.kind}"]
    changes = _agent_changes(old, new) if isinstance(new, AgentManifest) else _composite_changes(old, new)
    # recurrent states are the policy's own: nothing is wired to them
    old_ports = {p.name: p for p in old.ports if p.role != "state"}
    new_ports = {p.name: p for p in new.ports if p.role != "state"}
    old_out, new_out = _outputs(old), _outputs(new)
    for name, port in old_ports.items():
        if name not in new_ports:
            changes.append(f"{_what(old, port)} '{name}' was removed")
        elif (name in old_out) != (name in new_out):
            changes.append(f"exposed port '{name}' changed direction: {_what(old, port)} -> {_what(new, new_ports[name])}")
        else:
            changes += _port_changes(port, new_ports[name], old.version, new.version, output=name in old_out)
    for name, port in new_ports.items():
        if name not in old_ports and not (name in new_out and not isinstance(new, AgentManifest)):
            kind = _what(new, port)
            changes.append(f"{kind} '{name}' ({port.summary()}) was added: stacks wired for {old.version} "
                           "do not feed it")
    return changes


def _agent_changes(old: AgentManifest, new: AgentManifest) -> list[str]:
    changes = []
    if old.level != new.level:
        changes.append(f"level changed: {old.level} -> {new.level}")
    if (old.embodiment is None) != (new.embodiment is None):
        changes.append(f"embodiment changed: {_robot(old)} -> {_robot(new)}")
    elif old.embodiment is not None and new.embodiment is not None:
        o, n = old.embodiment, new.embodiment
        if o.robot != n.robot:
            changes.append(f"embodiment.robot changed: {o.robot} -> {n.robot}")
        if o.joints != n.joints:
            what = "order" if sorted(o.joints) == sorted(n.joints) else "names"
            changes.append(f"embodiment joint {what} changed: {o.joints} -> {n.joints}")
        elif o.dof != n.dof:
            changes.append(f"embodiment.dof changed: {o.dof} -> {n.dof}")
    if _environment(old) != _environment(new):
        changes.append(f"environment changed: {_environment(old)} -> {_environment(new)}")
    if old.rate.hz != new.rate.hz:
        changes.append(f"rate changed: {old.rate.hz:g} Hz -> {new.rate.hz:g} Hz")
    if old.rate.mode != new.rate.mode:
        changes.append(f"rate mode changed: {old.rate.mode} -> {new.rate.mode}")
    if new.rate.tolerance < old.rate.tolerance:
        changes.append(f"rate tolerance narrowed: {old.rate.tolerance:g} -> {new.rate.tolerance:g}")
    if old.goal_kinds is not None and new.goal_kinds is not None:
        dropped = [kind for kind in old.goal_kinds if kind not in new.goal_kinds]
        if dropped:
            changes.append(f"goal_kinds narrowed: {', '.join(dropped)} no longer solved "
                           f"({', '.join(old.goal_kinds)} -> {', '.join(new.goal_kinds)})")
    return changes


def _composite_changes(old, new) -> list[str]:
    """What an embedding stack relies on besides the exposed ports' types: the task, the robot, and each
    exposed port's direction and rate (an embedding stack's rate checks were made against them)."""
    changes = []
    if old.task != new.task:
        changes.append(f"task changed: {old.task} -> {new.task}")
    if old.robot != new.robot:
        changes.append(f"robot changed: {old.robot or 'none'} -> {new.robot or 'none'}")
    new_exposed = {e.name: e for e in new.exposes}
    for entry in old.exposes:
        newer = new_exposed.get(entry.name)
        if newer is not None and newer.rate_hz != entry.rate_hz:
            changes.append(f"exposed port '{entry.name}' rate changed: {_rate(entry.rate_hz)} -> "
                           f"{_rate(newer.rate_hz)}")
    return changes


def _rate(hz: float | None) -> str:
    return "event-driven" if hz is None else f"{hz:g} Hz"


def _outputs(manifest) -> set[str]:
    """The ports others read: an agent's action ports, a composite's exposed outputs."""
    if isinstance(manifest, AgentManifest):
        return {p.name for p in manifest.ports if p.role == "action"}
    return {e.name for e in manifest.exposes if e.direction == "out"}


def _what(manifest, port: Port) -> str:
    if isinstance(manifest, AgentManifest):
        return "action port" if port.role == "action" else f"{port.role} port"
    return "exposed output" if port.name in _outputs(manifest) else "exposed input"


def _port_changes(old: Port, new: Port, old_version: str, new_version: str, output: bool) -> list[str]:
    if old.role != new.role:
        return [f"port '{old.name}' changed role: {old.role} -> {new.role}"]
    old_name, new_name = f"{old.name}@{old_version}", f"{new.name}@{new_version}"
    if output:
        # consumers were built for the old output: the new output must fit where the old one went
        return port_differences(old, new, old_name, new_name)
    # producers were built to feed the old input: what fed the old port must fit the new one
    return port_differences(new, old, new_name, old_name)


def _environment(manifest: AgentManifest) -> str:
    env = manifest.environment
    return "none" if env is None else env.id

def _robot(manifest: AgentManifest) -> str:
    return manifest.embodiment.robot if manifest.embodiment else "none"
