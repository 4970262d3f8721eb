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
class _Step:
    """A step sent and not yet taken into the plan (its reply is awaited or not yet replayed)."""

    name: str
    tick: int
    round: int  # the frames' number (a node's DONE repeats it)
    count: int = 1  # the world's: the ticks it is taken to step ...
    completing: bool = False  # ... leaving `completing` as it was
    plan_state: list | None = None  # the event-driven slots' (seen, armed_at) before the next tick was planned


class _Replan(Exception):
    """The world's step did not do what the rounds sent after it assumed: plan again from where it stopped."""


class Rounds:
    def __init__(self, plan: TickPlan, codec: control.Codec, names: list[str], wires: list[Wire], hz: float,
                 clock: Clock, post: Post, receive: Receive):
        self.plan, self.codec, self.names, self.hz, self.clock = plan, codec, names, hz, clock
        self.post, self.receive = post, receive
        self.wire_index = {(w.dst[0], w.dst[1], w.src): i for i, w in enumerate(wires)}
        self.episode, self.tick, self.completing = 0, 0, False
        self.round = 0  # numbers each batch of step frames (a tick planned again is another round)
        self.world_inputs: list = []  # the world's inputs at its last step: a safe stop sends them again
        # What the plan reads (`due`, `_ends_round`, `_quiet`): the triggers and inputs of the
        # event-driven nodes. Only these nodes' replies are awaited before the next tick is planned;
        # the others' (the world's included) may come while it is already stepping.
        self.watched = {src[0] for slot in plan.slots if slot.trigger is not None
                        for src in [slot.trigger, *(src for _, src in slot.wires)]}
        # A step sent before the world has answered stands only if the world did what the plan took
        # it to do: it goes to nodes that hear the world's DONE (and then skip their step when it
        # differs), or that read a node of its round that does (which then skips too).
        self.hears_world = {WORLD} | {slot.name for slot in plan.slots if any(src[0] == WORLD for _, src in slot.wires)}
        self.slot_of = {slot.name: slot for slot in plan.slots}
        self.sent: dict[str, deque] = {name: deque() for name in names}  # each node's unanswered frames' rounds
        self.replies: dict[tuple[str, int], dict] = {}  # (node, round) -> reply, not yet taken in
        self.order: deque[_Step] = deque()  # the steps not yet taken in, in the order the plan steps them
        self.unanswered: dict[str, _Step] = {}  # each node's latest step not taken in yet
        self.verdict: tuple | None = None
        self.on_tick: Callable[[int], None] | None = None

    # ---- frames out, replies in --------------------------------------------------------------------
    def _send(self, sends: list[tuple[str, int, bytes]]) -> None:
        now = time.monotonic()
        for name, round_, _ in sends:
            self.sent[name].append((round_, now))
        self.post([(name, frame) for name, _, frame in sends])

    def _collect(self, wanted: list[tuple[str, int]]) -> dict[tuple[str, int], dict]:
        """The replies to the frames `wanted` names ((node, round)), taking every reply that comes
        first (a node answers its frames in order)."""
        while any(key not in self.replies for key in wanted):
            oldest = min(((name, queue[0][1]) for name, queue in self.sent.items() if queue),
                         key=lambda item: item[1], default=None)
            reply = self.receive(oldest)
            queue = self.sent.get(reply.get("node"))
            if queue:
                self.replies[(reply["node"], queue.popleft()[0])] = reply
        return {key: self.replies.pop(key) for key in wanted}

    def _drain(self) -> None:
        """Every frame still out answered and dropped: what comes next starts with none."""
        self._collect([(name, round_) for name, queue in self.sent.items() for round_, _ in list(queue)])
        self.replies.clear()
        self.order.clear()
        self.unanswered.clear()

    # ---- an episode ------------------------------------------------------------------------------
    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        bus, plan, hz = SeqBus(), self.plan, self.hz
        start = time.perf_counter()
        self.clock.begin(hz)
        self.episode, self.on_tick = episode.index, on_tick
        self.tick, self.completing, self.verdict = 0, False, None
        failure = None
        plan.reset()
        trial = episode.trial.to_dict()
        try:
            # every node resets at once: a reset reads no inputs
            self._send([(n, 0, self.codec.reset(n, episode.index, episode.seed, trial)) for n in self.names])
            replies = self._collect([(n, 0) for n in self.names])
            for name in self.names:
                bus.update(name, replies[(name, 0)]["published"])
            self.completing = replies[(WORLD, 0)]["completing"]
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

        Only the replies the plan reads are awaited before a tick is planned (`watched`): the
        world is taken to step its ticks and leave the episode running with `completing` as it was,
        and the other nodes to publish what their DONE will say; a node reads those from the DONEs
        themselves (PENDING), so the next round goes out while the last one is still stepping.
        """
        plan, paced = self.plan, self.clock.paced
        self._take_in(bus, lambda step: step.name in self.watched)
        world = self.unanswered.get(WORLD)
        if world is not None and world.plan_state is None:
            world.plan_state = [(dict(s.seen), s.armed_at) for s in plan.slots if s.trigger is not None]
        tick = self.tick
        t = tick / hz
        budget = self.clock.budget_us(tick)
        members: list = []
        for slot in plan.slots:
            sources = {src[0] for _, src in slot.wires}
            if slot.trigger is not None:
                sources.add(slot.trigger[0])
            if members and self._ends_round(bus, slot, sources, {m.name for m in members}):
                self._flush(bus, members, tick, t, budget)
                self._take_in(bus, lambda step: step.name in self.watched)  # what the rest of the tick's plan reads
                members = []
            if plan.due(bus, slot, tick, lambda: self.completing):
                members.append(slot)
        if members and paced:
            self._flush(bus, members, tick, t, budget)
            self._take_in(bus, lambda step: True)
            members = []
        # Quiet ticks (no other node due) go to the world as one command: a round trip per
        # physics tick would dominate the run; results are identical either way.
        count = 1 if paced else self._quiet(bus, tick, {m.name for m in members})
        self._flush(bus, members + [plan.world_slot], tick, t, budget, count)
        self.tick = tick + count  # what the world is taken to step; taking its reply in corrects it
        if paced:
            self._take_in(bus, lambda step: True)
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
        """Sends one round. Its replies are taken in later, in the order the in-process scheduler
        steps (`_take_in`): the first failure in that order ends the episode."""
        if WORLD in self.unanswered and not self._guarded(members):
            self._take_in(bus, lambda step: step.name == WORLD)
        world = self.unanswered.get(WORLD)
        after = None if world is None else (world.round, world.count, world.completing)
        self.round = round_ = self.round % 0xFFFFFFFE + 1  # never 0 (a reset) or control.NO_AFTER
        stepping, sends = set(), []
        for slot in members:
            inputs = []
            for port, src in slot.wires:
                flags = control.CHAINED if src[0] in stepping else 0
                pending = self.unanswered.get(src[0])
                if pending is not None:
                    flags |= control.PENDING
                inputs.append((self.wire_index[(slot.name, port, src)], flags, bus.seq.get(src, 0),
                               pending.round if pending is not None else 0))
            if slot.name == WORLD:
                self.world_inputs = inputs
            many = slot.name == WORLD and count > 1
            sends.append((slot.name, round_, self.codec.step(
                slot.name, self.episode, tick, t, inputs, count if many else 1, self.hz, budget, round_=round_,
                after=after if slot.name in self.hears_world else None)))
            stepping.add(slot.name)
        self._send(sends)
        for slot in members:
            step = _Step(slot.name, tick, round_, count, self.completing)
            self.order.append(step)
            self.unanswered[slot.name] = step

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

    def _take_in(self, bus: SeqBus, wanted: Callable[[_Step], bool]) -> None:
        """Replays the replies on the bus in the order the steps were planned, as the in-process
        scheduler would have stepped them, until no step `wanted` is left out."""
        while any(wanted(step) for step in self.order):
            step = self.order[0]
            reply = self._collect([(step.name, step.round)])[(step.name, step.round)]
            self.order.popleft()
            if self.unanswered.get(step.name) is step:
                del self.unanswered[step.name]
            self._check(step, reply)
            if step.name == WORLD:
                self._settle(bus, step, reply)
                continue
            if reply["failure"] is not None:
                self.tick = step.tick  # the episode ended at this step, whatever was sent after it
                raise EpisodeFailure(reply["failure"])
            self.slot_of[step.name].steps += 1
            bus.now = step.tick
            bus.update(step.name, reply["published"])

    def _settle(self, bus: SeqBus, step: _Step, reply: dict) -> None:
        """The world's reply: on the bus, and checked against what the plan took it to do. If it did
        otherwise (the episode ended, or it stopped early because `completing` changed), the steps
        sent after it skip (their nodes hear the same reply) and are dropped, the plan is put back
        as it was before the next tick, and the episode goes on, or ends, from where it stopped."""
        if reply["failure"] is not None:
            self.tick = step.tick  # a failed step takes no tick
            raise EpisodeFailure(reply["failure"])
        self.completing = reply["completing"]
        bus.now = step.tick
        bus.update(WORLD, reply["published"])
        if self.on_tick is not None:
            for tick in range(step.tick + 1, step.tick + reply["ticks"] + 1):
                self.on_tick(tick)
        if reply["status"] is not None or reply["ticks"] != step.count or reply["completing"] != step.completing:
            self.tick = step.tick + reply["ticks"]
            self.verdict = None if reply["status"] is None else tuple(reply["status"])
            if step.plan_state is not None:
                event_driven = [s for s in self.plan.slots if s.trigger is not None]
                for slot, (seen, armed_at) in zip(event_driven, step.plan_state):
                    slot.seen, slot.armed_at = seen, armed_at
            self._drain()
            raise _Replan

    def _check(self, step: _Step, reply: dict) -> None:
        if reply["op"] != "done" or reply["tick"] != step.tick or reply["episode"] != self.episode:
            raise RuntimeFailure(f"node '{step.name}' answered a step with '{reply['op']}' for tick "
                                 f"{reply.get('tick')} (expected 'done' for tick {step.tick})")
