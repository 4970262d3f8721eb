"""A ROS 2 agent node's step, without ROS 2: messages in, at most one command out per step.

`Stepper.receive(subscription, message, now_ns)` decodes a message into its ports' values
(`messages.Mapping.decode`) or drops it, counted under its topic and reason (`BadMessage`): wrong
length, NaN or infinite values, another frame, a missing joint. `Stepper.step(now_ns)` computes a
command from the newest valid value of every input, or says why it does not:

- `waiting for X`: an input has had no valid message yet;
- `stale: X`: an observation's newest valid message arrived more than `stale_after_s` ago (on the
  node's clock, where it was received: a driver's stamps may come from another host's clock). Each
  message that goes stale is counted once, under "older than N ms". Goals are not measurements:
  they hold until the next one, however old;
- `non-finite command`: the policy gave NaN or infinity (never sent to an arm).

Nothing is computed from a dropped message or a stale observation: an invalid message leaves the
previous valid value in place only while that one is fresh. Inputs the robot file determines
(`computed.py`) are computed here, each step: the TCP by forward kinematics of the joint positions
used, `dt` as the time between the observation this command is computed from and the one the
previous command was computed from (the agent's period for the first command and after a stop).
"""
from __future__ import annotations

import numpy as np

from agentpkg.runtime.ros2.computed import Sources, value_of
from agentpkg.runtime.ros2.controllers import Controller
from agentpkg.runtime.ros2.diagnostics import Counts
from agentpkg.runtime.ros2.messages import BadMessage
from agentpkg.runtime.ros2.plan import Subscribed, TopicPlan


class Stepper:
    def __init__(self, plan: TopicPlan, controller: Controller, shown: dict[str, str] | None = None):
        self.plan = plan
        self.shown = shown or {}  # plan topic -> the name counts and states show (the resolved one)
        self.controller = controller
        self.counts = Counts()
        self.period_s = 1.0 / plan.spec.rate_hz
        self.stale_ns = int(plan.stale_after_s * 1e9)
        self.values: dict[str, np.ndarray] = {}
        self.received: dict[str, int] = {}  # topic -> node-clock ns of its newest valid message
        self.counted_stale: set[str] = set()  # topics whose newest message was counted stale
        self.sensors = [sub for sub in plan.subscribed if sub.sensor]
        self.ports = {port.name: port for port in plan.spec.inputs}
        self.previous_ns: int | None = None  # the observation the previous command was computed from
        self.state = "starting"  # what the last step did: "commanding", or why it did not

    def receive(self, sub: Subscribed, message, now_ns: int) -> bool:
        """Decodes `message` into its ports' values; False (and counted) when it is dropped."""
        self.counts.messages_in += 1
        try:
            decoded = [mapping.decode(port, message) for port, mapping in zip(sub.ports, sub.mappings)]
        except BadMessage as bad:
            self.counts.drop(self.shown.get(sub.topic, sub.topic), bad.reason)
            return False
        for port, value in zip(sub.ports, decoded):
            self.values[port.name] = value
        self.received[sub.topic] = now_ns
        self.counted_stale.discard(sub.topic)
        return True

    def _why_not(self, now_ns: int) -> str | None:
        for sub in self.plan.subscribed:
            missing = [port.name for port in sub.ports if port.name not in self.values]
            if missing:
                return f"waiting for {', '.join(missing)} on {self.shown.get(sub.topic, sub.topic)}"
        stale = [sub.topic for sub in self.sensors if now_ns - self.received[sub.topic] > self.stale_ns]
        for topic in stale:
            if topic not in self.counted_stale:
                self.counted_stale.add(topic)
                self.counts.drop(self.shown.get(topic, topic), f"older than {self.plan.stale_after_s * 1e3:.0f} ms")
        return f"stale: {', '.join(self.shown.get(t, t) for t in stale)}" if stale else None

    def halted(self, now_ns: int) -> bool:
        """Whether the inputs allow no command now (`state` then says why): the event-driven node's watch."""
        why = self._why_not(now_ns)
        if why is not None:
            self.state, self.previous_ns = why, None
        return why is not None

    def step(self, now_ns: int) -> np.ndarray | None:
        """The command for the newest valid inputs, or None (`state` says why)."""
        if self.halted(now_ns):
            return None
        observed = max((self.received[sub.topic] for sub in self.sensors), default=now_ns)
        dt = self.period_s if self.previous_ns is None else (observed - self.previous_ns) / 1e9
        values = self.values
        if self.plan.computed:
            values = dict(values)
            sources = Sources(self.plan.spec.model, values, self.ports, dt)
            for port, entry in self.plan.computed:
                values[port.name] = value_of(entry, port, sources)
        action = np.asarray(self.controller.act(values))
        if not np.isfinite(action).all():
            self.state, self.previous_ns = "non-finite command", None
            return None
        self.previous_ns, self.state = observed, "commanding"
        return action.reshape(self.plan.spec.action.shape)
