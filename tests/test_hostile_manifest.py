"""Hostile manifests, stack, trials and lock files: each refused cleanly, in bounded time and memory.

Built by code (no binary blobs). Every case goes through `tests.hostile.refused`: one of the
project's errors, a message that says what was wrong and where, within a liveness bound.
"""
from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import ManifestError, StackError, VerificationError
from agentpkg.manifests.manifest import AgentManifest, parse_manifest
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.semver import Requirement, parse_version
from agentpkg.manifests.stack import load_stack
from agentpkg.manifests.toml_safe import load_toml
from agentpkg.runtime.lock import read_lock
from agentpkg.runtime.tasks import task_of
from agentpkg.runtime.tasks.stacking.schema import load_trials
from agentpkg.runtime.trials import trials_from_file
from tests.factory import high_manifest_dict, manifest_dict, mlp_onnx, write_agent
from tests.hostile import assert_unchanged, refused, snapshot

SOURCE = "agents/x/agent.toml"


def parse_text(text: str) -> AgentManifest:
    return parse_manifest(text, SOURCE)


def parse(data: dict) -> AgentManifest:
    return parse_text(tomli_w.dumps(data))


def validate(data: dict) -> AgentManifest:
    """The model alone, as the registry sees a manifest it got as data rather than TOML text."""
    return validate_or_raise(AgentManifest, copy.deepcopy(data), "upload", "agent manifest")


def edited(edit) -> dict:
    data = manifest_dict()
    edit(data)
    return data


def good_toml() -> str:
    return tomli_w.dumps(manifest_dict())


# 1. Deep, huge and non-finite TOML ----------------------------------------------------------------

@pytest.mark.parametrize("text", [
    "a = " + "[" * 5000 + "]" * 5000,
    "a = " + "{b = " * 5000 + "1" + "}" * 5000,
    "a" + ".b" * 300_000 + " = 1",  # dotted keys: tomllib's cost grows with their square
    "[" + ".".join(["t"] * 100) + "]\nx = 1",
], ids=["arrays", "inline-tables", "dotted-key", "table-header"])
def test_deeply_nested_toml_is_refused_before_the_parser_recurses(text):
    refused(lambda: parse_text(good_toml() + "\n" + text + "\n"), ManifestError,
            r"agents/x/agent.toml: agent manifest nests arrays or tables more than 32 deep \(line \d+\); refused")


def test_nesting_hidden_in_strings_and_comments_is_not_counted():
    text = f'a = "{"[" * 40}"\nb = """\n{"{" * 40}\n"""\n# {"[" * 100}\nc = \'{"{" * 40}\'\nd = "\\"[[[["\n'
    assert load_toml(text, "t.toml") == {"a": "[" * 40, "b": "{" * 40 + "\n", "c": "{" * 40, "d": '"[[[['}


def test_deep_tables_built_by_headers_are_refused_after_parsing():
    # 20 tables from the header, 20 more from a dotted key below it: 40 deep, no line over the bound
    text = "[" + ".".join(["t"] * 20) + "]\n" + ".".join(["k"] * 20) + " = 1\n"
    refused(lambda: load_toml(text, "t.toml"), ManifestError, r"t\.toml: t\.t\..*: nested more than 32 deep")


def test_oversize_toml_is_refused():
    text = good_toml() + "\n# " + "x" * (1024 * 1024) + "\n"
    refused(lambda: parse_text(text), ManifestError, r"agent manifest is over the size limit of 1048576 bytes")


def test_oversize_manifest_file_is_not_read_whole(tmp_path):
    folder = write_agent(tmp_path / "big")
    with (folder / "agent.toml").open("a") as handle:
        handle.write("# " + "x" * (4 * 1024 * 1024) + "\n")
    from agentpkg.manifests.manifest import load_manifest
    refused(lambda: load_manifest(folder), ManifestError, r"over the size limit of 1048576 bytes", megabytes=8)


@pytest.mark.parametrize("value, shown", [("nan", "nan"), ("inf", "inf"), ("-inf", "-inf"), ("+nan", "nan")])
def test_non_finite_floats_are_refused_with_their_key_path(value, shown):
    text = good_toml().replace("range = [\n    -2.0,", f"range = [\n    {value},", 1)
    assert text != good_toml()
    refused(lambda: parse_text(text), ManifestError,
            rf"agents/x/agent.toml: ports\[2\]\.range\[0\]: {shown} is not a finite number")


def test_nan_range_and_inf_rate_are_refused():
    data = manifest_dict()
    data["ports"][1]["range"] = [float("nan"), float("nan")]
    refused(lambda: parse(data), ManifestError, r"ports\[1\]\.range\[\d\]: nan is not a finite number")
    refused(lambda: validate(data), ManifestError, r"ports\[1\] \(goal\)\.range.*finite number")
    data = edited(lambda d: d["rate"].update(hz=float("inf")))
    refused(lambda: parse(data), ManifestError, r"rate\.hz: inf is not a finite number")
    refused(lambda: validate(data), ManifestError, r"rate\.hz: Input should be a finite number")


def test_invalid_toml_names_file_line_and_column():
    refused(lambda: parse_text("name = \"x\"\nversion = \n"), ManifestError,
            r"agents/x/agent.toml: not valid TOML at line 2, column 11: Invalid value")


def test_integers_beyond_64_bits_and_python_digit_limit_are_refused():
    refused(lambda: load_toml("x = 9223372036854775808", "t.toml"), ManifestError,
            r"t\.toml: x: 9223372036854775808 does not fit in 64 bits")
    refused(lambda: load_toml("x = 1" + "0" * 5000, "t.toml"), ManifestError, r"cannot be read safely")


def test_cli_verify_reports_deep_nesting_without_an_internal_error(tmp_path):
    folder = write_agent(tmp_path / "deep")
    with (folder / "agent.toml").open("a") as handle:
        handle.write("a = " + "[" * 5000 + "]" * 5000 + "\n")
    agentpkg = Path(sys.executable).parent / "agentpkg"  # the real console script, as a user runs it
    result = subprocess.run([str(agentpkg), "verify", str(folder)], capture_output=True, text=True, timeout=120)
    output = result.stdout + result.stderr
    assert result.returncode != 0
    assert "nests arrays or tables more than 32 deep" in output
    assert "internal error" not in output and "RecursionError" not in output and "Traceback" not in output


# 2. Impostor names and identifiers -----------------------------------------------------------------

def _set(path: str, value):
    def edit(data):
        node = data
        keys = path.split("/")
        for key in keys[:-1]:
            node = node[int(key)] if key.isdigit() else node[key]
        last = keys[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return edit


IMPOSTORS = [
    ("name", "low_reach_ur5e\n", r"name: 'low_reach_ur5e\\n' is not a valid name"),
    ("name", "low_reach_ur5e ", r"is not a valid name"),
    ("name", "lоw_reach", r"is not a valid name"),  # Cyrillic o
    ("name", "x" * 10_000, r"name 'x{40}\.\.\. \(10000 characters\)' is longer than 64 characters"),
    ("ports/1/name", "goal\n", r"ports\[1\].*\.name: 'goal\\n' is not a valid identifier"),
    ("ports/1/frame", "base_link\x1b[2J", r"ports\[1\].*\.frame: 'base_link\\x1b\[2J' is not a valid identifier"),
    ("ports/1/frame", "-rf", r"is not a valid identifier"),
    ("ports/0/joints/0", "j1\r", r"ports\[0\].*\.joints\[0\]: 'j1\\r' is not a valid identifier"),
    ("embodiment/robot", "toy\x7f", r"embodiment\.robot: 'toy\\x7f' is not a valid robot name"),
    ("embodiment/joints/1", "j" * 200, r"embodiment\.joints\[1\]: identifier 'j{40}.*' is longer than 128"),
    ("policy/inputs/0/name", "obs\n", r"policy\.inputs\[0\].*\.name: 'obs\\n' is not a valid identifier"),
    ("policy/output", "action\t", r"policy\.output: 'action\\t' is not a valid identifier"),
    ("policy/file", "../policy.onnx", r"policy\.file: '\.\./policy\.onnx' is not a valid file path"),
    ("policy/file", "/abs/policy.onnx", r"is not a valid file path"),
    ("files", ["README.md\n"], r"files\[0\]: 'README\.md\\n' is not a valid file path"),
    ("files", ["a/" * 9 + "x.md"], r"files\[0\]: file path .* is more than 8 folders deep"),
    ("files", ["x" * 300 + ".md"], r"files\[0\]: file path .* is longer than 255 characters"),
    ("tags", ["ok", "bad tag"], r"tags\[1\]: 'bad tag' is not a valid identifier"),
    ("description", "fine\x1b]0;pwned\x07", r"description: text holds a control or invisible character \('\\x1b' at 4\)"),
    ("description", "evil\u202egnp.exe", r"description: text holds a control or invisible character"),
    ("description", "x" * 5000, r"description: text is 5000 characters, over the limit of 4096"),
    ("license", "MIT\nGPL", r"license: text holds a control or invisible character \('\\n' at 3\)"),
    ("authors", ["a" * 300], r"authors\[0\]: text is 300 characters, over the limit of 256"),
    ("environment", {"id": "Pendulum-v1\n"}, r"environment: 'Pendulum-v1\\n' is not a Gymnasium environment id"),
]


@pytest.mark.parametrize("path, value, message", IMPOSTORS, ids=[f"{p}-{i}" for i, (p, _, _) in enumerate(IMPOSTORS)])
def test_impostor_names_and_unsafe_text_are_refused(path, value, message):
    data = edited(_set(path, value))
    refused(lambda: parse(data), ManifestError, message)


def test_free_text_keeps_newlines_tabs_and_letters():
    data = manifest_dict(description="Line one\n\tLine two: ±5 mm, déjà vu")
    assert parse(data).description.startswith("Line one\n\t")


def test_channel_and_label_names_are_checked():
    data = high_manifest_dict()
    data["ports"][0]["channels"][1] = "end\neffector"
    refused(lambda: parse(data), ManifestError, r"ports\[0\].*channels\[1\]: 'end\\neffector' is not a valid identifier")
    data = high_manifest_dict()
    data["ports"][1]["labels"][0] = "grasp\x00"
    refused(lambda: parse(data), ManifestError, r"ports\[1\].*labels\[0\]: 'grasp\\x00' is not a valid label")


# 3, 4. Versions: bounded, no build metadata -----------------------------------------------------------

@pytest.mark.parametrize("version, message", [
    ("9" * 400 + ".0.0", r"version: '9{40}\.\.\. \(404 characters\)' is longer than 64 characters"),
    ("1000000001.0.0", r"version: '1000000001\.0\.0' has a number over 1000000000"),
    ("1.0.0+evil", r"version: '1\.0\.0\+evil' carries build metadata"),
    ("1.0.0\n", r"version: '1\.0\.0\\n' is not a semantic version"),
    ("1.0.0-" + "a" * 70, r"is longer than 64 characters"),
    ("1.0.0-rc.01", r"is not a semantic version"),
])
def test_unbounded_or_ambiguous_versions_are_refused(version, message):
    refused(lambda: parse(manifest_dict(version=version)), ManifestError, message)
    refused(lambda: parse_version(version), ManifestError, message.replace("version: ", "version: "))


def test_pre_releases_stay_allowed():
    assert parse(manifest_dict(version="2.0.0-rc.1")).version == "2.0.0-rc.1"
    assert str(parse_version("1000000000.0.0-alpha.7")) == "1000000000.0.0-alpha.7"


@pytest.mark.parametrize("text, message", [
    ("x@1.0.0+evil", r"'x@1\.0\.0\+evil': not a version requirement \(build metadata \('\+\.\.\.'\) is not allowed\)"),
    ("x@" + "9" * 400, r"not a version requirement \(use digits, letters"),
    ("x@>=1,\n<2", r"not a version requirement"),
    ("x\x1b@1", r"agent name: 'x\\x1b' is not a valid agent name"),
    ("x" * 65 + "@1", r"is not a valid agent name"),
    ("x@^1.2.3-" + "a" * 200, r"at most 128 characters"),
])
def test_hostile_requirements_are_refused(text, message):
    refused(lambda: Requirement.parse(text), ManifestError, message)


def test_registry_refuses_hostile_versions_and_names_in_an_upload(registry_env):
    """The server parses the manifest inside the archive itself: a client that skips checks gains nothing."""
    before = snapshot(registry_env.data_dir)
    onnx = mlp_onnx(5, 2)
    for overrides, message in [({"version": "9" * 400 + ".0.0"}, r"longer than 64 characters"),
                               ({"version": "1.0.0+evil"}, r"carries build metadata"),
                               ({"name": "x" * 10_000}, r"longer than 64 characters"),
                               ({"name": "reach_test\n"}, r"is not a valid name")]:
        manifest = tomli_w.dumps(manifest_dict(**overrides)).encode()
        data = pack_files({"agent.toml": manifest, "policy.onnx": onnx, "README.md": b"# x\n"})
        refused(lambda: registry_env.service.publish(data), VerificationError, message)
    assert_unchanged(before, registry_env.data_dir, ignore=lambda p: p.endswith(("-wal", "-shm", "-journal")))


# 5. Non-finite and insane numbers -------------------------------------------------------------------

NUMBERS = [
    ("rate/hz", 1e6, r"rate\.hz: Input should be less than or equal to 10000"),
    ("rate/hz", 0.0, r"rate\.hz: Input should be greater than or equal to 0.001"),
    ("rate/tolerance", 1.0, r"rate\.tolerance: Input should be less than 1"),
    ("ports/1/range", [-1e12, 1.0], r"ports\[1\] \(goal\)\.range\[0\]: Input should be greater than or equal to -1000000000"),
    ("policy/scale", [float("nan"), 1.0], r"policy\.scale\[0\]: Input should be a finite number"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 10**14,
                  "wall_time_s": 1.0, "hardware": "cpu"}, r"training\.steps: Input should be less than or equal to"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 1,
                  "wall_time_s": float("inf"), "hardware": "cpu"}, r"training\.wall_time_s: Input should be a finite"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 1,
                  "hardware": "cpu", "seed": -1}, r"training\.seed: Input should be greater than or equal to 0"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 1, "hardware": "cpu",
                  "hyperparameters": {"lr": float("nan")}}, r"training\.hyperparameters: nan at lr is not a finite"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 1, "hardware": "cpu",
                  "hyperparameters": {"a": [[[[[[[[[1]]]]]]]]]}}, r"training\.hyperparameters: table nests more than 8"),
    ("training", {"algorithm": "PPO", "library": "sb3", "library_version": "2", "steps": 1, "hardware": "cpu",
                  "hyperparameters": {f"k{i}": i for i in range(5000)}}, r"holds more than 4096 values"),
    ("evaluation", [{"metric": "m", "value": float("nan"), "episodes": 1, "where": "x"}],
     r"evaluation\[0\]\.value: Input should be a finite number"),
    ("evaluation", [{"metric": "m", "value": 1.0, "episodes": 1, "where": "x", "details": {"d": float("-inf")}}],
     r"evaluation\[0\]\.details: -inf at d is not a finite number"),
]


@pytest.mark.parametrize("path, value, message", NUMBERS, ids=[f"{p}-{i}" for i, (p, _, _) in enumerate(NUMBERS)])
def test_insane_numbers_are_refused(path, value, message):
    refused(lambda: validate(edited(_set(path, value))), ManifestError, message)


def test_mean_and_std_must_be_finite():
    data = manifest_dict()
    data["policy"]["inputs"][0].update(mean=[0.0] * 5, std=[1.0, 1.0, float("inf"), 1.0, 1.0])
    refused(lambda: validate(data), ManifestError, r"policy\.inputs\[0\].*\.std\[2\]: Input should be a finite number")


# 6. Bounded declared sizes -----------------------------------------------------------------------------

def _vector(shape) -> dict:
    return {"name": "big", "role": "observation", "type": "vector", "shape": shape, "unit": "1"}


@pytest.mark.parametrize("shape, message", [
    ([2**31], r"shape \[2147483648\] declares 2147483648 elements, over the limit of 1048576 per port"),
    ([1024, 1024, 2], r"declares 2097152 elements, over the limit of 1048576"),
    ([1] * 9, r"shape: List should have at most 8 items"),
    ([2**40, 2**40, 2**40], r"over the limit of 1048576"),
])
def test_huge_declared_shapes_are_refused_before_anything_allocates(shape, message):
    data = manifest_dict()
    data["ports"].insert(0, _vector(shape))
    data["policy"]["inputs"][0]["ports"].append("big")
    refused(lambda: parse(data), ManifestError, message, megabytes=16)


def test_total_size_over_all_ports_is_bounded():
    data = manifest_dict()
    for i in range(5):
        data["ports"].append({**_vector([1024, 1024]), "name": f"big{i}"})
        data["policy"]["inputs"][0]["ports"].append(f"big{i}")
    refused(lambda: parse(data), ManifestError, r"ports: the ports declare 5242887 elements in all, over the limit "
                                                r"of 4194304", megabytes=16)


def test_discrete_action_count_is_bounded():
    data = high_manifest_dict()
    data["ports"][1]["n"] = 10**9
    data["ports"][1].pop("labels")
    refused(lambda: parse(data), ManifestError, r"ports\[1\].*\.n: Input should be less than or equal to 65536")


# Stack, trials and lock files ---------------------------------------------------------------------

STACK = {
    "name": "s",
    "world": {"kind": "grid"},
    "nodes": {"high": {"agent": "high_stacking@^1", "rate_hz": 2.0}},
    "wires": [{"from": "world.occupancy", "to": "high.occupancy"}],
}


def _stack_file(tmp_path, data=None, text: str | None = None):
    path = tmp_path / "stack.toml"
    path.write_text(text if text is not None else tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["nodes"]["high"].update(rate_hz=float("inf")), r"nodes\.high\.rate_hz: inf is not a finite number"),
    (lambda d: d["nodes"]["high"].update(rate_hz=1e7), r"nodes\.high\.rate_hz: Input should be less than or equal to 10000"),
    (lambda d: d["world"].update(physics_hz=float("nan")), r"world\.physics_hz: nan is not a finite number"),
    (lambda d: d.update(workspace={"pitch": 1e12}), r"workspace\.pitch: Input should be less than or equal to 100"),
    (lambda d: d["nodes"].update({"bad\nnode": {"logic": "ik", "rate_hz": 1.0}}), r"is not a valid node name"),
    (lambda d: d["wires"].append({"from": "high.action\x1b", "to": "world.x"}), r"wires\[1\]\.from: 'action\\x1b' is not a valid port name"),
    (lambda d: d["nodes"]["high"].update(params={"p": [[[[[[[[[1]]]]]]]]]}), r"nodes\.high\.params: table nests more than 8 deep"),
    (lambda d: d["nodes"]["high"].update(agent="high_stacking@1.0.0+evil"), r"build metadata"),
    (lambda d: d.update(name="s\n"), r"name: 's\\n' is not a valid identifier"),
], ids=["inf-rate", "huge-rate", "nan-physics", "huge-pitch", "node-name", "wire-port", "deep-params",
        "build-metadata", "stack-name"])
def test_hostile_stack_files_are_refused(tmp_path, edit, message):
    data = copy.deepcopy(STACK)
    edit(data)
    path = _stack_file(tmp_path, data)
    refused(lambda: _load_with_task_tables(path), StackError, message)


def _load_with_task_tables(path):
    """The stack file, then its task's tables (the workspace), as loading a stack to run it does."""
    stack, _ = load_stack(path)
    return task_of(stack).workspace_of(stack, str(path))


def test_deep_stack_file_is_refused_as_a_stack_error(tmp_path):
    path = _stack_file(tmp_path, text=tomli_w.dumps(STACK) + "x = " + "[" * 5000 + "]" * 5000 + "\n")
    refused(lambda: load_stack(path), StackError, r"stack\.toml: stack file nests arrays or tables more than 32 deep")


def test_hostile_trials_files_are_refused(tmp_path):
    path = tmp_path / "trials.toml"
    path.write_text("[[trial]]\ncubes = [[0, 0], [1, 0], [2, 1]]\ngoal = [nan, 1]\n")
    refused(lambda: trials_from_file(path), StackError, r"trial\[0\]\.goal\[0\]: nan is not a finite number")
    path.write_text("[[trial]]\ncubes = " + "[" * 5000 + "]" * 5000 + "\n")
    refused(lambda: load_trials(path), StackError, r"trials file nests arrays or tables more than 32 deep")
    path.write_bytes(b"[[trial]]\ncubes = '\xff'\n")
    refused(lambda: load_trials(path), StackError, r"trials file is not UTF-8 text")


def test_hostile_lock_file_is_refused(tmp_path):
    path = tmp_path / "stack.lock"
    path.write_text('stack_sha256 = "../../etc"\n')
    refused(lambda: read_lock(path), StackError, r"stack_sha256: not a sha256 digest")
    path.write_text(f'stack_sha256 = "{"0" * 64}"\n[agents.high]\nrequirement = "x"\nversion = "1.0.0+b"\n'
                    f'sha256 = "{"0" * 64}"\n')
    refused(lambda: read_lock(path), StackError, r"agents\.high\.version: '1\.0\.0\+b' carries build metadata")
