"""Property: no stack document, however broken, makes loading or checking raise anything but the
project's own errors (`AgentpkgError` and its subclasses: a clear refusal, never a traceback).

Documents start from a sound grid-world stack and take random mutations: sections removed, values
of the wrong type, unknown nodes, ports and keys, NaN / infinite / huge / negative rates, random
node specs and parameters. Each goes through the real TOML file, `session.load` and
`session.check` against a real embedded registry holding one agent. Grid and logic nodes only:
nothing here starts PyBullet (a pybullet world is built, which opens no simulator).
"""
from __future__ import annotations

import copy
import math

import pytest
import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.runtime import session
from tests.factory import write_high_agent

BASE = {
    "name": "grid_test",
    "world": {"kind": "grid", "physics_hz": 1.0},
    "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"}},
    "wires": [{"from": "world.occupancy", "to": "high.occupancy"}, {"from": "high.action", "to": "world.action"}],
}
NAMES = st.sampled_from(["world", "high", "middle", "low", "perception", "planner", "x", "wrold", "hihg", "", "a.b",
                         "occupancy", "action", "step_done", "ocupancy", "joint_velocity_targets"])
RATES = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e308, 1e-308, 7.0, 240.0, 1.0, 2**63 - 1, -(2**63)])
SCALARS = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=12), RATES, NAMES)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8) | NAMES, inner, max_size=4)),
                      max_leaves=12)
NODE_PORT = st.builds(lambda n, p: f"{n}.{p}", NAMES, NAMES) | NAMES
NODE_SPECS = st.fixed_dictionaries({}, optional={
    "agent": st.sampled_from(["high_test@^1", "high_test@^2", "high_tset@^1", "Bad Name@1", "x@^^1", "high_test"]) | VALUES,
    "logic": st.sampled_from(["planner", "ik", "perception", "stacking_middle", "planer"]) | VALUES,
    "rate_hz": RATES | VALUES,
    "trigger": NODE_PORT | VALUES,
    "params": st.dictionaries(NAMES | st.sampled_from(["gain", "max_steps", "allow_air_release", "reach_tolerance_m"]),
                              VALUES, max_size=3) | VALUES,
    "host": VALUES,
    "endpoint": VALUES,
})
# well-formed but possibly wrong: these pass the stack file's validation and reach the later stages
IDENTS = st.sampled_from(["world", "high", "extra", "low", "occupancy", "action", "step_done", "ocupancy", "target",
                          "tcp_position", "joint_velocity_targets", "gripper"])
GOOD_PORT = st.builds(lambda n, p: f"{n}.{p}", IDENTS, IDENTS)
GOOD_RATES = st.sampled_from([1.0, 2.0, 0.5, 7.0, 240.0, 0.25])
GOOD_SPECS = st.one_of(
    st.fixed_dictionaries({"logic": st.sampled_from(["planner", "ik", "perception", "stacking_middle", "planer"]),
                           "rate_hz": GOOD_RATES},
                          optional={"params": st.dictionaries(st.sampled_from(["allow_air_release", "gain", "max_steps",
                                                                               "reach_tolerance_m", "bogus"]),
                                                              st.sampled_from([True, 1, 0.5, "x", -1]), max_size=2)}),
    st.fixed_dictionaries({"agent": st.sampled_from(["high_test@^1", "high_test@^2", "high_tset@^1", "other@^1"]),
                           "trigger": GOOD_PORT}),
    st.fixed_dictionaries({"agent": st.sampled_from(["high_test@^1", "missing_one@^1"]), "rate_hz": GOOD_RATES}),
)
SECTIONS = ("name", "description", "world", "workspace", "nodes", "wires", "episode")


@st.composite
def mutation(draw):
    """One change to a stack document, applied in place."""
    kind = draw(st.sampled_from(["drop", "replace", "world", "node", "wire", "rate", "unknown_key", "node_field",
                                 "good_node", "good_node", "good_wire", "good_wire", "good_rate", "good_world"]))
    if kind == "good_node":
        name, spec = draw(st.sampled_from(["extra", "low", "high", "second"])), draw(GOOD_SPECS)
        return lambda d: d["nodes"].__setitem__(name, spec) if isinstance(d.get("nodes"), dict) else None
    if kind == "good_wire":
        wire = {"from": draw(GOOD_PORT), "to": draw(GOOD_PORT)}
        return lambda d: d["wires"].append(wire) if isinstance(d.get("wires"), list) else None
    if kind == "good_rate":
        value = draw(GOOD_RATES)
        return lambda d: d["world"].__setitem__("physics_hz", value) if isinstance(d.get("world"), dict) else None
    if kind == "good_world":
        world = draw(st.sampled_from([{"kind": "grid", "physics_hz": 2.0}, {"kind": "pybullet", "robot": "panda"},
                                      {"kind": "pybullet", "robot": "ur5e", "physics_hz": 240.0},
                                      {"kind": "pybullet", "robot": "pandaa"}, {"kind": "grid", "robot": "panda"}]))
        return lambda d: d.__setitem__("world", dict(world))
    if kind == "drop":
        key = draw(st.sampled_from(SECTIONS + ("world.kind", "world.physics_hz")))
        return lambda d: (d.get("world", {}).pop(key.split(".")[1], None) if isinstance(d.get("world"), dict)
                          else None) if "." in key else d.pop(key, None)
    if kind == "replace":
        key, value = draw(st.sampled_from(SECTIONS)), draw(VALUES)
        return lambda d: d.__setitem__(key, value)
    if kind == "world":
        field = draw(st.sampled_from(["kind", "robot", "physics_hz", "sensor_hz", "params", "color"]))
        value = draw(st.sampled_from(["grid", "pybullet", "gird", "panda", "ur5e", "pandaa"]) | RATES | VALUES)
        return lambda d: d["world"].__setitem__(field, value) if isinstance(d.get("world"), dict) else None
    if kind == "node":
        name, spec = draw(NAMES), draw(NODE_SPECS)
        return lambda d: d["nodes"].__setitem__(name, spec) if isinstance(d.get("nodes"), dict) else None
    if kind == "node_field":
        field, value = draw(st.sampled_from(["agent", "logic", "rate_hz", "trigger", "params", "rate"])), draw(VALUES)
        return lambda d: d["nodes"]["high"].__setitem__(field, value) \
            if isinstance(d.get("nodes"), dict) and isinstance(d["nodes"].get("high"), dict) else None
    if kind == "wire":
        wire = draw(st.fixed_dictionaries({}, optional={"from": NODE_PORT | VALUES, "to": NODE_PORT | VALUES,
                                                        "via": VALUES}))
        return lambda d: d["wires"].append(wire) if isinstance(d.get("wires"), list) else None
    if kind == "rate":
        value = draw(RATES)
        return lambda d: d["nodes"]["high"].__setitem__("rate_hz", value) \
            if isinstance(d.get("nodes"), dict) and isinstance(d["nodes"].get("high"), dict) else None
    key, value = draw(st.text(min_size=1, max_size=10)), draw(VALUES)
    return lambda d: d.__setitem__(key, value)


@st.composite
def stack_documents(draw):
    data = copy.deepcopy(BASE)
    for change in draw(st.lists(mutation(), min_size=1, max_size=4)):
        change(data)
    return data


@pytest.fixture
def registry_with_agent(tmp_path):
    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
    return tmp_path


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                    HealthCheck.too_slow])
@given(data=stack_documents())
def test_loading_and_checking_any_stack_document_raises_only_project_errors(registry_with_agent, data):
    path = registry_with_agent / "stack.toml"
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        event("not TOML")
        return  # not expressible as TOML (tomli_w refuses it), so no stack file can hold it
    path.write_text(text)
    try:
        loaded = session.load(path)
        try:
            session.check(loaded)
        finally:
            loaded.built.close()
        event("loads and checks")
    except AgentpkgError as error:
        event(f"refused: {type(error).__name__}")
        assert str(error).strip(), "a refusal must say what is wrong"
