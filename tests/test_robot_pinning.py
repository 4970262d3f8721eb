"""Robot descriptions pinned: the digest and canonical form (runtime/robots/pin.py), the shipped reach
agents carrying them, and `runtime check` / `runtime lock [--repin]` refusing, warning about or
accepting a description changed since an agent was trained on it (runtime/pins.py).

Real files, the real CLI (typer's CliRunner), real registries and the shipped UR5e agent's weights,
bound to a user robot "arm6" (a copy of the shipped UR5e: a shipped robot cannot be shadowed, so a
changed description is a user robot's)."""
from __future__ import annotations

import json
import os
import re
import shutil
import tomllib
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.agents.low_reach.manifest import DESCRIPTION_FILE, RECIPE_VERSION, rewrite_reach_manifest
from agentpkg.agents.low_reach.manifest import main as reach_manifest_main
from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.manifests.manifest import dump_manifest, load_manifest, parse_manifest
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import SHIPPED_DIR
from agentpkg.runtime.robots.pin import (
    HARMLESS,
    canonical_description,
    description_changes,
    description_digest,
    form_digest,
)

_register()
runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
UR5E = SHIPPED_DIR / "ur5e"
SHIPPED_AGENTS = {"ur5e": "low_reach_ur5e", "panda": "low_reach_panda", "xarm6": "low_reach_xarm6"}


def copy_ur5e(folder: Path, name: str = "arm6") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(UR5E / "ur5e_2f85.urdf", folder / "ur5e_2f85.urdf")
    data = tomllib.loads((UR5E / "robot.toml").read_text())
    data["name"] = name
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    return folder / "robot.toml"


def edit_urdf(folder: Path, old: str, new: str) -> None:
    path = folder / "ur5e_2f85.urdf"
    text = path.read_text()
    assert text.count(old) == 1, old
    path.write_text(text.replace(old, new))


WRIST_2_LIMIT = ('<parent link="wrist_1_link"/><child link="wrist_2_link"/>',
                 'lower="-6.283185307179586" upper="6.283185307179586" effort="28"')
ELBOW_ORIGIN = ('<origin xyz="-0.425 0 0" rpy="0 0 0"/>', '<origin xyz="-0.45 0 0" rpy="0 0 0"/>')


def narrow_wrist_2(folder: Path) -> None:
    """wrist_2_joint's upper limit 2pi -> 2.4 rad (the joint after wrist_1_link in the URDF)."""
    path = folder / "ur5e_2f85.urdf"
    text = path.read_text()
    start = text.index(WRIST_2_LIMIT[0])
    at = text.index(WRIST_2_LIMIT[1], start)
    path.write_text(text[:at] + 'lower="-6.283185307179586" upper="2.4" effort="28"' +
                    text[at + len(WRIST_2_LIMIT[1]):])


# ---- the digest and the canonical form ----------------------------------------------------------------
def test_digest_ignores_comments_whitespace_attribute_order_defaults_and_number_spelling(tmp_path):
    plain = copy_ur5e(tmp_path / "a")
    spelled = copy_ur5e(tmp_path / "b")
    text = (tmp_path / "b" / "ur5e_2f85.urdf").read_text()
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)  # no comments
    text = text.replace('<origin xyz="0 0 0.1625" rpy="0 0 0"/>', '<origin  rpy="0.0 -0 0"\n   xyz="0 0 1.625e-1" />')
    text = text.replace("  <link", "\t<link").replace('effort="150"', 'effort="150.000"')
    (tmp_path / "b" / "ur5e_2f85.urdf").write_text(text.replace("<robot ", "<!-- mine -->\n<robot ", 1))
    data = tomllib.loads(spelled.read_text())
    data["workspace"]["levels"] = 3  # the default, written out
    spelled.write_text("# a comment\n" + tomli_w.dumps(data))
    assert description_digest(plain) == description_digest(spelled) == description_digest(tmp_path / "b")
    assert description_digest(get_robot("ur5e")) == description_digest(UR5E / "robot.toml")
    narrow_wrist_2(tmp_path / "b")
    assert description_digest(spelled) != description_digest(plain)


def test_robot_check_prints_the_digest_agents_record():
    result = runner.invoke(app, ["robot", "check", "ur5e", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["description_sha256"] == description_digest(get_robot("ur5e"))
    result = runner.invoke(app, ["robot", "check", "ur5e"])
    digest = description_digest(get_robot("ur5e"))
    assert f"pinned as  description sha256 {digest[:16]}... (what agents trained on it record)" in result.output


def test_changes_name_the_joint_limit_the_link_origin_and_the_robot_file_field(tmp_path):
    copy_ur5e(tmp_path / "arm6")
    before = canonical_description(tmp_path / "arm6")
    narrow_wrist_2(tmp_path / "arm6")
    edit_urdf(tmp_path / "arm6", *ELBOW_ORIGIN)
    data = tomllib.loads((tmp_path / "arm6" / "robot.toml").read_text())
    data["arm"]["ready"][1] = -1.5
    data["notes"] = "changed"
    (tmp_path / "arm6" / "robot.toml").write_text(tomli_w.dumps(data))
    changes = description_changes(before, canonical_description(tmp_path / "arm6"))
    texts = [c.text() for c in changes]
    assert "robot.toml arm.ready[1] (shoulder_lift_joint) -1.5708 -> -1.5 rad" in texts
    assert "joint wrist_2_joint (wrist_1_link -> wrist_2_link) limit upper 6.28319 -> 2.4 rad" in texts
    assert "joint elbow_joint (upper_arm_link -> forearm_link) origin xyz [-0.425, 0, 0] -> [-0.45, 0, 0] m" in texts
    assert [c.harmless for c in changes if c.where == "robot.toml notes"] == [True]
    assert len(texts) == 4 and sum(c.harmless for c in changes) == 1


@pytest.mark.parametrize("robot", sorted(SHIPPED_AGENTS))
def test_shipped_reach_agents_pin_the_shipped_description_and_carry_its_form(robot, tmp_path):
    folder = ROOT / "agents" / SHIPPED_AGENTS[robot]
    manifest = load_manifest(folder / "agent.toml")
    body = manifest.embodiment
    assert body.description_sha256 == description_digest(get_robot(robot))
    assert body.description_file == DESCRIPTION_FILE and DESCRIPTION_FILE in manifest.files
    form = json.loads((folder / DESCRIPTION_FILE).read_text())
    assert form_digest(form) == body.description_sha256 and form == canonical_description(get_robot(robot))
    # the shipped pin is what the recipe's writer gives: regenerating it changes neither the embodiment nor the form
    copy = tmp_path / folder.name
    shutil.copytree(folder, copy, ignore=shutil.ignore_patterns("__pycache__"))
    reach_manifest_main([str(copy), "--robot", robot, "--version", manifest.version])  # as docs/robots.md runs it
    again = load_manifest(copy / "agent.toml")
    assert (again.embodiment, again.files, again.version) == (body, manifest.files, manifest.version)
    assert (copy / DESCRIPTION_FILE).read_bytes() == (folder / DESCRIPTION_FILE).read_bytes()
    assert manifest.version == (RECIPE_VERSION if robot != "xarm6" else "1.0.1")


def test_a_manifest_names_its_description_file_in_files_and_with_the_digest():
    text = (ROOT / "agents" / "low_reach_ur5e" / "agent.toml").read_text()
    with pytest.raises(ManifestError) as caught:
        parse_manifest(text.replace('    "robot_description.json",\n', ""))
    assert "embodiment.description_file: 'robot_description.json' is not in files: list it there so that it is " \
           "packed" in str(caught.value)
    with pytest.raises(ManifestError) as caught:
        parse_manifest(re.sub(r'description_sha256 = "[0-9a-f]+"\n', "", text))
    assert "embodiment: description_sha256 and description_file go together" in str(caught.value)
    with pytest.raises(ManifestError) as caught:
        parse_manifest(re.sub(r'description_sha256 = "[0-9a-f]+"', 'description_sha256 = "abc"', text))
    assert "not a sha256 digest (64 lowercase hex digits)" in str(caught.value)


# ---- runtime check and runtime lock ----------------------------------------------------------------------
@pytest.fixture
def arm6(tmp_path):
    """The user robot arm6 (the UR5e copied), low_reach_arm6 1.1.1 (the UR5e agent's weights, its manifest
    written by the reach recipe's writer for arm6) and high_stacking published; the UR5e stack on arm6."""
    robot_dir = Path(os.environ["AGENTPKG_HOME"]) / "robots" / "arm6"
    copy_ur5e(robot_dir)
    agent = tmp_path / "low_reach_arm6"
    shutil.copytree(ROOT / "agents" / "low_reach_ur5e", agent, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    rewrite_reach_manifest(agent, get_robot("arm6"), RECIPE_VERSION)
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
        registry.publish(agent)
    text = (EXAMPLES / "ur5e_stack.toml").read_text()
    stack = tmp_path / "arm6_stack.toml"
    stack.write_text(text.replace('robot = "ur5e"', 'robot = "arm6"').replace("low_reach_ur5e@^1", "low_reach_arm6@^1"))
    return robot_dir, stack, agent


class Said:
    """A CLI call's exit status and everything it said: its output and the error `run_app` would print."""

    def __init__(self, args: list[str]):
        result = runner.invoke(app, args)
        error = result.exception if isinstance(result.exception, AgentpkgError) else None
        if result.exception is not None and error is None:
            raise result.exception
        self.exit_code = 1 if error is not None else result.exit_code
        self.output = " ".join((result.output + (str(error) if error is not None else "")).split())


def cli(*args: str) -> Said:
    return Said(list(args))


def test_check_refuses_a_robot_changed_since_training_naming_what_changed(arm6):
    robot_dir, stack, _ = arm6
    result = cli("check", str(stack))
    assert result.exit_code == 0, result.output
    narrow_wrist_2(robot_dir)
    edit_urdf(robot_dir, *ELBOW_ORIGIN)
    result = cli("check", str(stack))
    assert result.exit_code == 1
    text = result.output
    assert (f"low: robot arm6 changed since low_reach_arm6 {RECIPE_VERSION} was trained: joint elbow_joint "
            "(upper_arm_link -> forearm_link) origin xyz [-0.425, 0, 0] -> [-0.45, 0, 0] m; joint wrist_2_joint "
            "(wrist_1_link -> wrist_2_link) limit upper 6.28319 -> 2.4 rad: retrain the agent on this description, "
            "restore the one it was trained on, or accept the risk for this stack with `runtime lock "
            f"{stack} --repin`") in text
    assert "Traceback" not in result.output


def test_lock_refuses_a_changed_robot_and_repin_accepts_it_for_this_stack_only(arm6):
    robot_dir, stack, _ = arm6
    result = cli("lock", str(stack))
    assert result.exit_code == 0, result.output
    lock = tomllib.loads(stack.with_suffix(".lock").read_text())
    assert lock["robots"]["arm6"]["sha256"] == description_digest(robot_dir) and lock["robots"]["arm6"]["accepted"] == []
    trained = lock["robots"]["arm6"]["sha256"]
    narrow_wrist_2(robot_dir)
    result = cli("lock", str(stack))
    text = result.output
    assert result.exit_code == 1 and "arm6_stack.lock was not written" in text
    assert "limit upper 6.28319 -> 2.4 rad" in text and "--repin` accepts the change for this stack" in text
    assert tomllib.loads(stack.with_suffix(".lock").read_text())["robots"]["arm6"]["sha256"] == trained
    result = cli("lock", str(stack), "--repin")
    assert result.exit_code == 0, result.output
    assert "robot arm6: description sha256" in result.output and "(re-pinned)" in result.output
    lock = tomllib.loads(stack.with_suffix(".lock").read_text())
    assert lock["robots"]["arm6"] == {"sha256": description_digest(robot_dir), "file": str(robot_dir / "robot.toml"),
                                      "accepted": [trained]}
    result = cli("check", str(stack))
    assert result.exit_code == 0, result.output
    text = result.output
    assert "note: low: robot arm6 changed since low_reach_arm6 1.1.1 was trained, accepted for this stack by " \
           "`runtime lock --repin` (at your own risk): joint wrist_2_joint" in text
    # a second change is not covered by the re-pin; nor is another stack (no lock) covered by it
    edit_urdf(robot_dir, *ELBOW_ORIGIN)
    result = cli("check", str(stack))
    assert result.exit_code == 1 and "origin xyz [-0.425, 0, 0] -> [-0.45, 0, 0] m" in result.output
    edit_urdf(robot_dir, ELBOW_ORIGIN[1], ELBOW_ORIGIN[0])
    other = stack.with_name("other.toml")
    other.write_text(stack.read_text())
    result = cli("check", str(other))
    assert result.exit_code == 1 and "limit upper 6.28319 -> 2.4 rad" in result.output


def harmless_edit(robot_dir: Path) -> None:
    edit_urdf(robot_dir, '<material name="ur_blue"><color rgba="0.30 0.55 0.80 1"/></material>',
              '<material name="ur_blue"><color rgba="0.20 0.45 0.90 1"/></material>')
    edit_urdf(robot_dir, '<mass value="2.846"/>', '<mass value="2.9"/>')  # forearm, 2 %
    data = tomllib.loads((robot_dir / "robot.toml").read_text())
    data["description"] = "our UR5e, repainted"
    (robot_dir / "robot.toml").write_text(tomli_w.dumps(data))


def test_harmless_changes_are_refused_by_default_and_run_with_a_warning_in_warn_mode(arm6):
    robot_dir, stack, _ = arm6
    harmless_edit(robot_dir)
    result = cli("check", str(stack))
    text = result.output
    assert result.exit_code == 1
    assert "robot.toml description 'Universal Robots UR5e (6 DOF) with a 2F-... (89 characters)' -> 'our UR5e, " \
           "repainted'" in text
    assert "link forearm_link inertial mass value 2.846 -> 2.9 kg" in text
    assert "material ur_blue color rgba [0.3, 0.55, 0.8, 1] -> [0.2, 0.45, 0.9, 1]" in text
    assert 'these changes are all harmless ones: set [requirements] robot_changes = "warn" in the stack' in text
    data = tomllib.loads(stack.read_text())
    data["requirements"] = {"robot_changes": "warn"}
    stack.write_text(tomli_w.dumps(data))
    result = cli("check", str(stack))
    assert result.exit_code == 0, result.output
    text = result.output
    assert ("warning: low: robot arm6 changed since low_reach_arm6 1.1.1 was trained, in harmless ways only "
            '(robot_changes = "warn"): robot.toml description') in text
    # an inertial beyond the tolerance, or a limit, is no harmless change
    edit_urdf(robot_dir, '<mass value="2.9"/>', '<mass value="3.5"/>')
    result = cli("check", str(stack))
    assert result.exit_code == 1 and "retrain the agent on this description" in result.output
    assert "mass value 2.846 -> 3.5 kg" in " ".join(result.output.split())


def test_the_harmless_set_is_the_documented_one():
    docs = " ".join((ROOT / "docs" / "robots.md").read_text().split())
    assert HARMLESS in docs


def test_an_agent_without_a_digest_runs_with_a_note_and_the_lock_is_its_pin(arm6):
    robot_dir, stack, agent = arm6
    old = tmp = agent.with_name("low_reach_arm6_old")
    shutil.copytree(agent, tmp)
    manifest = load_manifest(old / "agent.toml")
    manifest.version = "1.0.0"
    manifest.embodiment.description_sha256 = manifest.embodiment.description_file = None
    manifest.files = [f for f in manifest.files if f != DESCRIPTION_FILE]
    (old / DESCRIPTION_FILE).unlink()
    dump_manifest(manifest, old / "agent.toml")
    with open_registry() as registry:
        registry.publish(old)
    stack.write_text(stack.read_text().replace("low_reach_arm6@^1", "low_reach_arm6@1.0.0"))
    result = cli("check", str(stack))
    assert result.exit_code == 0, result.output
    text = result.output
    assert ("note: low (low_reach_arm6 1.0.0) records no digest of the robot description it was trained on "
            "(packaged before descriptions were pinned): arm6's description is not compared with it") in text
    assert cli("lock", str(stack)).exit_code == 0
    locked = tomllib.loads(stack.with_suffix(".lock").read_text())["robots"]["arm6"]["sha256"]
    narrow_wrist_2(robot_dir)
    result = cli("check", str(stack))
    text = result.output
    assert result.exit_code == 1
    assert (f"world: robot arm6 changed since arm6_stack.lock was written, and low records no digest of its own, so "
            f"the lock is its only pin: its digest {locked[:12]}... is now {description_digest(robot_dir)[:12]}...: "
            f"restore the description, or accept it with `runtime lock {stack} --repin`") in text
    assert cli("lock", str(stack), "--repin").exit_code == 0
    assert cli("check", str(stack)).exit_code == 0


@pytest.mark.parametrize("content", ["[" * 100_000 + "]" * 100_000, '{"format": 1, "robot": [], "urdf": {}}',
                                     '{"format": 1, "robot": {}, "urdf": {"name": "x", "links": {"l": {"visual": 3}}, '
                                     '"joints": {}, "materials": {}, "other": {}}}'])
def test_a_packed_form_that_is_not_one_is_said_plainly(arm6, content):
    """A package's robot_description.json is read from outside: deep or mis-shaped, it is named, never run into."""
    robot_dir, stack, agent = arm6
    (agent / DESCRIPTION_FILE).write_text(content)
    manifest = load_manifest(agent / "agent.toml")
    manifest.version = "1.1.2"
    dump_manifest(manifest, agent / "agent.toml")
    with open_registry() as registry:
        registry.publish(agent)
    narrow_wrist_2(robot_dir)
    result = cli("check", str(stack))
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert re.search(r"low: robot arm6 changed since low_reach_arm6 1\.1\.2 was trained: its digest [0-9a-f]{12}\.\.\. is "
                     r"now [0-9a-f]{12}\.\.\. \(its robot_description\.json (cannot be read \(RecursionError\)|is not a "
                     r"canonical robot description)\)", result.output), result.output


def test_a_urdf_nested_too_deep_to_pin_is_one_clear_error(tmp_path):
    copy_ur5e(tmp_path / "arm6")
    edit_urdf(tmp_path / "arm6", '<material name="pad">', '<gazebo>' + "<a>" * 5000 + "</a>" * 5000 + '</gazebo>\n'
              '  <material name="pad">')
    with pytest.raises(ManifestError) as caught:
        description_digest(tmp_path / "arm6")
    assert "ur5e_2f85.urdf: cannot read the URDF to pin the robot description (elements nested over 24 deep)" \
        in str(caught.value)
