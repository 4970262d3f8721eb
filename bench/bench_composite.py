"""Composites: what nesting a stack package costs against the same nodes written flat.

All in one fresh `AGENTPKG_HOME` on the embedded registry, interleaved (ABBA), medians with p25-p75:
- loading and checking `examples/assistant_stack.toml` (the `panda_stacker` composite expanded:
  its three files read and verified, its pin installed exactly, the boundary rewired) vs the same
  nodes and wires written flat (`tests/data/assistant_flat_panda.toml`), both with their agents
  installed already;
- one `tower>table>back` episode of each in PyBullet (the same nodes run: the ratio says the
  expansion costs nothing once built);
- `agentpkg install panda_stacker` into an empty store (the composite and the agent it pins) vs
  installing that agent alone, both from the cache-less embedded registry.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from agentpkg.client.dependencies import install_closure
from agentpkg.client.registry import open_registry
from agentpkg.client.settings import get_settings
from agentpkg.runtime import session
from agentpkg.runtime.composite.pack import pack_stack
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.trials import parse_shapes, random_trials
from agentpkg.runtime.trials import episodes
from bench.common import Result, compare, interleaved

ROOT = Path(__file__).resolve().parent.parent
NESTED = ROOT / "examples" / "assistant_stack.toml"
FLAT = ROOT / "tests" / "data" / "assistant_flat_panda.toml"
ROUNDS = 6
EPISODE_ROUNDS = 3


def _load_and_check(path: Path) -> None:
    loaded = session.load(path)
    try:
        session.check(loaded)
    finally:
        loaded.built.close()


def _episode_runner(path: Path):
    loaded = session.load(path)
    session.check(loaded)
    trial = random_trials(1, 0, parse_shapes("tower>table>back"))
    scheduler = Scheduler(loaded.built)

    def run_one() -> None:
        for episode in episodes(trial, seed=0):
            result = scheduler.run_episode(episode)
            if not result.success:
                raise RuntimeError(f"{path.name}: the benchmark's episode failed: {result.failure}")
    return run_one, loaded


def _installs(registry) -> tuple:
    store = get_settings().store_dir
    cache = get_settings().cache_dir

    def empty() -> None:
        shutil.rmtree(store, ignore_errors=True)
        shutil.rmtree(cache, ignore_errors=True)

    def composite() -> None:
        empty()
        install_closure(registry, "panda_stacker")

    def agent() -> None:
        empty()
        registry.install("low_reach_panda")
    return composite, agent


def run() -> list[Result]:
    home = tempfile.mkdtemp(prefix="bench-composite-")
    before = os.environ.get("AGENTPKG_HOME")
    os.environ["AGENTPKG_HOME"] = home
    try:
        with open_registry() as registry:
            registry.publish(ROOT / "agents" / "low_reach_panda")
            registry.publish(pack_stack(ROOT / "examples" / "modules" / "panda_stacker.toml"))
            install_closure(registry, "panda_stacker")
            results = [compare("load + check: nested composite", *interleaved(
                lambda: _load_and_check(NESTED), lambda: _load_and_check(FLAT), ROUNDS), "same nodes flat",
                note="the composite read, verified and expanded")]
            nested, nested_loaded = _episode_runner(NESTED)
            flat, flat_loaded = _episode_runner(FLAT)
            try:
                results.append(compare("tower>table>back episode: nested", *interleaved(nested, flat, EPISODE_ROUNDS,
                                                                                    warmup=1),
                                       "same nodes flat", scale=1.0, unit="s"))
            finally:
                nested_loaded.built.close()
                flat_loaded.built.close()
            composite, agent = _installs(registry)
            results.append(compare("install panda_stacker + its pin", *interleaved(composite, agent, ROUNDS),
                                   "install the agent alone", note="empty store and cache each round"))
        return results
    finally:
        if before is None:
            os.environ.pop("AGENTPKG_HOME", None)
        else:
            os.environ["AGENTPKG_HOME"] = before
        shutil.rmtree(home, ignore_errors=True)
