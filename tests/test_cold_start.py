"""Loading an installed agent: verified in full once, then from its record, without `onnx` or the sandbox.

Each load runs in a real subprocess that prints what it imported and whether it acted, so what is
checked is what the load path really loaded. No wall-clock thresholds here: the cold-start
timings are in `bench/bench_cold_start.py`.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper

from agentpkg.client.package import VERIFIED_RECORD
from agentpkg.manifests.verify import VERIFY_RULES
from tests.factory import manifest_dict, mlp_onnx, write_agent

NOT_ON_THE_LOAD_PATH = ["onnx", "ml_dtypes", "agentpkg.manifests.onnx_policy", "agentpkg.manifests.onnx_rules",
                        "agentpkg.manifests.package_io.sandbox",
                        # a load from the record: no manifest models, no registry client, no database
                        "pydantic", "agentpkg.manifests.manifest", "agentpkg.client.registry", "sqlalchemy", "httpx",
                        "semantic_version"]  # a bare name needs only the order of versions (semver.version_key)

_LOAD = """
import json, sys
import numpy as np
import agentpkg
agent = agentpkg.load(sys.argv[1], offline=sys.argv[2] == "offline")
action = agent.act({n: np.zeros(p.shape, p.dtype) for n, p in agent.ports.items()})
print("LOADED " + json.dumps({"action": action.tolist(), "warnings": agent.warnings,
                              "imported": [m for m in NOT_ON_THE_LOAD_PATH if m in sys.modules]}))
""".replace("NOT_ON_THE_LOAD_PATH", repr(NOT_ON_THE_LOAD_PATH))


def constant_onnx(values: list[float]) -> bytes:
    """obs [B, 5] -> `values` for every sample (obs x 0 + values)."""
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["z"]), helper.make_node("Add", ["z", "b"], ["action"])], "const",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 5])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", len(values)])],
        [numpy_helper.from_array(np.zeros((5, len(values)), np.float32), "w"),
         numpy_helper.from_array(np.asarray(values, np.float32), "b")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def load_in_a_new_process(env: dict, requirement: str = "reach_test", offline: bool = False) -> dict:
    done = subprocess.run([sys.executable, "-c", _LOAD, requirement, "offline" if offline else "online"],
                          capture_output=True, text=True, env=env, timeout=300, check=False)
    line = [text for text in done.stdout.splitlines() if text.startswith("LOADED ")]
    assert line, f"the load failed: {done.stdout}\n{done.stderr}"
    return json.loads(line[-1].removeprefix("LOADED "))


@pytest.fixture
def home(tmp_path) -> tuple[dict, Path]:
    """A home with reach_test published to its embedded registry; the environment and the store folder."""
    env = {**os.environ, "AGENTPKG_HOME": str(tmp_path / "home"), "AGENTPKG_REGISTRY": str(tmp_path / "registry")}
    env.pop("AGENTPKG_DEBUG", None)
    env.pop("AGENTPKG_OFFLINE", None)
    data = manifest_dict()
    data["policy"]["transform"] = "identity"
    data["policy"].pop("scale")
    folder = write_agent(tmp_path / "agent", data, constant_onnx([0.5, 3.0]))  # 3.0: off range, a warning
    done = subprocess.run([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "publish", str(folder)],
                          capture_output=True, text=True, env=env, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return env, tmp_path / "home" / "agents" / "reach_test" / "1.0.0"


def test_the_first_load_verifies_in_full_and_later_loads_need_neither_onnx_nor_the_sandbox(home):
    env, store = home
    first = load_in_a_new_process(env)
    assert {"onnx", "agentpkg.manifests.package_io.sandbox", "pydantic"} <= set(first["imported"])  # installed, verified in full
    record = json.loads((store / VERIFIED_RECORD).read_text())
    assert set(record["files"]) == {"agent.toml", "policy.onnx"} and record["warnings"] == first["warnings"]
    assert record["policy"] == "policy.onnx" and [p["name"] for p in record["plan"]["ports"]] == [
        "joint_positions", "goal", "joint_velocity_targets"]
    assert any("fall outside its declared range" in w for w in first["warnings"])
    for offline in (False, True):
        again = load_in_a_new_process(env, offline=offline)
        assert again["imported"] == []
        assert again["action"] == first["action"] == [0.5, 3.0]
        # verify's warnings are kept with the record (offline, a note that it was offline comes first)
        assert again["warnings"][-len(first["warnings"]):] == first["warnings"]


def test_a_policy_changed_in_the_store_is_verified_again_and_refused(home):
    env, store = home
    load_in_a_new_process(env)
    (store / "policy.onnx").write_bytes(mlp_onnx(4, 2))  # the ports feed 5 values
    done = subprocess.run([sys.executable, "-c", _LOAD, "reach_test", "online"], capture_output=True, text=True,
                          env=env, timeout=300, check=False)
    assert done.returncode != 0
    assert "input 'obs' has shape [batch, 4], but ports joint_positions, goal declare [B, 5]" in done.stderr


# each a record the load must not use: other rules, another archive, bad warnings, not JSON, a plan out of
# bounds, a policy name that leaves the folder, a third file, an older format
CHANGES = {
    "rules": lambda r: {**r, "rules": 0},
    "sha256": lambda r: {**r, "sha256": "0" * 64},
    "warnings": lambda r: {**r, "warnings": "not a list"},
    "plan_shape": lambda r: {**r, "plan": {**r["plan"], "ports": [{**r["plan"]["ports"][0], "shape": [2**31]},
                                                                 *r["plan"]["ports"][1:]]}},
    "plan_nan": lambda r: {**r, "plan": {**r["plan"], "ports": [{**r["plan"]["ports"][0], "range": [float("nan"), 1]},
                                                               *r["plan"]["ports"][1:]]}},
    "plan_missing_port": lambda r: {**r, "plan": {**r["plan"], "inputs": [{"name": "obs", "ports": ["nope"]}]}},
    "policy_outside": lambda r: {**r, "policy": "../../../etc/passwd",
                                 "files": {"agent.toml": r["files"]["agent.toml"], "../../../etc/passwd": "0" * 64}},
    "third_file": lambda r: {**r, "files": {**r["files"], "README.md": "0" * 64}},
    "format": lambda r: {**r, "format": 1},
}


@pytest.mark.parametrize("change", [*CHANGES, "garbage"])
def test_a_record_that_does_not_match_counts_for_nothing(home, change):
    env, store = home
    load_in_a_new_process(env)
    path = store / VERIFIED_RECORD
    record = json.loads(path.read_text())
    if change == "garbage":
        path.write_text("{not json")
    else:
        path.write_text(json.dumps(CHANGES[change](record)))
    assert "onnx" in load_in_a_new_process(env)["imported"]  # verified in full again
    assert json.loads(path.read_text())["rules"] == VERIFY_RULES  # and recorded anew
    assert load_in_a_new_process(env)["imported"] == []


def test_an_installed_match_is_used_without_asking_the_registry(home, tmp_path):
    """`load(NAME)` takes the store's best match; a newer version comes with `agentpkg install`."""
    env, store = home
    assert load_in_a_new_process(env)["action"] == [0.5, 3.0]  # installs 1.0.0
    data = manifest_dict()
    data["version"], data["policy"]["transform"] = "1.1.0", "identity"
    data["policy"].pop("scale")
    newer = write_agent(tmp_path / "newer", data, constant_onnx([0.25, 0.75]))
    cli = [sys.executable, "-c", "from agentpkg.client.cli.app import main; main()"]
    assert subprocess.run([*cli, "publish", str(newer)], env=env, capture_output=True, timeout=300).returncode == 0
    unreachable = {**env, "AGENTPKG_REGISTRY": "http://127.0.0.1:9"}  # nothing listens there
    again = load_in_a_new_process(unreachable)
    assert again["action"] == [0.5, 3.0] and not any("unreachable" in w for w in again["warnings"])
    assert subprocess.run([*cli, "install", "reach_test"], env=env, capture_output=True, timeout=300).returncode == 0
    assert load_in_a_new_process(env)["action"] == [0.25, 0.75]  # 1.1.0, verified in full on its first load
    assert load_in_a_new_process(env, "reach_test@1.0.0")["action"] == [0.5, 3.0]


def test_a_store_file_replaced_by_a_link_is_not_read_through_it(home, tmp_path):
    """The same bytes behind a link: the record is not used, and the full check refuses the link."""
    env, store = home
    load_in_a_new_process(env)
    elsewhere = tmp_path / "elsewhere.onnx"
    elsewhere.write_bytes((store / "policy.onnx").read_bytes())
    (store / "policy.onnx").unlink()
    (store / "policy.onnx").symlink_to(elsewhere)
    done = subprocess.run([sys.executable, "-c", _LOAD, "reach_test", "online"], capture_output=True, text=True,
                          env=env, timeout=300, check=False)
    assert done.returncode != 0  # the Python API raises ArchiveError
    assert "policy.onnx: is a symbolic link; packages hold real files only" in done.stderr
