"""The manifest model: every bad field gets a message naming where it is and how to fix it."""
from __future__ import annotations

import pytest
import tomli_w

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import AgentManifest, dump_manifest, load_manifest, parse_manifest
from tests.factory import manifest_dict


def parse(data: dict) -> AgentManifest:
    return parse_manifest(tomli_w.dumps(data), "agents/x/agent.toml")


def problems_of(data: dict) -> str:
    with pytest.raises(ManifestError) as caught:
        parse(data)
    return str(caught.value)


def test_valid_manifest_round_trips_through_toml(tmp_path):
    manifest = parse(manifest_dict())
    dump_manifest(manifest, tmp_path / "agent.toml")
    assert load_manifest(tmp_path) == manifest


def test_missing_field_is_named():
    data = manifest_dict()
    del data["license"]
    assert "license: required field is missing" in problems_of(data)


def test_bad_semver_is_refused_with_hint():
    text = problems_of(manifest_dict(version="1.0"))
    assert "version: '1.0' is not a semantic version" in text
    assert "MAJOR.MINOR.PATCH" in text


def test_bad_name_is_refused():
    assert "'Reach-Test' is not a valid name" in problems_of(manifest_dict(name="Reach-Test"))


def test_unknown_port_type_suggests_the_closest():
    data = manifest_dict()
    data["ports"][1]["type"] = "positon3d"
    text = problems_of(data)
    assert "ports[1] (goal).type: unknown port type 'positon3d' (did you mean 'position3d'?)" in text


def test_unknown_unit_suggests_the_closest():
    data = manifest_dict()
    data["ports"][2]["unit"] = "rad/sec"
    assert "unknown unit 'rad/sec' (did you mean 'rad/s'?)" in problems_of(data)


def test_unknown_field_suggests_the_closest():
    data = manifest_dict()
    data["ports"][1]["fram"] = "base_link"
    assert "ports[1] (goal): unknown field 'fram' (did you mean 'frame'?)" in problems_of(data)


def test_unit_of_the_wrong_dimension_is_refused():
    data = manifest_dict()
    data["ports"][1]["unit"] = "rad"
    assert "unit 'rad' is a angle, but a position3d port needs a length (m, mm, cm)" in problems_of(data)


def test_joint_port_must_match_embodiment():
    data = manifest_dict()
    data["ports"][0]["joints"] = ["j2", "j1"]
    assert "joints ['j2', 'j1'] differ from embodiment.joints ['j1', 'j2']" in problems_of(data)


def test_low_level_agent_needs_an_embodiment():
    data = manifest_dict()
    del data["embodiment"]
    assert "a low-level agent must declare the robot it drives" in problems_of(data)


def test_policy_input_must_name_a_port():
    data = manifest_dict()
    data["policy"]["inputs"][0]["ports"] = ["joint_positions", "gaol"]
    assert "no port named 'gaol' (did you mean 'goal'?)" in problems_of(data)


def test_argmax_only_fits_a_discrete_action():
    data = manifest_dict()
    data["policy"]["transform"] = "argmax"
    assert "'argmax' does not fit a joint_velocities action" in problems_of(data)


def test_pickled_policy_file_is_refused():
    data = manifest_dict()
    data["policy"]["file"] = "ppo_model.zip"
    assert "is not an .onnx file" in problems_of(data)


def test_invalid_toml_names_the_file():
    with pytest.raises(ManifestError, match=r"agents/x/agent.toml: not valid TOML"):
        parse_manifest("name = ", "agents/x/agent.toml")


def test_every_problem_is_listed_at_once():
    data = manifest_dict(version="one")
    data["ports"][1]["unit"] = "meters"
    del data["license"]
    text = problems_of(data)
    assert "3 problems" in text and "license" in text and "version" in text and "meters" in text
