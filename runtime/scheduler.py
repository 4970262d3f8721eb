"""The deterministic multi-rate scheduler: runs a built stack's nodes in one process on simulated time.

One tick is one world step (1 / physics_hz s). At every tick, in stack-file order, each node that
is due steps on the latest values of its wired inputs: a periodic node every physics_hz / rate_hz
ticks, an event-driven node once its trigger output has carried a new truthy message AND each of
its inputs has been published since (a decision is taken on observations made after the step it
follows, never on a stale grid), and not while the world is verifying completion. Then the world steps. Messages are latched values with sequence numbers,
so a node sees which inputs are new. Inputs that have had no message yet are absent from a node's
`inputs`: each node decides what it can do without them (an agent waits for all of its inputs).

Every published value is checked against its port: a NaN or out-of-range output ends the episode
with a reason naming the node and port. So do a node's `EpisodeFailure` and the world's verdict.

The scheduler is the in-process transport (`runtime.transport.inprocess`): its nodes are started
by building the stack, its messages are the bus's latched values, its time is a `Clock`
(`runtime.transport.clock`: as fast as it goes, or `--realtime`).

Hook points (for perturbations: latency, dropped messages):
- publishing: `Bus.publish` stores a node's outputs (checked) as the latest value per (node, port);
  `on_bus` sees each episode's bus first (a recording wraps its `publish`);
- per-wire delivery: `Scheduler._inputs` is the ONE place a node's inputs are read off the bus
  (`TickPlan.take_new` decides which are new, for every transport); a delayed or dropped wire is a
  different value / `new` set returned there;
- the world's inputs are read once per run of quiet ticks in `run_episode` (the `inputs, new =
  inputs_of(bus, world_slot)` line), and the run is stepped by `WorldNode.advance` in one call
  when nothing watches single ticks: a message delayed to arrive mid-run must end the run, i.e.
  `TickPlan.quiet_ticks` must return at most the ticks until its arrival.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from agentpkg.manifests.ports import Port
from agentpkg.manifests.stack import WORLD, StackFile
from agentpkg.runtime.graph import BuiltStack
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, Packed
from agentpkg.runtime.transport.clock import clock_for

if TYPE_CHECKING:
    from agentpkg.runtime.transport.base import Clock

Key = tuple[str, str]  # (node, port)
_NOTHING_NEW: frozenset[str] = frozenset()
SMALL_PORT = 16  # a float port up to this size is range-checked on Python floats: cheaper than 4 numpy calls
_F32_MAX = float(np.finfo(np.float32).max)


@dataclass
class EpisodeResult:
    index: int
    trial: dict
    success: bool
    high_steps: int
    sim_time_s: float
    wall_time_s: float
    failure: str | None

    @classmethod
    def finished(cls, episode: Episode, slots: list, success: bool, failure: str | None, sim_time_s: float,
                 start: float) -> "EpisodeResult":
        """The result of an episode that began at perf_counter `start`; decisions are the event-driven steps."""
        return cls(index=episode.index, trial=episode.trial.to_dict(), success=bool(success and not failure),
                   high_steps=sum(s.steps for s in slots if s.trigger), sim_time_s=sim_time_s,
                   wall_time_s=time.perf_counter() - start, failure=failure)

    def to_dict(self) -> dict:
        return {"index": self.index, "trial": self.trial, "success": self.success, "high_steps": self.high_steps,
                "sim_time_s": round(self.sim_time_s, 4), "wall_time_s": round(self.wall_time_s, 4),
                "failure": self.failure}


@dataclass
class _Slot:
    """One node as the scheduler sees it: its wiring and when it is due."""

    name: str
    wires: list[tuple[str, Key]]  # (input port, source)
    period: int | None  # ticks between steps for periodic nodes
    trigger: Key | None
    seen: dict[Key, int] = field(default_factory=dict)
    steps: int = 0
    armed_at: int | None = None  # event-driven: tick of the trigger message not yet acted on

    def new_trigger(self, bus) -> int | None:
        """The sequence number of a trigger message this slot has not looked at yet, else None."""
        seq = bus.seq.get(self.trigger)
        return seq if seq is not None and seq != self.seen.get(("trigger",) + self.trigger) else None


class PortCheck:
    """A port's size and bounds, computed once: checking every message must stay cheap."""

    def __init__(self, port: Port):
        self.size = port.size
        self.float = np.dtype(port.dtype).kind == "f"
        bounds = port.bounds()
        self.declared = bounds  # what a message names; the check allows float32 rounding beyond it
        if bounds is None:
            self.low = self.high = None
        else:
            self.low, self.high = bounds
            slack = 1e-6 * np.maximum(1.0, np.abs(self.high - self.low))
            self.low, self.high = self.low - slack, self.high + slack
        small = self.float and bounds is not None and self.size <= SMALL_PORT
        self.small = (self.low.tolist(), self.high.tolist()) if small else None


class PackedCheck:
    """The bounds of several float ports laid end to end, for a `Packed` publish: one pass over one
    buffer. A port without a range gets +-float max, so NaN and infinities still fail it."""

    def __init__(self, checks: list[PortCheck]):
        big = np.finfo(np.float64).max
        self.size = sum(c.size for c in checks)
        self.low = np.concatenate([c.low if c.low is not None else np.full(c.size, -big) for c in checks])
        self.high = np.concatenate([c.high if c.high is not None else np.full(c.size, big) for c in checks])
        # The same test for a float32 buffer without promoting it to float64: the least float32 >= low and
        # the greatest <= high (finite, so infinities still fail) give exactly the same verdicts.
        self.low32, self.high32 = _float32_inside(self.low, up=True), _float32_inside(self.high, up=False)


def _float32_inside(bound: np.ndarray, up: bool) -> np.ndarray:
    """Per element, the float32 nearest to `bound` on its inner side (>= it when `up`, else <=); for a
    float32 value v, `v >= result` says exactly what `v >= bound` says (and `<=` likewise)."""
    near = np.clip(bound, -_F32_MAX, _F32_MAX).astype(np.float32)
    outside = near.astype(np.float64) < bound if up else near.astype(np.float64) > bound
    with np.errstate(over="ignore"):  # past float32's range the inner side is infinity: still exact
        return np.where(outside, np.nextafter(near, np.float32(np.inf if up else -np.inf)), near)


class Bus:
    """Latest value, sequence number and publishing tick per output port."""

    def __init__(self, checks: dict[Key, PortCheck]):
        self.checks = checks
        self.values: dict[Key, np.ndarray] = {}
        self.seq: dict[Key, int] = {}
        self.tick: dict[Key, int] = {}
        self.now = 0
        self._packed: dict[tuple, PackedCheck | None] = {}

    def publish(self, node: str, outputs: dict[str, np.ndarray]) -> None:
        checked = type(outputs) is Packed and self._packed_ok(node, outputs)
        values, seqs, ticks, now = self.values, self.seq, self.tick, self.now
        for port, value in outputs.items():
            key = (node, port)
            values[key] = value if checked else check_value(node, port, value, self.checks[key])
            seqs[key] = seqs.get(key, 0) + 1
            ticks[key] = now

    def _packed_ok(self, node: str, outputs: Packed) -> bool:
        """True when the whole buffer is in range (NaN fails); False sends it to the per-port checks,
        which name the port (or when the layout does not fit, check it port by port)."""
        layout = (node, outputs.layout) if outputs.layout is not None else (node, *outputs)
        check = self._packed.get(layout, False)
        if check is False:
            checks = [self.checks[(node, port)] for port in outputs]
            fits = all(c.float for c in checks) and sum(c.size for c in checks) == outputs.buffer.size
            check = self._packed[layout] = PackedCheck(checks) if fits else None
        if check is None:
            return False
        buffer = outputs.buffer
        if buffer.dtype == np.float32:
            return bool(((buffer >= check.low32) & (buffer <= check.high32)).all())
        return bool(((buffer >= check.low) & (buffer <= check.high)).all())

    def truthy(self, key: Key) -> bool:
        return bool(np.asarray(self.values[key]).reshape(-1)[0])


def check_value(node: str, name: str, value, check: PortCheck) -> np.ndarray:
    """The value as an array, or EpisodeFailure naming the node and port when it breaks its port."""
    array = value if isinstance(value, np.ndarray) else np.asarray(value)
    if array.size != check.size:
        raise EpisodeFailure(f"{node}.{name} published {array.size} values, its port declares {check.size}")
    flat = array.reshape(-1)
    if check.small is not None and array.dtype.kind == "f":
        # NaN compares False, so it fails here too and is told apart below
        if all(low <= x <= high for x, low, high in zip(flat.tolist(), *check.small)):
            return array
    elif check.low is not None:
        # one pass: NaN compares False, so it fails the range test too and is told apart below
        if ((flat >= check.low) & (flat <= check.high)).all():
            return array
    elif array.dtype.kind != "f" or np.isfinite(flat).all():
        return array
    if array.dtype.kind == "f" and not np.isfinite(flat).all():
        raise EpisodeFailure(f"{node}.{name} published NaN or infinite values: {np.round(flat, 4).tolist()}")
    bad = int(np.argmax((flat < check.low) | (flat > check.high)))
    low, high = check.declared
    raise EpisodeFailure(f"{node}.{name} published {float(flat[bad]):.4g} at index {bad}, outside its range "
                         f"[{low[bad]:.4g}, {high[bad]:.4g}]")


class TickPlan:
    """When each node is due and which of its inputs are new: the logic every transport shares.

    It reads a bus's `seq` and `tick` (per output port) and `truthy(key)` for triggers, never the
    values, so the same plan drives the in-process `Scheduler` (a `Bus` of values) and the
    one-process-per-node coordinator (`runtime.transport.coordinator`), which sees only what its
    nodes acknowledge.
    """

    def __init__(self, stack: StackFile):
        physics = stack.world.physics_hz
        wires_to: dict[str, list[tuple[str, Key]]] = {}
        for wire in stack.wires:
            wires_to.setdefault(wire.dst[0], []).append((wire.dst[1], wire.src))
        self.slots: list[_Slot] = []
        for name, spec in stack.nodes.items():
            period = round(physics / spec.rate_hz) if spec.rate_hz and not spec.trigger else None
            trigger = tuple(spec.trigger.split(".", 1)) if spec.trigger else None
            self.slots.append(_Slot(name, wires_to.get(name, []), period, trigger))
        self.world_slot = _Slot(WORLD, wires_to.get(WORLD, []), 1, None)

    def reset(self) -> None:
        for slot in [self.world_slot, *self.slots]:
            slot.seen, slot.steps, slot.armed_at = {}, 0, None

    @staticmethod
    def take_new(bus, slot: _Slot) -> tuple[list[tuple[str, Key]], frozenset[str]]:
        """The wires that carry a value, and which input ports are new since the last step (marked seen)."""
        present, new, seqs, seen = [], [], bus.seq, slot.seen
        for wire in slot.wires:
            seq = seqs.get(wire[1])
            if seq is None:
                continue
            present.append(wire)
            if seq != seen.get(wire[1]):
                new.append(wire[0])
                seen[wire[1]] = seq
        return present, frozenset(new) if new else _NOTHING_NEW

    def quiet_ticks(self, tick: int, limit: int = 240) -> int:
        """How many world steps from `tick` on may run back to back, because no other node can
        become due before `tick + n`: the next periodic step, an armed decision, or a trigger the
        world itself publishes ends the run of quiet ticks. Lets a remote world take them in one
        command; the result is the same as stepping tick by tick."""
        n = limit
        for slot in self.slots:
            if slot.trigger is not None:
                if slot.armed_at is not None or slot.trigger[0] == WORLD:
                    return 1
            else:
                n = min(n, slot.period - tick % slot.period)
        return max(1, n)

    @staticmethod
    def due(bus, slot: _Slot, tick: int, completing: Callable[[], bool]) -> bool:
        if slot.trigger is None:
            return tick % slot.period == 0
        seq = slot.new_trigger(bus)
        if seq is not None:
            slot.seen[("trigger",) + slot.trigger] = seq
            if bus.truthy(slot.trigger):
                slot.armed_at = bus.tick[slot.trigger]
        if slot.armed_at is None or completing():
            return False
        if any(bus.tick.get(source, -1) < slot.armed_at for _, source in slot.wires):
            return False  # wait for observations made after the trigger
        slot.armed_at = None
        return True


class Scheduler:
    """The in-process transport's engine: every node of a built stack stepped in this process.

    It is a `runtime.transport.base.Transport` (`run_episode`, `report`); `clock` (or `realtime`,
    which picks `WallClock`) decides when ticks may start."""

    bus_type = Bus  # the bus an unperturbed episode runs on (a test's subclass may log what it carries)

    def __init__(self, built: BuiltStack, realtime: bool = False, perturbation=None, clock: Clock | None = None,
                 on_bus: Callable[[Bus], None] | None = None):
        self.built = built
        # called with each episode's bus before anything is published on it (a recording taps it:
        # runtime.recording.feeds.BusTap); None, the default, costs nothing
        self.on_bus = on_bus
        self.clock = clock if clock is not None else clock_for(realtime)
        # runtime.perturb.Hooks, or None: an unperturbed run keeps the plain plan and bus (no cost)
        self.perturbation = perturbation
        self.plan = perturbation.plan(built.stack) if perturbation else TickPlan(built.stack)
        self.slots = self.plan.slots
        self.world_slot = self.plan.world_slot
        self.checks = {(name, port): PortCheck(spec) for name, node in built.all_nodes().items()
                       for port, spec in node.outputs.items()}

    def report(self) -> dict | None:
        """Nothing of its own for the run report: the messages never leave this process."""
        return None

    def _inputs(self, bus: Bus, slot: _Slot) -> tuple[dict, frozenset[str]]:
        """The node's inputs that have a value, and which of them are new since its last step."""
        present, new = self.plan.take_new(bus, slot)
        values = bus.values
        return {wire[0]: values[wire[1]] for wire in present}, new

    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        bus = self.perturbation.begin(episode, self) if self.perturbation else self.bus_type(self.checks)
        if self.on_bus is not None:
            self.on_bus(bus)
        self.bus = bus
        world = self.built.world
        hz = world.tick_hz
        start = time.perf_counter()
        clock = self.clock
        clock.begin(hz)
        tick, failure, success = 0, None, False
        nodes = self.built.nodes
        self.plan.reset()
        # The loop below runs ~4,000 times an episode between physics steps: what it calls is looked up
        # once here. An empty output dict publishes nothing, so it is not sent.
        steppers = [(slot, slot.name, nodes[slot.name].step) for slot in self.slots]
        inputs_of, due, quiet_ticks, completing = self._inputs, self.plan.due, self.plan.quiet_ticks, world.completing
        publish, world_step, status, world_slot = bus.publish, world.step, world.status, self.world_slot
        paced = clock.paced
        # Nothing watches single ticks: a run of quiet ticks is one call (WorldNode.advance)
        batched = on_tick is None and not paced
        advance = world.advance
        try:
            publish(WORLD, world.reset(episode))
            for slot in self.slots:
                publish(slot.name, nodes[slot.name].reset(episode))
            verdict = None
            while verdict is None:
                t = tick / hz
                bus.now = tick
                for slot, name, step in steppers:
                    if due(bus, slot, tick, completing):
                        out = step(t, *inputs_of(bus, slot))
                        if out:
                            publish(name, out)
                        slot.steps += 1
                # Until another node is due, only the world steps, on the same inputs: skipping the
                # due checks of those quiet ticks keeps the scheduler's cost per tick near zero.
                inputs, new = inputs_of(bus, world_slot)
                if batched:
                    remaining = quiet_ticks(tick)
                    while remaining:  # the whole run, as below: a publish inside it asks no node
                        bus.now = tick
                        done, out = advance(tick, hz, inputs, new, remaining)
                        new = _NOTHING_NEW
                        tick += done
                        remaining -= done
                        if out:
                            bus.now = tick - 1  # stamped with the tick that published, as tick by tick
                            publish(WORLD, out)
                        verdict = status()
                        if verdict is not None:
                            success, failure = verdict
                            break
                    continue
                for _ in range(quiet_ticks(tick)):
                    bus.now = tick
                    out = world_step(tick / hz, inputs, new)
                    if out:
                        publish(WORLD, out)
                    new = _NOTHING_NEW
                    tick += 1
                    if on_tick is not None:
                        on_tick(tick)
                    if paced:
                        clock.wait(tick)
                    verdict = status()
                    if verdict is not None:
                        success, failure = verdict
                        break
        except EpisodeFailure as error:
            failure = error.reason
        return EpisodeResult.finished(episode, self.slots, success, failure, tick / hz, start)
