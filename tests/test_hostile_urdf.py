"""Hostile URDF graphs: every walk over a URDF's joints is bounded, and a URDF that is not one tree is refused.

A URDF whose joints form a cycle sent the robot loader's walk up the chain into an endless loop
with memory growing without bound, in every command that loads a robot. Each case here is built
by code from the shipped UR5e description, refused with a message naming what is wrong (the
joints of a cycle, the link with two parents, the missing link, the limit), in bounded time and
memory (`tests.hostile.no_hang` turns a hang into a failure), and the same refusal reaches every
command that loads a robot: `runtime robot check`, `runtime check` / `run`, `runtime reach` and
the training recipe, run as the real console scripts under an address-space cap.
"""
from __future__ import annotations

import re
import shutil
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ManifestError
from agentpkg.runtime.robots.kinematics import KinematicChain
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import SHIPPED_DIR
from agentpkg.runtime.robots.urdf_tree import DEPTH_MAX, JOINTS_MAX, LINKS_MAX
from tests.hostile import no_hang, refused, run_capped

ROOT = Path(__file__).resolve().parent.parent
UR5E = SHIPPED_DIR / "ur5e"
URDF_NAME = "ur5e_2f85.urdf"
# the UR5e's chain root -> TCP, as its URDF names the joints
CHAIN = ["base_link-base_link_inertia", "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
         "wrist_2_joint", "wrist_3_joint", "wrist_3-flange", "flange-tool0", "tool0-tcp"]


def fixed_joint(name: str, parent: str, child: str) -> str:
    return f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/></joint>\n'


def link(name: str) -> str:
    return f'<link name="{name}"/>\n'


def added(text: str) -> str:
    """The UR5e's URDF with `text` before </robot>."""
    return (UR5E / URDF_NAME).read_text().replace("</robot>", text + "</robot>")


def chain_of(prefix: str, count: int, start: str = "tcp") -> str:
    """`count` more links hanging one below the other from `start`."""
    parts, parent = [], start
    for i in range(count):
        parts.append(link(f"{prefix}{i}") + fixed_joint(f"{prefix}_joint{i}", parent, f"{prefix}{i}"))
        parent = f"{prefix}{i}"
    return "".join(parts)


CASES = {
    # the reported case: the root hangs below the TCP, so the walk up from the TCP never ends
    "cycle_through_the_chain": (added(fixed_joint("loop_joint", "tcp", "base_link")),
                                r"urdf: the joints .*loop_joint.* form a cycle"),
    "cycle_beside_the_chain": (added(link("a") + link("b") + fixed_joint("a_to_b", "a", "b")
                                     + fixed_joint("b_to_a", "b", "a")),
                               r"urdf: the joints a_to_b -> b_to_a form a cycle \(link a is its own ancestor\)"),
    "joint_on_itself": (added(link("spin") + fixed_joint("spin_joint", "spin", "spin")),
                        r"urdf: joint 'spin_joint' has link 'spin' as both parent and child"),
    "two_parents": (added(fixed_joint("second_parent", "base_link", "tool0")),
                    r"urdf: link 'tool0' has 2 parent joints \(flange-tool0, second_parent\)"),
    "missing_child_link": (added(fixed_joint("dangling", "tcp", "ghost")),
                           r"urdf: joint 'dangling' names child link 'ghost', which the URDF does not declare"),
    "missing_parent_link": (added(link("hanger") + fixed_joint("hung", "nowhere", "hanger")),
                            r"urdf: joint 'hung' names parent link 'nowhere', which the URDF does not declare"),
    "joint_without_child": (added('<joint name="orphan" type="fixed"><parent link="tcp"/></joint>\n'),
                            r"urdf: joint 'orphan' has no <child link=\"...\"/>"),
    "joint_without_name": (added(link("nameless") + '<joint type="fixed"><parent link="tcp"/>'
                                                    '<child link="nameless"/></joint>\n'),
                           r"urdf: a joint without a name \(joint 14 in the file\)"),
    "duplicate_joint": (added(link("extra") + fixed_joint("wrist_3_joint", "tcp", "extra")),
                        r"urdf: joint name 'wrist_3_joint' is used 2 times: joint names must be unique"),
    "duplicate_link": (added(link("tcp")), r"urdf: link name 'tcp' is used 2 times: link names must be unique"),
    "two_roots": (added(link("floating")), r"urdf: 2 root links \(base_link, floating\): a URDF is one tree"),
    "too_many_links": (added("".join(link(f"l{i}") + fixed_joint(f"j{i}", "tcp", f"l{i}")
                                     for i in range(LINKS_MAX))),
                       rf"urdf: {URDF_NAME} has {LINKS_MAX + 14} links, over the limit of {LINKS_MAX}"),
    "too_many_joints": (added("".join(fixed_joint(f"j{i}", "tcp", f"l{i % 3}") for i in range(JOINTS_MAX))),
                        rf"urdf: {URDF_NAME} has {JOINTS_MAX + 13} joints, over the limit of {JOINTS_MAX}"),
    "too_deep": (added(chain_of("d", DEPTH_MAX)),
                 rf"urdf: the chain from base_link to d{DEPTH_MAX - 1} is {DEPTH_MAX + 10} joints deep, "
                 rf"over the limit of {DEPTH_MAX}"),
}


def write_robot(folder: Path, urdf: str, name: str = "myarm") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    data = tomllib.loads((UR5E / "robot.toml").read_text())
    data["name"] = name
    (folder / URDF_NAME).write_text(urdf)
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    return folder / "robot.toml"


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_urdf_that_is_not_one_bounded_tree_is_refused_naming_what_is_wrong(tmp_path, case):
    urdf, message = CASES[case]
    path = write_robot(tmp_path / "myarm", urdf)
    with no_hang():
        error = refused(lambda: get_robot(str(path)), ManifestError, message)
    assert f"{path}: the robot 'myarm' does not check out" in error.message
    assert "Traceback" not in str(error)


def test_a_cycle_names_every_joint_in_it_in_order(tmp_path):
    path = write_robot(tmp_path / "myarm", CASES["cycle_through_the_chain"][0])
    with no_hang():
        error = refused(lambda: get_robot(str(path)), ManifestError)
    cycle = next(p for p in error.problems if "form a cycle" in p)
    named = re.search(r"the joints (.*) form a cycle", cycle).group(1).split(" -> ")
    assert sorted(named) == sorted(CHAIN + ["loop_joint"])
    assert "remove one of these joints" in cycle


def test_the_kinematic_chain_walk_is_bounded_on_its_own(tmp_path):
    # the FK chain reads its URDF itself (the training simulation, the IK module); it must not loop either
    urdf = tmp_path / "loop.urdf"
    urdf.write_text(CASES["cycle_through_the_chain"][0])
    with no_hang(), pytest.raises(ValueError, match=r"the joints .*loop_joint.* form a cycle"):
        KinematicChain(urdf, "tcp", CHAIN)
    deep = tmp_path / "deep.urdf"
    deep.write_text(CASES["too_deep"][0])
    with no_hang(), pytest.raises(ValueError, match=rf"more than {DEPTH_MAX} joints"):
        KinematicChain(deep, f"d{DEPTH_MAX - 1}", [])


def test_the_shipped_urdfs_are_trees_within_the_limits():
    for name in ("panda", "ur5e", "xarm6"):
        get_robot(name)  # validated on load, the tree checks included


# ---- every command that loads a robot gets the same refusal ------------------------------------------

def cyclic_robot(tmp_path: Path) -> Path:
    return write_robot(tmp_path / "loop", CASES["cycle_through_the_chain"][0], name="loop")


def assert_refused(proc, *, status: int = 1) -> None:
    assert proc.returncode == status, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "form a cycle" in proc.stderr
    assert "loop_joint" in proc.stderr


def runtime_cli(*args: str, **kwargs):
    return run_capped([sys.executable, "-c", "from agentpkg.runtime.cli.app import main; main()", *args], **kwargs)


def test_runtime_robot_check_refuses_a_cycle(tmp_path):
    assert_refused(runtime_cli("robot", "check", str(cyclic_robot(tmp_path))))


def test_runtime_reach_refuses_a_cycle(tmp_path):
    assert_refused(runtime_cli("reach", "--robot", str(cyclic_robot(tmp_path)), "--low", "ik", "--episodes", "1"))


def stack_on(tmp_path: Path, robot: Path) -> Path:
    data = tomllib.loads((ROOT / "examples" / "ur5e_ik_stack.toml").read_text())
    data["world"]["robot"] = str(robot.relative_to(tmp_path))  # a stack's robot path is relative to the cwd
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("command", [["check"], ["run", "--episodes", "1"]], ids=["check", "run"])
def test_runtime_check_and_run_refuse_a_stack_on_a_cycle(tmp_path, command):
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
    stack = stack_on(tmp_path, cyclic_robot(tmp_path))
    proc = runtime_cli(command[0], str(stack), *command[1:], cwd=tmp_path)
    assert_refused(proc)
    assert "world" in proc.stderr


def test_the_training_recipe_refuses_a_cycle(tmp_path):
    proc = run_capped([sys.executable, "-m", "agentpkg.agents.low_reach.train", "--robot", str(cyclic_robot(tmp_path)),
                       "--steps", "1", "--out", str(tmp_path / "out")], megabytes=4096, cwd=ROOT)
    assert_refused(proc, status=2)
    assert not (tmp_path / "out").exists()


def test_a_user_folder_robot_with_a_cycle_is_refused_by_name(tmp_path, isolated_home):
    folder = isolated_home / "robots" / "loop"
    folder.parent.mkdir(parents=True)
    shutil.copytree(cyclic_robot(tmp_path).parent, folder)
    with no_hang():
        refused(lambda: get_robot("loop"), ManifestError, r"form a cycle")
    assert_refused(runtime_cli("robot", "check", "loop"))
