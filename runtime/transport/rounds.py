"""Episodes over a bus of node processes in rounds: a tick's steps sent together, chained where one
feeds another, the next tick's sent before the world has answered for this one.

`Rounds` is a multi-process run's episode loop (Zenoh or ROS 2: it only posts control frames and
takes replies). It runs `runtime.scheduler.TickPlan`, the in-process scheduler's due/trigger
logic, on a bus of sequence numbers (`SeqBus`) and replays the replies in stack-file order, so an
episode is the same as in-process. Its `Clock` says whether ticks follow the wall clock
(`--realtime`: nothing chained or sent ahead, each wait bounded by the tick's budget).
docs/wire-format.md ("Rounds") says what travels.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from agentpkg.manifests.errors import RuntimeFailure
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure
from agentpkg.runtime.scheduler import EpisodeResult, Key, TickPlan
from agentpkg.runtime.transport import control

if TYPE_CHECKING:
    from agentpkg.manifests.stack import Wire
    from agentpkg.runtime.transport.base import Clock

Post = Callable[[list[tuple[str, bytes]]], None]  # puts every frame, in order
Receive = Callable[[tuple[str, float] | None], dict]  # the next reply; the awaited node and since when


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


@dataclass
class _Ahead:
    """The world's step that the next round goes out before: what the plan took it to do."""

    tick: int
    round: int  # the frames' number (a node's DONE repeats it)
    count: int
    completing: bool
    plan_state: list  # the event-driven slots' (seen, armed_at) before the next tick was planned


class _Replan(Exception):
    """The world's step did not do what the round sent ahead of it assumed: plan again from where it stopped."""


class Rounds:
    def __init__(self, plan: TickPlan, codec: control.Codec, names: list[str], wires: list[Wire], hz: float,
                 clock: Clock, post: Post, receive: Receive):
        self.plan, self.codec, self.names, self.hz, self.clock = plan, codec, names, hz, clock
        self.post, self.receive = post, receive
        self.wire_index = {(w.dst[0], w.dst[1], w.src): i for i, w in enumerate(wires)}
        self.episode, self.tick, self.completing = 0, 0, False
        self.round = 0  # numbers each batch of step frames (a tick planned again is another round)
        self.world_inputs: list = []  # the world's inputs at its last step: a safe stop sends them again
        # A round may go out before the world has answered for the last one only if no decision reads
        # what the world publishes (whether it is due would depend on that answer) ...
        self.send_ahead = not any(slot.trigger is not None and (slot.trigger[0] == WORLD or
                                                               any(src[0] == WORLD for _, src in slot.wires))
                                  for slot in plan.slots)
        # ... and only to nodes that hear the world's answer (its DONE) and skip their step when it
        # differs, or that are chained to one in the round (which then skips too)
        self.hears_world = {WORLD} | {slot.name for slot in plan.slots if any(src[0] == WORLD for _, src in slot.wires)}
        self.sent: dict[str, deque] = {name: deque() for name in names}  # (tick, when) of each unanswered frame
        self.replies: dict[tuple[str, int], dict] = {}
        self.ahead: _Ahead | None = None
        self.verdict: tuple | None = None
        self.on_tick: Callable[[int], None] | None = None

    # ---- frames out, replies in --------------------------------------------------------------------
    def _send(self, sends: list[tuple[str, int, bytes]]) -> None:
        now = time.monotonic()
        for name, tick, _ in sends:
            self.sent[name].append((tick, now))
        self.post([(name, frame) for name, _, frame in sends])

    def _collect(self, wanted: list[tuple[str, int]]) -> dict[tuple[str, int], dict]:
        """The replies to the frames `wanted` names ((node, tick)), taking every reply that comes first
        (a node answers its frames in order)."""
        while any(key not in self.replies for key in wanted):
            oldest = min(((name, queue[0][1]) for name, queue in self.sent.items() if queue),
                         key=lambda item: item[1], default=None)
            reply = self.receive(oldest)
            queue = self.sent.get(reply.get("node"))
            if queue:
                self.replies[(reply["node"], queue.popleft()[0])] = reply
        return {key: self.replies.pop(key) for key in wanted}

    def _drain(self) -> None:
        """Every frame still out answered and dropped: the next episode starts with none."""
        self._collect([(name, tick) for name, queue in self.sent.items() for tick, _ in list(queue)])
        self.replies.clear()
        self.ahead = None

    # ---- an episode ------------------------------------------------------------------------------
    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        bus, plan, hz = SeqBus(), self.plan, self.hz
        start = time.perf_counter()
        self.clock.begin(hz)
        self.episode, self.on_tick = episode.index, on_tick
        self.tick, self.completing, self.verdict, self.ahead = 0, False, None, None
        failure = None
        plan.reset()
        trial = episode.trial.to_dict()
        try:
            # every node resets at once: a reset reads no inputs
            self._send([(n, control.RESET_TICK, self.codec.reset(n, episode.index, episode.seed, trial))
                        for n in self.names])
            replies = self._collect([(n, control.RESET_TICK) for n in self.names])
            for name in self.names:
                bus.update(name, replies[(name, control.RESET_TICK)]["published"])
            self.completing = replies[(WORLD, control.RESET_TICK)]["completing"]
            while self.verdict is None:
                try:
                    self._round(bus, hz)
                except _Replan:
                    pass
        except EpisodeFailure as error:
            failure = error.reason
        self._drain()
        success, reason = self.verdict or (False, None)
        return EpisodeResult.finished(episode, plan.slots, success, failure or reason, self.tick / hz, start)

    def _round(self, bus: SeqBus, hz: float) -> None:
        """One tick's steps in as few round trips as the wiring allows, the world's step folded in.

        The nodes due at this tick are sent their steps together. A node reading an output of one
        stepping earlier in the same round is told so (CHAINED) and waits for that node's DONE,
        which says what it published: the data goes node to node, never through the coordinator.
        Only an event-driven node whose trigger or inputs come from a node in the round waits for
        the round to end (whether it is due depends on what they publish), and a paced clock
        (`--realtime`), where each wait is bounded by the tick's budget, chains nothing.

        The world's reply is not awaited before the next tick is planned: once the round's other
        nodes have answered, the plan takes the world to step its ticks and leave the episode
        running (`_Ahead`), and the next round goes out while it steps; `_settle` checks it.
        """
        plan, tick, paced = self.plan, self.tick, self.clock.paced
        t = tick / hz
        budget = self.clock.budget_us(tick)
        if self.ahead is not None:
            self.ahead.plan_state = [(dict(s.seen), s.armed_at) for s in plan.slots if s.trigger is not None]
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
        self._flush(bus, members + [plan.world_slot], tick, t, budget, count)
        self.tick = tick + count  # what the world is taken to step; `_settle` corrects it
        if paced or not self.send_ahead:
            self._settle_now(bus)
        if paced:
            self.clock.wait(self.tick)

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

    def _flush(self, bus: SeqBus, members: list, tick: int, t: float, budget: float | None, count: int = 1) -> None:
        """Sends one round and replays its replies on the bus in stack order, as the in-process
        scheduler would have stepped it (the first failure in that order ends the episode). The
        world's reply, when it is a member, is left for the next round to collect (`_settle`)."""
        if self.ahead is not None and not self._guarded(members):
            self._settle_now(bus)
        ahead = self.ahead
        after = None if ahead is None else (ahead.round, ahead.count, ahead.completing)
        self.round = round_ = self.round % 0xFFFFFFFE + 1  # never control.NO_AFTER
        stepping, sends = set(), []
        for slot in members:
            inputs = [(self.wire_index[(slot.name, port, src)],
                       control.CHAINED if src[0] in stepping else control.PENDING if ahead and src[0] == WORLD else 0,
                       bus.seq.get(src, 0), slot.seen.get(src, 0)) for port, src in slot.wires]
            if slot.name == WORLD:
                self.world_inputs = inputs
            many = slot.name == WORLD and count > 1
            sends.append((slot.name, tick, self.codec.step(slot.name, self.episode, tick, t, inputs, count if many else 1,
                                                           self.hz, budget, round_=round_,
                                                           after=after if slot.name in self.hears_world else None)))
            stepping.add(slot.name)
        self._send(sends)
        others = [slot for slot in members if slot.name != WORLD]
        replies = self._collect([(slot.name, tick) for slot in others] + ([(WORLD, ahead.tick)] if ahead else []))
        if ahead is not None:
            self._settle(bus, replies[(WORLD, ahead.tick)])
        for slot in members:
            if slot.name == WORLD:
                self.plan.take_new(bus, slot)  # what it reads is all in: the round's others have answered
                self.ahead = _Ahead(tick, round_, count, self.completing, [])
                continue
            reply = replies[(slot.name, tick)]
            self._check(slot.name, reply, tick)
            self.plan.take_new(bus, slot)  # marks what the node saw, as it computed it
            if reply["failure"] is not None:
                raise EpisodeFailure(reply["failure"])
            slot.steps += 1
            bus.now = tick
            bus.update(slot.name, reply["published"])

    def _guarded(self, members: list) -> bool:
        """Whether every member would skip its step if the world's unanswered one went otherwise: it
        hears the world's DONE, or reads a member before it that does."""
        guarded: set[str] = set()
        for slot in members:
            if slot.name in self.hears_world or any(src[0] in guarded for _, src in slot.wires):
                guarded.add(slot.name)
            else:
                return False
        return True

    def _settle_now(self, bus: SeqBus) -> None:
        ahead = self.ahead
        if ahead is not None:
            self._settle(bus, self._collect([(WORLD, ahead.tick)])[(WORLD, ahead.tick)])

    def _settle(self, bus: SeqBus, reply: dict) -> None:
        """The world's answer for the step the current round went out before: on the bus, and
        checked against what the round assumed. Otherwise (the episode ended, or the world stopped
        early because `completing` changed) the round's nodes skip their steps (they hear the same
        answer), the plan is put back as it was before that tick, and the episode goes on, or ends,
        from where the world stopped."""
        ahead, self.ahead = self.ahead, None
        self._check(WORLD, reply, ahead.tick)
        self.tick = ahead.tick  # a failed step takes no tick
        if reply["failure"] is not None:
            raise EpisodeFailure(reply["failure"])
        self.completing = reply["completing"]
        self.tick = ahead.tick + reply["ticks"]
        bus.now = ahead.tick
        bus.update(WORLD, reply["published"])
        if self.on_tick is not None:
            for tick in range(ahead.tick + 1, self.tick + 1):
                self.on_tick(tick)
        if reply["status"] is not None or reply["ticks"] != ahead.count or reply["completing"] != ahead.completing:
            self.verdict = None if reply["status"] is None else tuple(reply["status"])
            event_driven = [s for s in self.plan.slots if s.trigger is not None]
            for slot, (seen, armed_at) in zip(event_driven, ahead.plan_state):
                slot.seen, slot.armed_at = seen, armed_at
            self._drain()
            raise _Replan

    def _check(self, name: str, reply: dict, tick: int) -> None:
        if reply["op"] != "done" or reply["tick"] != tick or reply["episode"] != self.episode:
            raise RuntimeFailure(f"node '{name}' answered a step with '{reply['op']}' for tick "
                                 f"{reply.get('tick')} (expected 'done' for tick {tick})")
