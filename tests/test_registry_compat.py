"""`manifests.compat.breaking_changes`: which interface changes need a major-version bump."""
from __future__ import annotations

import copy

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.compat import breaking_changes, compatibility_line
from agentpkg.manifests.manifest import AgentManifest
from tests.factory import manifest_dict


def _manifest(edit=None, version="1.1.0") -> AgentManifest:
    data = manifest_dict(version=version)
    if edit:
        edit(data)
    return validate_or_raise(AgentManifest, copy.deepcopy(data), "test", "agent manifest")


OLD = _manifest(version="1.0.0")


def test_same_interfaces_and_new_metadata_are_compatible():
    def edit(d):
        d["description"] = "better weights"
        d["ports"][1]["range"] = [[0.1, -0.6, 0.0], [1.0, 0.6, 0.7]]  # an input accepting more is fine
    assert breaking_changes(OLD, _manifest(edit)) == []


def test_joint_order_and_rate_changes_are_breaking():
    def edit(d):
        d["embodiment"]["joints"] = ["j2", "j1"]
        for port in (d["ports"][0], d["ports"][2]):
            port["joints"] = ["j2", "j1"]
        d["rate"]["hz"] = 20.0
    changes = breaking_changes(OLD, _manifest(edit))
    assert "embodiment joint order changed: ['j1', 'j2'] -> ['j2', 'j1']" in changes
    assert "rate changed: 40 Hz -> 20 Hz" in changes
    assert any(c.startswith("joint_positions@1.1.0") and "joint order differs" in c for c in changes)


def test_an_action_that_may_leave_its_old_range_is_breaking():
    def edit(d):
        d["ports"][2]["range"] = [-3.0, 3.0]
    changes = breaking_changes(OLD, _manifest(edit))
    assert len(changes) == 1
    assert changes[0].startswith("joint_velocity_targets@1.0.0 (joint_velocities [2] float32 rad/s) <- "
                                 "joint_velocity_targets@1.1.0")
    assert "range differs: the output may produce [-3, 3], outside the accepted [-2, 2]" in changes[0]


def test_narrowed_input_range_is_breaking_and_renamed_port_is_removed_plus_added():
    def edit(d):
        d["ports"][1]["range"] = [[0.3, -0.5, 0.0], [0.9, 0.5, 0.6]]
    assert "range differs" in breaking_changes(OLD, _manifest(edit))[0]

    def rename(d):
        d["ports"][1]["name"] = "target"
        d["policy"]["inputs"][0]["ports"] = ["joint_positions", "target"]
    changes = breaking_changes(OLD, _manifest(rename))
    assert changes[0] == "goal port 'goal' was removed"
    assert changes[1].startswith("goal port 'target' (position3d [3] float32 m @ base_link) was added")


def test_zero_major_versions_use_the_minor_as_their_line():
    assert compatibility_line("0.3.1") == (0, 3) and compatibility_line("2.5.0") == (2,)
