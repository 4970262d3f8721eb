"""Composite packages end to end, with the real CLI, registry, store and runtime: publish a stack
file as a package, install it with every agent it pins (online and offline), its tree, yanked and
missing dependencies, semver of exposed ports, expansion inside an embedding stack, the boundary's
checks, cycles, and what uninstall keeps."""
from __future__ import annotations

import json
import shutil

import pytest

from agentpkg.client import store
from agentpkg.client.registry import open_registry
from agentpkg.client.settings import get_settings
from agentpkg.manifests.composite import parse_composite
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.runtime import session
from tests.composites import GRID_SKILL, OUTER, agentpkg, nesting, publish_stack, skill, write_stack
from tests.hostile import refused


def _published_skill(tmp_path, data=GRID_SKILL):
    result = publish_stack(tmp_path, data)
    assert result.exit_code == 0, result.output
    return result


def _fresh_store():
    settings = get_settings()
    shutil.rmtree(settings.store_dir, ignore_errors=True)
    return settings


def _archive_files(sha256: str) -> dict[str, bytes]:
    from agentpkg.manifests.package_io.archive import read_archive

    return dict(read_archive((get_settings().cache_dir / sha256).read_bytes()).files)


def test_publish_then_install_brings_the_composite_and_every_agent_it_pins(published_high, tmp_path):
    published = _published_skill(tmp_path)
    assert "published grid_skill 1.0.0" in published.output
    _fresh_store()
    result = agentpkg("install", "grid_skill")
    assert result.exit_code == 0, result.output
    assert "installed grid_skill 1.0.0 (stack)" in result.output
    assert "with 1 pinned packages (1 added, 0 already installed)" in result.output
    assert "+ high_test 1.0.0  for grid_skill 1.0.0 (node high)" in result.output
    installed = {(a.name, a.version, a.kind) for a in store.list_installed()}
    assert installed == {("grid_skill", "1.0.0", "stack"), ("high_test", "1.0.0", "agent")}
    # the manifest pins exactly what the lock pins, and the exposed ports carry the agent's full types
    with open_registry() as registry:
        agent = registry.resolve("high_test@1.0.0")
        composite, digest, _ = registry.info("grid_skill")
    files = _archive_files(digest)
    assert sorted(files) == ["composite.toml", "stack.lock", "stack.toml"]
    manifest = parse_composite(files["composite.toml"].decode())
    assert manifest == composite and manifest.kind == "stack"
    [dependency] = manifest.dependencies
    assert (dependency.node, dependency.name, dependency.requirement, dependency.version, dependency.sha256) == \
        ("high", "high_test", "high_test@^1", "1.0.0", agent.sha256)
    assert 'version = "1.0.0"' in files["stack.lock"].decode() and agent.sha256 in files["stack.lock"].decode()
    ports = {p.name: p for p in manifest.ports}
    assert ports["occupancy"].type == "occupancy_grid" and ports["occupancy"].shape == [3, 3, 3, 3]
    assert [(e.name, e.direction, e.inner, e.trigger) for e in manifest.exposes] == \
        [("occupancy", "in", ["high.occupancy"], "world.step_done"), ("action", "out", ["high.action"],
                                                                       "world.step_done")]
    tree = agentpkg("tree", "grid_skill")
    assert tree.exit_code == 0 and "grid_skill 1.0.0 (stack)" in tree.output
    assert "└── high_test 1.0.0" in tree.output and "for node high" in tree.output
    info = json.loads(agentpkg("info", "grid_skill", "--json").output)
    assert info["manifest"]["kind"] == "stack" and info["tree"]["dependencies"][0]["name"] == "high_test"
    assert agentpkg("tree", "grid_skill", "--installed").output == tree.output
    hits = json.loads(agentpkg("search", "--kind", "stack", "--json").output)
    assert [h["name"] for h in hits] == ["grid_skill"]


def test_install_offline_comes_from_the_cache_and_a_missing_pin_installs_nothing(published_high, tmp_path,
                                                                                  monkeypatch):
    _published_skill(tmp_path)
    assert agentpkg("install", "grid_skill").exit_code == 0
    settings = _fresh_store()
    offline = agentpkg("install", "grid_skill", "--offline")
    assert offline.exit_code == 0, offline.output
    assert {a.name for a in store.list_installed()} == {"grid_skill", "high_test"}
    # the agent's archive is gone from the cache: the composite is not left installed without it
    with open_registry() as registry:
        agent = registry.resolve("high_test@1.0.0")
    (settings.cache_dir / agent.sha256).unlink()
    _fresh_store()
    refused_install = agentpkg("install", "grid_skill", "--offline")
    assert refused_install.exit_code != 0
    assert "high_test 1.0.0, needed by grid_skill 1.0.0 (node high)" in refused_install.output
    assert "Traceback" not in refused_install.output
    assert store.list_installed() == []


def test_a_yanked_pin_installs_with_a_warning_naming_who_needs_it_and_no_new_composite_pins_it(published_high,
                                                                                              tmp_path):
    _published_skill(tmp_path)
    with open_registry() as registry:
        registry.yank("high_test", "1.0.0", reason="a bad policy")
    _fresh_store()
    result = agentpkg("install", "grid_skill")
    assert result.exit_code == 0, result.output
    assert "high_test 1.0.0, needed by grid_skill 1.0.0 (node high), is yanked: a bad policy" in result.output
    # publishing a composite over a yanked version is refused, naming it (the check resolves ^1 first:
    # nothing unyanked matches, so the stack's own check refuses it)
    again = publish_stack(tmp_path, skill(version="1.0.1"))
    assert again.exit_code != 0 and "high_test" in again.output and "Traceback" not in again.output


def test_an_exposed_port_change_is_breaking_without_a_major_version(published_high, tmp_path):
    _published_skill(tmp_path)
    renamed = skill(version="1.1.0", expose=[{"name": "occupancy", "to": ["high.occupancy"]},
                                             {"name": "choice", "from": "high.action"}])
    result = publish_stack(tmp_path, renamed)
    assert result.exit_code != 0
    assert "grid_skill 1.1.0 changes the interface of 1.0.0 incompatibly" in result.output
    assert "exposed output 'action' was removed" in result.output
    assert "Publish it as 2.0.0" in result.output
    renamed["package"]["version"] = "2.0.0"
    assert publish_stack(tmp_path, renamed).exit_code == 0
    # a new output breaks no embedding stack; a new input does (nothing feeds it)
    more_out = skill(version="2.1.0", expose=[*renamed["expose"], {"name": "also", "from": "high.action"}])
    assert publish_stack(tmp_path, more_out).exit_code == 0
    twice = skill(version="2.2.0", expose=[*more_out["expose"], {"name": "again", "to": ["high.occupancy"]}])
    result = publish_stack(tmp_path, twice)
    assert result.exit_code != 0 and "high.occupancy is fed by the exposed input 'occupancy' already" in result.output
    from agentpkg.manifests.compat import breaking_changes

    with open_registry() as registry:
        published, _, _ = registry.info("grid_skill@2.1.0")
    extra = published.ports[0].model_copy(update={"name": "extra"})
    entry = published.exposes[0].model_copy(update={"name": "extra"})
    newer = published.model_copy(update={"version": "2.2.0", "ports": [*published.ports, extra],
                                          "exposes": [*published.exposes, entry]})
    assert any("exposed input 'extra'" in c and "was added" in c for c in breaking_changes(published, newer))


def test_expansion_prefixes_names_pins_agents_and_takes_the_composites_wires(published_high, tmp_path):
    _published_skill(tmp_path)
    loaded = session.load(write_stack(tmp_path / "outer.toml", OUTER))
    try:
        session.check(loaded)
        assert list(loaded.stack.nodes) == ["skill-high"]
        assert loaded.stack.nodes["skill-high"].trigger == "world.step_done"  # the embedding stack's world
        assert [(w.from_, w.to) for w in loaded.stack.wires] == [("world.occupancy", "skill-high.occupancy"),
                                                                 ("skill-high.action", "world.action")]
        assert loaded.agents["skill-high"].name == "high_test" and loaded.top_agents["skill"].kind == "stack"
    finally:
        loaded.built.close()
    # a composite of a composite: names prefixed at each level
    assert publish_stack(tmp_path, nesting("wrapped", "grid_skill")).exit_code == 0
    outer = {**OUTER, "nodes": {"outer": {"agent": "wrapped@^1"}},
             "wires": [{"from": "world.occupancy", "to": "outer.occupancy"},
                       {"from": "outer.action", "to": "world.action"}]}
    loaded = session.load(write_stack(tmp_path / "twice.toml", outer))
    try:
        assert list(loaded.stack.nodes) == ["outer-inner-high"]
        assert set(loaded.expanded.composites) == {"outer", "outer-inner"}
    finally:
        loaded.built.close()
    # installing the outer composite brings the inner one and its agent, each for the node that needs it
    _fresh_store()
    installed = agentpkg("install", "wrapped")
    assert installed.exit_code == 0, installed.output
    assert "+ grid_skill 1.0.0 (stack)  for wrapped 1.0.0 (node inner)" in installed.output
    assert "+ high_test 1.0.0  for grid_skill 1.0.0 (node high)" in installed.output
    assert {a.name for a in store.list_installed()} == {"wrapped", "grid_skill", "high_test"}


def test_runtime_lock_pins_the_composite_and_run_uses_it(published_high, tmp_path):
    from agentpkg.runtime.cli.app import _register as register_runtime
    from agentpkg.runtime.cli.app import app as runtime_app
    from tests.composites import runner

    register_runtime()
    _published_skill(tmp_path)
    path = write_stack(tmp_path / "outer.toml", OUTER)
    locked = runner.invoke(runtime_app, ["lock", str(path)])
    assert locked.exit_code == 0, locked.output
    lock = path.with_suffix(".lock").read_text()
    assert '[agents.skill]' in lock and 'kind = "stack"' in lock and 'requirement = "grid_skill@^1"' in lock
    ran = runner.invoke(runtime_app, ["run", str(path), "--episodes", "2", "--json"])
    assert ran.exit_code in (0, 1), ran.output  # the test agent is untrained: it runs, it need not succeed
    report = json.loads(ran.output[ran.output.index("{"):])
    assert len(report["episodes"]) == 2


def _refusal(tmp_path, name: str, data: dict) -> str:
    """What `runtime check` refuses the stack with (loading, then the checks of what was built)."""
    with pytest.raises(AgentpkgError) as caught:
        loaded = session.load(write_stack(tmp_path / f"{name}.toml", data))
        try:
            session.check(loaded)
        finally:
            loaded.built.close()
    return str(caught.value)


def test_a_wire_across_the_boundary_that_does_not_fit_is_refused_naming_both_sides(published_high, tmp_path):
    _published_skill(tmp_path)
    output_as_target = _refusal(tmp_path, "a", {**OUTER, "wires": [
        {"from": "world.occupancy", "to": "skill.occupancy"}, {"from": "world.step_done", "to": "skill.action"}]})
    assert "skill.action is an output grid_skill 1.0.0 exposes (the composite's side), so it cannot be this " \
           "wire's target (this stack's side)" in output_as_target
    unknown = _refusal(tmp_path, "b", {**OUTER, "wires": [
        {"from": "world.occupancy", "to": "skill.occupancy"}, {"from": "skill.actoin", "to": "world.action"}]})
    assert "grid_skill 1.0.0 (node skill) exposes no port 'actoin' (did you mean 'action'?)" in unknown
    assert "wires[1] (skill.actoin -> world.action)" in unknown
    unwired = _refusal(tmp_path, "c", {**OUTER, "wires": [{"from": "skill.action", "to": "world.action"}]})
    assert 'skill.occupancy (an input grid_skill exposes, feeding high.occupancy) is not wired: add a wire ' \
           'to = "skill.occupancy"' in unwired
    assert "skill-high.occupancy" not in unwired  # said once, at the boundary, not again inside
    mistyped = _refusal(tmp_path, "d", {**OUTER, "wires": [
        {"from": "world.step_done", "to": "skill.occupancy"}, {"from": "skill.action", "to": "world.action"}]})
    assert "wires[0] (world.step_done -> skill.occupancy): across the boundary of skill (grid_skill 1.0.0, " \
           "inside: high.occupancy)" in mistyped
    timed = _refusal(tmp_path, "e", {**OUTER, "nodes": {"skill": {"agent": "grid_skill@^1", "rate_hz": 5.0}}})
    assert "grid_skill is a composite: its nodes keep the rates it gives them" in timed
    other_grid = _refusal(tmp_path, "f", {**OUTER, "workspace": {"pitch": 0.2}})
    assert "this stack's [workspace]" in other_grid and "differs from the one skill (grid_skill 1.0.0)" in other_grid


def test_a_composite_that_contains_itself_is_refused(published_high, tmp_path):
    _published_skill(tmp_path)
    assert publish_stack(tmp_path, nesting("loop_b", "grid_skill")).exit_code == 0
    cycle = nesting("grid_skill", "loop_b", version="2.0.0")
    result = publish_stack(tmp_path, cycle)
    assert result.exit_code != 0
    assert "grid_skill contains itself (grid_skill -> loop_b -> grid_skill)" in result.output
    assert "Traceback" not in result.output


def test_publish_refuses_a_boundary_an_embedding_stack_could_not_use(published_high, tmp_path):
    unexposed = skill(expose=[{"name": "occupancy", "to": ["high.occupancy"]}])
    result = publish_stack(tmp_path, unexposed)
    assert result.exit_code != 0
    assert "wires[1] (high.action -> world.action): crosses the boundary (the world is not part of a " \
           "composite), but high.action is not exposed" in result.output
    assert 'Add [[expose]] name = "action", from = "high.action".' in result.output
    wrong_way = skill(expose=[{"name": "occupancy", "to": ["high.occupancy"]},
                              {"name": "action", "to": ["high.action"]}])
    result = publish_stack(tmp_path, wrong_way)
    assert result.exit_code != 0 and "high.action is not an input port of its node" in result.output
    no_node = skill(expose=[{"name": "occupancy", "to": ["hihg.occupancy"]}, {"name": "action", "from": "high.action"}])
    result = publish_stack(tmp_path, no_node)
    assert result.exit_code != 0 and "no node named 'hihg' (did you mean 'high'?)" in result.output
    no_package = {key: value for key, value in GRID_SKILL.items() if key != "package"}
    result = agentpkg("publish", write_stack(tmp_path / "plain.toml", no_package))
    assert result.exit_code != 0 and "[[expose]] declares a composite's open ports" in result.output
    plain = {key: value for key, value in no_package.items() if key != "expose"}
    result = agentpkg("publish", write_stack(tmp_path / "plain2.toml", plain))
    assert result.exit_code != 0 and "a stack file is published as a composite when it declares itself one" \
        in result.output
    assert "Traceback" not in result.output


def test_uninstall_keeps_what_another_installed_composite_needs(published_high, tmp_path):
    _published_skill(tmp_path)
    assert publish_stack(tmp_path, skill("other_skill")).exit_code == 0
    assert agentpkg("install", "grid_skill", "other_skill").exit_code == 0
    refused_removal = agentpkg("uninstall", "high_test")
    assert refused_removal.exit_code != 0
    assert "high_test 1.0.0 is needed by the installed grid_skill 1.0.0, other_skill 1.0.0" in refused_removal.output
    removed = agentpkg("uninstall", "grid_skill", "--with-dependencies")
    assert removed.exit_code == 0, removed.output
    assert "removed grid_skill 1.0.0" in removed.output
    assert "kept high_test 1.0.0: still needed by other_skill 1.0.0" in removed.output
    removed = agentpkg("uninstall", "other_skill", "--with-dependencies")
    assert "removed other_skill 1.0.0" in removed.output and "removed high_test 1.0.0" in removed.output
    assert store.list_installed() == []
    assert "is not installed" in agentpkg("uninstall", "other_skill").output
    assert "is not an exact version" in agentpkg("uninstall", "x@^1").output


def test_a_composite_archive_that_does_not_hold_together_is_refused_by_the_registry(published_high, tmp_path):
    from agentpkg.manifests.errors import VerificationError
    from agentpkg.manifests.package_io.archive_stream import pack_files

    _published_skill(tmp_path)
    assert agentpkg("install", "grid_skill").exit_code == 0  # its archive, in the cache
    with open_registry() as registry:
        digest = registry.resolve("grid_skill", "stack").sha256
        files = _archive_files(digest)
        stack_text = files["stack.toml"].decode()
        cases = {
            "is not the stack file the manifest describes": {**files, "stack.toml": (stack_text + "\n").encode()},
            "files a stack package does not hold: policy.onnx": {**files, "policy.onnx": b"\x00"},
            "missing: stack.lock": {k: v for k, v in files.items() if k != "stack.lock"},
            "does not pin node high to high_test 1.0.0": {
                **files, "stack.lock": files["stack.lock"].replace(b'version = "1.0.0"', b'version = "1.0.9"')},
        }
        for message, tampered in cases.items():
            refused(lambda: registry.publish(pack_files(tampered)), VerificationError, message)


def test_a_nested_composite_runs_over_zenoh_as_it_runs_in_process(published_high, tmp_path):
    from agentpkg.runtime.cli.run import run_loaded
    from agentpkg.runtime.tasks.stacking.trials import random_trials

    _published_skill(tmp_path)
    path = write_stack(tmp_path / "outer.toml", OUTER)
    trials = random_trials(2, seed=4)
    inprocess = run_loaded(session.load(path), trials, seed=0, show_progress=False)
    zenoh = run_loaded(session.load(path), trials, seed=0, show_progress=False, transport="zenoh")
    fixed = ("trial", "success", "high_steps", "failure")
    assert [{k: e[k] for k in fixed} for e in zenoh["episodes"]] == [{k: e[k] for k in fixed}
                                                                   for e in inprocess["episodes"]]
    assert set(zenoh["transport"]["wires"]) == {"world.occupancy -> skill-high.occupancy",
                                                "skill-high.action -> world.action"}
    assert zenoh["lock"]["grid_skill"]["kind"] == "stack"


def test_a_composites_requirements_hold_for_its_agents_inside_an_embedding_stack(published_high, tmp_path):
    demanding = skill(requirements={"certified_min": {"success_rate": 0.9}})
    assert publish_stack(tmp_path, demanding).exit_code != 0  # high_test claims nothing certified: refused alone
    assert publish_stack(tmp_path, GRID_SKILL).exit_code == 0
    from agentpkg.manifests.stack import Requirements
    from agentpkg.runtime.composite.expand import merged_requirements

    ours = Requirements(certified_min={"success_rate": 0.5}, certified_max={"median_time_s": 10.0})
    theirs = Requirements(certified_min={"success_rate": 0.8, "within_5mm": 0.9}, robot_changes="warn")
    merged = merged_requirements(ours, theirs)
    assert merged.certified_min == {"success_rate": 0.8, "within_5mm": 0.9} and merged.certified_max == {"median_time_s": 10.0}
    assert merged.robot_changes == "refuse" and merged.wants_certificates
