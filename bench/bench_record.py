"""Recording's cost: an in-process episode with `--record` vs the same episode without, same process.

One physics episode of the Panda stack (the IK module as the low level, the shipped high level) is
run by the in-process scheduler with and without a recording, interleaved (ABBA), so both see the
same load. The recorded run includes everything `--record` adds to an episode: opening the file,
the bus tap, encoding every wired output as ROS 2 CDR, the MCAP file (zstd chunks, fsync, rename).
The file's size and messages are in the note.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from agentpkg.runtime import session
from agentpkg.runtime.recording.feeds import BusTap
from agentpkg.runtime.recording.recorder import Recorder
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.trials import episodes, trials_from_file
from bench.common import Result, compare, home_with_agents, interleaved, median

ROOT = Path(__file__).resolve().parent.parent
STACK = ROOT / "examples" / "panda_ik_stack.toml"
ROUNDS = 6


def run() -> list[Result]:
    trial = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    episode = episodes(trial, seed=0)[0]
    with home_with_agents(["high_stacking"]), tempfile.TemporaryDirectory() as folder:
        loaded = session.load(STACK)
        try:
            plain = Scheduler(loaded.built)
            recorded: dict = {}

            def with_record() -> None:
                recorder = Recorder(Path(folder) / "run.mcap", loaded, "inprocess")
                scheduler = Scheduler(loaded.built, on_bus=BusTap(recorder).attach)
                recorder.start_episode(episode.index, episode.trial.to_dict())
                recorder.end_episode(scheduler.run_episode(episode))
                recorded.update(recorder.close())

            subject, baseline = interleaved(with_record, lambda: plain.run_episode(episode), ROUNDS, warmup=1)
        finally:
            loaded.built.close()
    extra_us = (median(subject) - median(baseline)) / recorded["messages"] * 1e6
    return [compare("panda_ik_stack: episode with --record", subject, baseline, "same episode, no recording",
                    scale=1.0, unit="s",
                    note=f"{recorded['messages']} messages on {recorded['topics']} topics, "
                         f"{recorded['bytes'] / 1e3:.0f} kB; {extra_us:.1f} us more a message")]


if __name__ == "__main__":
    for result in run():
        print(result.line())
