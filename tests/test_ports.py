"""Port compatibility: every difference is listed, naming both ends and the field."""
from __future__ import annotations

from agentpkg.manifests.ports import Port, port_differences


def position(**kw) -> Port:
    spec = {"name": "p", "type": "position3d", "shape": [3], "unit": "m", "frame": "base_link"}
    spec.update(kw)
    return Port(**spec)


def joints(names, **kw) -> Port:
    spec = {"name": "q", "type": "joint_velocities", "shape": [len(names)], "unit": "rad/s", "joints": names}
    spec.update(kw)
    return Port(**spec)


def test_identical_ports_fit():
    assert port_differences(position(), position()) == []


def test_unit_difference_names_both_ends():
    diffs = port_differences(position(name="goal"), position(name="target", unit="mm"), "low.goal", "middle.target")
    assert diffs == [
        "low.goal (position3d [3] float32 m @ base_link) <- middle.target (position3d [3] float32 mm @ base_link): "
        "unit differs: m vs mm"
    ]


def test_every_difference_is_listed():
    diffs = port_differences(position(), position(unit="mm", frame="world", dtype="float64"))
    assert [d.split(": ", 1)[1] for d in diffs] == [
        "dtype differs: float32 vs float64", "unit differs: m vs mm", "frame differs: base_link vs world",
    ]


def test_joint_order_is_checked():
    diffs = port_differences(joints(["a", "b"]), joints(["b", "a"]))
    assert len(diffs) == 1 and "joint order differs: ['a', 'b'] vs ['b', 'a']" in diffs[0]


def test_joint_count_difference_is_a_shape_and_names_difference():
    diffs = port_differences(joints(["a", "b", "c"]), joints(["a", "b"]))
    assert any("shape differs: [3] vs [2]" in d for d in diffs)
    assert any("joint names differ" in d for d in diffs)


def test_source_range_must_fit_inside_destination_range():
    diffs = port_differences(joints(["a"], range=[-1.0, 1.0]), joints(["a"], range=[-3.0, 3.0]))
    assert len(diffs) == 1 and "range differs: the output may produce [-3, 3], outside the accepted [-1, 1]" in diffs[0]
    assert port_differences(joints(["a"], range=[-3.0, 3.0]), joints(["a"], range=[-1.0, 1.0])) == []


def test_type_difference_is_reported():
    other = Port(name="d", type="direction3d", shape=[3], unit="1", frame="base_link")
    diffs = port_differences(position(), other)
    assert any("type differs: position3d vs direction3d" in d for d in diffs)
