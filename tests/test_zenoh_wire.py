"""The Zenoh wire format and configuration alone: header and control-message round trips, refusals of
hostile frames, key spaces, CLI errors."""
from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.manifests.errors import ConfigError, InterfaceMismatch
from agentpkg.manifests.ports import Port
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.transport import control, wire
from agentpkg.runtime.transport.coordinator import Coordinator
from agentpkg.runtime.transport.zenoh_session import free_loopback_endpoint, open_session

_register()
runner = CliRunner()
GRID = "examples/grid_planner_stack.toml"


def target(unit="m", dtype="float32") -> Port:
    return Port(name="target", type="position3d", shape=[3], dtype=dtype, unit=unit, frame="base_link")


def test_header_round_trip_keeps_values_sequence_and_time():
    data = wire.PortEncoder(target()).encode(np.array([0.5, -0.1, 0.2]), episode=2, seq=7, t=1.25)
    message = wire.PortReader(target(), "low.goal", target(), "middle.target").decode(data)
    assert (message.episode, message.seq, message.t) == (2, 7, 1.25)
    assert message.value.dtype == np.float32 and np.allclose(message.value, [0.5, -0.1, 0.2])
    assert abs(message.wall_ns - time.time_ns()) < 5e9
    assert data[:4] == b"AGPK" and (len(data) - 3 * 4) % 8 == 0  # the payload starts 8-byte aligned


@pytest.mark.parametrize("port", [
    Port(name="rgb", type="image", shape=[48, 64, 3], dtype="uint8", unit="1", encoding="rgb8", layout="HWC"),
    Port(name="depth", type="image", shape=[48, 64, 1], dtype="uint16", unit="mm", encoding="depth16", layout="HWC"),
])
def test_camera_images_travel_in_their_own_dtype(port):
    image = np.random.default_rng(0).integers(0, 255, port.shape).astype(port.dtype)
    data = wire.PortEncoder(port).encode(image, episode=0, seq=1, t=0.2)
    message = wire.PortReader(port, "camera.rgb", port, "world.camera_rgb").decode(data)
    assert message.value.dtype == np.dtype(port.dtype) and np.array_equal(message.value, image)


def test_header_that_does_not_match_the_input_port_is_refused_like_runtime_check():
    data = wire.PortEncoder(target(unit="mm")).encode(np.zeros(3), episode=0, seq=1, t=0.0)
    reader = wire.PortReader(target(), "low.goal", target(), "middle.target")
    with pytest.raises(InterfaceMismatch) as caught:
        reader.decode(data)
    text = str(caught.value)
    assert "low.goal refused a message from middle.target" in text
    assert ("low.goal (position3d [3] float32 m @ base_link) <- middle.target (position3d [3] float32 mm "
            "@ base_link): unit differs: m vs mm") in text


def test_garbage_and_short_payloads_are_refused():
    reader = wire.PortReader(target(), "low.goal", target(), "middle.target")
    with pytest.raises(InterfaceMismatch, match="not an agentpkg v1 message"):
        reader.decode(b"x" * 64)
    good = wire.PortEncoder(target()).encode(np.zeros(3), episode=0, seq=1, t=0.0)
    with pytest.raises(InterfaceMismatch, match="payload of 8 bytes, the header promises 12"):
        reader.decode(good[:-4])


def test_two_stacks_on_one_machine_do_not_hear_each_other():
    first, second = free_loopback_endpoint(), free_loopback_endpoint()
    routers = [open_session(listen=[first]), open_session(listen=[second])]
    clients = [open_session(connect=[first]), open_session(connect=[second])]
    try:
        heard = {"same_port_other_stack": [], "other_port_same_stack": [], "own": []}
        subs = [
            clients[0].declare_subscriber(wire.data_key("stack_b", "middle", "target"),
                                          lambda s: heard["same_port_other_stack"].append(1)),
            clients[1].declare_subscriber(wire.data_key("stack_a", "middle", "target"),
                                          lambda s: heard["other_port_same_stack"].append(1)),
            clients[0].declare_subscriber(wire.data_key("stack_a", "middle", "target"), lambda s: heard["own"].append(1)),
        ]
        publisher = routers[0].declare_publisher(wire.data_key("stack_a", "middle", "target"))
        while not heard["own"]:  # until the subscription has propagated (pytest's timeout bounds a hang)
            publisher.put(b"x")
            time.sleep(0.02)
        publisher.put(b"x")
        time.sleep(0.2)
        assert heard["own"] and not heard["same_port_other_stack"] and not heard["other_port_same_stack"]
        del subs
    finally:
        for s in clients + routers:
            s.close()


def test_key_names_that_zenoh_cannot_carry_are_refused():
    with pytest.raises(ConfigError, match="'a/b' cannot be used in a Zenoh key expression"):
        wire.check_key_name("a/b", "node name")


def test_nodes_placed_on_other_hosts_need_a_listening_coordinator():
    loaded = session.load(GRID)
    with pytest.raises(ConfigError) as caught:
        Coordinator(loaded, external=("high",))
    assert "node high run elsewhere" in str(caught.value) and "--listen tcp/0.0.0.0:7447" in str(caught.value)
    with pytest.raises(ConfigError, match="--external hihg: the stack has no such node"):
        Coordinator(loaded, external=("hihg",), listen="tcp/127.0.0.1:7447")


def test_run_refuses_an_unknown_transport_and_a_gif_over_zenoh(tmp_path):
    result = runner.invoke(app, ["run", GRID, "--transport", "zenho"])
    assert "unknown transport 'zenho' (did you mean 'zenoh'?)" in str(result.exception)
    result = runner.invoke(app, ["run", GRID, "--transport", "zenoh", "--gif", str(tmp_path / "a.gif")])
    assert "--gif needs the world in this process" in str(result.exception)


def test_node_command_names_an_unknown_node():
    result = runner.invoke(app, ["node", "hihg", GRID, "--connect", "tcp/127.0.0.1:1"])
    assert "no node named 'hihg' (did you mean 'high'?)" in str(result.exception)


# ---- binary control messages ------------------------------------------------------------------
def codec() -> control.Codec:
    return control.Codec(control.Tables(session.load(GRID).built))


def test_control_messages_round_trip():
    c = codec()
    hello = c.decode(c.hello("high", {"high": "high_test 1.0.0"}, 42, "box"))
    assert hello == {"op": "hello", "node": "high", "pid": 42, "host": "box", "lock": {"high": "high_test 1.0.0"}}
    assert c.decode(c.ready("world", ["occupancy"])) == {"op": "ready", "node": "world", "unmatched": ["occupancy"]}
    trial = {"cubes": [[0, 0], [1, 1], [2, 2]], "goal": [1, 1]}
    assert c.decode(c.reset("world", 3, -7, trial)) == {"op": "reset", "node": "world", "index": 3, "seed": -7,
                                                        "trial": trial}
    step = c.decode(c.step("world", 3, 12, 12.0, [(1, control.CHAINED, 4, 3)], count=5, hz=240.0))
    assert (step["tick"], step["t"], step["count"], step["hz"], step["budget_us"], step["inputs"]) == \
           (12, 12.0, 5, 240.0, None, [(1, control.CHAINED, 4, 3)])
    assert c.decode(c.step("high", 0, 0, 0.0, [], budget_us=250.0))["budget_us"] == 250.0
    done = c.decode(c.done("world", 3, 12, {"step_done": (9, True, 2)}, control.JUDGED_FAILED, True, 3, "fell"))
    assert (done["published"], done["status"], done["completing"], done["ticks"], done["failure"]) == \
           ({"step_done": [9, True, 2]}, [False, "fell"], True, 3, None)
    assert c.decode(c.done("world", 0, 1, {}, control.SUCCEEDED))["status"] == [True, None]
    assert c.decode(c.done("high", 0, 1, {}, control.FAILED, reason="high.action published NaN"))["failure"] == \
           "high.action published NaN"
    assert c.decode(c.stats_reply("high", {"a -> b": {"messages": 1}}))["wires"] == {"a -> b": {"messages": 1}}
    assert c.decode(c.error("high", "boom"))["error"] == "boom"
    assert c.decode(c.simple("quit", "high")) == {"op": "quit", "node": "high"}
    assert len(c.step("world", 0, 0, 0.0, [(1, 0, 1, 1)])) == control.FRAME.size + control.STEP_HEAD.size + control.INPUT.size


def _patched(data: bytes, at: int, value: bytes) -> bytes:
    return data[:at] + value + data[at + len(value):]


@pytest.mark.parametrize("make, reason", [
    (lambda c: b"AGP", "control message of 3 bytes, shorter than the 12-byte header"),
    (lambda c: b"XXXX" + c.simple("quit", "high")[4:], "not an agentpkg v2 control message (magic b'XXXX', version 2)"),
    (lambda c: _patched(c.simple("quit", "high"), 4, b"\x01"), "not an agentpkg v2 control message"),
    (lambda c: _patched(c.simple("quit", "high"), 5, b"\x63"), "unknown control op 99"),
    (lambda c: _patched(c.simple("quit", "high"), 6, b"\x09\x00"), "node index 9, the stack has 2 nodes"),
    (lambda c: c.simple("quit", "high") + b"x", "body of 1 bytes, the header says 0"),
    (lambda c: control.FRAME.pack(b"AGPC", control.VERSION, control.ERROR, 0, control.MAX_FRAME) + b"\0" * control.MAX_FRAME,
     "over the 1048576-byte limit"),
    (lambda c: c.step("world", 0, 0, 0.0, [(1, 0, 1, 1)])[:-3], "is not"),  # length no longer matches
    (lambda c: _fix_length(c.step("world", 0, 0, 0.0, [(1, 0, 1, 1)])[:-3]), "body truncated at byte"),
    (lambda c: c.step("world", 0, 0, 0.0, [(0, 0, 1, 1)]), "wire 0 does not feed node 'world'"),
    (lambda c: c.step("world", 0, 0, 0.0, [(7, 0, 1, 1)]), "wire 7 does not feed node 'world'"),
    (lambda c: c.step("world", 0, 0, 0.0, [], count=0), "a step of 0 ticks"),
    (lambda c: _fix_length(c.simple("quit", "high") + b"zz"), "2 bytes left over after the body"),
    (lambda c: _fix_length(control.frame(control.ERROR, 1, b"\x02\x00\x00\x00\xff\xfe")), "is not UTF-8"),
    (lambda c: _fix_length(control.frame(control.ERROR, 1, b"\xff\xff\xff\x00ab")), "runs past the body"),
    (lambda c: control.frame(control.HELLO, 1, b"\x01\x00\x00\x00\x00\x00\x02\x00\x00\x00[]"),
     "hello's lock is not a JSON dict"),
    (lambda c: control.frame(control.DONE, 1, control.DONE_HEAD.pack(0, 0, 0, 0, 0, 1, 5)), "with 5 published ports"),
    (lambda c: control.frame(control.DONE, 1, control.DONE_HEAD.pack(0, 0, 0, 0, 0, 1, 1) +
                             control.PUBLISHED.pack(3, 1, 1, 0)), "output port index 3, 'high' has 1"),
])
def test_hostile_control_frames_are_refused_with_what_is_wrong(make, reason):
    c = codec()
    data = make(c)
    if reason == "is not":  # a truncated frame: its header no longer matches its length
        reason = f"body of {len(data) - control.FRAME.size} bytes, the header says"
    with pytest.raises(ValueError) as caught:
        c.decode(data)
    assert reason in str(caught.value)


def _fix_length(data: bytes) -> bytes:
    """The header's body length made to match, so the body's own checks are what refuses it."""
    return data[:8] + struct.pack("<I", len(data) - control.FRAME.size) + data[12:]


def test_after_an_accepted_header_a_changed_one_is_still_checked():
    """The fast path (header bytes equal to the last accepted ones) must not let another kind through."""
    reader = wire.PortReader(target(), "low.goal", target(), "middle.target")
    good = wire.PortEncoder(target()).encode(np.array([0.1, 0.2, 0.3]), episode=0, seq=1, t=0.0)
    assert np.allclose(reader.decode(good).value, [0.1, 0.2, 0.3])
    again = reader.decode(wire.PortEncoder(target()).encode(np.array([0.4, 0.5, 0.6]), episode=0, seq=2, t=0.1))
    assert again.seq == 2 and np.allclose(again.value, [0.4, 0.5, 0.6]) and again.value.flags.writeable
    with pytest.raises(InterfaceMismatch, match="unit differs: m vs mm"):
        reader.decode(wire.PortEncoder(target(unit="mm")).encode(np.zeros(3), episode=0, seq=3, t=0.2))
    with pytest.raises(InterfaceMismatch, match="payload of 8 bytes, the header promises 12"):
        reader.decode(good[:-4])
    with pytest.raises(InterfaceMismatch, match="dtype differs"):
        reader.decode(wire.PortEncoder(target(dtype="float64")).encode(np.zeros(3), episode=0, seq=4, t=0.3))
