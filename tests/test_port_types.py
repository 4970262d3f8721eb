"""Port types as an open registry: images and recurrent states declared and validated, a new type registered.

Every refusal is checked for its message (what is wrong, which field, what would fit).
"""
from __future__ import annotations

import pytest
import tomli_w
from pydantic import ValidationError

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.manifest import parse_manifest
from agentpkg.manifests.port_types import IMAGE_ENCODINGS, MAX_IMAGE_ELEMENTS, PORT_TYPES, PortType, register_port_type
from agentpkg.manifests.ports import Port, port_differences
from tests.factory import manifest_dict


def image(**kw) -> dict:
    spec = {"name": "camera", "type": "image", "shape": [48, 64, 3], "dtype": "uint8", "encoding": "rgb8",
            "layout": "HWC", "frame": "camera_optical"}
    spec.update(kw)
    return spec


def state(**kw) -> dict:
    spec = {"name": "memory", "role": "state", "type": "recurrent_state", "shape": [16]}
    spec.update(kw)
    return spec


def refusal(spec: dict) -> str:
    with pytest.raises(ValidationError) as caught:
        Port(**spec)
    return str(caught.value)


def manifest_problems(data: dict) -> str:
    with pytest.raises(ManifestError) as caught:
        parse_manifest(tomli_w.dumps(data), "x/agent.toml")
    return str(caught.value)


def test_every_type_carries_its_metadata():
    assert PORT_TYPES["image"].dtypes == ("uint8", "uint16", "float32")
    assert PORT_TYPES["image"].max_elements == MAX_IMAGE_ELEMENTS
    assert PORT_TYPES["recurrent_state"].ranged is False and PORT_TYPES["recurrent_state"].roles == ("state",)
    assert PORT_TYPES["position3d"].ranged and PORT_TYPES["position3d"].fields == ()
    assert {"rgb8", "bgr8", "mono8", "depth32f"} <= set(IMAGE_ENCODINGS)


def test_an_image_port_declares_encoding_layout_and_fits_them():
    port = Port(**image())
    assert port.summary() == "image [48x64x3] uint8 1 @ camera_optical encoding=rgb8 layout=HWC"
    assert Port(**image(shape=[1, 32, 32], encoding="mono8", layout="CHW")).size == 1024
    depth = Port(**image(shape=[48, 64, 1], dtype="float32", encoding="depth32f", unit="m", range=[0.1, 5.0]))
    assert depth.bounds() is not None


@pytest.mark.parametrize("change, message", [
    ({"encoding": None}, "an image port declares its encoding (rgb8, bgr8, rgba8, bgra8, mono8, mono16, depth16, "
                         "depth32f) and its layout (HWC or CHW)"),
    ({"encoding": "rgb9"}, "unknown image encoding 'rgb9' (did you mean 'rgb8'?)"),
    ({"layout": "HCW"}, "unknown image layout 'HCW'"),
    ({"dtype": "float32"}, "encoding rgb8 is uint8, not float32"),
    ({"dtype": "float64"}, "an image port has dtype uint8 or uint16 or float32, not float64"),
    ({"shape": [3, 48, 64]}, "encoding rgb8 has 3 channels, but shape [3, 48, 64] has 64 in its channel axis "
                             "(HWC: height, width, channels)"),
    ({"shape": [48, 64]}, "an image port with layout HWC has shape [height, width, channels], not [48, 64]"),
    ({"range": [0, 300]}, "range [0.0, 300.0] reaches outside the values of rgb8 (0..255)"),
    ({"unit": "m"}, "encoding rgb8 holds dimensionless values: unit '1', not 'm'"),
    ({"role": "action"}, "an image port has role observation or goal, not action"),
    ({"shape": [1024, 2048, 3]}, "shape [1024, 2048, 3] declares 6291456 elements, over the limit of 3145728 per "
                                 "image port"),
])
def test_a_wrong_image_port_is_refused_saying_what_fits(change, message):
    assert message in refusal(image(**change))


def test_a_recurrent_state_port_has_role_state_and_no_range():
    port = Port(**state(initial=[0.5] * 16))
    assert port.initial_values().tolist() == [0.5] * 16 and port.resets_each_episode
    assert not Port(**state(reset="never")).resets_each_episode
    assert Port(**state()).initial_values().tolist() == [0.0] * 16


@pytest.mark.parametrize("spec, message", [
    (state(role="observation"), "a recurrent_state port has role state, not observation"),
    (state(range=[-1, 1]), "a recurrent_state port takes no range: its values are whatever the policy carries"),
    (state(initial=[1, 2]), "initial holds 2 values for a state of 16: give one number or 16"),
    (state(dtype="float64"), "a recurrent_state port has dtype float32, not float64"),
    (state(reset="sometimes"), "reset"),
    ({"name": "v", "role": "state", "type": "vector", "shape": [4]}, "role 'state' is for recurrent_state and "
                                                                     "observation_history ports, not vector"),
    ({"name": "v", "type": "vector", "shape": [4], "initial": 0.0}, "'initial' applies to recurrent_state ports only, "
                                                                    "not vector"),
    ({"name": "v", "type": "vector", "shape": [4], "encoding": "rgb8"}, "'encoding' applies to image ports only, "
                                                                        "not vector"),
])
def test_a_wrong_state_or_a_field_of_another_type_is_refused(spec, message):
    assert message in refusal(spec)


def test_wired_images_must_agree_on_encoding_and_layout():
    diffs = port_differences(Port(**image()), Port(**image(encoding="bgr8")), "low.camera", "cam.image")
    assert diffs == ["low.camera (image [48x64x3] uint8 1 @ camera_optical encoding=rgb8 layout=HWC) <- cam.image "
                     "(image [48x64x3] uint8 1 @ camera_optical encoding=bgr8 layout=HWC): encoding differs: rgb8 vs bgr8"]


def test_a_new_port_type_is_one_registration_and_validates_like_the_others():
    kind = PortType("test_wrench", "force", (6,), "a force and torque (tests)")
    try:
        register_port_type(kind)
        assert Port(name="w", type="test_wrench", shape=[6], unit="N").summary() == "test_wrench [6] float32 N"
        assert "a test_wrench port needs a force (N)" in refusal({"name": "w", "type": "test_wrench", "shape": [6],
                                                                  "unit": "m"})
        register_port_type(kind)  # the same again is harmless
        with pytest.raises(ValueError, match="registered already"):
            register_port_type(PortType("test_wrench", "force", (3,), "another"))
    finally:
        PORT_TYPES.pop("test_wrench", None)


def _recurrent(**policy) -> dict:
    data = manifest_dict()
    data["ports"].insert(2, state())
    data["policy"]["state"] = [{"port": "memory", "input": "h_in", "output": "h_out"}]
    data["policy"].update(policy)
    return data


def test_a_manifest_binds_each_state_to_an_onnx_input_and_output():
    manifest = parse_manifest(tomli_w.dumps(_recurrent()), "x/agent.toml")
    assert [p.name for p in manifest.state_ports] == ["memory"]
    assert "memory" not in [p.name for p in manifest.input_ports]


def test_a_state_bound_wrongly_or_not_at_all_is_refused():
    unbound = _recurrent()
    del unbound["policy"]["state"]
    assert "ports (memory): a recurrent state that policy.state does not bind" in manifest_problems(unbound)
    twice = _recurrent(state=[{"port": "memory", "input": "h_in", "output": "h_out"},
                              {"port": "memory", "input": "h2", "output": "action"}])
    text = manifest_problems(twice)
    assert "policy.state[1] (memory): port 'memory' is bound twice" in text
    assert "policy.state[1] (memory): ONNX output 'action' is read already (the action, or another state)" in text
    clash = _recurrent(state=[{"port": "goal", "input": "obs", "output": "h_out"}])
    text = manifest_problems(clash)
    assert "policy.state[0] (goal): port 'goal' has role 'goal'" in text
    assert "policy.state[0] (goal): ONNX input 'obs' is fed by another entry already" in text
    fed = _recurrent()
    fed["policy"]["inputs"].append({"name": "h_in", "ports": ["memory"]})
    del fed["policy"]["state"]
    assert "port 'memory' is a recurrent state: bind it in policy.state" in manifest_problems(fed)


def test_an_image_is_an_input_of_its_own_and_is_never_normalised_by_the_manifest():
    data = manifest_dict()
    data["ports"].insert(0, image())
    data["policy"]["inputs"] = [{"name": "obs", "ports": ["camera", "joint_positions", "goal"]}]
    assert "port 'camera' is an image: it feeds an ONNX input of its own" in manifest_problems(data)
    data["policy"]["inputs"] = [{"name": "pixels", "ports": ["camera"], "mean": [0.0] * 9216, "std": [1.0] * 9216},
                                {"name": "obs", "ports": ["joint_positions", "goal"]}]
    assert "mean/std normalise float inputs, and port 'camera' is uint8" in manifest_problems(data)
    del data["policy"]["inputs"][0]["mean"], data["policy"]["inputs"][0]["std"]
    manifest = parse_manifest(tomli_w.dumps(data), "x/agent.toml")
    assert manifest.port("camera").dtype == "uint8"


def test_older_manifests_dump_without_the_new_fields():
    text = parse_manifest(tomli_w.dumps(manifest_dict()), "x/agent.toml").to_toml()
    assert "encoding" not in text and "state" not in text and "initial" not in text


def grid(shape: list[int]) -> dict:
    return {"name": "occupancy", "type": "occupancy_grid", "shape": shape, "dtype": "float32", "unit": "1",
            "frame": "grid", "range": [0.0, 1.0]}


def test_an_occupancy_grid_declares_its_dims_and_a_grid_of_other_dims_does_not_wire_to_it():
    from agentpkg.runtime.tasks.stacking.high_ports import OCCUPANCY

    assert OCCUPANCY.shape == [3, 3, 3, 3]  # the stacking task's three channels over 3x3x3 cells
    assert Port(**grid([2, 5, 4, 2])).size == 80
    assert "shape differs" in " ".join(port_differences(OCCUPANCY, Port(**grid([3, 4, 4, 4]))))
    assert "an occupancy_grid port's shape ends in its grid's [r, c, h] dims, each 1 to 256, not [3, 3]" \
        in refusal(grid([3, 3]))
    assert "not [1, 2, 300]" in refusal(grid([1, 2, 300]))
