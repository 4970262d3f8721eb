"""`runtime check`: every check a stack must pass before anything moves, as small named functions.

Each check takes the built stack and returns a list of `Problem`s (manifests/problems.py: the
node, port and field in `where`, what differs in the message); `check_all` collects them all, like
Gymnasium's env_checker, so a user sees every problem at once.
"""
from __future__ import annotations

import math
from collections import defaultdict

from agentpkg.client.package import verify_path
from agentpkg.manifests.errors import AgentpkgError, did_you_mean
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files, packs_to
from agentpkg.manifests.ports import port_differences
from agentpkg.manifests.problems import Problem, Where
from agentpkg.runtime.graph import BuiltStack


def _port(built: BuiltStack, node: str, port: str, direction: str) -> tuple[object, str | None]:
    """(the port, None), (None, what is wrong), or (None, None) for a node that was not built: its
    own problem (bad spec, missing agent, bad parameters) is already reported, and is the cause."""
    found = built.all_nodes().get(node)
    if found is None:
        return None, None
    ports = getattr(found, direction)
    if port in ports:
        return ports[port], None
    kind = "output" if direction == "outputs" else "input"
    return None, (f"{node} has no {kind} port '{port}'{did_you_mean(port, ports)} "
                  f"({kind}s: {', '.join(ports) or 'none'})")


def check_wiring(built: BuiltStack) -> list[Problem]:
    """Every wire joins an existing output to an existing input; every input is wired exactly once."""
    problems: list[Problem] = []
    sources = defaultdict(list)
    for i, wire in enumerate(built.stack.wires):
        (sn, sp), (dn, dp) = wire.src, wire.dst
        for (node, port, direction) in ((sn, sp, "outputs"), (dn, dp, "inputs")):
            _, problem = _port(built, node, port, direction)
            if problem:
                problems.append(Problem(Where(node=node, port=port, field=("wires", i),
                                              label=f"wires[{i}] ({wire.from_} -> {wire.to})"), problem))
        sources[(dn, dp)].append(wire.from_)
    for name, node in built.all_nodes().items():
        for port in node.inputs:
            wired = sources.get((name, port), [])
            if not wired:
                problems.append(Problem(Where(node=name, port=port),
                                        f"{name}.{port} ({node.inputs[port].summary()}) is not wired: add a "
                                        f"wire to = \"{name}.{port}\""))
            elif len(wired) > 1:
                problems.append(Problem(Where(node=name, port=port),
                                        f"{name}.{port} is wired {len(wired)} times (from {', '.join(wired)}); "
                                        "an input takes exactly one wire"))
    return problems


def check_port_types(built: BuiltStack) -> list[Problem]:
    """Wired ports agree in type, shape, dtype, unit, frame, range, joint names and order."""
    problems = []
    for i, wire in enumerate(built.stack.wires):
        src, _ = _port(built, *wire.src, "outputs")
        dst, _ = _port(built, *wire.dst, "inputs")
        if src is not None and dst is not None:
            where = Where(node=wire.dst[0], port=wire.dst[1], field=("wires", i))
            problems += [Problem(where, line) for line in port_differences(dst, src, wire.to, wire.from_)]
    return problems


def check_embodiment(built: BuiltStack) -> list[Problem]:
    """An agent bound to a robot drives only that robot, with the same joints in the same order;
    an agent for a Gymnasium environment ([environment], no [embodiment]) drives none."""
    problems: list[Problem] = []
    if built.world is None:
        return problems  # the world could not be built (an unknown robot, say): that is reported instead
    robot = built.stack.world.robot
    model = getattr(built.world, "model", None)  # the world's RobotModel: a stack may name the robot by file
    if model is not None:
        robot = model.name
    for name, agent in built.agents.items():
        body = agent.manifest.embodiment
        env = agent.manifest.environment
        if body is None and env is not None and agent.manifest.level == "low":
            problems.append(Problem(Where(node=name), f"{name} ({agent.name} {agent.version}) is an agent for the "
                                    f"environment {env.id}, not for a robot: it cannot be a robot's low level; run it "
                                    f"in its environment (agentpkg eval {agent.name} --env {env.id}) or use a "
                                    "low-level agent built for the robot"))
            continue
        if body is None:
            continue
        if robot is None:
            problems.append(Problem(Where(node=name), f"{name} ({agent.name} {agent.version}) drives a "
                                    f"{body.robot}, but the world '{built.stack.world.kind}' has no robot"))
        elif body.robot != robot:
            joints = next((p.joints for p in built.world.inputs.values() if p.joints), None)
            theirs = f" ({len(joints)} joints: {', '.join(joints)})" if joints else ""
            problems.append(Problem(Where(node=name),
                f"{name} ({agent.name} {agent.version}) is bound to {body.robot} ({body.dof} joints: "
                f"{', '.join(body.joints)}), but the world's robot is {robot}{theirs}: use a low-level agent "
                f"built for {robot}"))
        elif model is not None and list(body.joints) != list(model.arm_joints):
            problems.append(Problem(Where(node=name),
                f"{name} ({agent.name} {agent.version}) is bound to {body.robot} with {body.dof} joints "
                f"({', '.join(body.joints)}), but the robot file {model.source} describes {model.dof} "
                f"({', '.join(model.arm_joints)}): retrain the agent for this description or use the one it was "
                "trained for"))
    return problems


def check_rates(built: BuiltStack) -> list[Problem]:
    """Node rates match their agents' trained rates; the physics rate is a whole multiple of each."""
    problems = []
    physics = built.stack.world.physics_hz
    for name, spec in built.stack.nodes.items():
        def report(message: str, field: str = "rate_hz") -> None:
            problems.append(Problem(Where(node=name, field=("nodes", name, field), label=name), message))
        agent = built.agents.get(name)
        if agent is not None:
            rate = agent.manifest.rate
            if rate.mode == "periodic":
                if spec.rate_hz is None:
                    report(f"{agent.name} runs periodically at {rate.hz:g} Hz; set rate_hz")
                elif not rate.accepts(spec.rate_hz):
                    report(
                        f"rate_hz = {spec.rate_hz:g} but {agent.name} {agent.version} was trained at "
                        f"{rate.hz:g} Hz (± {rate.tolerance:.0%}): set rate_hz = {rate.hz:g}")
            elif spec.trigger is None:
                report(f"{agent.name} is event-driven; set trigger = \"node.port\"", "trigger")
        if spec.rate_hz is not None:
            ratio = physics / spec.rate_hz  # inf for a rate like 1e-308, which is > 0 and so passes the file
            if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                report(f"rate_hz = {spec.rate_hz:g} does not divide the physics rate "
                       f"{physics:g} Hz (physics / rate = {ratio:.3g}, must be a whole number)")
    return problems


def check_triggers(built: BuiltStack) -> list[Problem]:
    problems = []
    for name, spec in built.stack.nodes.items():
        if spec.trigger:
            node, _, port = spec.trigger.partition(".")
            found, problem = _port(built, node, port, "outputs")
            where = Where(node=name, field=("nodes", name, "trigger"), label=f"nodes.{name}.trigger")
            if problem:
                problems.append(Problem(where, problem))
            elif found is not None and found.type != "flag":
                problems.append(Problem(where, f"{spec.trigger} is a {found.type}, not a flag"))
    return problems


def check_archives(built: BuiltStack) -> list[Problem]:
    """Installed agents still pass verify (ONNX graph vs. manifest) and match their archive digest.

    Archives are reproducible, so packing the installed files again must give the locked sha256:
    any file changed on disk since the install changes it.
    """
    problems = []
    for name, agent in built.agents.items():
        where = Where(node=name, file=str(agent.path), label=f"{name} ({agent.name} {agent.version} at {agent.path})")
        try:
            package, _ = verify_path(agent.path)
        except AgentpkgError as error:
            # each verify problem in its own line, at this agent's node
            problems += [Problem(where, f"{error.message} {p}") for p in error.problems] or \
                [Problem(where, error.message)]
            continue
        if not packs_to(package.files, agent.sha256):  # (also as packed before gzip level 6)
            digest = sha256_hex(pack_files(package.files))
            problems.append(Problem(where, "installed files do not match "
                            f"the archive sha256 {agent.sha256[:12]}... (they give {digest[:12]}...): they were "
                            f"changed after install; reinstall with `agentpkg install {agent.name}@{agent.version}`"))
    return problems


CHECKS = [check_wiring, check_port_types, check_embodiment, check_rates, check_triggers, check_archives]


def check_all(built: BuiltStack) -> list[Problem]:
    return [problem for check in CHECKS for problem in check(built)]
