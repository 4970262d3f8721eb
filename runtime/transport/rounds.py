"""Episodes over Zenoh in rounds: a tick's steps sent together, chained where one feeds another.

`Rounds` is a Zenoh run's episode loop. It runs `runtime.scheduler.TickPlan`, the in-process
scheduler's due/trigger logic, on a bus of sequence numbers (`SeqBus`), sends each round through
`gather` (the coordinator's: every frame put at once, every reply awaited) and replays the
replies in stack-file order, so an episode is the same as in-process. Its `Clock` says whether
ticks follow the wall clock (`--realtime`: nothing chained, each wait bounded by the tick's
budget). docs/wire-format.md ("Rounds") says what travels.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable

from agentpkg.manifests.errors import RuntimeFailure
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure
from agentpkg.runtime.scheduler import EpisodeResult, Key, TickPlan
from agentpkg.runtime.transport import control

if TYPE_CHECKING:
    from agentpkg.manifests.stack import Wire
    from agentpkg.runtime.transport.base import Clock


class SeqBus:
    """What the coordinator knows of each output: its sequence number, the tick it was published at
    and whether the latest message is truthy (all `TickPlan` reads)."""

    def __init__(self):
        self.seq: dict[Key, int] = {}
        self.tick: dict[Key, int] = {}
        self.flags: dict[Key, bool] = {}
        self.now = 0

    def update(self, node: str, published: dict) -> None:
        for port, (seq, truthy, *offset) in published.items():
            key = (node, port)  # a batch of world ticks says how many ticks in each port was last published
            self.seq[key], self.tick[key], self.flags[key] = seq, self.now + (offset[0] if offset else 0), truthy

    def truthy(self, key: Key) -> bool:
        return self.flags[key]


class Rounds:
    def __init__(self, plan: TickPlan, codec: control.Codec, names: list[str], wires: list[Wire], hz: float,
                 clock: Clock, gather: Callable[[list[tuple[str, bytes]]], dict[str, dict]]):
        self.plan, self.codec, self.names, self.hz, self.clock, self.gather = plan, codec, names, hz, clock, gather
        self.wire_index = {(w.dst[0], w.dst[1], w.src): i for i, w in enumerate(wires)}
        self.episode, self.tick, self.completing = 0, 0, False
        self.world_inputs: list = []  # the world's inputs at its last step: a safe stop sends them again

    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        bus, plan, hz = SeqBus(), self.plan, self.hz
        start = time.perf_counter()
        self.clock.begin(hz)
        self.episode = episode.index
        self.tick, self.completing = 0, False
        success, failure = False, None
        plan.reset()
        trial = episode.trial.to_dict()
        try:
            # every node resets at once: a reset reads no inputs
            replies = self.gather([(n, self.codec.reset(n, episode.index, episode.seed, trial)) for n in self.names])
            for name in self.names:
                bus.update(name, replies[name]["published"])
            self.completing = replies[WORLD]["completing"]
            while True:
                verdict = self._round(bus, hz, on_tick)
                if verdict is not None:
                    success, failure = verdict
                    break
        except EpisodeFailure as error:
            failure = error.reason
        return EpisodeResult.finished(episode, plan.slots, success, failure, self.tick / hz, start)

    def _round(self, bus: SeqBus, hz: float, on_tick) -> tuple | None:
        """One tick's steps in as few round trips as the wiring allows, the world's step folded in.

        The nodes due at this tick are sent their steps together. A node reading an output of one
        stepping earlier in the same round is told so (CHAINED) and waits for that node's DONE,
        which says what it published: the data goes node to node, never through the coordinator.
        Only an event-driven node whose trigger or inputs come from a node in the round waits for
        the round to end (whether it is due depends on what they publish), and a paced clock
        (`--realtime`), where each wait is bounded by the tick's budget, chains nothing.
        """
        plan, tick, paced = self.plan, self.tick, self.clock.paced
        bus.now = tick
        t = tick / hz
        budget = self.clock.budget_us(tick)
        members: list = []
        for slot in plan.slots:
            sources = {src[0] for _, src in slot.wires}
            if slot.trigger is not None:
                sources.add(slot.trigger[0])
            if members and self._ends_round(bus, slot, sources, {m.name for m in members}):
                self._flush(bus, members, tick, t, budget)
                members = []
            if plan.due(bus, slot, tick, lambda: self.completing):
                members.append(slot)
        if members and paced:
            self._flush(bus, members, tick, t, budget)
            members = []
        # Quiet ticks (no other node due) go to the world as one command: a round trip per
        # physics tick would dominate the run; results are identical either way.
        count = 1 if paced else self._quiet(bus, tick, {m.name for m in members})
        reply = self._flush(bus, members + [plan.world_slot], tick, t, budget, count)
        self.completing = reply["completing"]
        for _ in range(reply["ticks"]):
            self.tick += 1
            if on_tick is not None:
                on_tick(self.tick)
        if paced:
            self.clock.wait(self.tick)
        return reply["status"]

    def _ends_round(self, bus, slot, sources: set[str], stepping: set[str]) -> bool:
        """Whether `slot` must wait for the round so far: on a paced clock whenever it reads from it;
        an event-driven node when its trigger comes from it, or when it reads from it and may be due
        (armed, or a new trigger message): otherwise `due` reads none of what the round publishes."""
        if not sources & stepping:
            return False
        if slot.trigger is None:
            return self.clock.paced
        if slot.trigger[0] in stepping or self.clock.paced:
            return True
        return slot.armed_at is not None or slot.new_trigger(bus) is not None

    def _quiet(self, bus, tick: int, stepping: set[str]) -> int:
        """`TickPlan.quiet_ticks`, except that an armed decision does not by itself end the run.

        quiet_ticks says 1 while a decision is armed (a trigger came, the inputs made after it
        have not), so the world would step one tick per round until the next perception step:
        a quarter of a physics episode's rounds. But during quiet ticks only the world publishes:
        an armed node still waiting for a node's output cannot become due before that node's next
        step, which the periodic bound already ends the run at; one held back only by the world's
        settling is due again only once `completing` changes, where the world ends its run. Such a
        decision keeps the bound; one waiting for the world or for a node stepping in this very
        round (what it publishes is not known yet) gets 1, as before.
        """
        plan = self.plan
        n = plan.quiet_ticks(tick)
        if n > 1:
            return n
        n = 240  # quiet_ticks' own limit
        for slot in plan.slots:
            if slot.trigger is None:
                n = min(n, slot.period - tick % slot.period)
            elif slot.trigger[0] == WORLD:
                return 1
            elif slot.armed_at is not None:
                waiting = [src for _, src in slot.wires if bus.tick.get(src, -1) < slot.armed_at]
                # nothing waiting: only the settle holds it back, and the world ends its run of
                # ticks when `completing` changes
                if any(src[0] == WORLD or src[0] in stepping for src in waiting):
                    return 1
        return max(1, n)

    def _flush(self, bus: SeqBus, members: list, tick: int, t: float, budget: float | None, count: int = 1) -> dict:
        """Sends one round, gathers it, and replays it on the bus in stack order, as the in-process
        scheduler would have stepped it (the first failure in that order ends the episode)."""
        stepping, sends = set(), []
        for slot in members:
            inputs = [(self.wire_index[(slot.name, port, src)], control.CHAINED if src[0] in stepping else 0,
                       bus.seq.get(src, 0), slot.seen.get(src, 0)) for port, src in slot.wires]
            if slot.name == WORLD:
                self.world_inputs = inputs
            many = slot.name == WORLD and count > 1
            sends.append((slot.name, self.codec.step(slot.name, self.episode, tick, t, inputs, count if many else 1,
                                                     self.hz, budget)))
            stepping.add(slot.name)
        replies = self.gather(sends)
        reply = None
        for slot in members:
            reply = replies[slot.name]
            if reply["op"] != "done" or reply["tick"] != tick or reply["episode"] != self.episode:
                raise RuntimeFailure(f"node '{slot.name}' answered a step with '{reply['op']}' for tick "
                                     f"{reply.get('tick')} (expected 'done' for tick {tick})")
            self.plan.take_new(bus, slot)  # marks what the node saw, as it computed it
            if reply["failure"] is not None:
                raise EpisodeFailure(reply["failure"])
            if slot.name != WORLD:
                slot.steps += 1
            bus.update(slot.name, reply["published"])
        return reply
