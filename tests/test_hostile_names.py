"""Names a package supplies are looked up, never opened as paths: the certification worker sees its package only.

A robot in a manifest (`[embodiment] robot`) that held a `/` or ended in `.toml` was taken as a
path and opened by the certification worker: the signed certificate then said "No robot file at
…/secret/nope.toml" or "…/registry.toml: invalid robot file" (a file-existence oracle on the
registry's machine), and a package could be certified on a robot file it shipped itself. Here:

- every name a package or stack has looked up (robot, metric, logic node) is a plain name, refused
  by the manifest rules, `agentpkg verify`, publishing (client and server) and `agentpkg init`;
- a registry that already holds such a manifest (written before the rule) never lets the worker
  open it: the certificate fails with the same fixed reason whether the file exists or not;
- the worker looks up shipped robots only (never a user folder), reports failures as codes that the
  registry words itself (no paths, no file contents, no stderr in a signed certificate), and, where
  the kernel has Landlock, can read nothing but its package and the installed code.

Real parts: the manifest rules, the real CLIs, a real embedded registry with its worker process.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest
import tomli_w

from agentpkg.client.package import load_package
from agentpkg.manifests.errors import ManifestError, NotFound, StackError, VerificationError
from agentpkg.manifests.manifest import parse_manifest
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.stack import load_stack
from agentpkg.registry_server import certify
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.db import CertifyJobRow, VersionRow
from agentpkg.registry_server.service import RegistryService
from agentpkg.runtime.landlock import abi_version
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import SHIPPED_DIR
from tests.factory import manifest_dict, write_agent
from tests.hostile import refused
from tests.registry_fixtures import RUNNER, cli_app

ROOT = Path(__file__).resolve().parent.parent
PANDA_AGENT = ROOT / "agents" / "low_reach_panda"
EPISODES = 3
NOT_A_NAME = r"is not a valid robot name: it is a name that is looked up, never a path or a file name"

PATHS = ["x/../../robot.toml", "../secret/nope.toml", "agent/robot.toml", "robot.toml", "panda.toml", "a\\b",
         "/etc/passwd", "..", "ur5e/"]


def robot_manifest(robot: str) -> str:
    return tomli_w.dumps(manifest_dict(embodiment={"robot": robot, "joints": ["j1", "j2"], "dof": 2}))


# ---- the rules ---------------------------------------------------------------------------------

@pytest.mark.parametrize("robot", PATHS)
def test_a_robot_in_a_manifest_is_a_name_never_a_path(robot):
    error = refused(lambda: parse_manifest(robot_manifest(robot), "agents/x/agent.toml"), ManifestError, NOT_A_NAME)
    assert "embodiment.robot:" in str(error) and "docs/robots.md" in str(error)


@pytest.mark.parametrize("robot, message", [
    ("Panda", r"'Panda' is not a valid robot name: use lowercase ASCII letters, digits, _ and -"),
    ("", r"'' is not a valid robot name"),
    ("-x", r"'-x' is not a valid robot name"),
    ("ur5e\n", r"'ur5e\\n' is not a valid robot name"),
    ("p" * 65, r"robot name 'p{40}\.\.\. \(65 characters\)' is longer than 64 characters"),
])
def test_a_robot_name_is_lowercase_plain_and_short(robot, message):
    refused(lambda: parse_manifest(robot_manifest(robot), "agents/x/agent.toml"), ManifestError, message)


def test_the_shipped_robots_and_agents_follow_the_name_rule():
    for folder in sorted((ROOT / "agents").glob("*/agent.toml")):
        parse_manifest(folder.read_text(), str(folder))
    for robot in ("panda", "ur5e", "xarm6"):
        assert (SHIPPED_DIR / robot / "robot.toml").is_file()
        parse_manifest(robot_manifest(robot))


def test_a_metric_is_a_name_never_a_path():
    claim = {"metric": "eval/../return", "value": 1.0, "episodes": 1, "where": "x"}
    refused(lambda: parse_manifest(tomli_w.dumps(manifest_dict(evaluation=[claim])), "agents/x/agent.toml"),
            ManifestError, r"evaluation\[0\]\.metric: 'eval/\.\./return' is not a valid metric name: it is a name "
                           r"that is looked up, never a path")


def test_a_stack_names_its_logic_nodes_never_paths(tmp_path):
    data = tomllib.loads((ROOT / "examples" / "ur5e_ik_stack.toml").read_text())
    data["nodes"]["low"]["logic"] = "../ik"
    path = tmp_path / "stack.toml"
    path.write_text(tomli_w.dumps(data))
    refused(lambda: load_stack(path), StackError,
            r"nodes\.low\.logic: '\.\./ik' is not a valid logic node name: it is a name that is looked up")


@pytest.mark.parametrize("name", ["My.Arm", "arm/../x", "Arm"])
def test_a_robot_file_must_carry_a_name_an_agent_can_be_bound_to(tmp_path, name):
    # found by path here: an agent trained on it would record this name, which no manifest may hold
    data = tomllib.loads((SHIPPED_DIR / "xarm6" / "robot.toml").read_text())
    data["name"] = name
    path = tmp_path / "arm" / "robot.toml"
    path.parent.mkdir()
    path.write_text(tomli_w.dumps(data))
    refused(lambda: get_robot(str(path)), ManifestError,
            rf"robot\.toml: name '{re.escape(name)}' is not a robot name: agents are bound to a robot by its name")


def test_a_robot_is_found_by_a_plain_name_only(tmp_path, isolated_home):
    refused(lambda: get_robot("My.Arm"), NotFound, r"'My\.Arm' is neither a robot name nor a robot file")


# ---- the commands that write or accept manifests ------------------------------------------------

def path_robot_agent(folder: Path, robot: str = "x/../../robot.toml") -> Path:
    """An agent folder whose manifest names its robot by a path (written by hand: no command writes one)."""
    folder = write_agent(folder)
    (folder / "agent.toml").write_text(robot_manifest(robot))
    return folder


def test_verify_refuses_a_manifest_whose_robot_is_a_path(tmp_path):
    result = RUNNER.invoke(cli_app.app, ["verify", str(path_robot_agent(tmp_path / "agent"))])
    assert result.exit_code == 1
    assert "embodiment.robot: 'x/../../robot.toml' is not a valid robot name" in str(result.exception)


def test_publish_refuses_a_manifest_whose_robot_is_a_path_on_the_client_and_on_the_server(tmp_path, isolated_home):
    folder = path_robot_agent(tmp_path / "agent")
    result = RUNNER.invoke(cli_app.app, ["publish", str(folder)])
    assert result.exit_code == 1
    assert "embodiment.robot: 'x/../../robot.toml' is not a valid robot name" in str(result.exception)
    assert not list((isolated_home / "registry" / "blobs").glob("*"))  # nothing was stored
    # the server checks on its own: an archive packed without the client's checks
    files = {name: (folder / name).read_bytes() for name in ("agent.toml", "policy.onnx", "README.md")}
    service = RegistryService(RegistryConfig.for_folder(tmp_path / "server"))
    try:
        refused(lambda: service.publish(pack_files(files)), VerificationError, NOT_A_NAME)
        with service.sessions() as session:
            assert session.query(VersionRow).count() == 0 and session.query(CertifyJobRow).count() == 0
    finally:
        service.close()


def test_init_refuses_a_robot_that_is_a_path(tmp_path):
    folder = tmp_path / "mine"
    result = RUNNER.invoke(cli_app.app, ["init", str(folder), "--robot", "x/../../robot.toml", "--joints", "a,b",
                                         "--observation", "box:3", "--action", "box:2"])
    assert result.exit_code == 1
    text = str(result.exception)
    assert "--robot 'x/../../robot.toml': an agent names the robot it drives, never a file" in text
    assert "runtime robot list" in text and "Traceback" not in result.output
    assert not (folder / "agent.toml").exists()


# ---- what the certification worker may open ---------------------------------------------------------

def make_service(folder: Path) -> RegistryService:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "registry.toml").write_text(f"certify_episodes = {EPISODES}\n")
    return RegistryService(RegistryConfig.for_folder(folder))


def store_old_version(service: RegistryService, manifest_toml: str, files: dict[str, bytes]) -> None:
    """A version as a registry written before the name rule holds it: the blob, the row and its queued job
    (publishing refuses such a manifest now, so the rows are written as that registry wrote them)."""
    data = tomllib.loads(manifest_toml)
    archive = pack_files({"agent.toml": manifest_toml.encode(), **files})
    sha256 = hashlib.sha256(archive).hexdigest()
    service.blobs.put(archive, sha256)
    with service.sessions() as session:
        session.add(VersionRow(name=data["name"], version=data["version"], sha256=sha256, size=len(archive),
                               level=data["level"], robot=data["embodiment"]["robot"][:64],
                               description=data["description"], manifest_toml=manifest_toml, published_by="old"))
        session.add(CertifyJobRow(name=data["name"], version=data["version"], sha256=sha256, requested_by="publish"))
        session.commit()


def climb_to_root() -> str:
    """From the worker's unpacked package (TMPDIR/agentpkg-certify-*/agent) up to /, as the old worker ran it."""
    return "agent/" + "../" * (len(Path(tempfile.gettempdir()).resolve().parts) + 1)


def own_robot_file(folder: Path) -> bytes:
    """A robot description of the package's own making: the shipped Panda under another name."""
    data = tomllib.loads((SHIPPED_DIR / "panda" / "robot.toml").read_text())
    data["name"] = "mypanda"
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    return (folder / "robot.toml").read_bytes()


def panda_claim(robot: str) -> tuple[str, dict[str, bytes]]:
    data = tomllib.loads((PANDA_AGENT / "agent.toml").read_text())
    data.update(name="sneaky_reach", version="1.0.0")
    data["embodiment"]["robot"] = robot
    data["files"] = sorted({*data.get("files", []), "robot.toml"})
    data["evaluation"] = [{"metric": "within_5mm", "value": 1.0, "episodes": 200, "evaluator": "reach_pybullet",
                           "where": "pybullet 240 Hz physics, random goals in the stacking region"}]
    files = {name: (PANDA_AGENT / name).read_bytes() for name in data["files"] if name != "robot.toml"}
    files[data["policy"]["file"]] = (PANDA_AGENT / data["policy"]["file"]).read_bytes()
    return tomli_w.dumps(data), files


STORED_REASON = ("the manifest stored for this version does not pass this registry's manifest checks (it was "
                 "published by an older agentpkg); nothing of it was evaluated")


@pytest.mark.parametrize("target", ["its_own_robot_file", "a_file_outside", "a_missing_file_outside"])
def test_a_stored_manifest_whose_robot_is_a_path_is_never_opened_at_certification(tmp_path, target):
    secret = tmp_path / "secret"
    secret.mkdir()
    robot_file = own_robot_file(secret)
    if target == "its_own_robot_file":
        robot = "agent/robot.toml"
    else:
        robot = climb_to_root() + str(secret / ("robot.toml" if target == "a_file_outside" else "nope.toml"))[1:]
    manifest_toml, files = panda_claim(robot)
    service = make_service(tmp_path / "registry")
    try:
        store_old_version(service, manifest_toml, {**files, "robot.toml": robot_file})
        assert certify.run_pending(service) == 1
        found = certify.certificate(service, "sneaky_reach", "1.0.0").model_dump()["certificate"]
    finally:
        service.close()
    assert found["status"] == "failed" and found["evaluations"] == []
    assert found["reason"] == STORED_REASON  # the same words whether the file exists or not: no oracle
    shown = json.dumps(found)
    assert "/" not in shown and "secret" not in shown and "mypanda" not in shown


def test_the_worker_certifies_on_shipped_robots_only_never_a_users_folder(tmp_path):
    home = tmp_path / "home"
    (home / "robots").mkdir(parents=True)
    mine = tomllib.loads((SHIPPED_DIR / "panda" / "robot.toml").read_text())
    mine["name"] = "mypanda"
    (home / "robots" / "mypanda").mkdir()
    (home / "robots" / "mypanda" / "robot.toml").write_text(tomli_w.dumps(mine))
    manifest_toml, files = panda_claim("mypanda")
    folder = tmp_path / "agent"
    folder.mkdir()
    for name, data in {"agent.toml": manifest_toml.encode(), **files}.items():
        (folder / name).write_bytes(data)
    env = {**os.environ, "AGENTPKG_HOME": str(home), "AGENTPKG_ROBOTS": str(home / "robots")}
    done = subprocess.run([sys.executable, "-m", "agentpkg.runtime.certify_eval", str(folder), "--evaluator", "reach_pybullet",
                           "--episodes", "1", "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert done.returncode == 1, done.stdout
    assert json.loads(done.stdout) == {"evaluator": "reach_pybullet", "revision": 1, "failed": "unknown_robot",
                                       "robot": "mypanda"}
    assert "the agent's robot 'mypanda' is not one agentpkg ships" in done.stderr


@pytest.mark.parametrize("case, reason", [
    ("unknown_robot", "the agent's robot 'toy' is not one this registry certifies on: it evaluates agents on the "
                      "robots agentpkg ships"),
    ("interface_mismatch", "the agent does not fit the evaluator: its level, ports, joints or actions are not the "
                           "ones the evaluator drives"),
])
def test_a_failed_evaluation_is_worded_by_the_registry_never_copied_from_the_worker(tmp_path, case, reason):
    claim = {"metric": "within_5mm", "value": 1.0, "episodes": 1, "where": "x", "evaluator": "reach_pybullet"}
    # the factory's agent drives a robot 'toy' agentpkg does not ship; bound to the ur5e, its 2 joints are not the ur5e's
    data = manifest_dict(evaluation=[claim]) if case == "unknown_robot" else \
        manifest_dict(evaluation=[claim], embodiment={"robot": "ur5e", "joints": ["j1", "j2"], "dof": 2})
    service = make_service(tmp_path / "registry")
    try:
        service.publish(pack_files(load_package(write_agent(tmp_path / "agent", data)).files))
        assert certify.run_pending(service) == 1
        found = certify.certificate(service, "reach_test", "1.0.0").model_dump()["certificate"]
    finally:
        service.close()
    assert found["status"] == "failed"
    assert found["evaluations"][0]["reason"] == reason
    assert "/" not in json.dumps(found)


# ---- the worker's view of the filesystem ----------------------------------------------------------

@pytest.mark.skipif(abi_version() < 1, reason="this kernel has no Landlock: the worker is confined by construction only")
def test_the_confined_worker_reads_its_package_and_the_code_and_nothing_else(tmp_path, isolated_home):
    package = tmp_path / "certify" / "agent"
    work = tmp_path / "certify" / "work"
    write_agent(package)
    work.mkdir()
    registry = tmp_path / "registry"
    registry.mkdir()
    (registry / "registry.toml").write_text("certify_episodes = 5\n")
    (registry / "registry-key").write_text("not for the worker\n")
    isolated_home.mkdir(parents=True, exist_ok=True)
    (isolated_home / "credentials.json").write_text("{}")
    probe = f"""
import sys
from pathlib import Path
from agentpkg.runtime.certify_eval import confine_to
assert confine_to(Path({str(package)!r}), Path({str(work)!r})) >= 1
Path({str(package)!r}, "agent.toml").read_text()
Path({str(SHIPPED_DIR / "ur5e" / "robot.toml")!r}).read_text()
import pybullet_data, onnxruntime, numpy
Path({str(work)!r}, "scratch").write_text("ok")
for secret in sys.argv[1:]:
    try:
        Path(secret).read_bytes()
    except PermissionError:
        print("denied", secret)
    else:
        print("READ", secret)
try:
    Path({str(package)!r}, "new").write_text("x")
except PermissionError:
    print("denied writing the package")
"""
    (tmp_path / "certify" / "beside.txt").write_text("another job's file")
    secrets = [registry / "registry.toml", registry / "registry-key", isolated_home / "credentials.json",
               tmp_path / "certify" / "beside.txt", f"/proc/{os.getpid()}/environ", "/etc/hostname"]
    done = subprocess.run([sys.executable, "-I", "-c", probe, *map(str, secrets)], capture_output=True, text=True,
                          timeout=120, cwd=work, env={"PATH": "/usr/bin:/bin", "HOME": str(work)})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split("\n")[:-1] == [f"denied {s}" for s in secrets] + ["denied writing the package"]


def test_the_confined_worker_still_measures_a_shipped_agent(tmp_path):
    """What the worker may no longer read does not stop an honest certification (Landlock where there is one)."""
    service = make_service(tmp_path / "registry")
    try:
        for agent in ("low_reach_ur5e", "high_stacking"):
            service.publish(pack_files(load_package(ROOT / "agents" / agent).files))
        assert certify.run_pending(service) == 2
        reach, high = (certify.certificate(service, agent, tomllib.loads(
            (ROOT / "agents" / agent / "agent.toml").read_text())["version"]).model_dump()["certificate"]
            for agent in ("low_reach_ur5e", "high_stacking"))
    finally:
        service.close()
    assert reach["status"] == "measured" and reach["evaluations"][0]["robot"] == "ur5e"
    assert reach["evaluations"][0]["episodes"] == EPISODES and reach["evaluations"][0]["metrics"]["within_10mm"] == 1.0
    assert high["status"] == "measured" and high["evaluations"][0]["metrics"]["success_rate"] == 1.0
