"""The registry's behaviour, run both ways in (embedded and over HTTP) through the real CLI."""
from __future__ import annotations

import json
import shutil

import pytest

from agentpkg.client.store import installed_path, list_installed
from agentpkg.manifests.errors import BreakingChange, Conflict, IntegrityError, NotFound
from tests.factory import manifest_dict, mlp_onnx


def test_publish_search_install_info_round_trip(registry_env):
    env = registry_env
    result = env.cli("publish", env.agent("low_reach_toy"), "--json")
    assert result.exit_code == 0, result.output
    published = json.loads(result.output)
    assert published["created"] is True and published["registry"] == env.location

    hits = json.loads(env.cli("search", "--level", "low", "--goal", "position3d", "--action", "joint_velocities",
                              "--robot", "toy", "--json").output)
    assert [(h["name"], h["version"]) for h in hits] == [("low_reach_toy", "1.0.0")]
    assert json.loads(env.cli("search", "--level", "high", "--json").output) == []
    assert json.loads(env.cli("search", "--goal", "quaternion", "--json").output) == []
    assert len(json.loads(env.cli("search", "reach", "--json").output)) == 1

    result = env.cli("install", "low_reach_toy@^1.0")
    assert result.exit_code == 0, result.output
    assert "installed low_reach_toy 1.0.0" in result.output
    path = installed_path("low_reach_toy", "1.0.0")
    assert (path / "policy.onnx").is_file() and (path / "agent.toml").is_file()
    assert [a.name for a in list_installed()] == ["low_reach_toy"]
    listed = json.loads(env.cli("list", "--json").output)
    assert listed[0]["sha256"] == published["sha256"]

    info = json.loads(env.cli("info", "low_reach_toy", "--json").output)
    assert info["sha256"] == published["sha256"] and info["manifest"]["name"] == "low_reach_toy"
    assert info["yanked"] is False and info["versions"] == "1.0.0"


def test_republishing_identical_bytes_is_a_no_op(registry_env):
    folder = registry_env.agent()
    first = registry_env.cli("publish", folder, "--json")
    again = registry_env.cli("publish", folder)
    assert json.loads(first.output)["created"] is True
    assert again.exit_code == 0 and "already published (identical bytes" in again.output


def test_publishing_other_bytes_for_a_published_version_is_refused(registry_env):
    env = registry_env
    env.open().publish(env.agent())
    with pytest.raises(Conflict) as caught:
        env.open().publish(env.agent(readme="# changed\n"))
    assert "reach_test 1.0.0 is already published with other content" in caught.value.message
    assert "published versions are immutable" in caught.value.message
    assert "Bump the version in agent.toml (e.g. to 1.0.1)" in caught.value.hint
    assert caught.value.status == 409


def _goal_in_mm() -> list[dict]:
    ports = manifest_dict()["ports"]
    ports[1] = {**ports[1], "unit": "mm", "range": [[200, -500, 0], [900, 500, 600]]}
    return ports


def test_breaking_interface_change_needs_a_major_bump(registry_env):
    env = registry_env
    registry = env.open()
    registry.publish(env.agent(version="1.0.0"))
    with pytest.raises(BreakingChange) as caught:
        registry.publish(env.agent(version="1.1.0", ports=_goal_in_mm()))
    error = caught.value
    assert "reach_test 1.1.0 changes the interface of 1.0.0 incompatibly, without a major-version bump" in error.message
    assert any("goal@1.1.0" in p and "unit differs: mm vs m" in p for p in error.problems), error.problems
    assert "Publish it as 2.0.0" in error.hint
    assert registry.publish(env.agent(version="2.0.0", ports=_goal_in_mm())).created
    assert registry.publish(env.agent(version="1.1.0", readme="# compatible\n")).created


def test_adding_an_observation_is_breaking(registry_env):
    env = registry_env
    env.open().publish(env.agent(version="1.0.0"))
    data = manifest_dict()
    data["ports"].insert(0, {"name": "elapsed", "role": "observation", "type": "duration", "shape": [1], "unit": "s"})
    data["policy"]["inputs"][0]["ports"].insert(0, "elapsed")
    with pytest.raises(BreakingChange) as caught:
        env.open().publish(env.agent(version="1.1.0", ports=data["ports"], policy=data["policy"], onnx=mlp_onnx(6, 2)))
    assert caught.value.problems == [
        "observation port 'elapsed' (duration [1] float32 s) was added: stacks wired for 1.0.0 do not feed it"]


def test_yanked_version_installs_when_pinned_but_never_from_a_range(registry_env):
    env = registry_env
    registry = env.open()
    registry.publish(env.agent(version="1.0.0"))
    registry.publish(env.agent(version="1.1.0"))
    result = env.cli("yank", "reach_test@1.1.0", "--reason", "wrong joint limits")
    assert result.exit_code == 0 and "yanked reach_test 1.1.0: wrong joint limits" in result.output
    assert registry.resolve("reach_test@^1").version == "1.0.0"
    pinned = registry.resolve("reach_test@1.1.0")
    assert pinned.yanked and pinned.yank_reason == "wrong joint limits"
    assert registry.install("reach_test@1.1.0").version == "1.1.0"
    info = json.loads(env.cli("info", "reach_test@1.1.0", "--json").output)
    assert info["yanked"] is True and info["yank_reason"] == "wrong joint limits"
    assert info["versions"] == "1.0.0, 1.1.0 (yanked)"
    assert [h["version"] for h in registry.search("reach")] == ["1.0.0"]

    registry.yank("reach_test", "1.0.0", "also bad")
    with pytest.raises(NotFound) as caught:
        registry.resolve("reach_test@>=1,<2")
    assert caught.value.message == ("no version of reach_test matches '>=1,<2' (published: 1.0.0, 1.1.0); "
                                    "matching but yanked: 1.0.0, 1.1.0 (pin one exactly to use it)")
    assert env.cli("yank", "reach_test@1.1.0", "--undo").exit_code == 0
    assert registry.resolve("reach_test@^1").version == "1.1.0"


def test_yank_needs_a_reason_and_an_exact_version(registry_env):
    env = registry_env
    env.open().publish(env.agent())
    result = env.cli("yank", "reach_test@1.0.0")
    assert "yank reach_test 1.0.0: give a reason (--reason) so users know why" in str(result.exception)
    result = env.cli("yank", "reach_test@^1", "--reason", "x")
    assert "yank takes NAME@VERSION with an exact version, not 'reach_test@^1'" in str(result.exception)


def test_unknown_agent_and_version_say_did_you_mean(registry_env):
    env = registry_env
    env.open().publish(env.agent("low_reach_ur5e"))
    result = env.cli("install", "low_reach_ur5")
    assert isinstance(result.exception, NotFound)
    assert str(result.exception).startswith("no agent named 'low_reach_ur5' in the registry "
                                            "(did you mean 'low_reach_ur5e'?)")
    with pytest.raises(NotFound) as caught:
        env.open().info("low_reach_ur5e@1.0.1")
    assert caught.value.message.startswith("no version of low_reach_ur5e matches '1.0.1'")
    with pytest.raises(NotFound) as caught:
        env.open().backend.version("low_reach_ur5e", "1.0.1")
    assert caught.value.message == "low_reach_ur5e has no version 1.0.1 (did you mean '1.0.0'?) (published: 1.0.0)"


def test_search_rejects_unknown_port_types_with_a_suggestion(registry_env):
    result = registry_env.cli("search", "--goal", "position_3d")
    assert "search: --goal 'position_3d' is not a port type (did you mean 'position3d'?)" in str(result.exception)


def test_tampered_blob_is_detected_at_install(registry_env):
    env = registry_env
    published = env.open().publish(env.agent())
    blob = env.data_dir / "blobs" / published.sha256
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0xFF
    blob.write_bytes(bytes(data))
    with pytest.raises(IntegrityError) as caught:
        env.open().install("reach_test")
    error = caught.value
    assert error.message == "reach_test 1.0.0: refused to install after 3 failed downloads:"
    assert len(error.problems) == 3
    assert "the downloaded archive's sha256" in error.problems[0] and "does not match the registry's" in error.problems[0]
    assert installed_path("reach_test", "1.0.0") is None
    assert list((env.tmp / "agentpkg_home" / "cache").iterdir()) == []  # no damaged file kept, no temp left


def test_reinstall_uses_the_store_and_the_cache(registry_env):
    env = registry_env
    registry = env.open()
    published = registry.publish(env.agent())
    first = registry.install("reach_test")
    (env.data_dir / "blobs" / published.sha256).unlink()  # the registry's copy is gone: only the cache has it
    assert registry.install("reach_test") == first
    shutil.rmtree(first.path)
    again = registry.install("reach_test@1.0.0")
    assert again.sha256 == published.sha256 and (again.path / "policy.onnx").is_file()


def test_token_commands_manage_tokens(registry_env):
    env = registry_env
    created = json.loads(env.cli("token", "create", "--scope", "publish:low_reach_*", "--description", "ci",
                                 "--json").output)
    assert created["token"].startswith("apk_") and created["scopes"] == ["publish:low_reach_*"]
    listed = json.loads(env.cli("token", "list", "--json").output)
    assert created["id"] in [t["id"] for t in listed] and all("token" not in t for t in listed)
    result = env.cli("token", "revoke", str(created["id"]))
    assert f"revoked token {created['id']} (publish:low_reach_*)" in result.output
    bad = env.cli("token", "create", "--scope", "publish")
    assert "'publish' is not a token scope" in str(bad.exception)
