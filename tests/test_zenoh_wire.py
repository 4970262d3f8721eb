"""The Zenoh wire format and configuration alone: header round trip, refusals, key spaces, CLI errors."""
from __future__ import annotations

import time

import numpy as np
import pytest
from typer.testing import CliRunner

from manifests.errors import ConfigError, InterfaceMismatch
from manifests.ports import Port
from runtime import session
from runtime.cli.app import _register, app
from runtime.transport import wire
from runtime.transport.coordinator import Coordinator
from runtime.transport.zenoh_session import free_loopback_endpoint, open_session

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
        deadline = time.monotonic() + 5
        while not heard["own"] and time.monotonic() < deadline:  # until the subscription has propagated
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
