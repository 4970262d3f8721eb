"""What a transport is, and how one is found: the protocols every way of running a stack implements.

A transport runs a built stack's nodes episode by episode. It does four things:

- **start the nodes**: entering its `TransportInfo.open` context (a process per node, or none);
- **deliver the messages** between them, by the rules every transport shares
  (`runtime.scheduler.TickPlan`: when a node is due, which of its inputs are new);
- **advance or follow time** through a `Clock` (`runtime.transport.clock`): as fast as the nodes
  go, or paced to the wall clock;
- **stop safely**: leaving the context leaves nothing it started running, and a failure away from
  the world first has the world hold the robot still (`runtime.nodes.base.WorldNode.safe_stop`).

Transports are found by name in the entry-point group `agentpkg.transports` (the project's own:
`inprocess` and `zenoh`, in pyproject.toml); each entry point is a `TransportInfo`, whose
`supports` says which run options it can honour (`FEATURES`), so `runtime run` refuses an option
from that metadata (`check_supported`), never from a test of the transport's name.

Imports nothing heavy (no numpy, zenoh or PyBullet): the CLI reads the registry before it loads
anything.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Protocol

from agentpkg.manifests.errors import ConfigError, did_you_mean

if TYPE_CHECKING:
    from agentpkg.runtime.nodes.base import Episode
    from agentpkg.runtime.scheduler import EpisodeResult
    from agentpkg.runtime.session import LoadedStack

GROUP = "agentpkg.transports"


@dataclass(frozen=True)
class Feature:
    """A run option that not every transport can honour; `needs` completes "OPTION needs ..."."""

    option: str
    needs: str


FEATURES = {
    "gif": Feature("--gif", "the world in this process (the frames are its poses)"),
    "perturbations": Feature("--perturb", "every message to pass through this process"),
    "external": Feature("--external", "nodes in processes of their own (one is started by hand)"),
    "listen": Feature("--listen", "nodes in processes of their own (it is where they connect)"),
    "record": Feature("--record", "the run's messages to reach this process (runtime.recording.feeds)"),
}


class Clock(Protocol):
    """A run's simulated time, in ticks of 1 / hz s: advanced as fast as the nodes go, or following
    another clock (the wall clock for `--realtime`; a robot's or a simulator's for a later transport)."""

    paced: bool  # True when ticks follow an outside clock: quiet ticks may not be run in one go

    def begin(self, hz: float) -> None:
        """An episode starts now, at tick 0."""

    def wait(self, tick: int) -> None:
        """Returns once `tick` may start (at once on a clock that is not paced)."""

    def budget_us(self, tick: int) -> float | None:
        """Microseconds left before `tick + 1` is due, for a transport to bound its waits; None: unbounded."""


class Transport(Protocol):
    """A started stack: the nodes are up, and each episode runs to its end on the run's `Clock`."""

    def run_episode(self, episode: Episode, on_tick: Callable[[int], None] | None = None) -> EpisodeResult:
        """One episode, reset to its end; `on_tick(tick)` after every tick (then ticks are not batched)."""

    def report(self) -> dict | None:
        """What the run report records under "transport" (its own facts: processes, wires), or None."""


@dataclass
class RunOptions:
    """What a transport is started with: the run's clock and the options it may or may not support."""

    clock: Clock
    gui: bool = False
    listen: str | None = None  # where nodes on other hosts connect
    external: tuple[str, ...] = ()  # nodes started by hand (`runtime node`)
    perturbation: object | None = None  # runtime.perturb.Hooks (in-process delivery only)
    show_progress: bool = True
    console: object | None = None  # a rich Console for a start-up display (stderr), or None
    recorder: object | None = None  # runtime.recording.Recorder: handed every wired output's messages
    say: Callable[[str], None] = lambda text: None


@dataclass(frozen=True)
class TransportInfo:
    """A registry entry: the transport's name, what it supports, and how it starts.

    `open(loaded, options)` is a context manager: entering it starts the nodes and gives the
    `Transport`; leaving it, however the block ends (an error, Ctrl-C), stops them safely.
    `prestart(stack_path, gui)`, if given, is called as `runtime run` begins, before the stack is
    loaded and checked, so that slow start-up work can overlap it (Zenoh's node launcher imports).
    """

    name: str
    summary: str  # one line: how the nodes run
    supports: frozenset[str]  # keys of FEATURES
    open: Callable[[LoadedStack, RunOptions], contextlib.AbstractContextManager[Transport]]
    prestart: Callable[[Path, bool], None] | None = None

    def __post_init__(self):
        unknown = set(self.supports) - set(FEATURES)
        if unknown:
            raise ValueError(f"transport '{self.name}' supports unknown features {sorted(unknown)}; "
                             f"known: {', '.join(FEATURES)}")


# ---- the registry -----------------------------------------------------------------------------
def _entries() -> dict:
    # imported only when a transport is looked up: ~20 ms, which `runtime --help` need not pay
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=GROUP)}


def names() -> list[str]:
    """The registered transports' names, sorted."""
    return sorted(_entries())


def get(name: str) -> TransportInfo:
    """The registered transport `name`; ConfigError with "did you mean" for an unknown one."""
    entries = _entries()
    if name not in entries:
        known = sorted(entries)
        hint = (f"Packages add transports under the entry-point group '{GROUP}'." if known else
                f"No transport is registered under '{GROUP}': the installed agentpkg's metadata predates "
                "them; install it again (pip install -e .).")
        raise ConfigError(f"unknown transport '{name}'{did_you_mean(name, known)}; known: {', '.join(known) or 'none'}",
                          hint=hint)
    try:
        info = entries[name].load()
    except Exception as error:  # noqa: BLE001 - another package's module: said, with where it is registered
        raise ConfigError(f"the transport '{name}' ({entries[name].value}) cannot be loaded: "
                          f"{type(error).__name__}: {error}",
                          hint="Reinstall the package that registers it, or uninstall it.") from None
    if not isinstance(info, TransportInfo) or info.name != name:
        raise ConfigError(f"the entry point '{name}' in group '{GROUP}' ({entries[name].value}) is not "
                          f"a TransportInfo named '{name}'",
                          hint="A transport's entry point names a runtime.transport.base.TransportInfo.")
    return info


def _loadable() -> dict[str, TransportInfo | ConfigError]:
    """Every registered transport, or why it cannot be used: one broken package's entry must not
    take the others' help and refusals down with it."""
    found: dict[str, TransportInfo | ConfigError] = {}
    for name in names():
        try:
            found[name] = get(name)
        except ConfigError as error:
            found[name] = error
    return found


def supporting(feature: str) -> list[str]:
    """The registered transports that support `feature`."""
    return [name for name, info in _loadable().items() if isinstance(info, TransportInfo) and feature in info.supports]


def check_supported(info: TransportInfo, **wanted: bool) -> None:
    """Refuses the first wanted feature (a FEATURES key set True) the transport does not support,
    naming the option and the transports that would take it."""
    for feature, asked in wanted.items():
        if not asked or feature in info.supports:
            continue
        spec = FEATURES[feature]
        others = supporting(feature)
        fix = f"run it with --transport {' or '.join(others)}" if others else "no registered transport supports it"
        raise ConfigError(f"{spec.option} needs {spec.needs}; transport '{info.name}' does not support it: {fix}")


def help_text() -> str:
    """`runtime run --transport`'s help: every registered transport with its summary."""
    return "; ".join(f"{name}: {info.summary if isinstance(info, TransportInfo) else 'unusable, ' + info.message}"
                     for name, info in _loadable().items())
